"""Proximity graph (paper §2.2): k Euclidean nearest neighbours, symmetrized."""

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from .errors import DataError, ParameterError

#: above this ambient dimension a kd-tree loses to BLAS brute force
KDTREE_MAX_DIM = 16


def choose_knn_algorithm(n_features, algorithm="auto"):
    """'kd_tree' for low ambient dimension, 'brute' (BLAS) otherwise."""
    if algorithm != "auto":
        return algorithm
    return "kd_tree" if n_features <= KDTREE_MAX_DIM else "brute"


class NearestIndex:
    """An exact nearest-neighbour index of X (n, D) with scikit-learn's ``kneighbors`` call.

    scipy's k-d tree where :func:`choose_knn_algorithm` picks one (20,000 points' 415 nearest in R^3:
    1.2 s against scikit-learn's 1.7 s; 1M points' 13 nearest, build and query on 2 threads: 3.7 s
    against 6.5 s, and scikit-learn's import, 0.5-1.0 s, is not paid), else scikit-learn's search of
    that algorithm.  The order of equal distances is the search's own.  Called as ``index(Q, m)`` it
    returns the (q, m) int64 indices of the m nearest, nearest first.

    Parameters
    ----------
    X : (n, D) points
    algorithm : {'auto', 'kd_tree', 'ball_tree', 'brute'}
    threads : int, threads of one query (-1: all)
    """

    def __init__(self, X, algorithm="auto", threads=-1):
        self.algorithm = choose_knn_algorithm(X.shape[1], algorithm)
        self.threads = threads
        if self.algorithm == "kd_tree":
            from scipy.spatial import cKDTree

            self._tree = cKDTree(X)
        else:
            from sklearn.neighbors import NearestNeighbors  # here: a rerun whose stages are fresh never loads it

            self._tree = NearestNeighbors(algorithm=self.algorithm, n_jobs=threads).fit(X)

    def kneighbors(self, Q, n_neighbors, return_distance=True):
        """(distances, indices), each (q, n_neighbors), nearest first; the indices alone without
        ``return_distance``."""
        if self.algorithm == "kd_tree":
            dist, ind = self._tree.query(Q, k=n_neighbors, workers=self.threads)
            dist, ind = dist.reshape(len(Q), n_neighbors), ind.reshape(len(Q), n_neighbors)
        elif return_distance:
            dist, ind = self._tree.kneighbors(Q, n_neighbors=n_neighbors)
        else:
            dist, ind = None, self._tree.kneighbors(Q, n_neighbors=n_neighbors, return_distance=False)
        ind = ind.astype(np.int64, copy=False)
        return (dist, ind) if return_distance else ind

    def __call__(self, Q, m):
        return self.kneighbors(Q, m, return_distance=False)


#: float64 bounds used for every input: the local stage raises distances to the sixth power
COORDINATE_LOW = float(np.finfo(np.float64).tiny) ** (1 / 6) * 1e2
COORDINATE_HIGH = float(np.finfo(np.float64).max) ** (1 / 6) * 1e-2


def check_dynamic_range(X, what="the data"):
    """Refuse coordinates whose distances, raised to the sixth power, would overflow or underflow in float64.

    Measured on the Swiss roll (n = 300, k = 10, K = 12): the embedding is the
    same for coordinates scaled by 1e-50 up to 1e50; at 1e55 the local stage
    fails, at 1e-55 the embedding changes.  The bounds are about 2e49 (largest
    coordinate) and 5e-50 (largest spread of a coordinate).
    """
    if not X.size:
        return
    largest = float(max(X.max(), -X.min()))
    if largest > COORDINATE_HIGH:
        raise DataError(
            f"{what} has coordinates up to {largest:.3g}; above about {COORDINATE_HIGH:.0e} the "
            f"computation would overflow: rescale the data (e.g. divide by {largest:.0e})"
        )
    spread = float(np.max(X.max(axis=0) - X.min(axis=0)))
    if 0 < spread < COORDINATE_LOW:
        raise DataError(
            f"{what} spans only {spread:.3g} in every coordinate; below about {COORDINATE_LOW:.0e} the "
            f"computation would underflow: rescale the data (e.g. multiply by {1 / spread:.0e})"
        )


