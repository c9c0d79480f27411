"""Intrinsic dimension of a point set: three kinds of evidence and a vote.

The paper leaves the choice of d to the user (§5, Fig. 15).  Three estimates,
each from a different property of a d-manifold:

* **MLE** (Levina & Bickel 2004, with the MacKay & Ghahramani averaging): in a
  ball of a d-manifold the number of points grows as r^d, so the log ratios of
  neighbour distances log(T_k / T_j) have mean 1/d.
* **Local PCA**: the centred Gram block of a small neighbourhood has d large
  eigenvalues and D - d small ones (curvature and noise); the estimate is the
  smallest d whose leading mean eigenvalues hold 90% of the local variance.
* **Q test** (§2.4–2.6): for each candidate d, the embedding by the d lowest
  non-constant eigenvectors of Q_d and its relative position error ||L_i S_i Z|| / ||E_i(Z)||
  (Fig. 9, right), the part of each neighbourhood's embedded edges that is not
  affine in its d-dimensional unfolding.  Below the true dimension the local
  unfoldings drop a direction that turns from patch to patch, so no global
  coordinates are affine in all of them and the median error is O(1) (0.3 to
  0.7 measured); from the true dimension on it falls to the curvature and
  noise level (1e-3 to 6e-2 measured on the paper's datasets).  The eigenvalues
  of Q_d are reported too; their absolute size also scales with the sampling
  density (about (h/L)^4 for patch size h and extent L), so they are evidence
  to read rather than a threshold.

The estimate is the value at least two of the three agree on, or the MLE's
rounding otherwise.
"""

from dataclasses import replace

import numpy as np

from .errors import ParameterError
from .local import gram_blocks

#: neighbour ranks averaged by the MLE (Levina & Bickel's suggested range)
MLE_RANGE = (10, 20)
#: a candidate d passes the Q test when the median relative position error is below this
Q_THRESHOLD = 0.15
#: local PCA: the leading d directions must hold this fraction of the local variance
PCA_FRACTION = 0.9
#: graph valence of the Q test when the options leave ``graph.k`` unset (its K then twice that)
DIMENSION_K = 8


def mle_dimension(distances, k_range=MLE_RANGE):
    """Levina–Bickel maximum-likelihood intrinsic dimension.

    Parameters
    ----------
    distances : (n, kmax) array
        Distances of each point to its nearest neighbours, ascending, itself
        excluded, kmax >= k_range[1].  Zero distances (duplicates) are ignored.
    k_range : (int, int)
        Neighbour counts k1..k2 whose estimates are averaged.

    Returns
    -------
    estimate : float, the mean over k of the per-k estimates
    per_k : (k2 - k1 + 1,) array, the estimate for each k
    local : (n,) array, each point's estimate at k2 (its inverse averaged over k)
    """
    T = np.asarray(distances, np.float64)
    k1, k2 = int(k_range[0]), int(k_range[1])
    if k1 < 2 or k2 < k1 or T.shape[1] < k2:
        raise ValueError(f"the MLE needs 2 <= k1 <= k2 <= {T.shape[1]} neighbour distances, got {k1}..{k2}")
    ok = T[:, 0] > 0
    T = T[ok]
    logs = np.log(T[:, :k2])
    per_k = []
    inv_local = np.zeros(T.shape[0])
    for k in range(k1, k2 + 1):
        # (1/(k-1)) sum_{j<k} log(T_k / T_j): the inverse of the local estimate
        inv = logs[:, k - 1] - logs[:, : k - 1].mean(axis=1)
        inv_local += inv
        per_k.append(1.0 / np.mean(inv))  # MacKay-Ghahramani: average the inverses, then invert
    per_k = np.asarray(per_k)
    local = (k2 - k1 + 1) / np.maximum(inv_local, 1e-300)
    return float(per_k.mean()), per_k, local


