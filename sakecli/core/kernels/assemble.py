"""Compiled (numba) assembly of Q = sum_i w_i S_i^T (L_i^T L_i) S_i, row by row, with no triplets.

Each kernel is a pure function over arrays, parallel over blocks of rows (``prange``)
writing disjoint outputs, so results do not depend on the number of threads.
Ties are broken by node index, so every kernel is deterministic.
"""

import numba
import numpy as np
from numba import njit, prange

from ..native import kernel


@njit(cache=True)
def _row_columns(a, nb_ptr, nb_idx, mem_ptr, mem_nb, seen, out, offset, write):
    """Distinct columns of row a of Q (the members of every neighborhood holding a), unsorted.

    ``seen`` (n,) marks columns already met in row a; with ``write`` they are
    stored at out[offset:]. Returns their number.
    """
    count = 0
    for t in range(mem_ptr[a], mem_ptr[a + 1]):
        i = mem_nb[t]
        for s in range(nb_ptr[i], nb_ptr[i + 1]):
            b = nb_idx[s]
            if seen[b] != a:
                seen[b] = a
                if write:
                    out[offset + count] = b
                count += 1
    return count


@kernel(parallel=True)
def _pattern_counts(nb_ptr, nb_idx, mem_ptr, mem_nb, n_blocks):
    """Number of distinct columns of each row of Q (points sharing a neighborhood with it)."""
    n = mem_ptr.size - 1
    counts = np.zeros(n, np.int64)
    block = (n + n_blocks - 1) // n_blocks
    for blk in prange(n_blocks):
        seen = np.full(n, -1, np.int64)  # == a when column already counted in row a
        for a in range(blk * block, min(n, (blk + 1) * block)):
            counts[a] = _row_columns(a, nb_ptr, nb_idx, mem_ptr, mem_nb, seen, counts, 0, False)
    return counts


@kernel(parallel=True)
def _fill_rows(
    nb_ptr, nb_idx, basis, basis_ptr, ones_proj, weight, mem_ptr, mem_nb, mem_pos, indptr, indices, data, n_blocks
):
    """Columns (sorted) and values of every row of Q; each row is written by one thread."""
    n = mem_ptr.size - 1
    d = basis.shape[1]
    block = (n + n_blocks - 1) // n_blocks
    for blk in prange(n_blocks):
        seen = np.full(n, -1, np.int64)
        where = np.empty(n, np.int64)  # column -> position in the row being built
        for a in range(blk * block, min(n, (blk + 1) * block)):
            start = indptr[a]
            ncol = _row_columns(a, nb_ptr, nb_idx, mem_ptr, mem_nb, seen, indices, start, True)
            cols = indices[start : start + ncol]
            cols.sort()
            for r in range(ncol):
                where[cols[r]] = start + r
                data[start + r] = 0.0
            # add row p of w_i * B^T (I - U U^T) B for each neighborhood i holding a
            for t in range(mem_ptr[a], mem_ptr[a + 1]):
                i = mem_nb[t]
                p = mem_pos[t]
                size = nb_ptr[i + 1] - nb_ptr[i]
                kk = size - 1
                u0 = basis_ptr[i]
                wt = weight[i]
                for q in range(size):
                    if p == 0 and q == 0:
                        val = kk
                        for c in range(d):
                            val -= ones_proj[i, c] * ones_proj[i, c]
                    elif p == 0 or q == 0:
                        j = q - 1 if p == 0 else p - 1
                        val = 1.0
                        for c in range(d):
                            val -= basis[u0 + j, c] * ones_proj[i, c]
                        val = -val
                    else:
                        j = p - 1
                        l = q - 1
                        val = 1.0 if j == l else 0.0
                        for c in range(d):
                            val -= basis[u0 + j, c] * basis[u0 + l, c]
                    data[where[nb_idx[nb_ptr[i] + q]]] += wt * val


@kernel(parallel=True)
def _ones_projection(nb_ptr, basis, basis_ptr):
    """U_i^T 1 for every neighborhood (N x d)."""
    N = nb_ptr.size - 1
    d = basis.shape[1]
    out = np.zeros((N, d))
    for i in prange(N):
        for j in range(nb_ptr[i + 1] - nb_ptr[i] - 1):
            for c in range(d):
                out[i, c] += basis[basis_ptr[i] + j, c]
    return out


def assemble_rows(nb_ptr, nb_idx, basis, basis_ptr, weight, n):
    """CSR arrays of Q = sum_i w_i S_i^T B^T (I - U_i U_i^T) B S_i.

    Neighborhood i has members ``nb_idx[nb_ptr[i]:nb_ptr[i+1]]`` (its centre
    first) and an orthonormal basis ``basis[basis_ptr[i]:basis_ptr[i]+K_i]``
    (K_i x d) of the row space of its edge matrix E_i.  Each row of Q is built
    by one thread from the neighborhoods that contain it, so no triplet list
    is ever held.
    """
    mem_idx = nb_idx
    owner = np.repeat(np.arange(nb_ptr.size - 1, dtype=np.int64), np.diff(nb_ptr))
    local_pos = np.arange(nb_idx.size, dtype=np.int64) - nb_ptr[owner]
    order = np.argsort(mem_idx, kind="stable")
    mem_nb = owner[order]
    mem_pos = local_pos[order]
    mem_ptr = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(mem_idx, minlength=n), out=mem_ptr[1:])
    del owner, local_pos, order
    n_blocks = max(1, min(n, 4 * numba.get_num_threads()))
    counts = _pattern_counts(nb_ptr, nb_idx, mem_ptr, mem_nb, n_blocks)
    indptr = np.zeros(n + 1, np.int64)
    np.cumsum(counts, out=indptr[1:])
    indices = np.empty(indptr[-1], np.int64)
    data = np.empty(indptr[-1])
    _fill_rows(
        nb_ptr,
        nb_idx,
        basis,
        basis_ptr,
        _ones_projection(nb_ptr, basis, basis_ptr),
        weight,
        mem_ptr,
        mem_nb,
        mem_pos,
        indptr,
        indices,
        data,
        n_blocks,
    )
    return indptr, indices, data
