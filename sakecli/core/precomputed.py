"""SAKE from a precomputed sparse distance graph (``metric='precomputed'``).

With a distance graph only the lengths of its edges are known, not the
points, so the local stage cannot form Gram blocks of coordinates, nor PCA
tangent planes, nor the geodesic curvature correction of §2.3.  What is done
instead, per neighborhood P_i: the shortest-path distances inside the subgraph
induced by P_i (local Isomap, the paper's distances before the correction),
then classical MDS of those distances.  The induced subgraph of a geodesic
neighborhood is always connected: bounded Dijkstra settles the predecessor of
every settled node first, so each member's shortest path from the centre lies
inside P_i.

The paper's rule for the embedding (eigenvectors 2..d+1) is used rather than
a search over more modes: that search scores candidate maps by the local
lengths, which graph distances bias.  Measured on a flat patch (n = 2000,
k = 10, K = 20) affine_error 0.095 with d modes, 0.45 with d + 2; the graph's
exact edge lengths set the final scale (rigid_error 0.099, 0.71 from the
local lengths).  The price of knowing distances only: affine_error 0.08 on a
flat patch and 0.24 on the Swiss roll (n = 1800, k = 10, K = 20), where the
same points as coordinates give 4e-14 and 1.6e-3.  A stress refinement of each
unfolding on its exact edge lengths (SMACOF, 30 iterations) was measured: it
cut the median local error from 0.105 to 0.027 but left the global error as it
was (0.095 -> 0.098; the worst 1% of the unfoldings, folded from the start,
dominate), so it is not used.
"""

import numpy as np
import scipy.sparse as sp
from numba import njit, prange

from ..errors import DataError
from .local import center_gram, local_geometry


def distance_graph(A, k=None):
    """Symmetric proximity graph from a square sparse distance matrix.

    Parameters
    ----------
    A : (n, n) scipy.sparse matrix
        Stored entries are edge lengths; the diagonal is ignored; an
        off-diagonal stored zero means two coincident points and is refused.
    k : int, optional
        Keep only the k shortest stored edges of every row (every row must
        then hold at least k); all stored edges when None.

    Returns
    -------
    graph : (n, n) CSR, symmetric (i ~ j when either row stores the other),
        sorted indices, float64 weights.
    """
    if A.shape[0] != A.shape[1]:
        raise DataError(f"a precomputed distance graph must be square (n x n), got shape {A.shape}")
    n = A.shape[0]
    coo = sp.coo_matrix(A, dtype=np.float64)
    off = coo.row != coo.col  # the diagonal carries no edge; explicit zeros elsewhere are kept
    rows, cols, vals = coo.row[off], coo.col[off], coo.data[off]
    if np.any(~np.isfinite(vals)) or np.any(vals < 0):
        raise DataError("a precomputed distance graph must hold finite, non-negative distances")
    if np.any(vals == 0):
        i = int(rows[np.flatnonzero(vals == 0)[0]])
        raise DataError(f"the precomputed distance graph stores a zero distance between distinct points "
                        f"(row {i}): merge duplicate points before fitting")
    A = sp.csr_matrix((vals, (rows, cols)), shape=(n, n))
    if k is not None:
        A = _keep_shortest(A, int(k))
    A.data = A.data.astype(np.float64)
    G = A.maximum(A.T).tocsr()
    G.sort_indices()
    return G


def _keep_shortest(A, k):
    """Keep the k smallest stored entries of each row of a CSR matrix."""
    counts = np.diff(A.indptr)
    short = np.flatnonzero(counts < k)
    if short.size:
        raise DataError(f"{short.size} rows of the precomputed distance graph store fewer than n_neighbors = "
                        f"{k} distances (first: row {short[0]} with {counts[short[0]]}); store more neighbours "
                        f"or lower n_neighbors")
    rows, cols, vals = [], [], []
    for i in range(A.shape[0]):
        lo, hi = A.indptr[i], A.indptr[i + 1]
        order = np.argsort(A.data[lo:hi], kind="stable")[:k]
        rows.append(np.full(order.size, i))
        cols.append(A.indices[lo:hi][order])
        vals.append(A.data[lo:hi][order])
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=A.shape)


def regular_edges(graph):
    """The same number of shortest edges from every node, as kNN-shaped arrays.

    Returns
    -------
    indices : (n, kmin) int64, distances : (n, kmin) float64, with kmin the
    smallest degree of the graph
    """
    deg = np.diff(graph.indptr)
    kmin = int(deg.min())
    ind = np.empty((graph.shape[0], kmin), np.int64)
    dist = np.empty((graph.shape[0], kmin))
    for i in range(graph.shape[0]):
        lo, hi = graph.indptr[i], graph.indptr[i + 1]
        order = np.argsort(graph.data[lo:hi], kind="stable")[:kmin]
        ind[i] = graph.indices[lo:hi][order]
        dist[i] = graph.data[lo:hi][order]
    return ind, dist


@njit(parallel=True, cache=True)
def _induced_squared_lengths(members, indptr, indices, data):
    """S[i, a, b] = w^2 of the graph edge members[i, a] ~ members[i, b], 0 where none."""
    c, m = members.shape
    S = np.zeros((c, m, m))
    for i in prange(c):
        order = np.argsort(members[i])
        sorted_members = members[i][order]
        for a in range(m):
            v = members[i, a]
            for t in range(indptr[v], indptr[v + 1]):
                u = indices[t]
                j = np.searchsorted(sorted_members, u)
                if j < m and sorted_members[j] == u:
                    b = order[j]
                    S[i, a, b] = data[t] * data[t]
    return S


def edge_gram_blocks(members, graph):
    """Pseudo-Gram blocks whose implied edge lengths are the graph's.

    For B = -1/2 J S J with S symmetric and zero on the diagonal,
    B_aa + B_bb - 2 B_ab = S_ab, so the shortest-path kernel
    of :func:`sakecli.core.local.local_geometry` (without correction) reads
    the graph's edge lengths from B as it reads |x_a - x_b| from a true Gram
    block.

    Parameters
    ----------
    members : (c, m) int64
    graph : CSR proximity graph with edge lengths

    Returns
    -------
    (c, m, m) float64
    """
    S = _induced_squared_lengths(members, graph.indptr.astype(np.int64), graph.indices.astype(np.int64),
                                 graph.data.astype(np.float64))
    S = 0.5 * (S + np.swapaxes(S, 1, 2))
    return -0.5 * center_gram(S)


def local_geometry_from_graph(members, graph, d):
    """Local MDS coordinates and affine-kernel bases from graph distances only.

    Parameters
    ----------
    members : (c, m) int64 neighborhoods (centre first)
    graph : CSR proximity graph with edge lengths
    d : int

    Returns
    -------
    dict with Y (c, m, d), basis (c, m-1, d), rank (c,), mds_residual (c,),
    n_disconnected (c,)
    """
    return local_geometry(edge_gram_blocks(members, graph), members, graph, d, correction=False)


def step_local_precomputed(index, graph, d, chunk_size=4096):
    """:func:`local_geometry_from_graph` over all neighborhoods, in chunks."""
    n, m = index.shape
    out = {"Y": np.empty((n, m, d)), "basis": np.empty((n, m - 1, d)), "rank": np.empty(n, np.int64),
           "mds_residual": np.empty(n), "n_disconnected": np.empty(n, np.int64)}
    for start in range(0, n, chunk_size):
        stop = min(n, start + chunk_size)
        res = local_geometry_from_graph(index[start:stop], graph, d)
        for key in out:
            out[key][start:stop] = res[key]
    return out
