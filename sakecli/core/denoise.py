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

The patch is sized by geometry, not by a multiple of k (:func:`patch_size`,
:func:`patch_radius`): its radius is ``r = A sqrt(h / kappa)``, the geometric
mean of the sample spacing h = rho^(-1/d) (rho the sampling density) and the
radius of curvature 1 / kappa, with kappa the :data:`CURVATURE_PERCENTILE`
percentile of the curvature over patches of at least :data:`CURVATURE_PATCH`
points (:func:`high_curvature`, less the part the noise adds).  sigma is
measured on patches of 8 sigma (:func:`noise_sigma`; narrower patches fit the
noise and measure too little) and sets the reweighting; it does not enter the
radius.  A is fitted on the Swiss roll with normal noise, embedded at (8, 16)
after two projections (affine_error / rigid_error over affine_error), m the
points per patch:

- n = 2000: m = 15 2.0e-3 to 9.3e-3 / 1.3 to 3.6 (the residual noise inflates
  the lengths), m = 24 1.3e-3 to 5.1e-3 / 1.0 to 1.7, m = 35 1.1e-3 to 5.5e-3
  / 1.0 to 1.2, m = 50 3.1e-3 to 5.9e-3 / 1.0 and one failure (0.82);
- n = 20,000: m = 60 1.1e-3 to 5.0e-3 / 1.0 to 1.6, m = 90 5.2e-4 to 3.2e-3 /
  1.0 to 1.1, m = 120 2.2e-4 to 2.4e-3 / 1.1 to 1.2, m = 160 2.1e-3 / 1.6 at
  sigma = 0.5 (the larger patch's fit is pulled towards the centre of
  curvature, which shortens the lengths around the roll), the earlier rule's
  m = 216 to 313 (a radius growing as (sigma^2 / rho)^(1/10)) 3.3e-4 to
  3.7e-3 / 1.0 to 1.6;

