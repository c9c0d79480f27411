"""Noisy samples put back onto their manifold before lengths are measured: a moving-least-squares projection.

Each point is replaced by the value at its own tangent coordinates of the
quadratic height field fitted over its top-d PCA plane to its m nearest
points (the MLS projection of Levin 2003 and the point-set surfaces of Alexa
et al. 2003, with a quadratic fit), :data:`PASSES` times, the patches found
again after each.  The fit is reweighted :data:`ROBUST_ITERATIONS` times
with Cauchy weights of scale :data:`ROBUST_SCALE` sigma, so that outliers
barely pull it; the projection of point i is then a weighted sum of its
patch, ``sum_j h_ij x_j`` (:func:`projection_weights`).  Measured on the
roll (n = 2000, seed 0; affine_error at (8, 16), least squares / reweighted
with scale 2.5 sigma, 2 reweightings / 1.5 sigma, 3 / 1.0 sigma, 4): sparse
noise (10% of the points moved by U(-1, 1)) 3.0e-3 / 1.7e-3 / 1.1e-3 /
9.6e-4, 20% 2.1e-3 / - / 9.8e-4 / 1.3e-3, Gaussian sigma = 0.28 1.7e-3 /
1.5e-3 / 1.6e-3 / 1.7e-3; the points as given, at the noisy defaults: sparse
1.1e-3, Gaussian 2.6e-3.  The input points are never changed: the
projection is a new array.

The patch is sized by geometry, not by a multiple of k (:func:`patch_size`).
The fit's variance at the centre falls as sigma^2 / (rho r^d) (rho the
sampling density, r the patch radius) and its bias, the quartic terms a
quadratic misses, grows as (kappa^3 r^4)^2, so the error is smallest at
``r = A (sigma^2 / rho)^(1 / (8 + d)) kappa^(-6 / (8 + d))``: the radius depends
little on the noise and the density, much on the curvature kappa.  sigma is
measured on patches of 8 sigma (:func:`noise_sigma`; narrower patches fit
the noise and measure too little), kappa as the :data:`CURVATURE_PERCENTILE`
percentile over patches of at least :data:`CURVATURE_PATCH` points
(:func:`high_curvature`; smaller ones read noise as curvature).

Measured on the Swiss roll with Gaussian normal noise, embedded at the clean
defaults (8, 16) after one least-squares projection (affine_error; Isomap, k = 15, on the
raw points: 1.5e-2 to 2.6e-2 at n = 2000, 1.0e-2 at 20,000), with fixed m:

- n = 2000, sigma = 0.28: m = 20 1.9e-3, 40 1.8e-3, 60 3.4e-3 (the noisy defaults (15, 75)
  on the raw points: 6.9e-3); sigma = 0.5: m = 40 4.2e-3, 60 1.0e-2, 96 2.5e-2 (larger patches
  lose to the curvature: radius 4.4 against the roll's inner radius 4.7);
- n = 20,000, sigma = 0.28: m = 40 1.7e-2, 100 1.1e-3, 200 7.5e-4, 372 2.9e-3 (the noisy
  defaults: 4.3e-3 in 288 s); sigma = 0.5: m = 100 2.7e-2, 150 3.8e-3, 200 3.8e-3, 280 8.4e-3,
  and with two projections at m = 200 2.1e-3 for every (k, K) from (8, 16) to (12, 24).

A fixed radius per sigma did not hold over n (r = 13 sigma: best at 2000, m = 372 and a failed
self-check at 20,000); nor did the leave-one-out error of the centre's fit (flat over m at
20,000, and lowest for patches that fit the noise); the rule above with A = 1.83 (fitted at
n = 2000, sigma = 0.28, m = 30) chose m = 30 to 240 on these rolls and stayed below Isomap.
"""

import numpy as np
from threadpoolctl import threadpool_limits

#: the constant A of the patch radius (module docstring)
RADIUS_CONSTANT = 1.83
#: sigma is measured on patches of this radius over sigma
SIGMA_PATCH_RADIUS = 8.0
#: percentile of the patches' curvature that sizes the patch
CURVATURE_PERCENTILE = 90
#: fewest points of a patch the curvature is measured on
CURVATURE_PATCH = 100
#: largest patch (points): bounds the cost per point
MAX_PATCH = 400
#: projections applied one after the other
PASSES = 2
#: patches sampled for the noise sigma and the curvature
SAMPLE = 2000
#: the Cauchy weights' scale in noise sigmas, and the reweightings of each projection's fit
ROBUST_SCALE = 1.5
ROBUST_ITERATIONS = 3


