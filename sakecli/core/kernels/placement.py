"""Compiled (numba) placement of new points, one pass per point: exact kNN seeds, seeded geodesic search,
local unfolding and affine weights (:mod:`sakecli.core.transform`, steps 1-4).

:func:`place_kernel` does for a chunk what :func:`sakecli.core.transform.knn_seeds`,
:func:`sakecli.core.transform.new_point_neighborhoods`, :func:`sakecli.core.local.point_set_grams` and
:func:`sakecli.core.kernels.local.placement_kernel` do one after the other, with
the same steps, most of them the same compiled code (the search is
:func:`sakecli.core.kernels.dijkstra.seeded_search`, the local distances
:func:`sakecli.core.kernels.local.sqdist_from_tangent`; the pivoted Cholesky, the
Ritz stopping rule, the double centring, the affine weights and the other
pieces named in :mod:`sakecli.core.kernels.local`'s docstring come from there), but
in scratch held once per work block and with the small symmetric
eigenproblems (the tangent plane's r x r with r <= D, the Rayleigh-Ritz d x d
of the local MDS, the affine weights' d x d) solved by Jacobi rotations
(:func:`sym_eig`) and their products by loops instead of LAPACK and BLAS calls:
per point that was most of the time.  Results agree with the step-by-step
path to rounding (tests/core/test_placement_kernels.py).
"""

import numpy as np
from numba import njit, prange

from .dijkstra import search_capacity, seeded_search
from .local import (
    apply_weights,
    centre_neighbours,
    cross_into,
    curvature_scratch,
    double_centre,
    frobenius_norm,
    gram_into,
    join_to_seeds,
    mds_coordinates,
    orthonormalize,
    pivoted_cholesky,
    ritz_step,
    sort_by_key,
    sqdist_from_tangent,
    tangent_from_factor,
    weights_from_eigh,
)

#: Jacobi sweeps at most (a 3 x 3 converges in 3-4)
JACOBI_SWEEPS = 30


@njit(cache=True)
def sym_eig(A, n, w, V, S):
    """Eigenvalues (ascending) and eigenvectors of the symmetric leading n x n block of A, by cyclic Jacobi.

    Parameters
    ----------
    A : (>= n, >= n) symmetric, read only
    n : int
    w : (>= n,) receives the eigenvalues, ascending (as numpy.linalg.eigh)
    V : (>= n, >= n) receives the eigenvectors as columns
    S : (>= n, >= n) scratch
    """
    fro = 0.0
    for a in range(n):
        for b in range(n):
            S[a, b] = A[a, b]
            V[a, b] = 1.0 if a == b else 0.0
            fro += A[a, b] * A[a, b]
    for _ in range(JACOBI_SWEEPS):
        off = 0.0
        for a in range(n):
            for b in range(a + 1, n):
                off += S[a, b] * S[a, b]
        if off <= 1e-36 * fro:
            break
        for p in range(n - 1):
            for q in range(p + 1, n):
                apq = S[p, q]
                if apq == 0.0:
                    continue
                theta = (S[q, q] - S[p, p]) / (2.0 * apq)
                t = 1.0 / (abs(theta) + np.sqrt(theta * theta + 1.0))
                if theta < 0.0:
                    t = -t
                c = 1.0 / np.sqrt(t * t + 1.0)
                s = t * c
                for k in range(n):  # columns p, q
                    skp = S[k, p]
                    skq = S[k, q]
                    S[k, p] = c * skp - s * skq
                    S[k, q] = s * skp + c * skq
                for k in range(n):  # rows p, q
                    spk = S[p, k]
                    sqk = S[q, k]
                    S[p, k] = c * spk - s * sqk
                    S[q, k] = s * spk + c * sqk
                S[p, q] = 0.0
                S[q, p] = 0.0
                for k in range(n):
                    vkp = V[k, p]
                    vkq = V[k, q]
                    V[k, p] = c * vkp - s * vkq
                    V[k, q] = s * vkp + c * vkq
    for a in range(n):
        w[a] = S[a, a]
    for a in range(1, n):  # insertion sort, ascending, columns of V along
        j = a
        while j > 0 and w[j - 1] > w[j]:
            w[j - 1], w[j] = w[j], w[j - 1]
            for k in range(n):
                V[k, j - 1], V[k, j] = V[k, j], V[k, j - 1]
            j -= 1


