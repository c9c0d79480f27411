"""Out-of-sample extension: place new points into a fitted embedding.

For each new point x (paper §5 lists out-of-sample extension as future work;
this follows §2.2–2.4 for one extra point and keeps the training embedding
fixed):

1. its k nearest training points become its proximity-graph edges;
2. bounded Dijkstra from x, through those edges and then the training graph,
   settles its geodesic K-neighborhood N(x) (training points only);
3. P = {x} ∪ N(x) is unfolded as in §2.3: Gram block, PCA tangent
   coordinates, corrected local distances, local MDS -> y_x, y_j;
4. x is placed by its affine relation to its neighbours: the affine map
   y -> z fitted by least squares on the pairs (y_j, z_j), j in N(x), applied
   to y_x.  Equivalently z_x = sum_j w_j z_j where w is the minimum-norm set of
   affine weights (sum w_j = 1) reproducing y_x from the y_j: the "relative
   coordinates" of §2.4 of x with respect to its neighbours, applied to their
   fitted positions.

A new point that coincides with a training point (distance exactly 0) is that
point, as in the fit where duplicate rows share one coordinate: it gets its
training coordinate.  After a landmark fit the training points of the graph
are the landmarks only; the other training rows are passed as ``known`` rows
(:func:`transform_points`), so that a new point equal to any of them gets its
fitted coordinate too.
"""

import threading

import numba
import numpy as np
import scipy.sparse as sp
from threadpoolctl import threadpool_limits

from . import denoise as _denoise
from .kernels.dijkstra import bounded_dijkstra_seeded
from .kernels.local import placement_kernel
from .local import point_set_grams
from .precomputed import shortest_per_row


def seeded_dijkstra(indptr, indices, weights, seed_nodes, seed_dists, n_settle):
    """Bounded Dijkstra from new points that are joined to the graph by seed edges.

    Parameters
    ----------
    indptr, indices, weights : arrays
        The training graph in CSR form (m nodes).
    seed_nodes : (c, s) int64
        Training nodes adjacent to each new point (-1 = no edge).
    seed_dists : (c, s) float64
        Lengths of those edges.
    n_settle : int
        Training nodes to settle per new point (K).

    Returns
    -------
    index : (c, n_settle) int64, settled training nodes by graph distance (-1 past count)
    dist : (c, n_settle) float64, their distances from the new point
    count : (c,) int64
    """
    n_blocks = max(1, min(seed_nodes.shape[0], 4 * numba.get_num_threads()))
    return bounded_dijkstra_seeded(
        indptr,
        indices,
        weights,
        np.ascontiguousarray(seed_nodes, np.int64),
        np.ascontiguousarray(seed_dists, np.float64),
        int(n_settle),
        n_blocks,
    )


def new_point_neighborhoods(graph, seed_nodes, seed_dists, K):
    """The K training points nearest each new point through the graph (:func:`seeded_dijkstra`).

    Returns
    -------
    (c, K) int64.  A point that reaches only s < K training points (a
    component smaller than K, embedded with its whole self as neighbourhood)
    has its last K - s entries repeat its nearest one; one that reaches none
    raises ValueError.
    """
    index, _, count = seeded_dijkstra(
        graph.indptr.astype(np.int64),
        graph.indices.astype(np.int64),
        graph.data.astype(np.float64),
        seed_nodes.astype(np.int64),
        seed_dists.astype(np.float64),
        int(K),
    )
    if np.any(count < 1):
        bad = int(np.flatnonzero(count < 1)[0])
        raise ValueError(f"new point {bad} has no edge to a training point")
    short = np.flatnonzero(count < K)
    if short.size:
        filled = np.arange(K)[None, :] < count[short, None]
        index[short] = np.where(filled, index[short], index[short, :1])
    return index


def augmented_graph(graph, seed_nodes, seed_dists):
    """The training graph with c new nodes (m .. m+c-1) joined by their seed edges.

    Edges are symmetric; new nodes are never joined to each other, so a local
    shortest path inside {x} ∪ N(x) only uses x's own edges and training edges.

    Parameters
    ----------
    graph : (m, m) CSR
    seed_nodes : (c, s) int64 (-1 = none)
    seed_dists : (c, s) float64

    Returns
    -------
    (m+c, m+c) CSR with sorted indices
    """
    m = graph.shape[0]
    c = seed_nodes.shape[0]
    ok = seed_nodes >= 0
    rows = np.repeat(np.arange(c), seed_nodes.shape[1])[ok.ravel()] + m
    cols = seed_nodes[ok]
    vals = seed_dists[ok].astype(np.float64)
    E = sp.csr_matrix((vals, (rows, cols)), shape=(m + c, m + c))
    G = sp.block_diag([graph, sp.csr_matrix((c, c))], format="csr") + E + E.T
    G = sp.csr_matrix(G)
    G.sort_indices()
    return G


