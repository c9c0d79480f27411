"""Spectral as-rigid-as-possible deformation of meshes and point sets (paper §4).

The deformed positions are the lowest eigenvectors of a quadratic form Q
(Eq. 2) made of multi-Laplacians: one per point (its K nearest neighbours or
its mesh rings, built from the rest positions), one extra per handle (built
from the *target* positions of the other handles), and one per inside pole (a
few skeletal points tied to their medial-ball contacts).  The eigenvectors
[1, q2, q3, q4] are mapped onto the handle targets by a least-squares 3 x 4
affine fit.  An optional local/global refinement (beyond the paper) then
makes the result as rigid as ARAP, starting from the spectral solution.

Everything here is pure: arrays in, arrays out.  Coordinates are scaled so
that the bounding-box diagonal is 1 before anything is built, so tolerances
and reported errors are relative to the diagonal.
"""

import time

import numpy as np
import scipy.sparse as sp
from numba import njit
from scipy.spatial import Delaunay, cKDTree

from ..errors import DataError, SolverError
from .assemble import assemble_q
from .local import DEGENERATE_TOL
from .solve import SHIFT, factorize

#: default number of nearest neighbours of each point (paper §2.2: k = 4d, K in [k, 8k])
DEFAULT_K = 12
#: each handle's H_h uses all other handles up to this many handles ...
MAX_ALL_HANDLES = 64
#: ... then this many nearest handles plus this many far ones drawn from a spread pool of anchors
HANDLE_NEAR = 16
HANDLE_FAR = 8
HANDLE_ANCHORS = 16
#: fewest handle points: with 4 or fewer the 3 x 4 affine fit interpolates any eigenvectors exactly and
#: the multi-Laplacians H_h have (almost) trivial kernels (§4.3), so the result is not controlled
MIN_HANDLES = 5


# ---------------------------------------------------------------------------
# small helpers
# ---------------------------------------------------------------------------


def normalize(X):
    """Centre of the bounding box and its diagonal: X_n = (X - centre) / diag.

    Returns
    -------
    centre : (3,), diag : float
    """
    lo, hi = X.min(axis=0), X.max(axis=0)
    diag = float(np.linalg.norm(hi - lo))
    return (lo + hi) / 2.0, (diag if diag > 0 else 1.0)


def ragged(lists):
    """(nb_ptr, nb_idx) of a list of index arrays."""
    sizes = np.fromiter((len(a) for a in lists), np.int64, len(lists))
    nb_ptr = np.zeros(len(lists) + 1, np.int64)
    np.cumsum(sizes, out=nb_ptr[1:])
    nb_idx = np.concatenate([np.asarray(a, np.int64) for a in lists]) if lists else np.zeros(0, np.int64)
    return nb_ptr, nb_idx


def farthest_point_sample(P, m, start=0):
    """Indices of m points of P (c, 3) spread by farthest-point sampling from ``start``."""
    c = P.shape[0]
    if m >= c:
        return np.arange(c)
    chosen = np.empty(m, np.int64)
    chosen[0] = start
    dist = np.sum((P - P[start]) ** 2, axis=1)
    for t in range(1, m):
        chosen[t] = int(np.argmax(dist))
        dist = np.minimum(dist, np.sum((P - P[chosen[t]]) ** 2, axis=1))
    return chosen


def mesh_edges(faces):
    """Unique undirected edges (e, 2) of a triangle mesh, smaller index first."""
    E = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    E.sort(axis=1)
    return np.unique(E, axis=0)


def vertex_normals(X, faces):
    """Area-weighted outward vertex normals (n, 3), unit length (zero where isolated)."""
    a, b, c = X[faces[:, 0]], X[faces[:, 1]], X[faces[:, 2]]
    fn = np.cross(b - a, c - a)
    N = np.zeros_like(X)
    for k in range(3):
        np.add.at(N, faces[:, k], fn)
    norm = np.linalg.norm(N, axis=1, keepdims=True)
    return N / np.maximum(norm, 1e-300)


def point_normals(X, K=12):
    """Consistently oriented unit normals (n, 3) of a point set sampling a closed surface.

    PCA normals of the K nearest neighbours, oriented by propagation along a
    minimum spanning tree of the neighbour graph weighted by 1 - |n_i . n_j|
    (Hoppe et al. 1992), starting from the point of largest x whose normal is
    made to point to +x (outward on a closed surface).
    """
    from scipy.sparse.csgraph import breadth_first_order, minimum_spanning_tree

    n = X.shape[0]
    _, ind = cKDTree(X).query(X, k=min(K + 1, n), workers=-1)
    P = X[ind] - X[ind].mean(axis=1, keepdims=True)
    _, vecs = np.linalg.eigh(np.einsum("nki,nkj->nij", P, P))
    N = vecs[:, :, 0]
    rows = np.repeat(np.arange(n), ind.shape[1] - 1)
    cols = ind[:, 1:].ravel()
    w = 1.0 - np.abs(np.einsum("ek,ek->e", N[rows], N[cols])) + 1e-9
    G = sp.csr_matrix((w, (rows, cols)), shape=(n, n))
    T = minimum_spanning_tree(G + G.T)
    start = int(np.argmax(X[:, 0]))
    if N[start, 0] < 0:
        N[start] *= -1
    order, pred = breadth_first_order(T + T.T, start, directed=False)
    for v in order[1:]:
        if N[v] @ N[pred[v]] < 0:
            N[v] *= -1
    return N


def rotation_matrix(axis, angle_deg):
    """3 x 3 rotation by ``angle_deg`` degrees about ``axis`` (right-hand rule)."""
    axis = np.asarray(axis, float)
    axis = axis / np.linalg.norm(axis)
    t = np.deg2rad(angle_deg)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * K @ K


def rigid_motion(X, axis=(0, 0, 1), angle=0.0, center=(0, 0, 0), translate=(0, 0, 0)):
    """Rotate X (c, 3) by ``angle`` degrees about ``axis`` through ``center``, then translate."""
    R = rotation_matrix(axis, angle)
    c = np.asarray(center, float)
    return (X - c) @ R.T + c + np.asarray(translate, float)


# ---------------------------------------------------------------------------
# neighborhoods (§4.2)
# ---------------------------------------------------------------------------


