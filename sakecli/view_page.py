"""Interactive views for `sake view` and :func:`sakecli.view`: one self-contained HTML page.

The page is drawn by plotly (WebGL traces: ``scattergl`` in 2-D, ``scatter3d`` in 3-D) with
plotly.js inlined, so it opens from disk with no network and no server.  Around the figure the page
adds what plotly's own hover labels cannot hold: a panel with the hovered point's index, name,
coordinates, self-check distortion and image thumbnail; a colour selector over every per-point
dataset; the self-check's figures; and a click handler that highlights the clicked point's geodesic
neighbourhood (the K + 1 members ``neighborhoods.h5`` holds).

:func:`view` and :func:`deform_view` take arrays and return a :class:`ViewFigure` (a plotly
``Figure``: it displays inline in Jupyter; ``save(path)`` writes the page); :func:`view_path`
reads a run folder or an artifact for the command line.
"""

import base64
import gzip
import html
import io
import json
import math
import os

import numpy as np

from .errors import ArtifactError, SakeError
from .extras import require

go = require("plotly.graph_objects", "view", "sake view")

#: points a page draws in 2-D and in 3-D; above, a uniform random subset of this many is drawn and the
#: page says so.  Measured (benchmarks/results/view.md, headless Chromium, software WebGL): 2-D pages
#: of 250,000 points get ready in about 7 s and 21 MB, 1,000,000 drawn in 34 s and 110 MB; 3-D
#: (scatter3d) takes 3-4 times as long as 2-D for the same points
MAX_POINTS = {2: 250_000, 3: 100_000}
#: total size of the thumbnails' text in a page (bytes): thumbnails shrink, then thin out, to fit
THUMBNAIL_BUDGET = 8 * 2**20
#: thumbnails' longer side (pixels) before they shrink to the budget, and the smallest they shrink to
THUMBNAIL_SIDE = 64
THUMBNAIL_MIN_SIDE = 16
#: the self-check calls a point's map folded when s_min / s_max < FOLD_RATIO; then max |log s| is at
#: least log(1 / FOLD_RATIO) / 2, so every folded point is at or above this per-point distortion
FLAG_DISTORTION = math.log(2.0) / 2
COLORSCALE = "Viridis"
#: the colour keys of an embedding.h5 (besides truth[j] and a file of values)
ARTIFACT_COLORS = ("truth", "distortion", "mds_residual", "relative_position_error", "component")
#: first bytes of every page: the marker that lets `sake view` replace a page it wrote, and only that
from .artifacts import PAGE_HEAD  # noqa: E402 (the page's first line; sakecli.artifacts knows it as the marker)

