"""Geodesic K-neighborhoods (paper §2.2) by bounded Dijkstra on the proximity graph."""

import numba
import numpy as np

from .errors import ParameterError
from .kernels.dijkstra import bounded_dijkstra
from .limits import check_neighborhood_size, minimum_neighborhood_size  # noqa: F401 (the rule: here)


def geodesic_neighborhoods(graph, K, pad_small=False):
    """The K graph-nearest neighbours of every node.

    Parameters
    ----------
    graph : (n, n) scipy.sparse.csr_matrix
        Symmetric proximity graph with edge lengths.
    K : int
        Neighbourhood size (the centre is not counted).
    pad_small : bool
        A node whose connected component has s <= K points gets the whole
        component as its neighbourhood (K = s - 1 for it), padded to K + 1
        entries with the node itself at distance 0: a zero edge, which adds
        nothing to the local fit or to Q.  Without it such a node is an error.

    Returns
    -------
    index : (n, K+1) int64
        Column 0 is the point itself, then its neighbours by graph distance.
    distance : (n, K+1) float64
        Graph (shortest-path) distances from the point.
    """
    n = graph.shape[0]
    if K + 1 > n and not pad_small:
        raise ParameterError(
            f"{{neighborhoods.K}} = {K} needs at least {K + 1} distinct points; the data has "
            f"{n}. Lower {{neighborhoods.K}}."
        )
    n_blocks = max(1, min(n, 4 * numba.get_num_threads()))
    index, distance, count = bounded_dijkstra(
        graph.indptr.astype(np.int64), graph.indices.astype(np.int64), graph.data.astype(np.float64), K + 1, n_blocks
    )
    short = np.flatnonzero(count < K + 1)
    if short.size and not pad_small:
        raise ParameterError(
            f"{short.size} points reach fewer than K+1 = {K + 1} points through the graph "
            f"(first: {short[:5].tolist()}); their component is too small to embed. "
            f"Raise {{graph.k}}, lower {{neighborhoods.K}}, or set {{graph.components}} to "
            f"'each'."
        )
    if short.size:
        filled = np.arange(K + 1)[None, :] < count[short, None]
        index[short] = np.where(filled, index[short], short[:, None])
        distance[short] = np.where(filled, distance[short], 0.0)
    return index, distance


def neighborhood_sizes(index):
    """Distinct members of each neighbourhood, the centre not counted (K, or s - 1 when padded)."""
    return (index[:, 1:] != index[:, :1]).sum(axis=1)
