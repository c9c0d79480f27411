"""Points that do not lie on the manifold (clutter, far samples): found from the data, arrays in, arrays out.

A point is an outlier when it lies off the smooth sheet its neighbours
sample, by much more than both the noise those neighbours show and a
fraction of their patch's radius.  For each distinct point x (:func:`scores`):

1. its :func:`detection_neighbours` nearest other points (24 for d = 2) are
   fitted, as the noise level and the projection fit them
   (:mod:`sakecli.core.denoise`), by a quadratic height field over their PCA
   plane: a moving-least-squares fit centred on x (Gaussian weights of the
   distance to x, the half-patch's radius their scale), reweighted
   :data:`ROBUST_ITERATIONS` times with Cauchy weights of scale
   :data:`ROBUST_SCALE` times the fit's median residual, so that other
   outliers among the neighbours barely pull it (robust point-set surfaces
   and robust MLS, Fleishman et al. 2005, Öztireli et al. 2009);
2. x's own normal residual o off that fit (x is not in it) is its score,
   against the noise sigma s of the manifold there (the median over the
   neighbours of their patches' median leave-one-out residual, per normal
   direction: a point off the manifold has a patch of whatever lies around
   it, its neighbours have the manifold's) and the manifold's patch radius h
   there (the median of the neighbours' distances to their last neighbour: a
   point far off has a patch as wide as its distance to the manifold);
3. x is flagged when o > max(:data:`NOISE_SIGMAS` s, :data:`RADIUS_FRACTION` h)
   (both times the spread of the fit's prediction at x over that at a
   typical neighbour, large past a border), when its own patch's spread is
   :data:`STRADDLE` times the manifold's noise there (its patch holds two
   parts of the manifold: a sample of Student t noise moved halfway to the
   next layer of a roll, which joined the two layers in the graph and folded
   the whole embedding, affine_error 0.94), or when its own patch radius is
   :data:`SPARSE_RADIUS` times the median one (a point where nothing on the
   manifold is near).

This is a point-wise test, and a clean sheet sampled coarsely against its
curvature (the 400-point roll, the strongly non-uniform roll, a rolled 3-box)
leaves at its borders up to 0.85 patch radii off the fit and no noise to
compare with, as near-sheet clutter does.  So :func:`detect` is a gate first:
nothing is flagged unless a point that passes the test lies more than
:data:`GATE_RADIUS` patch radii off its fit (clutter: 5.3 on the roll with 3%
clutter; clean shapes at most 0.85, every shipped generator and 80 clean
random manifolds of ``benchmarks/random_manifolds.py``) or the points are noisy
(:func:`sakecli.core.policy.noise_level`, which tells noise from curvature),
where s is the noise and the test alone decides: Gaussian noise stays below
6.1 s at n = 50,000 (NOISE_SIGMAS = 9) and its patches' spread below 2.7 times
the manifold's (STRADDLE = 3.5), heavy tails and sparse noise go beyond.  On data the gate closes on, detection returns no outliers and the
embedding is the one of ``graph.outliers = 'keep'``, bit for bit.

Once open, the test is run again :data:`PASSES` times with the neighbours
taken among the points not flagged at the pass before, so that clutter that
crowds another clutter point's patch no longer hides it, and an inlier whose
patch held clutter is measured again on a clean one; a point flagged at the
pass before keeps its flag unless it is now well inside (:data:`HYSTERESIS`).

Not for precomputed graphs or the huge-D path of one Gram matrix (images); no
detection below :func:`minimum_points` distinct points, or where d >= D.
"""

import numpy as np
from scipy.special import gammaincinv

from .denoise import design_matrix, pca_frames, quadratic_terms
from .graph import NearestIndex

#: how outliers are treated: place (found, left out of the fit, placed after by the out-of-sample map),
#: nan (found, left out, their rows NaN) or keep (not looked for: every point is embedded)
OUTLIER_MODES = ("place", "nan", "keep")