the best m grew as sqrt(rho) (35 at 2000, 90 to 120 at 20,000) and did not
move with sigma from 0.1 to 0.5: hence the square root of the spacing, and
A = 1.41 (m = 2 pi sqrt(rho) / kappa for d = 2).  The curvature is measured
on patches of 60 points: on 100 points of the 2000-point roll (radius 5.6,
more than the roll's inner radius 4.7) it read 0.35 to 0.42 for the true 0.21.

With normal noise of sigma on a curved surface, the samples displaced towards
the centre of curvature lie on a shorter parallel of the surface, hence closer
together, and pull the fit there: measured on the roll (n = 20,000, sigma =
0.5, m = 120) the projected points were 0.8 to 1.9 sigma^2 / R closer to the
roll's axis than the clean ones, which shortens the lengths around the roll.
Each projection subtracts the first-order part of that bias
(:func:`sakecli.core.kernels.denoise.project_patch_point`), which removes a
quarter of it on a cylinder; rigid_error over affine_error without / with it,
at the patches above, seeds 0-2: n = 20,000, sigma 0.28 1.04-1.32 / 1.01-1.13,
sigma 0.5 1.32-1.45 / 1.06-1.14; n = 2000, sigma 0.28 1.01-1.04 / 1.03-1.16,
sigma 0.5 1.07-1.10 / 1.03-1.37 (affine_error within 10% either way).
"""

import numpy as np
from threadpoolctl import threadpool_limits

from .graph import NearestIndex
from .kernels import denoise as _kernels
from .kernels.denoise import COVARIANCE_MAX_DIM

#: the constant A of the patch radius (module docstring)
RADIUS_CONSTANT = 1.41
#: sigma is measured on patches of this radius over sigma
SIGMA_PATCH_RADIUS = 8.0
#: percentile of the patches' curvature that sizes the patch
CURVATURE_PERCENTILE = 90
#: fewest points of a patch the curvature is measured on
CURVATURE_PATCH = 60
#: largest patch (points): bounds the cost per point
MAX_PATCH = 400
#: projections applied one after the other
PASSES = 2
#: the candidates searched once for every pass's patches, over the points per patch (:func:`patches_among`)
CANDIDATES = 1.25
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


def pca_frames(P, weights=None):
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
    """Centred patches in their PCA frames (:func:`pca_frames`): tangent (c, m, d) and normal (c, m, r)
    coordinates."""
    mean, frame = pca_frames(P, weights)
    coords = (P - mean) @ frame
    return coords[:, :, :d], coords[:, :, d:]


def design_matrix(T):
    """The quadratic design of tangent coordinates T (c, m, d): (c, m, p) columns 1, t, t_i t_j (i <= j)."""
    c, m, d = T.shape
    F = np.empty((c, m, quadratic_terms(d)))
    F[:, :, 0] = 1.0
    F[:, :, 1 : 1 + d] = T
    column = 1 + d
    for i in range(d):
        for j in range(i, d):
            F[:, :, column] = T[:, :, i] * T[:, :, j]
            column += 1
    return F


def _design_basis(T):
    """Orthonormal basis (c, m, p) of the quadratic functions of the tangent coordinates T (c, m, d)."""
    return np.linalg.qr(design_matrix(T))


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
    F = design_matrix(T)
    for _ in range(iterations if scale else 0):
        FW = F * w[:, :, None]
        coef = np.linalg.solve(np.swapaxes(FW, 1, 2) @ F, np.swapaxes(FW, 1, 2) @ N)
        residual = np.sqrt(np.sum((N - F @ coef) ** 2, axis=2))
        w = 1.0 / (1.0 + (residual / (ROBUST_SCALE * scale)) ** 2)
        T, N = _tangent_frames(P, d, w)  # the plane too, from the weighted points: outliers tilt it
        F = design_matrix(T)
    FW = F * w[:, :, None]
    coef = np.linalg.solve(np.swapaxes(FW, 1, 2) @ F, F[:, 0, :, None])
    return (FW @ coef)[:, :, 0]


def patch_fits(X, members, d):
    """:func:`patch_fit` of the patches ``X[members]`` (s, m), compiled
    (:func:`sakecli.core.kernels.denoise.quadratic_patch_fits`; :func:`patch_fit` is its oracle)."""
    return _kernels.quadratic_patch_fits(
        np.ascontiguousarray(X, np.float64), np.ascontiguousarray(members, np.int64), int(d)
    )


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
    return np.sum(left * left, axis=(1, 2)), coef[:, 1 + d :, :]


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
    rss = patch_fits(X, members, d)[0]
    return float(np.sqrt(np.median(rss / max(m - p, 1))))


def high_curvature(X, members, d):
    """The :data:`CURVATURE_PERCENTILE` percentile over patches of the norm of the fitted second fundamental form.

    The norm is twice that of the quadratic terms' coefficients (a cylinder of radius R gives 1 / R), its
    square less the part the noise adds to it (the coefficients' expected squared error, from the fit's
    residuals).  A high percentile, not the median, so that the most curved parts bound the patch.  On
    the Swiss roll (most curved radius 4.7, kappa 0.21) with normal noise sigma 0.1 to 0.5: 0.18 to 0.21
    at n = 2000 and 20,000 (patches of 60 to 326 points); on patches that are thick against their width
    it still reads high (n = 200,000 all projected, patches of 161 to 400 points: 0.33 to 0.74, from 0.42
    to 0.77 without the noise's part), which the front ends do not meet: there the landmark solve
    projects its 40,000 landmarks (0.18 to 0.21 at that density).
    """
    _, quadratic, spread = patch_fits(X, members, d)
    squared = 4.0 * np.maximum(np.sum(quadratic * quadratic, axis=(1, 2)) - spread, 0.0)
    return float(np.sqrt(np.percentile(squared, CURVATURE_PERCENTILE)))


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
    n, q = X.shape[0], knn_indices.shape[1]
    rows = _sampled(n)
    # sampling density from the distance to the q-th neighbour: q + 1 points in a ball of that radius
    density = (q + 1) / (unit_ball_volume(d) * float(np.median(knn_distances[rows, -1])) ** d)
    cap = int(min(max_patch, n))
    low = min(min_patch(d), cap)

    def size_for(radius):
        with np.errstate(over="ignore", invalid="ignore"):  # a degenerate patch's radius: the largest patch
            count = np.nan_to_num(density * unit_ball_volume(d) * radius**d, nan=cap, posinf=cap)
        return int(round(float(np.clip(count, low, cap))))

    search = NearestIndex(X, algorithm)

    def sampled_patches(m):  # the sampled points' patches of m points, the point itself first
        return search(X[rows], m)

    sigma = noise_sigma(X, np.concatenate([rows[:, None], knn_indices[rows]], axis=1), d)
    for _ in range(3):
        sigma = noise_sigma(X, sampled_patches(size_for(SIGMA_PATCH_RADIUS * sigma)), d)
    curvature_patch = max(size_for(SIGMA_PATCH_RADIUS * sigma), min(CURVATURE_PATCH, cap))
    curvature = high_curvature(X, sampled_patches(curvature_patch), d)
    return size_for(patch_radius(density, curvature, d)), sigma


def patch_radius(density, curvature, d):
    """The radius of the projection's patches: the geometric mean of the sample spacing and the radius of
    curvature, times :data:`RADIUS_CONSTANT` (module docstring).

    Parameters
    ----------
    density : float, points per unit d-volume
    curvature : float, :func:`high_curvature`
    d : int
    """
    return RADIUS_CONSTANT * np.sqrt(density ** (-1.0 / d) / max(curvature, 1e-300))


def mls_project(X, members, d, scale=None, debias=True):
    """The MLS projection of every point onto the quadratic fit of its patch.

    Compiled, one patch at a time (:func:`sakecli.core.kernels.denoise.mls_project_points`; the numpy
    form :func:`mls_project_batched` is its oracle).

    Parameters
    ----------
    X : (n, D) points
    members : (n, m) patch of every point, column 0 the point itself
    d : int
    scale : float, optional, the noise sigma: a reweighted fit (:func:`projection_weights`)
    debias : bool, remove the curvature bias of normal noise
        (:func:`sakecli.core.kernels.denoise.project_patch_point`)

    Returns
    -------
    (n, D) float64 projected points
    """
    return _kernels.mls_project_points(
        np.ascontiguousarray(X, np.float64),
        np.ascontiguousarray(members, np.int64),
        int(d),
        float(scale or 0.0),
        ROBUST_ITERATIONS,
        ROBUST_SCALE,
        bool(debias),
    )


def mls_project_batched(X, members, d, scale=None, chunk=4096):
    """:func:`mls_project` in numpy, ``chunk`` patches at a time (:func:`projection_weights`)."""
    out = np.empty(X.shape, np.float64)
    with threadpool_limits(1):
        for start in range(0, X.shape[0], chunk):
            P = np.asarray(X[members[start : start + chunk]], np.float64)
            w = projection_weights(P, d, scale)
            out[start : start + chunk] = np.einsum("cm,cmD->cD", w, P)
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
    mean, frame = pca_frames(P)
    coords = (P - mean) @ frame
    F = design_matrix(coords[:, :, :d])
    coef = np.linalg.solve(np.swapaxes(F, 1, 2) @ F, np.swapaxes(F, 1, 2) @ coords[:, :, d:])
    t = (np.asarray(x, np.float64)[:, None, :] - mean) @ frame[:, :, :d]  # (c, 1, d) tangent coordinates
    normal = design_matrix(t) @ coef  # (c, 1, r) the fitted heights there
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
    candidates = patches(points, min(points.shape[0], int(np.ceil(CANDIDATES * m))), algorithm)
    for step in range(PASSES):  # the patches again after each projection (with the first patches for both,
        # sigma = 0.5 at n = 20,000 gave 1.05e-2 and a failed self-check instead of 5.9e-3)
        members = patches_among(points, candidates, m) if step else candidates[:, :m]
        points = mls_project(points, members, d, sigma)
    return points, m, sigma


def patches_among(X, candidates, m):
    """(n, m) the m nearest points of every point among its candidates (n, c), itself first.

    The patches of the projected points from those of the points as given: a projection moves a point
    by about the noise sigma, far less than a patch's radius, so the m nearest after it are among the
    :data:`CANDIDATES` x m nearest before it (n = 20,000, sigma = 0.5, m = 332: 99.9% of the members
    the same as an exact search's, for one kNN search fewer).
    """
    return _kernels.nearest_candidates(
        np.ascontiguousarray(X, np.float64), np.ascontiguousarray(candidates, np.int64), int(m)
    )


def patches(X, m, algorithm="auto"):
    """(n, m) the m nearest points of every point, itself first (distinct points: at distance 0).

    The set matters to the fit, not the order of equal distances, so the tree's own order is kept.
    """
    members = NearestIndex(X, algorithm)(X, m)
    # the point itself in column 0 (a tie at distance 0 cannot occur between distinct points)
    self_first = members[:, 0] == np.arange(X.shape[0])
    if not self_first.all():
        rows = np.flatnonzero(~self_first)
        for i in rows:
            row = members[i]
            where = np.flatnonzero(row == i)
            j = where[0] if where.size else m - 1
            row[1 : j + 1], row[0] = row[0:j].copy(), i
    return members


def principal_subspace(X, gram, d):
    """The principal subspace of noisy huge-D points above the noise's singular values (Gavish-Donoho).

    Pixel noise on an image collection spreads over all D pixels, while the
    images themselves span a few directions; in D = 576 the noise adds about
    2 sigma^2 D to every squared distance, swamps the local unfoldings and
    sent 2000 noisy texture crops through three (k, K) attempts (99 s against
    6 s clean, a self-check warning every time).  The singular values of the
    centred points above omega(beta) x their median (Gavish and Donoho 2014,
    the optimal hard threshold for an unknown noise level; beta the aspect
    ratio) are the images'; the points in those principal coordinates are a
    low-D noisy cloud that the projection of :func:`denoise` then handles as
    any noisy point set (the crops: 5-10 s, one attempt, errors within 2% of
    the clean ones).

    Parameters
    ----------
    X : (m, D) distinct points
    gram : (m, m) their centred Gram matrix
    d : int, at least d + 1 directions are kept

    Returns
    -------
    mean : (D,), basis : (D, r) orthonormal columns; the principal coordinates are (X - mean) @ basis
    """
    m, D = X.shape
    mean = np.mean(X, axis=0)
    centred = np.asarray(X, np.float64) - mean
    # the eigenproblem of the smaller side: the D x D scatter, or the m x m Gram matrix
    values, vectors = np.linalg.eigh(centred.T @ centred if D <= m else gram)
    values, vectors = np.maximum(values[::-1], 0.0), vectors[:, ::-1]
    singular = np.sqrt(values[: min(m, D)])
    beta = min(m, D) / max(m, D)
    omega = 0.56 * beta**3 - 0.95 * beta**2 + 1.82 * beta + 1.43
    r = max(int(np.count_nonzero(singular > omega * np.median(singular))), d + 1)
    basis = vectors[:, :r] if D <= m else centred.T @ (vectors[:, :r] / np.maximum(singular[:r], 1e-300))
    return mean, basis
