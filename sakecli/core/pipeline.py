"""The embedding as a chain of steps, shared by the stages (disk) and the estimator (memory).

Each step is a pure function of arrays; ``progress`` is an optional callable
``progress(done, total)`` used for long loops.
"""

import numpy as np
import scipy.sparse as sp
from threadpoolctl import threadpool_limits

from . import assemble as _assemble
from . import denoise as _denoise
from . import graph as _graph
from . import isometric as _isometric
from . import local as _local
from . import neighborhoods as _neighborhoods
from . import selfcheck as _selfcheck
from . import solve as _solve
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
    :func:`step_graph` (:func:`denoises`) and get the clean defaults.

    Returns
    -------
    k, K : int
    noise : float, see :func:`noise_level` (also decides how the final scale is fitted);
        None when k and K are both given (then :func:`step_graph` measures it)
    knn : (indices, distances) of the distinct points, with enough neighbours for the noise level
        and for either default k (pass it to :func:`step_graph`: one kNN query for both); only with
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
    """True when :func:`step_graph` projects the points (:func:`sakecli.core.denoise.denoise`).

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


def step_graph(
    X,
    k,
    algorithm="auto",
    components="refuse",
    gram=None,
    d=2,
    duplicates=None,
    measure_noise=True,
    knn=None,
    noise=None,
    denoise="auto",
    projected=None,
):
    """Merge duplicate points, build the symmetric kNN graph and check its connectivity.

    Parameters
    ----------
    X : (n, D)
    k : int
    algorithm : kNN search
    components : {'refuse', 'largest', 'each'}
        A disconnected graph is an error ('refuse'), is cut down to its largest
        component ('largest': the other points get no coordinate), or is kept
        so that each component is embedded on its own ('each'; an error when
        a component has fewer than d + 2 points, too few for its own embedding).
    gram : (m, m) array, optional
        Centred Gram matrix of the distinct points; with it (or when
        :func:`use_global_gram` applies) the kNN come from the Gram matrix, so
        huge-D data (images) are never copied or upcast.
    d : int
        Target dimension, for the noise level measured on the kNN.
    duplicates : (unique_rows, inverse), optional
        :func:`graph.merge_duplicates` of X when already computed.
    measure_noise : bool
        Measure the noise level on the kNN (skip when :func:`resolve_neighbors` did).
    noise : float, optional
        The noise level when it is not measured here.
    denoise : {'auto', 'none'}
        With 'auto', noisy points (:func:`denoises`) are projected onto their
        manifold before the graph is built on them (:mod:`sakecli.core.denoise`).
    knn : (indices, distances), optional
        The kNN of the distinct points from :func:`resolve_neighbors`; used when it has at least the
        neighbours needed here (its first k are the k nearest: both rank by distance, then index).
    projected : (points, patch, sigma), optional
        What an earlier call on the same X made of the projection (it does not depend on k): reused
        when these points are projected, instead of projecting them again.

    Returns
    -------
    dict with unique_rows (m,), inverse (n,; -1 for dropped rows), knn_indices (m, k),
    knn_distances (m, k), graph (m x m CSR), labels (m,) component of each point
    (0 = the largest), component_sizes, gram (the centred Gram matrix or None),
    noise (:func:`noise_level`, or the ``noise`` given), points (m, D) the projected distinct points
    (None when not projected), denoise_patch (points per projection patch, 0 when not projected),
    noise_sigma (the measured noise sigma, NaN when not projected), placement_patch (points per patch
    that new points placed from these are projected onto, :func:`denoise.placement_patch`; 0: none).
    """
    _graph.check_dynamic_range(X)
    unique_rows, inverse = _graph.merge_duplicates(X) if duplicates is None else duplicates
    _graph.check_distinct_points(unique_rows.size, d)
    if gram is None and use_global_gram(unique_rows.size, X.shape[1]):
        gram = _local.centred_gram(X[unique_rows])
    # one kNN query serves the graph (k) and, when asked, the noise level (noise_probe(d) neighbours)
    wanted = min(max(k, noise_probe(d)), unique_rows.size - 1) if measure_noise else k
    if knn is not None and knn[0].shape == (unique_rows.size, knn[0].shape[1]) and knn[0].shape[1] >= wanted:
        ind, dist = knn
    elif gram is not None:
        ind, dist = _graph.knn_from_gram(gram, wanted)
    else:
        ind, dist = _graph.knn(X[unique_rows], wanted, algorithm)
    noise = noise_level(X[unique_rows], ind, d, gram=gram) if measure_noise else noise
    points, patch, sigma = None, 0, float("nan")
    if denoises(noise, denoise, unique_rows.size, X.shape[1], d):
        # the graph of the projected points (their own kNN): lengths are measured on them from here on
        points, patch, sigma = projected or _denoise.denoise(X[unique_rows], ind, dist, d, algorithm)
        ind, dist = _graph.knn(points, k, algorithm)
    placement = _denoise.placement_patch(patch, sigma, dist[:, 0])
    ind, dist = np.ascontiguousarray(ind[:, :k]), np.ascontiguousarray(dist[:, :k])
    G = _graph.symmetric_graph(ind, dist)
    count, labels, sizes = ranked_components(G)
    if count > 1 and components == "refuse":
        raise ParameterError(
            f"the proximity graph ({{graph.k}} = {k}) is disconnected: "
            f"{_graph.describe_components(sizes)}. Raise {{graph.k}} so that the pieces "
            f"connect, or set {{graph.components}} to 'each' to embed each piece."
        )
    if count > 1 and components == "each" and sizes[-1] < d + 2:
        raise ParameterError(
            f"the proximity graph ({{graph.k}} = {k}) splits the data into "
            f"{_graph.describe_components(sizes)}; a component of {sizes[-1]} points is too few "
            f"to embed on its own in {{dim}} = {d} dimensions (each needs at least {d + 2}). "
            f"Raise {{graph.k}} so that the pieces connect."
        )
    if count > 1 and components == "largest":
        keep = np.flatnonzero(labels == 0)
        new_index = np.full(labels.size, -1, np.int64)
        new_index[keep] = np.arange(keep.size)
        ind, dist = new_index[ind[keep]], dist[keep]
        G = G[keep][:, keep].tocsr()
        G.sort_indices()
        unique_rows = unique_rows[keep]
        inverse = new_index[inverse]
        labels = np.zeros(keep.size, np.int64)
        gram = None if gram is None else gram[np.ix_(keep, keep)]
        points = None if points is None else points[keep]
    return {
        "unique_rows": unique_rows,
        "inverse": inverse,
        "knn_indices": ind,
        "knn_distances": dist,
        "graph": G,
        "labels": labels.astype(np.int64),
        "component_sizes": sizes,
        "gram": gram,
        "noise": noise,
        "points": points,
        "denoise_patch": int(patch),
        "noise_sigma": float(sigma),
        "placement_patch": placement,
    }


def graph_from_arrays(indptr, indices, data):
    """Rebuild the CSR proximity graph from its stored arrays."""
    n = indptr.size - 1
    return sp.csr_matrix((data, indices, indptr), shape=(n, n))


def step_neighborhoods(graph, K, pad_small=False):
    """Geodesic K-neighborhoods: dict with index (m, K+1) and distance (m, K+1).

    ``pad_small``: components of s <= K points get neighbourhoods of s - 1
    (see :func:`neighborhoods.geodesic_neighborhoods`).
    """
    index, distance = _neighborhoods.geodesic_neighborhoods(graph, K, pad_small)
    return {"index": index, "distance": distance}


def ranked_components(graph):
    """Connected components with label 0 the largest (ties: lowest original label).

    Returns
    -------
    count, labels (m,) int64, sizes (largest first)
    """
    count, labels, sizes = _graph.components(graph)
    order = np.argsort(-np.bincount(labels), kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    return count, rank[labels].astype(np.int64), sizes


def disconnected_warning(k, sizes):
    """Message template (``{config.key}`` fields, see :func:`sakecli.params.word`) for an 'each' layout."""
    return (
        f"the proximity graph ({{graph.k}} = {k}) has {_graph.describe_components(sizes)}: each is "
        f"embedded on its own, at its own scale, and they are laid out side by side along the first axis "
        f"(their relative placement carries no meaning). Raise {{graph.k}} to connect them, or set "
        f"{{graph.components}} to 'refuse' to stop on such data."
    )


def small_components_warning(small, K):
    """Message template for components too small for K (``small`` from :func:`small_components`)."""
    shown = ", ".join(f"{size} points (K = {used})" for size, used in small[:5])
    more = f", ... ({len(small) - 5} more)" if len(small) > 5 else ""
    return (
        f"{len(small)} component(s) hold no more than {{neighborhoods.K}} = {K} points: each of their points "
        f"takes the whole component as its neighbourhood: {shown}{more}"
    )


def small_components(index, labels, K):
    """[(size, K used)] of the components whose neighbourhoods hold fewer than K points."""
    sizes = _neighborhoods.neighborhood_sizes(index)
    out = []
    for c in np.unique(labels[sizes < K]):
        out.append((int(np.sum(labels == c)), int(sizes[labels == c].max())))
    return out


def use_global_gram(n, D):
    """True when one n x n Gram matrix is the cheaper route to the local blocks."""
    return D >= GLOBAL_GRAM_MIN_DIM and n * n * 8 <= GLOBAL_GRAM_MAX_BYTES


def step_local(
    X, index, graph, d, correction=True, chunk_size=4096, progress=None, smooth=False, global_gram=None, sink=None
):
    """Local MDS coordinates and affine-kernel bases of every neighborhood.

    Parameters
    ----------
    X : (m, D) distinct points (may be None when ``global_gram`` is given)
    index : (m, K+1) neighborhoods
    graph : CSR proximity graph
    d : int
    correction : bool
    chunk_size : int, neighborhoods per batch (working set O(chunk K^2))
    global_gram : (m, m) array, optional, the centred Gram matrix of X (see
        :func:`use_global_gram`; computed here when it applies and is not given)
    sink : callable, optional
        ``sink(start, stop, chunk)`` receives each chunk's results (rows
        start:stop) instead of their being gathered; then None is returned.

    Returns
    -------
    dict with Y (m, K+1, d), basis (m, K, d), rank (m,), mds_residual (m,),
    n_disconnected (m,)
    """
    n, m = index.shape
    _neighborhoods.check_neighborhood_size(m - 1, d)
    if X is not None and d > X.shape[1]:
        raise ParameterError(f"{{dim}} = {d} must not exceed the data's dimension D = {X.shape[1]}; lower {{dim}}")
    if global_gram is None and use_global_gram(n, X.shape[1]):
        global_gram = _local.centred_gram(X)
    if global_gram is not None:
        X = None

    def unfold(members):
        return _local.local_geometry(_local.gram_blocks(X, members, global_gram), members, graph, d, correction, smooth)

    with threadpool_limits(1):  # small LAPACK calls inside the kernel: one BLAS thread is faster (docs/design.md)
        return _local.local_in_chunks(index, d, unfold, chunk_size, progress, sink)


def step_assemble(index, basis):
    """Q (m x m CSR) from regular neighborhoods and their affine-kernel bases."""
    n = index.shape[0]
    return _assemble.assemble_q(*_assemble.regular_layout(index, basis), n)


def selection_ambiguity(metric_spectrum, d):
    """mu_{d+1} / mu_d of the selection metric: near 0 when exactly d directions carry length.

    Measured (n = 2000-3000): clean roll 0.009, sparse-noise roll 0.06,
    Gaussian-noise roll 0.19, bent 3-D box 2e-4, flat patch 1e-13.
    """
    if metric_spectrum.size <= d or metric_spectrum[d - 1] <= 0:
        return 0.0 if metric_spectrum.size <= d else 1.0
    return float(max(metric_spectrum[d], 0.0) / metric_spectrum[d - 1])


def default_modes(d):
    """Eigenvectors searched for the embedding subspace: d + 2 (see :func:`step_solve`)."""
    return d + 2


def spectral_gap(values, d):
    """lambda_{d+1} / lambda_d of Q v = lambda N v: large when the d lowest modes are the affine ones."""
    if values.size <= d or values[d - 1] <= 0:
        return float("inf") if values.size > d else float("nan")
    return float(values[d] / values[d - 1])


#: alignment sweeps given to every candidate before the best one is finished
PROBE_SWEEPS = 3
#: spectral gap below which the metric map of all the modes is a candidate beside the first d modes
METRIC_GAP = 30.0


def _probed_candidate(name, modes, index, Y, d, edges, N, solve_N, mds_residual):
    """One candidate of :func:`step_solve`: its spectral map at true scale, the self-check, a short finish."""
    spectral, M, residual = _solve.select_embedding(modes, index, Y, d, True, edges)
    Z, info = _isometric.align_to_local(spectral, index, Y, N, iterations=PROBE_SWEEPS, solve=solve_N)
    return {
        "name": name,
        "spectral": spectral,
        "metric": M,
        "residual": residual,
        "Z": Z,
        "energy": info["energy"],
        "spectral_check": _selfcheck.check_embedding(spectral, index, Y, mds_residual),
    }


def step_solve(
    Q,
    index,
    Y,
    basis,
    d,
    rescale=True,
    seed=0,
    tol=0.0,
    v0=None,
    modes=None,
    edges=None,
    method="auto",
    progress=None,
    mds_residual=None,
    check_spectral=True,
):
    """The embedding from Q: normalized lowest modes, a checked choice among them, the isometric finish.

    1. The ``modes`` (default d + 2) lowest modes of Q v = lambda N v, N the
       local variance form (:func:`assemble.local_variance_form`).  The paper
       takes the lowest eigenvectors of Q itself (N = I); there the quotient of
       an affine function falls with the square of its axis' length, so on
       long, thin manifolds and on 3-manifolds the short axis sorts above
       non-affine modes of the long one and is lost (height-5 roll: affine_error
       0.056 with N = I; the two lowest modes with N: 1.6e-3, spectral gap 106).
       With N every affine function has about the same quotient whatever its
       length.
    2. Candidate maps of the modes: the first d modes, and, where the spectral
       gap lambda_{d+1} / lambda_d is below METRIC_GAP (or the first d modes
       fail the self-check, :mod:`selfcheck`), the d-dimensional map of all the
       modes whose metric best matches the local lengths
       (:func:`solve.select_embedding`).  A small gap means non-affine modes
       sit close to the affine ones and mix into them; the metric map unmixes
       them (gallery S-curve, n = 200, gap 7: affine_error 4.0e-3 against
       3.2e-2).  With a large gap the first d modes are already clean and the
       extra modes can only mix harmonics of a long axis into a thin one, a
       bend no local check sees (measured gaps 59-380 on rolls of aspect 30:1
       to 60:1, residual of the height 0.06-0.14 with the metric map against
       0.01-0.03 without; the metric map also fit the local unfoldings 8%
       better there, so the fit alone cannot decide).
    3. Each candidate gets PROBE_SWEEPS sweeps of the isometric finish
       (:func:`isometric.align_to_local`, local-global alignment to the local
       unfoldings); the one whose output then fits the local unfoldings better
       (lower alignment energy) among those whose spectral map passes the
       self-check is kept and finished.  Then one global metric fit sets the
       final scale: on the local pairs, or on ``edges`` = (indices, lengths)
       when given (exact edge lengths of a precomputed graph, whose local
       unfoldings have no curvature correction).  For points the local pairs
       are the truer scale since the local unfoldings measure arcs, while kNN
       edges are chords (clean roll (10, 20): rigid_error 3.3e-4 from the local
       pairs, 1.1e-3 from the kNN edges; affine_error 3.0e-4).  Without
       ``rescale``: the chosen map in unit-variance principal coordinates.

    ``progress(event, value)`` follows the eigensolver (:func:`solve.lowest_eigenvectors`);
    ``check_spectral`` adds the self-check failures of the chosen spectral map to the output's.

    Returns
    -------
    dict with Z (m, d), eigenvalues (modes,), eigenvectors (m, modes), metric
    (modes, modes), metric_spectrum (modes,), ambiguity (:func:`selection_ambiguity`), metric_residual,
    spectral_gap, selected ('metric' or 'first'), spectral_check and check (:func:`selfcheck.check_embedding`
    of the chosen spectral map and of the output), relative_position_error (m,), n_solves, factorization
    """
    modes = default_modes(d) if modes is None else int(modes)
    modes = max(d, min(modes, Q.shape[0] - 2))
    N = _assemble.local_variance_form(index)
    values, vectors, info = _solve.lowest_eigenvectors(
        Q, modes, seed=seed, tol=tol, v0=v0, method=method, intrinsic_dim=d, progress=progress, normalization=N
    )
    # scale every mode to unit mean square before the metric fit
    V = vectors / np.sqrt(np.maximum(np.mean(vectors * vectors, axis=0), 1e-300))
    gap = spectral_gap(values, d)
    solve_N = _isometric.factorize_normalization(N, method)
    candidates = [_probed_candidate("first", V[:, :d], index, Y, d, edges, N, solve_N, mds_residual)]
    if modes > d and (gap < METRIC_GAP or candidates[0]["spectral_check"]["failures"]):
        candidates.append(_probed_candidate("metric", V, index, Y, d, edges, N, solve_N, mds_residual))
    passing = [c for c in candidates if not c["spectral_check"]["failures"]] or candidates
    best = min(passing, key=lambda c: c["energy"])
    selected, M, residual, spectral_check = best["name"], best["metric"], best["residual"], best["spectral_check"]
    spectrum = np.linalg.eigvalsh(M)[::-1]
    ambiguity = selection_ambiguity(spectrum, d) if selected == "metric" else 0.0
    Z, finish = _isometric.align_to_local(
        best["Z"], index, Y, N, solve=solve_N, iterations=_isometric.ALIGN_ITERATIONS - PROBE_SWEEPS
    )
    if rescale:
        M2, _ = _solve.fit_metric_edges(Z, *edges) if edges is not None else _solve.fit_metric(Z, index, Y)
        Z = _solve.metric_map(Z, M2, d)
    check = _selfcheck.check_embedding(Z, index, Y, mds_residual, ambiguity)
    # a failure of the spectral map is a failure of the output, even where the finish hides it locally
    # (a folded rolled box: distortion 0.21 before the finish, 0.04 after, affine_error 0.11); not for a
    # precomputed graph, whose uncorrected unfoldings leave the spectral map poor (S-curve: distortion
    # 1.44, spectral gap 1.2) and the finish repairs it (affine_error 0.013, Isomap 0.016)
    if check_spectral:
        check["failures"] = check["failures"] + [
            f"before the isometric finish, {f}" for f in spectral_failures_reported(spectral_check)
        ]
    if not rescale:
        Z = _solve.principal_axes(best["spectral"])
        Z = Z / np.sqrt(np.mean(Z * Z, axis=0))
    return {
        "Z": Z,
        "eigenvalues": values,
        "eigenvectors": vectors,
        "metric": M,
        "metric_spectrum": spectrum,
        "ambiguity": ambiguity,
        "metric_residual": residual,
        "spectral_gap": gap,
        "selected": selected,
        "alignment_energy": finish["energy"],
        "spectral_check": spectral_check,
        "check": check,
        "relative_position_error": _solve.relative_position_error(Z, index, basis),
        "n_solves": info["n_solves"],
        "factorization": info["method"],
    }


#: the spectral map's median distortion above which it counts as a failure of the output (the output's own
#: limit is selfcheck.DISTORTION_LIMIT, 0.1)
SPECTRAL_DISTORTION_LIMIT = 0.2


def spectral_failures_reported(spectral_check):
    """The spectral map's self-check failures that count against the output (:func:`step_solve`).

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