#: rings of the marked (folded or distorted) points and of a clicked neighbourhood (WebGL draws an open
#: symbol in its marker colour)
FLAG_COLOR = "#d62728"
HIGHLIGHT_COLOR = "#000000"
HANDLE_COLORS = ("#d62728", "#1f77b4", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b")


class ViewFigure(go.Figure):
    """A plotly ``Figure`` with the data of the page around it; ``save(path)`` writes that page."""

    def __init__(self, *args, page_data=None, **kwargs):
        super().__init__(*args, **kwargs)
        self._page_data = page_data or {}

    def page(self):
        """The self-contained HTML page (str)."""
        return page_html(self, self._page_data)

    def save(self, path):
        """Write the page to ``path`` (through a temporary file); returns the path."""
        from .artifacts import check_target, open_temp

        tmp = None
        try:
            os.makedirs(os.path.dirname(os.path.abspath(path)) or ".", exist_ok=True)
            fd, tmp = open_temp(path)
            with open(fd, "w", encoding="utf-8") as fh:
                fh.write(self.page())
            check_target(path)  # nothing foreign appeared at the name meanwhile
            os.replace(tmp, path)
        except OSError as exc:
            raise SakeError(f"cannot write '{path}': {exc.strerror or exc}; choose a writable place with -o") from None
        finally:
            if tmp is not None and os.path.lexists(tmp):
                os.remove(tmp)
        return path


# ---------------------------------------------------------------------------------------------------
# arrays in, figure out


def _b64(arr, dtype):
    return base64.b64encode(np.ascontiguousarray(arr, dtype=dtype).tobytes()).decode("ascii")


def _gz64(arr, dtype):
    return base64.b64encode(gzip.compress(np.ascontiguousarray(arr, dtype=dtype).tobytes(), 6, mtime=0)).decode("ascii")


def _column(values, n, what):
    values = np.asarray(values, dtype=float).reshape(-1) if values is not None else None
    if values is not None and values.shape[0] != n:
        raise ValueError(f"{what} has {values.shape[0]} values; the embedding has {n} points")
    return values


def shown_rows(P, max_points):
    """The rows a page draws, in Morton (Z-curve) order: all, or a uniform random subset (seed 0).

    Neighbouring points get nearby numbers, so the neighbourhoods' indices compress about twice
    as well (100,000 points, K = 16: 2.1 MB gzipped against 4.7 MB in random order).
    """
    n = P.shape[0]
    rows = np.arange(n) if n <= max_points else np.sort(np.random.default_rng(0).choice(n, max_points, replace=False))
    Q = P[rows]
    span = max(float(np.ptp(Q, axis=0).max()), 1e-300)
    q = np.minimum((Q - Q.min(axis=0)) / span * 1024, 1023).astype(np.uint64)
    code = np.zeros(rows.size, np.uint64)
    for bit in range(10):
        for j in range(Q.shape[1]):
            code |= ((q[:, j] >> np.uint64(bit)) & np.uint64(1)) << np.uint64(bit * Q.shape[1] + j)
    return rows[np.argsort(code, kind="stable")]


def _neighbour_rows(neighbors, rows, n):
    """Neighbourhoods in the numbering of the drawn rows (-1: a member that is not drawn or none)."""
    nb = np.asarray(neighbors, dtype=np.int64)
    if nb.ndim != 2 or nb.shape[0] != n:
        raise ValueError(f"neighbors must be (n, K + 1) = ({n}, K + 1), got {nb.shape}")
    pos = np.full(n + 1, -1, np.int64)  # pos[-1] = -1 keeps a missing member missing
    pos[rows] = np.arange(rows.size)
    return pos[np.where((nb >= 0) & (nb < n), nb, -1)[rows]]


def view(
    Z,
    images=None,
    color=None,
    names=None,
    distortion=None,
    neighbors=None,
    colors=None,
    checks=None,
    title=None,
    notes=(),
    max_points=None,
    thumbnail_budget=THUMBNAIL_BUDGET,
):
    """An interactive view of an embedding (2-D or 3-D; WebGL).

    Parameters
    ----------
    Z : (n, d) array, or a fitted :class:`sakecli.SAKE` (its ``embedding_``, ``distortion_``,
        ``check_``, ``mds_residual_``, ``relative_position_error_`` and ``component_labels_``)
    images : sequence of n images ((h, w) or (h, w, 3) arrays) or image file paths, optional
    color : (n,) values, or the name of one of ``colors`` (default: the first of ``colors``)
    names : sequence of n str, optional (image file names)
    distortion : (n,) per-point self-check distortion, optional: points at or above
        :data:`FLAG_DISTORTION` are marked (every folded point is)
    neighbors : (n, K + 1) int, optional, each row's neighbourhood (column 0 the point, -1 none):
        clicking a point highlights it
    colors : dict name -> (n,) values, optional: the page's colour selector offers each
    checks : dict, optional, self-check figures (``SAKE.check_``; failures listed)
    title : str, optional
    notes : sequence of str, lines shown above the figure
    max_points : int, optional, points drawn (above: a random subset, said on the page; default
        :data:`MAX_POINTS` of the dimension)
    thumbnail_budget : int, bytes of thumbnails in the page at most

    Returns
    -------
    ViewFigure
    """
    if hasattr(Z, "embedding_"):
        return _view_of_estimator(
            Z,
            images=images,
            color=color,
            names=names,
            neighbors=neighbors,
            colors=colors,
            title=title,
            notes=notes,
            max_points=max_points,
            thumbnail_budget=thumbnail_budget,
        )
    Z = np.asarray(Z, dtype=float)
    if Z.ndim != 2 or Z.shape[0] < 1 or not 1 <= Z.shape[1]:
        raise ValueError(f"Z must be an (n, d) array of coordinates, got shape {Z.shape}")
    if not np.all(np.isfinite(Z)):
        raise ValueError("Z holds NaN or infinite coordinates")
    n, d = Z.shape
    notes = list(notes)
    if d > 3:
        notes.append(f"the first 3 of {d} coordinates are drawn")
    P = np.hstack([Z[:, :3], np.zeros((n, max(0, 2 - d)))])
    colors = {k: _column(v, n, f"colour '{k}'") for k, v in dict(colors or {}).items()}
    distortion = _column(distortion, n, "distortion")
    if distortion is not None and "distortion" not in colors:
        colors["distortion"] = distortion
    if color is not None and not isinstance(color, str):
        colors = {"colour": _column(color, n, "color"), **colors}
        color = "colour"
    if not colors:
        colors["coordinate 0"] = P[:, 0]
    if color is None:
        color = next(iter(colors))
    if color not in colors:
        raise ValueError(f"color '{color}' is none of the colours given: {', '.join(colors)}")
    if names is not None and len(names) != n:
        raise ValueError(f"names has {len(names)} entries; the embedding has {n} points")
    if images is not None and len(images) != n:
        raise ValueError(f"images has {len(images)} entries; the embedding has {n} points")
    max_points = int(max_points or MAX_POINTS[P.shape[1]])
    rows = shown_rows(P, max_points)
    if rows.size < n:
        notes.append(
            f"{rows.size:,} of {n:,} points drawn (a uniform random subset: a page holds at most "
            f"{max_points:,}); hover, colours and neighbourhoods are those of the drawn points"
        )
    data = {
        "n": n,
        "dim": P.shape[1],
        "shown": int(rows.size),
        "color": color,
        "notes": notes,
        "rows": _b64(rows, "<i4"),
        "colors": {k: _b64(v[rows], "<f4") for k, v in colors.items()},
        "names": [str(names[i]) for i in rows] if names is not None else None,
        "checks": _checks_table(checks),
    }
    marked = np.flatnonzero(distortion[rows] >= FLAG_DISTORTION) if distortion is not None else np.zeros(0, int)
    data["marked"] = _b64(marked, "<i4")
    if neighbors is not None:
        nb = _neighbour_rows(neighbors, rows, n)
        data["neighbors"] = _gz64(nb, "<i4")
        data["K"] = int(nb.shape[1] - 1)
    if images is not None:
        data["thumbnails"], note = thumbnails([images[i] for i in rows], thumbnail_budget)
        notes.append(note)
    fig = ViewFigure(page_data=data)
    _embedding_traces(fig, P[rows], colors[color][rows], color, marked, distortion is not None)
    fig.update_layout(
        title=dict(text=html.escape(title or "SAKE embedding"), x=0.01),
        template="plotly_white",
        margin=dict(l=10, r=10, t=40, b=10),
        legend=dict(orientation="h", x=0.35, y=1.0, yanchor="bottom"),
        uirevision="sake",
        hovermode="closest",
        dragmode="orbit" if P.shape[1] == 3 else "pan",
    )
    if P.shape[1] == 2:
        fig.update_yaxes(scaleanchor="x", scaleratio=1)
    else:
        fig.update_layout(scene=dict(aspectmode="data"))
    return fig


def _embedding_traces(fig, P, c, label, marked, has_distortion):
    """Trace 0 the points (coloured), 1 the marked points, 2 the highlighted neighbourhood."""
    three = P.shape[1] == 3
    kind = go.Scatter3d if three else go.Scattergl
    xyz = lambda Q: dict(
        x=Q[:, 0].astype("f4"),
        y=Q[:, 1].astype("f4"),  # noqa: E731
        **({"z": Q[:, 2].astype("f4")} if three else {}),
    )
    coords = "x %{x:.4g}<br>y %{y:.4g}" + ("<br>z %{z:.4g}" if three else "")
    size = 3 if three else 4
    fig.add_trace(
        kind(
            mode="markers",
            name=f"points ({P.shape[0]:,})",
            **xyz(P),
            marker=dict(
                size=size,
                color=c.astype("f4"),
                colorscale=COLORSCALE,
                showscale=True,
                colorbar=dict(title=dict(text=html.escape(label)), thickness=14),
            ),
            hovertemplate=coords + "<extra></extra>",
        )
    )
    fig.add_trace(
        kind(
            mode="markers",
            name=f"folded or distorted ({marked.size:,})",
            **xyz(P[marked]),
            marker=dict(size=size + 5, color=FLAG_COLOR, symbol="circle-open"),
            visible=True if has_distortion else "legendonly",
            hovertemplate=coords + "<extra>flagged</extra>",
        )
    )
    fig.add_trace(
        kind(
            mode="markers",
            name="neighbourhood (click a point)",
            **xyz(P[:0]),
            marker=dict(size=size + 7, color=HIGHLIGHT_COLOR, symbol="circle-open"),
            hovertemplate=coords + "<extra>neighbour</extra>",
        )
    )


def _checks_table(checks):
    """Rows (figure, value, limit, failed) of the self-check and its failure messages, for the panel."""
    if not checks:
        return None
    from .core.selfcheck import CHECKS

    rows = []
    for name, limit, _ in CHECKS:
        value = checks.get(name)
        if value is None or not np.isfinite(float(value)):
            continue
        rows.append([name, float(value), float(limit), bool(float(value) > limit)])
    extra = [
        [k, float(v)]
        for k, v in checks.items()
        if k in ("spectral_gap", "affine_error", "rigid_error") and v is not None
    ]
    return {"rows": rows, "extra": extra, "failures": [str(f) for f in checks.get("failures") or []]}


def _view_of_estimator(model, **kwargs):
    """:func:`view` of a fitted :class:`sakecli.SAKE` from its fitted attributes."""
    colors = dict(kwargs.pop("colors") or {})
    for key in ("mds_residual", "relative_position_error", "component_labels"):
        values = getattr(model, key + "_", None)
        if values is not None:
            colors.setdefault(key, values)
    return view(
        model.embedding_,
        distortion=getattr(model, "distortion_", None),
        colors=colors,
        checks={**getattr(model, "check_", {}), "spectral_gap": getattr(model, "spectral_gap_", None)},
        **kwargs,
    )


# ---------------------------------------------------------------------------------------------------
# thumbnails


def _image_array(image):
    """An image (array or file path) as uint8, (h, w) or (h, w, 3)."""
    if isinstance(image, (str, os.PathLike)):
        import imageio.v3 as iio

        image = iio.imread(image)
    img = np.asarray(image)
    if img.dtype != np.uint8:
        img = img.astype(float)
        hi = float(np.nanmax(img)) if img.size else 1.0
        img = np.clip(np.nan_to_num(img) * (255.0 / hi if hi > 1.0 else 255.0), 0, 255).astype(np.uint8)
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[:, :, :3]
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim not in (2, 3):
        raise ValueError(f"an image must be (h, w) or (h, w, 3), got shape {img.shape}")
    return img


def _jpeg_uri(img, side):
    """A data URI of an image shrunk to ``side`` pixels on its longer side (JPEG)."""
    from PIL import Image

    im = Image.fromarray(img)
    scale = side / max(im.size)
    if scale < 1:
        im = im.resize((max(1, round(im.size[0] * scale)), max(1, round(im.size[1] * scale))), Image.LANCZOS)
    buf = io.BytesIO()
    im.save(buf, format="JPEG", quality=85)
    return "data:image/jpeg;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def thumbnails(images, budget=THUMBNAIL_BUDGET, side=THUMBNAIL_SIDE):
    """Data URIs of thumbnails whose total size stays within ``budget`` bytes, and a note saying how.

    The thumbnails shrink (down to :data:`THUMBNAIL_MIN_SIDE` pixels), then only every j-th image
    keeps one (the others None).

    Returns
    -------
    uris : list of str or None, note : str
    """
    arrays = [_image_array(im) for im in images]
    while True:
        uris = [_jpeg_uri(a, side) for a in arrays]
        total = sum(map(len, uris))
        if total <= budget or side <= THUMBNAIL_MIN_SIDE:
            break
        side = max(THUMBNAIL_MIN_SIDE, int(side * math.sqrt(budget / total) * 0.95))
    step = max(1, math.ceil(total / budget)) if total > budget else 1
    kept = uris
    while total > budget:  # every step-th image keeps its thumbnail
        kept = [u if i % step == 0 else None for i, u in enumerate(uris)]
        total = sum(len(u) for u in kept if u)
        step += 1
    uris = kept
    kept = sum(u is not None for u in uris)
    return uris, (
        f"thumbnails: {kept:,} of {len(uris):,} images at {side} px at most, {total / 2**20:.2f} MB "
        f"of the page (cap {budget / 2**20:.0f} MB)"
    )


# ---------------------------------------------------------------------------------------------------
# deformations


def deform_view(rest, deformed, faces=None, handle_indices=(), handle_group=None, groups=(), title=None):
    """Rest and deformed shape side by side in 3-D (rotate each), handles marked by group.

    Parameters
    ----------
    rest, deformed : (n, 3) arrays
    faces : (f, 3) int triangles, optional (None: a point set)
    handle_indices : (h,) int, handle_group : (h,) int group of each, groups : names of the groups
    title : str, optional

    Returns
    -------
    ViewFigure
    """
    from plotly.subplots import make_subplots

    rest, deformed = np.asarray(rest, float), np.asarray(deformed, float)
    if rest.shape != deformed.shape or rest.ndim != 2 or rest.shape[1] != 3:
        raise ValueError(f"rest and deformed must both be (n, 3), got {rest.shape} and {deformed.shape}")
    hi = np.asarray(handle_indices, np.int64)
    hg = np.zeros(hi.size, np.int64) if handle_group is None else np.asarray(handle_group, np.int64)
    fig = make_subplots(
        rows=1,
        cols=2,
        specs=[[{"type": "scene"}, {"type": "scene"}]],
        subplot_titles=("rest", "deformed"),
        horizontal_spacing=0.02,
    )
    fig = ViewFigure(fig, page_data={"n": int(rest.shape[0]), "dim": 3, "deform": True, "notes": [], "checks": None})
    for col, V in ((1, rest), (2, deformed)):
        if faces is not None and len(faces):
            F = np.asarray(faces, np.int64)
            fig.add_trace(
                go.Mesh3d(
                    x=V[:, 0],
                    y=V[:, 1],
                    z=V[:, 2],
                    i=F[:, 0],
                    j=F[:, 1],
                    k=F[:, 2],
                    color="#c9cfdf",
                    name="surface",
                    showlegend=col == 1,
                    hoverinfo="skip",
                    lighting=dict(ambient=0.55, diffuse=0.7, specular=0.1),
                    lightposition=dict(x=1000, y=2000, z=3000),
                ),
                row=1,
                col=col,
            )
        else:
            fig.add_trace(
                go.Scatter3d(
                    x=V[:, 0],
                    y=V[:, 1],
                    z=V[:, 2],
                    mode="markers",
                    name="points",
                    marker=dict(size=2, color="#7f8ca8"),
                    showlegend=col == 1,
                    hovertemplate="x %{x:.4g}<br>y %{y:.4g}<br>z %{z:.4g}<extra></extra>",
                ),
                row=1,
                col=col,
            )
        for g in np.unique(hg):
            sel = hi[hg == g]
            name = str(groups[g]) if g < len(groups) else f"group {g}"
            fig.add_trace(
                go.Scatter3d(
                    x=V[sel, 0],
                    y=V[sel, 1],
                    z=V[sel, 2],
                    mode="markers",
                    name=f"handle '{name}' ({sel.size})",
                    legendgroup=f"h{g}",
                    showlegend=col == 1,
                    marker=dict(size=3, color=HANDLE_COLORS[g % len(HANDLE_COLORS)]),
                    hovertemplate=f"handle {html.escape(name)}<extra></extra>",
                ),
                row=1,
                col=col,
            )
    fig.update_layout(
        title=dict(text=html.escape(title or "SAKE deformation"), x=0.01),
        template="plotly_white",
        margin=dict(l=0, r=0, t=60, b=0),
        legend=dict(orientation="h", y=-0.02),
        scene=dict(aspectmode="data", camera=DEFORM_CAMERA),
        scene2=dict(aspectmode="data", camera=DEFORM_CAMERA),
    )
    return fig


def deform_frames_view(rest, frames, faces=None, handle_indices=(), handle_group=None, groups=(), title=None, fps=10):
    """The rest shape beside a frame sequence, with a timeline slider and a play button over every frame.

    The right panel is :func:`deform_view`'s deformed shape at frame 1; the page moves its mesh (or points)
    and its handle markers to the frame the slider or the play button picks.  The frames travel in the page
    as one gzipped block of 16-bit coordinates over the frames' bounding box (at most 1/131,070 of its side
    off: far below a pixel), decoded once in the browser.

    Parameters
    ----------
    rest : (n, 3), frames : (f, n, 3)
    faces, handle_indices, handle_group, groups, title : as for :func:`deform_view`
    fps : frames per second of the play button

    Returns
    -------
    ViewFigure
    """
    frames = np.asarray(frames, float)
    rest = np.asarray(rest, float)
    if frames.ndim != 3 or frames.shape[1:] != rest.shape or not len(frames):
        raise ValueError(f"frames must be (f, n, 3) with the rest shape's n, got {frames.shape} for {rest.shape}")
    if not np.isfinite(frames).all():
        raise ValueError("frames hold NaN or infinite coordinates")
    fig = deform_view(rest, frames[0], faces, handle_indices, handle_group, groups, title)
    hi = np.asarray(handle_indices, np.int64)
    hg = np.zeros(hi.size, np.int64) if handle_group is None else np.asarray(handle_group, np.int64)
    kinds = np.unique(hg)
    lo, top = frames.min(axis=(0, 1)), frames.max(axis=(0, 1))
    scale = np.where(top > lo, (top - lo) / 65535.0, 1.0)
    q = np.rint((frames - lo) / scale).astype("<u2")
    per_panel = 1 + kinds.size  # deform_view's traces of one panel: the shape, then one per handle group
    fig._page_data["frames"] = {
        "count": int(len(frames)),
        "n": int(rest.shape[0]),
        "fps": float(fps),
        "lo": [float(v) for v in lo],
        "scale": [float(v) for v in scale],
        "positions": _gz64(q, "<u2"),
        "shape_trace": per_panel,
        "handle_traces": [[per_panel + 1 + k, _b64(hi[hg == g], "<i4")] for k, g in enumerate(kinds)],
    }
    fig.layout.annotations[1].text = f"frame 1 of {len(frames)}"
    return fig


#: both shapes seen from the same distant corner, so that tall shapes fit their panel
DEFORM_CAMERA = dict(eye=dict(x=2.4, y=2.4, z=1.5))


# ---------------------------------------------------------------------------------------------------
# artifacts in


def _artifact_of(path):
    """(embedding.h5 or deform.h5 path, stage) of a run folder or an artifact."""
    from .artifacts import read_provenance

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
    from .artifacts import read_artifact

    art_path, stage = _artifact_of(path)
    art = read_artifact(art_path, stage)
    folder = os.path.dirname(os.path.abspath(art_path))
    if stage == "deform":
        if color is not None:
            raise SakeError("--color applies to embeddings; a deformation view colours its handles by group")
        return _deform_of_artifact(art, folder), [art_path]
    n = art["Z"].shape[0]
    colors = _artifact_colors(art, folder)
    key, user = _resolve_color(color, colors, n)
    if user is not None:
        colors = {key: user, **colors}
    neighbors, note = _run_neighbourhoods(art, folder)
    names = (
        [s.decode("utf-8", "replace") if isinstance(s, bytes) else str(s) for s in art["names"]]
        if "names" in art.datasets
        else None
    )
    images = _run_images(art, names)
    checks = {k[len("check_") :]: v for k, v in art.attrs.items() if k.startswith("check_")}
    checks.update({k: art.attrs[k] for k in ("spectral_gap", "affine_error", "rigid_error") if k in art.attrs})
    checks["ambiguity"] = art.attrs.get("selection_ambiguity")
    run = os.path.basename(folder)
    title = f"{run}: {n:,} points in {art['Z'].shape[1]}-D" + (
        f", {art.attrs['landmarks']:,} landmarks" if "landmarks" in art.attrs else ""
    )
    notes = [note] if note else []
    if images is None and names is not None and art.attrs.get("image_folder"):
        notes.append(f"no thumbnails: the image folder '{art.attrs['image_folder']}' is gone or changed")
    Z = np.asarray(art["Z"])
    outlier = _outlier_rows(art, folder)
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
            drawn, Z, colors, names, images, art["distortion"], neighbors
        )
    else:
        art_distortion = art["distortion"]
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


