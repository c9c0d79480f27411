"""The compiled placement pass (core/kernels/placement.py) against the step-by-step placement and its helpers."""

import numpy as np
import pytest
import scipy.sparse as sp

from sakecli import SAKE
from sakecli.core import transform as T
from sakecli.core.kernels import local as LK
from sakecli.core.kernels import placement as PK
from sakecli.core.local import point_set_grams
from sakecli.data.generators import swiss_roll


def random_symmetric(rng, n, kind):
    if kind == "random":
        A = rng.standard_normal((n, n))
        return A + A.T
    if kind == "repeated":  # a double eigenvalue
        Q = np.linalg.qr(rng.standard_normal((n, n)))[0]
        w = np.r_[np.full(min(2, n), 3.0), np.arange(n - min(2, n))]
        return (Q * w) @ Q.T
    if kind == "diagonal":
        return np.diag(rng.standard_normal(n))
    return np.zeros((n, n))


@pytest.mark.parametrize("n", [1, 2, 3, 4])
@pytest.mark.parametrize("kind", ["random", "repeated", "diagonal", "zero"])
def test_jacobi_eigensolver_matches_lapack(n, kind):
    rng = np.random.default_rng(n)
    for _ in range(20):
        A = random_symmetric(rng, n, kind)
        w, V, S = np.empty(n), np.empty((n, n)), np.empty((n, n))
        PK.sym_eig(A, n, w, V, S)
        scale = max(np.abs(A).max(), 1e-300)
        assert np.allclose(w, np.linalg.eigvalsh(A), rtol=0, atol=1e-13 * scale)
        assert np.allclose(V.T @ V, np.eye(n), atol=1e-14)
        assert np.allclose(A @ V, V * w, atol=1e-13 * scale)


@pytest.fixture(scope="module")
def fitted():
    X, _ = swiss_roll(1600, seed=3)
    model = SAKE(n_neighbors=8, n_geodesic_neighbors=16).fit(X[:1200])
    Zu = model.embedding_[model.unique_rows_]
    return X[1200:], model.fit_points_, model.graph_, Zu, model.nbrs_, model.n_neighbors_


def step_by_step(X_new, X_train, graph, Z, nbrs, k, K, smooth=False):
    """The placement as composed from its tested steps (knn_seeds, then transform_chunk)."""
    seeds, dists = T.knn_seeds(nbrs, X_train, X_new, k)
    out = T.transform_chunk(X_new, X_train, graph, Z, seeds, dists, K, 2, True, True, smooth)
    out["seed_nodes"], out["seed_dists"] = seeds, dists
    return out


@pytest.mark.parametrize("K,smooth", [(8, False), (16, False), (16, True)])
def test_compiled_placement_matches_the_step_by_step_one(fitted, K, smooth):
    X_new, X_train, graph, Z, nbrs, k = fitted
    want = step_by_step(X_new, X_train, graph, Z, nbrs, k, K, smooth)
    got = T.place_chunk(X_new, X_train, graph, Z, nbrs, k, K, 2, True, True, smooth)
    for key in ("seed_nodes", "neighbors", "n_disconnected", "snapped"):
        assert np.array_equal(got[key], want[key]), key
    # numpy's einsum adds the squared differences in an order of its own (D = 3: (x0 + x2) + x1)
    assert np.allclose(got["seed_dists"], want["seed_dists"], rtol=1e-15, atol=0)
    assert np.allclose(got["weights"], want["weights"], rtol=1e-9, atol=1e-11)
    # residual^2 = (energy - kept) / energy: equal to rounding of the energy
    assert np.allclose(got["mds_residual"] ** 2, want["mds_residual"] ** 2, rtol=0, atol=1e-13)
    assert np.max(np.abs(got["Z"] - want["Z"])) <= 1e-12 * np.ptp(Z, axis=0).max()


def test_compiled_placement_is_the_same_bits_in_any_order_and_call(fitted):
    # the search scratch is kept between calls (stamps, nothing cleared) and the rows are reordered in space
    X_new, X_train, graph, Z, nbrs, k = fitted
    once = T.place_chunk(X_new, X_train, graph, Z, nbrs, k, 16, 2)
    perm = np.random.default_rng(0).permutation(X_new.shape[0])
    again = T.place_chunk(X_new[perm], X_train, graph, Z, nbrs, k, 16, 2)
    parts = [T.place_chunk(X_new[a : a + 37], X_train, graph, Z, nbrs, k, 16, 2) for a in range(0, len(X_new), 37)]
    for key in once:
        assert np.array_equal(again[key], once[key][perm]), key
        assert np.array_equal(np.concatenate([p[key] for p in parts]), once[key]), key


def test_compiled_placement_of_a_point_that_reaches_fewer_than_K_training_points():
    # two components of 5 and 40 points: a new point beside the small one reaches 5 < K, its neighbours repeat
    rng = np.random.default_rng(1)
    small = np.c_[rng.uniform(0, 1, (5, 2)), np.zeros(5)] + [10, 0, 0]
    large = np.c_[rng.uniform(0, 3, (40, 2)), np.zeros(40)]
    X_train = np.concatenate([small, large])
    D = np.linalg.norm(X_train[:, None] - X_train[None], axis=2)
    comp = np.r_[np.zeros(5), np.ones(40)]
    near = (D < 1.2) & (comp[:, None] == comp[None]) & (D > 0)
    graph = sp.csr_matrix(np.where(near, D, 0.0))
    Z = X_train[:, :2].copy()
    from sklearn.neighbors import NearestNeighbors

    nbrs = NearestNeighbors().fit(X_train)
    X_new = np.array([[10.5, 0.5, 0.01], [1.5, 1.5, 0.02]])
    want = step_by_step(X_new, X_train, graph, Z, nbrs, 3, 8)
    got = T.place_chunk(X_new, X_train, graph, Z, nbrs, 3, 8, 2)
    for key in ("seed_nodes", "neighbors", "n_disconnected", "snapped"):
        assert np.array_equal(got[key], want[key]), key
    assert np.allclose(got["Z"], want["Z"], atol=1e-12)


