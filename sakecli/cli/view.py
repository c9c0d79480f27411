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
from importlib import resources

import numpy as np

from ..errors import SakeError
from ..extras import require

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
from ..io.safety import PAGE_HEAD  # noqa: E402 (the page's first line; sakecli.io.safety knows it as the marker)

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
        from ..io.safety import check_target, open_temp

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


def b64(arr, dtype):
    return base64.b64encode(np.ascontiguousarray(arr, dtype=dtype).tobytes()).decode("ascii")


def gz64(arr, dtype):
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
        "rows": b64(rows, "<i4"),
        "colors": {k: b64(v[rows], "<f4") for k, v in colors.items()},
        "names": [str(names[i]) for i in rows] if names is not None else None,
        "checks": _checks_table(checks),
    }
    marked = np.flatnonzero(distortion[rows] >= FLAG_DISTORTION) if distortion is not None else np.zeros(0, int)
    data["marked"] = b64(marked, "<i4")
    if neighbors is not None:
        nb = _neighbour_rows(neighbors, rows, n)
        data["neighbors"] = gz64(nb, "<i4")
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
    from ..core.selfcheck import CHECKS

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


# ---------------------------------------------------------------------------------------------------
# artifacts in


# ---------------------------------------------------------------------------------------------------
# the page


def _script_json(value):
    """JSON safe inside a <script> element."""
    return json.dumps(value, separators=(",", ":")).replace("</", "<\\/")


def _page_part(name):
    """A part of the page shipped as package data (``sakecli/cli/page/``): its style, body and script."""
    return resources.files("sakecli.cli").joinpath("page", name).read_text(encoding="utf-8")


def page_html(fig, data):
    """The page: plotly.js, the figure, the page's data and its script, in one HTML file."""
    from plotly.offline import get_plotlyjs

    title = html.escape(str(fig.layout.title.text or "SAKE view"))
    return (
        PAGE_HEAD + f'<html lang="en"><head><meta charset="utf-8"><title>{title}</title>'
        f"<style>{_page_part('view.css')}</style></head><body>\n{_page_part('body.html')}\n"
        f"<script>{get_plotlyjs()}</script>\n"
        f'<script id="sake-figure" type="application/json">{fig.to_json()}</script>\n'
        f'<script id="sake-data" type="application/json">{_script_json(data)}</script>\n'
        f"<script>{_page_part('view.js')}</script>\n</body></html>\n"
    )