def quadratic_terms(d):
    """Number of terms of a quadratic in d variables: 1 + d + d (d + 1) / 2."""
    return 1 + d + d * (d + 1) // 2


def min_patch(d):
    """Smallest patch: four points per term of the quadratic fit (24 for d = 2)."""
    return 4 * quadratic_terms(d)


#: above this ambient dimension the PCA frames come from an SVD of the patch, below from its covariance
COVARIANCE_MAX_DIM = 32


def _pca_frames(P, weights=None):
    """Centre (c, 1, D) and principal directions (c, D, r), largest first, of each patch (c, m, D).

    With ``weights`` (c, m) the weighted centre and directions.  Below
    :data:`COVARIANCE_MAX_DIM` from the D x D covariance, above from an SVD
    of the patch.
    """
    w = np.full(P.shape[:2], 1.0 / P.shape[1]) if weights is None else weights / weights.sum(axis=1, keepdims=True)
    mean = np.einsum("cm,cmD->cD", w, P)[:, None, :] if weights is not None else P.mean(axis=1, keepdims=True)
    C = P - mean
    if P.shape[2] <= COVARIANCE_MAX_DIM:
        covariance = np.einsum("cmi,cmj->cij", C, C) if weights is None else np.einsum("cm,cmi,cmj->cij", w, C, C)
        return mean, np.linalg.eigh(covariance)[1][:, :, ::-1]
    scaled = C if weights is None else C * np.sqrt(w)[:, :, None]
    return mean, np.swapaxes(np.linalg.svd(scaled, full_matrices=False)[2], 1, 2)


def _tangent_frames(P, d, weights=None):
    """Centred patches in their PCA frames (:func:`_pca_frames`): tangent (c, m, d) and normal (c, m, r)
    coordinates."""
    mean, frame = _pca_frames(P, weights)
    coords = (P - mean) @ frame
    return coords[:, :, :d], coords[:, :, d:]


def _design(T):
    """The quadratic design of tangent coordinates T (c, m, d): (c, m, p) columns 1, t, t_i t_j (i <= j)."""
    c, m, d = T.shape
    F = np.empty((c, m, quadratic_terms(d)))
    F[:, :, 0] = 1.0
    F[:, :, 1:1 + d] = T
    column = 1 + d
    for i in range(d):
        for j in range(i, d):
            F[:, :, column] = T[:, :, i] * T[:, :, j]
            column += 1
    return F


def _design_basis(T):
    """Orthonormal basis (c, m, p) of the quadratic functions of the tangent coordinates T (c, m, d)."""
    return np.linalg.qr(_design(T))


def projection_weights(P, d, scale=None, iterations=ROBUST_ITERATIONS):
    """Weights of the MLS projection of each patch's first point.

    Parameters
    ----------
    P : (c, m, D) patches, row 0 of each the point projected
    d : int
    scale : float, optional
        The noise sigma: with it the fit is reweighted ``iterations`` times, each point by
        1 / (1 + (r / (ROBUST_SCALE sigma))^2) for its normal residual r (Cauchy weights), so that
        outliers (sparse noise) barely pull the fit; without it, plain least squares.

    Returns
    -------
    (c, m) array h, each row summing to 1: the projection of patch i is ``h[i] @ P[i]``
    (``h = W F (F^T W F)^-1 f_0`` for the design F and the weights W: the fit keeps the point's tangent
    coordinates, reproduced exactly by the design's linear terms, and replaces its normal ones)
    """
    w = np.ones(P.shape[:2])
    T, N = _tangent_frames(P, d)
    F = _design(T)
    for _ in range(iterations if scale else 0):
        FW = F * w[:, :, None]
        coef = np.linalg.solve(np.swapaxes(FW, 1, 2) @ F, np.swapaxes(FW, 1, 2) @ N)
        residual = np.sqrt(np.sum((N - F @ coef) ** 2, axis=2))
        w = 1.0 / (1.0 + (residual / (ROBUST_SCALE * scale)) ** 2)
        T, N = _tangent_frames(P, d, w)  # the plane too, from the weighted points: outliers tilt it
        F = _design(T)
    FW = F * w[:, :, None]
    coef = np.linalg.solve(np.swapaxes(FW, 1, 2) @ F, F[:, 0, :, None])
    return (FW @ coef)[:, :, 0]


def patch_fit(P, d):
    """The quadratic fit of each patch: residual sum of squares and second-order coefficients.

    Parameters
    ----------
    P : (c, m, D) patches
    d : int

    Returns
    -------
    rss : (c,) squared normal residuals left by the fit, summed over the patch
    quadratic : (c, d (d + 1) / 2, D - d) coefficients of the quadratic terms (height per unit length^2)
    """
    T, N = _tangent_frames(P, d)
    basis, R = _design_basis(T)
    inner = np.einsum("cmp,cmr->cpr", basis, N)
    left = N - basis @ inner
    coef = np.linalg.solve(R, inner)
    return np.sum(left * left, axis=(1, 2)), coef[:, 1 + d:, :]


