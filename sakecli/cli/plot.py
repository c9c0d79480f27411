"""Drawing for `sake plot` and the figure driver (matplotlib, Agg backend, deterministic output).

Everything here takes arrays and matplotlib axes, except :func:`plot_artifact`,
which reads one artifact (embedding.h5, transform.h5 or deform.h5) and writes
one PNG.  Output is deterministic: no random state, fixed sizes and DPI, and
no time stamp in the PNG metadata.
"""

import os

import numpy as np

from ..errors import ArtifactError, SakeError
from ..extras import require

#: sequential colour map for ground-truth coordinates and diagnostics
CMAP = "viridis"
#: PNG resolution of every figure
DPI = 110
#: colours of handle groups (pinned groups grey-blue, moved ones red)
PINNED_COLOR = "#1f77b4"
MOVED_COLOR = "#d62728"
COLORS = ("truth", "mds_residual", "relative_position_error")


def pyplot():
    """matplotlib.pyplot on the Agg backend (no display needed)."""
    matplotlib = require("matplotlib", "plot", "sake plot")
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def save(fig, path):
    """Write a figure without time-stamped metadata, through a temporary file, and close it.

    The format follows the extension (PNG without one); a PNG carries the text
    chunk :data:`sakecli.io.safety.PNG_MARKER`, by which ``sake plot`` knows
    the files it may replace.  A folder that cannot be written is a clear error.
    """
    from ..io.safety import PNG_MARKER, open_temp

    tmp = None
    kind = os.path.splitext(path)[1][1:].lower() or "png"
    metadata = {"Software": None, **(dict([PNG_MARKER]) if kind == "png" else {})}
    try:
        os.makedirs(os.path.dirname(os.path.abspath(path)) or ".", exist_ok=True)
        fd, tmp = open_temp(path)
        with open(fd, "wb") as fh:
            fig.savefig(fh, dpi=DPI, metadata=metadata, format=kind)
        os.replace(tmp, path)
    except OSError as exc:
        raise SakeError(f"cannot write '{path}': {exc.strerror or exc}; choose a writable place with -o") from None
    finally:
        pyplot().close(fig)
        if tmp is not None and os.path.lexists(tmp):
            os.remove(tmp)
    return path


def check_png_output(out, protected=None):
    """Refuse a PNG output that is not a .png name, is an input, or is a file ``sake plot`` did not write.

    Parameters
    ----------
    out : str
    protected : dict path -> description, optional
        The inputs of the plot and of the run it draws (a folder: every file in it).

    Raises
    ------
    SakeError (through :func:`sakecli.io.safety.check_target`, the file-safety rule of every writer)
    """
    from ..io.safety import check_target, is_sakecli_png

    if os.path.splitext(out)[1].lower() != ".png":
        raise SakeError(f"-o '{out}': `sake plot` writes PNG images; give a file name ending in .png")
    check_target(out, protected, owned=is_sakecli_png, foreign="is not a figure that `sake plot` wrote")


def plot_inputs(path, res, rest=None):
    """{path: description} of the files a plot of ``res`` (a typed result) must never write over.

    The artifact, the ``--rest`` geometry, and what the run read: the image
    folder of an embedding of images, the new points of a transform.h5.
    """
    protected = {path: "the artifact drawn", rest: "the --rest input"}
    if res.step == "solve" and res.image_folder:  # embeddings of images only
        protected[res.image_folder] = "the run's image folder"
    if res.step == "transform" and res.data:
        protected[res.data] = "the transform's new points"
    return {p: what for p, what in protected.items() if p}


def color_values(U, n):
    """One colour value per point from ground truth U: its first coordinate (zeros without truth).

    Parameters
    ----------
    U : (n, d') array or None
    n : int

    Returns
    -------
    (n,) float array
    """
    if U is None:
        return np.zeros(n)
    U = np.asarray(U, float)
    return U[:, 0] if U.ndim == 2 else U


