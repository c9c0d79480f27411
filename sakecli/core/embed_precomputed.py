"""The chain of ``metric='precomputed'``: a sparse distance graph through the precomputed variants of the steps (:mod:`sakecli.core.precomputed`), storeless, for the estimator."""

import numpy as np
import scipy.sparse as sp

from . import graph as _graph
from . import policy
from . import steps as _steps
from .errors import ParameterError
from .precomputed import (
    distance_graph,
    edge_stretch,
    polish_on_edges,
    prefer_geodesic_start,
    regular_edges,
    step_local_precomputed,
    too_sparse_failure,
)


def embed_precomputed(
    D, d, k=None, K=None, components="each", chunk_size=4096, rescale=True, seed=0, tol=0.0, modes=None, method="auto"
):
    """The embedding of a distance graph (``metric='precomputed'``) into R^d.

    The local unfoldings come from the graph's own distances
    (:mod:`sakecli.core.precomputed`), the solve takes the paper's d lowest
    modes, and the final scale is fitted on the exact edge lengths.

    Parameters
    ----------
    D : (n, n) sparse matrix of distances (stored entries are edges) or dense array (every pair; the k
        nearest of each row are kept)
    d : int
    k : int, optional; neighbours kept per row (default: all stored ones; a dense D keeps the default k)
    K : int, optional; geodesic neighbourhood size (default scaled with k as for points)
    components : {'each', 'refuse'}; a disconnected graph is embedded piece by piece, or refused
    modes : int, optional; modes searched (default d: the paper's d lowest)
    chunk_size, rescale, seed, tol, method : as for :func:`embed_points`

    Returns
    -------
    dict with graph (the symmetric distance graph of the distinct rows), unique_rows, inverse, labels,
    component_sizes, neighborhoods, local, solve (:func:`_steps.step_solve_components`), k (the valence
    shown to the user), K, edge_stretch (:func:`precomputed.edge_stretch` of the output)
    """
    k0, K0 = policy.default_neighbors(d, noisy=False)
    if not sp.issparse(D):  # a dense matrix stores every pair: keep the k nearest
        k = k0 if k is None else k
        D = sp.csr_matrix(np.where(np.eye(*D.shape, dtype=bool), 0.0, D))
    G, unique_rows, inverse = distance_graph(D, k)
    _graph.check_distinct_points(G.shape[0], d)
    K = (K0 if k is None else K0 * int(k) // k0) if K is None else K
    count, labels, sizes = _steps.ranked_components(G)
    k_shown = int(np.diff(G.indptr).min()) if k is None else int(k)
    if count > 1 and components == "refuse":
        raise ParameterError(
            f"the precomputed distance graph is disconnected: "
            f"{_graph.describe_components(sizes)}; store more neighbours, or set "
            f"{{graph.components}} = 'each' to embed each piece"
        )
    nb = _steps.step_neighborhoods(G, K, pad_small=components == "each")
    loc = step_local_precomputed(nb["index"], G, d, chunk_size)
    Q = _steps.step_assemble(nb["index"], loc["basis"])
    # the paper's d lowest modes, scaled on the exact edge lengths (core/precomputed.py)
    res = _steps.step_solve_components(
        Q,
        nb["index"],
        loc["Y"],
        loc["basis"],
        d,
        labels,
        edges=regular_edges(G),
        mds_residual=loc["mds_residual"],
        check_spectral=False,
        rescale=rescale,
        seed=seed,
        tol=tol,
        modes=d if modes is None else modes,
        method=method,
    )
    res = prefer_geodesic_start(
        res, G, labels, nb["index"], loc["Y"], loc["basis"], d, loc["mds_residual"], rescale, method, seed
    )
    res = polish_on_edges(res, G, labels, nb["index"], loc["Y"], loc["basis"], loc["mds_residual"], rescale, method)
    res["check"]["failures"] = res["check"]["failures"] + too_sparse_failure(res)
    return {
        "graph": G,
        "unique_rows": unique_rows,
        "inverse": inverse,
        "labels": labels,
        "component_sizes": sizes,
        "neighborhoods": nb,
        "local": loc,
        "solve": res,
        "k": k_shown,
        "K": int(K),
        "edge_stretch": edge_stretch(res["Z"], G),
    }