def _outlier_rows(art, folder):
    """(rows of Z,) bool: the rows the graph left out as outliers (graph.h5 'outlier'), or None."""
    arts = _graph_and_neighbourhoods(folder, art)
    if arts is None or "outlier" not in arts["graph"].datasets:
        return None
    g = arts["graph"]
    flags = np.asarray(g["outlier"]) > 0
    if "landmark_rows" in g.datasets:  # one flag per landmark row
        full = np.zeros(int(g.attrs["n_data"]), bool)
        full[np.asarray(g["landmark_rows"], np.int64)] = flags
        flags = full
    return flags[np.asarray(art["input_rows"], np.int64)]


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


def _artifact_colors(art, folder):
    """Colour options of an embedding.h5: every truth column, the per-point datasets, the component."""
    colors = {}
    U = art.datasets.get("truth")
    if U is not None:
        U = np.asarray(U, float).reshape(U.shape[0], -1)
        for j in range(U.shape[1]):
            colors[f"truth[{j}]"] = U[:, j]
    for key in ("distortion", "mds_residual", "relative_position_error"):
        colors[key] = np.asarray(art[key], float)
    labels = _component_labels(art, folder)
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


def _graph_and_neighbourhoods(folder, art):
    """graph.h5 and neighborhoods.h5 of the run when they are the ones embedding.h5 was built from."""
    from .artifacts import read_artifact

    arts = {}
    for stage, name in (("graph", "graph.h5"), ("neighborhoods", "neighborhoods.h5")):
        path = os.path.join(folder, name)
        if not os.path.isfile(path):
            return None
        arts[stage] = read_artifact(path, stage)
        if arts[stage].checksum not in art.provenance["inputs"].values():
            return None
    return arts


