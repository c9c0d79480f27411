"""The embedding of a point set in memory: every step of the pipeline and its policy decisions.

:func:`embed_points` resolves k and K from the data's noise level, builds the
graph, neighborhoods, local unfoldings and Q, solves, and — when neither k nor
K was given — tries the next candidate pair (:func:`neighbor_candidates`)
whenever the self-check of the result fails, instead of returning a failed
embedding.  The estimator is a thin front end over it.
"""

import time

import numpy as np
import scipy.sparse as sp

from ..errors import ParameterError
from . import pipeline
from . import precomputed as _precomputed

#: at most this many (k, K) pairs are tried when the self-check fails
MAX_CANDIDATES = 3


def neighbor_candidates(d, noisy):
    """(k, K) pairs tried in order when k and K are not given: the defaults, then a wider and a tighter pair.

    The defaults (:func:`pipeline.default_neighbors`) passed the self-check on
    every dataset measured; the alternatives are for data they do not suit:
    a larger k and K for sparse or uneven sampling, and K = k (the most local
    unfoldings) where neighborhoods straddle a fold of the manifold.
    """
    k, K = pipeline.default_neighbors(d, noisy)
    wider = (k + 4, (K // k) * (k + 4))
    tighter = (k + 2, k + 2)
    return [(k, K), wider, tighter][:MAX_CANDIDATES]


def embed_once(X, d, k, K, noise=None, correction=True, rescale=True, chunk_size=4096, seed=0, tol=0.0,
               modes=None, method="auto", components="refuse", algorithm="auto", smooth=False, knn=None,
               denoise="auto"):
    """graph -> neighborhoods -> local -> assemble -> solve at one (k, K).

    With ``denoise='auto'`` noisy points are projected onto their manifold
    by the graph step and every later step measures lengths on the
    projection (:func:`pipeline.denoises`).

    With ``components='each'`` a component of no more than K points gives
    each of its points the whole component as neighbourhood
    (:func:`pipeline.small_components` lists them).

    Returns
    -------
    dict with graph, neighborhoods, local (the step results), solve (:func:`pipeline.step_solve_components`),
    points (the distinct points, projected when denoised), noise, k, K, seconds (step -> wall seconds)
    """
    seconds = {}
    clock = time.perf_counter()

    def lap(step):
        nonlocal clock
        now = time.perf_counter()
        seconds[step] = now - clock
        clock = now

    g = pipeline.step_graph(X, k, algorithm=algorithm, components=components, d=d, measure_noise=noise is None,
                            knn=knn, noise=noise, denoise=denoise)
    noise = g["noise"]
    lap("graph")
    nb = pipeline.step_neighborhoods(g["graph"], K, pad_small=components == "each")
    lap("neighborhoods")
    Xu = X[g["unique_rows"]] if g["points"] is None else g["points"]
    loc = pipeline.step_local(Xu, nb["index"], g["graph"], d, correction, chunk_size, smooth=smooth,
                              global_gram=g["gram"])
    lap("local")
    Q = pipeline.step_assemble(nb["index"], loc["basis"])
    lap("assemble")
    res = pipeline.step_solve_components(Q, nb["index"], loc["Y"], loc["basis"], d, g["labels"],
                                         rescale=rescale, seed=seed, tol=tol, modes=modes, method=method,
                                         mds_residual=loc["mds_residual"])
    lap("solve")
    return {"graph": g, "neighborhoods": nb, "local": loc, "solve": res, "points": Xu, "noise": noise,
            "k": int(k), "K": int(K), "seconds": seconds}


def embed_points(X, d, k=None, K=None, **options):
    """The embedding of X (n, D) into R^d, with the (k, K) retry of the module docstring.

    Parameters
    ----------
    X : (n, D) array
    d : int
    k, K : int, optional; when both are None the candidates of :func:`neighbor_candidates` are tried
    **options : passed to :func:`embed_once`

    Returns
    -------
    the dict of :func:`embed_once` for the kept pair, with ``tried``: a list of (k, K, failures)
    for every pair tried, in order
    """
    auto = k is None and K is None
    denoise = options.get("denoise", "auto")
    k0, K0, noise, knn = pipeline.resolve_neighbors(X, d, k, K, algorithm=options.get("algorithm", "auto"),
                                                    return_knn=True, denoise=denoise)
    pairs = [(k0, K0)]
    if auto:
        n_distinct = X.shape[0]
        noisy = pipeline.embeds_as_noisy(noise, pipeline.denoises(noise, denoise, n_distinct, X.shape[1], d))
        pairs += [(a, b) for a, b in neighbor_candidates(d, noisy)[1:] if b < n_distinct and (a, b) != (k0, K0)]
    tried, best = [], None
    for a, b in pairs:
        result = embed_once(X, d, a, b, noise=noise, knn=knn, **options)
        failures = result["solve"]["check"]["failures"]
        tried.append((a, b, list(failures)))
        if best is None or _better(result, best):
            best = result
        if not failures:
            break
    best["tried"] = tried
    return best


def _better(a, b):
    """Fewer self-check failures, then lower median distortion."""
    ca, cb = a["solve"]["check"], b["solve"]["check"]
    return (len(ca["failures"]), ca["distortion"]) < (len(cb["failures"]), cb["distortion"])


def embed_precomputed(D, d, k=None, K=None, components="each", chunk_size=4096, rescale=True, seed=0, tol=0.0,
                      modes=None, method="auto"):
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
    chunk_size, rescale, seed, tol, method : as for :func:`embed_once`

    Returns
    -------
    dict with graph (the symmetric distance graph of the distinct rows), unique_rows, inverse, labels,
    component_sizes, neighborhoods, local, solve (:func:`pipeline.step_solve_components`), k (the valence
    shown to the user), K, edge_stretch (:func:`precomputed.edge_stretch` of the output)
    """
    k0, K0 = pipeline.default_neighbors(d, noisy=False)
    if not sp.issparse(D):  # a dense matrix stores every pair: keep the k nearest
        k = k0 if k is None else k
        D = sp.csr_matrix(np.where(np.eye(*D.shape, dtype=bool), 0.0, D))
    G, unique_rows, inverse = _precomputed.distance_graph(D, k)
    pipeline._graph.check_distinct_points(G.shape[0], d)
    K = (K0 if k is None else K0 * int(k) // k0) if K is None else K
    count, labels, sizes = pipeline.ranked_components(G)
    k_shown = int(np.diff(G.indptr).min()) if k is None else int(k)
    if count > 1 and components == "refuse":
        raise ParameterError(f"the precomputed distance graph is disconnected: "
                             f"{pipeline._graph.describe_components(sizes)}; store more neighbours, or set "
                             f"{{graph.components}} = 'each' to embed each piece")
    nb = pipeline.step_neighborhoods(G, K, pad_small=components == "each")
    loc = _precomputed.step_local_precomputed(nb["index"], G, d, chunk_size)
    Q = pipeline.step_assemble(nb["index"], loc["basis"])
    # the paper's d lowest modes, scaled on the exact edge lengths (core/precomputed.py)
    res = pipeline.step_solve_components(Q, nb["index"], loc["Y"], loc["basis"], d, labels,
                                         edges=_precomputed.regular_edges(G), mds_residual=loc["mds_residual"],
                                         check_spectral=False, rescale=rescale, seed=seed, tol=tol,
                                         modes=d if modes is None else modes,
                                         method=method)
    res = _precomputed.prefer_geodesic_start(res, G, labels, nb["index"], loc["Y"], loc["basis"], d,
                                             loc["mds_residual"], rescale, method, seed)
    res = _precomputed.polish_on_edges(res, G, labels, nb["index"], loc["Y"], loc["basis"], loc["mds_residual"],
                                       rescale, method)
    res["check"]["failures"] = res["check"]["failures"] + _precomputed.too_sparse_failure(res)
    return {"graph": G, "unique_rows": unique_rows, "inverse": inverse, "labels": labels, "component_sizes": sizes,
            "neighborhoods": nb, "local": loc, "solve": res, "k": k_shown, "K": int(K),
            "edge_stretch": _precomputed.edge_stretch(res["Z"], G)}