def check_distinct_points(m, d):
    """Raise ParameterError when ``m`` distinct points are too few to embed in dimension ``d`` (at least d + 3)."""
    if m < d + 3:
        raise ParameterError(f"the data has {m} distinct points; embedding in {{dim}} = {d} needs at least {d + 3}")


#: above this dimension duplicate rows are found by hashing rows instead of sorting them
HASH_DUPLICATES_MIN_DIM = 64


def _row_digests(X):
    """A 16-byte blake2b digest of every row (no copy of X beyond one row at a time)."""
    import hashlib

    out = np.empty((X.shape[0], 16), np.uint8)
    for r in range(X.shape[0]):
        out[r] = np.frombuffer(hashlib.blake2b(np.ascontiguousarray(X[r]).tobytes(), digest_size=16).digest(), np.uint8)
    return out


def without_negative_zeros(X):
    """X with every -0.0 replaced by 0.0 (a copy only when X holds one), so equal rows have equal bytes."""
    if X.dtype.kind == "f" and np.signbit(X[X == 0]).any():
        return X + X.dtype.type(0.0)  # -0.0 + 0.0 is +0.0
    return X


def merge_duplicates(X):
    """Collapse exactly repeated rows (rows equal as numbers: -0.0 equals 0.0).

    Parameters
    ----------
    X : (n, D) array

    Returns
    -------
    unique_rows : (m,) int64
        Row of X kept for each distinct point (first occurrence, input order).
    inverse : (n,) int64
        For each input row, the index of its distinct point (0..m-1).
    """
    X = without_negative_zeros(X)
    if X.shape[1] >= HASH_DUPLICATES_MIN_DIM:
        # wide rows (images): group by digest, then confirm equality inside each group
        keys = _row_digests(X)
        view = keys.view(np.dtype((np.void, 16))).ravel()
        _, first, inverse = np.unique(view, return_index=True, return_inverse=True)
        inverse = inverse.ravel()
        for r in np.flatnonzero(first[inverse] != np.arange(X.shape[0])):
            if not np.array_equal(X[r], X[first[inverse[r]]]):  # a digest collision: keep the row apart
                first = np.append(first, r)
                inverse[r] = first.size - 1
    else:
        X = np.ascontiguousarray(X)
        view = X.view(np.dtype((np.void, X.dtype.itemsize * X.shape[1]))).ravel()
        _, first, inverse = np.unique(view, return_index=True, return_inverse=True)
    # renumber distinct points in order of first appearance
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    return first[order].astype(np.int64), rank[inverse.ravel()].astype(np.int64)


def _too_few_points(k, n):
    return ParameterError(
        f"{{graph.k}} = {k} needs more than {k} distinct points; the data has {n}. "
        f"Lower {{graph.k}} or give more points."
    )