@njit(cache=True)
def tangent_coordinates(gram, d, T, L, diag, H, w, V, S):
    """PCA coordinates T (m x d) of a centred neighborhood from its Gram block
    (:func:`sakecli.core.kernels.local._tangent`: pivoted Cholesky to the numerical rank r, then the top d
    eigenvectors of L^T L), in scratch L (m, m), diag (m,), H, V, S (>= D, >= D), w (>= D,); r is at most
    H's size."""
    m = gram.shape[0]
    r = pivoted_cholesky(gram, H.shape[0], L, diag)
    if r == 0:
        T[:, :] = 0.0
        return
    gram_into(L, H, m, r)
    sym_eig(H, r, w, V, S)
    tangent_from_factor(L, r, V, T)


@njit(cache=True)
def top_eigenpairs(B, d, start, vals, vecs, Q, Zb, H, w, V, S, maxiter=60, tol=1e-13):
    """Top d eigenpairs of the symmetric B (m x m) by subspace iteration from ``start`` (m x d)
    (:func:`sakecli.core.kernels.local._top_eigenpairs`, same sweeps and stopping rule), in scratch
    Q, Zb (m, d), H, V, S (d, d), w (d,).  Returns False where that returns False."""
    m = B.shape[0]
    normB = frobenius_norm(B)
    if normB == 0.0:
        return False
    for a in range(m):
        for c in range(d):
            Q[a, c] = start[a, c]
    if not orthonormalize(Q):
        return False
    for _ in range(maxiter):
        cross_into(B.T, Q, Zb, m, m, d)  # B Q
        cross_into(Q, Zb, H, m, d, d)
        for c in range(d):
            for e in range(c + 1, d):
                mean = 0.5 * (H[c, e] + H[e, c])
                H[c, e] = mean
                H[e, c] = mean
        sym_eig(H, d, w, V, S)
        state = ritz_step(Q, Zb, w, V, d, tol * normB, vals, vecs)
        if state != 0:
            return state > 0
        for a in range(m):
            for c in range(d):
                Q[a, c] = Zb[a, c]
        if not orthonormalize(Q):
            return False
    return False


@njit(cache=True)
def local_mds(sqdist, d, Y, start, B, vals, vecs, Q, Zb, H, w, V, S):
    """Classical MDS of one neighborhood into Y (m x d), returning the relative rank-d residual
    (:func:`sakecli.core.kernels.local._local_mds`), in scratch B (m, m), vals (d,), vecs (m, d) and that of
    :func:`top_eigenpairs`; the full eigensolve stays the fallback."""
    energy = double_centre(sqdist, B, Zb[:, 0])  # the row means in Zb's first column
    found = top_eigenpairs(B, d, start, vals, vecs, Q, Zb, H, w, V, S)
    return mds_coordinates(B, found, vals, vecs, Y, energy)


@njit(cache=True)
def affine_weights(Y, weights, A, H, w, V, S, centre, coef, rcond=1e-10):
    """Minimum-norm affine weights of the centre Y[0] over Y[1:] (:func:`sakecli.core.kernels.local._affine_weights`)
    into ``weights`` (K,), in scratch A (K, d), H, V, S (d, d), w, centre, coef (d,)."""
    m, d = Y.shape
    centre_neighbours(Y, centre, A)
    gram_into(A, H, m - 1, d)
    sym_eig(H, d, w, V, S)
    weights_from_eigh(Y, centre, A, w, V, rcond, coef, weights)


