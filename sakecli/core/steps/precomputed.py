"""The steps of a precomputed distance graph (``graph.metric: precomputed``): its graph and its solve.

The data are an (n, n) matrix of distances instead of points: its stored entries are the graph's edges
(a dense matrix stores every pair: the k nearest of each row are kept).  The graph step merges
coincident rows and ranks the components; the neighborhoods and the assembly are the points' own; the
local step unfolds each neighborhood from the graph's distances (:func:`sakecli.core.precomputed.step_local_precomputed`);
the solve takes the paper's d lowest modes, keeps the geodesic start where it fits the unfoldings better,
polishes on the exact edge lengths and reports a graph too sparse to tell (:mod:`sakecli.core.precomputed`).
There are no coordinates, so nothing is denoised, no outlier is flagged and there are no landmarks.
"""

import numpy as np
import scipy.sparse as sp

from .. import graph as _graph
from .. import policy, steps
from ..errors import ParameterError
from ..precomputed import (
    distance_graph,
    edge_stretch,
    polish_on_edges,
    prefer_geodesic_start,
    regular_edges,
    too_sparse_failure,
)


def compute_graph_precomputed(chain, k, K):
    """The graph step of a distance graph: (datasets, attrs) of the graph schema (no kNN, no noise level).

    ``k`` keeps the k shortest stored edges of every row (all when None); ``K`` only sets the K shown.
    """
    opts, d = chain.opts, chain.opts.dim
    D = chain.X
    k0, K0 = policy.default_neighbors(d, noisy=False)
    if not sp.issparse(D):  # a dense matrix stores every pair: keep the k nearest
        k = k0 if k is None else k
        D = sp.csr_matrix(np.where(np.eye(*D.shape, dtype=bool), 0.0, D))
    G, unique_rows, inverse = distance_graph(D, k)
    _graph.check_distinct_points(G.shape[0], d)
    default_K = K0 if k is None else K0 * int(k) // k0
    count, labels, sizes = steps.ranked_components(G)
    k_shown = int(np.diff(G.indptr).min()) if k is None else int(k)
    if count > 1 and opts.graph_components == "refuse":
        raise ParameterError(
            f"the precomputed distance graph is disconnected: "
            f"{_graph.describe_components(sizes)}; store more neighbours, or set "
            f"{{graph.components}} = 'each' to embed each piece"
        )
    n, m = D.shape[0], unique_rows.size
    chain.report.log(f"  precomputed distance graph: {m} distinct points, k = {k_shown}, K = {K or default_K}")
    if count > 1:
        chain.report.warn(policy.disconnected_warning(k_shown, sizes))
    datasets = {
        "unique_rows": unique_rows.astype(np.int64),
        "inverse": inverse.astype(np.int64),
        "labels": labels,
        "graph_indptr": G.indptr.astype(np.int64),
        "graph_indices": G.indices.astype(np.int64),
        "graph_data": G.data,
    }
    return datasets, {
        "n_input": n,
        "n_points": m,
        "n_duplicates": n - m,
        "n_edges": int(G.nnz // 2),
        "component_sizes": [int(c) for c in sizes],
        "k": k_shown,
        "default_K": int(default_K),
        "noise_level": float("nan"),
        "denoise_patch": 0,
        "noise_sigma": float("nan"),
        "placement_patch": 0,
        "ambient_dim": 0,
        "metric": "precomputed",
    }


def solve_precomputed(Q, out, opts, progress=None):
    """The embedding of a distance graph from Q: the dict of :func:`sakecli.core.steps.step_solve_components`.

    The d lowest modes (``solve.modes`` unless set), fitted to scale on the graph's edges, the geodesic
    start where it fits the unfoldings better, the stress polish on the exact edge lengths, and the
    too-sparse check (:mod:`sakecli.core.precomputed`).
    """
    G, labels, index, loc = out.graph.proximity_graph, out.graph.labels, out.neighborhoods.index, out.local
    d = opts.dim
    res = steps.step_solve_components(
        Q,
        index,
        loc.Y,
        loc.basis,
        d,
        labels,
        edges=regular_edges(G),
        mds_residual=loc.mds_residual,
        check_spectral=False,
        rescale=opts.solve_rescale,
        seed=opts.solve_seed,
        tol=opts.solve_tol,
        modes=policy.default_modes(d, precomputed=True) if opts.solve_modes is None else opts.solve_modes,
        method=opts.solve_method,
        progress=progress,
    )
    args = (G, labels, index, loc.Y, loc.basis)
    res = prefer_geodesic_start(res, *args, d, loc.mds_residual, opts.solve_rescale, opts.solve_method, opts.solve_seed)
    res = polish_on_edges(res, *args, loc.mds_residual, opts.solve_rescale, opts.solve_method)
    res["check"]["failures"] = res["check"]["failures"] + too_sparse_failure(res)
    res["edge_stretch"] = edge_stretch(res["Z"], G)
    return res