def neighbourhoods(fitted, K=16):
    X_new, X_train, graph, Z, nbrs, k = fitted
    seeds, dists = T.knn_seeds(nbrs, X_train, X_new, k)
    index = T.new_point_neighborhoods(graph, seeds, dists, K)
    gram = point_set_grams(np.concatenate([X_new[:, None], X_train[index]], axis=1))
    return X_new, X_train, graph, seeds, index, gram


def test_seeds_gram_and_adjacency_match_the_numpy_steps(fitted):
    X_new, X_train, graph, seeds, index, gram = neighbourhoods(fitted)
    nbrs, k = fitted[4], fitted[5]
    cand = nbrs.kneighbors(X_new, k, return_distance=False)
    ref_seeds, ref_dists = T.knn_seeds(nbrs, X_train, X_new, k)
    indptr, indices, _ = T.graph_arrays(graph)
    stamp, pos = np.full(X_train.shape[0], -1, np.int64), np.empty(X_train.shape[0], np.int64)
    for i in range(X_new.shape[0]):
        s, dd = np.empty(k, np.int64), np.empty(k)
        PK.exact_seeds(X_new[i], cand[i].astype(np.int64), X_train, s, dd)
        assert np.array_equal(s, ref_seeds[i]) and np.allclose(dd, ref_dists[i], rtol=1e-15, atol=0)
        g, P = np.empty((17, 17)), np.empty((17, 3))
        PK.neighborhood_gram(X_new[i], X_train, index[i], P, g)
        assert np.allclose(g, gram[i], rtol=0, atol=1e-13 * np.abs(gram[i]).max())
        want, got = np.empty((17, 17), bool), np.empty((17, 17), bool)
        LK._seeded_adjacency(index[i], seeds[i], indptr, indices, want)
        PK.seeded_adjacency(i, index[i], seeds[i], indptr, indices, got, stamp, pos)
        assert np.array_equal(got, want)
        # repeated members (a short search): a graph edge is marked at the first place of its end
        members = np.r_[-1, index[i][:13], np.repeat(index[i][0], 3)]
        PK.seeded_adjacency(X_new.shape[0] + i, members[1:], seeds[i], indptr, indices, got, stamp, pos)
        edges = graph.tolil().rows
        first = {v: a for a, v in reversed(list(enumerate(members)))}
        for a in range(1, 17):
            assert {b for b in range(1, 17) if got[a, b]} == {first[u] for u in edges[members[a]] if u in first}
            assert got[0, a] == (members[a] in seeds[i])


def test_tangent_mds_and_affine_weights_match_the_fit_helpers(fitted):
    X_new, X_train, graph, seeds, index, gram = neighbourhoods(fitted)
    indptr, indices, _ = T.graph_arrays(graph)
    m, d = 17, 2
    for i in range(X_new.shape[0]):
        T_ref, T_new = np.empty((m, d)), np.empty((m, d))
        LK._tangent(gram[i], d, T_ref)
        PK.tangent_coordinates(
            gram[i],
            d,
            T_new,
            np.empty((m, m)),
            np.empty(m),
            np.empty((3, 3)),
            np.empty(3),
            np.empty((3, 3)),
            np.empty((3, 3)),
        )
        scale = np.abs(gram[i]).max()
        assert np.allclose(T_new @ T_new.T, T_ref @ T_ref.T, rtol=0, atol=1e-12 * scale)
        adj = np.empty((m, m), bool)
        LK._seeded_adjacency(index[i], seeds[i], indptr, indices, adj)
        S = np.empty((m, m))
        LK._neighborhood_sqdist(gram[i], adj, d, True, False, S, T_ref)
        Y_ref, Y_new = np.empty((m, d)), np.empty((m, d))
        r_ref = LK._local_mds(S.copy(), d, Y_ref, T_ref)
        r_new = PK.local_mds(
            S,
            d,
            Y_new,
            T_ref,
            np.empty((m, m)),
            np.empty(d),
            np.empty((m, d)),
            np.empty((m, d)),
            np.empty((m, d)),
            np.empty((d, d)),
            np.empty(d),
            np.empty((d, d)),
            np.empty((d, d)),
        )
        assert np.allclose(Y_new @ Y_new.T, Y_ref @ Y_ref.T, rtol=0, atol=1e-11 * np.abs(S).max())
        assert abs(r_new**2 - r_ref**2) <= 1e-13
        w_ref, w_new = np.empty(m - 1), np.empty(m - 1)
        LK._affine_weights(Y_ref, w_ref)
        PK.affine_weights(
            Y_ref,
            w_new,
            np.empty((m - 1, d)),
            np.empty((d, d)),
            np.empty(d),
            np.empty((d, d)),
            np.empty((d, d)),
            np.empty(d),
            np.empty(d),
        )
        assert np.allclose(w_new, w_ref, rtol=1e-10, atol=1e-12)


def test_spatial_order_is_a_permutation():
    X = np.random.default_rng(0).standard_normal((500, 3))
    for rows in (X, X[:1], X[:, :1], np.repeat(X[:5], 3, axis=0), np.random.default_rng(1).standard_normal((50, 40))):
        order = T.spatial_order(rows)
        assert np.array_equal(np.sort(order), np.arange(rows.shape[0]))
