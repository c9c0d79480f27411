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
from ..core.deform import inputs as deform_inputs
from ..core.deform import steps as deform_steps
from ..core.deform.mesh import mesh_edges
from ..core.deform.metrics import edge_length_change, mesh_volume
from ..core.steps import Step
from ..errors import ArtifactError, ConfigError
from ..io.digest import bytes_digest, file_digest, hasher
from ..io.hdf5 import read_result
from ..io.mesh import geometry_bytes, read_geometry, write_geometry
from ..io.schema import SCHEMAS
from ..params import DEFORM_PARAMS, DeformOptions
from .config import config_hash
from .deform_config import (
    FRAME_FOLDER,
    SCHEMA,
    frame_targets,
    frames_size_note,
    load_deform_config,
    select_handles,
    validate_deform,
)
from .deform_outputs import (
    check_deform_outputs,
    recorded_frame_files,
    recorded_mesh_digests,
)
from .report import Reporter
from .runner import output_lock, rolled_back_on_error
from .store import CheckpointStore, code_fingerprint, config_value

ARTIFACT = SCHEMAS["deform"].file


#: the steps of `sake deform`, each with an artifact in the output folder; a step reruns when its resolved
#: parameters, its code or an input changed ("input" is the input file)
DEFORM_STAGES = (
    Step(
        "deform_neighborhoods",
        ("input",),
        ("neighborhoods.K", "neighborhoods.rings", "poles", "solve.seed"),
        (
            "sakecli.core.deform.deformer",
            "sakecli.core.deform.steps",
            "sakecli.core.deform.inputs",
            "sakecli.core.deform.neighborhoods",
            "sakecli.core.deform.poles",
            "sakecli.core.deform.mesh",
            "sakecli.core.graph",
            "sakecli.io.mesh",
            "sakecli.run.deform",
            "sakecli.run.deform_config",
        ),
        "deform_neighborhoods",
    ),
    Step(
        "deform_spectral",
        ("deform_neighborhoods",),
        ("handles", "weights.handle", "weights.constraint", "weights.volume", "solve.tol"),
        (
            "sakecli.core.deform.deformer",
            "sakecli.core.deform.steps",
            "sakecli.core.deform.inputs",
            "sakecli.core.deform.multilaplacian",
            "sakecli.core.deform.solve",
            "sakecli.core.deform.neighborhoods",
            "sakecli.core.assemble",
            "sakecli.core.kernels.assemble",
            "sakecli.core.local",
            "sakecli.core.kernels.local",
            "sakecli.core.solve",
            "sakecli.run.deform",
            "sakecli.run.deform_config",
        ),
        "deform_spectral",
    ),
    Step(
        "deform",
        ("input", "deform_neighborhoods", "deform_spectral"),
        ("refine", "weights.bending", "mesh_out", "frames"),
        (
            "sakecli.core.deform.deformer",
            "sakecli.core.deform.steps",
            "sakecli.core.deform.inputs",
            "sakecli.core.deform.refine",
            "sakecli.core.deform.mesh",
            "sakecli.core.deform.metrics",
            "sakecli.io.mesh",
            "sakecli.run.deform",
            "sakecli.run.deform_config",
        ),
        "deform",
    ),
)

#: deform config keys that change no result bit, with the reason
DEFORM_NEUTRAL = {
    "output": "where the artifacts go",
    "input": "its content is read through its fingerprint, an input of the steps",
}


