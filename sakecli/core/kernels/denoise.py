"""Compiled (numba) moving-least-squares projection: one patch per point, parallel over points.

The same arithmetic as :func:`sakecli.core.denoise.projection_weights` followed by the weighted sum of
the patch (its numpy form, batched over patches, is the oracle the tests compare against); here each
point's patch is gathered, framed, fitted and reweighted in place, so no (points, m, p) arrays are formed.
Each point writes only its own output row, so results do not depend on the number of threads.
"""

import numpy as np
from numba import njit, prange

from ..native import kernel
from .local import cholesky_solve_into

#: above this ambient dimension a patch's PCA frame comes from an SVD of the patch, below from its covariance
COVARIANCE_MAX_DIM = 32


@njit(cache=True)
def _frame(P, w, weighted):
    """Centre (D,) and principal directions (D, q), largest first, of the patch P (m, D).

    With ``weighted`` the centre and covariance are weighted by w (m,) (normalised to sum 1), else plain.
    Up to :data:`COVARIANCE_MAX_DIM` dimensions from the D x D covariance (q = D), above from an SVD of
    the centred patch (q = min(m, D)).
    """
    m, D = P.shape
    mean = np.zeros(D)
    total = 0.0
    for a in range(m):
        total += w[a] if weighted else 1.0
    for a in range(m):
        wa = (w[a] if weighted else 1.0) / total
        for c in range(D):
            mean[c] += wa * P[a, c]
    if D > COVARIANCE_MAX_DIM:
        C = np.empty((m, D))
        for a in range(m):
            root = np.sqrt(w[a] / total) if weighted else 1.0
            for c in range(D):
                C[a, c] = root * (P[a, c] - mean[c])
        Vt = np.linalg.svd(C, full_matrices=False)[2]
        return mean, np.ascontiguousarray(Vt.T)
    cov = np.zeros((D, D))
    for a in range(m):
        wa = w[a] / total if weighted else 1.0
        for c in range(D):
            dc = P[a, c] - mean[c]
            for e in range(c, D):
                cov[c, e] += wa * dc * (P[a, e] - mean[e])
    for c in range(D):
        for e in range(c):
            cov[c, e] = cov[e, c]
    vecs = np.linalg.eigh(cov)[1]
    frame = np.empty((D, D))
    for c in range(D):
        frame[:, c] = vecs[:, D - 1 - c]
    return mean, frame


@njit(cache=True)
def _tangent_design(P, mean, frame, d, F, N):
    """Fill F (m, p), the quadratic design of the tangent coordinates, and N (m, q - d), the normal ones."""
    m, D = P.shape
    t = np.empty(d)
    for a in range(m):
        for c in range(frame.shape[1]):
            s = 0.0
            for e in range(D):
                s += (P[a, e] - mean[e]) * frame[e, c]
            if c < d:
                t[c] = s
            else:
                N[a, c - d] = s
        F[a, 0] = 1.0
        col = 1
        for c in range(d):
            F[a, col] = t[c]
            col += 1
        for c in range(d):
            for e in range(c, d):
                F[a, col] = t[c] * t[e]
                col += 1


@njit(cache=True)
def _weighted_normal_matrix(F, w):
    """F^T W F (p, p) for the diagonal weights w (m,)."""
    m, p = F.shape
    A = np.zeros((p, p))
    for a in range(m):
        for c in range(p):
            fc = w[a] * F[a, c]
            for e in range(c, p):
                A[c, e] += fc * F[a, e]
    for c in range(p):
        for e in range(c):
            A[c, e] = A[e, c]
    return A


@njit(cache=True)
def _spd_solve(A, B):
    """A^-1 B for a symmetric positive semi-definite A (p, p) and B (p, r), by Cholesky.

    A ridge of 1e-12 times A's mean diagonal keeps a singular A (a degenerate patch: repeated
    or quantised points, whose design has dependent columns) solvable: its null space gets no weight
    instead of an error.
    """
    p = A.shape[0]
    L = np.empty((p, p))
    ridge = 0.0
    for c in range(p):
        ridge += A[c, c]
    ridge = 1e-12 * max(ridge / p, 1e-300)
    for c in range(p):
        for e in range(c + 1):
            v = A[c, e] + (ridge if c == e else 0.0)
            for f in range(e):
                v -= L[c, f] * L[e, f]
            if c == e:
                L[c, c] = np.sqrt(v) if v > ridge else np.sqrt(ridge)
            else:
                L[c, e] = v / L[e, e]
        for e in range(c + 1, p):
            L[c, e] = 0.0
    X = B.copy()
    cholesky_solve_into(L, X)
    return X


