"""``sake view RUN``: the page of a run folder or an artifact, with what the run holds (colours, neighbourhoods, images, the deformation)."""

import os

import numpy as np

from ..errors import ArtifactError, SakeError
from .deform_view import deform_frames_view, deform_view
from .view import view


def _artifact_of(path):
    """(embedding.h5 or deform.h5 path, stage) of a run folder or an artifact."""
    from ..io.hdf5 import read_provenance

    if os.path.isdir(path):
        for name, stage in (("embedding.h5", "solve"), ("deform.h5", "deform")):
            if os.path.isfile(os.path.join(path, name)):
                return os.path.join(path, name), stage
        raise SakeError(
            f"'{path}' holds neither embedding.h5 nor deform.h5: give a run folder after `sake run` "
            f"or `sake deform`, or one of those files"
        )
    if not os.path.exists(path):
        raise SakeError(f"'{path}' does not exist")
    stage = read_provenance(path)["stage"]
    if stage not in ("solve", "deform"):
        raise ArtifactError(
            f"'{path}' is a '{stage}' artifact; `sake view` shows embedding.h5 or deform.h5 (or their run folder)"
        )
    return path, stage


def view_path(path, color=None, max_points=None):
    """The view of a run folder or artifact (embedding.h5 or deform.h5).

    Parameters
    ----------
    path : str
    color : str, optional: truth, truth[j], distortion, mds_residual, relative_position_error,
        component, or a .npy/.csv/.txt file of one value per point
    max_points : int, optional (default :data:`MAX_POINTS`)

    Returns
    -------
    ViewFigure, and the files it read (list of str)
    """
    from ..io.hdf5 import read_result

    art_path, stage = _artifact_of(path)
    folder = os.path.dirname(os.path.abspath(art_path))
    if stage == "deform":
        if color is not None:
            raise SakeError("--color applies to embeddings; a deformation view colours its handles by group")
        return _deform_of_artifact(read_result(art_path, stage), folder), [art_path]
    sol = read_result(art_path, stage)
    Z = np.asarray(sol.Z)
    n = Z.shape[0]
    fit = _graph_and_neighbourhoods(folder, sol)
    colors = _artifact_colors(sol, fit)
    key, user = _resolve_color(color, colors, n)
    if user is not None:
        colors = {key: user, **colors}
    neighbors, note = _run_neighbourhoods(sol, fit)
    names = (
        [s.decode("utf-8", "replace") if isinstance(s, bytes) else str(s) for s in sol.names]
        if sol.has("names")
        else None
    )
    images = _run_images(sol, names)
    checks = {k[len("check_") :]: v for k, v in sol.attrs().items() if k.startswith("check_")}
    checks.update({k: getattr(sol, k) for k in ("spectral_gap", "affine_error", "rigid_error") if sol.has(k)})
    checks["ambiguity"] = sol.selection_ambiguity
    run = os.path.basename(folder)
    title = f"{run}: {n:,} points in {Z.shape[1]}-D" + (
        f", {sol.landmarks:,} landmarks" if sol.has("landmarks") else ""
    )
    notes = [note] if note else []
    if images is None and names is not None and sol.image_folder:
        notes.append(f"no thumbnails: the image folder '{sol.image_folder}' is gone or changed")
    outlier = _outlier_rows(sol, fit)
    if outlier is not None and outlier.any():
        colors["outlier"] = outlier.astype(float)
        notes.append(
            f"{int(outlier.sum()):,} points lie off the manifold and were left out of the fit (graph.outliers): "
            f"colour 'outlier' shows them"
        )
    drawn = np.flatnonzero(np.isfinite(Z).all(axis=1))
    if drawn.size < n:  # the outliers' rows of graph.outliers = nan: no coordinate to draw
        notes.append(f"{n - drawn.size:,} rows without a coordinate (NaN: outliers, graph.outliers = nan) not drawn")
        Z, colors, names, images, art_distortion, neighbors = _only_rows(
            drawn, Z, colors, names, images, sol.distortion, neighbors
        )
    else:
        art_distortion = sol.distortion
    fig = view(
        Z,
        images=images,
        color=key,
        names=names,
        distortion=art_distortion,
        neighbors=neighbors,
        colors=colors,
        checks=checks,
        title=title,
        notes=notes,
        max_points=max_points,
    )
    return fig, [art_path]


