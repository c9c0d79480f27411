"""The ``deform`` stage: config schema and validation, handle selection, deform.h5 and the deformed mesh.

A deform config names an input mesh or point set, one or more handle groups
and the solver options::

    output: runs/bar_bend
    input: data/meshes/bar.off
    neighborhoods: {K: 12}            # or {rings: 2} on a mesh
    poles: 10                          # inside poles (0 = none)
    refine: 0                          # rigidity iterations after the spectral solve (default 0; per frame 10)
    handles:
      - name: bottom                   # no motion: pinned
        box: {min: [-1, -1, -1], max: [1, 1, 0.2]}
      - name: top
        box: {min: [-1, -1, 3.8], max: [1, 1, 5]}
        motion: {axis: [0, 1, 0], angle: 120, center: [0, 0, 4], translate: [2.86, 0, -2.35]}

A group selects vertices by ``indices`` (inline list), ``indices_file``
(.npy or text, one index per entry), ``box`` ({min, max}; null or .inf for an
open side) or ``sphere`` ({center, radius}); several selectors in one group
are intersected.  Its targets are ``targets`` / ``targets_file`` (one 3D
point per selected vertex, in selection order, for index selections only) or
a rigid ``motion`` (rotation by ``angle`` degrees about ``axis`` through
``center``, then ``translate``); with neither, the group is pinned.
"""

import os
import time

import numpy as np

from ..core.deform import deformer as core
from ..core.deform.mesh import mesh_edges
from ..core.deform.metrics import edge_length_change, mesh_volume
from ..core.deform.options import OPTIONS, option_error
from ..core.steps import Step
from ..errors import ArtifactError, ConfigError
from ..io.digest import bytes_digest, file_digest, hasher
from ..io.hdf5 import read_artifact, read_provenance
from ..io.loaders import COORDINATE_HIGH
from ..io.mesh import geometry_bytes, read_geometry, write_geometry
from ..io.safety import check_target, same_file
from ..io.schema import SCHEMAS, decode_attr
from .config import check_section, config_hash, merge, read_yaml, schema_defaults, shown
from .report import Reporter
from .runner import output_lock
from .store import CheckpointStore, code_fingerprint, config_value

ARTIFACT = SCHEMAS["deform"].file

_NUMBER = (int, float)


def _option_entry(option):
    """The config schema entry (allowed types, default, help) of a deformation option row."""
    types = (int,) if option.kind == "int" else _NUMBER
    return types + ((type(None),) if option.optional else ()), option.default, option.doc


def _with_options(schema):
    """``schema`` with the entry of every deformation option (:mod:`sakecli.core.deform.options`) at its key."""
    for option in OPTIONS:
        node = schema
        *sections, name = option.key.split(".")
        for section in sections:
            node = node.setdefault(section, {})
        node[name] = _option_entry(option)
    return schema


