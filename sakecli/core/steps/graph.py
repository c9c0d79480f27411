"""The graph step (paper §2.2): duplicates merged, the noise level measured, noisy points projected, the symmetric kNN graph and its components."""

import numpy as np
import scipy.sparse as sp

from .. import denoise as _denoise
from .. import graph as _graph
from .. import local as _local
from .. import neighborhoods as _neighborhoods
from .. import outliers as _outliers
from .. import policy, steps
from ..errors import ParameterError
from ..local import centred_gram
from ..neighborhoods import check_neighborhood_size
from ..policy import LARGE, denoises, noise_level, noise_probe, use_global_gram

#: what becomes of the outliers' rows, by graph.outliers (the line of the graph step)
OUTLIER_PLACEMENT = {"place": "placed by the out-of-sample map", "nan": "their rows NaN"}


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


def compute_graph(chain, k, K):
    """The proximity graph of the distinct points (landmarks), resolving k and the default K from the data.

    Returns (datasets, attrs) of the graph schema.
    """
    if chain.opts.graph_metric == "precomputed":  # a distance graph, not points
        return steps.compute_graph_precomputed(chain, k, K)
    opts, report = chain.opts, chain.report
    X, d = chain.points, opts.dim
    if X.shape[0] >= LARGE:
        report.log(f"  nearest neighbours of {X.shape[0]} points in R^{X.shape[1]}")
    duplicates = chain.duplicates
    gram = None  # huge D, few points: one Gram matrix serves the kNN, the noise level and the local step
    if policy.use_global_gram(duplicates[0].size, X.shape[1]):
        gram = centred_gram(X[duplicates[0]])
    outlier = flag_outliers(chain, duplicates, gram is not None)
    if outlier.any():  # left out from here on, as the rows graph.components: largest drops
        duplicates = _outliers.without(duplicates, outlier)
        report.log(
            f"  outliers: {int(np.sum(outlier))} of {outlier.size} distinct points lie off the manifold: left "
            f"out of the graph, {OUTLIER_PLACEMENT[opts.graph_outliers]} (graph.outliers = "
            f"{opts.graph_outliers})"
        )
    distinct = duplicates[0]
    # the graph records the default K; the neighborhoods step takes K from the setting or from it
    default_K, noise, knn = None, None, None

    def resolved(points, gram):
        """(k, default K, noise level, kNN) of the distinct rows of ``points``, from the data."""
        return policy.resolve_neighbors(
            points[distinct],
            d,
            None,
            None,
            opts.graph_algorithm,
            gram=gram,
            distinct=True,
            return_knn=True,
            denoise=opts.graph_denoise,
        )

    resolve = k is None
    if resolve:
        k, default_K, noise, knn = resolved(X, gram)
    principal = None
    if gram is not None and opts.graph_denoise == "auto" and chain.rows is None:
        if noise is None:
            noise = resolved(X, gram)[2]
        if policy.is_noisy(noise):  # noisy huge-D points: their principal coordinates from here on
            principal = _denoise.principal_subspace(X[distinct], gram, d)
            X, gram, default_K, noise, knn = (np.asarray(X) - principal[0]) @ principal[1], None, None, None, None
            report.log(
                f"  noisy points in R^{principal[1].shape[0]}: {principal[1].shape[1]} principal "
                f"coordinates above the noise"
            )
            if resolve:
                k, default_K, noise, knn = resolved(X, None)
    res = steps.step_graph(
        X,
        k,
        opts.graph_algorithm,
        opts.graph_components,
        gram=gram,
        d=d,
        duplicates=duplicates,
        measure_noise=noise is None,
        knn=knn,
        noise=noise,
        denoise=opts.graph_denoise,
        projected=chain.projected,
    )
    noise = res.pop("noise")
    projected, patch, sigma = res.pop("points"), res.pop("denoise_patch"), res.pop("noise_sigma")
    if projected is not None:
        chain.projected = (projected, patch, sigma)
    if principal is not None:
        res["principal_mean"], res["principal_basis"] = principal
        projected = X[res["unique_rows"]] if projected is None else projected
    placement = res.pop("placement_patch")
    if default_K is None:
        default_K = policy.default_geodesic_K(k, policy.embeds_as_noisy(noise, projected is not None), d, distinct.size)
    shown_K = K or default_K
    how = (
        f", projected onto the manifold (patches of {patch} points, noise sigma {sigma:.2g})"
        if projected is not None
        else ""
    )
    report.log(
        f"  noise level {noise:.1e} ({'noisy' if policy.is_noisy(noise) else 'clean'}{how}): k = {k}, K = {shown_K}"
    )
    if projected is not None:
        res["denoised"] = projected
    if res["gram"] is None:
        res.pop("gram")
    G = res.pop("graph")
    sizes = res.pop("component_sizes")
    check_neighborhood_size(shown_K, d)
    n, m = X.shape[0], res["unique_rows"].size
    inverse = res["inverse"]
    n_dup = n - int(np.unique(inverse[inverse >= 0]).size) - int(np.sum(inverse < 0))
    if n_dup:
        report.log(f"  merged {n_dup} duplicate points; every input row keeps a coordinate")
    if len(sizes) > 1 and opts.graph_components == "largest":
        report.warn(
            f"the graph has {_graph.describe_components(sizes)}: embedding only the largest; the other "
            f"points get no coordinate"
        )
    elif len(sizes) > 1:
        report.warn(policy.disconnected_warning(k, sizes))
    res.update(graph_indptr=G.indptr.astype(np.int64), graph_indices=G.indices.astype(np.int64), graph_data=G.data)
    res["outlier"] = outlier[chain.duplicates[1]].astype(np.int64)
    extra = {}
    if chain.rows is not None:  # rows of the data from here on; inverse stays over the landmarks
        res["unique_rows"] = chain.rows[res["unique_rows"]]
        res["landmark_rows"] = chain.rows
        extra = {"landmarks": int(chain.rows.size), "n_data": int(chain.X.shape[0])}
    return res, {
        **extra,
        "n_input": n,
        "n_points": m,
        "n_duplicates": n_dup,
        "n_edges": int(G.nnz // 2),
        "component_sizes": [int(c) for c in sizes],
        "k": int(k),
        "default_K": int(default_K),
        "noise_level": noise,
        "denoise_patch": int(patch),
        "noise_sigma": float(sigma),
        "placement_patch": int(placement),
        "ambient_dim": int(X.shape[1]),
        "n_outliers": int(res["outlier"].sum()),
        "outliers": opts.graph_outliers,  # (the solve step places their rows or leaves them NaN by it)
    }


def flag_outliers(chain, duplicates, huge):
    """(m,) bool: the distinct points of :attr:`points` that lie off the manifold (:mod:`sakecli.core.outliers`);
    none when ``graph.outliers`` is 'keep', on the huge-D path of one Gram matrix (``huge``) or in landmark
    mode.

    Not in landmark mode: left out of the landmarks, the flagged points of sparse noise (10% of 50,000
    points moved by U(-1, 1)) took the landmarks below the noise threshold, so that they were not
    projected and neither were the rows placed from them (affine_error 9.7e-3 against 2.0e-4).
    """
    m = duplicates[0].size
    if chain.opts.graph_outliers == "keep" or huge or chain.rows is not None:
        return np.zeros(m, bool)
    return _outliers.detect(chain.points[duplicates[0]], chain.opts.dim, chain.opts.graph_algorithm)