def _limits(ax, P):
    lo, hi = P.min(axis=0), P.max(axis=0)
    centre, half = 0.5 * (lo + hi), 0.5 * max(float(np.max(hi - lo)), 1e-12) * 1.05
    for setter, c in zip((ax.set_xlim, ax.set_ylim, getattr(ax, "set_zlim", None)), centre):
        if setter is not None:
            setter(c - half, c + half)


def scatter_points(ax, P, c, title=None, s=4, cmap=CMAP, vmin=None, vmax=None, equal=True):
    """Scatter points of dimension 1, 2 or 3 coloured by c.

    1-D points are drawn against the colour value (x = coordinate, y = c), so
    a correct 1-D parameterization shows as a monotone curve.

    Parameters
    ----------
    ax : matplotlib axes (3-D axes for 3-D points)
    P : (n, 1), (n, 2) or (n, 3) array
    c : (n,) colour values
    """
    P = np.asarray(P, float)
    if P.ndim == 1:
        P = P[:, None]
    kw = dict(c=c, s=s, cmap=cmap, vmin=vmin, vmax=vmax, linewidths=0)
    if P.shape[1] == 1:
        ax.scatter(P[:, 0], c, **kw)
        ax.set_xlabel("embedding")
        ax.set_ylabel("truth")
    elif P.shape[1] == 2:
        ax.scatter(P[:, 0], P[:, 1], **kw)
        if equal:
            ax.set_aspect("equal", adjustable="datalim")
    else:
        ax.scatter(P[:, 0], P[:, 1], P[:, 2], depthshade=False, **kw)
        _limits(ax, P[:, :3])
        ax.set_box_aspect((1, 1, 1))
    if P.shape[1] <= 2:
        ax.set_xticks([])
        ax.set_yticks([])
    else:
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_zticks([])
    if title:
        ax.set_title(title, fontsize=8)


def add_axes(fig, grid, pos, dim):
    """Axes at grid position ``pos`` (a SubplotSpec index), 3-D when dim >= 3."""
    return fig.add_subplot(grid[pos], projection="3d") if dim >= 3 else fig.add_subplot(grid[pos])


def thumbnails(ax, Z, images, picks, zoom=0.35, color=MOVED_COLOR):
    """Place image thumbnails next to their points of a 2-D embedding and mark the points.

    Parameters
    ----------
    ax : 2-D axes already holding the embedding
    Z : (n, 2) embedding
    images : callable i -> (h, w) or (h, w, 3) array in [0, 1]
    picks : (p,) int indices of the points to show
    """
    from matplotlib.offsetbox import AnnotationBbox, OffsetImage

    Z = np.asarray(Z, float)
    ax.scatter(Z[picks, 0], Z[picks, 1], s=14, c=color, zorder=3, linewidths=0)
    centre = Z.mean(axis=0)
    span = np.ptp(Z, axis=0).max()
    for i in picks:
        img = images(int(i))
        box = OffsetImage(img, zoom=zoom, cmap="gray" if img.ndim == 2 else None)
        # push the thumbnail outwards from the centre so it does not hide the cloud
        out = Z[i] - centre
        out = out / max(np.linalg.norm(out), 1e-12) * 0.12 * span
        ab = AnnotationBbox(
            box,
            tuple(Z[i]),
            xybox=tuple(Z[i] + out),
            xycoords="data",
            pad=0.1,
            arrowprops=dict(arrowstyle="-", color=color, lw=0.5),
            frameon=True,
        )
        ax.add_artist(ab)
    lo, hi = Z.min(axis=0) - 0.3 * span, Z.max(axis=0) + 0.3 * span
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])


def spread_picks(Z, count):
    """Indices of ``count`` points spread over Z (farthest-point sampling from the first point).

    Parameters
    ----------
    Z : (n, d) array
    count : int

    Returns
    -------
    (min(count, n),) int64
    """
    Z = np.asarray(Z, float)
    count = min(count, Z.shape[0])
    picks = [int(np.argmin(Z[:, 0]))]
    dist = np.linalg.norm(Z - Z[picks[0]], axis=1)
    for _ in range(count - 1):
        j = int(np.argmax(dist))
        picks.append(j)
        dist = np.minimum(dist, np.linalg.norm(Z - Z[j], axis=1))
    return np.asarray(picks, np.int64)