def knn_neighborhoods(X, K):
    """The K nearest points of every point, centre first.

    Parameters
    ----------
    X : (n, 3)
    K : int

    Returns
    -------
    nb_ptr : (n+1,), nb_idx : (n (K+1),) int64
    """
    n = X.shape[0]
    _, ind = cKDTree(X).query(X, k=K + 1, workers=-1)
    ind = np.asarray(ind, np.int64)
    # a duplicate point may come back before the centre itself: put the centre first
    own = np.arange(n)
    bad = ind[:, 0] != own
    if np.any(bad):
        for i in np.flatnonzero(bad):
            row = [j for j in ind[i] if j != i][:K]
            ind[i] = [i] + row
    return np.arange(0, n * (K + 1) + 1, K + 1, dtype=np.int64), ind.ravel()


def ring_neighborhoods(n, faces, rings):
    """Vertices within ``rings`` mesh rings of each vertex, centre first.

    Returns
    -------
    nb_ptr : (n+1,), nb_idx : int64
    """
    E = mesh_edges(faces)
    A = sp.csr_matrix((np.ones(2 * len(E)), (np.r_[E[:, 0], E[:, 1]], np.r_[E[:, 1], E[:, 0]])), shape=(n, n))
    A = (A + sp.identity(n, format="csr")).astype(bool).astype(np.float64)
    R = A.copy()
    for _ in range(rings - 1):
        R = (R @ A).astype(bool).astype(np.float64)
    R = sp.csr_matrix(R)
    R.setdiag(0)
    R.eliminate_zeros()
    R.sort_indices()
    sizes = np.diff(R.indptr) + 1
    nb_ptr = np.zeros(n + 1, np.int64)
    np.cumsum(sizes, out=nb_ptr[1:])
    nb_idx = np.empty(nb_ptr[-1], np.int64)
    nb_idx[nb_ptr[:-1]] = np.arange(n)
    mask = np.ones(nb_ptr[-1], bool)
    mask[nb_ptr[:-1]] = False
    nb_idx[mask] = R.indices
    return nb_ptr, nb_idx


def edge_basis(P, nb_ptr, nb_idx, max_rank=3):
    """Row-space bases U_i (K_i x r_i, zero-padded to 3 columns) of the edge matrices of ragged neighborhoods.

    U_i spans the row space of E_i = [p_j - p_i] (paper §2.4, docs/design.md: L_i^T L_i = B^T (I - U_i U_i^T) B),
    the layout :func:`sakecli.core.assemble.assemble_q` takes.  Directions whose singular value is below
    DEGENERATE_TOL x the largest, or beyond ``max_rank``, are zeroed.  Neighborhoods are grouped by
    size for batched SVDs.

    Returns
    -------
    basis : (nnz - c, 3), basis_ptr : (c,), rank : (c,)
    """
    c = nb_ptr.size - 1
    sizes = np.diff(nb_ptr)
    max_rank = np.broadcast_to(np.asarray(max_rank, np.int64), (c,))
    basis = np.zeros((nb_idx.size - c, 3))
    basis_ptr = nb_ptr[:-1] - np.arange(c)
    rank = np.zeros(c, np.int64)
    for m in np.unique(sizes):
        sel = np.flatnonzero(sizes == m)
        if m < 2:
            continue
        members = nb_idx[nb_ptr[sel][:, None] + np.arange(m)[None, :]]
        E = P[members[:, 1:]] - P[members[:, :1]]
        U, sv, _ = np.linalg.svd(E, full_matrices=False)
        keep = sv > DEGENERATE_TOL * np.maximum(sv[:, :1], 1e-300)
        keep &= np.arange(sv.shape[1])[None, :] < max_rank[sel][:, None]
        rank[sel] = keep.sum(axis=1)
        U = U * keep[:, None, :]
        rows = basis_ptr[sel][:, None] + np.arange(m - 1)[None, :]
        basis[rows.ravel(), :U.shape[2]] = U.reshape(-1, U.shape[2])
    return basis, basis_ptr, rank


def check_connected(n, nb_ptr, nb_idx, how):
    """Raise DataError when the neighborhoods split the points into pieces (each would deform on its own)."""
    from scipy.sparse.csgraph import connected_components

    rows = np.repeat(np.arange(n), np.diff(nb_ptr))
    A = sp.csr_matrix((np.ones(nb_idx.size), (rows, nb_idx)), shape=(n, n))
    count, labels = connected_components(A + A.T, directed=False)
    if count > 1:
        sizes = np.sort(np.bincount(labels))[::-1]
        shown = ", ".join(str(v) for v in sizes[:5]) + (", ..." if count > 5 else "")
        raise DataError(f"the neighborhoods ({how}) split the input into {count} pieces ({shown} points), which "
                        f"would move independently; raise neighborhoods.K, or use neighborhoods.rings on a mesh")


def handle_neighborhoods(rest, max_all=None, near=None, far=None, anchors=None, seed=0):
    """Virtual neighborhoods N(h) of the handles (handle-local indices, centre first).

    All other handles while there are at most ``max_all`` of them.  Beyond,
    each handle gets its ``near`` nearest handles plus ``far`` handles drawn
    (seeded) from a spread pool of ``anchors`` handles (farthest-point
    sample): "the K nearest handles" alone leaves clusters of handles that
    each move rigidly untied to each other, and the shape collapses; drawing
    the far ones per handle keeps every anchor in few neighborhoods, so the
    rows of Q stay short.

    Parameters
    ----------
    rest : (h, 3) rest positions of the handles

    Returns
    -------
    list of h int64 arrays
    """
    max_all = MAX_ALL_HANDLES if max_all is None else max_all
    near = HANDLE_NEAR if near is None else near
    far = HANDLE_FAR if far is None else far
    anchors = HANDLE_ANCHORS if anchors is None else anchors
    h = rest.shape[0]
    if h <= max_all:
        everyone = np.arange(h)
        return [np.r_[i, np.delete(everyone, i)] for i in range(h)]
    start = int(np.argmax(np.linalg.norm(rest - rest.mean(axis=0), axis=1)))
    pool = farthest_point_sample(rest, min(anchors, h), start=start)
    rng = np.random.default_rng(seed)
    draw = np.argsort(rng.random((h, pool.size)), axis=1)[:, :min(far, pool.size)]
    _, ind = cKDTree(rest).query(rest, k=min(near + 1, h))
    rows = np.concatenate([ind.reshape(h, -1), pool[draw]], axis=1)
    # centre first, then the other members once each
    rows = np.where(rows == np.arange(h)[:, None], -1, rows)
    rows.sort(axis=1)
    keep = np.ones(rows.shape, bool)
    keep[:, 1:] = rows[:, 1:] != rows[:, :-1]
    keep &= rows >= 0
    return [np.r_[i, r[k]] for i, (r, k) in enumerate(zip(rows, keep))]


