"""Invariants of the math: neighborhoods, local geometry, affine kernels, Q."""

import numpy as np
import pytest
from scipy.sparse.csgraph import dijkstra

from sakecli.core import graph as g
from sakecli.core import local as lo
from sakecli.core import steps
from sakecli.core.assemble import assemble_q
from sakecli.data.generators import flat_patch, swiss_roll


def _build(X, k, K, d=2, correction=True):
    gr = steps.step_graph(X, k)
    nb = steps.step_neighborhoods(gr["graph"], K)
    loc = steps.step_local(X[gr["unique_rows"]], nb["index"], gr["graph"], d, correction)
    return gr, nb, loc


def _block(basis):
    """L_i^T L_i = B^T (I - U U^T) B for one neighborhood (U: K x d)."""
    K = basis.shape[0]
    B = np.hstack([np.ones((K, 1)), -np.eye(K)])
    return B.T @ (np.eye(K) - basis @ basis.T) @ B


def test_bounded_dijkstra_matches_full_dijkstra():
    X, _ = swiss_roll(400, seed=3)
    gr = steps.step_graph(X, 8)
    K = 20
    nb = steps.step_neighborhoods(gr["graph"], K)
    full = dijkstra(gr["graph"], directed=False)
    assert np.all(nb["index"][:, 0] == np.arange(400))
    expected = np.sort(full, axis=1)[:, : K + 1]
    np.testing.assert_allclose(nb["distance"], expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.take_along_axis(full, nb["index"], 1), nb["distance"], atol=1e-12)


def test_affine_kernel_invariants_on_curved_data():
    X, _ = swiss_roll(500, seed=1)
    _, nb, loc = _build(X, 10, 20)
    for i in range(0, 500, 7):
        M = _block(loc["basis"][i])
        Y = loc["Y"][i]
        # L_i Y_i = 0  <=>  Y^T M Y = 0 (M is PSD)
        assert np.abs(M @ Y).max() < 1e-9 * np.abs(Y).max()
        assert np.abs(M @ np.ones(21)).max() < 1e-12
        w = np.linalg.eigvalsh(M)
        assert np.sum(w < 1e-10) == 3  # ker L_i^T L_i = affine functions, dimension d + 1
        assert w[3] > 1e-6


def test_q_annihilates_constants_and_is_psd():
    X, _ = swiss_roll(300, seed=2)
    _, nb, loc = _build(X, 10, 16)
    Q = steps.step_assemble(nb["index"], loc["basis"])
    assert abs(Q - Q.T).max() < 1e-12
    assert np.abs(Q @ np.ones(300)).max() < 1e-12
    assert np.linalg.eigvalsh(Q.toarray()).min() > -1e-10


def test_assembly_equals_sum_of_selected_blocks():
    X, _ = swiss_roll(120, seed=4)
    _, nb, loc = _build(X, 8, 12)
    Q = steps.step_assemble(nb["index"], loc["basis"]).toarray()
    dense = np.zeros((120, 120))
    for i, members in enumerate(nb["index"]):
        dense[np.ix_(members, members)] += _block(loc["basis"][i])
    np.testing.assert_allclose(Q, dense, atol=1e-12)


def test_weighted_ragged_assembly():
    rng = np.random.default_rng(0)
    n = 30
    sizes = [5, 7, 4]
    members = [rng.choice(n, s, replace=False) for s in sizes]
    bases = [np.linalg.qr(rng.standard_normal((s - 1, 2)))[0] for s in sizes]
    weight = np.array([1.0, 5.0, 0.5])
    nb_ptr = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    basis_ptr = np.concatenate([[0], np.cumsum([s - 1 for s in sizes])[:-1]]).astype(np.int64)
    Q = assemble_q(nb_ptr, np.concatenate(members).astype(np.int64), np.vstack(bases), basis_ptr, n, weight)
    dense = np.zeros((n, n))
    for mem, U, w in zip(members, bases, weight):
        dense[np.ix_(mem, mem)] += w * _block(U)
    np.testing.assert_allclose(Q.toarray(), dense, atol=1e-12)