#: the Cauchy weights' scale in median residuals, and the reweightings of each fit
ROBUST_SCALE = 2.5
ROBUST_ITERATIONS = 3
#: a point farther off its neighbours' fit than this many noise sigmas (and :data:`RADIUS_FRACTION`) is out
NOISE_SIGMAS = 9.0
#: ... and farther than this fraction of the patch radius (the roll with 3% / 10% clutter: 8% of the
#: clutter lies nearer its sheet; clean patches leave up to 0.005 in their interior)
RADIUS_FRACTION = 0.05
#: a patch radius this many times the median one: the point lies where nothing else on the manifold does
SPARSE_RADIUS = 6.0
#: a patch whose own spread is this many times the manifold's noise there holds two parts of the manifold
#: (a point between two layers of a roll): the point is on neither (Gaussian noise: at most 2.65, n up to
#: 50,000; the Student t sample between two layers: 3.9)
STRADDLE = 3.5
#: the gate on clean data: outliers are looked for only where a point that passes the test lies this many
#: patch radii off its neighbours' fit (module docstring)
GATE_RADIUS = 1.0
#: ... at least this many such points (a clean rolled strip's lone corner point where its spiral is tightest
#: lay 2.2 patch radii off its fit)
GATE_COUNT = 3
#: the thresholds of a point flagged at the pass before, over those of the others
HYSTERESIS = 0.5
#: detection passes (the flagged points removed before each next one)
PASSES = 4
#: points fitted per chunk (bounds the working set: chunk x k x D^2)
CHUNK = 4096


def detection_neighbours(d):
    """Neighbours of each fit: four per term of the quadratic in d variables (24 for d = 2)."""
    return 4 * quadratic_terms(d)


def minimum_points(d):
    """Fewest distinct points on which outliers are looked for: ten patches' worth."""
    return 10 * (detection_neighbours(d) + 1)