# ---------------------------------------------------------------------------
# inside poles (§4.2, [AB99])
# ---------------------------------------------------------------------------


def winding_numbers(points, X, faces, budget=1 << 22):
    """Generalized winding number of each point (c, 3) with respect to a triangle mesh.

    Sum of the signed solid angles of the triangles (Van Oosterom-Strackee) over 4 pi, in chunks of
    points so that a chunk holds about ``budget`` point-triangle pairs.
    """
    out = np.zeros(points.shape[0])
    A, B, C = X[faces[:, 0]], X[faces[:, 1]], X[faces[:, 2]]
    step = max(1, budget // max(len(faces), 1))
    for s in range(0, points.shape[0], step):
        p = points[s:s + step][:, None, :]
        a, b, c = A[None] - p, B[None] - p, C[None] - p
        la, lb, lc = (np.linalg.norm(v, axis=2) for v in (a, b, c))
        num = np.einsum("pfk,pfk->pf", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("pfk,pfk->pf", a, b) * lc + np.einsum("pfk,pfk->pf", a, c) * lb
               + np.einsum("pfk,pfk->pf", b, c) * la)
        out[s:s + step] = np.sum(2 * np.arctan2(num, den), axis=1) / (4 * np.pi)
    return out


def circumcenters(P, tets):
    """Circumcentres (T, 3) and radii (T,) of tetrahedra; NaN where flat."""
    a = P[tets[:, 0]]
    M = P[tets[:, 1:]] - a[:, None, :]
    rhs = 0.5 * np.sum(M * M, axis=2)
    det = np.linalg.det(M)
    scale = np.prod(np.linalg.norm(M, axis=2), axis=1)
    ok = np.abs(det) > 1e-10 * np.maximum(scale, 1e-300)
    c = np.full((len(tets), 3), np.nan)
    c[ok] = np.linalg.solve(M[ok], rhs[ok][:, :, None])[:, :, 0]
    return a + c, np.linalg.norm(c, axis=1)


def inside_poles(X, normals, count, faces=None, seed=0, min_angle=100.0, min_radius=2.0, contact_tol=0.1,
                 max_contacts=40, dominance=1.5):
    """A spread subset of the inside Voronoi poles of the samples, with their medial-ball contacts.

    The inside pole of a sample is the farthest vertex of its Voronoi cell on
    the inner side of its normal [AB99].  Voronoi vertices are the Delaunay
    circumcentres.  Poles are kept when their medial ball is large against
    the local spacing (``min_radius`` x mean neighbour distance), when its
    Delaunay contacts subtend a wide angle (``min_angle`` degrees: a ball
    touching the surface on opposite sides, not a sliver near it), and when
    they are inside (winding number > 1/2 when faces are given, otherwise on
    the inner side of every contact's normal); a pole inside the ball of one
    ``dominance`` times larger is a minor branch (near a sharp edge) and is
    dropped; then ``count`` of them are picked by farthest-point sampling.

    Parameters
    ----------
    X : (n, 3) samples (normalized coordinates), normals : (n, 3) outward unit normals
    count : int, number of poles wanted
    faces : (f, 3) optional, for the inside test

    Returns
    -------
    poles : (m, 3), radii : (m,), contacts : list of m int64 arrays of sample indices (m <= count)
    """
    n = X.shape[0]
    rng = np.random.default_rng(seed)
    spacing = cKDTree(X).query(X, k=min(7, n))[0][:, 1:].mean(axis=1)
    # a tiny jitter breaks the cospherical degeneracies of regular samplings (a cylinder's rings)
    Xj = X + rng.standard_normal(X.shape) * 1e-7
    tets = Delaunay(Xj).simplices.astype(np.int64)
    cen, rad = circumcenters(Xj, tets)
    good = np.isfinite(rad)
    tets, cen, rad = tets[good], cen[good], rad[good]
    # angle subtended by the contacts: the largest pairwise angle between rays from the centre
    rays = X[tets] - cen[:, None, :]
    rays /= np.maximum(np.linalg.norm(rays, axis=2, keepdims=True), 1e-300)
    cosines = np.einsum("tak,tbk->tab", rays, rays)
    wide = cosines.min(axis=(1, 2)) <= np.cos(np.deg2rad(min_angle))
    # inner side of the normals of all four contacts
    side = np.einsum("tak,tak->ta", -rays, normals[tets])
    inner = np.all(side < 0, axis=1)
    big = rad >= min_radius * spacing[tets].mean(axis=1)
    cand = np.flatnonzero(wide & inner & big)
    if cand.size == 0:
        return np.zeros((0, 3)), np.zeros(0), []
    # the pole of each sample = its farthest candidate vertex; keep the distinct ones
    owner = tets[cand].ravel()
    tet_of = np.repeat(cand, 4)
    order = np.lexsort((-rad[tet_of], owner))
    first = np.r_[True, owner[order][1:] != owner[order][:-1]]
    pole_tets = np.unique(tet_of[order][first])
    P, R = cen[pole_tets], rad[pole_tets]
    # inside test on a spread pre-selection (winding numbers cost c x faces)
    pre = farthest_point_sample(P, min(len(P), 8 * count), start=int(np.argmax(R)))
    P, R, T = P[pre], R[pre], tets[pole_tets[pre]]
    # drop minor branches: a pole inside the ball of a much larger one (near a sharp edge or corner)
    inner = np.linalg.norm(P[:, None, :] - P[None, :, :], axis=2) < R[None, :]
    minor = np.any(inner & (R[None, :] >= dominance * R[:, None]), axis=1)
    P, R, T = P[~minor], R[~minor], T[~minor]
    if faces is not None:
        inside = winding_numbers(P, X, faces) > 0.5
        P, R, T = P[inside], R[inside], T[inside]
    if len(P) == 0:
        return np.zeros((0, 3)), np.zeros(0), []
    pick = farthest_point_sample(P, min(count, len(P)), start=int(np.argmax(R)))
    P, R, T = P[pick], R[pick], T[pick]
    tree = cKDTree(X)
    contacts = []
    for c, r, t in zip(P, R, T):
        ball = np.asarray(tree.query_ball_point(c, r * (1 + contact_tol)), np.int64)
        ball = np.unique(np.r_[t, ball])
        if ball.size > max_contacts:
            ball = ball[farthest_point_sample(X[ball], max_contacts)]
        contacts.append(ball)
    return P, R, contacts


def pole_neighborhoods(poles, radii, contacts, n, skeletal=4, overlap=1.5):
    """Neighborhoods of the poles: skeletal neighbours (overlapping medial balls) and contacts.

    Pole p has global index n + p.  Its skeletal neighbours are its
    ``skeletal`` nearest poles whose balls overlap (distance <= ``overlap`` x
    the sum of the radii), so that poles of two nearby thin parts (two legs)
    are not tied together.

    Returns
    -------
    list of int64 arrays, centre first
    """
    m = poles.shape[0]
    out = []
    link = m > 1 and skeletal > 0
    if link:
        dist, ind = cKDTree(poles).query(poles, k=min(skeletal + 1, m))
        dist, ind = dist.reshape(m, -1), ind.reshape(m, -1)
    for p in range(m):
        nb = []
        if link:
            for dd, q in zip(dist[p][1:], ind[p][1:]):
                if dd <= overlap * (radii[p] + radii[q]):
                    nb.append(n + q)
        out.append(np.r_[n + p, np.asarray(nb, np.int64), contacts[p]].astype(np.int64))
    return out


# ---------------------------------------------------------------------------
# the quadratic form of Eq. (2), the eigenvectors, the affine fit
# ---------------------------------------------------------------------------


def deformation_q(P, surface, handles, targets, poles=None, w_H=5.0, w_c=1.0, w_v=1.0):
    """Q of Eq. (2), assembled by :func:`sakecli.core.assemble.assemble_q`.

    Parameters
    ----------
    P : (n + m, 3) rest positions of the samples, then of the m inside poles
    surface : (nb_ptr, nb_idx) neighborhoods of the n samples (centre first, in sample order)
    handles : (h,) int64 handle indices (samples)
    targets : (h, 3) their target positions
    poles : list of m pole neighborhoods (global indices), optional
    w_H, w_c, w_v : weights of Eq. (2)

    Returns
    -------
    Q : (n + m, n + m) CSR, info : dict (sizes, ranks)
    """
    nb_ptr, nb_idx = surface
    n = nb_ptr.size - 1
    h = handles.size
    w = np.ones(n)
    w[handles] = w_H
    s_basis, s_bptr, s_rank = edge_basis(P, nb_ptr, nb_idx)
    parts = [(nb_ptr, nb_idx, s_basis, s_bptr, w)]
    # handle multi-Laplacians H_h from the target positions of the other handles
    h_ptr, h_local = ragged(handle_neighborhoods(P[handles]))
    # with few handles E_h has a (nearly) trivial kernel: keep fewer directions (§4.3)
    h_rank = np.minimum(3, np.maximum(np.diff(h_ptr) - 2, 0))
    h_basis, h_bptr, _ = edge_basis(targets, h_ptr, h_local, h_rank)
    parts.append((h_ptr, handles[h_local], h_basis, h_bptr, np.full(h, float(w_c))))
    m = 0
    if poles:
        p_ptr, p_idx = ragged(poles)
        p_basis, p_bptr, _ = edge_basis(P, p_ptr, p_idx)
        parts.append((p_ptr, p_idx, p_basis, p_bptr, np.full(len(poles), float(w_v))))
        m = len(poles)
    ptrs, idxs, bases, bptrs, weights = [np.zeros(1, np.int64)], [], [], [], []
    off, boff = 0, 0
    for ptr, idx, basis, bptr, wt in parts:
        ptrs.append(ptr[1:] + off)
        idxs.append(idx)
        bases.append(basis)
        bptrs.append(bptr + boff)
        weights.append(wt)
        off += idx.size
        boff += basis.shape[0]
    Q = assemble_q(np.concatenate(ptrs), np.concatenate(idxs), np.concatenate(bases), np.concatenate(bptrs),
                   P.shape[0], np.concatenate(weights))
    info = {"n_handles": h, "handle_neighborhood_size": int(np.diff(h_ptr).max()), "n_poles": m,
            "n_degenerate": int(np.sum(s_rank < 3)), "nnz": int(Q.nnz)}
    return Q, info


def lowest_block(Q, m, start, seed=0, tol=1e-10, maxiter=100, solve=None, extra=1):
    """The m lowest non-constant eigenpairs of SPSD Q by block shift-invert iteration.

    Subspace iteration on (Q - sigma I)^-1 with Rayleigh-Ritz, the constant
    deflated, started from ``start`` (the undeformed positions are a good
    guess, §4.3) plus ``extra`` random vectors.  Unlike single-vector Lanczos
    it finds repeated eigenvalues (a deformation that leaves the handles
    where they are has a 3-fold zero eigenvalue besides the constant).

    Parameters
    ----------
    Q : (N, N) sparse SPSD
    m : int
    start : (N, s) start block
    tol : float, largest residual ||Q v - lambda v|| / mean(diag Q) of the wanted pairs
    solve : callable x -> (Q - sigma I)^-1 x (a factorization made here if None)

    Returns
    -------
    values : (m,), vectors : (N, m) orthonormal, info : dict (sigma, iterations, n_solves, residual)
    """
    import scipy.linalg as sla

    N = Q.shape[0]
    scale = float(np.mean(Q.diagonal()))
    scale = scale if scale > 0 else 1.0
    sigma = SHIFT * scale
    if solve is None:
        solve, _ = factorize(Q - sigma * sp.identity(N, format="csr"))
    rng = np.random.default_rng(seed)
    V = np.column_stack([np.asarray(start, float).reshape(N, -1), rng.standard_normal((N, extra))])
    V -= V.mean(axis=0)
    V /= np.linalg.norm(V, axis=0)
    b = V.shape[1]
    solves = 0
    res = np.inf
    for it in range(1, maxiter + 1):
        W = solve(np.asfortranarray(V))
        solves += b
        W -= W.mean(axis=0)
        W /= np.linalg.norm(W, axis=0)
        QW = Q @ W
        try:
            values, S = sla.eigh(W.T @ QW, W.T @ W)
        except np.linalg.LinAlgError:
            W, _ = np.linalg.qr(W)
            QW = Q @ W
            values, S = np.linalg.eigh(W.T @ QW)
        V, QV = W @ S, QW @ S
        R = QV[:, :m] - V[:, :m] * values[:m]
        res = float(np.max(np.linalg.norm(R, axis=0))) / scale
        if res <= tol:
            break
    else:
        raise SolverError(f"the deformation eigensolver did not converge in {maxiter} iterations "
                          f"(residual {res:.1e}); check the handles, or raise solve.tol")
    return values[:m], V[:, :m], {"sigma": sigma, "iterations": it, "n_solves": solves, "residual": res}


def affine_fit(vectors, handles, targets):
    """Least-squares 3 x 4 affine map A with A [1, q]_h ~ target_h.

    Parameters
    ----------
    vectors : (N, 3) eigenvectors q2, q3, q4
    handles : (h,), targets : (h, 3)

    Returns
    -------
    Z : (N, 3) = [1, q] A^T, A : (3, 4)
    """
    Pm = np.column_stack([np.ones(vectors.shape[0]), vectors])
    At, *_ = np.linalg.lstsq(Pm[handles], targets, rcond=None)
    return Pm @ At, At.T


# ---------------------------------------------------------------------------
# local/global rigidity refinement (beyond the paper)
# ---------------------------------------------------------------------------


def cotangent_weights(X, faces, edges):
    """Cotangent weights (e,) of the mesh edges, clamped to a small positive floor."""
    n = X.shape[0]
    rows, cols, vals = [], [], []
    for k in range(3):
        i, j, o = faces[:, k], faces[:, (k + 1) % 3], faces[:, (k + 2) % 3]
        u, v = X[i] - X[o], X[j] - X[o]
        cot = np.einsum("fk,fk->f", u, v) / np.maximum(np.linalg.norm(np.cross(u, v), axis=1), 1e-300)
        rows += [i, j]
        cols += [j, i]
        vals += [0.5 * cot, 0.5 * cot]
    W = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))
    w = np.asarray(W[edges[:, 0], edges[:, 1]]).ravel()
    floor = 1e-3 * np.mean(np.abs(w))
    return np.maximum(w, floor)