#: the deform config's keys: the options of the numerical core come from its table of options
SCHEMA = _with_options(
    {
        "output": ((str,), None, "folder for deform.h5 and the deformed mesh (required)"),
        "input": ((str,), None, "mesh (.obj, .off, .ply) or point set (.npy, .ply) to deform (required)"),
        "mesh_out": ((str,), None, "file name of the deformed geometry inside output (default deformed.<ext>)"),
        "neighborhoods": {},
        "weights": {},
        "solve": {},
    }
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
    for option in OPTIONS:
        why = option_error(option, config_value(cfg, option.key), f"config key '{option.key}'")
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
        T = core.rigid_motion(V[idx], m["axis"], m["angle"], m["center"], m["translate"])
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
        T = core.rigid_motion(
            X,
            axis,
            (1 - s) * ma["angle"] + s * mb["angle"],
            (1 - s) * ma["center"] + s * mb["center"],
            (1 - s) * ma["translate"] + s * mb["translate"],
        )
    else:
        Ta = X if a[0] == "rest" else (core.rigid_motion(X, **a[1]) if a[0] == "motion" else a[1])
        Tb = X if b[0] == "rest" else (core.rigid_motion(X, **b[1]) if b[0] == "motion" else b[1])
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


#: the steps of `sake deform`, each with an artifact in the output folder; a step reruns when its resolved
#: parameters, its code or an input changed ("input" is the input file)
DEFORM_STAGES = (
    Step(
        "deform_neighborhoods",
        ("input",),
        ("neighborhoods.K", "neighborhoods.rings", "poles", "solve.seed"),
        (
            "sakecli.core.deform.deformer",
            "sakecli.core.deform.options",
            "sakecli.core.deform.neighborhoods",
            "sakecli.core.deform.poles",
            "sakecli.core.deform.mesh",
            "sakecli.core.graph",
            "sakecli.io.mesh",
            "sakecli.run.deform",
        ),
        "deform_neighborhoods",
    ),
    Step(
        "deform_spectral",
        ("deform_neighborhoods",),
        ("handles", "weights.handle", "weights.constraint", "weights.volume", "solve.tol"),
        (
            "sakecli.core.deform.deformer",
            "sakecli.core.deform.multilaplacian",
            "sakecli.core.deform.solve",
            "sakecli.core.deform.neighborhoods",
            "sakecli.core.assemble",
            "sakecli.core.kernels.assemble",
            "sakecli.core.local",
            "sakecli.core.kernels.local",
            "sakecli.core.solve",
            "sakecli.run.deform",
        ),
        "deform_spectral",
    ),
    Step(
        "deform",
        ("input", "deform_neighborhoods", "deform_spectral"),
        ("refine", "weights.bending", "mesh_out", "frames"),
        (
            "sakecli.core.deform.deformer",
            "sakecli.core.deform.options",
            "sakecli.core.deform.refine",
            "sakecli.core.deform.mesh",
            "sakecli.core.deform.metrics",
            "sakecli.io.mesh",
            "sakecli.run.deform",
        ),
        "deform",
    ),
)

#: deform config keys that change no result bit, with the reason
DEFORM_NEUTRAL = {
    "output": "where the artifacts go",
    "input": "its content is read through its fingerprint, an input of the steps",
}


def _recorded_mesh_file(path):
    """The ``mesh_file`` a deform.h5 records (None when there is no readable deform artifact)."""
    import h5py

    try:
        if read_provenance(path)["stage"] != "deform":
            return None
        with h5py.File(path, "r") as f:
            value = f.attrs.get("mesh_file")
    except (ArtifactError, OSError, KeyError):
        return None
    return value.decode() if isinstance(value, bytes) else value


def _recorded_mesh_digests(path):
    """The ``mesh_digests`` a deform.h5 records: file name (relative to output) -> digest of the bytes `sake
    deform` wrote there; None when the deform.h5 has no such record (written before it was kept) or there is
    no readable deform artifact."""
    import h5py

    try:
        if read_provenance(path)["stage"] != "deform":
            return None
        with h5py.File(path, "r") as f:
            value = f.attrs.get("mesh_digests")
    except (ArtifactError, OSError, KeyError):
        return None
    value = decode_attr(value) if value is not None else None
    return {str(k): str(v) for k, v in value.items()} if isinstance(value, dict) else None


def _ours(file, name, digests):
    """Whether the regular file ``file`` holds the bytes `sake deform` recorded writing at ``name``: its digest
    is the recorded one (a deform.h5 without digests, from before they were kept: the recorded name decides)."""
    if digests is None:
        return True
    return name in digests and file_digest(file) == digests[name]


def _recorded_frame_files(path):
    """The ``frames_written`` a deform.h5 records: every frame mesh `sake deform` wrote into its folder (empty
    when there is no readable deform artifact)."""
    import h5py

    try:
        if read_provenance(path)["stage"] != "deform":
            return []
        with h5py.File(path, "r") as f:
            value = f.attrs.get("frames_written")
    except (ArtifactError, OSError, KeyError):
        return []
    value = decode_attr(value) if value is not None else []
    return [str(v) for v in value] if isinstance(value, list) else []


def check_deform_outputs(cfg, paths, mesh_path, frame_paths=()):
    """Refuse, before anything is computed, outputs that are inputs or files sakecli did not write.

    ``paths`` are the artifacts of the deform steps, the last one deform.h5; an
    existing deformed mesh may be replaced only when that deform.h5 records it
    as its own: its name, and the digest of the bytes written there (a user's
    file put at that name is not ours, whatever its name).
    """
    protected = {cfg["input"]: "the input geometry (input)"}
    for g in cfg["handles"]:
        for key in ("indices_file", "targets_file"):
            if key in g:
                protected[g[key]] = f"a handle file ({key})"
    for path in paths:
        check_target(path, protected)
    path = paths[-1]
    for other, what in protected.items():
        if same_file(mesh_path, other):
            raise ArtifactError(
                f"'{mesh_path}' is {what}; sakecli never writes over its inputs: choose another mesh_out or output"
            )
    if os.path.lexists(mesh_path):
        if not os.path.isfile(mesh_path) or os.path.islink(mesh_path):
            raise ArtifactError(f"'{mesh_path}' exists and is not a regular file; choose another mesh_out")
        name = os.path.basename(mesh_path)
        if _recorded_mesh_file(path) != name or not _ours(mesh_path, name, _recorded_mesh_digests(path)):
            raise ArtifactError(
                f"'{mesh_path}' exists and was not written by `sake deform` into this folder; "
                f"sakecli never overwrites a file it did not write: move it away or choose "
                f"another mesh_out"
            )
    if frame_paths:
        folder = os.path.dirname(frame_paths[0])
        if os.path.lexists(folder) and (not os.path.isdir(folder) or os.path.islink(folder)):
            raise ArtifactError(f"'{folder}' exists and is not a folder; move it away (the frames' meshes go there)")
        recorded = set(_recorded_frame_files(path))
        digests = _recorded_mesh_digests(path)
        for frame in frame_paths:
            name = os.path.relpath(frame, os.path.dirname(path))
            if os.path.lexists(frame) and (
                name not in recorded
                or not os.path.isfile(frame)
                or os.path.islink(frame)
                or not _ours(frame, name, digests)
            ):
                raise ArtifactError(
                    f"'{frame}' exists and was not written by `sake deform` into this folder; "
                    f"sakecli never overwrites a file it did not write: move it away"
                )


class DeformRun(CheckpointStore):
    """The steps of one deform config (:data:`DEFORM_STAGES`), checkpointed by the embedding's runner.

    Not in the run cache: the deform step writes mesh files beside its
    artifact, which a restored artifact would not bring back.
    """

    def __init__(self, cfg, reporter=None):
        self.stages = DEFORM_STAGES if cfg["frames"] is None else DEFORM_FRAME_STAGES
        super().__init__(cfg, {s.name: s for s in self.stages}, reporter)
        self.use_cache = False
        self._geometry = None
        self._handles = None
        self._frame_targets = None
        self.frames_ran = None
        self.mesh_bytes = {}  # file name (relative to output) -> the bytes to write there, made by the last step

    def path(self, stage):
        """The artifact path of a step (given by name or as its :class:`sakecli.core.steps.Step`)."""
        return super().path(stage.name if isinstance(stage, Step) else stage)

    def geometry(self):
        """(V, F) of the input, checked together with the handles (no file is written before)."""
        if self._geometry is None:
            V, F = read_geometry(self.cfg["input"])
            if self.cfg["neighborhoods"]["rings"] is not None and F is None:
                raise ConfigError("neighborhoods.rings needs a mesh; the input is a point set: use neighborhoods.K")
            H, T, group = select_handles(V, self.cfg["handles"])
            V, H, T, F = core.check_inputs(V, H, T, F)
            self._geometry, self._handles = (V, F), (H, T, group)
        return self._geometry

    def handles(self):
        """(indices, targets, group) of the handle vertices."""
        self.geometry()
        return self._handles

    def frame_targets(self):
        """(frames, h, 3) handle targets of the frame sequence (``frames`` in the config), computed once."""
        if self._frame_targets is None:
            V, _ = self.geometry()
            H, _, group = self.handles()
            self._frame_targets = frame_targets(V, self.cfg, H, group)
        return self._frame_targets

    def frame_files(self):
        """The frames' mesh file names, relative to output: frames/<mesh_out stem>_0001.<ext>, ..."""
        stem, ext = os.path.splitext(self.resolved("mesh_out"))
        count = len(self.frame_targets())
        return [os.path.join(FRAME_FOLDER, f"{stem}_{f + 1:0{max(4, len(str(count)))}d}{ext}") for f in range(count)]

    def fingerprint(self):
        if self._fingerprint is None:
            self._fingerprint = file_digest(self.cfg["input"])
        return self._fingerprint

    def resolved(self, key):
        """A deform config key's value as its step uses it (the handles: the selected vertices and targets)."""
        if key == "handles":
            H, T, group = self.handles()
            h = hasher()
            for arr in (H, T, group):
                h.update(np.ascontiguousarray(arr).tobytes())
            return [h.hexdigest(), [g["name"] for g in self.cfg["handles"]]]
        if key == "mesh_out":
            return self.cfg["mesh_out"] or f"deformed{os.path.splitext(self.cfg['input'])[1].lower()}"
        if key == "frames":
            if self.cfg["frames"] is None:
                return None
            return [_digest(self.frame_targets()), self.frame_files()]
        value = config_value(self.cfg, key)
        if key == "neighborhoods.K" and value is None and self.cfg["neighborhoods"]["rings"] is None:
            return core.DEFAULT_K
        return value

    def run(self):
        """Run every step that is missing or stale. Returns [(step, 'ran' | 'skipped', seconds, reason)]."""
        for stage in self.stages:
            params = {key: self.resolved(key) for key in stage.params}
            inputs = {name: self._results.get(name) for name in stage.inputs}
            self.step(stage.name, params, inputs, getattr(self, f"_run_{stage.name}"))
        return [self.report[stage.name] for stage in self.stages]

    def rest(self):
        """The first step's result as :func:`sakecli.core.deform.deformer.deform_neighborhoods` returns it."""
        art = self._results["deform_neighborhoods"]
        return {
            **{name: art[name] for name in SCHEMAS["deform_neighborhoods"].required},
            "diag": art.attrs["diag"],
            "seconds": art.attrs["seconds"],
        }

    def spectral(self):
        """The second step's result as :func:`sakecli.core.deform.deformer.deform_spectral` returns it."""
        art = self._results["deform_spectral"]
        return {
            **{name: art[name] for name in SCHEMAS["deform_spectral"].required},
            **{key: art.attrs[key] for key in ("timings", "factorization", "diagnostics")},
        }

    def _run_deform_neighborhoods(self):
        V, F = self.geometry()
        nb = self.cfg["neighborhoods"]
        rest = core.deform_neighborhoods(V, F, nb["K"], nb["rings"], self.cfg["poles"], self.cfg["solve"]["seed"])
        m = rest["pole_ptr"].size - 1
        if self.cfg["poles"] and m < self.cfg["poles"]:
            self.reporter.log(f"  {m} of the {self.cfg['poles']} inside poles asked for passed the filters")
        datasets = {name: rest[name] for name in SCHEMAS["deform_neighborhoods"].required}
        return datasets, {"diag": float(rest["diag"]), "seconds": float(rest["seconds"])}

    def _run_deform_spectral(self):
        H, T, _ = self.handles()
        w = self.cfg["weights"]
        res = core.deform_spectral(
            self.rest(),
            H,
            T,
            w["handle"],
            w["constraint"],
            w["volume"],
            self.cfg["solve"]["seed"],
            self.cfg["solve"]["tol"],
        )
        datasets = {name: res[name] for name in SCHEMAS["deform_spectral"].required}
        diagnostics = {k: (v.item() if isinstance(v, np.generic) else v) for k, v in res["diagnostics"].items()}
        return datasets, {"timings": res["timings"], "factorization": res["factorization"], "diagnostics": diagnostics}

    def _run_deform(self):
        V, F = self.geometry()
        if self.cfg["frames"] is not None:
            return self._run_deform_frames(V, F)
        H, T, group = self.handles()
        rest, spectral = self.rest(), self.spectral()
        w = self.cfg["weights"]
        refine = self.cfg["refine"]
        final = core.deform_refine(
            rest, spectral, F, H, T, core.SINGLE_POSE_REFINE if refine is None else refine, w["volume"], w["bending"]
        )
        Z = core.in_input_frame(rest, final["positions"])
        info = core.deform_info(rest, spectral, final)
        datasets, attrs = _deform_result(self.cfg, V, F, H, T, group, Z, info)
        attrs["mesh_file"] = self.resolved("mesh_out")
        # the bytes of every mesh this step writes, made here so that deform.h5 records their digests
        self.mesh_bytes = {attrs["mesh_file"]: geometry_bytes(attrs["mesh_file"], Z, F)}
        attrs["mesh_digests"] = {name: bytes_digest(b) for name, b in self.mesh_bytes.items()}
        return datasets, attrs

    def _run_deform_frames(self, V, F):
        """The last step of a config with ``frames``: every frame, and as the pose (mesh_out) the last one's."""
        H, _, group = self.handles()
        rest = self.rest()
        frames, frame_attrs = self._run_frames(V, F, H, rest)
        T = frames["frame_targets"][-1]
        state = frames["frame_state"][-1]
        final = {
            "positions": state,
            "handle_residual": np.linalg.norm(state[H] - core._unit_frame(rest, T), axis=1),
            "seconds": float(np.sum(frames["frame_seconds"])),
        }
        info = core.warm_info(rest, final)
        info["timings"] = {"neighborhoods": rest["seconds"], "frames": final["seconds"]}
        info["iterations"] = 0  # no eigensolve of a single pose
        Z = frames["frame_positions"][-1]
        datasets, attrs = _deform_result(self.cfg, V, F, H, T, group, Z, info)
        datasets.update(frames)
        attrs.update(frame_attrs)
        attrs["mesh_file"] = self.resolved("mesh_out")
        # the bytes of every mesh this step writes, made here so that deform.h5 records their digests; the
        # frames of an earlier sequence keep their recorded digests, the reused ones too
        self.mesh_bytes = {attrs["mesh_file"]: geometry_bytes(attrs["mesh_file"], Z, F)}
        digests = _recorded_mesh_digests(self.path("deform")) or {}
        digests = {name: d for name, d in digests.items() if name in frame_attrs["frames_written"]}
        first = len(frame_attrs["frame_files"]) - self.frames_ran
        for f, name in enumerate(frame_attrs["frame_files"]):
            if f >= first or name not in digests:
                self.mesh_bytes[name] = geometry_bytes(name, frames["frame_positions"][f], F)
        attrs["mesh_digests"] = {**digests, **{name: bytes_digest(b) for name, b in self.mesh_bytes.items()}}
        return datasets, attrs

    def _frame_chain(self):
        """The hash of each frame: what its pose depends on (the rest shape, the options, its targets and the
        frame before it, from which it starts)."""
        options = {o.key: config_value(self.cfg, o.key) for o in OPTIONS}
        code = [code_fingerprint(DEFORM_STAGE[name]) for name in ("deform_spectral", "deform")]  # both starts
        h = config_hash(
            "deform_frames",
            options,
            code,
            {"deform_neighborhoods": self._results["deform_neighborhoods"].checksum},
            self.resolved("handles"),
        )
        chain = []
        for T in self.frame_targets():
            h = config_hash(h, _digest(T))
            chain.append(h)
        return chain

    def _previous_frames(self):
        """(hashes, datasets) of the frames of the deform.h5 in output, or ([], {}) when there is none."""
        try:
            old = read_artifact(self.path("deform"), "deform")
        except ArtifactError:
            return [], {}
        if "frame_state" not in old.datasets:
            return [], {}
        return list(old.attrs.get("frame_hashes", [])), old.datasets

    def _run_frames(self, V, F, H, rest):
        """Every frame's pose, reusing the leading frames of the previous deform.h5 whose hashes still match."""
        targets, chain = self.frame_targets(), self._frame_chain()
        old_hashes, old = self._previous_frames()
        reuse = 0
        while reuse < min(len(chain), len(old_hashes)) and chain[reuse] == old_hashes[reuse]:
            reuse += 1
        state = np.empty((len(chain),) + rest["P"].shape)
        seconds = np.zeros(len(chain))
        start = [""] * len(chain)
        if reuse:
            state[:reuse] = old["frame_state"][:reuse]
            seconds[:reuse] = old["frame_seconds"][:reuse]
            start[:reuse] = ["spectral" if s else "previous" for s in old["frame_start"][:reuse]]
        if reuse < len(chain):
            deformer = core.Deformer.from_rest(rest, H, F, **self.options())
            if reuse:  # resumed after the reused frames, as the uninterrupted sequence goes on
                deformer.resume(state[max(reuse - 2, 0) : reuse])
            for f in range(reuse, len(chain)):
                t0 = time.perf_counter()
                deformer.update(targets[f])
                state[f], seconds[f], start[f] = deformer.pose, time.perf_counter() - t0, deformer.info["start"]
        self.frames_ran = len(chain) - reuse
        if self.frames_ran:
            self.reporter.log(f"  frames: {self.frames_ran} computed, {reuse} reused")
        positions = np.stack([core.in_input_frame(rest, pose) for pose in state])
        residual = np.linalg.norm(positions[:, H] - targets, axis=2).max(axis=1) / rest["diag"]
        datasets = {
            "frame_positions": positions,
            "frame_state": state,
            "frame_targets": targets,
            "frame_residual": residual,
            "frame_seconds": seconds,
            "frame_start": np.array([s == "spectral" for s in start], np.int64),
        }
        written = set(_recorded_frame_files(self.path("deform"))) | set(self.frame_files())
        attrs = {
            "n_frames": len(chain),
            "frame_hashes": chain,
            "frame_files": self.frame_files(),
            "frames_written": sorted(written),
            "frames_ran": self.frames_ran,
        }
        if F is not None:
            edges = mesh_edges(F)
            attrs["frame_edge_length_rms"] = [edge_length_change(V, Z, edges) for Z in positions]
        return datasets, attrs

    def options(self):
        """The deformation options of the config, by their API names."""
        return {o.name: config_value(self.cfg, o.key) for o in OPTIONS}


def _digest(arr):
    """Hex digest of an array's bytes (for the hashes of the frames and their targets)."""
    h = hasher()
    h.update(np.ascontiguousarray(arr).tobytes())
    return h.hexdigest()


def _deform_result(cfg, V, F, H, T, group, Z, info):
    """Datasets and attributes of deform.h5."""
    res = info["handle_residual"]
    group_res = np.array([res[group == k].max() for k in range(len(cfg["handles"]))])
    datasets = {
        "positions": Z,
        "handle_indices": H,
        "handle_targets": T,
        "handle_group": group,
        "handle_residual": res,
        "group_residual": group_res,
        "poles": info["poles"],
        "rest_poles": info["rest_poles"],
    }
    if "eigenvalues" in info:  # a single pose's spectral solve (none with frames)
        datasets["eigenvalues"] = info["eigenvalues"]
    if cfg["refine"] and "spectral" in info:
        datasets["spectral_positions"] = info["spectral"]
        datasets["spectral_handle_residual"] = info["spectral_handle_residual"]
    attrs = {
        "n_vertices": int(V.shape[0]),
        "n_faces": 0 if F is None else int(F.shape[0]),
        "n_handles": int(H.size),
        "groups": [g["name"] for g in cfg["handles"]],
        "max_handle_residual": float(res.max()),
        "bbox_diagonal": float(info["diag"]),
        "n_poles": int(info["n_poles"]),
        "eigensolver_iterations": int(info["iterations"]),
        "timings": {k: float(v) for k, v in info["timings"].items()},
    }
    if F is not None:
        edges = mesh_edges(F)
        attrs["edge_length_rms"] = edge_length_change(V, Z, edges)
        v0 = mesh_volume(V, F)
        if abs(v0) > 0:
            attrs["volume_change"] = mesh_volume(Z, F) / v0 - 1.0
    return datasets, attrs


DEFORM_STAGE = {s.name: s for s in DEFORM_STAGES}

#: the steps of a config with ``frames``: the frame sequence needs no spectral solve of the pose of ``handles``
#: (its Deformer solves the spectral starts it takes), so the last step plays the frames from the first step's
#: neighborhoods and its pose, the one written as mesh_out, is the last frame's
DEFORM_FRAME_STAGES = (
    DEFORM_STAGE["deform_neighborhoods"],
    Step(
        "deform",
        ("input", "deform_neighborhoods"),
        DEFORM_STAGE["deform_spectral"].params + DEFORM_STAGE["deform"].params,
        tuple(dict.fromkeys(DEFORM_STAGE["deform_spectral"].code + DEFORM_STAGE["deform"].code)),
        "deform",
    ),
)


def _write_frames(out, art, F, ran, mesh_bytes):
    """Write the frames' meshes: the last ``ran`` frames (computed now) and any missing one (``mesh_bytes``:
    the bytes the last step made for them)."""
    files = list(art.attrs["frame_files"])
    os.makedirs(os.path.join(out, FRAME_FOLDER), exist_ok=True)
    first = len(files) - ran
    for f, name in enumerate(files):
        path = os.path.join(out, name)
        if f >= first or not os.path.exists(path):
            write_geometry(path, art["frame_positions"][f], F, data=mesh_bytes.get(name))


def run_deform(cfg, reporter=None):
    """Run the steps of a checked deform config that are missing or stale; write the deformed geometry.

    Returns
    -------
    dict with path, mesh_path, datasets, attrs, seconds, steps (list of (step, 'ran' | 'skipped',
    seconds, reason))
    """
    reporter = reporter or Reporter()
    if not reporter.quiet:
        from ..core.kernels.jit import announce_first_compile

        announce_first_compile(reporter.stream)
    start = time.perf_counter()
    run = DeformRun(cfg, reporter)
    out = cfg["output"]
    mesh_path = os.path.join(out, run.resolved("mesh_out"))
    frame_paths = [os.path.join(out, name) for name in run.frame_files()] if cfg["frames"] is not None else []
    check_deform_outputs(cfg, [run.path(stage) for stage in run.stages], mesh_path, frame_paths)
    V, F = run.geometry()
    H = run.handles()[0]
    reporter.log(
        f"  {V.shape[0]} vertices{'' if F is None else f', {F.shape[0]} triangles'}, {H.size} handles "
        f"in {len(cfg['handles'])} groups"
    )
    note = frames_size_note(len(frame_paths), V.shape[0], H.size) if frame_paths else None
    if note:
        reporter.log(note)
    with output_lock(out):
        check_deform_outputs(cfg, [run.path(stage) for stage in run.stages], mesh_path, frame_paths)
        steps = run.run()
        art = run._results["deform"]
        mesh_path = os.path.join(out, art.attrs["mesh_file"])
        if steps[-1][1] == "ran" or not os.path.exists(mesh_path):
            write_geometry(mesh_path, art["positions"], F, data=run.mesh_bytes.get(art.attrs["mesh_file"]))
        if "frame_positions" in art.datasets:
            _write_frames(out, art, F, run.frames_ran if steps[-1][1] == "ran" else 0, run.mesh_bytes)
    return {
        "path": run.path(run.stages[-1]),
        "mesh_path": mesh_path,
        "datasets": art.datasets,
        "attrs": art.attrs,
        "seconds": time.perf_counter() - start,
        "steps": steps,
        "frames_ran": run.frames_ran if steps[-1][1] == "ran" else 0,
    }


__all__ = ["SCHEMA", "load_deform_config", "validate_deform", "select_handles", "run_deform"]