def _shade(V, F, elev, azim):
    """Lambert shade (in [0.3, 1]) of each triangle, lit from above the camera."""
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    e, a = np.radians(elev + 25.0), np.radians(azim + 20.0)
    light = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    return 0.3 + 0.7 * np.abs(n @ light)


def stripe_colors(V, F, up=2, count=12, colors=((0.80, 0.82, 0.88), (0.55, 0.60, 0.72))):
    """Per-triangle colours in ``count`` angular stripes about the ``up`` axis of the rest shape V.

    Drawn on the rest shape and carried to the deformed one, they show twists.

    Returns
    -------
    (f, 3) RGB
    """
    V = np.asarray(V, float)
    c = V[np.asarray(F)].mean(axis=1)
    a, b = [k for k in range(3) if k != up]
    centre = V.mean(axis=0)
    angle = np.arctan2(c[:, b] - centre[b], c[:, a] - centre[a])
    band = np.floor((angle + np.pi) / (2 * np.pi) * count).astype(np.int64) % 2
    return np.asarray(colors, float)[band]


def view_transform(V, up="z"):
    """Reorder coordinates so that ``up`` is matplotlib's z axis.

    Parameters
    ----------
    V : (n, 3)
    up : 'x', 'y' or 'z'
    """
    order = {"z": [0, 1, 2], "y": [2, 0, 1], "x": [1, 2, 0]}[up]
    return np.asarray(V, float)[:, order]


def render_geometry(
    ax,
    V,
    F=None,
    handles=None,
    handle_colors=None,
    base_color=(0.80, 0.82, 0.88),
    title=None,
    limits=None,
    elev=15,
    azim=-60,
    point_size=1.0,
    max_faces=None,
    face_colors=None,
):
    """Draw a shaded triangle mesh (or a point set when F is None) with handle vertices marked.

    Parameters
    ----------
    ax : 3-D axes
    V : (n, 3) vertices (already in view coordinates, z up)
    F : (f, 3) triangles or None
    handles : (h,) int vertex indices to mark
    handle_colors : (h,) colours of the markers
    limits : (P,) points whose bounding cube fixes the axes (so before/after panels match)
    max_faces : int, draw at most this many triangles (evenly strided) to bound the drawing time
    face_colors : (f, 3) RGB per triangle before shading (default base_color)
    """
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    V = np.asarray(V, float)
    if F is not None and len(F):
        F = np.asarray(F, np.int64)
        base = np.asarray(base_color, float)[None, :] if face_colors is None else np.asarray(face_colors, float)
        if max_faces is not None and F.shape[0] > max_faces:
            step = int(np.ceil(F.shape[0] / max_faces))
            F = F[::step]
            base = base if base.shape[0] == 1 else base[::step]
        shade = _shade(V, F, elev, azim)
        colors = np.clip(base * shade[:, None], 0, 1)
        poly = Poly3DCollection(V[F], facecolors=colors, edgecolors="none", linewidths=0)
        ax.add_collection3d(poly)
    else:
        ax.scatter(V[:, 0], V[:, 1], V[:, 2], s=point_size, c=[base_color], depthshade=False, linewidths=0)
    if handles is not None and len(handles):
        H = V[np.asarray(handles)]
        ax.scatter(
            H[:, 0],
            H[:, 1],
            H[:, 2],
            s=3,
            c=handle_colors if handle_colors is not None else MOVED_COLOR,
            depthshade=False,
            linewidths=0,
            zorder=5,
        )
    _limits(ax, V if limits is None else np.asarray(limits, float))
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=elev, azim=azim)
    ax.set_axis_off()
    if title:
        ax.set_title(title, fontsize=8)


def handle_colors(handle_group, moved_groups):
    """Marker colour per handle: red for vertices of moved groups, blue for pinned ones."""
    moved = np.isin(np.asarray(handle_group), np.asarray(list(moved_groups), dtype=np.int64))
    return np.where(moved, MOVED_COLOR, PINNED_COLOR)


