"""Global quadratic form Q = sum_i S_i^T L_i^T L_i S_i (paper §2.5, Eq. 2)."""

import numpy as np
import scipy.sparse as sp

from .kernels.assemble import assemble_rows


def regular_layout(index, basis):
    """Ragged layout of n neighborhoods that all have K+1 members.

    Parameters
    ----------
    index : (n, K+1) int64, centre first
    basis : (n, K, d)

    Returns
    -------
    nb_ptr, nb_idx, basis_flat, basis_ptr
    """
    n, m = index.shape
    nb_ptr = np.arange(0, n * m + 1, m, dtype=np.int64)
    basis_ptr = np.arange(0, n * (m - 1) + 1, m - 1, dtype=np.int64)[:n]
    return (
        nb_ptr,
        np.ascontiguousarray(index.ravel(), dtype=np.int64),
        np.ascontiguousarray(basis.reshape(-1, basis.shape[2]), dtype=np.float64),
        basis_ptr,
    )


def assemble_q(nb_ptr, nb_idx, basis, basis_ptr, n, weight=None):
    """Sparse SPSD Q from neighborhoods of any size.

    Parameters
    ----------
    nb_ptr : (N+1,) int64
        Neighborhood i has members nb_idx[nb_ptr[i]:nb_ptr[i+1]], centre first.
    nb_idx : (nnz,) int64
    basis : (nnz - N, d) float64
        Row-space basis of each neighborhood's edge matrix (one row per non-centre member).
    basis_ptr : (N,) int64
        First basis row of each neighborhood.
    n : int
        Number of points (Q is n x n).
    weight : (N,) float64, optional
        Per-neighborhood weight (w_H, w_v ... of Eq. 2); 1 by default.

    Returns
    -------
    Q : (n, n) scipy.sparse.csr_matrix with sorted indices.
    """
    if weight is None:
        weight = np.ones(nb_ptr.size - 1)
    indptr, indices, data = assemble_rows(nb_ptr, nb_idx, basis, basis_ptr, np.asarray(weight, np.float64), n)
    # 32-bit indices where they fit: faster factorization and products
    itype = np.int32 if indices.size < 2**31 - 1 else np.int64
    Q = sp.csr_matrix((data, indices.astype(itype), indptr.astype(itype)), shape=(n, n))
    Q.has_sorted_indices = True
    return Q


def local_variance_form(index):
    """N = sum_i S_i^T B^T B S_i, the summed squared edge lengths of every neighborhood's star.

    z^T N z = sum_i sum_{j in N(i)} |z_j - z_i|^2: the graph Laplacian of the
    centre-member pairs (a pair found in both directions counts twice).  As the
    normalization of Q v = lambda N v it gives every affine function the same
    quotient, about the squared error floor of the local unfoldings, whatever
    the length of its axis, while a non-affine mode of wavelength L gets about
    (l / L)^2 (l the neighborhood size); with N = I the quotient of an affine
    function along an axis of length L falls like 1 / L^2, so on long, thin
    manifolds the short axis sorts above the long axis' harmonics (Goldberg et
    al. 2008, "the price of normalization").  Its sparsity is within Q's.

    Parameters
    ----------
    index : (n, K+1) int neighborhoods, centre first

    Returns
    -------
    (n, n) scipy.sparse.csr_matrix, symmetric positive semi-definite, N 1 = 0.
    """
    n, m = index.shape
    centres = np.repeat(np.arange(n), m - 1)
    W = sp.csr_matrix((np.ones(centres.size), (centres, np.asarray(index[:, 1:]).ravel())), shape=(n, n))
    W = (W + W.T).tocsr()
    N = (sp.diags(np.asarray(W.sum(axis=1)).ravel()) - W).tocsr()
    N.sort_indices()
    return N