def _sampled(n):
    return np.arange(0, n, max(1, n // SAMPLE))


def noise_sigma(X, members, d):
    """Noise sigma: the median root mean square normal residual of the quadratic fits of patches.

    Parameters
    ----------
    X : (n, D) points
    members : (s, m) patches (indices into X); m must exceed :func:`quadratic_terms`
    d : int

    Returns
    -------
    float: sqrt(median(rss / (m - p))), the normal noise per point (all normal directions together)
    """
    m, p = members.shape[1], quadratic_terms(d)
    with threadpool_limits(1):
        rss, _ = patch_fit(X[members], d)
    return float(np.sqrt(np.median(rss / max(m - p, 1))))


def high_curvature(X, members, d):
    """The :data:`CURVATURE_PERCENTILE` percentile over patches of the norm of the fitted second fundamental form.

    The norm is twice that of the quadratic terms' coefficients (a cylinder of radius R gives 1 / R).
    A high percentile, not the median, so that the most curved parts bound the patch.
    """
    with threadpool_limits(1):
        _, quadratic = patch_fit(X[members], d)
    return float(np.percentile(2.0 * np.sqrt(np.sum(quadratic * quadratic, axis=(1, 2))), CURVATURE_PERCENTILE))


def unit_ball_volume(d):
    """Volume of the unit ball in R^d."""
    from math import gamma, pi

    return pi ** (d / 2) / gamma(d / 2 + 1)


def patch_size(X, knn_indices, knn_distances, d, max_patch=MAX_PATCH, algorithm="auto"):
    """The points per patch of the MLS projection, from the noise, the density and the curvature.

    Parameters
    ----------
    X : (n, D) distinct points
    knn_indices, knn_distances : (n, q) nearest neighbours of every point (itself excluded),
        q > :func:`quadratic_terms` (d)
    d : int
    max_patch : int, largest patch
    algorithm : kNN search for the sampled patches

    Returns
    -------
    m : int, points per patch (the point and its m - 1 nearest)
    sigma : float, the noise sigma
    """
    from sklearn.neighbors import NearestNeighbors

    from .graph import choose_knn_algorithm

    n, q = X.shape[0], knn_indices.shape[1]
    rows = _sampled(n)
    # sampling density from the distance to the q-th neighbour: q + 1 points in a ball of that radius
    density = (q + 1) / (unit_ball_volume(d) * float(np.median(knn_distances[rows, -1])) ** d)
    cap = int(min(max_patch, n))
    low = min(min_patch(d), cap)

    def size_for(radius):
        return int(np.clip(round(density * unit_ball_volume(d) * radius ** d), low, cap))

    tree = NearestNeighbors(algorithm=choose_knn_algorithm(X.shape[1], algorithm)).fit(X)

    def sampled_patches(m):  # the sampled points' patches of m points, the point itself first
        return tree.kneighbors(X[rows], n_neighbors=m, return_distance=False)

    sigma = noise_sigma(X, np.concatenate([rows[:, None], knn_indices[rows]], axis=1), d)
    for _ in range(3):
        sigma = noise_sigma(X, sampled_patches(size_for(SIGMA_PATCH_RADIUS * sigma)), d)
    curvature = high_curvature(X, sampled_patches(max(size_for(SIGMA_PATCH_RADIUS * sigma), min(CURVATURE_PATCH, cap))), d)
    exponent = 1.0 / (8 + d)
    radius = RADIUS_CONSTANT * (sigma ** 2 / density) ** exponent * max(curvature, 1e-300) ** (-6 * exponent)
    return size_for(radius), sigma


def mls_project(X, members, d, scale=None, chunk=4096):
    """The MLS projection of every point onto the quadratic fit of its patch.

    Parameters
    ----------
    X : (n, D) points
    members : (n, m) patch of every point, column 0 the point itself
    d : int
    scale : float, optional, the noise sigma: a reweighted fit (:func:`projection_weights`)
    chunk : int, patches per batch

    Returns
    -------
    (n, D) float64 projected points
    """
    out = np.empty(X.shape, np.float64)
    with threadpool_limits(1):
        for start in range(0, X.shape[0], chunk):
            P = np.asarray(X[members[start:start + chunk]], np.float64)
            w = projection_weights(P, d, scale)
            out[start:start + chunk] = np.einsum("cm,cmD->cD", w, P)
    return out


#: new points are projected (:func:`placement_patch`) when sigma is at least this times the spacing
NEW_POINT_SIGMA_PER_SPACING = 0.5


def placement_patch(m, sigma, nearest_distances):
    """Points per patch for projecting new points onto a projected fit, or 0 (placed as given).

    A point placed from projected points (landmark placement, ``transform``)
    is projected onto the fit of its m nearest fitted points when the noise
    is large against the fitted points' spacing (sigma >= 0.5 x the median
    nearest-neighbour distance); where the spacing is larger the fit's bias
    over the wider patch costs more than the noise.  Measured on the roll
    with sigma = 0.28 (placed points' affine_error without / with, the ratio):
    3000 points from 1000 landmarks 6.5e-3 / 1.6e-2 (0.38), 5000 from 1000
    4.3e-3 / 4.7e-3 (0.42), 10,000 from 2000 2.2e-3 / 1.8e-3 (0.63), 20,000
    from 5000 4.1e-3 / 1.6e-3 (1.06), 50,000 from 10,000 5.3e-3 / 1.4e-3.

    Parameters
    ----------
    m : int, points per patch of the fit's projection (0: not projected)
    sigma : float, the measured noise sigma
    nearest_distances : (n,) each fitted point's distance to its nearest other one
    """
    if not m or sigma < NEW_POINT_SIGMA_PER_SPACING * float(np.median(nearest_distances)):
        return 0
    return int(m)


def project_onto(P, x, d):
    """The MLS projection of new points onto the quadratic fits of patches of fitted points.

    Parameters
    ----------
    P : (c, m, D) patch of each new point (projected points of the fit, e.g. its m nearest)
    x : (c, D) new points
    d : int

    Returns
    -------
    (c, D) float64: each point moved along its patch's normal space onto the fitted height field,
    its tangent coordinates kept (as :func:`mls_project` moves a point of the patch itself)
    """
    P = np.asarray(P, np.float64)
    mean, frame = _pca_frames(P)
    coords = (P - mean) @ frame
    F = _design(coords[:, :, :d])
    coef = np.linalg.solve(np.swapaxes(F, 1, 2) @ F, np.swapaxes(F, 1, 2) @ coords[:, :, d:])
    t = (np.asarray(x, np.float64)[:, None, :] - mean) @ frame[:, :, :d]  # (c, 1, d) tangent coordinates
    normal = _design(t) @ coef  # (c, 1, r) the fitted heights there
    return (mean + np.concatenate([t, normal], axis=2) @ np.swapaxes(frame, 1, 2))[:, 0, :]


def denoise(X, knn_indices, knn_distances, d, algorithm="auto", max_patch=MAX_PATCH):
    """Project noisy distinct points onto their manifold, :data:`PASSES` times, patches from :func:`patch_size`.

    Parameters
    ----------
    X : (n, D) distinct points (not changed)
    knn_indices, knn_distances : (n, q) their nearest neighbours (themselves excluded)
    d : int
    algorithm : kNN search

    Returns
    -------
    points : (n, D) float64 projected points
    m : int, points per patch
    sigma : float, the measured noise sigma
    """
    points = np.asarray(X, np.float64)  # the same numbers give the same bits, whatever dtype they came in
    m, sigma = patch_size(points, knn_indices, knn_distances, d, max_patch, algorithm)
    for _ in range(PASSES):  # the patches again after each projection (with the first patches for both,
        # sigma = 0.5 at n = 20,000 gave 1.05e-2 and a failed self-check instead of 5.9e-3)
        points = mls_project(points, patches(points, m, algorithm), d, sigma)
    return points, m, sigma


def patches(X, m, algorithm="auto"):
    """(n, m) the m nearest points of every point, itself first (distinct points: at distance 0).

    The set matters to the fit, not the order of equal distances, so the tree's own order is kept.
    """
    from sklearn.neighbors import NearestNeighbors

    from .graph import choose_knn_algorithm

    tree = NearestNeighbors(algorithm=choose_knn_algorithm(X.shape[1], algorithm), n_jobs=-1).fit(X)
    members = tree.kneighbors(X, n_neighbors=m, return_distance=False)
    # the point itself in column 0 (a tie at distance 0 cannot occur between distinct points)
    self_first = members[:, 0] == np.arange(X.shape[0])
    if not self_first.all():
        rows = np.flatnonzero(~self_first)
        for i in rows:
            row = members[i]
            where = np.flatnonzero(row == i)
            j = where[0] if where.size else m - 1
            row[1:j + 1], row[0] = row[0:j].copy(), i
    return members