def affine_placement(Y, Z_neighbors):
    """Place each centre by the least-squares affine map from its neighbours' local to global coordinates.

    Parameters
    ----------
    Y : (c, K+1, d) local coordinates, the new point first
    Z_neighbors : (c, K, d') fitted coordinates of the K neighbours

    Returns
    -------
    Z : (c, d') placed points
    weights : (c, K) the affine weights (each row sums to 1) with Z = weights @ Z_neighbors
    """
    c, m, d = Y.shape
    centre = Y[:, 1:, :].mean(axis=1, keepdims=True)
    A = Y[:, 1:, :] - centre  # (c, K, d)
    a0 = Y[:, 0, :] - centre[:, 0, :]  # (c, d)
    # minimum-norm weights w with sum w = 1 and A^T w = a0: w = 1/K + pinv(A^T) a0 (A has centred columns)
    pinv = np.linalg.pinv(np.swapaxes(A, 1, 2), rcond=1e-10)  # (c, K, d)
    weights = 1.0 / (m - 1) + np.einsum("ckd,cd->ck", pinv, a0)
    return np.einsum("ck,cke->ce", weights, Z_neighbors), weights


def knn_seeds(nbrs, X_train, X_new, k):
    """The k nearest training points of each new point, with exact distances.

    Parameters
    ----------
    nbrs : a fitted index of the training points with scikit-learn's ``kneighbors``
        (:class:`sakecli.core.graph.NearestIndex`, or sklearn.neighbors.NearestNeighbors)
    X_train : (m, D) the training points
    X_new : (c, D)
    k : int

    Returns
    -------
    indices : (c, k) int64, distances : (c, k) float64 (recomputed exactly, so a
    coincident point has distance 0 whatever the search algorithm)
    """
    _, ind = nbrs.kneighbors(X_new, n_neighbors=k)
    diff = X_train[ind].astype(np.float64) - np.asarray(X_new, np.float64)[:, None, :]
    dist = np.sqrt(np.einsum("ckD,ckD->ck", diff, diff))
    order = np.argsort(dist, axis=1, kind="stable")
    return np.take_along_axis(ind, order, 1).astype(np.int64), np.take_along_axis(dist, order, 1)


def transform_chunk(X_new, X_train, graph, Z, seed_nodes, seed_dists, K, d, correction=True, snap=True, smooth=False):
    """Out-of-sample coordinates of a chunk of new points (see the module docstring), step by step.

    No front end calls it: it is the oracle the compiled one-pass placement (:func:`place_chunk`) is
    tested against (tests/core/test_placement_kernels.py), written out in numpy.

    Parameters
    ----------
    X_new : (c, D) new points
    X_train : (m, D) the distinct training points
    graph : (m, m) CSR training proximity graph
    Z : (m, d') fitted embedding of the distinct training points
    seed_nodes, seed_dists : (c, s) each new point's graph edges (its k nearest training points)
    K : int, geodesic neighborhood size
    d : int, intrinsic dimension of the local unfolding
    correction : bool, geodesic curvature correction (§2.3)
    snap : bool, a point at distance 0 from a training point takes that point's coordinate
    smooth : bool, the fit's local smoothing (:func:`sakecli.core.steps.step_local`), so the new
        neighborhoods are unfolded exactly like the training ones

    Returns
    -------
    dict with Z (c, d'), neighbors (c, K) int64 training indices, weights (c, K),
    mds_residual (c,), n_disconnected (c,), snapped (c,) bool
    """
    index = new_point_neighborhoods(graph, seed_nodes, seed_dists, K)
    P = np.concatenate([np.asarray(X_new)[:, None, :], X_train[index]], axis=1)
    with threadpool_limits(1):  # small LAPACK calls inside the kernel (as steps.step_local)
        Znew, weights, residual, n_disc = placement_kernel(
            point_set_grams(P),
            index,
            np.ascontiguousarray(seed_nodes, np.int64),
            graph.indptr.astype(np.int64),
            graph.indices.astype(np.int64),
            np.ascontiguousarray(Z, np.float64),
            int(d),
            bool(correction),
            bool(smooth),
        )
    return _snapped(
        {"Z": Znew, "neighbors": index, "weights": weights, "mds_residual": residual, "n_disconnected": n_disc},
        Z,
        seed_nodes,
        seed_dists,
        snap,
    )


