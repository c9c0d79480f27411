"""Compiled (numba) local geometry of a neighborhood (paper §2.3-2.4): shortest paths inside P_i with the
geodesic curvature correction, local MDS and the affine-kernel (edge) basis.

Each kernel is a pure function over arrays, parallel over neighborhoods (``prange``)
writing disjoint outputs, so results do not depend on the number of threads.
Ties are broken by node index, so every kernel is deterministic.

The compiled placement (:mod:`sakecli.core.kernels.placement`) calls the pieces written here instead of
writing them again: the seed edges of a new point, the sort by key, the pivoted Cholesky and the tangent
coordinates from it, the stopping rule of the subspace iteration, the double centring and the MDS
coordinates, the affine weights from an eigendecomposition, the weighted sum of fitted coordinates and the
loop products (:func:`cross_into`, :func:`gram_into`).  Those sum in scalars in a fixed order, so a piece
gives the same bits in either kernel; where this module calls LAPACK or BLAS (the eigensolves, ``@``) the
placement has loops and Jacobi rotations of its own.  The pieces are ``inline="always"``: numba writes
them into each caller instead of compiling, caching and linking each one as a function of its own (and
once more for every array layout it is called with).
"""

import numpy as np
from numba import njit, prange

from ..native import kernel


@njit(cache=True)
def _local_adjacency(members, indptr, indices, adj, start=0):
    """adj[a, b] = True when members[a] and members[b] are graph neighbours (a, b >= start).

    Rows and columns below ``start`` are left to the caller (a new point's own
    edges, :func:`_seeded_adjacency`); ``members[:start]`` are not looked up.
    """
    m = members.size
    order = np.argsort(members[start:]) + start
    sorted_members = members[order]
    n_sorted = sorted_members.size
    for a in range(start, m):
        for b in range(start, m):
            adj[a, b] = False
        for t in range(indptr[members[a]], indptr[members[a] + 1]):
            v = indices[t]
            j = np.searchsorted(sorted_members, v)
            if j < n_sorted and sorted_members[j] == v:
                adj[a, order[j]] = True


@njit(cache=True)
def _seeded_adjacency(neighbors, seeds, indptr, indices, adj):
    """Adjacency of {x} ∪ neighbors (x first): x is joined to its ``seeds`` (-1 = none), the rest by the graph."""
    m = neighbors.size + 1
    members = np.empty(m, np.int64)
    members[0] = -1
    members[1:] = neighbors
    _local_adjacency(members, indptr, indices, adj, 1)
    join_to_seeds(neighbors, seeds, adj)


@njit(cache=True, inline="always")
def join_to_seeds(neighbors, seeds, adj):
    """Row and column 0 of the adjacency of {x} ∪ neighbors: x joined to the neighbours that are its ``seeds``."""
    adj[0, 0] = False
    for a in range(1, neighbors.size + 1):
        joined = False
        for s in range(seeds.size):
            if seeds[s] == neighbors[a - 1]:
                joined = True
        adj[0, a] = joined
        adj[a, 0] = joined


@njit(cache=True)
def _floyd_warshall(gram, adj, dist, pred):
    """All-pairs shortest paths on the induced subgraph, edge length from gram."""
    m = gram.shape[0]
    for a in range(m):
        for b in range(m):
            if a == b:
                dist[a, b] = 0.0
                pred[a, b] = a
            elif adj[a, b]:
                dist[a, b] = np.sqrt(max(gram[a, a] + gram[b, b] - 2.0 * gram[a, b], 0.0))
                pred[a, b] = a
            else:
                dist[a, b] = np.inf
                pred[a, b] = -1
    for c in range(m):
        for a in range(m):
            dac = dist[a, c]
            if dac == np.inf:
                continue
            for b in range(m):
                nd = dac + dist[c, b]
                if nd < dist[a, b]:
                    dist[a, b] = nd
                    pred[a, b] = pred[c, b]