def _component_labels(art, folder):
    arts = _graph_and_neighbourhoods(folder, art)
    if arts is None or "landmark_rows" in arts["graph"].datasets:
        return None
    g = arts["graph"]
    inverse = np.asarray(g["inverse"], np.int64)[art["input_rows"]]
    return np.where(inverse >= 0, np.asarray(g["labels"], float)[inverse], -1.0)  # -1: left out (an outlier)


def _run_neighbourhoods(art, folder):
    """(n_rows, K + 1) neighbourhoods in Z's rows (-1 at placed points), and a note when there are none."""
    arts = _graph_and_neighbourhoods(folder, art)
    if arts is None:
        return None, "no neighbourhoods: graph.h5 / neighborhoods.h5 are missing or not this embedding's"
    g, index = arts["graph"], np.asarray(arts["neighborhoods"]["index"], np.int64)
    input_rows = np.asarray(art["input_rows"], np.int64)
    n_input = int(g.attrs.get("n_data", g.attrs["n_input"]))
    z_row = np.full(n_input, -1, np.int64)
    z_row[input_rows] = np.arange(input_rows.size)
    base = np.asarray(g["landmark_rows"], np.int64) if "landmark_rows" in g.datasets else None
    members = z_row[
        np.asarray(g["unique_rows"], np.int64)[index]
    ]  # (m, K + 1): Z rows of each distinct point's neighbourhood
    of_input = np.full(n_input, -1, np.int64)  # the distinct point of each input row
    if base is None:
        of_input = np.asarray(g["inverse"], np.int64)
    else:
        of_input[base] = g["inverse"]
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