@njit(cache=True)
def _polar_rotations(S, iterations, tol, out, ok):
    for c in range(S.shape[0]):
        # X = S^T, entries a..i row by row
        a, b, cc = S[c, 0, 0], S[c, 1, 0], S[c, 2, 0]
        d, e, f = S[c, 0, 1], S[c, 1, 1], S[c, 2, 1]
        g, h, i = S[c, 0, 2], S[c, 1, 2], S[c, 2, 2]
        good = True
        for _ in range(iterations):
            # cofactors: X^-T = C / det
            c00, c01, c02 = e * i - f * h, f * g - d * i, d * h - e * g
            c10, c11, c12 = h * cc - i * b, i * a - g * cc, g * b - h * a
            c20, c21, c22 = b * f - cc * e, cc * d - a * f, a * e - b * d
            det = a * c00 + b * c01 + cc * c02
            if not det > 0.0:
                good = False
                break
            z = det ** (-1.0 / 3.0)
            w = 1.0 / (z * det)
            a, b, cc = 0.5 * (z * a + w * c00), 0.5 * (z * b + w * c01), 0.5 * (z * cc + w * c02)
            d, e, f = 0.5 * (z * d + w * c10), 0.5 * (z * e + w * c11), 0.5 * (z * f + w * c12)
            g, h, i = 0.5 * (z * g + w * c20), 0.5 * (z * h + w * c21), 0.5 * (z * i + w * c22)
        err = max(abs(a * a + d * d + g * g - 1.0), abs(b * b + e * e + h * h - 1.0), abs(cc * cc + f * f + i * i - 1.0),
                  abs(a * b + d * e + g * h), abs(a * cc + d * f + g * i), abs(b * cc + e * f + h * i))
        ok[c] = good and err <= tol
        out[c, 0, 0], out[c, 0, 1], out[c, 0, 2] = a, b, cc
        out[c, 1, 0], out[c, 1, 1], out[c, 1, 2] = d, e, f
        out[c, 2, 0], out[c, 2, 1], out[c, 2, 2] = g, h, i