def moved_groups(rest, handle_indices, handle_targets, handle_group, tol=1e-9):
    """Groups whose targets differ from their rest positions (the others are pinned)."""
    rest = np.asarray(rest, float)
    shift = np.linalg.norm(np.asarray(handle_targets) - rest[np.asarray(handle_indices)], axis=1)
    scale = max(float(np.ptp(rest, axis=0).max()), 1e-300)
    return sorted({int(g) for g, s in zip(handle_group, shift) if s > tol * scale})


def deform_figure(
    rest,
    deformed,
    faces,
    handle_indices,
    handle_group,
    handle_targets,
    titles=("before", "after"),
    up="z",
    suptitle=None,
    elev=15,
    azim=-60,
    max_faces=None,
):
    """Before/after panels of a deformation with the handles marked.

    Parameters
    ----------
    rest : (n, 3) or None (only the deformed shape is drawn)
    deformed : (n, 3)
    faces : (f, 3) or None
    handle_indices, handle_group : (h,) int
    handle_targets : (h, 3)

    Returns
    -------
    matplotlib Figure
    """
    plt = pyplot()
    panels = [(rest, titles[0])] if rest is not None else []
    panels.append((deformed, titles[1]))
    fig = plt.figure(figsize=(3.2 * len(panels), 3.6))
    moved = (
        moved_groups(rest, handle_indices, handle_targets, handle_group)
        if rest is not None
        else sorted(set(np.asarray(handle_group).tolist()))
    )
    colors = handle_colors(handle_group, moved)
    allp = np.vstack([view_transform(P, up) for P, _ in panels])
    for k, (P, title) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), k + 1, projection="3d")
        render_geometry(
            ax,
            view_transform(P, up),
            faces,
            handle_indices,
            colors,
            title=title,
            limits=allp,
            elev=elev,
            azim=azim,
            max_faces=max_faces,
        )
    if suptitle:
        fig.suptitle(suptitle, fontsize=9)
    fig.tight_layout()
    return fig


def embedding_figure(Z, c, title=None, colorbar_label=None):
    """One embedding coloured by c, with a colour bar.

    Parameters
    ----------
    Z : (n, d) embedding (d = 1, 2 or 3; higher d shows the first three coordinates)
    c : (n,) colour values
    """
    plt = pyplot()
    Z = np.asarray(Z, float)
    d = min(Z.shape[1], 3)
    fig = plt.figure(figsize=(5.0, 4.2))
    ax = fig.add_subplot(111, projection="3d") if d >= 3 else fig.add_subplot(111)
    if d == 1:
        ax.scatter(Z[:, 0], c, c=c, s=5, cmap=CMAP, linewidths=0)
        ax.set_xlabel("Z[:, 0]")
        ax.set_ylabel(colorbar_label or "")
    else:
        scatter_points(ax, Z[:, :d], c, s=5)
    sm = plt.cm.ScalarMappable(cmap=CMAP, norm=plt.Normalize(float(np.min(c)), float(np.max(c))))
    fig.colorbar(sm, ax=ax, label=colorbar_label, shrink=0.8)
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    return fig


def _read_any(path):
    """The typed result of the embedding.h5, transform.h5 or deform.h5 at ``path``."""
    from ..io.hdf5 import read_provenance, read_result

    if not os.path.exists(path):
        raise SakeError(f"'{path}' does not exist")
    stage = read_provenance(path)["stage"]
    if stage not in ("solve", "transform", "deform"):
        raise ArtifactError(
            f"'{path}' is a '{stage}' artifact; `sake plot` draws embedding.h5 (solve), transform.h5 or deform.h5"
        )
    return read_result(path, stage)