def _snapped(out, Z, seed_nodes, seed_dists, snap):
    """``out`` with a ``snapped`` flag; with ``snap``, points at distance 0 from a training point take its Z."""
    out["snapped"] = np.zeros(out["Z"].shape[0], bool)
    if snap:
        out["snapped"] = (seed_dists[:, 0] == 0) & (seed_nodes[:, 0] >= 0)
        out["Z"][out["snapped"]] = Z[seed_nodes[out["snapped"], 0]]
    return out


def transform_chunk_precomputed(seed_nodes, seed_dists, graph, Z, K, d, snap=True):
    """Out-of-sample coordinates from distances only (``metric='precomputed'``).

    The new point's unfolding uses the shortest-path distances inside
    {x} ∪ N(x) through its own edges and the training edges, then classical MDS
    (no Gram block, hence no curvature correction; see
    :mod:`sakecli.core.precomputed`).

    Parameters
    ----------
    seed_nodes, seed_dists : (c, s) each new point's stored distances to training points
    graph : (m, m) CSR training distance graph
    Z : (m, d') fitted embedding
    K, d : int

    Returns
    -------
    dict as :func:`transform_chunk`
    """
    from .precomputed import local_geometry_from_graph

    c = seed_nodes.shape[0]
    m = graph.shape[0]
    index = new_point_neighborhoods(graph, seed_nodes, seed_dists, K)
    members = np.concatenate([np.arange(m, m + c, dtype=np.int64)[:, None], index], axis=1)
    G = augmented_graph(graph, seed_nodes, seed_dists)
    loc = local_geometry_from_graph(members, G, d)
    Znew, weights = affine_placement(loc["Y"], Z[index])
    return _snapped(
        {
            "Z": Znew,
            "neighbors": index,
            "weights": weights,
            "mds_residual": loc["mds_residual"],
            "n_disconnected": loc["n_disconnected"],
        },
        Z,
        seed_nodes,
        seed_dists,
        snap,
    )


def sparse_row_seeds(D_new, k=None):
    """Seed edges from a sparse (c, m) matrix of distances to training points.

    Parameters
    ----------
    D_new : (c, m) scipy.sparse, stored entries = distances
    k : int, optional, keep the k shortest of each row (all when None)

    Returns
    -------
    seed_nodes (c, s) int64 (-1 padded), seed_dists (c, s) float64, sorted by distance
    """
    D_new = sp.csr_matrix(D_new, dtype=np.float64)
    D_new.sort_indices()
    return shortest_per_row(D_new, k)


