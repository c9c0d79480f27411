"""Local geometry of every neighborhood (paper §2.3–2.4).

Everything here depends on X only through the Gram block of each centred
neighborhood P_i, so the cost per neighborhood does not grow with D once the
block is formed (docs/design.md).
"""

import numpy as np

from .local_kernels import local_geometry_kernel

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


def centred_gram(X, block_bytes=8 << 20):
    """X X^T of the centred points in float64, without copying X whole.

    Accumulated over column blocks of about ``block_bytes`` so that X (float32
    for images) is never upcast in one piece; each block is transposed into a
    contiguous (columns x n) array, which BLAS multiplies ~10x faster than
    X[:, a:b] @ X[:, a:b].T (221 x 831744 images: 16 s -> 1.3 s).

    Parameters
    ----------
    X : (n, D) array

    Returns
    -------
    (n, n) float64
    """
    n = X.shape[0]
    gram = np.zeros((n, n))
    step = max(1, (block_bytes // 8) // max(n, 1))
    for a in range(0, X.shape[1], step):
        block = np.array(X[:, a:a + step].T, dtype=np.float64, order="C")
        block -= block.mean(axis=1, keepdims=True)
        gram += block.T @ block
    return gram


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


def local_geometry(gram, members, graph, d, correction=True, smooth=False, tol=DEGENERATE_TOL):
    """Local coordinates and affine-kernel basis of a chunk of neighborhoods.

    For each neighborhood P_i: PCA tangent plane, shortest paths inside the
    induced subgraph with the geodesic curvature correction (§2.3; exact on
    flat data, see local_kernels._corrected_length), classical MDS into R^d, and an
    orthonormal basis V_d of the row space of the edge matrix E_i (§2.4), so
    that L_i^T L_i = B^T (I_K - V_d V_d^T) B with B = [1, -I_K]: the paper's
    sum over the K - d kernel vectors w^p, without computing them.

    Parameters
    ----------
    gram : (c, m, m) centred Gram blocks
    members : (c, m) int64 neighborhood members (centre first)
    graph : scipy.sparse.csr_matrix, the proximity graph
    d : int, target dimension
    correction : bool, geodesic curvature correction (§2.3)
    smooth : bool, fit the normal offsets used by the correction with a quadratic
    tol : float, relative singular value below which an edge direction counts as missing

    Returns
    -------
    dict with
        Y : (c, m, d) local MDS coordinates
        basis : (c, m-1, d) affine-kernel basis
        rank : (c,) rank of each edge matrix
        mds_residual : (c,)
        n_disconnected : (c,) pairs with no path inside P_i
    """
    Y, basis, rank, residual, n_disc = local_geometry_kernel(
        np.ascontiguousarray(members, np.int64), np.ascontiguousarray(gram, np.float64),
        graph.indptr.astype(np.int64), graph.indices.astype(np.int64), int(d), bool(correction), bool(smooth),
        float(tol))
    return {"Y": Y, "basis": basis, "rank": rank, "mds_residual": residual, "n_disconnected": n_disc}