def check_attrs(check):
    """The self-check of :func:`step_solve` as flat, storable attributes (``check_failures`` a list)."""
    return {
        "check_distortion": check["distortion"],
        "check_folded": check["folded"],
        "check_foreign": check["foreign"],
        "check_local_residual": check["local_residual"],
        "check_failures": list(check["failures"]),
    }


def step_solve_components(Q, index, Y, basis, d, labels, edges=None, mds_residual=None, **kw):
    """:func:`step_solve` on each connected component, laid out side by side along the first axis.

    Neighborhoods never cross components, so Q is block diagonal; each block
    has its own constant null vector and is solved alone, at its own true
    scale.  See :func:`layout_components` for the placement.

    Returns
    -------
    the dict of :func:`step_solve` for the largest component (label 0), with Z,
    relative_position_error covering every point, and ``component_eigenvalues``.
    """
    n_comp = int(labels.max()) + 1 if labels.size else 1
    if n_comp == 1:
        return step_solve(Q, index, Y, basis, d, edges=edges, mds_residual=mds_residual, **kw)
    n = Q.shape[0]
    rpe = np.empty(n)
    distortion = np.empty(n)
    parts, result, eig, failures = [], None, [], []
    for c in range(n_comp):
        rows = np.flatnonzero(labels == c)
        local = np.full(n, -1, np.int64)
        local[rows] = np.arange(rows.size)
        sub_edges = None if edges is None else (local[edges[0][rows]], edges[1][rows])
        res = step_solve(
            Q[rows][:, rows].tocsr(),
            local[index[rows]],
            Y[rows],
            basis[rows],
            d,
            edges=sub_edges,
            mds_residual=None if mds_residual is None else mds_residual[rows],
            **kw,
        )
        parts.append((rows, res["Z"]))
        rpe[rows] = res["relative_position_error"]
        distortion[rows] = res["check"]["per_point_distortion"]
        failures += [f"component {c} ({rows.size} points): {f}" for f in res["check"]["failures"]]
        eig.append(res["eigenvalues"])
        if c == 0:
            result = res
    Z = np.empty((n, d))
    for (rows, _), z in zip(parts, layout_components([z for _, z in parts])):
        Z[rows] = z
    result = dict(result)
    result.update(
        Z=Z,
        relative_position_error=rpe,
        component_eigenvalues=eig,
        check=dict(result["check"], per_point_distortion=distortion, failures=failures),
    )
    return result


#: gap between neighbouring components, as a fraction of the smaller one's largest extent
COMPONENT_GAP = 0.1


def layout_components(parts):
    """Place separately embedded components side by side, each at its own scale.

    Component c + 1 starts right of component c along the first axis, with a
    gap of :data:`COMPONENT_GAP` times the smaller one's largest extent, and
    its leftmost point level with c's rightmost point in the other axes: the
    two are separated by a slab (no overlap) and their distance is the gap.

    Parameters
    ----------
    parts : list of (m_c, d) arrays

    Returns
    -------
    list of (m_c, d) arrays, the moved components
    """
    out = []
    for z in parts:
        z = z - z[np.argmin(z[:, 0])]  # leftmost point at the origin
        if out:
            prev = out[-1]
            right = prev[np.argmax(prev[:, 0])]
            extent = min(float(np.ptp(prev, axis=0).max()), float(np.ptp(z, axis=0).max()))
            gap = COMPONENT_GAP * extent if extent > 0 else 1.0
            z = z + right + np.eye(z.shape[1])[0] * gap
        out.append(z)
    return out
