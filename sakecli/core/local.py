"""Local geometry of every neighborhood (paper §2.3–2.4).

Everything here depends on X only through the Gram block of each centred
neighborhood P_i, so the cost per neighborhood does not grow with D once the
block is formed (DESIGN.md).
"""

import numpy as np

from .kernels import local_squared_distances

#: relative singular value below which an edge direction is taken as missing
DEGENERATE_TOL = 1e-8


def center_gram(gram):
    """Double-centre a stack of Gram (or -1/2 squared distance) blocks.

    Parameters
    ----------
    gram : (c, m, m) array

    Returns
    -------
    (c, m, m) array: J G J with J = I - 11^T/m.
    """
    row = gram.mean(axis=2, keepdims=True)
    col = gram.mean(axis=1, keepdims=True)
    total = row.mean(axis=1, keepdims=True)
    return gram - row - col + total


def gram_blocks(X, members, global_gram=None):
    """Gram blocks of the centred neighborhoods.

    Parameters
    ----------
    X : (n, D) array
        The points (ignored when ``global_gram`` is given).
    members : (c, m) int64
        Neighborhood members.
    global_gram : (n, n) array, optional
        X X^T of the (globally centred) points, the cheap route for huge D.

    Returns
    -------
    (c, m, m) float64
    """
    if global_gram is not None:
        G = global_gram[members[:, :, None], members[:, None, :]].astype(np.float64)
        return center_gram(G)
    P = X[members].astype(np.float64)
    P -= P.mean(axis=1, keepdims=True)
    return P @ np.swapaxes(P, 1, 2)


def top_eigenpairs(S, d):
    """Top d eigenpairs of a stack of symmetric matrices, largest first.

    Returns
    -------
    values : (c, m) all eigenvalues, descending
    coords : (c, m, d) eigenvectors scaled by sqrt(max(value, 0))
    """
    w, V = np.linalg.eigh(S)
    w = w[:, ::-1]
    V = V[:, :, ::-1][:, :, :d]
    coords = V * np.sqrt(np.maximum(w[:, None, :d], 0.0))
    return w, coords


def tangent_coordinates(gram, d):
    """PCA coordinates of each centred neighborhood in its top-d tangent plane.

    Parameters
    ----------
    gram : (c, m, m) centred Gram blocks

    Returns
    -------
    (c, m, d) array
    """
    return top_eigenpairs(gram, d)[1]


def quadratic_design(T):
    """Columns [1, t_a, t_a t_b (a <= b)] of each neighborhood's tangent coordinates.

    Parameters
    ----------
    T : (c, m, d)

    Returns
    -------
    (c, m, 1 + d + d(d+1)/2)
    """
    c, m, d = T.shape
    iu, ju = np.triu_indices(d)
    return np.concatenate([np.ones((c, m, 1)), T, T[:, :, iu] * T[:, :, ju]], axis=2)


def normal_gram(gram, T, smooth=True):
    """Gram blocks of the normal parts of the neighborhoods, optionally smoothed.

    The normal part of x_a is its offset from the PCA tangent plane; its Gram
    block is G - T T^T.  With ``smooth`` the normal offsets are replaced by
    their least-squares fit by a quadratic function of the tangent coordinates
    (a height field with constant second fundamental form over the
    neighborhood): N_hat = H N with H the hat matrix of the quadratic design,
    so the smoothed Gram is H (G - T T^T) H.  This keeps the curvature that the
    correction needs and drops the normal noise that would otherwise lengthen
    every segment (paper §3.2, "Handling large noise": local smoothing).  It
    needs more members than design columns; otherwise the raw part is used.

    Parameters
    ----------
    gram : (c, m, m) centred Gram blocks
    T : (c, m, d) tangent coordinates

    Returns
    -------
    (c, m, m)
    """
    N = gram - T @ np.swapaxes(T, 1, 2)
    c, m, d = T.shape
    n_cols = 1 + d + d * (d + 1) // 2
    if not smooth or m < n_cols + 3:
        return N
    A = quadratic_design(T)
    # orthonormal basis of the design's column space: H = W W^T
    W, s, _ = np.linalg.svd(A, full_matrices=False)
    W = W * (s > 1e-10 * s[:, :1])[:, None, :]
    H = W @ np.swapaxes(W, 1, 2)
    return H @ N @ H


def local_mds(sqdist, d):
    """Classical MDS of each neighborhood's squared distances.

    Parameters
    ----------
    sqdist : (c, m, m) squared distances

    Returns
    -------
    Y : (c, m, d) local coordinates (row 0 = the centre)
    residual : (c,) relative Frobenius error of the rank-d Gram approximation,
        sqrt(sum_{j>d} l_j^2 / sum_j l_j^2) (paper Fig. 9, left)
    """
    B = -0.5 * center_gram(sqdist)
    w, Y = top_eigenpairs(B, d)
    total = np.sum(w * w, axis=1)
    tail = total - np.sum(np.maximum(w[:, :d], 0.0) ** 2, axis=1)
    residual = np.sqrt(np.maximum(tail, 0.0) / np.maximum(total, 1e-300))
    return Y, residual


def affine_kernel_basis(Y, tol=DEGENERATE_TOL):
    """Orthonormal basis of the row space of each edge matrix E_i (paper §2.4).

    With E_i = [y_j - y_i] (d x K) and V_d its top-d right singular vectors,
    L_i^T L_i = B^T (I_K - V_d V_d^T) B with B = [1, -I_K]; this is the paper's
    sum over the K - d kernel vectors w^p, without computing them.

    Parameters
    ----------
    Y : (c, K+1, d) local coordinates, centre first
    tol : float
        Singular values below tol * the largest are treated as zero; their
        directions are dropped (a degenerate neighborhood of rank < d then
        constrains fewer directions instead of inventing one).

    Returns
    -------
    basis : (c, K, d) V_d (zeroed columns where degenerate)
    rank : (c,) int64 numerical rank of each E_i
    """
    E = Y[:, 1:, :] - Y[:, :1, :]
    U, s, _ = np.linalg.svd(E, full_matrices=False)
    keep = s > tol * np.maximum(s[:, :1], 1e-300)
    U = U * keep[:, None, :]
    return U, keep.sum(axis=1).astype(np.int64)


def local_geometry(gram, members, graph, d, correction=True, smooth=False):
    """Local coordinates and affine-kernel basis of a chunk of neighborhoods.

    Parameters
    ----------
    gram : (c, m, m) centred Gram blocks
    members : (c, m) int64 neighborhood members (centre first)
    graph : scipy.sparse.csr_matrix, the proximity graph
    d : int, target dimension
    correction : bool, geodesic curvature correction (§2.3)
    smooth : bool, smooth the normal offsets used by the correction (:func:`normal_gram`)

    Returns
    -------
    dict with
        Y : (c, m, d) local MDS coordinates
        basis : (c, m-1, d) affine-kernel basis
        rank : (c,) rank of each edge matrix
        mds_residual : (c,)
        n_disconnected : (c,) pairs with no path inside P_i
    """
    T = tangent_coordinates(gram, d)
    sqdist, n_disc = local_squared_distances(
        members, gram, T, graph.indptr.astype(np.int64), graph.indices.astype(np.int64), bool(correction),
        normal_gram(gram, T, smooth and correction))
    Y, residual = local_mds(sqdist, d)
    basis, rank = affine_kernel_basis(Y)
    return {"Y": Y, "basis": basis, "rank": rank, "mds_residual": residual, "n_disconnected": n_disc}