class DeformRun(CheckpointStore):
    """The steps of one deform config (:data:`DEFORM_STAGES`), checkpointed by the embedding's runner.

    Each step calls the core's chain (:mod:`sakecli.core.deform.deformer` and its steps, what
    :func:`sakecli.deform` and :class:`sakecli.Deformer` run) with the config's :class:`DeformOptions`.

    Every step of a single pose is in the run cache (:mod:`sakecli.run.cache`): going back to earlier
    handles or weights restores their artifacts, and the deformed mesh is written again from the restored
    deform.h5.  The last step of a frame sequence is not: it keeps the frames it can reuse itself, and the
    frame meshes it records as written are those of this folder's history, not of the cached run's.
    """

    def __init__(self, cfg, reporter=None):
        self.stages = DEFORM_STAGES if cfg["frames"] is None else DEFORM_FRAME_STAGES
        super().__init__(cfg, {s.name: s for s in self.stages}, reporter)
        self._geometry = None
        self._handles = None
        self._frame_targets = None
        self.frames_ran = None
        self.mesh_bytes = {}  # file name (relative to output) -> the bytes to write there, made by the last step

    def cached(self, name):
        """The run cache keeps every step but the last one of a frame sequence (see the class docstring)."""
        return self.use_cache and (name != "deform" or self.cfg["frames"] is None)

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
            V, H, T, F = deform_inputs.check_inputs(V, H, T, F)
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
        if key == "neighborhoods.K":
            return deform_steps.nearest_count(self.options())
        return config_value(self.cfg, key)

    def run(self):
        """Run every step that is missing or stale. Returns [(step, 'ran' | 'skipped' | 'restored', seconds,
        reason)]."""
        for stage in self.stages:
            params = {key: self.resolved(key) for key in stage.params}
            inputs = {name: self._results.get(name) for name in stage.inputs}
            self.step(stage.name, params, inputs, getattr(self, f"_run_{stage.name}"))
        return [self.report[stage.name] for stage in self.stages]

    def rest(self):
        """The first step's result as :func:`sakecli.core.deform.steps.deform_neighborhoods` returns it."""
        return self._results["deform_neighborhoods"].as_dict()

    def spectral(self):
        """The second step's result as :func:`sakecli.core.deform.steps.deform_spectral` returns it."""
        return self._results["deform_spectral"].as_dict()

    def _run_deform_neighborhoods(self):
        V, F = self.geometry()
        rest = deform_steps.deform_neighborhoods(V, F, self.options())
        m = rest["pole_ptr"].size - 1
        if self.cfg["poles"] and m < self.cfg["poles"]:
            self.reporter.log(f"  {m} of the {self.cfg['poles']} inside poles asked for passed the filters")
        datasets = {name: rest[name] for name in SCHEMAS["deform_neighborhoods"].required}
        return datasets, {"diag": float(rest["diag"]), "seconds": float(rest["seconds"])}

    def _run_deform_spectral(self):
        H, T, _ = self.handles()
        res = deform_steps.deform_spectral(self.rest(), H, T, self.options())
        datasets = {name: res[name] for name in SCHEMAS["deform_spectral"].required}
        diagnostics = {k: (v.item() if isinstance(v, np.generic) else v) for k, v in res["diagnostics"].items()}
        return datasets, {"timings": res["timings"], "factorization": res["factorization"], "diagnostics": diagnostics}

    def _run_deform(self):
        V, F = self.geometry()
        if self.cfg["frames"] is not None:
            return self._run_deform_frames(V, F)
        H, T, group = self.handles()
        rest, spectral = self.rest(), self.spectral()
        # the last step of sakecli.deform's pose (core.deform_pose), from the checkpointed spectral pose
        options = self.options()
        final, info = core.finish_pose(rest, spectral, F, H, T, core.pose_iterations(options), options)
        Z = deform_steps.in_input_frame(rest, final["positions"])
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
            "handle_residual": np.linalg.norm(state[H] - deform_steps.unit_frame(rest, T), axis=1),
            "seconds": float(np.sum(frames["frame_seconds"])),
        }
        info = deform_steps.warm_info(rest, final)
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
        digests = recorded_mesh_digests(self.path("deform")) or {}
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
        options = self.options().values()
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
        """(hashes, its DeformResult) of the frames of the deform.h5 in output, or ([], None) when there is none."""
        try:
            old = read_result(self.path("deform"), "deform")
        except ArtifactError:
            return [], None
        if not old.has("frame_state"):
            return [], None
        return list(old.frame_hashes or []), old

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
            state[:reuse] = old.frame_state[:reuse]
            seconds[:reuse] = old.frame_seconds[:reuse]
            start[:reuse] = ["spectral" if s else "previous" for s in old.frame_start[:reuse]]
        if reuse < len(chain):
            deformer = core.Deformer(rest, H, F, self.options())  # the chain of sakecli.Deformer
            if reuse:  # resumed after the reused frames, as the uninterrupted sequence goes on
                deformer.resume(state[max(reuse - 2, 0) : reuse])
            for f in range(reuse, len(chain)):
                t0 = time.perf_counter()
                deformer.update(targets[f])
                state[f], seconds[f], start[f] = deformer.pose, time.perf_counter() - t0, deformer.info["start"]
        self.frames_ran = len(chain) - reuse
        if self.frames_ran:
            self.reporter.log(f"  frames: {self.frames_ran} computed, {reuse} reused")
        positions = np.stack([deform_steps.in_input_frame(rest, pose) for pose in state])
        residual = np.linalg.norm(positions[:, H] - targets, axis=2).max(axis=1) / rest["diag"]
        datasets = {
            "frame_positions": positions,
            "frame_state": state,
            "frame_targets": targets,
            "frame_residual": residual,
            "frame_seconds": seconds,
            "frame_start": np.array([s == "spectral" for s in start], np.int64),
        }
        written = set(recorded_frame_files(self.path("deform"))) | set(self.frame_files())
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
        """The config's :class:`DeformOptions` (its values checked by the config's validation, by the rows that
        check the API's)."""
        return DeformOptions.from_values({p.key: config_value(self.cfg, p.key) for p in DEFORM_PARAMS})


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