def _run_images(art, names):
    """The image files of an image run, when its folder still holds them."""
    from .plot import artifact_images

    if names is None or artifact_images(art) is None:
        return None
    return [os.path.join(art.attrs["image_folder"], name) for name in names]


def _deform_of_artifact(art, folder):
    from .artifacts import read_artifact
    from .mesh_io import read_geometry

    V = np.asarray(art["positions"], float)
    path = os.path.join(folder, "deform_neighborhoods.h5")
    if not os.path.isfile(path):
        raise SakeError(f"'{path}' is missing: `sake view` takes the rest shape from it; rerun `sake deform`")
    nb = read_artifact(path, "deform_neighborhoods")
    rest = np.asarray(nb["P"], float)[: V.shape[0]] * float(nb.attrs["diag"]) + np.asarray(nb["centre"], float)
    faces = None
    mesh_file = art.attrs.get("mesh_file")
    if art.attrs.get("n_faces") and mesh_file and os.path.isfile(os.path.join(folder, mesh_file)):
        _, faces = read_geometry(os.path.join(folder, mesh_file))
    groups = list(art.attrs.get("groups") or [])
    if "frame_positions" in art.datasets:
        frames = np.asarray(art["frame_positions"], float)
        residual = np.asarray(art["frame_residual"], float) if "frame_residual" in art.datasets else np.nan
        title = (
            f"{os.path.basename(folder)}: {V.shape[0]:,} {'vertices' if faces is not None else 'points'}, "
            f"{len(frames)} frames, max handle residual {np.max(residual):.1e}"
        )
        return deform_frames_view(
            rest, frames, faces, art["handle_indices"], art.datasets.get("handle_group"), groups, title
        )
    title = (
        f"{os.path.basename(folder)}: {V.shape[0]:,} {'vertices' if faces is not None else 'points'}, "
        f"max handle residual {art.attrs.get('max_handle_residual', float('nan')):.1e}"
    )
    return deform_view(rest, V, faces, art["handle_indices"], art.datasets.get("handle_group"), groups, title)