def best_rotations(S, iterations=10, tol=1e-9):
    """argmax_R tr(R S), R a rotation, for a stack S (c, 3, 3): R = V U^T with S = U Sigma V^T.

    R is the orthogonal polar factor of S^T, found by Higham's scaled Newton
    iteration X <- (z X + X^-T / z) / 2 with z = det(X)^(-1/3) (a numba loop,
    faster than batched SVDs); matrices where it has not converged, or with
    det S <= 0 (a flat neighborhood, or a reflection), fall back to the SVD
    with the sign fix.
    """
    S = np.ascontiguousarray(S, dtype=np.float64)
    X = np.empty_like(S)
    ok = np.zeros(len(S), np.bool_)
    _polar_rotations(S, iterations, tol, X, ok)
    redo = ~ok
    if np.any(redo):
        U, _, Vt = np.linalg.svd(S[redo])
        R = np.swapaxes(Vt, 1, 2) @ np.swapaxes(U, 1, 2)
        flip = np.linalg.det(R) < 0
        U[flip, :, 2] *= -1
        R[flip] = np.swapaxes(Vt[flip], 1, 2) @ np.swapaxes(U[flip], 1, 2)
        X[redo] = R
    return X


@njit(cache=True)
def _covariances(i, j, w, d, Z, S):
    S[:] = 0.0
    for e in range(i.size):
        a, b = i[e], j[e]
        for p in range(3):
            wd = w[e] * d[e, p]
            for q in range(3):
                S[a, p, q] += wd * (Z[b, q] - Z[a, q])


@njit(cache=True)
def _rotated_rhs(i, j, w, d, R, rhs):
    rhs[:] = 0.0
    for e in range(i.size):
        a, b = i[e], j[e]
        for p in range(3):
            r = w[e] * (R[a, p, 0] * d[e, 0] + R[a, p, 1] * d[e, 1] + R[a, p, 2] * d[e, 2])
            rhs[a, p] -= r
            rhs[b, p] += r