def _outlier_rows(sol, fit):
    """(rows of Z,) bool: the rows the graph left out as outliers (graph.h5 'outlier'), or None."""
    if fit is None or not fit[0].has("outlier"):
        return None
    g = fit[0]
    flags = np.asarray(g.outlier) > 0
    if g.has("landmark_rows"):  # one flag per landmark row
        full = np.zeros(int(g.n_data), bool)
        full[np.asarray(g.landmark_rows, np.int64)] = flags
        flags = full
    return flags[np.asarray(sol.input_rows, np.int64)]


def _only_rows(rows, Z, colors, names, images, distortion, neighbors):
    """What :func:`view` is given, cut down to ``rows`` of Z (neighbourhoods renumbered, -1 for the others)."""
    number = np.full(Z.shape[0], -1, np.int64)
    number[rows] = np.arange(rows.size)
    if neighbors is not None:
        neighbors = np.where(neighbors[rows] >= 0, number[np.maximum(neighbors[rows], 0)], -1)
    return (
        Z[rows],
        {key: np.asarray(value)[rows] for key, value in colors.items()},
        None if names is None else [names[i] for i in rows],
        None if images is None else [images[i] for i in rows],
        np.asarray(distortion)[rows],
        neighbors,
    )


def _artifact_colors(sol, fit):
    """Colour options of an embedding: every truth column, the per-point datasets, the component."""
    colors = {}
    if sol.has("truth"):
        U = np.asarray(sol.truth, float).reshape(sol.truth.shape[0], -1)
        for j in range(U.shape[1]):
            colors[f"truth[{j}]"] = U[:, j]
    for key in ("distortion", "mds_residual", "relative_position_error"):
        colors[key] = np.asarray(getattr(sol, key), float)
    labels = _component_labels(sol, fit)
    if labels is not None:
        colors["component"] = labels
    return colors


def _resolve_color(color, colors, n):
    """(colour key, values read from a user file or None) for --color."""
    if color is None:
        return ("truth[0]" if "truth[0]" in colors else "distortion"), None
    if color == "truth":
        color = "truth[0]"
    if color in colors:
        return color, None
    ext = os.path.splitext(color)[1].lower()
    if ext in (".npy", ".csv", ".txt") or os.path.isfile(color):
        return os.path.basename(color), _read_values(color, n)
    raise SakeError(
        f"--color '{color}': no such colour; choose one of {', '.join(colors)} or a .npy/.csv/.txt "
        f"file with one value per point"
    )


def _read_values(path, n):
    """One float per point from a .npy or text file (a clear error otherwise)."""
    if not os.path.isfile(path):
        raise SakeError(f"--color file '{path}' does not exist")
    try:
        v = (
            np.load(path, allow_pickle=False)
            if path.lower().endswith(".npy")
            else np.loadtxt(path, delimiter="," if path.lower().endswith(".csv") else None, ndmin=1)
        )
        v = np.asarray(v, dtype=float)
    except (OSError, ValueError, EOFError) as exc:
        raise SakeError(f"--color file '{path}' cannot be read as numbers: {exc}") from None
    if v.ndim == 2 and v.shape[1] == 1:
        v = v[:, 0]
    if v.ndim != 1 or v.shape[0] != n:
        raise SakeError(f"--color file '{path}' holds shape {v.shape}; it needs one value per point ({n})")
    return v


def _graph_and_neighbourhoods(folder, sol):
    """(graph, neighborhoods) results of the run when they are the ones the embedding was built from, or None."""
    from ..io.hdf5 import read_result

    found = []
    for stage, name in (("graph", "graph.h5"), ("neighborhoods", "neighborhoods.h5")):
        path = os.path.join(folder, name)
        if not os.path.isfile(path):
            return None
        found.append(read_result(path, stage))
        if found[-1].checksum not in sol.artifact.provenance["inputs"].values():
            return None
    return tuple(found)


def _component_labels(sol, fit):
    if fit is None or fit[0].has("landmark_rows"):
        return None
    g = fit[0]
    inverse = np.asarray(g.inverse, np.int64)[sol.input_rows]
    return np.where(inverse >= 0, np.asarray(g.labels, float)[inverse], -1.0)  # -1: left out (an outlier)