@pytest.mark.parametrize("k,K", [(8, 16), (10, 20), (8, 24), (15, 30)])
def test_correction_is_exact_on_flat_patch_for_every_pair(k, K):
    X, U = flat_patch(600, seed=5)
    gr = steps.step_graph(X, k)
    nb = steps.step_neighborhoods(gr["graph"], K)
    members = nb["index"]
    gram = lo.gram_blocks(X, members)
    from sakecli.core.kernels.local import local_squared_distances

    G = gr["graph"]
    args = (members, gram, G.indptr.astype(np.int64), G.indices.astype(np.int64), 2)
    sq, _ = local_squared_distances(*args, True, False)
    P = U[members]
    true = np.sum((P[:, :, None, :] - P[:, None, :, :]) ** 2, axis=-1)
    np.testing.assert_allclose(sq, true, rtol=1e-9, atol=1e-12)
    # smoothing the normal offsets changes nothing on flat data
    smooth, _ = local_squared_distances(*args, True, True)
    np.testing.assert_allclose(smooth, true, rtol=1e-9, atol=1e-12)
    # the uncorrected graph distances overestimate
    raw, _ = local_squared_distances(*args, False, False)
    assert (raw - true).max() > 1e-4


def test_merge_duplicates_maps_every_row():
    X = np.array([[0.0, 1], [2, 3], [0, 1], [4, 5], [2, 3]])
    rows, inverse = g.merge_duplicates(X)
    assert rows.tolist() == [0, 1, 3]
    np.testing.assert_array_equal(X[rows][inverse], X)


def test_degenerate_neighborhood_basis_has_no_nan():
    # all neighbours on a line: rank 1 < d = 2
    from sakecli.core.kernels.local import _edge_basis

    Y = np.zeros((6, 2))
    Y[:, 0] = np.arange(6)
    basis = np.empty((5, 2))
    assert _edge_basis(Y, 1e-8, basis, 2) == 1
    assert np.isfinite(basis).all()
    assert abs(np.linalg.norm(basis[:, 0]) - 1) < 1e-12 and np.all(basis[:, 1] == 0)


def test_ragged_edge_bases_span_the_edge_rows_with_the_rank_cap():
    # the deformation's bases come from the local step's kernel: an SVD oracle on ragged neighborhoods of
    # sizes 2..9, one flat (rank 2 in 3-D) and rank caps below the true rank
    from sakecli.core.deform.multilaplacian import edge_basis

    rng = np.random.default_rng(3)
    P = rng.standard_normal((60, 3))
    P[50:] *= np.array([1.0, 1.0, 0.0])  # a flat patch: no third direction
    lists = [
        np.r_[i, rng.choice(np.delete(np.arange(60), i), s - 1, replace=False)]
        for i, s in zip(range(40), rng.integers(2, 10, 40))
    ] + [np.arange(50, 58)]
    ptr = np.r_[0, np.cumsum([len(a) for a in lists])].astype(np.int64)
    idx = np.concatenate(lists).astype(np.int64)
    cap = rng.integers(1, 4, len(lists))
    basis, bptr, rank = edge_basis(P, ptr, idx, cap)
    for i, members in enumerate(lists):
        E = P[members[1:]] - P[members[0]]
        U, sv, _ = np.linalg.svd(E, full_matrices=False)
        r = min(int(np.sum(sv > 1e-8 * sv[0])), cap[i])
        assert rank[i] == r, i
        Ui = basis[bptr[i] : bptr[i] + len(members) - 1]
        np.testing.assert_allclose(Ui @ Ui.T, U[:, :r] @ U[:, :r].T, atol=1e-10)
    assert rank[-1] == min(2, cap[-1])


def test_shortest_per_row_matches_a_dense_sort():
    import scipy.sparse as sp

    from sakecli.core.precomputed import shortest_per_row

    rng = np.random.default_rng(0)
    A = sp.random(30, 40, density=0.2, random_state=1, format="csr")
    A.data = rng.permutation(np.repeat(rng.uniform(1, 2, A.nnz // 2 + 1), 2)[: A.nnz])  # ties
    cols, vals = shortest_per_row(A, 4)
    dense = np.where(A.toarray() > 0, A.toarray(), np.inf)
    for r in range(30):
        count = min(4, A.indptr[r + 1] - A.indptr[r])
        order = np.argsort(dense[r], kind="stable")[:count]  # ties: lower column first, as stored (sorted)
        assert list(cols[r, :count]) == list(order) and np.all(cols[r, count:] == -1)
        assert np.array_equal(vals[r, :count], dense[r, order]) and np.all(np.isinf(vals[r, count:]))