def plot_artifact(path, out=None, color="truth", rest=None):
    """Draw one artifact into a PNG: an embedding coloured by truth or a diagnostic, or a deformation.

    Parameters
    ----------
    path : str, embedding.h5, transform.h5 or deform.h5
    out : str, PNG path (default: the artifact's path with .png)
    color : 'truth', 'mds_residual' or 'relative_position_error' (embeddings)
    rest : str, optional, the deformation's input mesh or point set, drawn as 'before'

    Returns
    -------
    str, the PNG written
    """
    if color not in COLORS:
        raise SakeError(f"unknown colour '{color}'; choose one of {', '.join(COLORS)}")
    out = out or os.path.splitext(path)[0] + ".png"
    res = _read_any(path)
    check_png_output(out, plot_inputs(path, res, rest))
    if res.step == "deform":
        return save(_deform_figure_of(res, path, rest), out)
    if color == "truth":
        c, label = truth_or_distortion(res)
    else:
        if not res.has(color):
            raise SakeError(
                f"'{path}' has no '{color}' dataset; colour by one of "
                f"{', '.join(k for k in COLORS if k == 'truth' or res.has(k))}"
            )
        c, label = np.asarray(getattr(res, color), float), color
    parts = [os.path.basename(os.path.dirname(os.path.abspath(path))) + "/" + os.path.basename(path)]
    for key in ("affine_error", "rigid_error"):
        if res.has(key):
            parts.append(f"{key} {getattr(res, key):.2e}")
    fig = embedding_figure(res.Z, c, parts[0] + "\n" + "  ".join(parts[1:]), label)
    images = artifact_images(res)
    if images is not None and res.Z.shape[1] == 2:
        thumbnails(fig.axes[0], res.Z, images, spread_picks(res.Z, min(THUMBNAILS, res.Z.shape[0])), zoom=0.5)
    return save(fig, out)


#: thumbnails drawn by `sake plot` on an embedding of images
THUMBNAILS = 12


def truth_or_distortion(res):
    """Colour values and label for an embedding or a transform (its typed result): ground truth when stored,
    else the local distortion.

    Without truth the points are coloured by ``relative_position_error`` (how far
    each neighbourhood's embedded shape is from its local unfolding), or by
    ``mds_residual`` for a transform.h5.
    """
    n = res.shape_of("Z")[0]
    if res.has("truth"):
        return color_values(res.truth, n), "truth[:, 0]"
    for key in ("relative_position_error", "mds_residual"):
        if res.has(key):
            return np.asarray(getattr(res, key), float), f"{key} (no ground truth)"
    return np.zeros(n), "no ground truth"


def artifact_images(res, size=48):
    """i -> thumbnail of the i-th embedded image, when the run (a solve result) embedded an image folder still
    on disk; else None."""
    folder = res.image_folder if res.step == "solve" else None
    if not folder or not res.has("names") or not os.path.isdir(folder):
        return None
    names = [n.decode() if isinstance(n, bytes) else str(n) for n in res.names]
    if not all(os.path.isfile(os.path.join(folder, n)) for n in names):
        return None
    return lambda i: thumbnail(os.path.join(folder, names[i]), size)


def thumbnail(path, size):
    """An image file as floats in [0, 1], subsampled to about ``size`` pixels on its longer side."""
    import imageio.v3 as iio

    img = np.asarray(iio.imread(path), float)
    if img.max() > 1.0:
        img = img / 255.0
    step = max(1, int(np.ceil(max(img.shape[:2]) / size)))
    return img[::step, ::step]


def _deform_figure_of(res, path, rest_path):
    """The figure of a deform.h5 (its typed result), the rest shape from ``rest_path`` when given."""
    from ..io.mesh import read_geometry

    folder = os.path.dirname(os.path.abspath(path))
    Z = res.positions
    faces = None
    if res.mesh_file and os.path.exists(os.path.join(folder, res.mesh_file)):
        _, faces = read_geometry(os.path.join(folder, res.mesh_file))
    rest = None
    if rest_path is not None:
        rest, rest_faces = read_geometry(rest_path)
        if rest.shape != Z.shape:
            raise SakeError(
                f"'{rest_path}' has {rest.shape[0]} points; the deformation has {Z.shape[0]}: give "
                f"the input the deformation was computed from"
            )
        faces = rest_faces if rest_faces is not None else faces
    title = f"{os.path.basename(folder)}: max handle residual {res.max_handle_residual:.1e}"
    return deform_figure(
        rest, Z, faces, res.handle_indices, res.handle_group, res.handle_targets, suptitle=title, max_faces=60000
    )
