"""Pages of a deformation: the rest and deformed shape side by side, and a frame sequence with a timeline and a play button."""

import html

import numpy as np

from .view import HANDLE_COLORS, ViewFigure, b64, go, gz64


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
        "positions": gz64(q, "<u2"),
        "shape_trace": per_panel,
        "handle_traces": [[per_panel + 1 + k, b64(hi[hg == g], "<i4")] for k, g in enumerate(kinds)],
    }
    fig.layout.annotations[1].text = f"frame 1 of {len(frames)}"
    return fig


#: both shapes seen from the same distant corner, so that tall shapes fit their panel
DEFORM_CAMERA = dict(eye=dict(x=2.4, y=2.4, z=1.5))