def bounded_chunk_size(chunk_size, K, D):
    """Points per chunk of :func:`transform_points`: at most ``chunk_size``, and the chunk's coordinate
    blocks (c (K+1) D numbers) at most 2^26 numbers for huge D."""
    return max(1, min(int(chunk_size), (1 << 26) // max(1, (K + 1) * D)))


def projected_onto_fit(X_new, X_train, nbrs, patch, d):
    """New points moved onto the fit's surface: the MLS fit of their ``patch`` nearest training points.

    For a fit whose training points were projected (:mod:`sakecli.core.denoise`):
    a new point of the same noisy distribution is put on the same surface
    before it is placed.

    Returns
    -------
    (c, D) float64
    """
    ind = nbrs.kneighbors(X_new, n_neighbors=min(patch, X_train.shape[0]), return_distance=False)
    return _denoise.project_onto(X_train[ind], X_new, d)


def place_chunk(
    X_new, X_train, graph, Z, nbrs, k, K, d, correction=True, snap=True, smooth=False, patch=0, arrays=None
):
    """Out-of-sample coordinates of one chunk of new points: its kNN seeds, then the steps of
    :func:`transform_chunk` in one compiled pass per point (:func:`sakecli.core.kernels.placement.place_kernel`;
    the same steps as :func:`knn_seeds` then :func:`transform_chunk`, equal to rounding).

    Parameters
    ----------
    X_new : (c, D)
    X_train, graph, Z, nbrs, k, K, d, correction, snap, smooth, patch : see :func:`transform_points`
    arrays : :func:`graph_arrays` of graph, optional (computed here when None)

    Returns
    -------
    dict as :func:`transform_chunk`, plus seed_nodes (c, k) and seed_dists (c, k)
    """
    from .kernels.placement import place_kernel
    from .native import call_interruptibly

    if patch:
        X_new = projected_onto_fit(X_new, X_train, nbrs, patch, d)
    X_new = np.ascontiguousarray(X_new, np.float64)
    order = spatial_order(X_new)  # nearby points one after the other: they share training points in cache
    candidates = knn_candidates(nbrs, X_new[order], k)
    indptr, indices, lengths = graph_arrays(graph) if arrays is None else arrays
    marks, best, base = search_scratch(indptr.size - 1, X_new.shape[0])
    with one_blas_thread():  # the rare full eigensolve inside the kernel (as steps.step_local)
        # in a thread of its own (:func:`sakecli.core.native.call_interruptibly`): a placement chunk of the default
        # 65,536 rows takes about a second (more under load, and its first call loads the compiled kernel), which
        # an interrupt no longer waits for; the thread costs ~6 ms a chunk
        seeds, dists, index, Znew, weights, residual, n_disc, count = call_interruptibly(
            place_kernel,
            X_new,
            order,
            candidates,
            np.ascontiguousarray(X_train, np.float64),
            indptr,
            indices,
            lengths,
            np.ascontiguousarray(Z, np.float64),
            int(K),
            int(d),
            bool(correction),
            bool(smooth),
            marks,
            best,
            base,
        )
    if np.any(count < 1):
        raise ValueError(f"new point {int(np.flatnonzero(count < 1)[0])} has no edge to a training point")
    out = _snapped(
        {"Z": Znew, "neighbors": index, "weights": weights, "mds_residual": residual, "n_disconnected": n_disc},
        Z,
        seeds,
        dists,
        snap,
    )
    out["seed_nodes"], out["seed_dists"] = seeds, dists
    return out


def spatial_order(X, bits=60, most=10):
    """(c,) int64, an order of the rows of X along a Z-order (Morton) curve of their coordinates.

    Each of the first min(D, 16) coordinates is quantised over the rows' range to min(``most``,
    ``bits // D'``) bits (1,024 cells a side: finer than a chunk's spacing), the bits interleaved into one
    key; ties keep the row order.
    """
    X = np.asarray(X, np.float64)
    c = X.shape[0]
    if c < 2 or X.shape[1] == 0:
        return np.arange(c)
    X = X[:, :16]
    per = max(1, min(most, bits // X.shape[1]))
    low, span = X.min(axis=0), np.ptp(X, axis=0)
    q = np.floor((X - low) / np.where(span > 0, span, 1.0) * ((1 << per) - 1)).astype(np.int64)
    key = np.zeros(c, np.int64)
    for b in range(per - 1, -1, -1):
        for j in range(X.shape[1]):
            key = (key << 1) | ((q[:, j] >> b) & 1)
    return np.argsort(key, kind="stable")


def graph_arrays(graph):
    """(indptr int64, indices int64, data float64) of a CSR graph, as the compiled kernels take them."""
    return (
        np.ascontiguousarray(graph.indptr, np.int64),
        np.ascontiguousarray(graph.indices, np.int64),
        np.ascontiguousarray(graph.data, np.float64),
    )


#: work blocks per numba thread of :func:`sakecli.core.kernels.placement.place_kernel`
BLOCKS_PER_THREAD = 4
_scratch = threading.local()
#: made once per process: the BLAS thread limiter and the kNN query threads
_blas = {}


def search_scratch(m, c):
    """(marks, best, base): the scratch of :func:`sakecli.core.kernels.placement.place_kernel` for a graph of
    m nodes and a chunk of c points, kept per thread (a Dask worker's tasks run side by side) and reused by
    its next chunks: base is above every stamp used before, so nothing is cleared."""
    blocks = max(1, min(c, BLOCKS_PER_THREAD * numba.get_num_threads()))
    held = getattr(_scratch, "held", None)
    if held is None or held[0].shape[0] != blocks or held[0].shape[2] != m:
        held = (np.full((blocks, 4, m), -1, np.int64), np.empty((blocks, m)), [0])
        _scratch.held = held
    base = held[2][0]
    held[2][0] += c
    return held[0], held[1], base


def one_blas_thread():
    """A context that limits BLAS/LAPACK to one thread (threadpoolctl's controller, made once per process)."""
    if "controller" not in _blas:
        from threadpoolctl import ThreadpoolController

        _blas["controller"] = ThreadpoolController()
    return _blas["controller"].limit(limits=1)


def knn_candidates(nbrs, X_new, k):
    """(c, k) int64 indices of the k nearest training points of each new point (``nbrs.kneighbors``),
    the rows split over the numba threads (the tree search releases the GIL; the threads are kept)."""
    threads = min(numba.get_num_threads(), max(1, X_new.shape[0] // 1024))
    parts = np.array_split(X_new, threads)
    found = [query_pool().submit(nbrs.kneighbors, part, k, False) for part in parts[1:]]
    first = nbrs.kneighbors(parts[0], n_neighbors=k, return_distance=False)
    return np.concatenate([first] + [f.result() for f in found]).astype(np.int64)


def query_pool():
    """The threads of :func:`knn_candidates` (one fewer than numba's, made once per process)."""
    if "pool" not in _blas:
        from concurrent.futures import ThreadPoolExecutor

        _blas["pool"] = ThreadPoolExecutor(max(1, numba.get_num_threads() - 1), thread_name_prefix="sakecli-knn")
    return _blas["pool"]


def equal_rows(X_new, X_rows):
    """For each new point, the first row of ``X_rows`` equal to it as numbers (-0.0 equals 0.0), or -1.

    Parameters
    ----------
    X_new : (c, D)
    X_rows : (n, D)

    Returns
    -------
    (c,) int64
    """
    from .graph import merge_duplicates

    n = X_rows.shape[0]
    first, inverse = merge_duplicates(np.concatenate([np.asarray(X_rows, np.float64), np.asarray(X_new, np.float64)]))
    row = first[inverse[n:]]  # the first row of each new point's group: a training row when there is one
    return np.where(row < n, row, -1).astype(np.int64)


def transform_points(
    X_new,
    X_train,
    graph,
    Z,
    nbrs,
    k,
    K,
    d,
    correction=True,
    chunk_size=4096,
    snap=True,
    smooth=False,
    patch=0,
    known=None,
    principal=None,
):
    """Out-of-sample coordinates of any number of new points, in chunks (:func:`place_chunk`).

    Parameters
    ----------
    X_new : (c, D)
    X_train : (m, D) distinct training points
    graph : (m, m) CSR
    Z : (m, d') fitted embedding of the distinct training points
    nbrs : an index of X_train with ``kneighbors`` (see :func:`knn_seeds`)
    k, K, d : int
    correction, snap : bool
    smooth : bool, see :func:`transform_chunk`
    patch : int
        With the points per patch of a fit whose training points were projected
        (:mod:`sakecli.core.denoise`), every new point is first projected onto
        the fit of its ``patch`` nearest training points
        (:func:`projected_onto_fit`); 0: placed as given.
    known : ((n, D) array, (n, d') array), optional
        Training rows as given and their fitted coordinates where ``X_train`` does
        not hold them (a landmark fit's placed rows; the rows of a fit whose
        points were projected): with ``snap``, a new point equal to one of them
        gets its coordinate and counts as snapped (one sort of the n + c rows,
        :func:`equal_rows`).
    principal : ((D,) array, (D, p) array), optional
        The mean and principal basis of a fit whose training points are principal coordinates
        (:func:`sakecli.core.denoise.principal_subspace`): every new point is placed by its own.

    Returns
    -------
    dict as :func:`transform_chunk` for all points
    """
    chunk_size = bounded_chunk_size(chunk_size, K, X_train.shape[1])
    parts = []
    for start in range(0, X_new.shape[0], chunk_size):
        rows = X_new[start : start + chunk_size]
        if principal is not None:
            rows = (np.asarray(rows, np.float64) - principal[0]) @ principal[1]
        out = place_chunk(rows, X_train, graph, Z, nbrs, k, K, d, correction, snap, smooth, patch)
        parts.append({key: value for key, value in out.items() if key not in ("seed_nodes", "seed_dists")})
    res = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
    if snap and known is not None:
        rows = equal_rows(X_new, known[0])
        hit = rows >= 0
        res["Z"][hit] = np.asarray(known[1])[rows[hit]]
        res["snapped"] |= hit
    return res
