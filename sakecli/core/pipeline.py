"""The embedding as a chain of steps, shared by the stages (disk) and the estimator (memory).

Each step is a pure function of arrays; ``progress`` is an optional callable
``progress(done, total)`` used for long loops.
"""

import numpy as np
import scipy.sparse as sp
from threadpoolctl import threadpool_limits

from ..errors import DataError
from . import assemble as _assemble
from . import graph as _graph
from . import local as _local
from . import neighborhoods as _neighborhoods
from . import solve as _solve

#: use one global Gram matrix X X^T when D is large and n x n fits in this many bytes
GLOBAL_GRAM_MAX_BYTES = 1 << 30
#: ... and D is at least this
GLOBAL_GRAM_MIN_DIM = 64


#: median normal-energy fraction of the kNN patches above which data counts as noisy
NOISE_THRESHOLD = 2e-3


def noise_level(X, knn_indices, d, chunk=4096, gram=None):
    """Median fraction of each kNN patch's variance outside its top-d PCA plane.

    Clean samples of a smooth manifold give (curvature x patch size)^2, about
    1e-4 to 1e-3 on the Swiss roll; normal noise of sigma = 0.28 gives 4e-2.

    Parameters
    ----------
    X : (n, D) points
    knn_indices : (n, k) nearest neighbours
    d : int

    Returns
    -------
    float
    """
    n = X.shape[0]
    members = np.concatenate([np.arange(n)[:, None], knn_indices], axis=1)
    global_gram = gram
    if global_gram is None and use_global_gram(n, X.shape[1]):
        global_gram = _local.centred_gram(X)
    fractions = np.empty(n)
    with threadpool_limits(1):
        for start in range(0, n, chunk):
            G = _local.gram_blocks(X, members[start:start + chunk], global_gram)
            w = np.linalg.eigvalsh(G)[:, ::-1]
            fractions[start:start + chunk] = w[:, d:].sum(axis=1) / np.maximum(w.sum(axis=1), 1e-300)
    return float(np.median(fractions))


def default_neighbors(d, noisy):
    """(k, K) defaults: (max(8, 4d), 2k) on clean data, (max(15, 4d), 5k) on noisy data.

    Measured on the Swiss roll (n = 2000): clean, (8, 16) gave affine_error
    1.5e-3; with Gaussian normal noise sigma = 0.28, (8, 16) failed (0.23)
    while (15, 75) gave 6.9e-3 (Isomap 1.9e-2); with sparse noise (15, 75)
    gave 2.4e-3 (Isomap 1.6e-2).
    """
    k = max(15, 4 * d) if noisy else max(8, 4 * d)
    return k, (5 * k if noisy else 2 * k)


