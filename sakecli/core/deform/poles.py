"""Inside Voronoi poles of a closed surface and their neighborhoods (paper §4.2, [AB99])."""

import numpy as np
from scipy.spatial import Delaunay, cKDTree

from .neighborhoods import farthest_point_sample


def winding_numbers(points, X, faces, budget=1 << 22):
    """Generalized winding number of each point (c, 3) with respect to a triangle mesh.

    Sum of the signed solid angles of the triangles (Van Oosterom-Strackee) over 4 pi, in chunks of
    points so that a chunk holds about ``budget`` point-triangle pairs.
    """
    out = np.zeros(points.shape[0])
    A, B, C = X[faces[:, 0]], X[faces[:, 1]], X[faces[:, 2]]
    step = max(1, budget // max(len(faces), 1))
    for s in range(0, points.shape[0], step):
        p = points[s : s + step][:, None, :]
        a, b, c = A[None] - p, B[None] - p, C[None] - p
        la, lb, lc = (np.linalg.norm(v, axis=2) for v in (a, b, c))
        num = np.einsum("pfk,pfk->pf", a, np.cross(b, c))
        den = (
            la * lb * lc
            + np.einsum("pfk,pfk->pf", a, b) * lc
            + np.einsum("pfk,pfk->pf", a, c) * lb
            + np.einsum("pfk,pfk->pf", b, c) * la
        )
        out[s : s + step] = np.sum(2 * np.arctan2(num, den), axis=1) / (4 * np.pi)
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


def inside_poles(
    X,
    normals,
    count,
    faces=None,
    seed=0,
    min_angle=100.0,
    min_radius=2.0,
    contact_tol=0.1,
    max_contacts=40,
    dominance=1.5,
):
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
