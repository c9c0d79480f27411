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


def step_graph(X, k, algorithm="auto"):
    """Merge duplicate points, build the symmetric kNN graph and check it is connected.

    Returns
    -------
    dict with unique_rows (m,), inverse (n,), knn_indices (m, k), knn_distances (m, k),
    graph (m x m CSR).
    """
    unique_rows, inverse = _graph.merge_duplicates(X)
    Xu = X[unique_rows]
    ind, dist = _graph.knn(Xu, k, algorithm)
    G = _graph.symmetric_graph(ind, dist)
    count, labels, sizes = _graph.components(G)
    if count > 1:
        raise DataError(f"the proximity graph (k = {k}) is disconnected: "
                        f"{_graph.describe_components(sizes)}. Raise graph.k so that the "
                        f"pieces connect, or embed the pieces separately.")
    return {"unique_rows": unique_rows, "inverse": inverse, "knn_indices": ind, "knn_distances": dist,
            "graph": G}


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


def step_local(X, index, graph, d, correction=True, chunk_size=4096, progress=None, smooth=True):
    """Local MDS coordinates and affine-kernel bases of every neighborhood.

    Parameters
    ----------
    X : (m, D) distinct points
    index : (m, K+1) neighborhoods
    graph : CSR proximity graph
    d : int
    correction : bool
    chunk_size : int, neighborhoods per batch (working set O(chunk K^2))

    Returns
    -------
    dict with Y (m, K+1, d), basis (m, K, d), rank (m,), mds_residual (m,),
    n_disconnected (m,)
    """
    n, m = index.shape
    if d >= X.shape[1]:
        raise DataError(f"dim = {d} must be smaller than the data's dimension D = {X.shape[1]}")
    global_gram = None
    if use_global_gram(n, X.shape[1]):
        # centred Gram in float64, accumulated over column blocks of ~64 MB so that X
        # (float32 for images) is never copied whole
        global_gram = np.zeros((n, n))
        step = max(1, (1 << 23) // max(n, 1))
        for a in range(0, X.shape[1], step):
            block = X[:, a:a + step].astype(np.float64)
            block -= block.mean(axis=0)
            global_gram += block @ block.T
        X = None
    out = {"Y": np.empty((n, m, d)), "basis": np.empty((n, m - 1, d)), "rank": np.empty(n, np.int64),
           "mds_residual": np.empty(n), "n_disconnected": np.empty(n, np.int64)}
    with threadpool_limits(1):  # batched small LAPACK calls: one BLAS thread is faster (DESIGN.md)
        for start in range(0, n, chunk_size):
            stop = min(n, start + chunk_size)
            members = index[start:stop]
            gram = _local.gram_blocks(X, members, global_gram)
            res = _local.local_geometry(gram, members, graph, d, correction, smooth)
            for key in out:
                out[key][start:stop] = res[key]
            if progress is not None:
                progress(stop, n)
    return out


def step_assemble(index, basis):
    """Q (m x m CSR) from regular neighborhoods and their affine-kernel bases."""
    n = index.shape[0]
    return _assemble.assemble_q(*_assemble.regular_layout(index, basis), n)


def step_solve(Q, index, Y, basis, d, rescale=True, seed=0, tol=0.0, v0=None):
    """Lowest eigenvectors of Q, then the metric rescale.

    Returns
    -------
    dict with Z (m, d), eigenvalues (d,), eigenvectors (m, d), metric (d, d),
    metric_residual, relative_position_error (m,), n_solves
    """
    values, vectors, info = _solve.lowest_eigenvectors(Q, d, seed=seed, tol=tol, v0=v0)
    # unit-norm eigenvectors have entries ~ 1/sqrt(n): scale before the metric fit
    V = vectors * np.sqrt(vectors.shape[0])
    M, residual = _solve.fit_metric(V, index, Y)
    Z = _solve.metric_map(V, M, d) if rescale else _solve.principal_axes(V)
    return {"Z": Z, "eigenvalues": values, "eigenvectors": vectors, "metric": M, "metric_residual": residual,
            "relative_position_error": _solve.relative_position_error(Z, index, basis),
            "n_solves": info["n_solves"]}
