"""The graph step (paper §2.2): duplicates merged, the noise level measured, noisy points projected, the symmetric kNN graph and its components."""

import numpy as np
import scipy.sparse as sp

from .. import denoise as _denoise
from .. import graph as _graph
from .. import local as _local
from .. import neighborhoods as _neighborhoods
from ..errors import ParameterError
from ..policy import denoises, noise_level, noise_probe, use_global_gram


def step_graph(
    X,
    k,
    algorithm="auto",
    components="refuse",
    gram=None,
    d=2,
    duplicates=None,
    measure_noise=True,
    knn=None,
    noise=None,
    denoise="auto",
    projected=None,
):
    """Merge duplicate points, build the symmetric kNN graph and check its connectivity.

    Parameters
    ----------
    X : (n, D)
    k : int
    algorithm : kNN search
    components : {'refuse', 'largest', 'each'}
        A disconnected graph is an error ('refuse'), is cut down to its largest
        component ('largest': the other points get no coordinate), or is kept
        so that each component is embedded on its own ('each'; an error when
        a component has fewer than d + 2 points, too few for its own embedding).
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
    noise : float, optional
        The noise level when it is not measured here.
    denoise : {'auto', 'none'}
        With 'auto', noisy points (:func:`denoises`) are projected onto their
        manifold before the graph is built on them (:mod:`sakecli.core.denoise`).
    knn : (indices, distances), optional
        The kNN of the distinct points from :func:`resolve_neighbors`; used when it has at least the
        neighbours needed here (its first k are the k nearest: both rank by distance, then index).
    projected : (points, patch, sigma), optional
        What an earlier call on the same X made of the projection (it does not depend on k): reused
        when these points are projected, instead of projecting them again.

    Returns
    -------
    dict with unique_rows (m,), inverse (n,; -1 for dropped rows), knn_indices (m, k),
    knn_distances (m, k), graph (m x m CSR), labels (m,) component of each point
    (0 = the largest), component_sizes, gram (the centred Gram matrix or None),
    noise (:func:`noise_level`, or the ``noise`` given), points (m, D) the projected distinct points
    (None when not projected), denoise_patch (points per projection patch, 0 when not projected),
    noise_sigma (the measured noise sigma, NaN when not projected), placement_patch (points per patch
    that new points placed from these are projected onto, :func:`denoise.placement_patch`; 0: none).
    """
    _graph.check_dynamic_range(X)
    unique_rows, inverse = _graph.merge_duplicates(X) if duplicates is None else duplicates
    _graph.check_distinct_points(unique_rows.size, d)
    if gram is None and use_global_gram(unique_rows.size, X.shape[1]):
        gram = _local.centred_gram(X[unique_rows])
    # one kNN query serves the graph (k) and, when asked, the noise level (noise_probe(d) neighbours)
    wanted = min(max(k, noise_probe(d)), unique_rows.size - 1) if measure_noise else k
    if knn is not None and knn[0].shape == (unique_rows.size, knn[0].shape[1]) and knn[0].shape[1] >= wanted:
        ind, dist = knn
    elif gram is not None:
        ind, dist = _graph.knn_from_gram(gram, wanted)
    else:
        ind, dist = _graph.knn(X[unique_rows], wanted, algorithm)
    noise = noise_level(X[unique_rows], ind, d, gram=gram) if measure_noise else noise
    points, patch, sigma = None, 0, float("nan")
    if denoises(noise, denoise, unique_rows.size, X.shape[1], d):
        # the graph of the projected points (their own kNN): lengths are measured on them from here on
        points, patch, sigma = projected or _denoise.denoise(X[unique_rows], ind, dist, d, algorithm)
        ind, dist = _graph.knn(points, k, algorithm)
    placement = _denoise.placement_patch(patch, sigma, dist[:, 0])
    ind, dist = np.ascontiguousarray(ind[:, :k]), np.ascontiguousarray(dist[:, :k])
    G = _graph.symmetric_graph(ind, dist)
    count, labels, sizes = ranked_components(G)
    if count > 1 and components == "refuse":
        raise ParameterError(
            f"the proximity graph ({{graph.k}} = {k}) is disconnected: "
            f"{_graph.describe_components(sizes)}. Raise {{graph.k}} so that the pieces "
            f"connect, or set {{graph.components}} to 'each' to embed each piece."
        )
    if count > 1 and components == "each" and sizes[-1] < d + 2:
        raise ParameterError(
            f"the proximity graph ({{graph.k}} = {k}) splits the data into "
            f"{_graph.describe_components(sizes)}; a component of {sizes[-1]} points is too few "
            f"to embed on its own in {{dim}} = {d} dimensions (each needs at least {d + 2}). "
            f"Raise {{graph.k}} so that the pieces connect."
        )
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
        points = None if points is None else points[keep]
    return {
        "unique_rows": unique_rows,
        "inverse": inverse,
        "knn_indices": ind,
        "knn_distances": dist,
        "graph": G,
        "labels": labels.astype(np.int64),
        "component_sizes": sizes,
        "gram": gram,
        "noise": noise,
        "points": points,
        "denoise_patch": int(patch),
        "noise_sigma": float(sigma),
        "placement_patch": placement,
    }


def graph_from_arrays(indptr, indices, data):
    """Rebuild the CSR proximity graph from its stored arrays."""
    n = indptr.size - 1
    return sp.csr_matrix((data, indices, indptr), shape=(n, n))


def ranked_components(graph):
    """Connected components with label 0 the largest (ties: lowest original label).

    Returns
    -------
    count, labels (m,) int64, sizes (largest first)
    """
    count, labels, sizes = _graph.components(graph)
    order = np.argsort(-np.bincount(labels), kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    return count, rank[labels].astype(np.int64), sizes


def small_components(index, labels, K):
    """[(size, K used)] of the components whose neighbourhoods hold fewer than K points."""
    sizes = _neighborhoods.neighborhood_sizes(index)
    out = []
    for c in np.unique(labels[sizes < K]):
        out.append((int(np.sum(labels == c)), int(sizes[labels == c].max())))
    return out