@njit(cache=True)
def _quadratic_design(T):
    """Design matrix [1, t_c, t_c t_e (c <= e)] (m x (1 + d + d(d+1)/2)) of a quadratic in the coordinates T."""
    m, d = T.shape
    A = np.empty((m, 1 + d + d * (d + 1) // 2))
    _quadratic_design_into(T, A)
    return A


@njit(cache=True)
def _quadratic_design_into(T, A):
    """:func:`_quadratic_design` into A."""
    m, d = T.shape
    for a in range(m):
        A[a, 0] = 1.0
        col = 1
        for c in range(d):
            A[a, col] = T[a, c]
            col += 1
        for c in range(d):
            for e in range(c, d):
                A[a, col] = T[a, c] * T[a, e]
                col += 1


@njit(cache=True)
def _curvature_gram(T, N, C):
    """Gram matrix C (q x q, q = d(d+1)/2) of the second-order coefficients of the normal offsets.

    The normal offsets n_a (whose Gram block is N) are fitted by least squares
    with a quadratic height field over the tangent coordinates T,
    n(t) = k_0 + sum_c k_c t_c + sum_{c <= e} k_ce t_c t_e; C holds the inner
    products <k_ce, k_c'e'> of the second-order coefficient vectors, which is all
    the curvature correction of a segment needs (:func:`_arc_factor`).  Zero
    when the neighborhood has too few members for the fit.
    """
    m, d = T.shape
    _curvature_gram_into(T, N, C, np.empty(curvature_scratch(m, d)))


@njit(cache=True)
def curvature_scratch(m, d):
    """Numbers of scratch :func:`_curvature_gram_into` needs for m points in d dimensions."""
    p = 1 + d + d * (d + 1) // 2
    return 2 * m * p + 5 * p * p


@njit(cache=True)
def _curvature_gram_into(T, N, C, work):
    """:func:`_curvature_gram` in caller-provided scratch ``work`` (:func:`curvature_scratch` numbers)."""
    m, d = T.shape
    q = d * (d + 1) // 2
    n_cols = 1 + d + q
    C[:, :] = 0.0
    if m < n_cols + 3:
        return
    mp, pp = m * n_cols, n_cols * n_cols
    A = work[:mp].reshape((m, n_cols))
    NA = work[mp : 2 * mp].reshape((m, n_cols))
    G = work[2 * mp : 2 * mp + pp].reshape((n_cols, n_cols))
    B = work[2 * mp + pp : 2 * mp + 2 * pp].reshape((n_cols, n_cols))
    L = work[2 * mp + 2 * pp : 2 * mp + 3 * pp].reshape((n_cols, n_cols))
    X1 = work[2 * mp + 3 * pp : 2 * mp + 4 * pp].reshape((n_cols, n_cols))
    X2 = work[2 * mp + 4 * pp : 2 * mp + 5 * pp].reshape((n_cols, n_cols))
    _quadratic_design_into(T, A)
    # C = [(A^T A)^{-1} A^T N A (A^T A)^{-1}] restricted to the second-order rows and columns, through a
    # small Cholesky factor of A^T A (no per-neighborhood SVD: this runs once per neighborhood)
    L[:, :] = 0.0
    cross_into(N.T, A, NA, m, m, n_cols)  # N A
    gram_into(A, G, m, n_cols)
    cross_into(A, NA, B, m, n_cols, n_cols)
    for a in range(n_cols):
        for b in range(a + 1):
            acc = G[a, b]
            for c in range(b):
                acc -= L[a, c] * L[b, c]
            if a == b:
                if acc <= 1e-12 * max(G[a, a], 1e-300):
                    return  # degenerate design (e.g. collinear tangent coordinates): no correction
                L[a, a] = np.sqrt(acc)
            else:
                L[a, b] = acc / L[b, b]
    # X = G^{-1} B G^{-1}: solve L L^T X1 = B, then L L^T X^T = X1^T
    for a in range(n_cols):
        for b in range(n_cols):
            X1[a, b] = B[a, b]
    cholesky_solve_into(L, X1)
    off = 1 + d
    for a in range(n_cols):
        for b in range(off, n_cols):
            X2[a, b] = X1[b, a]
    cholesky_solve_into(L, X2, off)  # only the second-order columns are read
    for a in range(q):
        for b in range(q):
            C[a, b] = 0.5 * (X2[off + a, off + b] + X2[off + b, off + a])


@njit(cache=True, inline="always")
def cross_into(A, B, C, n, p, q):
    """C[:p, :q] = A[:n, :p]^T B[:n, :q], each sum over the n rows in a scalar from 0 in order (no BLAS: the
    same bits in every kernel that calls it; a product A B is ``cross_into(A.T, B, ...)``)."""
    for c in range(p):
        for e in range(q):
            acc = 0.0
            for a in range(n):
                acc += A[a, c] * B[a, e]
            C[c, e] = acc


@njit(cache=True, inline="always")
def gram_into(A, C, n, p):
    """C[:p, :p] = A[:n, :p]^T A[:n, :p] as :func:`cross_into` (the same bits), its upper half mirrored."""
    for c in range(p):
        for e in range(c, p):
            acc = 0.0
            for a in range(n):
                acc += A[a, c] * A[a, e]
            C[c, e] = acc
            C[e, c] = acc


@njit(cache=True)
def cholesky_solve_into(L, X, first=0):
    """X <- the solution X' of L L^T X' = X for a lower-triangular L (p x p) and X (p x r), in place
    (columns from ``first`` on; the others are left as they are)."""
    p, r = X.shape
    for col in range(first, r):
        for a in range(p):
            acc = X[a, col]
            for c in range(a):
                acc -= L[a, c] * X[c, col]
            X[a, col] = acc / L[a, a]
        for a in range(p - 1, -1, -1):
            acc = X[a, col]
            for c in range(a + 1, p):
                acc -= L[c, a] * X[c, col]
            X[a, col] = acc / L[a, a]


@njit(cache=True, inline="always")
def _arc_factor(direction, length, curv, phi):
    """Arc length / chord of a short surface curve: 1 + kappa^2 l^2 / 24 (kappa from :func:`_curvature_gram`).

    The normal curvature vector along the unit tangent direction v is
    II(v, v) = 2 sum_{c <= e} k_ce v_c v_e, so kappa^2 = 4 phi^T C phi with
    phi_ce = v_c v_e.  A chord of length l of a curve of curvature kappa is
    shorter than its arc by kappa^2 l^3 / 24.
    """
    d = direction.size
    norm2 = 0.0
    for c in range(d):
        norm2 += direction[c] * direction[c]
    if norm2 <= 0.0:
        return 1.0
    q = phi.size  # d (d + 1) / 2, a buffer
    col = 0
    for c in range(d):
        for e in range(c, d):
            phi[col] = direction[c] * direction[e] / norm2
            col += 1
    kappa2 = 0.0
    for a in range(q):
        for b in range(q):
            kappa2 += phi[a] * curv[a, b] * phi[b]
    return 1.0 + 4.0 * max(kappa2, 0.0) * length * length / 24.0


@njit(cache=True, inline="always")
def sort_by_key(keys, values, n):
    """The first n ``keys`` ascending and ``values`` along, in place: a stable insertion sort (no allocation)."""
    for r in range(1, n):
        key = keys[r]
        v = values[r]
        j = r - 1
        while j >= 0 and keys[j] > key:
            keys[j + 1] = keys[j]
            values[j + 1] = values[j]
            j -= 1
        keys[j + 1] = key
        values[j + 1] = v


@njit(cache=True)
def _corrected_length(p, q, gram, normal_gram, tangent, pred, path, proj, curv, direction, phi):
    """Geodesic-curvature-corrected length of the shortest path p -> q (§2.3).

    With u the unit tangent direction of q - p, the path vertices are taken in
    order of their projection s_r = (T_r - T_p).u, those projecting outside
    (0, s_q) are dropped, and consecutive ones (a, b) add
    sqrt(|x_b - x_a|^2 - |T_b - T_a|^2 + ((T_b - T_a).u)^2): the length of the
    segment once its tangential part orthogonal to u is removed.  This equals
    the paper's construction when the path is monotone along u and is exact on
    flat data whatever the path (the paper's polyline doubles back otherwise).

    Each segment is a chord of the surface; it is lengthened to the arc by
    :func:`_arc_factor` with the neighborhood's curvature (``curv``, see
    :func:`_curvature_gram`).  Measured on the clean Swiss roll (n = 2000):
    without it the local unfoldings were shorter than the truth by 4e-4 on
    average (9e-4 where the roll is tight), which kept rigid_error at twice
    affine_error.
    """
    d = tangent.shape[1]
    # direction p -> q in the tangent plane
    norm2 = 0.0
    for c in range(d):
        diff = tangent[q, c] - tangent[p, c]
        norm2 += diff * diff
    chord2 = max(gram[p, p] + gram[q, q] - 2.0 * gram[p, q], 0.0)
    if norm2 <= 1e-24 * max(chord2, 1e-300):
        return np.sqrt(chord2)
    inv = 1.0 / np.sqrt(norm2)
    # walk the path back from q
    n_path = 0
    v = q
    while v != p:
        path[n_path] = v
        n_path += 1
        v = pred[p, v]
    path[n_path] = p
    n_path += 1
    s_q = np.sqrt(norm2)
    n_keep = 0
    for r in range(n_path):
        v = path[r]
        s = 0.0
        for c in range(d):
            s += (tangent[v, c] - tangent[p, c]) * (tangent[q, c] - tangent[p, c])
        s *= inv
        if v == p:
            s = 0.0
        elif v == q:
            s = s_q
        elif s <= 0.0 or s >= s_q:
            continue
        path[n_keep] = v
        proj[n_keep] = s
        n_keep += 1
    sort_by_key(proj, path, n_keep)  # by projection (paths are a handful of vertices)
    total = 0.0
    for r in range(n_keep - 1):
        a = path[r]
        b = path[r + 1]
        along = 0.0
        for c in range(d):
            along += (tangent[b, c] - tangent[a, c]) * (tangent[q, c] - tangent[p, c])
        along *= inv
        normal2 = normal_gram[a, a] + normal_gram[b, b] - 2.0 * normal_gram[a, b]
        segment = np.sqrt(max(normal2 + along * along, 0.0))
        for c in range(d):
            direction[c] = tangent[b, c] - tangent[a, c]
        total += segment * _arc_factor(direction, segment, curv, phi)
    return total


@njit(cache=True)
def _tangent(gram, d, T):
    """PCA coordinates T (m x d) of a centred neighborhood from its Gram block.

    A pivoted Cholesky factor G = L L^T stops at the numerical rank r (at most
    D: 3 for a surface in R^3), and the top d eigenvectors of the r x r matrix
    L^T L give T = L V_d.  Same result as an eigendecomposition of the m x m
    Gram block, at a fraction of the cost when r << m (measured: 33 us for a
    21 x 21 eigh in numba, the largest single cost of a neighborhood).
    """
    m = gram.shape[0]
    L = np.zeros((m, m))
    r = pivoted_cholesky(gram, m, L, np.empty(m))
    if r == 0:
        T[:, :] = 0.0
        return
    F = np.ascontiguousarray(L[:, :r])
    w, V = np.linalg.eigh(F.T @ F)
    tangent_from_factor(L, r, V, T)


@njit(cache=True, inline="always")
def pivoted_cholesky(gram, max_rank, L, diag):
    """Columns 0..r-1 of L (m, >= r) with L L^T = gram to the numerical rank r (at most ``max_rank``), pivoting
    on the largest remaining diagonal (kept in ``diag``, (m,)); returns r."""
    m = gram.shape[0]
    total = 0.0
    for a in range(m):
        diag[a] = gram[a, a]
        total += max(gram[a, a], 0.0)
    r = 0
    while r < m and r < max_rank:
        j = 0
        for a in range(1, m):
            if diag[a] > diag[j]:
                j = a
        if diag[j] <= 1e-14 * total or diag[j] <= 0.0:
            break
        inv = 1.0 / np.sqrt(diag[j])
        for a in range(m):
            acc = gram[a, j]
            for c in range(r):
                acc -= L[a, c] * L[j, c]
            L[a, r] = acc * inv
        for a in range(m):
            diag[a] -= L[a, r] * L[a, r]
        diag[j] = 0.0
        r += 1
    return r


@njit(cache=True, inline="always")
def tangent_from_factor(L, r, V, T):
    """T (m x d) = L[:, :r] times the top d eigenvectors (columns of V (r x r), ascending eigenvalues) of
    L[:, :r]^T L[:, :r]; the columns past r are zero."""
    m, d = T.shape
    for a in range(m):
        for c in range(d):
            T[a, c] = 0.0
    for c in range(min(d, r)):
        for a in range(m):
            acc = 0.0
            for e in range(r):
                acc += L[a, e] * V[e, r - 1 - c]
            T[a, c] = acc


@njit(cache=True)
def _normal_part(gram, T, smooth, N):
    """Gram block N of the normal offsets from the tangent plane (G - T T^T), optionally smoothed.

    With ``smooth`` the offsets are replaced by their least-squares fit by a
    quadratic function of T (a height field with constant second fundamental
    form over the neighborhood, paper §3.2 "local smoothing"): N <- H N H with
    H the hat matrix of the design [1, t_a, t_a t_b].  This keeps the
    curvature the correction needs and drops normal noise.  It needs more
    members than design columns; otherwise the raw part is kept.
    """
    m, d = T.shape
    for a in range(m):
        for b in range(m):
            acc = gram[a, b]
            for c in range(d):
                acc -= T[a, c] * T[b, c]
            N[a, b] = acc
    n_cols = 1 + d + d * (d + 1) // 2
    if not smooth or m < n_cols + 3:
        return
    A = _quadratic_design(T)
    W, sv, _ = np.linalg.svd(A, full_matrices=False)
    for c in range(n_cols):
        if sv[c] <= 1e-10 * sv[0]:
            W[:, c] = 0.0
    H = W @ W.T
    N[:, :] = H @ N @ H


@njit(cache=True)
def _neighborhood_sqdist(gram, adj, d, correction, smooth, sqdist, T):
    """Squared local geodesic distances of one neighborhood (all pairs); returns the pairs without a path.

    ``adj`` (m x m bool) says which members are joined by graph edges; T (m x d)
    receives the PCA tangent coordinates.
    """
    m = gram.shape[0]
    q = d * (d + 1) // 2
    _tangent(gram, d, T)
    return sqdist_from_tangent(
        gram,
        adj,
        T,
        correction,
        smooth,
        sqdist,
        np.empty((m, m)),
        np.empty((m, m)),
        np.empty((m, m), np.int64),
        np.empty(m, np.int64),
        np.empty(m),
        np.zeros((q, q)),
        np.empty(d),
        np.empty(q),
        np.empty(curvature_scratch(m, d)),
    )


@njit(cache=True)
def sqdist_from_tangent(
    gram, adj, T, correction, smooth, sqdist, N, dist, pred, path, proj, curv, direction, phi, work
):
    """:func:`_neighborhood_sqdist` from the tangent coordinates T (m x d), in caller-provided scratch:
    N, dist (m, m), pred (m, m) int64, path (m,) int64, proj (m,), curv (q, q), direction (d,), phi (q,),
    q = d (d + 1) / 2, and ``work`` (:func:`curvature_scratch` numbers)."""
    m, d = T.shape
    if correction:
        _normal_part(gram, T, smooth, N)
        _curvature_gram_into(T, N, curv, work)
    _floyd_warshall(gram, adj, dist, pred)
    n_disc = 0
    for p in range(m):
        sqdist[p, p] = 0.0
        for q in range(p + 1, m):
            if dist[p, q] == np.inf:
                n_disc += 1
                length2 = max(gram[p, p] + gram[q, q] - 2.0 * gram[p, q], 0.0)
            elif correction and pred[p, q] == p and not smooth:
                # a single graph edge: its chord, lengthened to the arc
                for c in range(d):
                    direction[c] = T[q, c] - T[p, c]
                length = dist[p, q] * _arc_factor(direction, dist[p, q], curv, phi)
                length2 = length * length
            elif correction:
                length = _corrected_length(p, q, gram, N, T, pred, path, proj, curv, direction, phi)
                length2 = length * length
            else:
                length2 = dist[p, q] * dist[p, q]
            sqdist[p, q] = length2
            sqdist[q, p] = length2
    return n_disc


@kernel(parallel=True)
def local_squared_distances(members, gram, indptr, indices, d, correction, smooth):
    """Squared geodesic distances between all pairs of every neighborhood (paper §2.3).

    Parameters
    ----------
    members : (c, m) int64
        Global indices of each neighborhood P_i (m = K + 1), centre first.
    gram : (c, m, m) float64
        Gram blocks of the centred neighborhoods.
    indptr, indices : arrays
        The proximity graph (CSR).
    d : int
        Dimension of the tangent planes.
    correction : bool
        Apply the geodesic curvature correction; otherwise return the squared
        shortest-path lengths inside the induced subgraph (local Isomap).
    smooth : bool
        Smooth the normal offsets used by the correction (:func:`_normal_part`).

    Returns
    -------
    sqdist : (c, m, m) float64
    n_disconnected : (c,) int64
        Pairs with no path inside P_i (their distance falls back to the chord).
    """
    c, m = members.shape
    sqdist = np.empty((c, m, m))
    n_disc = np.zeros(c, np.int64)
    for i in prange(c):
        T = np.empty((m, d))
        adj = np.empty((m, m), np.bool_)
        _local_adjacency(members[i], indptr, indices, adj)
        n_disc[i] = _neighborhood_sqdist(gram[i], adj, d, correction, smooth, sqdist[i], T)
    return sqdist, n_disc


@njit(cache=True)
def orthonormalize(Z):
    """Modified Gram-Schmidt on the columns of Z (m x d), in place; False if they are dependent."""
    m, d = Z.shape
    for c in range(d):
        for e in range(c):
            dot = 0.0
            for a in range(m):
                dot += Z[a, c] * Z[a, e]
            for a in range(m):
                Z[a, c] -= dot * Z[a, e]
        norm = 0.0
        for a in range(m):
            norm += Z[a, c] * Z[a, c]
        if norm <= 1e-300:
            return False
        inv = 1.0 / np.sqrt(norm)
        for a in range(m):
            Z[a, c] *= inv
    return True


@njit(cache=True, inline="always")
def frobenius_norm(B):
    """||B||_F of a square B, the squares added row by row in a scalar."""
    m = B.shape[0]
    acc = 0.0
    for a in range(m):
        for b in range(m):
            acc += B[a, b] * B[a, b]
    return np.sqrt(acc)


@njit(cache=True, inline="always")
def ritz_step(Q, Z, theta, S, d, tol, vals, vecs):
    """The stopping rule of a subspace iteration sweep: Z = B Q (m x d), the Ritz values ``theta`` ascending and
    vectors S (d x d) of Q^T Z.  When every top pair has ||B v - theta v|| <= tol sqrt(m) it writes them,
    largest first, into ``vals`` (d,) and ``vecs`` (m, d) and returns 1, or -1 if a Ritz value is negative;
    else 0 (sweep again)."""
    m = Q.shape[0]
    worst = 0.0  # residual of the Ritz pairs (ascending theta -> take them from the top)
    for c in range(d):
        col = d - 1 - c
        for a in range(m):
            v = 0.0
            bv = 0.0
            for e in range(d):
                v += Q[a, e] * S[e, col]
                bv += Z[a, e] * S[e, col]
            worst = max(worst, abs(bv - theta[col] * v))
    if not worst <= tol * np.sqrt(m):  # (a NaN residual sweeps again)
        return 0
    if theta[0] < 0.0:
        return -1
    for c in range(d):
        col = d - 1 - c
        vals[c] = theta[col]
        for a in range(m):
            acc = 0.0
            for e in range(d):
                acc += Q[a, e] * S[e, col]
            vecs[a, c] = acc
    return 1


@njit(cache=True)
def _top_eigenpairs(B, d, start, vals, vecs, maxiter=60, tol=1e-13):
    """Top d eigenpairs of the symmetric B by subspace iteration from ``start`` (m x d).

    Each sweep multiplies by B, orthonormalizes and does a Rayleigh-Ritz step;
    it stops when ||B v - theta v|| <= tol ||B||_F for every pair.  Returns False
    (the caller then uses a full eigensolve) when it does not converge, when a
    Ritz value is negative (a negative eigenvalue of larger magnitude than the
    wanted ones) or the start is degenerate.
    """
    normB = frobenius_norm(B)
    if normB == 0.0:
        return False
    Qm = start.copy()
    if not orthonormalize(Qm):
        return False
    for _ in range(maxiter):
        Z = B @ Qm
        H = Qm.T @ Z
        theta, S = np.linalg.eigh(0.5 * (H + H.T))
        state = ritz_step(Qm, Z, theta, S, d, tol * normB, vals, vecs)
        if state != 0:
            return state > 0
        Qm = Z
        if not orthonormalize(Qm):
            return False
    return False


@njit(cache=True)
def _local_mds(sqdist, d, Y, start):
    """Classical MDS of one neighborhood into Y (m x d); returns the relative rank-d residual.

    residual = sqrt(sum_{j>d} l_j^2 / sum_j l_j^2) over the eigenvalues l of
    the double-centred Gram matrix (paper Fig. 9, left); sum_j l_j^2 is
    ||B||_F^2, so only the top d eigenpairs are needed.  They come from a
    subspace iteration started at the PCA coordinates ``start`` (m x d), close
    to the answer, with a full eigensolve as the fallback.
    """
    m = sqdist.shape[0]
    B = np.empty((m, m))
    energy = double_centre(sqdist, B, np.empty(m))
    vals = np.empty(d)
    vecs = np.empty((m, d))
    found = _top_eigenpairs(B, d, start, vals, vecs)
    return mds_coordinates(B, found, vals, vecs, Y, energy)


@njit(cache=True, inline="always")
def double_centre(sqdist, B, row):
    """B (m x m) = -J sqdist J / 2 (J the centring matrix), through the row means (into ``row``, (m,));
    returns ||B||_F^2."""
    m = sqdist.shape[0]
    total = 0.0
    for a in range(m):
        acc = 0.0
        for b in range(m):
            B[a, b] = -0.5 * sqdist[a, b]
            acc += B[a, b]
        row[a] = acc / m
        total += row[a]
    total /= m
    energy = 0.0
    for a in range(m):
        for b in range(m):
            B[a, b] = B[a, b] - row[a] - row[b] + total
            energy += B[a, b] * B[a, b]
    return energy


@njit(cache=True, inline="always")
def mds_coordinates(B, found, vals, vecs, Y, energy):
    """Y (m x d) from the top d eigenpairs of B (``vals``, ``vecs``; a full eigensolve when not ``found``), and
    the relative rank-d residual given ``energy`` = ||B||_F^2 (:func:`_local_mds`)."""
    m, d = Y.shape
    if not found:
        w, V = np.linalg.eigh(B)
        for c in range(d):
            vals[c] = w[m - 1 - c]
            for a in range(m):
                vecs[a, c] = V[a, m - 1 - c]
    kept = 0.0
    for c in range(d):
        lam = max(vals[c], 0.0)
        kept += lam * lam
        scale = np.sqrt(lam)
        for a in range(m):
            Y[a, c] = vecs[a, c] * scale
    return np.sqrt(max(energy - kept, 0.0) / max(energy, 1e-300))


@njit(cache=True)
def _edge_basis(Y, tol, U, max_rank):
    """Orthonormal basis U (K x d) of the row space of E = [y_j - y_0] (paper §2.4); returns its rank.

    With E^T = V S W^T, U = E^T W S^-1; directions whose singular value is
    below tol * the largest, all but the ``max_rank`` largest, and all beyond
    the K rows of E are left at zero (a neighborhood of rank < d then
    constrains fewer directions instead of inventing one; the eigenvalues of
    E^T E past the rank of E are rounding, which the cap K keeps out when E
    has fewer rows than columns).
    """
    m, d = Y.shape
    K = m - 1
    E = np.empty((K, d))
    for j in range(K):
        for c in range(d):
            E[j, c] = Y[j + 1, c] - Y[0, c]
    w, W = np.linalg.eigh(E.T @ E)
    top = max(w[d - 1], 1e-300)
    rank = 0
    for c in range(d):
        col = d - 1 - c
        for j in range(K):
            U[j, c] = 0.0
        if c >= max_rank or c >= K or w[col] <= tol * tol * top:
            continue
        rank += 1
        inv = 1.0 / np.sqrt(w[col])
        for j in range(K):
            acc = 0.0
            for e in range(d):
                acc += E[j, e] * W[e, col]
            U[j, c] = acc * inv
    return rank


@kernel(parallel=True)
def local_geometry_kernel(members, gram, indptr, indices, d, correction, smooth, tol):
    """Local MDS coordinates and affine-kernel bases of a chunk of neighborhoods.

    Per neighborhood: tangent plane, corrected local distances, MDS, edge
    basis, all in one pass (parallel over neighborhoods).

    Returns
    -------
    Y : (c, m, d), basis : (c, m-1, d), rank : (c,), mds_residual : (c,), n_disconnected : (c,)
    """
    c, m = members.shape
    Y = np.empty((c, m, d))
    basis = np.empty((c, m - 1, d))
    rank = np.empty(c, np.int64)
    residual = np.empty(c)
    n_disc = np.empty(c, np.int64)
    for i in prange(c):
        S = np.empty((m, m))
        T = np.empty((m, d))
        adj = np.empty((m, m), np.bool_)
        _local_adjacency(members[i], indptr, indices, adj)
        n_disc[i] = _neighborhood_sqdist(gram[i], adj, d, correction, smooth, S, T)
        residual[i] = _local_mds(S, d, Y[i], T)
        rank[i] = _edge_basis(Y[i], tol, basis[i], d)
    return Y, basis, rank, residual, n_disc


@njit(cache=True)
def _affine_weights(Y, weights, rcond=1e-10):
    """Minimum-norm affine weights w (sum w = 1, sum_j w_j y_j = y_0) of the centre y_0 = Y[0] over Y[1:].

    With A the centred Y[1:] (K x d) and a0 the centred y_0, w = 1/K +
    A (A^T A)^+ a0, the pseudo-inverse dropping eigenvalues of A^T A below
    rcond^2 times the largest (singular values below rcond times the largest,
    as numpy.linalg.pinv).
    """
    m, d = Y.shape
    centre = np.empty(d)
    A = np.empty((m - 1, d))
    centre_neighbours(Y, centre, A)
    lam, V = np.linalg.eigh(A.T @ A)
    weights_from_eigh(Y, centre, A, lam, V, rcond, np.empty(d), weights)


@njit(cache=True, inline="always")
def centre_neighbours(Y, centre, A):
    """The mean ``centre`` (d,) of the neighbours Y[1:] and A (K x d) = Y[1:] - centre (:func:`_affine_weights`)."""
    m, d = Y.shape
    K = m - 1
    for c in range(d):
        acc = 0.0
        for j in range(1, m):
            acc += Y[j, c]
        centre[c] = acc / K
    for j in range(K):
        for c in range(d):
            A[j, c] = Y[j + 1, c] - centre[c]


@njit(cache=True, inline="always")
def weights_from_eigh(Y, centre, A, lam, V, rcond, coef, weights):
    """``weights`` (K,) = 1/K + A (A^T A)^+ (Y[0] - centre) from the eigenpairs ``lam`` (ascending), V of
    A^T A (:func:`_affine_weights`), with ``coef`` (d,) scratch."""
    K, d = A.shape
    top = max(lam[d - 1], 0.0)
    for c in range(d):
        coef[c] = 0.0  # (A^T A)^+ a0
    for e in range(d):
        if lam[e] <= rcond * rcond * top or lam[e] <= 0.0:
            continue
        proj = 0.0
        for c in range(d):
            proj += V[c, e] * (Y[0, c] - centre[c])
        for c in range(d):
            coef[c] += V[c, e] * proj / lam[e]
    for j in range(K):
        acc = 1.0 / K
        for c in range(d):
            acc += A[j, c] * coef[c]
        weights[j] = acc


@kernel(parallel=True)
def placement_kernel(gram, neighbors, seeds, indptr, indices, Z, d, correction, smooth):
    """Out-of-sample placement of a chunk of new points (:mod:`sakecli.core.transform`), one pass each.

    Point i's neighbourhood is {x_i} ∪ neighbors[i] (x_i first), x_i joined to
    the graph by its ``seeds[i]``; it is unfolded exactly as a training
    neighbourhood (tangent plane, corrected local distances, MDS) and x_i is
    placed by its affine weights over the neighbours' local coordinates applied
    to their fitted coordinates Z.

    Parameters
    ----------
    gram : (c, K+1, K+1) centred Gram blocks of the neighbourhoods (new point first)
    neighbors : (c, K) int64 training indices
    seeds : (c, s) int64 training indices joined to each new point (-1 = none)
    indptr, indices : the training graph (CSR)
    Z : (m, d') fitted coordinates of the training points
    d : int, dimension of the local unfolding

    Returns
    -------
    Znew : (c, d'), weights : (c, K), mds_residual : (c,), n_disconnected : (c,)
    """
    c, K = neighbors.shape
    m = K + 1
    out_dim = Z.shape[1]
    Znew = np.empty((c, out_dim))
    weights = np.empty((c, K))
    residual = np.empty(c)
    n_disc = np.empty(c, np.int64)
    for i in prange(c):
        S = np.empty((m, m))
        T = np.empty((m, d))
        Y = np.empty((m, d))
        adj = np.empty((m, m), np.bool_)
        _seeded_adjacency(neighbors[i], seeds[i], indptr, indices, adj)
        n_disc[i] = _neighborhood_sqdist(gram[i], adj, d, correction, smooth, S, T)
        residual[i] = _local_mds(S, d, Y, T)
        _affine_weights(Y, weights[i])
        apply_weights(weights[i], neighbors[i], Z, Znew[i])
    return Znew, weights, residual, n_disc


@njit(cache=True, inline="always")
def apply_weights(weights, neighbors, Z, out):
    """out (d',) = sum_j weights[j] Z[neighbors[j]], each coordinate summed in order from 0."""
    for e in range(Z.shape[1]):
        acc = 0.0
        for j in range(neighbors.size):
            acc += weights[j] * Z[neighbors[j], e]
        out[e] = acc


@kernel(parallel=True)
def ragged_edge_bases(P, nb_ptr, nb_idx, max_rank, tol, basis, basis_ptr, rank):
    """:func:`_edge_basis` of ragged neighborhoods of points P (n, D), written into ``basis`` and ``rank``.

    Neighborhood i is ``nb_idx[nb_ptr[i]:nb_ptr[i + 1]]`` (centre first); its
    basis (size - 1, D) goes to rows ``basis_ptr[i]:`` of ``basis``, and at
    most ``max_rank[i]`` directions are kept.  A neighborhood of one point
    has rank 0 and no rows.
    """
    c = nb_ptr.size - 1
    D = P.shape[1]
    for i in prange(c):
        lo, m = nb_ptr[i], nb_ptr[i + 1] - nb_ptr[i]
        rank[i] = 0
        if m < 2:
            continue
        Y = np.empty((m, D))
        for a in range(m):
            for e in range(D):
                Y[a, e] = P[nb_idx[lo + a], e]
        U = np.empty((m - 1, D))
        rank[i] = _edge_basis(Y, tol, U, max_rank[i])
        for j in range(m - 1):
            for e in range(D):
                basis[basis_ptr[i] + j, e] = U[j, e]