def local_pca_spectrum(gram):
    """Mean normalised eigenvalue spectrum of centred neighbourhood Gram blocks.

    Parameters
    ----------
    gram : (c, m, m) centred Gram blocks (or (c, m, D) centred coordinates' Gram)

    Returns
    -------
    spectrum : (m,) mean over neighbourhoods of the eigenvalues divided by their sum, descending
    """
    w = np.linalg.eigvalsh(gram)[:, ::-1]
    w = np.maximum(w, 0.0)
    w /= np.maximum(w.sum(axis=1, keepdims=True), 1e-300)
    return w.mean(axis=0)


def pca_dimension(spectrum, max_dim, fraction=PCA_FRACTION):
    """The smallest d whose leading d mean eigenvalues hold ``fraction`` of the local variance.

    Parameters
    ----------
    spectrum : (m,) normalised, descending
    max_dim : int, at most the ambient dimension (returned when no smaller d suffices)
    fraction : float

    Returns
    -------
    d : int
    cumulative : (max_dim,) the cumulative fractions for d = 1..max_dim
    """
    cumulative = np.cumsum(np.asarray(spectrum, float))[: int(max_dim)]
    hit = np.flatnonzero(cumulative >= fraction)
    return (int(hit[0]) + 1 if hit.size else int(max_dim)), cumulative


def q_dimension(q_errors, candidates, threshold=Q_THRESHOLD):
    """The smallest candidate whose median relative position error is below the threshold.

    Parameters
    ----------
    q_errors : (c,) array, median relative position error of the embedding per candidate
    candidates : (c,) increasing ints
    threshold : float

    Returns
    -------
    int or None: the first passing candidate, max(candidates) + 1 when none
    passes (the data need more dimensions than were tried), None without candidates
    """
    if len(candidates) == 0:
        return None
    for d, r in zip(candidates, q_errors):
        if r < threshold:
            return int(d)
    return int(max(candidates)) + 1


def vote(mle, pca, q):
    """Combine the three estimates: a value two of them share, else the MLE's rounding.

    Parameters
    ----------
    mle : float
    pca : int
    q : int or None

    Returns
    -------
    int
    """
    m = max(1, int(round(mle)))
    votes = [m, int(pca)] + ([int(q)] if q is not None else [])
    for v in votes:
        if votes.count(v) >= 2:
            return v
    return m


def q_evidence(X, candidates, options):
    """Embed in each candidate dimension and measure how affine the result is in every neighbourhood.

    Each candidate runs the embedding's chain (:func:`sakecli.core.embed.embed_points`) up to its assemble
    step, at ``options`` with ``dim = d``, in one store (a step whose parameters do not change with d is
    computed once).  :func:`estimate_dimension` turns the graph step's projection of noisy points and its
    outlier removal off: both fit d-dimensional patches, and below the true dimension they flatten the
    data onto a d-manifold, which then passes the test (measured on the 2-D S-curve band: the median
    error at d = 1 fell from 0.33 to 0.10, under the threshold).

    Parameters
    ----------
    X : (n, D) points
    candidates : ints, each < D and < K
    options : :class:`sakecli.params.EmbedOptions` (k and K set)

    Returns
    -------
    errors : (c,) median relative position error of the d-dimensional embedding
    eigenvalues : list of (d,) arrays, the d lowest non-constant eigenvalues of each Q_d,
        divided by mean(diag Q_d)
    note : str, why the test was skipped ('' when it ran: then ``errors`` has one entry per candidate)
    """
    from .embed import embed_points
    from .solve import lowest_eigenvectors, relative_position_error
    from .store import MemoryStore

    store = MemoryStore()
    errors, values = [], []
    for d in candidates:
        out = embed_points(X, replace(options, dim=int(d)), store=store, stop_after="assemble", retry=False)
        sizes = out.graph.component_sizes
        if len(sizes) > 1:
            from .graph import describe_components

            k = out.graph.k
            return (
                np.zeros(0),
                [],
                f"skipped: the proximity graph (k = {k}) is disconnected ({describe_components(sizes)})",
            )
        Q = out.assemble.Q
        # the paper's embedding (eigenvectors 2..d+1, §2.6), scaled to entries of order one
        w, V, _ = lowest_eigenvectors(Q, int(d))
        V = V * np.sqrt(V.shape[0])
        values.append(w / np.mean(Q.diagonal()))
        errors.append(float(np.median(relative_position_error(V, out.neighborhoods.index, out.local.basis))))
    return np.asarray(errors), values, ""


