"""SAKE from a precomputed sparse distance graph (``metric='precomputed'``).

With a distance graph only the lengths of its edges are known, not the
points, so the local stage cannot form Gram blocks of coordinates, nor PCA
tangent planes, nor the geodesic curvature correction of §2.3.  What is done
instead, per neighborhood P_i: the shortest-path distances inside the subgraph
induced by P_i (local Isomap, the paper's distances before the correction),
then classical MDS of those distances.  The induced subgraph of a geodesic
neighborhood is always connected: bounded Dijkstra settles the predecessor of
every settled node first, so each member's shortest path from the centre lies
inside P_i.

The paper's rule for the embedding (eigenvectors 2..d+1) is used rather than
a search over more modes: that search scores candidate maps by the local
lengths, which graph distances bias.  Measured on a flat patch (n = 2000,
k = 10, K = 20) affine_error 0.095 with d modes, 0.45 with d + 2; the graph's
exact edge lengths set the final scale (rigid_error 0.099, 0.71 from the
local lengths).

Those unfoldings, unlike those of points, do not fit together well enough for
the spectral solve: on sparse graphs the lowest modes of Q have no gap (kNN
graphs of the S-curve, n = 1500, k = 10: eigenvalues 0.0113, 0.0113, 0.0125,
0.0132), and the isometric finish, started from them, stays in a fold on some
samples (affine_error 0.23-0.28 at k = 10 on two of three seeds).  So a
second start is finished as well (:func:`prefer_geodesic_start`): landmark
MDS of the graph's shortest paths (:func:`geodesic_start`, the long-range
distances Isomap uses, from 32 landmarks), aligned to the same local
unfoldings; the one that then misfits them less is kept, for each connected
component on its own (two S-curves apart, 800 and 600 points, k = 10:
0.0097 and 0.0116, Isomap on each piece alone 0.0285 and 0.0383; the
spectral start alone 0.108 on the first).  The long-range
start sets the global layout, the alignment the local lengths, so the result
is more accurate than Isomap on the same graph on every connected kNN graph
measured but those of small rolls (n = 400-600) whose edges short-cut between
the sheets, where both fail (affine_error 0.43-0.90, 1.16-1.40 times Isomap's)
and the self-check reports it.

Last, on a graph of one component at true scale, a stress polish on the
exact edge lengths (:func:`stress_polish`, SMACOF over the graph's edges)
gives every edge its given length; it is skipped where more than 1% of the edges are stretched by over 50%, edges that
short-cut between the sheets of the manifold and would fold it (the roll at
k = 30: 23-27% of its edges on two of three seeds; polished anyway, 0.0048 ->
0.30).  affine_error over seeds 0-2, kNN distance graph of k neighbours,
n = 1500 (benchmarks/bench_quality.py, precomputed section; "before": the
spectral start alone, no polish):

==  =============================  =============================
k   S-curve: SAKE / Isomap         Swiss roll: SAKE / Isomap
    (before)                       (before)
==  =============================  =============================
10  0.0010-0.0071 / 0.021-0.025    0.0014-0.0067 / 0.021-0.027
    (0.045-0.28)                   (0.017-0.23)
13  0.0014-0.0043 / 0.016-0.018    0.0021-0.0039 / 0.017-0.020
    (0.069-0.17)                   (0.012-0.10)
20  0.0002-0.0038 / 0.009-0.012    0.0011-0.0013 / 0.009-0.013
    (0.0057-0.021)                 (0.0060-0.018)
30  0.0002-0.0012 / 0.0068-0.0073  0.0014-0.0078 / 0.30-0.50
    (0.0019-0.0037)                (0.0020-0.0078)
==  =============================  =============================

Without the polish the geodesic start alone gave 0.0061-0.0111, 0.0046-0.0063,
0.0020-0.0050, 0.0011-0.0020 (S-curve) and 0.0068-0.0125, 0.0046-0.0078,
0.0019-0.0035, 0.0020-0.0078 (roll).  At k = 30 the roll's graph short-cuts
between its sheets: Isomap fails on it and so does the geodesic start, whose
misfit then keeps the spectral one.  On shapes not used in tuning, at
k = 10-30, SAKE's error over Isomap's: a flat patch 0.01-0.10, a helix band
0.12-0.71, an S-curve with noise sigma = 0.05 0.52-0.77 (not polished: 1-3% of
its edges stretched); on sparser connected graphs (S-curve, roll, flat patch,
k = 4-8, n = 1500-3000) 0.08-0.89.  The second start costs 32 Dijkstra runs
and one more finish, the polish 30 solves with one factorization: at
n = 1500 a fit takes 0.3-0.55 s (0.2-0.3 s before), Isomap 0.4-1.1 s.

Where the unfoldings misfit the result by more than :data:`MISFIT_LIMIT`
the graph is reported too sparse to tell (:func:`too_sparse_failure`).

A stress refinement of each unfolding on its exact edge lengths (SMACOF, 30
iterations) was measured: it cut the median local error from 0.105 to 0.027
but left the global error as it was (0.095 -> 0.098; the worst 1% of the
unfoldings, folded from the start, dominate), so it is not used.
"""