def check_html_output(out, inputs=()):
    """Refuse an output that is not .html, is an input, or is a file sakecli did not write."""
    from .artifacts import check_target

    if os.path.splitext(out)[1].lower() not in (".html", ".htm"):
        raise SakeError(f"-o '{out}': `sake view` writes an HTML page; give a file name ending in .html")
    check_target(out, {p: "an input of the view" for p in inputs})


# ---------------------------------------------------------------------------------------------------
# the page


def _script_json(value):
    """JSON safe inside a <script> element."""
    return json.dumps(value, separators=(",", ":")).replace("</", "<\\/")


def page_html(fig, data):
    """The page: plotly.js, the figure, the page's data and its script, in one HTML file."""
    from plotly.offline import get_plotlyjs

    title = html.escape(str(fig.layout.title.text or "SAKE view"))
    return (
        PAGE_HEAD + f'<html lang="en"><head><meta charset="utf-8"><title>{title}</title>'
        f"<style>{PAGE_CSS}</style></head><body>\n{PAGE_BODY}\n"
        f"<script>{get_plotlyjs()}</script>\n"
        f'<script id="sake-figure" type="application/json">{fig.to_json()}</script>\n'
        f'<script id="sake-data" type="application/json">{_script_json(data)}</script>\n'
        f"<script>{PAGE_JS}</script>\n</body></html>\n"
    )


PAGE_CSS = """
body{font:13px/1.35 system-ui,sans-serif;margin:0;color:#222}
#sake-notes{padding:4px 10px;color:#444} #sake-notes div{margin:1px 0}
#sake-main{display:flex;height:calc(100vh - 40px);min-height:420px}
#sake-plot{flex:1;min-width:300px}
#sake-side{width:270px;padding:8px;border-left:1px solid #ddd;overflow:auto}
#sake-side h3{font-size:13px;margin:10px 0 4px}
#sake-thumb{max-width:128px;image-rendering:pixelated;display:none;border:1px solid #ccc}
#sake-timeline{display:none;padding:4px 10px;align-items:center;gap:8px}
#sake-timeline input{flex:1;max-width:640px} #sake-play{min-width:56px}
table{border-collapse:collapse} td{padding:1px 6px 1px 0} .bad{color:#c00;font-weight:600}
"""

