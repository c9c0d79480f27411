"""Triangle-mesh geometry: edges, normals, cotangent weights, and a test bar (pure numpy)."""

import numpy as np
import scipy.sparse as sp
from scipy.spatial import Delaunay, cKDTree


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
    side = np.column_stack(
        [np.tile(radius * np.cos(theta), rings + 1), np.tile(radius * np.sin(theta), rings + 1), np.repeat(z, segments)]
    )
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