def _run_neighbourhoods(sol, fit):
    """(n_rows, K + 1) neighbourhoods in Z's rows (-1 at placed points), and a note when there are none."""
    if fit is None:
        return None, "no neighbourhoods: graph.h5 / neighborhoods.h5 are missing or not this embedding's"
    g, index = fit[0], np.asarray(fit[1].index, np.int64)
    input_rows = np.asarray(sol.input_rows, np.int64)
    n_input = int(g.n_data if g.has("n_data") else g.n_input)
    z_row = np.full(n_input, -1, np.int64)
    z_row[input_rows] = np.arange(input_rows.size)
    base = np.asarray(g.landmark_rows, np.int64) if g.has("landmark_rows") else None
    members = z_row[
        np.asarray(g.unique_rows, np.int64)[index]
    ]  # (m, K + 1): Z rows of each distinct point's neighbourhood
    of_input = np.full(n_input, -1, np.int64)  # the distinct point of each input row
    if base is None:
        of_input = np.asarray(g.inverse, np.int64)
    else:
        of_input[base] = g.inverse
    u = of_input[input_rows]
    out = np.where(u[:, None] >= 0, members[np.maximum(u, 0)], -1)
    out[:, 0] = np.arange(input_rows.size)  # a placed point has only itself
    note = None
    if base is not None:
        note = (
            f"landmark run: clicking one of the {base.size:,} landmarks highlights its neighbourhood; the "
            f"other points were placed from the landmarks and have none"
        )
    return out, note


def _run_images(sol, names):
    """The image files of an image run, when its folder still holds them."""
    from .plot import artifact_images

    if names is None or artifact_images(sol) is None:
        return None
    return [os.path.join(sol.image_folder, name) for name in names]


def _deform_of_artifact(res, folder):
    """The page of a deform.h5 (its :class:`sakecli.core.deform.results.DeformResult`), the rest shape from
    the folder's deform_neighborhoods.h5."""
    from ..io.hdf5 import read_result
    from ..io.mesh import read_geometry

    V = np.asarray(res.positions, float)
    path = os.path.join(folder, "deform_neighborhoods.h5")
    if not os.path.isfile(path):
        raise SakeError(f"'{path}' is missing: `sake view` takes the rest shape from it; rerun `sake deform`")
    nb = read_result(path, "deform_neighborhoods")
    rest = np.asarray(nb.P, float)[: V.shape[0]] * float(nb.diag) + np.asarray(nb.centre, float)
    faces = None
    if res.n_faces and res.mesh_file and os.path.isfile(os.path.join(folder, res.mesh_file)):
        _, faces = read_geometry(os.path.join(folder, res.mesh_file))
    groups = list(res.groups or [])
    if res.frames:
        frames = np.asarray(res.frame_positions, float)
        residual = np.nan if res.frame_residual is None else np.asarray(res.frame_residual, float)
        title = (
            f"{os.path.basename(folder)}: {V.shape[0]:,} {'vertices' if faces is not None else 'points'}, "
            f"{len(frames)} frames, max handle residual {np.max(residual):.1e}"
        )
        return deform_frames_view(rest, frames, faces, res.handle_indices, res.handle_group, groups, title)
    title = (
        f"{os.path.basename(folder)}: {V.shape[0]:,} {'vertices' if faces is not None else 'points'}, "
        f"max handle residual {res.max_handle_residual:.1e}"
    )
    return deform_view(rest, V, faces, res.handle_indices, res.handle_group, groups, title)


def check_html_output(out, inputs=()):
    """Refuse an output that is not .html, is an input, or is a file sakecli did not write."""
    from ..io.safety import check_target

    if os.path.splitext(out)[1].lower() not in (".html", ".htm"):
        raise SakeError(f"-o '{out}': `sake view` writes an HTML page; give a file name ending in .html")
    check_target(out, {p: "an input of the view" for p in inputs})


def write_view(path, out=None, color=None, max_points=None):
    """`sake view`: write the page of a run folder or artifact; returns the page's path.

    Everything is read and checked before the page is written; the page replaces only a page
    sakecli wrote, never an input or another file.
    """
    art_path, _ = _artifact_of(path)
    out = out or os.path.join(os.path.dirname(os.path.abspath(art_path)), "view.html")
    check_html_output(out, (art_path, color if color and os.path.isfile(color) else None))
    fig, _ = view_path(art_path, color, max_points)
    return fig.save(out)
