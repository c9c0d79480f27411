"""``sake transform``: new points placed into a fitted run without recomputing it.

`transform` places new points into a fitted run without recomputing it: it
reads the run's verified artifacts (graph.h5, neighborhoods.h5, embedding.h5,
all of which must be fresh for the config) and the training data, and writes
one HDF5 file of the new coordinates.
"""

import os

import numpy as np

from ..core.quality import affine_error
from ..core.steps import STEP_NAMES
from ..core.transform import transform_points
from ..errors import ArtifactError, DataError
from ..io.hdf5 import read_provenance, write_artifact
from ..io.loaders import load_data
from ..io.safety import check_target
from .runner import output_lock, recall


def _new_data(path):
    """Dataset of new points (one or more): a file (.npy, .csv, .h5 with X and optional U, .mat) or a folder
    of images."""
    if os.path.isdir(path):
        return load_data({"images": path}, min_points=1)
    return load_data({"path": path, "dataset": None, "truth": None, "variable": None}, min_points=1)


def check_transform_output(run, out_path, data_path, config_path=None):
    """Refuse an output that is an input, an artifact of the run, the config, or anything but a transform.h5.

    Raises
    ------
    ArtifactError, before anything is computed or written
    """
    protected = {
        data_path: "the new points (--data)"
        if not os.path.isdir(data_path)
        else "the folder of the new images (--data)"
    }
    if config_path:
        protected[config_path] = "the config file"
    protected.update({path: "the training data of the run" for path in run.input_files()})
    protected.update({run.path(stage): f"the run's {os.path.basename(run.path(stage))}" for stage in STEP_NAMES})
    check_target(out_path, protected)
    if os.path.lexists(out_path) and _stage_of(out_path) not in ("transform", None):
        raise ArtifactError(
            f"'{out_path}' is a sakecli artifact of another stage, not a transform output; choose another -o"
        )


def _stage_of(path):
    """The stage that wrote an artifact, or None when it is too damaged to say."""
    try:
        return read_provenance(path)["stage"]
    except ArtifactError:
        return None


def fitted(run):
    """The fitted state a transform needs, from a run's fresh artifacts.

    Returns
    -------
    dict with X (m, D) distinct training points (projected when the graph stage denoised them), graph
    (CSR), Z (m, d) their coordinates, k, K, truth (m, d') or None, patch (points per patch new points are
    projected onto, 0: none), checksums {stage: checksum}, and known: (X rows, Z rows) of every embedded
    input row after a landmark run or where the points were projected, None otherwise
    """
    state, reason = run.status("solve")
    if state != "fresh":
        raise ArtifactError(
            f"the fitted embedding of this config is {state} ({reason}); run `sake run CONFIG` before `sake transform`"
        )
    g = run.load("graph")
    if g.precomputed:
        raise DataError(
            "sake transform places new points by their coordinates, and this run embedded a distance graph "
            "(graph.metric: precomputed); place new rows from their distances to the training rows with "
            "sakecli.SAKE(metric='precomputed').fit(...).transform(...)"
        )
    nb = run.load("neighborhoods")
    emb = run.load("solve")
    rows = g.unique_rows
    ds = run.dataset()
    return {
        "X": g.points(ds.X),  # the points the fit measured lengths on
        "graph": g.proximity_graph,
        "Z": emb.Z[rows],
        "k": int(g.k),
        "K": int(nb.K),
        "truth": None if ds.U is None else np.asarray(ds.U, float)[rows],
        "patch": int(g.placement_patch or 0),
        "principal": (g.principal_mean, g.principal_basis) if g.has("principal_basis") else None,
        "known": (ds.X[emb.input_rows], emb.Z) if emb.has("landmark_rows") or g.has("denoised") else None,
        "checksums": {s: run.load(s).checksum for s in ("graph", "neighborhoods", "solve")},
    }


def transform_file(cfg, data_path, out_path, reporter=None, config_path=None):
    """Embed the points of ``data_path`` into the fitted run of ``cfg`` and write ``out_path``.

    ``out_path`` must not be an input (the new points, the training data,
    ``config_path``), an artifact of the run, or a file sakecli did not write.  The run folder is locked
    meanwhile, as by every `sake` that works in it (:func:`sakecli.run.runner.output_lock`).

    Returns
    -------
    (path, datasets, attrs)
    """
    from ..core.graph import NearestIndex

    with output_lock(cfg["output"]):  # no `sake run` rewrites the fitted run while it is read
        run = recall(cfg, reporter)
        check_transform_output(run, out_path, data_path, config_path)
        fit = fitted(run)
        new = _new_data(data_path)
        X_new = new.X
        width = fit["X"].shape[1] if fit["principal"] is None else fit["principal"][0].size
        if X_new.shape[1] != width:
            raise DataError(
                f"'{data_path}' has {X_new.shape[1]} coordinates per point but the run was fitted on {width}"
            )
        nbrs = NearestIndex(fit["X"], threads=1)  # the placement splits the queries over its threads
        try:
            res = transform_points(
                X_new,
                fit["X"],
                fit["graph"],
                fit["Z"],
                nbrs,
                fit["k"],
                fit["K"],
                cfg["dim"],
                cfg["local"]["correction"],
                cfg["local"]["chunk_size"],
                smooth=cfg["local"]["smooth"],
                patch=fit["patch"],
                known=fit["known"],
                principal=fit["principal"],
            )
        except ValueError as exc:
            raise DataError(str(exc)) from None
        datasets = {
            "Z": res["Z"],
            "neighbors": res["neighbors"],
            "weights": res["weights"],
            "mds_residual": res["mds_residual"],
            "snapped": res["snapped"].astype(np.int8),
        }
        attrs = {
            "n_points": int(X_new.shape[0]),
            "n_snapped": int(res["snapped"].sum()),
            "k": fit["k"],
            "K": fit["K"],
            "run": os.path.abspath(cfg["output"]),
            "data": os.path.abspath(data_path),
        }
        if new.U is not None and fit["truth"] is not None and new.U.shape[1] == fit["truth"].shape[1]:
            # the affine frame fitted on the training points, applied to the new ones
            A = np.column_stack([fit["Z"], np.ones(fit["Z"].shape[0])])
            B = np.linalg.lstsq(A, fit["truth"], rcond=None)[0]
            U = np.asarray(new.U, float)
            pred = np.column_stack([res["Z"], np.ones(res["Z"].shape[0])]) @ B
            datasets["truth"] = U
            attrs["affine_error_training_frame"] = float(np.linalg.norm(pred - U) / np.linalg.norm(U - U.mean(0)))
            attrs["affine_error"] = affine_error(res["Z"], U)
        inputs = {"data": new.fingerprint, **fit["checksums"]}
        write_artifact(out_path, "transform", datasets, attrs, run.config_hash("solve"), inputs)
        return out_path, datasets, attrs


__all__ = ["fitted", "transform_file"]