PAGE_BODY = """<div id="sake-notes"></div>
<div id="sake-timeline"><button id="sake-play" type="button">play</button>
<input id="sake-frame" type="range" min="1" max="1" step="1" value="1"> <span id="sake-frame-label"></span></div>
<div id="sake-main"><div id="sake-plot"></div><div id="sake-side">
<label id="sake-color-label">colour <select id="sake-color"></select></label>
<h3>point</h3><div id="sake-hover"><img id="sake-thumb" alt=""><div id="sake-hover-text">hover a point</div></div>
<h3>neighbourhood</h3><div id="sake-selection" data-count="0">click a point</div>
<h3>self-check</h3><div id="sake-check">not given</div>
</div></div>"""

PAGE_JS = r"""
(function () {
  "use strict";
  const marks = window.sakeMarks = {script: performance.now()};  // ms from navigation, for benchmarks
  const D = JSON.parse(document.getElementById("sake-data").textContent);
  const fig = JSON.parse(document.getElementById("sake-figure").textContent);
  marks.parsed = performance.now();
  const gd = document.getElementById("sake-plot");
  const TYPES = {f4: Float32Array, f8: Float64Array, i1: Int8Array, u1: Uint8Array, i2: Int16Array,
                 u2: Uint16Array, i4: Int32Array, u4: Uint32Array};
  function bytes(s) {
    const bin = atob(s), out = new Uint8Array(bin.length);
    for (let i = 0; i < bin.length; i++) out[i] = bin.charCodeAt(i);
    return out;
  }
  function typed(s, T) { return new T(bytes(s).buffer); }
  async function gunzip(s, T) {
    const stream = new Blob([bytes(s)]).stream().pipeThrough(new DecompressionStream("gzip"));
    return new T(await new Response(stream).arrayBuffer());
  }
  // plotly's base64 arrays as typed arrays, so that the page and plotly share them
  function decode(v) {
    if (v && typeof v === "object" && !Array.isArray(v)) {
      if (typeof v.bdata === "string" && TYPES[v.dtype] && !v.shape) return typed(v.bdata, TYPES[v.dtype]);
      for (const k of Object.keys(v)) v[k] = decode(v[k]);
    } else if (Array.isArray(v)) { for (let i = 0; i < v.length; i++) v[i] = decode(v[i]); }
    return v;
  }
  fig.data = decode(fig.data);
  if (D.deform) document.getElementById("sake-side").style.display = "none";
  const notes = document.getElementById("sake-notes");
  for (const line of D.notes || []) { const div = document.createElement("div"); div.textContent = line; notes.appendChild(div); }
  const main = fig.data[0], three = D.dim === 3;
  const rows = D.rows ? typed(D.rows, Int32Array) : null;
  const marked = D.marked ? typed(D.marked, Int32Array) : new Int32Array(0);
  const colors = {};
  for (const k of Object.keys(D.colors || {})) colors[k] = typed(D.colors[k], Float32Array);
  let neighbors = null, members = new Int32Array(0);
  const esc = s => String(s).replace(/[&<>"]/g, c => ({"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;"}[c]));
  const fmt = v => (v === undefined || v === null || Number.isNaN(v)) ? "n/a" : Number(v).toPrecision(4);

  // the drawn row of a hovered or clicked point
  function drawnRow(pt) {
    if (pt.curveNumber === 0) return pt.pointNumber;
    if (pt.curveNumber === 1) return marked[pt.pointNumber];
    if (pt.curveNumber === 2) return members[pt.pointNumber];
    return -1;
  }
  function describe(s) {
    const index = rows ? rows[s] : s;
    const lines = ["index " + index];
    if (D.names) lines.push("name " + esc(D.names[s]));
    const c = [main.x[s], main.y[s]].concat(three ? [main.z[s]] : []);
    lines.push("coordinates " + c.map(fmt).join(", "));
    if (colors.distortion) lines.push("distortion " + fmt(colors.distortion[s]));
    if (D.color !== "distortion" && colors[D.color]) lines.push(esc(D.color) + " " + fmt(colors[D.color][s]));
    return lines;
  }
  function onHover(ev) {
    if (D.deform || !ev.points || !ev.points.length) return;
    const s = drawnRow(ev.points[0]);
    if (s < 0) return;
    const box = document.getElementById("sake-hover-text");
    box.innerHTML = describe(s).map(l => "<div>" + l + "</div>").join("");
    box.dataset.row = String(s);
    box.dataset.index = String(rows ? rows[s] : s);
    const img = document.getElementById("sake-thumb");
    const uri = D.thumbnails ? D.thumbnails[s] : null;
    if (uri) { img.src = uri; img.style.display = "block"; img.dataset.row = String(s); }
    else { img.removeAttribute("src"); img.style.display = "none"; delete img.dataset.row; }
  }
  function select(s) {
    const out = document.getElementById("sake-selection");
    let list = [s];
    if (neighbors) {
      list = [];
      for (let j = 0; j <= D.K; j++) { const m = neighbors[s * (D.K + 1) + j]; if (m >= 0) list.push(m); }
    }
    members = Int32Array.from(list);
    const pick = a => Float32Array.from(members, m => a[m]);
    const upd = {x: [pick(main.x)], y: [pick(main.y)]};
    if (three) upd.z = [pick(main.z)];
    Plotly.restyle(gd, upd, [2]);
    out.dataset.count = String(members.length);
    out.dataset.row = String(s);
    const index = rows ? rows[s] : s;
    out.textContent = neighbors
      ? "point " + index + ": " + members.length + " of its K + 1 = " + (D.K + 1) + " neighbourhood members highlighted"
        + (members.length < D.K + 1 ? " (the others are not drawn, or it is a placed point)" : "")
      : "point " + index + " (no neighbourhoods in this view)";
  }
  function onClick(ev) {
    if (D.deform || !ev.points || !ev.points.length) return;
    const s = drawnRow(ev.points[0]);
    if (s >= 0) window.sake.select(s);
  }
  function colorSelector() {
    const sel = document.getElementById("sake-color");
    const keys = Object.keys(colors);
    if (!keys.length) { document.getElementById("sake-color-label").style.display = "none"; return; }
    for (const k of keys) { const o = document.createElement("option"); o.value = k; o.textContent = k; sel.appendChild(o); }
    sel.value = D.color;
    sel.addEventListener("change", () => {
      D.color = sel.value;
      Plotly.restyle(gd, {"marker.color": [colors[sel.value]], "marker.colorbar.title.text": sel.value}, [0]);
    });
  }
  function checkPanel() {
    const C = D.checks, el = document.getElementById("sake-check");
    if (!C) return;
    let h = "<table><tr><td>figure</td><td>value</td><td>limit</td></tr>";
    for (const [name, v, lim, bad] of C.rows)
      h += "<tr" + (bad ? ' class="bad"' : "") + "><td>" + esc(name) + "</td><td>" + fmt(v) + "</td><td>" + fmt(lim) + "</td></tr>";
    for (const [name, v] of C.extra) h += "<tr><td>" + esc(name) + "</td><td>" + fmt(v) + "</td><td></td></tr>";
    h += "</table>";
    h += C.failures.length ? C.failures.map(f => '<div class="bad">' + esc(f) + "</div>").join("")
                           : "<div>passed</div>";
    h += "<div>marked: " + marked.length + " drawn points with distortion &ge; log 2 / 2 (every folded point)</div>";
    el.innerHTML = h;
  }
  // the pixel position of a drawn row inside the plot element (2-D), for tests and tools
  function pixelOf(s) {
    const fl = gd._fullLayout;
    return [fl.xaxis._offset + fl.xaxis.l2p(main.x[s]), fl.yaxis._offset + fl.yaxis.l2p(main.y[s])];
  }
  // a frames run: the slider and the play button move the deformed panel's shape and handles
  let frameData = null, playing = null;
  function showFrame(k) {
    const F = D.frames, n = F.n;
    k = Math.max(1, Math.min(F.count, Math.round(k)));
    const base = (k - 1) * n * 3, xyz = [new Float32Array(n), new Float32Array(n), new Float32Array(n)];
    for (let i = 0; i < n; i++)
      for (let a = 0; a < 3; a++) xyz[a][i] = F.lo[a] + F.scale[a] * frameData[base + 3 * i + a];
    const traces = [F.shape_trace], upd = {x: [xyz[0]], y: [xyz[1]], z: [xyz[2]]};
    for (const [trace, rows] of handleRows) {
      traces.push(trace);
      for (let a = 0; a < 3; a++) upd["xyz"[a]].push(Float32Array.from(rows, r => xyz[a][r]));
    }
    const label = "frame " + k + " of " + F.count;
    document.getElementById("sake-frame").value = String(k);
    document.getElementById("sake-frame-label").textContent = label;
    window.sake.frame = k;
    return Plotly.restyle(gd, upd, traces).then(() => Plotly.relayout(gd, {"annotations[1].text": label}));
  }
  let handleRows = [];
  function timeline(q) {
    frameData = q;
    marks.frames = performance.now();
    handleRows = D.frames.handle_traces.map(([trace, rows]) => [trace, typed(rows, Int32Array)]);
    const bar = document.getElementById("sake-timeline"), slider = document.getElementById("sake-frame");
    const button = document.getElementById("sake-play");
    bar.style.display = "flex";
    slider.max = String(D.frames.count);
    document.getElementById("sake-frame-label").textContent = "frame 1 of " + D.frames.count;
    slider.addEventListener("input", () => { stop(); showFrame(Number(slider.value)); });
    function stop() { if (playing) { clearTimeout(playing); playing = null; button.textContent = "play"; } }
    function tick() {
      const next = window.sake.frame >= D.frames.count ? 1 : window.sake.frame + 1;
      showFrame(next).then(() => { if (playing) playing = setTimeout(tick, 1000 / D.frames.fps); });
    }
    button.addEventListener("click", () => {
      if (playing) { stop(); return; }
      button.textContent = "pause";
      playing = setTimeout(tick, 0);
    });
  }
  const config = {responsive: true, displaylogo: false, scrollZoom: true};
  marks.decoded = performance.now();
  Plotly.newPlot(gd, fig.data, fig.layout, config).then(() => {
    marks.plotted = performance.now();
    gd.on("plotly_hover", onHover);
    gd.on("plotly_click", onClick);
    colorSelector();
    checkPanel();
    // the neighbourhoods are decoded once the figure is up; a click before that waits for them
    const loaded = D.neighbors ? gunzip(D.neighbors, Int32Array).then(a => { neighbors = a; marks.neighbors = performance.now(); })
                   : D.frames ? gunzip(D.frames.positions, Uint16Array).then(timeline)
                   : Promise.resolve();
    window.sake = {data: D, gd: gd, pixelOf: pixelOf, loaded: loaded, frame: 1,
                   select: s => loaded.then(() => select(s)),
                   showFrame: k => loaded.then(() => showFrame(k))};
    requestAnimationFrame(() => requestAnimationFrame(() => {
      window.sakeReady = performance.now();
      document.body.dataset.ready = "1";
    }));
  }).catch(err => { console.error("sake view: " + err); });
})();
"""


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
