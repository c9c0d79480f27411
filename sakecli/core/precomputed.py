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
local lengths).  Those figures are of the plain lowest eigenvectors of Q;
with the normalized eigenproblem and the isometric finish of
:func:`sakecli.core.pipeline.step_solve` the distances-only embedding is more
accurate than Isomap on the same kNN distance graph (affine_error, SAKE /
Isomap: S-curve n = 1500, k = 12: 0.013 / 0.016; Swiss roll n = 1500,
k = 10: 0.018 / 0.027; flat patch n = 800, k = 10: 0.020 / 0.025), where the
same points as coordinates give 5.7e-4, 9.8e-4 and 1e-13.  A stress refinement of each
unfolding on its exact edge lengths (SMACOF, 30 iterations) was measured: it
cut the median local error from 0.105 to 0.027 but left the global error as it
was (0.095 -> 0.098; the worst 1% of the unfoldings, folded from the start,
dominate), so it is not used.
"""

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from numba import prange

from .errors import DataError, ParameterError
from .local import center_gram, local_geometry, local_in_chunks
from .native import kernel


def distance_graph(A, k=None):
    """Symmetric proximity graph of the distinct points of a square sparse distance matrix.

    Parameters
    ----------
    A : (n, n) scipy.sparse matrix
        Stored entries are edge lengths; the diagonal is ignored; an
        off-diagonal stored zero means two coincident points, which are
        merged into one (as duplicate rows are with coordinates).
    k : int, optional
        Keep only the k shortest stored edges of every distinct point (every
        one must then hold at least k); all stored edges when None.

    Returns
    -------
    graph : (m, m) CSR, symmetric (i ~ j when either row stores the other),
        sorted indices, float64 weights, over the m distinct points.
    unique_rows : (m,) int64, the row of A kept for each distinct point
    inverse : (n,) int64, the distinct point of each row of A
    """
    if A.shape[0] != A.shape[1]:
        raise DataError(f"a precomputed distance graph must be square (n x n), got shape {A.shape}")
    n = A.shape[0]
    coo = sp.coo_matrix(A, dtype=np.float64)
    off = coo.row != coo.col  # the diagonal carries no edge; explicit zeros elsewhere are kept
    rows, cols, vals = coo.row[off].astype(np.int64), coo.col[off].astype(np.int64), coo.data[off]
    if np.any(~np.isfinite(vals)) or np.any(vals < 0):
        raise DataError("Negative values in data passed to a precomputed distance graph: it must hold "
                        "finite, non-negative distances")
    unique_rows, inverse = coincident_points(rows, cols, vals == 0, n)
    A = min_merged(inverse[rows], inverse[cols], vals, (unique_rows.size, unique_rows.size))
    if k is not None:
        A = _keep_shortest(A, int(k))
    G = A.maximum(A.T).tocsr()
    G.sort_indices()
    return G, unique_rows, inverse


def coincident_points(rows, cols, zero, n):
    """Groups of points joined by stored zero distances.

    Returns
    -------
    unique_rows (m,) int64 (first row of each group, in input order), inverse (n,) int64
    """
    if not np.any(zero):
        return np.arange(n, dtype=np.int64), np.arange(n, dtype=np.int64)
    joined = sp.csr_matrix((np.ones(int(zero.sum())), (rows[zero], cols[zero])), shape=(n, n))
    _, labels = connected_components(joined, directed=False)
    _, first, inverse = np.unique(labels, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    return first[order].astype(np.int64), rank[inverse.ravel()].astype(np.int64)


def min_merged(rows, cols, vals, shape, drop_diagonal=True):
    """CSR matrix of the entries, the shortest one where several fall on one cell (and no diagonal)."""
    if drop_diagonal:
        keep = rows != cols
        rows, cols, vals = rows[keep], cols[keep], vals[keep]
    order = np.lexsort((vals, cols, rows))
    rows, cols, vals = rows[order], cols[order], vals[order]
    first = np.ones(rows.size, bool)
    first[1:] = (rows[1:] != rows[:-1]) | (cols[1:] != cols[:-1])
    return sp.csr_matrix((vals[first], (rows[first], cols[first])), shape=shape)


def shortest_per_row(A, k=None, min_width=1):
    """The k smallest stored entries of each row of a CSR matrix, as padded arrays.

    Ties keep the order of the row's stored entries.

    Parameters
    ----------
    A : (c, m) scipy.sparse.csr_matrix
    k : int, optional; every stored entry when None
    min_width : int, the fewest columns returned

    Returns
    -------
    columns : (c, s) int64, -1 past a row's count; values : (c, s) float64, inf past it; sorted by value,
    with s = min(k, most entries of a row), at least ``min_width``
    """
    counts = np.diff(A.indptr)
    s = int(counts.max()) if counts.size else 0
    s = max(min(s, int(k)) if k is not None else s, min_width)
    columns = np.full((A.shape[0], s), -1, np.int64)
    values = np.full((A.shape[0], s), np.inf)
    for i in range(A.shape[0]):
        lo, hi = A.indptr[i], A.indptr[i + 1]
        order = np.argsort(A.data[lo:hi], kind="stable")[:s]
        columns[i, :order.size] = A.indices[lo:hi][order]
        values[i, :order.size] = A.data[lo:hi][order]
    return columns, values


def _keep_shortest(A, k):
    """Keep the k smallest stored entries of each row of a CSR matrix."""
    counts = np.diff(A.indptr)
    short = np.flatnonzero(counts < k)
    if short.size:
        raise ParameterError(f"{short.size} rows of the precomputed distance graph store fewer than "
                             f"{{graph.k}} = {k} distances (first: row {short[0]} with {counts[short[0]]}); "
                             f"store more neighbours or lower {{graph.k}}")
    cols, vals = shortest_per_row(A, k)
    rows = np.repeat(np.arange(A.shape[0]), cols.shape[1])
    return sp.csr_matrix((vals.ravel(), (rows, cols.ravel())), shape=A.shape)


def merged_queries(D_new, inverse, m):
    """(c, n) distances to the training rows -> (c, m) distances to their distinct points."""
    coo = sp.coo_matrix(D_new, dtype=np.float64)
    return min_merged(coo.row.astype(np.int64), inverse[coo.col], coo.data, (D_new.shape[0], m), False) \
        if coo.nnz else sp.csr_matrix((D_new.shape[0], m))


def edge_stretch(Z, graph):
    """Median relative error of the embedded edge lengths against the graph's.

    A sheet folded or collapsed onto a curve shortens the edges across the
    fold, which no rigid map of the graph does.
    """
    coo = graph.tocoo()
    length = np.linalg.norm(Z[coo.row] - Z[coo.col], axis=1)
    return float(np.median(np.abs(length - coo.data) / coo.data))


def regular_edges(graph):
    """The same number of shortest edges from every node, as kNN-shaped arrays.

    Returns
    -------
    indices : (n, kmin) int64, distances : (n, kmin) float64, with kmin the
    smallest degree of the graph
    """
    return shortest_per_row(graph, int(np.diff(graph.indptr).min()), min_width=0)


@kernel(parallel=True)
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
    """:func:`local_geometry_from_graph` over all neighborhoods, in chunks (:func:`local.local_in_chunks`)."""
    return local_in_chunks(index, d, lambda members: local_geometry_from_graph(members, graph, d), chunk_size)