import numpy as np
import scipy.sparse as sp
from numba import prange
from scipy.sparse.csgraph import connected_components

from . import assemble as _assemble
from . import isometric as _isometric
from . import selfcheck as _selfcheck
from . import solve as _solve
from . import steps as _steps
from .errors import DataError, ParameterError
from .geodesic import finish_geodesic_start
from .local import center_gram, local_geometry, local_in_chunks
from .native import kernel


def distance_graph(A, k=None):
    """Symmetric proximity graph of the distinct points of a square sparse distance matrix.

    Parameters
    ----------
    A : (n, n) scipy.sparse matrix
        Stored entries are edge lengths; the diagonal is ignored; an
        off-diagonal stored zero means two coincident points, which are
        merged into one (as duplicate rows are with coordinates).
    k : int, optional
        Keep only the k shortest stored edges of every distinct point (every
        one must then hold at least k); all stored edges when None.

    Returns
    -------
    graph : (m, m) CSR, symmetric (i ~ j when either row stores the other),
        sorted indices, float64 weights, over the m distinct points.
    unique_rows : (m,) int64, the row of A kept for each distinct point
    inverse : (n,) int64, the distinct point of each row of A
    """
    if A.shape[0] != A.shape[1]:
        raise DataError(f"a precomputed distance graph must be square (n x n), got shape {A.shape}")
    n = A.shape[0]
    coo = sp.coo_matrix(A, dtype=np.float64)
    off = coo.row != coo.col  # the diagonal carries no edge; explicit zeros elsewhere are kept
    rows, cols, vals = coo.row[off].astype(np.int64), coo.col[off].astype(np.int64), coo.data[off]
    if np.any(~np.isfinite(vals)) or np.any(vals < 0):
        raise DataError(
            "Negative values in data passed to a precomputed distance graph: it must hold "
            "finite, non-negative distances"
        )
    unique_rows, inverse = coincident_points(rows, cols, vals == 0, n)
    A = min_merged(inverse[rows], inverse[cols], vals, (unique_rows.size, unique_rows.size))
    if k is not None:
        A = _keep_shortest(A, int(k))
    G = A.maximum(A.T).tocsr()
    G.sort_indices()
    return G, unique_rows, inverse