def _write_frames(out, res, F, ran, mesh_bytes):
    """Write the frames' meshes of ``res`` (the deform step's result): the last ``ran`` frames (computed now)
    and any missing one (``mesh_bytes``: the bytes the last step made for them)."""
    files = list(res.frame_files)
    os.makedirs(os.path.join(out, FRAME_FOLDER), exist_ok=True)
    first = len(files) - ran
    for f, name in enumerate(files):
        path = os.path.join(out, name)
        if f >= first or not os.path.exists(path):
            write_geometry(path, res.frame_positions[f], F, data=mesh_bytes.get(name))


def _restored_mesh_written(mesh_path, res, F):
    """Write the mesh of a deform.h5 the run cache restored; whether its bytes are the ones it records."""
    data = geometry_bytes(mesh_path, res.positions, F)
    if bytes_digest(data) != (res.mesh_digests or {}).get(res.mesh_file):
        return False
    write_geometry(mesh_path, res.positions, F, data=data)
    return True


def run_deform(cfg, reporter=None):
    """Run the steps of a checked deform config that are missing or stale; write the deformed geometry.

    Returns
    -------
    dict with path, mesh_path, result (the deform step's :class:`sakecli.core.deform.results.DeformResult`),
    seconds, steps (list of (step, 'ran' | 'skipped' | 'restored', seconds, reason)), frames_ran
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
        # as the embedding's runs: a run that ends in an error puts back what it had replaced
        with rolled_back_on_error([run.path(stage) for stage in run.stages] + [mesh_path, *frame_paths]):
            steps = run.run()
            res = run.load("deform")
            mesh_path = os.path.join(out, res.mesh_file)
            if steps[-1][1] == "restored" and not _restored_mesh_written(mesh_path, res, F):
                # the cached deform.h5 records bytes this environment writes otherwise (a new mesh library):
                # compute the step, so that the artifact records the mesh written beside it
                run.force.add("deform")
                steps = steps[:-1] + run.run()[-1:]
                res = run.load("deform")
            if steps[-1][1] == "ran" or not os.path.exists(mesh_path):
                write_geometry(mesh_path, res.positions, F, data=run.mesh_bytes.get(res.mesh_file))
            if res.frames:
                _write_frames(out, res, F, run.frames_ran if steps[-1][1] == "ran" else 0, run.mesh_bytes)
    return {
        "path": run.path(run.stages[-1]),
        "mesh_path": mesh_path,
        "result": res,
        "seconds": time.perf_counter() - start,
        "steps": steps,
        "frames_ran": run.frames_ran if steps[-1][1] == "ran" else 0,
    }


__all__ = ["SCHEMA", "load_deform_config", "validate_deform", "select_handles", "run_deform"]
