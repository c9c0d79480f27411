"""The policy of the embedding: the noise level (the evidence) and what is decided from it.

How many neighbours (k, K) by default, whether noisy points are projected, which way the final scale is
fitted, when the global Gram matrix is used, and the thresholds of the spectral checks and their
warnings; the chain (:mod:`sakecli.core.embed`) and the steps (:mod:`sakecli.core.steps`) ask here.
"""

import numpy as np
from threadpoolctl import threadpool_limits

from . import graph as _graph
from . import local as _local
from .errors import ParameterError

#: use one global Gram matrix X X^T when D is large and n x n fits in this many bytes
GLOBAL_GRAM_MAX_BYTES = 1 << 30


#: ... and D is at least this
GLOBAL_GRAM_MIN_DIM = 64


#: noise level (:func:`noise_level`) above which data count as noisy
NOISE_THRESHOLD = 3e-4


#: percentile of the patch residuals that is the noise level (:func:`noise_level`)
NOISE_PERCENTILE = 90


#: patches measured for the noise level (evenly strided over the points), and rows of the strided sample
#: :func:`sampled_noise_level` measures it on
NOISE_SAMPLE = 20_000


def noise_probe(d):
    """Neighbours of each patch in :func:`noise_level`: twice the terms of a quadratic in d variables."""
    return max(12, 2 * (1 + d + d * (d + 1) // 2))


def patch_residual_fractions(gram, d):
    """Fraction of each patch's variance that a quadratic graph over its top-d PCA plane leaves out.

    Parameters
    ----------
    gram : (c, m, m) centred Gram blocks of the patches
    d : int

    Returns
    -------
    (c,) array

    The PCA coordinates come from the Gram block's eigenvectors, so the fit
    never needs the ambient coordinates (huge-D images included).  A smooth
    clean patch is a quadratic graph over its tangent plane up to third-order
    terms, so curvature no longer counts as noise.
    """
    w, u = np.linalg.eigh(gram)
    w, u = np.maximum(w[:, ::-1], 0.0), u[:, :, ::-1]
    coords = u * np.sqrt(w)[:, None, :]
    T = coords[:, :, :d]
    iu, ju = np.triu_indices(d)
    design = np.concatenate([np.ones(T.shape[:2] + (1,)), T, T[:, :, iu] * T[:, :, ju]], axis=2)
    basis, _ = np.linalg.qr(design)
    normal = coords[:, :, d:]
    left = normal - basis @ (np.swapaxes(basis, 1, 2) @ normal)
    return np.sum(left * left, axis=(1, 2)) / np.maximum(w.sum(axis=1), 1e-300)


def noise_level(X, knn_indices, d, chunk=4096, gram=None):
    """The noise level of X: the part of the quadratic patch fits' residual that noise leaves, not curvature.

    The raw level is the 90th percentile of the fraction of each kNN patch's
    variance off a quadratic graph over its PCA plane, with
    :func:`noise_probe` (12 for d = 2) neighbours: clean samples give at most
    3.3e-5 (Swiss rolls of height 3 to 21, n = 400 to 50,000, the gallery
    S-curve with n = 200 and 1500, two bumps, the S with a hole, flat patches
    and strips, rolled and bent 3-D boxes), noisy ones at least 6.9e-3 (normal
    noise sigma = 0.1 and 0.28 on the roll, sparse noise, noisy S-curves).  A
    percentile, not the median: with sparse noise (10% of the points moved by
    1.0) at 50,000 points the clean points' patches no longer reach the moved
    ones, the median patch was clean (3.8e-11) and the clean defaults then
    failed (affine_error 0.93); its 90th percentile is 4.3e-2.

    A strongly curved clean sheet also leaves a residual above
    :data:`NOISE_THRESHOLD` (the third-order terms; a developable wavy sheet:
    5.8e-4 to 1.0e-3, which then was projected as noisy and embedded 2x worse
    than as given).  Above the threshold the level is therefore split by how
    it grows with the patch (:func:`noise_share`): measured again with twice
    the neighbours, curvature's residual grows (the raw level x 5.0 - 15 on
    every clean set above), noise's does not (x 0.53 - 1.21 on the noisy rolls
    at n = 2000 and 20,000, the sparse, heavy-tailed and variable-density
    ones, noisy cylinders and 3-boxes), and the level is the noise's share.

    Parameters
    ----------
    X : (n, D) points
    knn_indices : (n, k) nearest neighbours (the first :func:`noise_probe` are used)
    d : int
    gram : (n, n) centred Gram matrix of X, optional (huge D)

    Returns
    -------
    float
    """
    n = X.shape[0]
    # an evenly strided sample of NOISE_SAMPLE patches measures the percentile as well as all of them
    # (clean and noisy sets are two orders of magnitude apart)
    sample = np.arange(0, n, max(1, n // NOISE_SAMPLE))
    m = noise_probe(d)
    global_gram = gram
    if global_gram is None and use_global_gram(n, X.shape[1]):
        global_gram = _local.centred_gram(X)
    level = _patch_residual_percentile(X, sample, knn_indices[sample, :m], d, global_gram, chunk)
    if level <= NOISE_THRESHOLD or 2 * m >= n:
        return level
    wider = _patch_residual_percentile(
        X, sample, _sample_neighbours(X, sample, 2 * m, global_gram), d, global_gram, chunk
    )
    return level * noise_share(wider / max(level, 1e-300), d)


def _patch_residual_percentile(X, sample, neighbours, d, gram, chunk):
    """:data:`NOISE_PERCENTILE` of :func:`patch_residual_fractions` over the patches sample + neighbours."""
    members = np.concatenate([sample[:, None], neighbours], axis=1)
    fractions = np.empty(sample.size)
    with threadpool_limits(1):
        for start in range(0, sample.size, chunk):
            G = _local.gram_blocks(X, members[start : start + chunk], gram)
            fractions[start : start + chunk] = patch_residual_fractions(G, d)
    return float(np.percentile(fractions, NOISE_PERCENTILE))


def _sample_neighbours(X, sample, m, gram=None):
    """(s, m) the m nearest other points of each sampled row of X (distinct points), nearest first."""
    if gram is None:
        return _graph.NearestIndex(X)(X[sample], m + 1)[:, 1:]
    diag = np.diag(gram)
    out = np.empty((sample.size, m), np.int64)
    for start in range(0, sample.size, 1024):  # 1024 rows of squared distances at a time
        rows = sample[start : start + 1024]
        sq = diag[rows, None] + diag[None, :] - 2.0 * gram[rows]
        sq[np.arange(rows.size), rows] = np.inf
        part = np.argpartition(sq, m - 1, axis=1)[:, :m]
        order = np.argsort(np.take_along_axis(sq, part, axis=1), axis=1, kind="stable")
        out[start : start + rows.size] = np.take_along_axis(part, order, axis=1)
    return out


def noise_share(growth, d):
    """The share of a patch residual that is noise, from its ``growth`` when the patch doubles.

    A quadratic fit leaves of a clean smooth patch its third-order terms, a
    residual per point that grows as r^6 (r the patch radius, r^d ~ points);
    noise leaves one that does not grow.  The raw level is a fraction of the
    patch's variance (~ r^2), so the residual per point grows by ``growth`` x
    2^(2/d) when the points double, and with a the growth of pure curvature,
    2^(6/d), the noise's share of it is (a - g) / (a - 1), clipped to [0, 1].
    Measured at d = 2 (a = 8): clean sheets 10 - 30 (share 0), noisy ones 1.1
    - 2.4 (share 0.8 - 1).
    """
    curvature = 2.0 ** (6.0 / d)
    g = growth * 2.0 ** (2.0 / d)
    return float(np.clip((curvature - g) / (curvature - 1.0), 0.0, 1.0))


def default_neighbors(d, noisy):
    """(k, K) defaults: (max(8, 4d), 2k) on clean data, (max(15, 4d), 5k) on noisy data.

    Measured on the Swiss roll (n = 2000): clean, (8, 16) gave affine_error
    1.5e-3; with Gaussian normal noise sigma = 0.28, (8, 16) failed (0.23)
    while (15, 75) gave 6.9e-3 (Isomap 1.9e-2); with sparse noise (15, 75)
    gave 2.4e-3 (Isomap 1.6e-2).
    """
    k = max(15, 4 * d) if noisy else max(8, 4 * d)
    return k, (5 * k if noisy else 2 * k)


def default_geodesic_K(k, noisy, d, n):
    """The default neighborhood size K for valence k and n distinct points.

    2k on clean data, 5k on noisy data (``noisy``: :func:`embeds_as_noisy`;
    see :func:`default_neighbors`), scaled by k / k_default when k is not
    the default, at most n - 1 and at least k.
    """
    dk, dK = default_neighbors(d, noisy)
    return max(k, min(dK if k == dk else dK * k // dk, n - 1))


def resolve_neighbors(
    X, d, k=None, K=None, algorithm="auto", gram=None, distinct=False, return_knn=False, denoise="auto"
):
    """Resolve unset k / K from the noise level of the (distinct) points X.

    ``gram`` is the centred Gram matrix of the distinct points, when known;
    ``distinct`` says X holds no duplicate rows (no merge needed); with
    ``denoise`` 'auto', noisy points are projected onto their manifold by
    :func:`sakecli.core.steps.step_graph` (:func:`denoises`) and get the clean defaults.

    Returns
    -------
    k, K : int
    noise : float, see :func:`noise_level` (also decides how the final scale is fitted);
        None when k and K are both given (then :func:`sakecli.core.steps.step_graph` measures it)
    knn : (indices, distances) of the distinct points, with enough neighbours for the noise level
        and for either default k (pass it to :func:`sakecli.core.steps.step_graph`: one kNN query for both); only with
        ``return_knn``, None when k and K are both given
    """
    if k is not None and K is not None:  # the graph stage measures the noise level on its own kNN
        return (int(k), int(K), None, None) if return_knn else (int(k), int(K), None)
    _graph.check_dynamic_range(X)  # before any distance: out of range, they overflow or underflow
    if not distinct:
        X = X[_graph.merge_duplicates(X)[0]]
    n = X.shape[0]
    _graph.check_distinct_points(n, d)
    probe = min(max(noise_probe(d), k or default_neighbors(d, True)[0]), n - 1)
    if gram is None and use_global_gram(n, X.shape[1]):
        gram = _local.centred_gram(X)
    knn = _graph.knn_from_gram(gram, probe) if gram is not None else _graph.knn(X, probe, algorithm)
    noise = noise_level(X, knn[0], d, gram=gram)
    noisy = embeds_as_noisy(noise, denoises(noise, denoise, n, X.shape[1], d))
    k = int(k) if k is not None else min(default_neighbors(d, noisy)[0], n - 2)
    K = int(K) if K is not None else default_geodesic_K(k, noisy, d, n)
    return (k, K, noise, knn) if return_knn else (k, K, noise)


def sampled_noise_level(X, d, sample=NOISE_SAMPLE):
    """:func:`noise_level` of about ``sample`` evenly strided rows of X (all of them when fewer), or None
    when the sample has too few distinct points to measure it.

    X may be a memory map or a row source: only the sample's rows are read, in order.  The level is a
    fraction of each patch's variance, so the sample's wider patches read it about as the whole data
    would (it was calibrated from n = 400 to 50,000).
    """
    P = np.asarray(X[:: max(1, X.shape[0] // sample)], np.float64)
    try:
        return resolve_neighbors(P, d)[2]
    except ParameterError:
        return None


def is_noisy(noise):
    """True when :func:`noise_level` says the samples are noisy."""
    return noise is not None and noise > NOISE_THRESHOLD


#: how noisy points are treated: auto (projected onto their manifold, :mod:`denoise`) or none
DENOISE_MODES = ("auto", "none")


#: the largest intrinsic dimension whose noisy points are projected (:func:`denoises`)
DENOISE_MAX_DIM = 2


def denoises(noise, denoise, n, D, d):
    """True when :func:`sakecli.core.steps.step_graph` projects the points (:func:`sakecli.core.denoise.denoise`).

    Noisy points given by coordinates, with ``denoise`` 'auto', on a manifold
    of dimension d <= :data:`DENOISE_MAX_DIM`.  Not on the huge-D path of one
    global Gram matrix (image collections), whose points are never formed as
    coordinates.  Not for d = 3: on a rolled 3-box in R^5 (n = 3000) with
    isotropic noise 0.05 the projection removed the normal noise as it should
    (RMS distance to the clean points 0.111 -> 0.091, the tangential part
    0.087 left) and yet the projected points embedded with affine_error 0.87
    at every (k, K) tried, where the points as given gave 0.044.
    """
    return denoise == "auto" and is_noisy(noise) and d <= DENOISE_MAX_DIM and not use_global_gram(n, D)


def embeds_as_noisy(noise, denoised):
    """True when the noisy policy applies: noisy points that were not projected.

    The noisy policy is the wide neighbourhoods of :func:`default_neighbors`,
    their retry candidates and the landmark placement's; projected points
    take the clean ones.
    """
    return is_noisy(noise) and not denoised


def disconnected_warning(k, sizes):
    """Message template (``{config.key}`` fields, see :func:`sakecli.params.word`) for an 'each' layout."""
    return (
        f"the proximity graph ({{graph.k}} = {k}) has {_graph.describe_components(sizes)}: each is "
        f"embedded on its own, at its own scale, and they are laid out side by side along the first axis "
        f"(their relative placement carries no meaning). Raise {{graph.k}} to connect them, or set "
        f"{{graph.components}} to 'refuse' to stop on such data."
    )


def small_components_warning(small, K):
    """Message template for components too small for K (``small`` from :func:`sakecli.core.steps.small_components`)."""
    shown = ", ".join(f"{size} points (K = {used})" for size, used in small[:5])
    more = f", ... ({len(small) - 5} more)" if len(small) > 5 else ""
    return (
        f"{len(small)} component(s) hold no more than {{neighborhoods.K}} = {K} points: each of their points "
        f"takes the whole component as its neighbourhood: {shown}{more}"
    )


def use_global_gram(n, D):
    """True when one n x n Gram matrix is the cheaper route to the local blocks."""
    return D >= GLOBAL_GRAM_MIN_DIM and n * n * 8 <= GLOBAL_GRAM_MAX_BYTES


def selection_ambiguity(metric_spectrum, d):
    """mu_{d+1} / mu_d of the selection metric: near 0 when exactly d directions carry length.

    Measured (n = 2000-3000): clean roll 0.009, sparse-noise roll 0.06,
    Gaussian-noise roll 0.19, bent 3-D box 2e-4, flat patch 1e-13.
    """
    if metric_spectrum.size <= d or metric_spectrum[d - 1] <= 0:
        return 0.0 if metric_spectrum.size <= d else 1.0
    return float(max(metric_spectrum[d], 0.0) / metric_spectrum[d - 1])


def default_modes(d, precomputed=False):
    """Eigenvectors searched for the embedding subspace: d + 2 (see :func:`sakecli.core.steps.step_solve`);
    of a precomputed distance graph the paper's d lowest (:mod:`sakecli.core.precomputed`)."""
    return d if precomputed else d + 2


def spectral_gap(values, d):
    """lambda_{d+1} / lambda_d of Q v = lambda N v: large when the d lowest modes are the affine ones."""
    if values.size <= d or values[d - 1] <= 0:
        return float("inf") if values.size > d else float("nan")
    return float(values[d] / values[d - 1])


#: the spectral map's median distortion above which it counts as a failure of the output (the output's own
#: limit is selfcheck.DISTORTION_LIMIT, 0.1)
SPECTRAL_DISTORTION_LIMIT = 0.2


def spectral_failures_reported(spectral_check):
    """The spectral map's self-check failures that count against the output (:func:`sakecli.core.steps.step_solve`).

    The spectral map is a diagnostic: what the user gets is the finished
    output.  Its folds and overlaps count, and its distortion above
    :data:`SPECTRAL_DISTORTION_LIMIT`, not the output's 0.1: on noisy rolls
    the spectral map of a good answer is more distorted than the finished
    output (n = 20,000, sigma = 0.5, projected: spectral distortion 0.144 /
    0.127 / 0.159 at the three pairs tried, output affine_error 6.0e-3 against
    Isomap's 2.0e-2), where a folded rolled box had 0.21 before the finish
    and 0.04 after (affine_error 0.11).
    """
    failures = list(spectral_check["failures"])
    if spectral_check["distortion"] <= SPECTRAL_DISTORTION_LIMIT:
        failures = [f for f in failures if not f.startswith("the output distorts")]
    return failures


#: steps print what they start on inputs at least this large (they take seconds or more)
LARGE = 50000
#: the local step says what it costs when its estimate (core.local.local_cpu_seconds) is above this
LONG_LOCAL_SECONDS = 600


#: median relative edge-length error above which a precomputed-graph embedding is reported as folded.
#: Measured on kNN distance graphs (S-curve n = 1500 k = 12, Swiss roll n = 1500 k = 10, flat patch
#: n = 800 k = 10): SAKE from the graph 0.020 / 0.030 / 0.029 (affine_error 0.013 / 0.018 / 0.020),
#: Isomap on the same graph 0.090 / 0.109 / 0.073 (affine_error 0.016 / 0.027 / 0.025); the S-curve
#: collapsed onto a curve by the plain lowest eigenvectors of Q (the solver before the normalized
#: eigenproblem) 0.26 (affine_error 0.23).
PRECOMPUTED_STRETCH_WARNING = 0.12


def folded_graph_warning(edge_stretch):
    """The warning about an embedding of a precomputed graph that stretches its edges by more than
    :data:`PRECOMPUTED_STRETCH_WARNING` (median), or None."""
    if not edge_stretch > PRECOMPUTED_STRETCH_WARNING:
        return None
    return (
        f"the embedding folds the precomputed graph: its edges are {100 * edge_stretch:.0f}% longer or shorter "
        f"than the given distances (median); with distances only the local unfoldings are biased. Fit the "
        f"coordinates instead when you have them, or compare with sklearn.manifold.Isomap on the same graph"
    )
