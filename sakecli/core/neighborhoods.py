"""Geodesic K-neighborhoods (paper §2.2) by bounded Dijkstra on the proximity graph."""

import numba
import numpy as np

from ..errors import DataError
from .kernels import bounded_dijkstra


def geodesic_neighborhoods(graph, K):
    """The K graph-nearest neighbours of every node.

    Parameters
    ----------
    graph : (n, n) scipy.sparse.csr_matrix
        Symmetric proximity graph with edge lengths.
    K : int
        Neighbourhood size (the centre is not counted).

    Returns
    -------
    index : (n, K+1) int64
        Column 0 is the point itself, then its neighbours by graph distance.
    distance : (n, K+1) float64
        Graph (shortest-path) distances from the point.
    """
    n = graph.shape[0]
    if K + 1 > n:
        raise DataError(f"neighborhoods.K = {K} needs at least {K + 1} distinct points; the data has {n}. "
                        f"Lower neighborhoods.K.")
    n_blocks = max(1, min(n, 4 * numba.get_num_threads()))
    index, distance, count = bounded_dijkstra(
        graph.indptr.astype(np.int64), graph.indices.astype(np.int64),
        graph.data.astype(np.float64), K + 1, n_blocks)
    short = np.flatnonzero(count < K + 1)
    if short.size:
        raise DataError(f"{short.size} points reach fewer than K+1 = {K + 1} points through the graph "
                        f"(first: {short[:5].tolist()}); their component is too small to embed. "
                        f"Raise graph.k, lower neighborhoods.K, or set graph.components: largest.")
    return index, distance
