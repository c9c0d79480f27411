"""Proximity graph (paper §2.2): k Euclidean nearest neighbours, symmetrized."""

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from sklearn.neighbors import NearestNeighbors

from ..errors import DataError

#: above this ambient dimension a kd-tree loses to BLAS brute force
KDTREE_MAX_DIM = 16


def choose_knn_algorithm(n_features, algorithm="auto"):
    """'kd_tree' for low ambient dimension, 'brute' (BLAS) otherwise."""
    if algorithm != "auto":
        return algorithm
    return "kd_tree" if n_features <= KDTREE_MAX_DIM else "brute"


#: above this dimension duplicate rows are found by hashing rows instead of sorting them
HASH_DUPLICATES_MIN_DIM = 64


def _row_digests(X):
    """A 16-byte blake2b digest of every row (no copy of X beyond one row at a time)."""
    import hashlib

    out = np.empty((X.shape[0], 16), np.uint8)
    for r in range(X.shape[0]):
        out[r] = np.frombuffer(hashlib.blake2b(np.ascontiguousarray(X[r]).tobytes(), digest_size=16).digest(),
                               np.uint8)
    return out


def merge_duplicates(X):
    """Collapse exactly repeated rows.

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


def knn(X, k, algorithm="auto"):
    """The k nearest neighbours of every point (itself excluded).

    Parameters
    ----------
    X : (n, D) array
    k : int
    algorithm : {'auto', 'kd_tree', 'ball_tree', 'brute'}

    Returns
    -------
    indices : (n, k) int64
    distances : (n, k) float64, ascending along each row
    """
    n = X.shape[0]
    if k >= n:
        raise DataError(f"graph.k = {k} needs more than {k} distinct points; the data has {n}. "
                        f"Lower graph.k or give more points.")
    nn = NearestNeighbors(n_neighbors=k + 1, algorithm=choose_knn_algorithm(X.shape[1], algorithm))
    nn.fit(X)
    dist, ind = nn.kneighbors(X)
    # drop the point itself; with distinct points it is the unique zero distance
    self_col = ind == np.arange(n)[:, None]
    has_self = self_col.any(axis=1)
    keep = ~self_col
    keep[~has_self, -1] = False  # a tie pushed self out: drop the farthest instead
    ind = ind[keep].reshape(n, k)
    dist = dist[keep].reshape(n, k)
    return ind.astype(np.int64), dist.astype(np.float64)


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
        raise DataError(f"graph.k = {k} needs more than {k} distinct points; the data has {n}. "
                        f"Lower graph.k or give more points.")
    diag = np.diag(gram)
    indices = np.empty((n, k), np.int64)
    distances = np.empty((n, k))
    for start in range(0, n, 1024):
        rows = np.arange(start, min(n, start + 1024))
        sq = np.maximum(diag[rows, None] + diag[None, :] - 2.0 * gram[rows], 0.0)
        sq[np.arange(rows.size), rows] = np.inf
        part = np.argpartition(sq, k - 1, axis=1)[:, :k]
        part.sort(axis=1)  # ties broken by index: stable sort of index-ordered candidates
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