def knn(X, k, algorithm="auto"):
    """The k nearest neighbours of every point (itself excluded), ties broken by index.

    The search returns candidates; their distances are then recomputed in
    float64 from the coordinate differences and ranked by (distance, index),
    so the graph depends only on the numbers, not on their dtype, the search
    algorithm or the rounding of its distances (equal distances are common
    in binary images).  Rows whose k-th distance ties with the farthest
    candidate are searched again with more candidates.

    Parameters
    ----------
    X : (n, D) array of distinct points
    k : int
    algorithm : {'auto', 'kd_tree', 'ball_tree', 'brute'}

    Returns
    -------
    indices : (n, k) int64
    distances : (n, k) float64, ascending along each row
    """
    n = X.shape[0]
    if k >= n:
        raise _too_few_points(k, n)
    search = NearestIndex(X, algorithm)  # exact candidates; ranked below, so any exact search gives these
    indices = np.empty((n, k), np.int64)
    distances = np.empty((n, k))
    rows = np.arange(n)
    width = min(n, k + 1 + max(4, k // 2))
    while rows.size:
        cand = search(X[rows], width)
        ind, dist, settled = _rank_candidates(X, rows, cand, k, complete=width == n)
        indices[rows[settled]], distances[rows[settled]] = ind[settled], dist[settled]
        rows = rows[~settled]
        width = min(n, 2 * width)
    return indices, distances


def _rank_candidates(X, rows, cand, k, complete, chunk=1024):
    """The k nearest of each row's candidates by exact float64 distance, then index.

    Returns
    -------
    indices (r, k), distances (r, k), settled (r,) bool: False where a point
    outside the candidates could tie with the k-th (the candidates end in a
    tie group)
    """
    r, w = cand.shape
    ind = np.empty((r, k), np.int64)
    dist = np.empty((r, k))
    settled = np.empty(r, bool)
    for a in range(0, r, chunk):
        c = cand[a : a + chunk]
        own = rows[a : a + chunk]
        sq = np.empty(c.shape)
        for j in range(w):
            diff = np.asarray(X[c[:, j]], np.float64) - np.asarray(X[own], np.float64)
            sq[:, j] = np.einsum("ij,ij->i", diff, diff)
        is_self = c == own[:, None]
        sq[is_self] = -1.0  # the point itself sorts first and is dropped
        order = np.lexsort((c, sq), axis=1)
        c = np.take_along_axis(c, order, axis=1)
        sq = np.take_along_axis(sq, order, axis=1)
        ind[a : a + chunk] = c[:, 1 : k + 1]
        dist[a : a + chunk] = np.sqrt(sq[:, 1 : k + 1])
        # the search's rounding can swap points whose distances are within a relative 1e-6
        settled[a : a + chunk] = is_self.any(axis=1) & (complete | (sq[:, -1] > sq[:, k] * (1 + 1e-6) + 1e-300))
    return ind, dist, settled


def knn_from_gram(gram, k):
    """The k nearest neighbours from a centred Gram matrix: |x_i - x_j|^2 = g_ii + g_jj - 2 g_ij.

    Parameters
    ----------
    gram : (n, n) array
    k : int

    Returns
    -------
    indices : (n, k) int64, distances : (n, k) float64 (ascending; ties by index)
    """
    n = gram.shape[0]
    if k >= n:
        raise _too_few_points(k, n)
    diag = np.diag(gram)
    indices = np.empty((n, k), np.int64)
    distances = np.empty((n, k))
    for start in range(0, n, 1024):
        rows = np.arange(start, min(n, start + 1024))
        sq = np.maximum(diag[rows, None] + diag[None, :] - 2.0 * gram[rows], 0.0)
        sq[np.arange(rows.size), rows] = np.inf
        part = np.argpartition(sq, k - 1, axis=1)[:, :k]
        part.sort(axis=1)  # ties broken by index: stable sort of index-ordered candidates
        # a tie at the k-th distance: argpartition keeps any of the tied points, take the lowest indices
        kth = np.take_along_axis(sq, part, axis=1).max(axis=1)
        for r in np.flatnonzero(np.count_nonzero(sq <= kth[:, None], axis=1) > k):
            tied = np.flatnonzero(sq[r] <= kth[r])
            part[r] = np.sort(tied[np.argsort(sq[r, tied], kind="stable")[:k]])
        order = np.argsort(np.take_along_axis(sq, part, axis=1), axis=1, kind="stable")
        indices[rows] = np.take_along_axis(part, order, axis=1)
        distances[rows] = np.sqrt(np.take_along_axis(sq, indices[rows], axis=1))
    return indices, distances


def symmetric_graph(indices, distances):
    """Symmetric proximity graph: i ~ j when either is among the other's k nearest.

    Returns
    -------
    graph : (n, n) scipy.sparse.csr_matrix, edge weight = Euclidean length,
        sorted indices, no explicit zeros on the diagonal.
    """
    n, k = indices.shape
    rows = np.repeat(np.arange(n), k)
    A = sp.csr_matrix((distances.ravel(), (rows, indices.ravel())), shape=(n, n))
    G = A.maximum(A.T).tocsr()
    G.sort_indices()
    return G


def components(graph):
    """Connected components of the graph: (count, label per node, sizes largest first)."""
    count, labels = connected_components(graph, directed=False)
    sizes = np.sort(np.bincount(labels))[::-1]
    return count, labels, sizes


def describe_components(sizes, limit=5):
    """Human-readable list of component sizes."""
    shown = ", ".join(str(s) for s in sizes[:limit])
    more = f", ... ({len(sizes) - limit} more)" if len(sizes) > limit else ""
    return f"{len(sizes)} components of sizes {shown}{more}"