def estimate_dimension(X, options, max_dim=None, k_range=MLE_RANGE, n_pca=None, use_q=True):
    """Estimate the intrinsic dimension of a point set, with the evidence.

    Parameters
    ----------
    X : (n, D) points
    options : :class:`sakecli.params.EmbedOptions`, the embedding's options the Q test runs the chain with
        (:func:`q_evidence`; no projection of noisy points, no outlier removal); its ``graph_k`` and
        ``neighborhoods_K`` unset take :data:`DIMENSION_K` and twice that (the candidates d are below K)
    max_dim : int, largest dimension considered (default min(D, 6))
    k_range : (int, int), neighbour counts of the MLE
    n_pca : int, neighbours of each local PCA (default k_range[1])
    use_q : bool, run the Q test (one embedding up to Q and one eigensolve per candidate)

    Returns
    -------
    dict with
        estimate : int
        mle : float, mle_per_k : array, mle_local : (n,) array
        pca : int, pca_spectrum : array (mean normalised local spectrum), pca_cumulative : array
        q : int or None, q_candidates : array, q_errors : array (median relative
        position error per candidate), q_eigenvalues : list of arrays (lowest
        eigenvalues of Q_d / mean(diag Q_d)), q_note : str (why the Q test was skipped)
    """
    from . import graph as _graph

    if options.graph_metric == "precomputed":
        raise ParameterError(
            "the intrinsic dimension is measured on point coordinates, and {graph.metric} = 'precomputed' gives "
            "distances only: estimate it from the points, with {graph.metric} = 'euclidean'"
        )
    X = np.asarray(X)
    unique_rows, _ = _graph.merge_duplicates(X)
    Xu = X[unique_rows]
    n, D = Xu.shape
    max_dim = int(min(D, 6) if max_dim is None else min(max_dim, D))
    n_pca = int(k_range[1] if n_pca is None else n_pca)
    kmax = min(n - 1, max(k_range[1], n_pca))
    ind, dist = _graph.knn(Xu, kmax)
    mle, per_k, local = mle_dimension(dist, (min(k_range[0], kmax), min(k_range[1], kmax)))
    members = np.concatenate([np.arange(n)[:, None], ind[:, :n_pca]], axis=1)
    spectrum = local_pca_spectrum(gram_blocks(Xu, members, chunk=2048))
    pca, pca_cumulative = pca_dimension(spectrum, max_dim)
    k = int(options.graph_k or DIMENSION_K)
    K = int(options.neighborhoods_K or 2 * k)
    candidates = np.arange(1, min(max_dim, D - 1, K - 1) + 1) if use_q else np.arange(0)
    q, q_errors, q_values = None, np.zeros(0), []
    q_note = "" if candidates.size else "no candidate d below the ambient dimension and K"
    if candidates.size:
        options = replace(options, graph_k=k, neighborhoods_K=K, graph_denoise="none", graph_outliers="keep")
        q_errors, q_values, q_note = q_evidence(Xu, candidates, options)
        if not q_note:
            q = min(q_dimension(q_errors, candidates), max_dim)
        else:
            candidates = np.arange(0)
    return {
        "estimate": vote(mle, pca, q),
        "mle": mle,
        "mle_per_k": per_k,
        "mle_local": local,
        "pca": pca,
        "pca_spectrum": spectrum,
        "pca_cumulative": pca_cumulative,
        "q": q,
        "q_candidates": candidates,
        "q_errors": q_errors,
        "q_note": q_note,
        "q_eigenvalues": q_values,
    }