@njit(cache=True)
def exact_seeds(x, ind, points, seeds, dists):
    """The candidate training rows ``ind`` (k,) of x by exact distance, ascending, ties in the given order
    (:func:`sakecli.core.transform.knn_seeds`), into seeds (k,) int64 and dists (k,)."""
    k = ind.size
    D = x.size
    for j in range(k):
        acc = 0.0
        for e in range(D):
            diff = points[ind[j], e] - x[e]
            acc += diff * diff
        dists[j] = np.sqrt(acc)
        seeds[j] = ind[j]
    sort_by_key(dists, seeds, k)


@njit(cache=True)
def seeded_adjacency(s, neighbors, seeds, indptr, indices, adj, stamp, pos):
    """Adjacency (m x m, m = K + 1) of {x} ∪ neighbors, x first: x joined to its ``seeds``, the rest by the
    graph (:func:`sakecli.core.kernels.local._seeded_adjacency`), through the block's ``stamp``/``pos``
    (training nodes,) marks (stamp s: this point) instead of a sort; a repeated neighbour is found at
    its first place."""
    K = neighbors.size
    m = K + 1
    for a in range(m):
        for b in range(m):
            adj[a, b] = False
    for a in range(K):
        v = neighbors[a]
        if stamp[v] != s:
            stamp[v] = s
            pos[v] = a + 1
    for a in range(K):
        v = neighbors[a]
        for t in range(indptr[v], indptr[v + 1]):
            u = indices[t]
            if stamp[u] == s:
                adj[a + 1, pos[u]] = True
    join_to_seeds(neighbors, seeds, adj)


@njit(cache=True)
def neighborhood_gram(x, points, neighbors, P, gram):
    """Centred Gram block (m x m) of {x} ∪ points[neighbors] (:func:`sakecli.core.local.point_set_grams`),
    in scratch P (m, D)."""
    m = neighbors.size + 1
    D = x.size
    for e in range(D):
        P[0, e] = x[e]
        for a in range(1, m):
            P[a, e] = points[neighbors[a - 1], e]
        acc = 0.0
        for a in range(m):
            acc += P[a, e]
        mean = acc / m
        for a in range(m):
            P[a, e] -= mean
    gram_into(P.T, gram, D, m)  # P P^T