@njit(cache=True)
def _weighted_cross(F, w, N):
    """F^T W N (p, r) for the diagonal weights w (m,)."""
    m, p = F.shape
    r = N.shape[1]
    B = np.zeros((p, r))
    for a in range(m):
        for c in range(p):
            fc = w[a] * F[a, c]
            for e in range(r):
                B[c, e] += fc * N[a, e]
    return B


@njit(cache=True)
def _robust_weights(F, N, w, cutoff):
    """Cauchy weights 1 / (1 + (r / cutoff)^2) of the normal residuals r of the weighted quadratic fit."""
    m, p = F.shape
    r = N.shape[1]
    coef = _spd_solve(_weighted_normal_matrix(F, w), _weighted_cross(F, w, N))
    out = np.empty(m)
    for a in range(m):
        s = 0.0
        for e in range(r):
            v = N[a, e]
            for c in range(p):
                v -= F[a, c] * coef[c, e]
            s += v * v
        q = np.sqrt(s) / cutoff
        out[a] = 1.0 / (1.0 + q * q)
    return out


@njit(cache=True)
def _trace_of_hessian(coef, d, e):
    """Trace of the Hessian of the fitted height ``coef[:, e]`` (p, r): twice the sum of its t_i^2 terms."""
    total = 0.0
    col = 1 + d
    for i in range(d):
        for j in range(i, d):
            if i == j:
                total += 2.0 * coef[col, e]
            col += 1
    return total


@njit(cache=True)
def project_patch_point(P, d, scale, iterations, robust_scale, debias):
    """(D,) the MLS projection of the patch's first point onto the quadratic fit of the patch P (m, D).

    The fit of :func:`sakecli.core.denoise.projection_weights` (``scale`` 0: plain least squares, else
    ``iterations`` Cauchy reweightings of scale ``robust_scale * scale``); its value at the point is the
    weighted sum ``h @ P``.  With ``debias`` the value is moved back by the bias noise along the normals
    gives it on a curved surface: a sample displaced by delta along the normal lies where the surface's
    parallel at distance delta is stretched by (1 - delta . kappa) (kappa the mean-curvature vector), so
    the samples on the inner side are denser and the fitted height is pulled towards the centre of
    curvature by E_w[delta delta^T] tr(S) (S the height's Hessian per normal direction, E_w the fit's
    weighted covariance of the normal residuals), which is subtracted.  That removes part of the bias
    only: on a noisy cylinder (sigma 0.5, R 5, 5.3 points per unit area, patches of 100) the projected
    radius is 1.57-1.76 sigma^2 / R short without, 1.18-1.36 with (the rest: the patch's rim, nearest in space to
    a point off the surface, keeps the samples closer to its plane, and the fitted plane and curvature
    are themselves noisy).
    """
    m, D = P.shape
    p = 1 + d + d * (d + 1) // 2
    w = np.ones(m)
    mean, frame = _frame(P, w, False)
    r = frame.shape[1] - d
    F = np.empty((m, p))
    N = np.empty((m, r))
    _tangent_design(P, mean, frame, d, F, N)
    if scale > 0.0:
        for _ in range(iterations):
            w = _robust_weights(F, N, w, robust_scale * scale)
            mean, frame = _frame(P, w, True)  # the plane too, from the weighted points: outliers tilt it
            _tangent_design(P, mean, frame, d, F, N)
    A = _weighted_normal_matrix(F, w)
    coef = _spd_solve(A, np.ascontiguousarray(F[0]).reshape(p, 1))
    out = np.zeros(D)
    for a in range(m):
        s = 0.0
        for c in range(p):
            s += F[a, c] * coef[c, 0]
        h = w[a] * s
        for c in range(D):
            out[c] += h * P[a, c]
    if debias and r > 0:
        height = _spd_solve(A, _weighted_cross(F, w, N))
        residual = np.empty((m, r))
        total = 0.0
        for a in range(m):
            total += w[a]
            for e in range(r):
                v = N[a, e]
                for c in range(p):
                    v -= F[a, c] * height[c, e]
                residual[a, e] = v
        dof = total * (1.0 - p / m) if m > p else total
        trace = np.empty(r)
        for e in range(r):
            trace[e] = _trace_of_hessian(height, d, e)
        for e in range(r):
            shift = 0.0
            for f in range(r):
                cov = 0.0
                for a in range(m):
                    cov += w[a] * residual[a, e] * residual[a, f]
                shift += cov / dof * trace[f]
            for c in range(D):
                out[c] -= shift * frame[c, d + e]
    return out