def coincident_points(rows, cols, zero, n):
    """Groups of points joined by stored zero distances.

    Returns
    -------
    unique_rows (m,) int64 (first row of each group, in input order), inverse (n,) int64
    """
    if not np.any(zero):
        return np.arange(n, dtype=np.int64), np.arange(n, dtype=np.int64)
    joined = sp.csr_matrix((np.ones(int(zero.sum())), (rows[zero], cols[zero])), shape=(n, n))
    _, labels = connected_components(joined, directed=False)
    _, first, inverse = np.unique(labels, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    return first[order].astype(np.int64), rank[inverse.ravel()].astype(np.int64)


def min_merged(rows, cols, vals, shape, drop_diagonal=True):
    """CSR matrix of the entries, the shortest one where several fall on one cell (and no diagonal)."""
    if drop_diagonal:
        keep = rows != cols
        rows, cols, vals = rows[keep], cols[keep], vals[keep]
    order = np.lexsort((vals, cols, rows))
    rows, cols, vals = rows[order], cols[order], vals[order]
    first = np.ones(rows.size, bool)
    first[1:] = (rows[1:] != rows[:-1]) | (cols[1:] != cols[:-1])
    return sp.csr_matrix((vals[first], (rows[first], cols[first])), shape=shape)


def shortest_per_row(A, k=None, min_width=1):
    """The k smallest stored entries of each row of a CSR matrix, as padded arrays.

    Ties keep the order of the row's stored entries.

    Parameters
    ----------
    A : (c, m) scipy.sparse.csr_matrix
    k : int, optional; every stored entry when None
    min_width : int, the fewest columns returned

    Returns
    -------
    columns : (c, s) int64, -1 past a row's count; values : (c, s) float64, inf past it; sorted by value,
    with s = min(k, most entries of a row), at least ``min_width``
    """
    counts = np.diff(A.indptr)
    s = int(counts.max()) if counts.size else 0
    s = max(min(s, int(k)) if k is not None else s, min_width)
    columns = np.full((A.shape[0], s), -1, np.int64)
    values = np.full((A.shape[0], s), np.inf)
    for i in range(A.shape[0]):
        lo, hi = A.indptr[i], A.indptr[i + 1]
        order = np.argsort(A.data[lo:hi], kind="stable")[:s]
        columns[i, : order.size] = A.indices[lo:hi][order]
        values[i, : order.size] = A.data[lo:hi][order]
    return columns, values


def _keep_shortest(A, k):
    """Keep the k smallest stored entries of each row of a CSR matrix."""
    counts = np.diff(A.indptr)
    short = np.flatnonzero(counts < k)
    if short.size:
        raise ParameterError(
            f"{short.size} rows of the precomputed distance graph store fewer than "
            f"{{graph.k}} = {k} distances (first: row {short[0]} with {counts[short[0]]}); "
            f"store more neighbours or lower {{graph.k}}"
        )
    cols, vals = shortest_per_row(A, k)
    rows = np.repeat(np.arange(A.shape[0]), cols.shape[1])
    return sp.csr_matrix((vals.ravel(), (rows, cols.ravel())), shape=A.shape)


def merged_queries(D_new, inverse, m):
    """(c, n) distances to the training rows -> (c, m) distances to their distinct points."""
    coo = sp.coo_matrix(D_new, dtype=np.float64)
    return (
        min_merged(coo.row.astype(np.int64), inverse[coo.col], coo.data, (D_new.shape[0], m), False)
        if coo.nnz
        else sp.csr_matrix((D_new.shape[0], m))
    )


def edge_stretch(Z, graph):
    """Median relative error of the embedded edge lengths against the graph's.

    A sheet folded or collapsed onto a curve shortens the edges across the
    fold, which no rigid map of the graph does.
    """
    coo = graph.tocoo()
    length = np.linalg.norm(Z[coo.row] - Z[coo.col], axis=1)
    return float(np.median(np.abs(length - coo.data) / coo.data))


def regular_edges(graph):
    """The same number of shortest edges from every node, as kNN-shaped arrays.

    Returns
    -------
    indices : (n, kmin) int64, distances : (n, kmin) float64, with kmin the
    smallest degree of the graph
    """
    return shortest_per_row(graph, int(np.diff(graph.indptr).min()), min_width=0)


@kernel(parallel=True)
def _induced_squared_lengths(members, indptr, indices, data):
    """S[i, a, b] = w^2 of the graph edge members[i, a] ~ members[i, b], 0 where none."""
    c, m = members.shape
    S = np.zeros((c, m, m))
    for i in prange(c):
        order = np.argsort(members[i])
        sorted_members = members[i][order]
        for a in range(m):
            v = members[i, a]
            for t in range(indptr[v], indptr[v + 1]):
                u = indices[t]
                j = np.searchsorted(sorted_members, u)
                if j < m and sorted_members[j] == u:
                    b = order[j]
                    S[i, a, b] = data[t] * data[t]
    return S


def edge_gram_blocks(members, graph):
    """Pseudo-Gram blocks whose implied edge lengths are the graph's.

    For B = -1/2 J S J with S symmetric and zero on the diagonal,
    B_aa + B_bb - 2 B_ab = S_ab, so the shortest-path kernel
    of :func:`sakecli.core.local.local_geometry` (without correction) reads
    the graph's edge lengths from B as it reads |x_a - x_b| from a true Gram
    block.

    Parameters
    ----------
    members : (c, m) int64
    graph : CSR proximity graph with edge lengths

    Returns
    -------
    (c, m, m) float64
    """
    S = _induced_squared_lengths(
        members, graph.indptr.astype(np.int64), graph.indices.astype(np.int64), graph.data.astype(np.float64)
    )
    S = 0.5 * (S + np.swapaxes(S, 1, 2))
    return -0.5 * center_gram(S)


def local_geometry_from_graph(members, graph, d):
    """Local MDS coordinates and affine-kernel bases from graph distances only.

    Parameters
    ----------
    members : (c, m) int64 neighborhoods (centre first)
    graph : CSR proximity graph with edge lengths
    d : int

    Returns
    -------
    dict with Y (c, m, d), basis (c, m-1, d), rank (c,), mds_residual (c,),
    n_disconnected (c,)
    """
    return local_geometry(edge_gram_blocks(members, graph), members, graph, d, correction=False)


def step_local_precomputed(index, graph, d, chunk_size=4096, progress=None, sink=None):
    """:func:`local_geometry_from_graph` over all neighborhoods, in chunks (:func:`local.local_in_chunks`;
    ``progress`` and ``sink`` are its own)."""
    return local_in_chunks(
        index, d, lambda members: local_geometry_from_graph(members, graph, d), chunk_size, progress, sink
    )


#: the geodesic start is kept unless its finish misfits the local unfoldings by more than this factor of the
#: spectral one's.  The unfoldings of a graph are biased where a neighbourhood barely spans the manifold
#: (a thin strip: its width a few edges), and there the spectral map that fits them best is bent.  Measured
#: (kNN graphs, n = 1500, k = 10, 13): thin cone strips of aspect 15-24, the geodesic finish's misfit 1.3-2.8
#: times the spectral one's with 1.3-7x lower affine_error (the spectral 1.3-2.4x Isomap's); graphs that
#: short-cut between the sheets of a roll (k = 30), the geodesic finish folded and 25-59 times the misfit;
#: on the S-curve and the roll at k = 10-20 both finishes agree or the geodesic one fits better.
GEODESIC_PREFERENCE = 3.0


def _prefers_geodesic(geodesic_energy, spectral_energy):
    """Whether the geodesic start's finish is kept over the spectral one (:data:`GEODESIC_PREFERENCE`)."""
    return geodesic_energy < GEODESIC_PREFERENCE * spectral_energy


def prefer_geodesic_start(
    res, graph, labels, index, Y, basis, d, mds_residual=None, rescale=True, method="auto", seed=0
):
    """The result of :func:`finish_geodesic_start` in place of the spectral one ``res`` unless it fits far worse.

    Worse is a higher alignment energy (misfit to the local unfoldings), by more
    than :data:`GEODESIC_PREFERENCE` times: the spectral one is kept where the
    geodesic start is the wrong one (a graph whose long paths short-cut between
    the sheets of a roll).  Each
    connected component (``labels``, 0 the largest) is decided on its own;
    there the spectral output is finished once more to give it an energy of
    its own, and a component of no more than K + 1 points keeps it.

    Returns
    -------
    the dict ``res`` of :func:`sakecli.core.steps.step_solve_components`, updated; ``selected`` is
    'geodesic' where the geodesic start was kept for component 0
    """
    if labels.size == 0 or labels.max() == 0:
        alt = finish_geodesic_start(
            graph, index, Y, basis, d, mds_residual, rescale, method, seed, regular_edges(graph)
        )
        return (
            dict(res, selected="geodesic", **alt)
            if _prefers_geodesic(alt["alignment_energy"], res["alignment_energy"])
            else res
        )
    out = dict(res)
    rpe = np.array(res["relative_position_error"], float)
    distortion = np.array(res["check"]["per_point_distortion"], float)
    parts, failures, check0 = [], [], res["check"]
    for c in range(int(labels.max()) + 1):
        rows = np.flatnonzero(labels == c)
        part = res["Z"][rows]
        kept = [f for f in res["check"]["failures"] if f.startswith(f"component {c} (")]
        if rows.size > index.shape[1]:
            local = np.full(labels.size, -1, np.int64)
            local[rows] = np.arange(rows.size)
            sub_index, sub_Y = local[index[rows]], Y[rows]
            sub_graph = graph[rows][:, rows].tocsr()
            alt = finish_geodesic_start(
                sub_graph,
                sub_index,
                sub_Y,
                basis[rows],
                d,
                None if mds_residual is None else mds_residual[rows],
                rescale,
                method,
                seed,
                regular_edges(sub_graph),
            )
            spectral = _isometric.align_to_local(
                part, sub_index, sub_Y, _assemble.local_variance_form(sub_index), method=method
            )[1]["energy"]
            if _prefers_geodesic(alt["alignment_energy"], spectral):
                part, rpe[rows] = alt["Z"], alt["relative_position_error"]
                distortion[rows] = alt["check"]["per_point_distortion"]
                kept = [f"component {c} ({rows.size} points): {f}" for f in alt["check"]["failures"]]
                if c == 0:
                    out.update(selected="geodesic", alignment_energy=alt["alignment_energy"])
                    check0 = alt["check"]
        parts.append((rows, part))
        failures += kept
    Z = np.empty_like(res["Z"])
    for (rows, _), placed in zip(parts, _steps.layout_components([part for _, part in parts])):
        Z[rows] = placed
    out.update(Z=Z, relative_position_error=rpe, check=dict(check0, per_point_distortion=distortion, failures=failures))
    return out


#: the stress polish (:func:`polish_on_edges`) leaves out an edge whose embedded length is off the given
#: one by more than this fraction ...
POLISH_OUTLIER = 0.5
#: ... and is skipped where more than this fraction of the edges are left out (a graph that short-cuts)
POLISH_MAX_OUTLIERS = 0.01
#: SMACOF iterations of the polish
POLISH_ITERATIONS = 30


def stress_polish(Z, graph, method="auto", iterations=POLISH_ITERATIONS):
    """SMACOF of Z on the graph's exact edge lengths (unit weights), or None where it is not to be trusted.

    Minimizes sum over edges (|z_i - z_j| - w_ij)^2 by Guttman transforms
    Z <- L^+ B(Z) Z, L the Laplacian of the edges (factorized once).  Edges
    the input Z stretches by more than :data:`POLISH_OUTLIER` are left out;
    where more than :data:`POLISH_MAX_OUTLIERS` of them are, or the rest do
    not hold the graph together, None: such edges short-cut between the
    sheets of the manifold, and honouring them folds it.

    Parameters
    ----------
    Z : (n, d) embedding at the graph's scale; graph : (n, n) symmetric CSR of edge lengths

    Returns
    -------
    (n, d) float64, centred, or None
    """
    coo = sp.triu(graph, 1).tocoo()
    I, J, w = coo.row.astype(np.int64), coo.col.astype(np.int64), coo.data
    stretch = np.abs(np.linalg.norm(Z[I] - Z[J], axis=1) / w - 1.0)
    keep = stretch <= POLISH_OUTLIER
    if I.size == 0 or np.mean(~keep) > POLISH_MAX_OUTLIERS:
        return None
    I, J, w = I[keep], J[keep], w[keep]
    n = Z.shape[0]
    A = sp.csr_matrix((np.ones(I.size), (I, J)), shape=(n, n))
    A = (A + A.T).tocsr()
    if connected_components(A, directed=False)[0] != 1:
        return None
    solve = _solve.factorize(_solve.grounded(sp.diags(np.asarray(A.sum(axis=1)).ravel()) - A), method)[0]
    Z = np.array(Z, float)
    for _ in range(iterations):
        ratio = w / np.maximum(np.linalg.norm(Z[I] - Z[J], axis=1), 1e-300)
        B = sp.csr_matrix((-ratio, (I, J)), shape=(n, n))
        B = B + B.T
        B = B - sp.diags(np.asarray(B.sum(axis=1)).ravel())
        Z = np.asarray(solve(B @ Z)).reshape(n, -1)
        Z -= Z.mean(axis=0)
    return Z


def polish_on_edges(res, graph, labels, index, Y, basis, mds_residual=None, rescale=True, method="auto"):
    """``res`` with its Z replaced by :func:`stress_polish` where that is trusted (one component, true scale).

    Returns
    -------
    the dict ``res`` of :func:`sakecli.core.steps.step_solve_components`, its Z, check and
    relative_position_error updated where polished; ``polished`` True or False
    """
    Z = stress_polish(res["Z"], graph, method) if rescale and (labels.size == 0 or labels.max() == 0) else None
    if Z is None:
        return dict(res, polished=False)
    return dict(
        res,
        Z=Z,
        polished=True,
        check=_selfcheck.check_embedding(Z, index, Y, mds_residual),
        relative_position_error=_solve.relative_position_error(Z, index, basis),
    )


#: alignment misfit (:func:`sakecli.core.isometric.align_to_local`'s energy) above which the graph is
#: reported too sparse to tell (:func:`too_sparse_failure`)
MISFIT_LIMIT = 0.05


def too_sparse_failure(res):
    """The self-check failure of an embedding whose local unfoldings do not fit together ([] if they do).

    ``res`` : the dict of :func:`sakecli.core.steps.step_solve_components` (its ``alignment_energy``).
    Measured on kNN graphs (module docstring): 1500 points of the S-curve, Swiss roll, flat patch,
    helix band and noisy S-curve at 10-30 neighbours misfit by at most 0.030 and were embedded more
    accurately than by Isomap (but for the roll at 30, whose graph short-cuts between the sheets and
    which Isomap fails); at 7-8 neighbours by 0.030-0.048 and at 4-6 by 0.045-0.09, still more
    accurately than by Isomap (its errors 0.03-0.11 there).  Graphs broken into pieces at 3-6
    neighbours (which Isomap refuses) misfit by 0.059-0.113.  Failed embeddings: rolls of 400 points,
    whose graphs short-cut between the sheets (Isomap fails too), misfit by 0.05-0.10, and one of 600
    points at 13 neighbours by 0.025, which the self-check reports as folded.
    """
    misfit = float(res["alignment_energy"])
    if not misfit > MISFIT_LIMIT:
        return []
    return [
        f"the precomputed distance graph is too sparse to tell the manifold's shape: the local unfoldings "
        f"misfit the embedding by {100 * misfit:.0f}% (limit {100 * MISFIT_LIMIT:.0f}%), so it may be less "
        f"accurate than Isomap on the same graph; store more neighbours per point (with 10 or more "
        f"the embedding measured more accurate than Isomap's)"
    ]