# compiled as the kernels of :mod:`sakecli.core.native`, called through call_interruptibly by
# sakecli.core.transform.place_chunk: a chunk of the default 65,536 rows takes about a second, which an
# interrupt must not wait for; the thread started per call (with its own OpenMP team) costs ~6 ms a chunk
@njit(parallel=True, nogil=True, cache=True)
def place_kernel(
    X_new, order, candidates, points, indptr, indices, lengths, Z, K, d, correction, smooth, marks, best, base
):
    """Placement of a chunk of new points from their kNN candidates among the training points.

    Per point: :func:`exact_seeds`, the bounded search of K training nodes
    (:func:`sakecli.core.kernels.dijkstra.seeded_search`; a point that reaches s < K has its last K - s
    neighbours repeat its nearest, as :func:`sakecli.core.transform.new_point_neighborhoods`), the
    Gram block, the adjacency, tangent plane, corrected local distances, local MDS, affine weights and
    z = sum_j w_j Z[neighbor_j].

    Parameters
    ----------
    X_new : (c, D) new points
    order : (c,) int64, the order the rows are taken in (:func:`sakecli.core.transform.spatial_order`)
    candidates : (c, k) int64, the k nearest training points of row order[i] (any order)
    points : (m, D) training points
    indptr, indices, lengths : the training graph (CSR; int64, int64, float64)
    Z : (m, d') fitted coordinates
    K, d : int, neighbourhood size and dimension of the local unfolding
    correction, smooth : bool, as :func:`sakecli.core.kernels.local.placement_kernel`
    marks : (b, 4, m) int64 and best : (b, m), the scratch of b work blocks, kept between calls: a mark is
        valid for point i where it equals base + i, so nothing is cleared (entries below base are old)
    base : int, the first point's stamp, above every stamp of earlier calls with this scratch

    Returns
    -------
    in the rows of X_new: seeds (c, k) int64, seed_dists (c, k), neighbors (c, K) int64, Znew (c, d'), weights (c, K),
    mds_residual (c,), n_disconnected (c,) int64, count (c,) int64 (training nodes reached, at most K;
    a point with count 0 has NaN coordinates)
    """
    c, D = X_new.shape
    k = candidates.shape[1]
    out_dim = Z.shape[1]
    m = K + 1
    q = d * (d + 1) // 2
    rmax = min(D, m)
    seeds = np.empty((c, k), np.int64)
    seed_dists = np.empty((c, k))
    neighbors = np.empty((c, K), np.int64)
    Znew = np.empty((c, out_dim))
    weights = np.empty((c, K))
    residual = np.empty(c)
    n_disc = np.zeros(c, np.int64)
    count = np.empty(c, np.int64)
    cap = search_capacity(indptr, K, k)
    n_blocks = marks.shape[0]
    block = (c + n_blocks - 1) // n_blocks
    for blk in prange(n_blocks):
        settled = marks[blk, 0]
        seen = marks[blk, 1]
        stamp = marks[blk, 2]
        pos = marks[blk, 3]  # where stamp is valid: the node's place in the neighbourhood
        keys = np.empty(cap)
        nodes = np.empty(cap, np.int64)
        found = np.empty(K)
        P = np.empty((m, D))
        gram = np.empty((m, m))
        adj = np.empty((m, m), np.bool_)
        T = np.empty((m, d))
        L = np.empty((m, m))
        diag = np.empty(m)
        Hr = np.empty((rmax, rmax))
        wr = np.empty(rmax)
        Vr = np.empty((rmax, rmax))
        Sr = np.empty((rmax, rmax))
        sq = np.empty((m, m))
        N = np.empty((m, m))
        dist = np.empty((m, m))
        pred = np.empty((m, m), np.int64)
        path = np.empty(m, np.int64)
        proj = np.empty(m)
        curv = np.zeros((q, q))
        direction = np.empty(d)
        phi = np.empty(q)
        work = np.empty(curvature_scratch(m, d))
        Y = np.empty((m, d))
        B = np.empty((m, m))
        vals = np.empty(d)
        vecs = np.empty((m, d))
        Q = np.empty((m, d))
        Zb = np.empty((m, d))
        H = np.empty((d, d))
        w = np.empty(d)
        V = np.empty((d, d))
        S = np.empty((d, d))
        A = np.empty((K, d))
        centre = np.empty(d)
        coef = np.empty(d)
        for i in range(blk * block, min(c, (blk + 1) * block)):
            r = order[i]  # the row of X_new, written in place
            exact_seeds(X_new[r], candidates[i], points, seeds[r], seed_dists[r])
            got = seeded_search(
                base + i,
                seeds[r],
                seed_dists[r],
                indptr,
                indices,
                lengths,
                K,
                settled,
                seen,
                best[blk],
                keys,
                nodes,
                neighbors[r],
                found,
            )
            count[r] = got
            if got < 1:
                for e in range(out_dim):
                    Znew[r, e] = np.nan
                neighbors[r, :] = -1
                weights[r, :] = np.nan
                residual[r] = np.nan
                continue
            for j in range(got, K):
                neighbors[r, j] = neighbors[r, 0]
            neighborhood_gram(X_new[r], points, neighbors[r], P, gram)
            seeded_adjacency(base + i, neighbors[r], seeds[r], indptr, indices, adj, stamp, pos)
            tangent_coordinates(gram, d, T, L, diag, Hr, wr, Vr, Sr)
            n_disc[r] = sqdist_from_tangent(
                gram, adj, T, correction, smooth, sq, N, dist, pred, path, proj, curv, direction, phi, work
            )
            residual[r] = local_mds(sq, d, Y, T, B, vals, vecs, Q, Zb, H, w, V, S)
            affine_weights(Y, weights[r], A, H, w, V, S, centre, coef)
            apply_weights(weights[r], neighbors[r], Z, Znew[r])
    return seeds, seed_dists, neighbors, Znew, weights, residual, n_disc, count