def _scores_chunk(X, rows, members, distances, d):
    """:func:`scores` of the points ``rows`` (c,) with neighbours ``members`` (c, k) at ``distances`` (c, k):
    (offset, sigma, spread)."""
    P = X[members]
    c, k, D = P.shape
    radius = distances[:, -1]
    # the fit is centred on x (moving least squares): the nearest neighbours count most, so that a patch that
    # reaches another part of the manifold (the next layer of a roll) is fitted where x is
    near = np.exp(-((distances / np.maximum(distances[:, k // 2 : k // 2 + 1], 1e-300)) ** 2))
    w = near.copy()
    for step in range(ROBUST_ITERATIONS + 1):
        mean, frame = pca_frames(P, w)
        coords = (P - mean) @ frame
        N = coords[:, :, d:]
        F = design_matrix(coords[:, :, :d])
        FW = F * w[:, :, None]
        A = np.swapaxes(FW, 1, 2) @ F
        # a ridge of 1e-10 of the mean diagonal: a degenerate patch (points on a line) stays solvable
        ridge = 1e-10 * np.trace(A, axis1=1, axis2=2)[:, None, None] / A.shape[1] + 1e-300
        inverse = np.linalg.inv(A + ridge * np.eye(A.shape[1]))
        coef = inverse @ (np.swapaxes(FW, 1, 2) @ N)
        residual = np.sum((N - F @ coef) ** 2, axis=2)  # squared, all normal directions together
        if step < ROBUST_ITERATIONS:
            # a residual below what counts as out (RADIUS_FRACTION of the radius) is never down-weighted:
            # on clean patches the median residual is about zero, and weights of that scale would keep
            # a few points of the patch and extrapolate from them
            scale = np.maximum(ROBUST_SCALE**2 * np.median(residual, axis=1), (RADIUS_FRACTION * radius) ** 2)
            w = near / (1.0 + residual / np.maximum(scale[:, None], 1e-300))
    # leave-one-out residuals of the neighbours (each as if it were not in the fit, as x is not): the
    # spread a point of this patch shows against a fit without it, curvature's part included
    hat = w * np.einsum("ckp,cpq,ckq->ck", F, inverse, F)
    loo = residual / np.maximum(1.0 - hat, 1e-3) ** 2
    sigma = np.sqrt(
        np.median(loo, axis=1) / (2.0 * gammaincinv(max(D - d, 1) / 2.0, 0.5))
    )  # per normal direction (chi-square median)
    x = ((X[rows][:, None, :] - mean) @ frame)[:, 0]
    fx = design_matrix(x[:, None, :d])[:, 0]
    offset = np.sqrt(np.sum((x[:, d:] - np.einsum("cp,cpr->cr", fx, coef)) ** 2, axis=1))
    # the prediction's own spread at x against that of a typical neighbour (large where x lies past its
    # neighbours: a border)
    g = inverse @ np.swapaxes(FW, 1, 2)  # (c, p, k): coef = g @ N
    own = np.sum(np.einsum("cp,cpk->ck", fx, g) ** 2, axis=1)
    typical = np.median(np.sum(np.einsum("ckp,cpj->ckj", F, g) ** 2, axis=2), axis=1)
    spread = np.sqrt((1.0 + own) / (1.0 + typical))
    return offset, sigma, spread


def scores(X, d, among=None, algorithm="auto", k=None):
    """The test's figures for every point of X (n, D), its k neighbours taken among the rows ``among``
    (default all; k by default :func:`detection_neighbours`).

    Returns
    -------
    offset : (n,) the point's normal residual off its neighbours' fit
    sigma : (n,) the manifold's noise sigma there, per normal direction
    radius : (n,) the manifold's patch radius there
    spread : (n,) the fit's spread at the point over that at a typical neighbour
    own_radius : (n,) the distance to the point's k-th neighbour
    own_sigma : (n,) its own patch's noise sigma (leave-one-out, as sigma's)
    """
    n = X.shape[0]
    among = np.arange(n) if among is None else np.asarray(among)
    k = min(detection_neighbours(d) if k is None else k, among.size - 1)
    dist, ind = NearestIndex(X[among], algorithm).kneighbors(X, k + 1)
    members, distances = _without_self(among[ind], dist, k)
    radius = distances[:, -1]
    offset, sigma, spread = np.empty(n), np.empty(n), np.empty(n)
    for start in range(0, n, CHUNK):
        rows = np.arange(start, min(start + CHUNK, n))
        offset[rows], sigma[rows], spread[rows] = _scores_chunk(X, rows, members[rows], distances[rows], d)
    # the manifold's noise and patch radius there are those of the neighbours' own patches (a point off the
    # manifold has a patch of whatever lies around it, two layers of a roll, as wide as its distance to it)
    return offset, np.median(sigma[members], axis=1), np.median(radius[members], axis=1), spread, radius, sigma


def _without_self(ind, dist, k):
    """(members (n, k), distances (n, k)): each row's k nearest other points, of its k + 1 nearest (itself
    among them or not)."""
    n = ind.shape[0]
    own = ind == np.arange(n)[:, None]
    keep = ~own
    keep[~own.any(axis=1), -1] = False  # a row whose self was not returned (ties at distance 0): drop the last
    members = ind[keep].reshape(n, k)
    return members, dist[keep].reshape(n, k)


def flagged(offset, sigma, radius, spread, own_radius, own_sigma, relax=None):
    """The outlier mask of the scores (module docstring); where ``relax`` (bool mask) holds, the thresholds
    are :data:`HYSTERESIS` times lower (a point flagged at the pass before stays flagged unless it is now
    well inside: two clutter points in each other's patch would otherwise be flagged at every other pass)."""
    factor = 1.0 if relax is None else np.where(relax, HYSTERESIS, 1.0)
    far = offset > np.maximum(NOISE_SIGMAS * sigma, RADIUS_FRACTION * radius) * spread * factor
    sparse = own_radius > SPARSE_RADIUS * np.median(own_radius) * factor
    straddles = own_sigma > np.maximum(STRADDLE * sigma, RADIUS_FRACTION * radius) * factor
    return far | sparse | straddles


def detect(X, d, algorithm="auto"):
    """The outliers of the distinct points X (n, D) on a d-manifold: (n,) bool mask (module docstring).

    All False below :func:`minimum_points` points or where d >= D (a d-manifold fills R^d).
    """
    X = np.asarray(X, np.float64)
    n = X.shape[0]
    out = np.zeros(n, bool)
    if n < minimum_points(d) or d >= X.shape[1]:
        return out
    first = scores(X, d, None, algorithm)
    new = flagged(*first)
    if not new.any():
        return out
    if np.sum(new & (first[0] > GATE_RADIUS * first[2])) < GATE_COUNT and not _noisy(X, d, algorithm):
        return out  # clean, and (almost) nothing lies off it by more than a patch radius: no clutter
    for _ in range(PASSES):
        out = new
        rest = np.flatnonzero(~out)
        if rest.size < minimum_points(d):
            break
        new = flagged(*scores(X, d, rest, algorithm), relax=out)
        if np.array_equal(new, out):
            break
    return new


def _noisy(X, d, algorithm):
    """Whether the points are noisy (:func:`sakecli.core.policy.noise_level`, which tells noise from curvature)."""
    from . import graph as _graph
    from . import policy

    knn = _graph.knn(X, min(policy.noise_probe(d), X.shape[0] - 1), algorithm)
    return policy.is_noisy(policy.noise_level(X, knn[0], d))


def without(duplicates, outlier):
    """(unique_rows, inverse) of :func:`sakecli.core.graph.merge_duplicates` with the distinct points
    ``outlier`` (m,) bool left out: their rows' inverse is -1, the other distinct points renumbered in order."""
    unique_rows, inverse = duplicates
    keep = ~np.asarray(outlier, bool)
    number = np.full(keep.size, -1, np.int64)
    number[keep] = np.arange(int(keep.sum()))
    return unique_rows[keep], number[inverse]