def resolve_neighbors(X, d, k=None, K=None, algorithm="auto", gram=None, distinct=False):
    """Resolve unset k / K from the noise level of the (distinct) points X.

    ``gram`` is the centred Gram matrix of the distinct points, when known;
    ``distinct`` says X holds no duplicate rows (no merge needed).

    Returns
    -------
    k, K : int
    noise : float, see :func:`noise_level` (also decides how the final scale is fitted);
        None when k and K are both given (then :func:`step_graph` measures it)
    """
    if k is not None and K is not None:
        return int(k), int(K), None  # the graph stage measures the noise level on its own kNN
    if not distinct:
        X = X[_graph.merge_duplicates(X)[0]]
    probe = k if k is not None else max(8, 4 * d)
    n = X.shape[0]
    probe = min(probe, n - 1)
    if gram is None and use_global_gram(n, X.shape[1]):
        gram = _local.centred_gram(X)
    ind = _graph.knn_from_gram(gram, probe)[0] if gram is not None else _graph.knn(X, probe, algorithm)[0]
    noise = noise_level(X, ind, d, gram=gram)
    dk, dK = default_neighbors(d, noise > NOISE_THRESHOLD)
    k = int(k) if k is not None else min(dk, n - 2)
    K = int(K) if K is not None else max(k, min(dK if k == dk else dK * k // dk, n - 1))
    return k, K, noise


def is_noisy(noise):
    """True when :func:`noise_level` says the samples are noisy."""
    return noise is not None and noise > NOISE_THRESHOLD


COMPONENT_POLICIES = ("refuse", "largest", "each")


def step_graph(X, k, algorithm="auto", components="refuse", gram=None, d=2, duplicates=None,
               measure_noise=True):
    """Merge duplicate points, build the symmetric kNN graph and check its connectivity.

    Parameters
    ----------
    X : (n, D)
    k : int
    algorithm : kNN search
    components : {'refuse', 'largest', 'each'}
        A disconnected graph is an error ('refuse'), is cut down to its largest
        component ('largest': the other points get no coordinate), or is kept
        so that each component is embedded on its own ('each').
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

    Returns
    -------
    dict with unique_rows (m,), inverse (n,; -1 for dropped rows), knn_indices (m, k),
    knn_distances (m, k), graph (m x m CSR), labels (m,) component of each point
    (0 = the largest), component_sizes, gram (the centred Gram matrix or None),
    noise (:func:`noise_level` on the first max(8, 4d) neighbours, or None).
    """
    unique_rows, inverse = _graph.merge_duplicates(X) if duplicates is None else duplicates
    if gram is None and use_global_gram(unique_rows.size, X.shape[1]):
        gram = _local.centred_gram(X[unique_rows])
    if gram is not None:
        ind, dist = _graph.knn_from_gram(gram, k)
    else:
        ind, dist = _graph.knn(X[unique_rows], k, algorithm)
    noise = noise_level(X[unique_rows], ind[:, :max(1, min(k, max(8, 4 * d)))], d, gram=gram) \
        if measure_noise else None
    G = _graph.symmetric_graph(ind, dist)
    count, labels, sizes = _graph.components(G)
    if count > 1 and components == "refuse":
        raise DataError(f"the proximity graph (k = {k}) is disconnected: "
                        f"{_graph.describe_components(sizes)}. Raise graph.k so that the "
                        f"pieces connect, or set graph.components to 'largest' or 'each'.")
    # relabel so that 0 is the largest component (ties: lowest label)
    order = np.argsort(-np.bincount(labels), kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    labels = rank[labels]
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
    return {"unique_rows": unique_rows, "inverse": inverse, "knn_indices": ind, "knn_distances": dist,
            "graph": G, "labels": labels.astype(np.int64), "component_sizes": sizes, "gram": gram,
            "noise": noise}


def graph_from_arrays(indptr, indices, data):
    """Rebuild the CSR proximity graph from its stored arrays."""
    n = indptr.size - 1
    return sp.csr_matrix((data, indices, indptr), shape=(n, n))


def step_neighborhoods(graph, K):
    """Geodesic K-neighborhoods: dict with index (m, K+1) and distance (m, K+1)."""
    index, distance = _neighborhoods.geodesic_neighborhoods(graph, K)
    return {"index": index, "distance": distance}


def use_global_gram(n, D):
    """True when one n x n Gram matrix is the cheaper route to the local blocks."""
    return D >= GLOBAL_GRAM_MIN_DIM and n * n * 8 <= GLOBAL_GRAM_MAX_BYTES


def step_local(X, index, graph, d, correction=True, chunk_size=4096, progress=None, smooth=False,
               global_gram=None, sink=None):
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
    if X is not None and d >= X.shape[1]:
        raise DataError(f"dim = {d} must be smaller than the data's dimension D = {X.shape[1]}")
    if global_gram is None and use_global_gram(n, X.shape[1]):
        global_gram = _local.centred_gram(X)
    if global_gram is not None:
        X = None
    out = None
    if sink is None:
        out = {"Y": np.empty((n, m, d)), "basis": np.empty((n, m - 1, d)), "rank": np.empty(n, np.int64),
               "mds_residual": np.empty(n), "n_disconnected": np.empty(n, np.int64)}

        def sink(start, stop, res):
            for key in out:
                out[key][start:stop] = res[key]

    with threadpool_limits(1):  # small LAPACK calls inside the kernel: one BLAS thread is faster (DESIGN.md)
        for start in range(0, n, chunk_size):
            stop = min(n, start + chunk_size)
            members = index[start:stop]
            gram = _local.gram_blocks(X, members, global_gram)
            sink(start, stop, _local.local_geometry(gram, members, graph, d, correction, smooth))
            if progress is not None:
                progress(stop, n)
    return out


def step_assemble(index, basis):
    """Q (m x m CSR) from regular neighborhoods and their affine-kernel bases."""
    n = index.shape[0]
    return _assemble.assemble_q(*_assemble.regular_layout(index, basis), n)


#: selection_ambiguity above which `sake run` warns
AMBIGUITY_WARNING = 0.25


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


def step_solve(Q, index, Y, basis, d, rescale=True, seed=0, tol=0.0, v0=None, modes=None, edges=None,
               method="auto", progress=None):
    """Lowest eigenvectors of Q, the choice of the embedding subspace, the metric rescale.

    The paper takes eigenvectors 2..d+1.  On long, thin or coarsely sampled
    manifolds the errors of the local unfoldings bend those modes (or let a
    non-affine "harmonic" undercut a true coordinate), so ``modes`` > d lowest
    eigenvectors are computed and the d-dimensional map of them whose metric
    best matches the local lengths is kept (:func:`solve.select_embedding`).
    Measured on the clean Swiss roll, n = 2000, affine_error for d / d+1 / d+2
    / d+6 modes: (10,10) 1.7e-3 / 1.2e-3 / 5.2e-4 / 1.5e-2; (8,24) 8.0e-3 /
    6.4e-3 / 1.2e-3 / 1.8e-2; (10,30) 7.0e-3 / 4.5e-3 / 3.1e-3 / 3.3e-2.  Too
    many modes overfit the local errors, hence the default d + 2.
    ``edges`` = (knn_indices, knn_distances) sets the final scale on the
    graph edges (:func:`solve.fit_metric_edges`); give it for clean data only:
    ``progress(event, value)`` follows the eigensolver (:func:`solve.lowest_eigenvectors`);
    normal noise lengthens every chord (Gaussian-noise roll: rigid_error
    1.2e-2 from the local pairs, 4.1e-2 from the edges).

    Returns
    -------
    dict with Z (m, d), eigenvalues (modes,), eigenvectors (m, modes), metric
    (modes, modes), metric_spectrum (modes,), ambiguity (:func:`selection_ambiguity`), metric_residual,
    relative_position_error (m,), n_solves
    """
    modes = default_modes(d) if modes is None else int(modes)
    modes = max(d, min(modes, Q.shape[0] - 2))
    values, vectors, info = _solve.lowest_eigenvectors(Q, modes, seed=seed, tol=tol, v0=v0, method=method,
                                                       intrinsic_dim=d, progress=progress)
    # unit-norm eigenvectors have entries ~ 1/sqrt(n): scale before the metric fit
    V = vectors * np.sqrt(vectors.shape[0])
    Z, M, residual = _solve.select_embedding(V, index, Y, d, rescale, edges)
    spectrum = np.linalg.eigvalsh(M)[::-1]
    return {"Z": Z, "eigenvalues": values, "eigenvectors": vectors, "metric": M,
            "metric_spectrum": spectrum, "ambiguity": selection_ambiguity(spectrum, d),
            "metric_residual": residual,
            "relative_position_error": _solve.relative_position_error(Z, index, basis),
            "n_solves": info["n_solves"], "factorization": info["method"]}


def step_solve_components(Q, index, Y, basis, d, labels, edges=None, **kw):
    """:func:`step_solve` on each connected component, placed side by side along the first axis.

    Neighborhoods never cross components, so Q is block diagonal; each block
    has its own constant null vector and is solved alone.  Component c's
    embedding is shifted past the previous ones with a gap of a tenth of the
    widest component.

    Returns
    -------
    the dict of :func:`step_solve` for the largest component (label 0), with Z,
    relative_position_error covering every point, and ``component_eigenvalues``.
    """
    n_comp = int(labels.max()) + 1 if labels.size else 1
    if n_comp == 1:
        return step_solve(Q, index, Y, basis, d, edges=edges, **kw)
    n = Q.shape[0]
    Z = np.empty((n, d))
    rpe = np.empty(n)
    parts, result, eig = [], None, []
    for c in range(n_comp):
        rows = np.flatnonzero(labels == c)
        local = np.full(n, -1, np.int64)
        local[rows] = np.arange(rows.size)
        sub_edges = None if edges is None else (local[edges[0][rows]], edges[1][rows])
        res = step_solve(Q[rows][:, rows].tocsr(), local[index[rows]], Y[rows], basis[rows], d,
                         edges=sub_edges, **kw)
        parts.append((rows, res["Z"]))
        rpe[rows] = res["relative_position_error"]
        eig.append(res["eigenvalues"])
        if c == 0:
            result = res
    gap = 0.1 * max(np.ptp(z[:, 0]) for _, z in parts)
    offset = 0.0
    for rows, z in parts:
        Z[rows] = z - z[:, 0].min() + offset
        offset += np.ptp(z[:, 0]) + gap
    result = dict(result)
    result.update(Z=Z, relative_position_error=rpe, component_eigenvalues=eig)
    return result