class Refiner:
    """Local/global as-rigid-as-possible iterations with one kept factorization.

    Energy sum_(i,j) w_ij |(z_j - z_i) - R_i (x_j - x_i)|^2 over directed
    pairs (every mesh edge both ways with cotangent weights, or each point's
    K nearest neighbours with unit weights), the handles held at their
    targets.  The local step fits each R_i (Procrustes, :func:`best_rotations`);
    the global step solves the fixed Laplacian system of the free points with
    a factorization made once.

    Parameters
    ----------
    X : (n, 3) rest positions
    pairs : (e, 2) directed pairs (i, j), weights : (e,)
    handles : (h,) fixed indices
    """

    def __init__(self, X, pairs, weights, handles):
        n = X.shape[0]
        self.n = n
        self.i = np.ascontiguousarray(pairs[:, 0], np.int64)
        self.j = np.ascontiguousarray(pairs[:, 1], np.int64)
        self.w = np.ascontiguousarray(weights, np.float64)
        self.d = np.ascontiguousarray(X[self.j] - X[self.i])
        e = len(pairs)
        D = sp.csr_matrix((np.r_[-np.ones(e), np.ones(e)], (np.r_[np.arange(e), np.arange(e)], np.r_[self.i, self.j])),
                          shape=(e, n))
        L = (D.T @ sp.diags(self.w) @ D).tocsr()
        free = np.ones(n, bool)
        free[handles] = False
        self.free, self.fixed = np.flatnonzero(free), np.asarray(handles)
        self.L_fc = L[self.free][:, self.fixed]
        self.solve, _ = factorize(L[self.free][:, self.free])
        self._S = np.empty((n, 3, 3))
        self._rhs = np.empty((n, 3))

    def rotations(self, Z):
        """Best rotations (n, 3, 3) of every point's pairs (the local step)."""
        _covariances(self.i, self.j, self.w, self.d, np.ascontiguousarray(Z, np.float64), self._S)
        return best_rotations(self._S)

    def step(self, Z, fixed_targets):
        """One local + global iteration; returns the new Z."""
        R = self.rotations(Z)
        _rotated_rhs(self.i, self.j, self.w, self.d, R, self._rhs)
        out = np.empty_like(Z)
        out[self.fixed] = fixed_targets
        out[self.free] = self.solve(np.asfortranarray(self._rhs[self.free] - self.L_fc @ fixed_targets))
        return out


def refine_pairs(X, faces, nb_ptr, nb_idx):
    """Directed pairs and weights of the refinement energy (mesh edges if faces, else neighborhoods)."""
    if faces is not None:
        E = mesh_edges(faces)
        w = cotangent_weights(X, faces, E)
        return np.r_[E, E[:, ::-1]], np.r_[w, w]
    sizes = np.diff(nb_ptr)
    centre = np.repeat(nb_idx[nb_ptr[:-1]], sizes - 1)
    mask = np.ones(nb_idx.size, bool)
    mask[nb_ptr[:-1]] = False
    return np.column_stack([centre, nb_idx[mask]]), np.ones(int(mask.sum()))


def truss_pairs(pole_nb, weight):
    """Directed pairs (both ways) pole -> members of its neighborhood, each with ``weight``."""
    centre = np.concatenate([np.full(len(nb) - 1, nb[0]) for nb in pole_nb])
    other = np.concatenate([nb[1:] for nb in pole_nb])
    pairs = np.r_[np.column_stack([centre, other]), np.column_stack([other, centre])]
    return pairs, np.full(len(pairs), weight)


# ---------------------------------------------------------------------------
# quality measures
# ---------------------------------------------------------------------------


def mesh_volume(X, faces):
    """Signed volume enclosed by a closed triangle mesh (divergence theorem)."""
    a, b, c = X[faces[:, 0]], X[faces[:, 1]], X[faces[:, 2]]
    return float(np.einsum("fk,fk->f", a, np.cross(b, c)).sum() / 6.0)


def edge_length_change(X0, X1, edges):
    """RMS of the relative edge-length changes |l1 - l0| / l0."""
    l0 = np.linalg.norm(X0[edges[:, 1]] - X0[edges[:, 0]], axis=1)
    l1 = np.linalg.norm(X1[edges[:, 1]] - X1[edges[:, 0]], axis=1)
    return float(np.sqrt(np.mean(((l1 - l0) / np.maximum(l0, 1e-300)) ** 2)))


def section_roundness(points):
    """min / max distance of a cross-section's points (c, 3) to their centroid, in their best-fit plane."""
    c = points - points.mean(axis=0)
    _, _, Vt = np.linalg.svd(c, full_matrices=False)
    flat = c @ Vt[:2].T
    r = np.linalg.norm(flat, axis=1)
    return float(r.min() / max(r.max(), 1e-300))


# ---------------------------------------------------------------------------
# the whole deformation
# ---------------------------------------------------------------------------


