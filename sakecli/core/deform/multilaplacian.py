"""The quadratic form Q of a deformation (paper Eq. 2): multi-Laplacians of the samples, handles and poles."""

import numpy as np

from ..assemble import assemble_q
from ..kernels.local import ragged_edge_bases
from ..local import DEGENERATE_TOL
from .neighborhoods import handle_neighborhoods, ragged


def edge_basis(P, nb_ptr, nb_idx, max_rank=3):
    """Row-space bases U_i (K_i x r_i, zero-padded to 3 columns) of the edge matrices of ragged neighborhoods.

    U_i spans the row space of E_i = [p_j - p_i] (paper §2.4, docs/design.md: L_i^T L_i = B^T (I - U_i U_i^T) B),
    the layout :func:`sakecli.core.assemble.assemble_q` takes.  Directions whose singular value is below
    DEGENERATE_TOL x the largest, or beyond ``max_rank``, are zeroed: the basis of the embedding's local
    step (:func:`sakecli.core.kernels.local.ragged_edge_bases`).

    Parameters
    ----------
    P : (n, 3) points
    nb_ptr : (c + 1,), nb_idx : (nnz,) int64 ragged neighborhoods, centre first
    max_rank : int or (c,) ints

    Returns
    -------
    basis : (nnz - c, 3), basis_ptr : (c,), rank : (c,)
    """
    c = nb_ptr.size - 1
    basis = np.zeros((nb_idx.size - c, 3))
    basis_ptr = (nb_ptr[:-1] - np.arange(c)).astype(np.int64)
    rank = np.zeros(c, np.int64)
    # a writable copy whether max_rank is a number or an array: one compiled signature, not a read-only twin
    max_rank = np.array(np.broadcast_to(np.asarray(max_rank, np.int64), (c,)))
    ragged_edge_bases(
        np.ascontiguousarray(P, np.float64),
        np.asarray(nb_ptr, np.int64),
        np.asarray(nb_idx, np.int64),
        max_rank,
        DEGENERATE_TOL,
        basis,
        basis_ptr,
        rank,
    )
    return basis, basis_ptr, rank


def deformation_q(P, surface, handles, targets, poles=None, w_H=5.0, w_c=1.0, w_v=1.0, cache=None):
    """Q of Eq. (2): the rest shape's multi-Laplacians (:func:`rest_parts`) and the handles' (:func:`handle_parts`).

    Parameters
    ----------
    P : (n + m, 3) rest positions of the samples, then of the m inside poles
    surface : (nb_ptr, nb_idx) neighborhoods of the n samples (centre first, in sample order)
    handles : (h,) int64 handle indices (samples)
    targets : (h, 3) their target positions
    poles : list of m pole neighborhoods (global indices), optional
    w_H, w_c, w_v : weights of Eq. (2)
    cache : dict, optional, kept by a caller across targets (the same other arguments): it holds the
        rest part of Q assembled alone and the handles' neighborhoods, made on the first call, and Q is
        that part plus the handles' (without a cache all parts are assembled at once: one pass, faster for
        a single Q)

    Returns
    -------
    Q : (n + m, n + m) CSR, info : dict (sizes, ranks)
    """
    N = P.shape[0]
    if cache is None:
        parts, info = rest_parts(P, surface, handles, poles, w_H, w_v)
        h_parts, h_info = handle_parts(P, handles, targets, w_c)
        Q = _assemble(parts[:1] + h_parts + parts[1:], N)  # samples, handles, poles
    else:
        if "rest_q" not in cache:
            parts, info = rest_parts(P, surface, handles, poles, w_H, w_v)
            cache["rest_q"] = (_assemble(parts, N), info)
            cache["handle_neighborhoods"] = ragged(handle_neighborhoods(P[handles]))
        Q0, info = cache["rest_q"]
        h_parts, h_info = handle_parts(P, handles, targets, w_c, cache["handle_neighborhoods"])
        Q = (Q0 + _assemble(h_parts, N)).tocsr()
        Q.sort_indices()
    return Q, {"n_handles": handles.size, **h_info, **info, "nnz": int(Q.nnz)}


def rest_parts(P, surface, handles, poles=None, w_H=5.0, w_v=1.0):
    """The neighborhood sets of Q made from the rest shape: the samples' multi-Laplacians (w_H on the
    handles') and the poles' (w_v), in the layout of :func:`_assemble`; and a dict (n_poles, n_degenerate)."""
    nb_ptr, nb_idx = surface
    n = nb_ptr.size - 1
    w = np.ones(n)
    w[handles] = w_H
    s_basis, s_bptr, s_rank = edge_basis(P, nb_ptr, nb_idx)
    parts = [(nb_ptr, nb_idx, s_basis, s_bptr, w)]
    if poles:
        p_ptr, p_idx = ragged(poles)
        p_basis, p_bptr, _ = edge_basis(P, p_ptr, p_idx)
        parts.append((p_ptr, p_idx, p_basis, p_bptr, np.full(len(poles), float(w_v))))
    return parts, {"n_poles": len(poles) if poles else 0, "n_degenerate": int(np.sum(s_rank < 3))}


def handle_parts(P, handles, targets, w_c=1.0, neighborhoods=None):
    """The handles' neighborhood set of Q: one multi-Laplacian H_h per handle over its neighbourhood (the
    other handles, chosen from the rest positions: the same for every targets; ``neighborhoods``, ragged
    local indices, when kept) with edges from the *target* positions (weight w_c).

    Returns [part] in the layout of :func:`_assemble` and a dict (handle_neighborhood_size)."""
    h_ptr, h_local = neighborhoods if neighborhoods is not None else ragged(handle_neighborhoods(P[handles]))
    # with few handles E_h has a (nearly) trivial kernel: keep fewer directions (§4.3)
    h_rank = np.minimum(3, np.maximum(np.diff(h_ptr) - 2, 0))
    h_basis, h_bptr, _ = edge_basis(targets, h_ptr, h_local, h_rank)
    part = (h_ptr, handles[h_local], h_basis, h_bptr, np.full(handles.size, float(w_c)))
    return [part], {"handle_neighborhood_size": int(np.diff(h_ptr).max())}


def _assemble(parts, N):
    """:func:`sakecli.core.assemble.assemble_q` of several ragged neighborhood sets together."""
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
    return assemble_q(
        np.concatenate(ptrs),
        np.concatenate(idxs),
        np.concatenate(bases),
        np.concatenate(bptrs),
        N,
        np.concatenate(weights),
    )
