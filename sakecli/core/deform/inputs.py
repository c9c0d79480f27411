"""The inputs of a deformation: vertices, faces, handles and targets checked in one place, the unit frame they are solved in, and rigid motions of handle groups."""

import numpy as np

from ..errors import DataError
from ..graph import COORDINATE_HIGH

#: fewest handle points: with 4 or fewer the 3 x 4 affine fit interpolates any eigenvectors exactly and
#: the multi-Laplacians H_h have (almost) trivial kernels (§4.3), so the result is not controlled
MIN_HANDLES = 5


#: largest coordinate of a vertex or a target (the deform config's bound, that of the embedding's inputs): the
#: products of the neighborhoods' fits overflow float64 beyond it (1e300 ended in a numba SystemError)
MAX_COORDINATE = COORDINATE_HIGH


def normalize(X):
    """Centre of the bounding box and its diagonal: X_n = (X - centre) / diag.

    Returns
    -------
    centre : (3,), diag : float
    """
    lo, hi = X.min(axis=0), X.max(axis=0)
    diag = float(np.linalg.norm(hi - lo))
    return (lo + hi) / 2.0, (diag if diag > 0 else 1.0)


def rotation_matrix(axis, angle_deg):
    """3 x 3 rotation by ``angle_deg`` degrees about ``axis`` (right-hand rule)."""
    axis = np.asarray(axis, float)
    axis = axis / np.linalg.norm(axis)
    t = np.deg2rad(angle_deg)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * K @ K


def rigid_motion(X, axis=(0, 0, 1), angle=0.0, center=(0, 0, 0), translate=(0, 0, 0)):
    """Rotate X (c, 3) by ``angle`` degrees about ``axis`` through ``center``, then translate."""
    R = rotation_matrix(axis, angle)
    c = np.asarray(center, float)
    return (X - c) @ R.T + c + np.asarray(translate, float)


def real_coordinates(values, what):
    """``values`` as a float64 array; DataError for complex, object or other non-numeric values (the deform
    config's wording), which ``np.asarray(..., float64)`` would convert silently (dropping an imaginary part)
    or with NumPy's own message."""
    A = np.asarray(values)
    if np.iscomplexobj(A):
        raise DataError(f"{what} must be real numbers, got complex values (dtype {A.dtype}); give the real coordinates")
    if A.dtype == object or not np.issubdtype(A.dtype, np.number):
        raise DataError(f"{what} must be real numbers, got dtype {A.dtype}; give a float array")
    return A.astype(np.float64, copy=False)


def check_magnitude(A, what):
    """DataError when coordinates exceed :data:`MAX_COORDINATE` (the deform config's wording)."""
    largest = float(np.abs(A).max()) if A.size else 0.0
    if largest > MAX_COORDINATE:
        raise DataError(
            f"{what} reach {largest:.3g}; coordinates must be at most {MAX_COORDINATE:.0e} "
            f"(rescale them, e.g. divide by {largest:.0e})"
        )


def check_geometry(vertices, handle_indices, faces=None):
    """Validate the rest geometry and the handle vertices; raise DataError with a fix otherwise.

    Returns
    -------
    X (n, 3) float64, handles (h,) int64, faces (f, 3) int64 or None
    """
    X = real_coordinates(vertices, "vertices")
    if X.ndim != 2 or X.shape[1] != 3:
        raise DataError(f"vertices must be an (n, 3) array of 3D points, got shape {X.shape}")
    n = X.shape[0]
    bad = ~np.isfinite(X).all(axis=1)
    if np.any(bad):
        raise DataError(
            f"{int(bad.sum())} vertices have NaN or infinite coordinates (first: vertex "
            f"{int(np.flatnonzero(bad)[0])}); repair or remove them"
        )
    check_magnitude(X, "vertices")
    H = np.asarray(handle_indices)
    if H.ndim != 1 or (H.size and not np.issubdtype(H.dtype, np.integer)):
        raise DataError("handle indices must be a 1-D array of integer vertex indices")
    H = H.astype(np.int64)
    out = (H < 0) | (H >= n)
    if np.any(out):
        raise DataError(
            f"handle index {int(H[out][0])} is out of range: the input has {n} vertices (indices 0..{n - 1})"
        )
    if np.unique(H).size != H.size:
        raise DataError("a vertex is listed twice among the handles; give each handle vertex once")
    if H.size < MIN_HANDLES:
        raise DataError(
            f"{H.size} handle vertices are too few: the 3 x 4 affine map of §4.2 would fit them exactly "
            f"whatever the rest does; give at least {MIN_HANDLES} handle vertices, not all in one plane "
            f"(a handle is usually a region: a box or a sphere)"
        )
    rest = X[H] - X[H].mean(axis=0)
    s = np.linalg.svd(rest, compute_uv=False)
    if s[-1] <= 1e-9 * max(s[0], 1e-300):
        raise DataError(
            "the handle vertices all lie in one plane (or on a line), so the deformation across "
            "it is undetermined; add a handle vertex off that plane"
        )
    F = None
    if faces is not None:
        F = np.asarray(faces)
        if F.ndim != 2 or F.shape[1] != 3:
            raise DataError(
                f"faces must be an (f, 3) array of triangles, got shape {F.shape}; triangulate polygons first"
            )
        if F.size and not np.issubdtype(F.dtype, np.integer):
            raise DataError("faces must hold integer vertex indices")
        F = F.astype(np.int64)
        wrong = (F < 0) | (F >= n)
        if np.any(wrong):
            f = int(np.flatnonzero(wrong.any(axis=1))[0])
            raise DataError(f"face {f} uses vertex index {int(F[wrong][0])}, out of range for {n} vertices")
    if n < 8:
        raise DataError(f"{n} points are too few to deform; give at least 8")
    return X, H, F


def check_targets(handle_targets, h):
    """Validate the (h, 3) handle targets; raise DataError otherwise. Returns them as float64."""
    T = real_coordinates(handle_targets, "handle targets")
    if T.shape != (h, 3):
        raise DataError(f"handle targets must be ({h}, 3), one 3D target per handle, got {T.shape}")
    if not np.isfinite(T).all():
        raise DataError("handle targets contain NaN or infinite values")
    check_magnitude(T, "handle targets")
    return T


def check_inputs(vertices, handle_indices, handle_targets, faces=None):
    """Validate the inputs of :func:`sakecli.deform` (:func:`check_geometry`, :func:`check_targets`).

    Returns
    -------
    X (n, 3) float64, handles (h,) int64, targets (h, 3) float64, faces (f, 3) int64 or None
    """
    H = np.asarray(handle_indices)
    if H.ndim == 1:
        check_targets(handle_targets, H.size)
    X, H, F = check_geometry(vertices, H, faces)
    return X, H, check_targets(handle_targets, H.size), F