def check_inputs(vertices, handle_indices, handle_targets, faces=None):
    """Validate the inputs of :func:`deform`; raise DataError with a fix otherwise.

    Returns
    -------
    X (n, 3) float64, handles (h,) int64, targets (h, 3) float64, faces (f, 3) int64 or None
    """
    X = np.asarray(vertices, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != 3:
        raise DataError(f"vertices must be an (n, 3) array of 3D points, got shape {X.shape}")
    n = X.shape[0]
    bad = ~np.isfinite(X).all(axis=1)
    if np.any(bad):
        raise DataError(f"{int(bad.sum())} vertices have NaN or infinite coordinates (first: vertex "
                        f"{int(np.flatnonzero(bad)[0])}); repair or remove them")
    H = np.asarray(handle_indices)
    if H.ndim != 1 or (H.size and not np.issubdtype(H.dtype, np.integer)):
        raise DataError("handle indices must be a 1-D array of integer vertex indices")
    H = H.astype(np.int64)
    out = (H < 0) | (H >= n)
    if np.any(out):
        raise DataError(f"handle index {int(H[out][0])} is out of range: the input has {n} vertices "
                        f"(indices 0..{n - 1})")
    if np.unique(H).size != H.size:
        raise DataError("a vertex is listed twice among the handles; give each handle vertex once")
    T = np.asarray(handle_targets, dtype=np.float64)
    if T.shape != (H.size, 3):
        raise DataError(f"handle targets must be ({H.size}, 3), one 3D target per handle, got {T.shape}")
    if not np.isfinite(T).all():
        raise DataError("handle targets contain NaN or infinite coordinates")
    if H.size < MIN_HANDLES:
        raise DataError(f"{H.size} handle vertices are too few: the 3 x 4 affine map of §4.2 would fit them exactly "
                        f"whatever the rest does; give at least {MIN_HANDLES} handle vertices, not all in one plane "
                        f"(a handle is usually a region: a box or a sphere)")
    rest = X[H] - X[H].mean(axis=0)
    s = np.linalg.svd(rest, compute_uv=False)
    if s[-1] <= 1e-9 * max(s[0], 1e-300):
        raise DataError("the handle vertices all lie in one plane (or on a line), so the deformation across "
                        "it is undetermined; add a handle vertex off that plane")
    F = None
    if faces is not None:
        F = np.asarray(faces)
        if F.ndim != 2 or F.shape[1] != 3:
            raise DataError(f"faces must be an (f, 3) array of triangles, got shape {F.shape}; "
                            f"triangulate polygons first")
        if F.size and not np.issubdtype(F.dtype, np.integer):
            raise DataError("faces must hold integer vertex indices")
        F = F.astype(np.int64)
        wrong = (F < 0) | (F >= n)
        if np.any(wrong):
            f = int(np.flatnonzero(wrong.any(axis=1))[0])
            raise DataError(f"face {f} uses vertex index {int(F[wrong][0])}, out of range for {n} vertices")
    if n < 8:
        raise DataError(f"{n} points are too few to deform; give at least 8")
    return X, H, T, F


def deform(vertices, handle_indices, handle_targets, faces=None, K=None, rings=None, poles=0, w_H=5.0, w_c=1.0,
           w_v=1.0, refine=0, seed=0, tol=1e-10, return_info=False):
    """Deform a mesh or point set so that the handles reach their targets (paper §4).

    Parameters
    ----------
    vertices : (n, 3) rest positions
    handle_indices : (h,) int, the handle vertices (h >= 5, not coplanar)
    handle_targets : (h, 3) their target positions
    faces : (f, 3) int, optional triangle mesh (used by ``rings``, ``poles`` and ``refine``)
    K : int, nearest neighbours of each point (default 12); ignored with ``rings``
    rings : int, optional, use the vertices within this many mesh rings instead
    poles : int, number of inside poles to add for volume rigidity (0 = none); a point set must sample a
        closed surface (its normals are estimated and oriented)
    w_H, w_c, w_v : weights of Eq. (2)
    refine : int, local/global rigidity iterations after the spectral solve (0 = none)
    seed : int, seed of the eigensolver's random start vectors
    tol : float, eigensolver residual tolerance
    return_info : bool, also return a dict of diagnostics

    Returns
    -------
    Z : (n, 3) deformed positions; with ``return_info`` also a dict with
    ``poles`` (m, 3) deformed pole positions (``rest_poles``, ``pole_radii`` their rest state;
    m < ``poles`` when fewer poles pass the filters), ``eigenvalues`` (4,) of Q (constant first;
    coordinates scaled to a unit diagonal), ``handle_residual`` (h,) (relative to the bounding-box
    diagonal; after refinement when refining, ``spectral_handle_residual`` before), ``spectral``
    (n, 3) the result before refinement, ``affine`` (3, 4) the fitted map A (spectral z = A [1, q]),
    ``timings`` (seconds per phase), and the eigensolver's iterations and residual.
    """
    X, H, T, F = check_inputs(vertices, handle_indices, handle_targets, faces)
    rest = deform_neighborhoods(X, F, K, rings, poles, seed)
    spectral = deform_spectral(rest, H, T, w_H, w_c, w_v, seed, tol)
    final = deform_refine(rest, spectral, F, H, T, refine, w_v)
    Z = in_input_frame(rest, final["positions"])
    if not return_info:
        return Z
    return Z, deform_info(rest, spectral, final)


def _unit_frame(rest, points):
    """Points in the normalized frame of :func:`deform_neighborhoods` (centre 0, unit bounding-box diagonal)."""
    return (points - rest["centre"]) / rest["diag"]


def in_input_frame(rest, positions):
    """The samples' rows of normalized positions (samples, then poles), in the input's coordinates."""
    return positions[:rest["nb_ptr"].size - 1] * rest["diag"] + rest["centre"]


def deform_neighborhoods(X, faces=None, K=None, rings=None, poles=0, seed=0):
    """First step of :func:`deform`: the rest shape's neighborhoods and inside poles (no handles needed).

    Parameters are those of :func:`deform` (X and faces checked by :func:`check_inputs`).

    Returns
    -------
    dict with centre (3,), diag (float): the normalization; P (n + m, 3) the normalized rest positions of
    the samples, then of the m inside poles; nb_ptr, nb_idx: the samples' neighborhoods; pole_ptr,
    pole_idx: the poles' neighborhoods (ragged, global indices); pole_radii (m,); seconds
    """
    t0 = time.perf_counter()
    n = X.shape[0]
    centre, diag = normalize(X)
    Xn = (X - centre) / diag
    if rings is not None:
        if faces is None:
            raise DataError("neighborhoods by mesh rings need faces; give faces or use K nearest neighbours")
        if int(rings) < 1:
            raise DataError(f"rings must be at least 1, got {rings}")
        surface = ring_neighborhoods(n, faces, int(rings))
    else:
        K = DEFAULT_K if K is None else int(K)
        if K < 4:
            raise DataError(f"K = {K} nearest neighbours cannot hold an affine kernel in 3D; use K >= 4")
        if K >= n:
            raise DataError(f"K = {K} nearest neighbours needs more than {K} points; the input has {n}")
        surface = knn_neighborhoods(Xn, K)
    check_connected(n, *surface, f"{K} nearest neighbours" if rings is None else f"{int(rings)} mesh rings")
    P, pole_nb, pole_radii = Xn, [], np.zeros(0)
    if poles:
        # a mesh gives outward normals and a winding-number inside test; a point set, oriented PCA normals
        normals = vertex_normals(Xn, faces) if faces is not None else point_normals(Xn)
        pts, pole_radii, contacts = inside_poles(Xn, normals, int(poles), faces=faces, seed=seed)
        if len(pts):
            P = np.vstack([Xn, pts])
            pole_nb = pole_neighborhoods(pts, pole_radii, contacts, n)
    pole_ptr, pole_idx = ragged(pole_nb)
    return {"centre": centre, "diag": diag, "P": P, "nb_ptr": surface[0], "nb_idx": surface[1],
            "pole_ptr": pole_ptr, "pole_idx": pole_idx, "pole_radii": pole_radii,
            "seconds": time.perf_counter() - t0}


def _pole_lists(rest):
    """The poles' neighborhoods of :func:`deform_neighborhoods` as a list of arrays."""
    ptr, idx = rest["pole_ptr"], rest["pole_idx"]
    return [idx[ptr[p]:ptr[p + 1]] for p in range(ptr.size - 1)]


def deform_spectral(rest, H, T, w_H=5.0, w_c=1.0, w_v=1.0, seed=0, tol=1e-10):
    """Second step of :func:`deform`: Q of Eq. (2), its factorization, the eigenvectors and the affine fit.

    Returns
    -------
    dict with positions (n + m, 3) normalized (samples, then poles), affine (3, 4) the fitted map in the
    normalized frame, eigenvalues (3,), handle_residual (h,) normalized, timings {build, factor,
    eigensolve}, factorization, diagnostics (the sizes of :func:`deformation_q`, the solver counts of
    :func:`lowest_block`)
    """
    timings = {}
    t0 = time.perf_counter()
    P = rest["P"]
    Tn = _unit_frame(rest, T)
    Q, qinfo = deformation_q(P, (rest["nb_ptr"], rest["nb_idx"]), H, Tn, _pole_lists(rest), w_H, w_c, w_v)
    timings["build"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    N = P.shape[0]
    sigma = SHIFT * float(np.mean(Q.diagonal()))
    solve, factor_method = factorize(Q - sigma * sp.identity(N, format="csr"))
    timings["factor"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    values, vectors, sinfo = lowest_block(Q, 3, P, seed=seed, tol=tol, solve=solve)
    Zn, A = affine_fit(vectors, H, Tn)
    timings["eigensolve"] = time.perf_counter() - t0
    return {"positions": Zn, "affine": A, "eigenvalues": values,
            "handle_residual": np.linalg.norm(Zn[H] - Tn, axis=1), "timings": timings,
            "factorization": factor_method, "diagnostics": {**qinfo, **sinfo}}


def deform_refine(rest, spectral, faces, H, T, refine=0, w_v=1.0):
    """Last step of :func:`deform`: ``refine`` rigidity iterations from the spectral result (none: a copy).

    Returns
    -------
    dict with positions (n + m, 3) normalized, handle_residual (h,) normalized, refined (bool), seconds
    """
    if not refine:
        return {"positions": spectral["positions"], "handle_residual": spectral["handle_residual"],
                "refined": False, "seconds": 0.0}
    t0 = time.perf_counter()
    P = rest["P"]
    n = rest["nb_ptr"].size - 1
    Tn = _unit_frame(rest, T)
    pairs, wts = refine_pairs(P[:n], faces, rest["nb_ptr"], rest["nb_idx"])
    pole_nb = _pole_lists(rest)
    if pole_nb:
        # the poles' trusses (pole -> skeletal neighbours and contacts) join the rigidity energy
        tp, tw = truss_pairs(pole_nb, w_v * float(np.mean(wts)))
        pairs, wts = np.r_[pairs, tp], np.r_[wts, tw]
    ref = Refiner(P, pairs, wts, H)
    Zr = spectral["positions"].copy()
    Zr[H] = Tn
    for _ in range(int(refine)):
        Zr = ref.step(Zr, Tn)
    return {"positions": Zr, "handle_residual": np.linalg.norm(Zr[H] - Tn, axis=1), "refined": True,
            "seconds": time.perf_counter() - t0}


def deform_info(rest, spectral, final):
    """The diagnostics dict of :func:`deform` (``return_info``) from its three steps, in the input's frame."""
    n = rest["nb_ptr"].size - 1
    centre, diag = rest["centre"], rest["diag"]
    # the fitted affine map in the input's coordinates: spectral z = A_in [1, q]
    A_in = spectral["affine"] * diag
    A_in[:, 0] += centre
    timings = {"neighborhoods": rest["seconds"], **spectral["timings"]}
    if final["refined"]:
        timings["refine"] = final["seconds"]
    return {"poles": final["positions"][n:] * diag + centre, "rest_poles": rest["P"][n:] * diag + centre,
            "pole_radii": rest["pole_radii"] * diag, "eigenvalues": np.r_[0.0, spectral["eigenvalues"]],
            "handle_residual": final["handle_residual"], "spectral_handle_residual": spectral["handle_residual"],
            "spectral": in_input_frame(rest, spectral["positions"]), "affine": A_in, "timings": timings,
            "diag": diag, "factorization": spectral["factorization"], **spectral["diagnostics"]}


# ---------------------------------------------------------------------------
# a test shape
# ---------------------------------------------------------------------------


def bar_mesh(radius=0.5, length=4.0, segments=48):
    """Closed triangle mesh of a capped cylinder along z, z in [0, length], near-uniform edges.

    Parameters
    ----------
    radius, length : float
    segments : int, vertices around the circumference (48 gives about 3,300 vertices)

    Returns
    -------
    V : (n, 3), F : (f, 3) outward-oriented triangles
    """
    h = 2 * np.pi * radius / segments
    rings = int(round(length / h))
    theta = 2 * np.pi * np.arange(segments) / segments
    z = np.linspace(0.0, length, rings + 1)
    side = np.column_stack([np.tile(radius * np.cos(theta), rings + 1), np.tile(radius * np.sin(theta), rings + 1),
                            np.repeat(z, segments)])
    faces = []
    s = segments
    for r in range(rings):
        a = r * s + np.arange(s)
        b = r * s + (np.arange(s) + 1) % s
        faces.append(np.column_stack([a, b, b + s]))
        faces.append(np.column_stack([a, b + s, a + s]))
    V = [side]
    count = side.shape[0]
    # caps: concentric rings, triangulated in the plane together with the boundary ring
    m = int(round(radius / h))
    disc = [np.zeros((1, 2))]
    for k in range(1, m):
        rk = radius * k / m
        c = max(6, int(round(2 * np.pi * rk / h)))
        t = 2 * np.pi * (np.arange(c) + 0.5 * (k % 2)) / c
        disc.append(np.column_stack([rk * np.cos(t), rk * np.sin(t)]))
    disc = np.vstack(disc)
    boundary = np.column_stack([radius * np.cos(theta), radius * np.sin(theta)])
    tri = Delaunay(np.vstack([disc, boundary])).simplices
    for zc, ring0, up in ((0.0, 0, False), (length, rings * s, True)):
        ids = np.r_[count + np.arange(len(disc)), ring0 + np.arange(s)]
        V.append(np.column_stack([disc, np.full(len(disc), zc)]))
        count += len(disc)
        f = ids[tri]
        # orient outward: +z on the top cap, -z on the bottom
        P2 = np.vstack([disc, boundary])
        e1, e2 = P2[tri[:, 1]] - P2[tri[:, 0]], P2[tri[:, 2]] - P2[tri[:, 0]]
        ccw = (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]) > 0
        f = np.where((ccw == up)[:, None], f, f[:, ::-1])
        faces.append(f)
    return np.vstack(V), np.vstack(faces).astype(np.int64)