@kernel(parallel=True)
def mls_project_points(X, members, d, scale, iterations, robust_scale, debias):
    """(n, D) the MLS projection of each point onto the quadratic fit of its patch ``X[members[i]]``
    (:func:`project_patch_point`).

    X (N, D) float64; members (n, m) int64, column 0 the point itself.
    """
    n, m = members.shape
    D = X.shape[1]
    out = np.empty((n, D))
    for i in prange(n):
        P = np.empty((m, D))
        for a in range(m):
            P[a] = X[members[i, a]]
        out[i] = project_patch_point(P, d, scale, iterations, robust_scale, debias)
    return out


@kernel(parallel=True)
def quadratic_patch_fits(X, members, d):
    """Least-squares quadratic height fits of the patches ``X[members[i]]`` over their PCA planes.

    As :func:`sakecli.core.denoise.patch_fit` (its numpy oracle) for X (N, D) float64, members (s, m) int64.

    Returns
    -------
    rss : (s,) squared normal residuals left by the fit, summed over the patch
    quadratic : (s, d (d + 1) / 2, D - d) the fit's second-order coefficients
    spread : (s,) the expected sum of the squared errors of those coefficients when the residuals are
        noise: rss / (m - p) times the trace of (F^T F)^-1 over the second-order terms (F the design)
    """
    s, m = members.shape
    D = X.shape[1]
    p = 1 + d + d * (d + 1) // 2
    r = (D if D <= COVARIANCE_MAX_DIM else min(m, D)) - d  # the frame's normal directions (_frame)
    rss = np.empty(s)
    spread = np.empty(s)
    quadratic = np.empty((s, p - 1 - d, r))
    for i in prange(s):
        P = np.empty((m, D))
        for a in range(m):
            P[a] = X[members[i, a]]
        w = np.ones(m)
        F = np.empty((m, p))
        N = np.empty((m, r))
        mean, frame = _frame(P, w, False)
        _tangent_design(P, mean, frame, d, F, N)
        A = _weighted_normal_matrix(F, w)
        coef = _spd_solve(A, _weighted_cross(F, w, N))
        inverse = _spd_solve(A, np.eye(p))
        total = 0.0
        for a in range(m):
            for e in range(r):
                v = N[a, e]
                for c in range(p):
                    v -= F[a, c] * coef[c, e]
                total += v * v
        rss[i] = total
        trace = 0.0
        for c in range(1 + d, p):
            trace += inverse[c, c]
        spread[i] = trace * total / max(m - p, 1)
        for c in range(p - 1 - d):
            for e in range(r):
                quadratic[i, c, e] = coef[1 + d + c, e]
    return rss, quadratic, spread


@kernel(parallel=True)
def nearest_candidates(X, candidates, m):
    """(n, m) each point's m nearest among its candidates (n, c) (column 0 the point itself), nearest first.

    Ranked by distance in X (N, D), ties by candidate column; the point itself (distance 0) stays first.
    """
    n, c = candidates.shape
    D = X.shape[1]
    out = np.empty((n, m), np.int64)
    for i in prange(n):
        dist = np.empty(c)
        for a in range(c):
            s = 0.0
            j = candidates[i, a]
            for e in range(D):
                v = X[j, e] - X[i, e]
                s += v * v
            dist[a] = s
        dist[0] = -1.0  # the point itself first
        order = np.argsort(dist, kind="mergesort")
        for a in range(m):
            out[i, a] = candidates[i, order[a]]
    return out
