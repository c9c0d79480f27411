"""The deform config: its schema and validation, the handle groups and their selection, the frames' targets.

A deform config names a mesh or point set (``input``), the handle groups (indices, a box or a sphere, each
with targets or a rigid motion) and optionally ``frames`` (a count and keyframes); every value is checked
here, before any step runs, in the config's own words."""

import os

import numpy as np

from ..core.deform import inputs as deform_inputs
from ..core.graph import COORDINATE_HIGH
from ..errors import ConfigError
from ..params import DEFORM_PARAMS, deform_option_error
from .config import check_section, merge, read_yaml, schema_defaults, shown, with_params
from .store import config_value

_NUMBER = (int, float)


#: the deform config's keys: the deformation's options come from their rows (sakecli/params.py,
#: :data:`~sakecli.params.DEFORM_PARAMS`), as the embedding config's come from the embedding's
SCHEMA = with_params(
    {
        "output": ((str,), None, "folder for deform.h5 and the deformed mesh (required)"),
        "input": ((str,), None, "mesh (.obj, .off, .ply) or point set (.npy, .ply) to deform (required)"),
        "mesh_out": ((str,), None, "file name of the deformed geometry inside output (default deformed.<ext>)"),
        "neighborhoods": {},
        "weights": {},
        "solve": {},
    },
    DEFORM_PARAMS,
)


#: longest handle group name (it is echoed in messages and stored in deform.h5)
MAX_NAME_LENGTH = 100


#: largest coordinate accepted in a box, sphere, motion or target (the bound of the embedding's inputs)
MAX_COORDINATE = COORDINATE_HIGH


#: the frames' meshes go into this folder inside output
FRAME_FOLDER = "frames"


#: a sequence whose frames would make deform.h5 larger than this many bytes gets a note on stderr
FRAMES_NOTE_BYTES = 1 << 30


def frames_size_note(frames, vertices, handles):
    """The note on the size of a long sequence's deform.h5, or None below :data:`FRAMES_NOTE_BYTES`.

    Each frame stores its positions and its pose (samples and poles, at least the vertices) of 3 float64 each,
    and its handle targets: about ``frames * (2 * vertices + handles) * 24`` bytes.
    """
    size = frames * (2 * vertices + handles) * 24
    if size <= FRAMES_NOTE_BYTES:
        return None
    return (
        f"  note: {frames} frames of {vertices} vertices make deform.h5 about {size / 1e9:.1f} GB (every "
        f"frame's positions and pose), beside {frames} mesh files in {FRAME_FOLDER}/; fewer frames "
        f"(frames.count) make both smaller"
    )


GROUP_KEYS = ("name", "indices", "indices_file", "box", "sphere", "targets", "targets_file", "motion")


MOTION_KEYS = {"axis": [0.0, 0.0, 1.0], "angle": 0.0, "center": [0.0, 0.0, 0.0], "translate": [0.0, 0.0, 0.0]}


def _vector(value, where, length=3):
    try:
        arr = np.asarray(
            [np.inf if v is None else v for v in value] if isinstance(value, list) else value, dtype=np.float64
        )
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.shape != (length,):
        raise ConfigError(f"config key '{where}' must be a list of {length} numbers, got {shown(value)}")
    if np.any(np.isnan(arr)) or np.any(np.isfinite(arr) & (np.abs(arr) > MAX_COORDINATE)):
        raise ConfigError(
            f"config key '{where}' must hold numbers of magnitude at most {MAX_COORDINATE:.0e}, got {shown(value)}"
        )
    return arr


def _group_name(group, k):
    """A handle group's name: a short string (default ``group<k>``)."""
    name = group.get("name", f"group{k}")
    if isinstance(name, bool) or not isinstance(name, (str, int)):
        raise ConfigError(f"handles[{k}].name must be a string, got {shown(name)}")
    name = str(name)
    if not name or len(name) > MAX_NAME_LENGTH or "\x00" in name:
        raise ConfigError(f"handles[{k}].name must be 1 to {MAX_NAME_LENGTH} characters without NUL, got {shown(name)}")
    return name


def _mesh_out_name(name):
    """``mesh_out`` must be a plain file name: the deformed geometry is written inside ``output``."""
    if name is None:
        return None
    if (
        not name
        or name in (".", "..")
        or os.path.basename(name) != name
        or "\x00" in name
        or (os.altsep and os.altsep in name)
    ):
        raise ConfigError(
            f"config key 'mesh_out' must be a file name inside output (no folder, no '..'), got {shown(name)}"
        )
    return name


