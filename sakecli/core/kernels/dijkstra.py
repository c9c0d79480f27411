"""Compiled (numba) bounded Dijkstra: a binary heap on (distance, node) and the per-source searches.

Each kernel is a pure function over arrays, parallel over sources (``prange``)
writing disjoint outputs, so results do not depend on the number of threads.
Ties are broken by node index, so every kernel is deterministic.
"""

import numpy as np
from numba import njit, prange

from ..native import kernel

# --------------------------------------------------------------------------
# binary heap on (key, node) pairs, smallest key first, ties by smaller node
# --------------------------------------------------------------------------


@njit(cache=True, inline="always")
def _less(k1, v1, k2, v2):
    return k1 < k2 or (k1 == k2 and v1 < v2)


@njit(cache=True)
def _heap_push(keys, nodes, size, key, node):
    i = size
    keys[i] = key
    nodes[i] = node
    while i > 0:
        parent = (i - 1) >> 1
        if _less(keys[i], nodes[i], keys[parent], nodes[parent]):
            keys[i], keys[parent] = keys[parent], keys[i]
            nodes[i], nodes[parent] = nodes[parent], nodes[i]
            i = parent
        else:
            break
    return size + 1


@njit(cache=True)
def _heap_pop(keys, nodes, size):
    key = keys[0]
    node = nodes[0]
    size -= 1
    keys[0] = keys[size]
    nodes[0] = nodes[size]
    i = 0
    while True:
        left = 2 * i + 1
        if left >= size:
            break
        child = left
        right = left + 1
        if right < size and _less(keys[right], nodes[right], keys[left], nodes[left]):
            child = right
        if _less(keys[child], nodes[child], keys[i], nodes[i]):
            keys[i], keys[child] = keys[child], keys[i]
            nodes[i], nodes[child] = nodes[child], nodes[i]
            i = child
        else:
            break
    return key, node, size


def bounded_dijkstra(indptr, indices, weights, n_settle, n_blocks):
    """Graph distances from every node to its ``n_settle`` closest nodes.

    Dijkstra from each source stops as soon as ``n_settle`` nodes are settled,
    so the cost per source is O(n_settle * degree * log), never O(n).

    Parameters
    ----------
    indptr, indices, weights : arrays
        The symmetric graph in CSR form (n nodes).
    n_settle : int
        K + 1: the source itself and its K geodesic neighbours.
    n_blocks : int
        Number of independent work blocks (each holds O(n) scratch).

    Returns
    -------
    index : (n, n_settle) int64
        Settled nodes in order of distance; column 0 is the source.  Entries
        past ``count[i]`` are -1 (component smaller than n_settle).
    dist : (n, n_settle) float64
        Their graph distances from the source.
    count : (n,) int64
        Number of nodes actually settled.
    """
    n = indptr.size - 1
    return bounded_dijkstra_seeded(
        indptr, indices, weights, np.arange(n, dtype=np.int64)[:, None], np.zeros((n, 1)), n_settle, n_blocks
    )


@njit(cache=True)
def search_capacity(indptr, n_settle, n_seeds):
    """Heap entries one bounded search (:func:`seeded_search`) can hold at once: n_settle * max degree + seeds."""
    max_deg = 0
    for a in range(indptr.size - 1):
        max_deg = max(max_deg, indptr[a + 1] - indptr[a])
    return n_settle * max_deg + n_seeds + 1


@njit(cache=True)
def seeded_search(
    s, seed_nodes, seed_dists, indptr, indices, weights, n_settle, settled, seen, best, keys, nodes, index, dist
):
    """One bounded Dijkstra from a source given by its seed nodes and start distances (s: its stamp).

    ``settled``, ``seen`` (m,) int64 and ``best`` (m,) are scratch shared by the
    sources of one work block: an entry is valid for this source when its stamp
    equals s (each source of a block has its own s, so nothing is cleared).
    ``keys``, ``nodes`` hold the heap (:func:`search_capacity` entries).  The
    settled nodes and their distances go to ``index``, ``dist`` (n_settle,), in
    order; returns how many were settled.
    """
    size = 0
    for t in range(seed_nodes.size):
        v = seed_nodes[t]
        if v >= 0 and (seen[v] != s or seed_dists[t] < best[v]):
            seen[v] = s
            best[v] = seed_dists[t]
            size = _heap_push(keys, nodes, size, seed_dists[t], v)
    k = 0
    while size > 0 and k < n_settle:
        key, v, size = _heap_pop(keys, nodes, size)
        if settled[v] == s:
            continue
        settled[v] = s
        index[k] = v
        dist[k] = key
        k += 1
        if k == n_settle:
            break
        for t in range(indptr[v], indptr[v + 1]):
            u = indices[t]
            if settled[u] == s:
                continue
            nd = key + weights[t]
            if seen[u] != s or nd < best[u]:
                seen[u] = s
                best[u] = nd
                size = _heap_push(keys, nodes, size, nd, u)
    return k


@kernel(parallel=True)
def bounded_dijkstra_seeded(indptr, indices, weights, seed_nodes, seed_dists, n_settle, n_blocks):
    """Bounded Dijkstra from c sources given as seed nodes with start distances.

    Source i starts with the nodes ``seed_nodes[i]`` (-1 = none) at distances
    ``seed_dists[i]``; a graph node is its own seed at 0, a new point (not in
    the graph) is seeded with its edges to graph nodes.  The search stops once
    ``n_settle`` nodes are settled.  Ties are broken by node index.

    Parameters
    ----------
    indptr, indices, weights : arrays, the graph in CSR form (m nodes)
    seed_nodes : (c, s) int64
    seed_dists : (c, s) float64
    n_settle : int
    n_blocks : int, independent work blocks (each holds O(m) scratch)

    Returns
    -------
    index : (c, n_settle) int64 (-1 past count), dist : (c, n_settle), count : (c,) int64
    """
    m = indptr.size - 1
    c, n_seeds = seed_nodes.shape
    index = np.full((c, n_settle), -1, np.int64)
    dist = np.full((c, n_settle), np.inf)
    count = np.zeros(c, np.int64)
    cap = search_capacity(indptr, n_settle, n_seeds)
    block = (c + n_blocks - 1) // n_blocks
    for b in prange(n_blocks):
        settled = np.full(m, -1, np.int64)  # == source when settled
        seen = np.full(m, -1, np.int64)  # == source when best[] is valid
        best = np.empty(m)
        keys = np.empty(cap)
        nodes = np.empty(cap, np.int64)
        for s in range(b * block, min(c, (b + 1) * block)):
            count[s] = seeded_search(
                s,
                seed_nodes[s],
                seed_dists[s],
                indptr,
                indices,
                weights,
                n_settle,
                settled,
                seen,
                best,
                keys,
                nodes,
                index[s],
                dist[s],
            )
    return index, dist, count
