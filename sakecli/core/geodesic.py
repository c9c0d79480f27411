"""The geodesic start of the isometric finish: landmark MDS of a graph's shortest paths, finished on the
local unfoldings, and when it replaces the spectral start.

The spectral solution is the finish's start (paper §2.6).  Where its modes fold the manifold the finish
cannot undo the fold; the long-range distances of the proximity graph (the ones Isomap embeds) give a
second start (:func:`geodesic_start`).  A distance graph always tries it (:mod:`sakecli.core.precomputed`);
points try it only when the embedding failed its self-check, and keep it only on the evidence of
:func:`rescued_by_geodesic_start`.
"""

import numpy as np
from scipy.sparse.csgraph import dijkstra

from . import assemble as _assemble
from . import isometric as _isometric
from . import selfcheck as _selfcheck
from . import solve as _solve
from .local import center_gram
from .selfcheck import BEFORE_FINISH

#: landmarks of the geodesic start (:func:`geodesic_start`), one Dijkstra run each.  The finish sets the
#: accuracy, not the count: affine_error over the S-curve and Swiss roll (n = 1500, k = 10, 13, 20, seeds
#: 0-2), median / worst, 16: 0.0058 / 0.0123, 32: 0.0057 / 0.0125, 128: 0.0056 / 0.0123, 512: 0.0055 /
#: 0.0124; those 18 fits took 5.9, 7.8, 13.2 and 33.1 s.  32 landmarks take 2.5 s at n = 100,000.
GEODESIC_LANDMARKS = 32


def maxmin_landmarks(graph, count, seed=0):
    """``count`` spread nodes of a connected graph by farthest-point sampling on its shortest paths.

    Parameters
    ----------
    graph : (n, n) CSR with edge lengths, connected
    count : int
    seed : int, picks the first node

    Returns
    -------
    rows : (L,) int64, L = min(count, n); distances : (L, n) float64, shortest-path lengths from each
    """
    n = graph.shape[0]
    count = min(int(count), n)
    rows = np.empty(count, np.int64)
    distances = np.empty((count, n))
    rows[0] = np.random.default_rng(seed).integers(n)
    nearest = np.full(n, np.inf)
    for j in range(count):
        distances[j] = dijkstra(graph, directed=False, indices=int(rows[j]))
        nearest = np.minimum(nearest, distances[j])
        if j + 1 < count:
            rows[j + 1] = int(np.argmax(nearest))
    return rows, distances


def landmark_mds(rows, distances, d):
    """Landmark MDS (de Silva and Tenenbaum 2004): classical MDS of the landmarks, every node triangulated.

    Parameters
    ----------
    rows : (L,) landmark nodes; distances : (L, n) shortest-path lengths from them; d : int

    Returns
    -------
    (n, d) float64, centred
    """
    S = distances[:, rows] ** 2
    S = 0.5 * (S + S.T)
    B = -0.5 * center_gram(S[None])[0]
    w, V = np.linalg.eigh(B)
    w, V = w[::-1][:d], V[:, ::-1][:, :d]
    w = np.maximum(w, 1e-300)
    # x = -1/2 L^# (delta_x - mean delta), with L^# the pseudo-inverse of the landmark coordinates
    Z = -0.5 * ((distances**2 - S.mean(axis=1, keepdims=True)).T @ (V / np.sqrt(w)))
    return Z - Z.mean(axis=0)


def geodesic_start(graph, d, count=GEODESIC_LANDMARKS, seed=0):
    """A start for the isometric finish from the graph's long-range distances (:func:`landmark_mds`)."""
    return landmark_mds(*maxmin_landmarks(graph, count, seed), d)


def finish_geodesic_start(
    graph, index, Y, basis, d, mds_residual=None, rescale=True, method="auto", seed=0, edges=None
):
    """The isometric finish started from :func:`geodesic_start`, scaled as the spectral one is: on the
    exact edge lengths ``edges`` ((pairs, lengths), a distance graph's) when given, else on the local
    unfoldings.

    Returns
    -------
    dict with Z (n, d), alignment_energy (as :func:`sakecli.core.steps.step_solve` reports it),
    check (:func:`selfcheck.check_embedding`), relative_position_error (n,)
    """
    N = _assemble.local_variance_form(index)
    Z, info = _isometric.align_to_local(geodesic_start(graph, d, seed=seed), index, Y, N, method=method)
    if rescale:
        M = _solve.fit_metric_edges(Z, *edges)[0] if edges is not None else _solve.fit_metric(Z, index, Y)[0]
        Z = _solve.metric_map(Z, M, d)
    check = _selfcheck.check_embedding(Z, index, Y, mds_residual)
    if not rescale:  # as step_solve: checked at the local scale, returned in unit-variance principal axes
        Z = _solve.principal_axes(Z)
        Z = Z / np.sqrt(np.mean(Z * Z, axis=0))
    return {
        "Z": Z,
        "alignment_energy": info["energy"],
        "check": check,
        "relative_position_error": _solve.relative_position_error(Z, index, basis),
    }


#: the geodesic finish replaces a failed spectral one when its misfit to the local unfoldings (the
#: alignment energy) is below this fraction of the spectral one's, with no more failed checks of the output
RESCUE_MARGIN = 0.9


def rescued_by_geodesic_start(res, graph, index, Y, basis, d, mds_residual=None, rescale=True, method="auto", seed=0):
    """A failed spectral result of points replaced by the finish from :func:`geodesic_start` when that fits
    the unfoldings better.

    The finish aligns to the local unfoldings from wherever it starts, so the start that ends nearer them
    is the better map, unless it trades a folded region for failed checks elsewhere.  The geodesic result
    is kept when its alignment energy is below :data:`RESCUE_MARGIN` times the spectral one's and it fails
    no more of the output's checks than the spectral output does; the spectral map's own failures
    (:data:`sakecli.core.selfcheck.BEFORE_FINISH`) do not count, as the geodesic start has no spectral
    map.  Neither test alone separates the better start on the random manifolds that failed the check
    (``docs/guide/selfcheck.md``, ``benchmarks/results/random_final.md``).

    Parameters
    ----------
    res : dict of :func:`sakecli.core.steps.step_solve` on a connected graph, its check failed
    graph : (m, m) CSR proximity graph (edge lengths); index, Y, basis, mds_residual : the local step's

    Returns
    -------
    ``res``, or a copy with the geodesic finish's Z, alignment_energy, check and relative_position_error,
    ``selected`` = 'geodesic', and the spectral output's ``spectral_failures`` and ``spectral_distortion``
    """
    alt = finish_geodesic_start(graph, index, Y, basis, d, mds_residual, rescale, method, seed)
    spectral = [f for f in res["check"]["failures"] if not f.startswith(BEFORE_FINISH)]
    better = alt["alignment_energy"] < RESCUE_MARGIN * res["alignment_energy"]
    if better and len(alt["check"]["failures"]) <= len(spectral):
        # the retry of (k, K) still compares the spectral start's self-check: the pair it keeps is the one
        # it kept without the geodesic start, whose finish is then the better of the two
        kept = {"spectral_failures": res["check"]["failures"], "spectral_distortion": res["check"]["distortion"]}
        return dict(res, selected="geodesic", **alt, **kept)
    return res