def _check_group(group, k):
    where = f"handles[{k}]"
    if not isinstance(group, dict):
        raise ConfigError(f"'{where}' must be a mapping (name, box/sphere/indices, motion/targets), got {group!r}")
    for key in group:
        if not isinstance(key, str):
            raise ConfigError(f"key {shown(key)} of '{where}' must be a name")
        if key not in GROUP_KEYS:
            import difflib

            close = difflib.get_close_matches(key, GROUP_KEYS, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise ConfigError(f"unknown key '{where}.{key}'{hint}; a handle group takes {', '.join(GROUP_KEYS)}")
    g = {"name": _group_name(group, k)}
    where = f"handles[{k}] ('{g['name']}')"
    if not any(key in group for key in ("indices", "indices_file", "box", "sphere")):
        raise ConfigError(f"{where} selects nothing: give indices, indices_file, box or sphere")
    if "indices" in group:
        idx = group["indices"]
        if not isinstance(idx, list) or not all(isinstance(v, int) and not isinstance(v, bool) for v in idx):
            raise ConfigError(f"{where}.indices must be a list of integer vertex indices")
        g["indices"] = np.asarray(idx, np.int64)
    if "indices_file" in group:
        g["indices_file"] = str(group["indices_file"])
    if "box" in group:
        box = group["box"]
        if not isinstance(box, dict) or set(box) - {"min", "max"} or not box:
            raise ConfigError(f"{where}.box must be {{min: [x, y, z], max: [x, y, z]}}")
        lo = _vector(box.get("min", [None, None, None]), f"{where}.box.min")
        hi = _vector(box.get("max", [None, None, None]), f"{where}.box.max")
        lo = np.where(np.isposinf(lo) & np.array([v is None for v in box.get("min", [None] * 3)]), -np.inf, lo)
        if np.any(lo > hi):
            raise ConfigError(f"{where}.box has min > max")
        g["box"] = (lo, hi)
    if "sphere" in group:
        sph = group["sphere"]
        if not isinstance(sph, dict) or set(sph) != {"center", "radius"}:
            raise ConfigError(f"{where}.sphere must be {{center: [x, y, z], radius: r}}")
        r = sph["radius"]
        if not isinstance(r, _NUMBER) or isinstance(r, bool) or not 0 < r <= MAX_COORDINATE:
            raise ConfigError(
                f"{where}.sphere.radius must be a positive number up to {MAX_COORDINATE:.0e}, got {shown(r)}"
            )
        g["sphere"] = (_vector(sph["center"], f"{where}.sphere.center"), float(r))
    _check_placement(group, where, g)
    return g


def _check_placement(group, where, g):
    """Check a group's (or a keyframe's) placement: targets, targets_file or motion (at most one); fill ``g``."""
    given = [key for key in ("targets", "targets_file", "motion") if key in group]
    if len(given) > 1:
        raise ConfigError(f"{where} gives {' and '.join(given)}; give one way of placing the group")
    if "targets" in group:
        try:
            T = np.asarray(group["targets"], np.float64)
        except (TypeError, ValueError):
            T = np.zeros((0, 0))
        if T.ndim != 2 or T.shape[1] != 3:
            raise ConfigError(f"{where}.targets must be a list of [x, y, z] points")
        _check_targets(T, f"{where}.targets")
        g["targets"] = T
    if "targets_file" in group:
        g["targets_file"] = str(group["targets_file"])
    if "motion" in group:
        mot = group["motion"]
        if not isinstance(mot, dict) or set(mot) - set(MOTION_KEYS):
            raise ConfigError(f"{where}.motion takes {', '.join(MOTION_KEYS)}, got {shown(mot)}")
        out = {}
        for key, default in MOTION_KEYS.items():
            value = mot.get(key, default)
            if key == "angle":
                if not isinstance(value, _NUMBER) or isinstance(value, bool) or not np.isfinite(value):
                    raise ConfigError(f"{where}.motion.angle must be a finite number of degrees, got {shown(value)}")
                out[key] = float(value)
            else:
                out[key] = _vector(value, f"{where}.motion.{key}")
                if not np.all(np.isfinite(out[key])):
                    raise ConfigError(f"{where}.motion.{key} must be finite")
        if np.linalg.norm(out["axis"]) == 0:
            raise ConfigError(f"{where}.motion.axis must be a non-zero vector")
        g["motion"] = out
    if ("targets" in g or "targets_file" in g) and ("box" in g or "sphere" in g):
        raise ConfigError(
            f"{where}: explicit targets need an index selection (their order); use a motion for a box or sphere"
        )
    return g


FRAME_KEYS = ("count", "keyframes")


#: most frames (and keyframes) of a sequence: each frame is one mesh file and one pose in deform.h5
MAX_FRAMES = 10_000


_SELECTION = ("indices", "indices_file", "box", "sphere")


def _check_frames(raw, groups):
    """The checked ``frames`` section: {count: int or None, keyframes: [{group name: placement}]} (or None)."""
    if raw is None:
        return None
    if not isinstance(raw, dict):
        raise ConfigError(f"config key 'frames' must be a mapping (count, keyframes), got {shown(raw)}")
    for key in raw:
        if key not in FRAME_KEYS:
            raise ConfigError(f"unknown config key 'frames.{key}'; frames takes {', '.join(FRAME_KEYS)}")
    count = raw.get("count")
    if count is not None and (isinstance(count, bool) or not isinstance(count, int) or not 1 <= count <= MAX_FRAMES):
        raise ConfigError(f"config key 'frames.count' must be an integer from 1 to {MAX_FRAMES}, got {shown(count)}")
    keyframes = raw.get("keyframes")
    if not isinstance(keyframes, list) or not keyframes or len(keyframes) > MAX_FRAMES:
        raise ConfigError(
            f"config key 'frames.keyframes' must be a list of 1 to {MAX_FRAMES} keyframes, each a "
            f"mapping of handle group names to a motion, targets or targets_file; got {shown(keyframes)}"
        )
    by_name = {g["name"]: g for g in groups}
    out = []
    for k, kf in enumerate(keyframes):
        where = f"frames.keyframes[{k}]"
        if not isinstance(kf, dict) or not kf:
            raise ConfigError(
                f"'{where}' must map handle group names to a placement (motion, targets or "
                f"targets_file), got {shown(kf)}"
            )
        checked = {}
        for name, placement in kf.items():
            if str(name) not in by_name:
                raise ConfigError(f"'{where}' names handle group {shown(name)}; the groups are {', '.join(by_name)}")
            name = str(name)
            if (
                not isinstance(placement, dict)
                or not placement
                or set(placement) - {"targets", "targets_file", "motion"}
            ):
                raise ConfigError(
                    f"'{where}.{name}' must give one of motion, targets or targets_file, got {shown(placement)}"
                )
            base = {key: by_name[name][key] for key in _SELECTION if key in by_name[name]}
            g = _check_placement(placement, f"{where}.{name}", dict(base))
            checked[name] = {key: g[key] for key in ("targets", "targets_file", "motion") if key in g}
        out.append(checked)
    return {"count": count, "keyframes": out}


def _check_targets(T, where):
    """Targets must be finite and within :data:`MAX_COORDINATE`."""
    if not np.isfinite(T).all():
        raise ConfigError(f"{where}: targets contain NaN or infinite values")
    if T.size and np.abs(T).max() > MAX_COORDINATE:
        raise ConfigError(
            f"{where}: targets reach {np.abs(T).max():.3g}; coordinates must be at most {MAX_COORDINATE:.0e}"
        )


def validate_deform(raw):
    """Validate a raw deform config and fill in defaults.

    Returns
    -------
    dict: the config, with ``handles`` a list of checked groups (arrays inside).
    """
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise ConfigError("a deform config must be a mapping of keys")
    raw = dict(raw)
    groups = raw.pop("handles", None)
    frames = raw.pop("frames", None)
    cfg = merge(schema_defaults(SCHEMA), check_section(raw, SCHEMA, ""))
    for key in ("output", "input"):
        if not cfg[key]:
            raise ConfigError(f"config key '{key}' is required: {SCHEMA[key][2]}")
    cfg["mesh_out"] = _mesh_out_name(cfg["mesh_out"])
    if not isinstance(groups, list) or not groups:
        raise ConfigError(
            "config key 'handles' is required: a list of handle groups, each with a selection "
            "(box, sphere, indices) and optionally a motion or targets"
        )
    cfg["handles"] = [_check_group(g, k) for k, g in enumerate(groups)]
    names = [g["name"] for g in cfg["handles"]]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise ConfigError(f"handle group names must be distinct; repeated: {', '.join(sorted(dup))}")
    cfg["frames"] = _check_frames(frames, cfg["handles"])
    nb = cfg["neighborhoods"]
    if nb["K"] is not None and nb["rings"] is not None:
        raise ConfigError("give either neighborhoods.K or neighborhoods.rings, not both")
    for param in DEFORM_PARAMS:  # the ranges of the rows, as sakecli.deform and sakecli.Deformer check them
        why = deform_option_error(param, config_value(cfg, param.key), f"config key '{param.key}'")
        if why:
            raise ConfigError(why)
    return cfg


def load_deform_config(path, overrides=()):
    """Read, override (``--set key=value``) and validate a deform config file."""
    return validate_deform(read_yaml(path, overrides))


def _read_array(path, what, where):
    if not os.path.isfile(path):
        raise ConfigError(f"{where}: {what} file '{path}' does not exist")
    try:
        return np.load(path, allow_pickle=False) if path.endswith(".npy") else np.loadtxt(path, ndmin=1)
    except (OSError, ValueError, EOFError) as exc:
        raise ConfigError(f"{where}: cannot read {what} file '{path}': {exc}") from None


def select_handles(V, groups):
    """Handle indices, targets and group of each handle from the checked groups.

    Returns
    -------
    indices : (h,) int64, targets : (h, 3), group : (h,) int64 (position in ``groups``)
    """
    n = V.shape[0]
    lo, hi = V.min(axis=0), V.max(axis=0)
    all_idx, all_tgt, all_grp = [], [], []
    owner = np.full(n, -1)
    for k, g in enumerate(groups):
        where = f"handle group '{g['name']}'"
        mask = np.ones(n, bool)
        explicit = None
        if "indices" in g or "indices_file" in g:
            idx = g["indices"] if "indices" in g else _read_array(g["indices_file"], "indices", where)
            idx = np.asarray(idx)
            if np.iscomplexobj(idx) or not np.issubdtype(idx.dtype, np.number) or not np.isfinite(idx).all():
                raise ConfigError(f"{where}: indices must be integers")
            if idx.size and not np.all(np.equal(np.mod(idx, 1), 0)):
                raise ConfigError(f"{where}: indices must be integers")
            idx = idx.astype(np.int64).ravel()
            bad = (idx < 0) | (idx >= n)
            if np.any(bad):
                raise ConfigError(
                    f"{where}: vertex index {int(idx[bad][0])} is out of range; the input has {n} "
                    f"vertices (indices 0..{n - 1})"
                )
            if np.unique(idx).size != idx.size:
                raise ConfigError(f"{where}: a vertex index is listed twice")
            explicit = idx
            sel = np.zeros(n, bool)
            sel[idx] = True
            mask &= sel
        if "box" in g:
            blo, bhi = g["box"]
            mask &= np.all((V >= blo) & (V <= bhi), axis=1)
        if "sphere" in g:
            c, r = g["sphere"]
            mask &= np.linalg.norm(V - c, axis=1) <= r
        idx = explicit[mask[explicit]] if explicit is not None else np.flatnonzero(mask)
        if idx.size == 0:
            raise ConfigError(
                f"{where} selects no vertex; the input's bounding box is "
                f"[{', '.join(f'{v:.4g}' for v in lo)}] to [{', '.join(f'{v:.4g}' for v in hi)}]"
            )
        clash = owner[idx] >= 0
        if np.any(clash):
            other = groups[int(owner[idx][clash][0])]["name"]
            raise ConfigError(
                f"{where} and handle group '{other}' both hold vertex {int(idx[clash][0])}; "
                f"make the selections disjoint"
            )
        owner[idx] = k
        T = _group_targets(V, idx, g, where)
        all_idx.append(idx)
        all_tgt.append(T)
        all_grp.append(np.full(idx.size, k))
    return np.concatenate(all_idx), np.vstack(all_tgt), np.concatenate(all_grp)


def _group_targets(V, idx, g, where):
    """Targets (c, 3) of the selected vertices ``idx`` by a placement ``g`` (targets, targets_file, motion; none:
    pinned)."""
    if "targets" in g or "targets_file" in g:
        T = g["targets"] if "targets" in g else _read_array(g["targets_file"], "targets", where)
        if np.iscomplexobj(T) or not np.issubdtype(np.asarray(T).dtype, np.number):
            raise ConfigError(f"{where}: targets must be real numbers")
        T = np.asarray(T, np.float64).reshape(-1, 3) if np.asarray(T).size % 3 == 0 else np.asarray(T)
        if T.shape != (idx.size, 3):
            raise ConfigError(
                f"{where}: {idx.size} vertices selected but {len(T)} targets given; give one "
                f"[x, y, z] target per vertex"
            )
        _check_targets(T, where)
    elif "motion" in g:
        m = g["motion"]
        T = deform_inputs.rigid_motion(V[idx], m["axis"], m["angle"], m["center"], m["translate"])
        _check_targets(T, f"{where} (after its motion)")
    else:
        T = V[idx].copy()
    return T


def _placement(V, idx, g, where):
    """('motion', motion) or ('targets', (c, 3)) of a placement; ('rest',) when it pins the group."""
    if "motion" in g:
        return ("motion", g["motion"])
    if "targets" in g or "targets_file" in g:
        return ("targets", _group_targets(V, idx, g, where))
    return ("rest",)


def _interpolate(V, idx, a, b, s, where):
    """Targets of the selected vertices at fraction ``s`` from placement ``a`` to ``b``.

    Two motions (or a motion and the rest) interpolate their angle, translation, axis and centre, so that
    a rotation stays a rotation; otherwise the target positions are interpolated linearly.
    """
    X = V[idx]
    if s == 1.0:
        a = b
    if {a[0], b[0]} <= {"motion", "rest"} and "motion" in (a[0], b[0]):
        ma = a[1] if a[0] == "motion" else None
        mb = b[1] if b[0] == "motion" else None
        ref = mb if mb is not None else ma
        ma = ma or {**ref, "angle": 0.0, "translate": np.zeros(3)}
        mb = mb or {**ref, "angle": 0.0, "translate": np.zeros(3)}
        axis = (1 - s) * ma["axis"] / np.linalg.norm(ma["axis"]) + s * mb["axis"] / np.linalg.norm(mb["axis"])
        if np.linalg.norm(axis) < 1e-12:
            axis = mb["axis"]
        T = deform_inputs.rigid_motion(
            X,
            axis,
            (1 - s) * ma["angle"] + s * mb["angle"],
            (1 - s) * ma["center"] + s * mb["center"],
            (1 - s) * ma["translate"] + s * mb["translate"],
        )
    else:
        Ta = X if a[0] == "rest" else (deform_inputs.rigid_motion(X, **a[1]) if a[0] == "motion" else a[1])
        Tb = X if b[0] == "rest" else (deform_inputs.rigid_motion(X, **b[1]) if b[0] == "motion" else b[1])
        T = (1 - s) * Ta + s * Tb
    _check_targets(T, where)
    return T


def frame_targets(V, cfg, H, group):
    """Handle targets of every frame of ``cfg['frames']``, (frames, h, 3), in the order of ``H``.

    Without ``count`` each keyframe is one frame; with ``count`` the frames are spread evenly from the
    rest pose (keyframe 0) through the keyframes, frame f at keyframe position f x keyframes / count.
    A group a keyframe does not name keeps its placement of ``handles``.
    """
    fr = cfg["frames"]
    groups = cfg["handles"]
    idx = [H[group == k] for k in range(len(groups))]
    poses = [[("rest",)] * len(groups)]  # keyframe 0: the rest pose
    for j, kf in enumerate(fr["keyframes"]):
        poses.append(
            [
                _placement(V, idx[k], kf.get(g["name"], g), f"frames.keyframes[{j}].{g['name']}")
                for k, g in enumerate(groups)
            ]
        )
    K = len(fr["keyframes"])
    times = np.arange(1, K + 1, dtype=float) if fr["count"] is None else np.arange(1, fr["count"] + 1) * K / fr["count"]
    out = np.empty((times.size, H.size, 3))
    for f, t in enumerate(times):
        j = min(max(int(np.ceil(t - 1e-12)), 1), K)
        s = float(t - (j - 1))
        for k, g in enumerate(groups):
            out[f, group == k] = _interpolate(
                V,
                idx[k],
                poses[j - 1][k],
                poses[j][k],
                min(max(s, 0.0), 1.0),
                f"frame {f + 1}, handle group '{g['name']}'",
            )
    return out
