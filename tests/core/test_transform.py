"""Out-of-sample extension: SAKE.transform, core.transform and `sake transform`."""

import h5py
import numpy as np
import pytest
import scipy.sparse as sp
from sklearn.metrics import pairwise_distances
from sklearn.neighbors import NearestNeighbors

from sakecli import SAKE
from sakecli.core.quality import affine_error
from sakecli.core.transform import (
    affine_placement,
    augmented_graph,
    knn_seeds,
    new_point_neighborhoods,
    seeded_dijkstra,
    transform_chunk,
    transform_points,
)
from sakecli.data.generators import flat_patch, swiss_roll


def split(n, fraction=0.1, seed=0):
    """Seeded (train, test) index split with ``fraction`` of the points held out."""
    perm = np.random.default_rng(seed).permutation(n)
    n_test = int(round(fraction * n))
    return np.sort(perm[n_test:]), np.sort(perm[:n_test])


def training_frame_error(Z_train, U_train, Z_new, U_new):
    """affine_error of new points in the affine frame fitted (truth <- Z) on the training points."""
    A = np.column_stack([Z_train, np.ones(len(Z_train))])
    B = np.linalg.lstsq(A, U_train, rcond=None)[0]
    pred = np.column_stack([Z_new, np.ones(len(Z_new))]) @ B
    return float(np.linalg.norm(pred - U_new) / np.linalg.norm(U_new - U_new.mean(axis=0)))


@pytest.fixture(scope="module")
def roll_split():
    X, U = swiss_roll(2000, seed=0)
    train, test = split(2000)
    model = SAKE(n_neighbors=10, n_geodesic_neighbors=20).fit(X[train])
    return X, U, train, test, model


def test_transform_of_training_points_reproduces_their_embedding(roll_split):
    X, _, train, _, model = roll_split
    Z = model.transform(X[train])
    diameter = np.linalg.norm(np.ptp(model.embedding_, axis=0))
    assert np.max(np.linalg.norm(Z - model.embedding_, axis=1)) <= 1e-6 * diameter


def test_training_points_placed_as_new_points_land_on_their_embedding(roll_split):
    # without the exact-match rule each training point is unfolded with its own neighborhood
    # and placed like any new point: the placement itself is accurate
    X, _, train, _, model = roll_split
    Zu = model.embedding_[model.unique_rows_]
    res = transform_points(
        model.fit_points_,
        model.fit_points_,
        model.graph_,
        Zu,
        model.nbrs_,
        model.n_neighbors_,
        model.n_geodesic_neighbors_,
        2,
        snap=False,
    )
    diameter = np.linalg.norm(np.ptp(Zu, axis=0))
    err = np.linalg.norm(res["Z"] - Zu, axis=1) / diameter
    assert not res["snapped"].any()
    assert np.median(err) <= 2e-3 and np.max(err) <= 2e-2


def test_held_out_swiss_roll_lands_near_truth(roll_split):
    X, U, train, test, model = roll_split
    Z_new = model.transform(X[test])
    assert Z_new.shape == (len(test), 2)
    err = training_frame_error(model.embedding_, U[train], Z_new, U[test])
    assert err <= 1e-2
    # no worse than the training points themselves, measured the same way
    assert err <= 1.5 * training_frame_error(model.embedding_, U[train], model.embedding_, U[train])


def test_held_out_points_of_a_flat_patch_are_placed_exactly():
    X, U = flat_patch(1000, seed=1)
    train, test = split(1000)
    model = SAKE(n_neighbors=8, n_geodesic_neighbors=16).fit(X[train])
    Z_new = model.transform(X[test])
    assert training_frame_error(model.embedding_, U[train], Z_new, U[test]) <= 1e-8


def test_duplicates_and_order_and_chunks():
    X, _ = swiss_roll(600, seed=2)
    Xd = np.vstack([X, X[:50]])
    model = SAKE(n_neighbors=10, n_geodesic_neighbors=20, chunk_size=128).fit(Xd)
    assert np.array_equal(model.transform(Xd), model.embedding_)
    new, _ = swiss_roll(300, seed=3)
    Z = model.transform(new)
    order = np.random.default_rng(0).permutation(300)
    assert np.allclose(model.transform(new[order]), Z[order], rtol=0, atol=1e-12)
    assert np.allclose(model.transform(new[:7]), Z[:7], rtol=0, atol=1e-12)


def test_transform_checks_its_input():
    X, _ = swiss_roll(400, seed=4)
    model = SAKE(n_neighbors=10, n_geodesic_neighbors=20).fit(X)
    with pytest.raises(ValueError, match="features"):
        model.transform(X[:, :2])
    with pytest.raises(ValueError):
        model.transform(np.full((3, 3), np.nan))
    with pytest.raises(Exception, match="not fitted"):
        SAKE().transform(X)


def test_seeded_dijkstra_matches_dijkstra_on_the_augmented_graph():
    from scipy.sparse.csgraph import dijkstra

    rng = np.random.default_rng(5)
    X = rng.uniform(size=(300, 2))
    model = SAKE(n_neighbors=6, n_geodesic_neighbors=12).fit(np.column_stack([X, np.zeros(300)]))
    G = model.graph_
    new = rng.uniform(size=(5, 2))
    nn = NearestNeighbors(n_neighbors=6).fit(X)
    dist, ind = nn.kneighbors(new)
    index, d, count = seeded_dijkstra(
        G.indptr.astype(np.int64), G.indices.astype(np.int64), G.data, ind.astype(np.int64), dist, 12
    )
    assert np.all(count == 12)
    # reference: Dijkstra from each new node on the graph with only that node's edges added
    for i in range(5):
        A = augmented_graph(G, ind[i : i + 1].astype(np.int64), dist[i : i + 1])
        ref = dijkstra(A, indices=300)[:300]
        assert np.allclose(d[i], np.sort(ref)[:12])
        assert np.allclose(ref[index[i]], d[i])


def test_affine_placement_is_the_minimum_norm_affine_combination():
    rng = np.random.default_rng(6)
    Y = rng.standard_normal((4, 9, 2))
    Zn = rng.standard_normal((4, 8, 3))
    Z, w = affine_placement(Y, Zn)
    assert np.allclose(w.sum(axis=1), 1.0)
    assert np.allclose(np.einsum("ck,ckd->cd", w, Y[:, 1:]), Y[:, 0])
    # an exactly affine relation y -> z is reproduced at the centre
    A, b = rng.standard_normal((2, 3)), rng.standard_normal(3)
    Z, _ = affine_placement(Y, Y[:, 1:] @ A + b)
    assert np.allclose(Z, Y[:, 0] @ A + b)


@pytest.mark.parametrize("smooth", [False, True])
def test_fused_placement_matches_the_composed_steps(roll_split, smooth):
    # oracle: the new points joined to the training graph (augmented_graph), each neighbourhood unfolded by
    # the fit's own local step, then the least-squares affine placement -- three separately tested pieces
    from sakecli.core.local import gram_blocks, local_geometry

    X, _, train, test, model = roll_split
    Xt, G = model.fit_points_, model.graph_
    Zu = model.embedding_[model.unique_rows_]
    k, K = model.n_neighbors_, model.n_geodesic_neighbors_
    seeds, dists = knn_seeds(model.nbrs_, Xt, X[test], k)
    out = transform_chunk(X[test], Xt, G, Zu, seeds, dists, K, 2, smooth=smooth)
    index = new_point_neighborhoods(G, seeds, dists, K)
    m, c = Xt.shape[0], len(test)
    members = np.concatenate([np.arange(m, m + c)[:, None], index], axis=1)
    X_aug = np.concatenate([Xt, X[test]])
    loc = local_geometry(gram_blocks(X_aug, members), members, augmented_graph(G, seeds, dists), 2, True, smooth)
    Z_ref, w_ref = affine_placement(loc["Y"], Zu[index])
    assert np.array_equal(out["neighbors"], index)
    assert np.array_equal(out["n_disconnected"], loc["n_disconnected"])
    assert np.allclose(out["mds_residual"], loc["mds_residual"], rtol=1e-9, atol=1e-14)
    assert np.allclose(out["weights"], w_ref, rtol=1e-7, atol=1e-9)
    scale = np.ptp(Zu, axis=0).max()
    assert np.max(np.abs(out["Z"] - Z_ref)) <= 1e-9 * scale


def test_precomputed_graph_fit_and_transform():
    from sklearn.neighbors import kneighbors_graph

    X, U = flat_patch(1000, seed=7)
    train, test = split(1000)
    A = kneighbors_graph(X[train], 10, mode="distance")
    model = SAKE(n_geodesic_neighbors=20, metric="precomputed").fit(A)
    # graph distances only, no curvature correction: affine-correct to a few percent
    assert affine_error(model.embedding_, U[train]) <= 0.15
    nn = NearestNeighbors(n_neighbors=10).fit(X[train])
    Z_new = model.transform(nn.kneighbors_graph(X[test], mode="distance"))
    assert training_frame_error(model.embedding_, U[train], Z_new, U[test]) <= 0.15
    # a dense matrix of all pairwise distances, cut to the same 10 nearest: the same embedding (up to the
    # rounding of the distances, measured 5e-13)
    dense = SAKE(n_neighbors=10, n_geodesic_neighbors=20, metric="precomputed").fit(pairwise_distances(X[train]))
    np.testing.assert_allclose(dense.embedding_, model.embedding_, rtol=0, atol=1e-9)
    with pytest.raises(ValueError, match="square"):
        SAKE(metric="precomputed").fit(sp.csr_matrix(np.ones((5, 4))))


def test_cli_transform(write_config, sake, tmp_path):
    X, U = swiss_roll(1000, seed=0)
    train, test = split(1000)
    data = tmp_path / "train.h5"
    with h5py.File(data, "w") as f:
        f["X"] = X[train]
        f["U"] = U[train]
    new = tmp_path / "new.h5"
    with h5py.File(new, "w") as f:
        f["X"] = X[test]
        f["U"] = U[test]
    cfg = write_config({"data": {"path": str(data)}, "graph": {"k": 10}, "neighborhoods": {"K": 20}})
    out = tmp_path / "out.h5"
    missing = sake("transform", cfg, "--data", new, "-o", out)
    assert missing.exit_code == 2 and "sake run" in missing.output
    assert sake("run", cfg, "-q").exit_code == 0
    result = sake("transform", cfg, "--data", new, "-o", out)
    assert result.exit_code == 0, result.output
    assert "affine_error" in result.output
    with h5py.File(out, "r") as f:
        Z = f["Z"][()]
        assert f.attrs["_stage"] == "transform"
        assert f.attrs["affine_error_training_frame"] <= 1e-2
    with h5py.File(tmp_path / "run" / "embedding.h5", "r") as f:
        Z_train = f["Z"][()]
    assert training_frame_error(Z_train, U[train], Z, U[test]) <= 1e-2
    # the training points themselves get their own coordinates
    np.save(tmp_path / "same.npy", X[train])
    assert sake("transform", cfg, "--data", tmp_path / "same.npy", "-o", tmp_path / "same.h5").exit_code == 0
    with h5py.File(tmp_path / "same.h5", "r") as f:
        assert np.array_equal(f["Z"][()], Z_train)
    bad = tmp_path / "bad.npy"
    np.save(bad, X[test, :2])
    result = sake("transform", cfg, "--data", bad, "-o", tmp_path / "bad.h5")
    assert result.exit_code == 2 and "coordinates" in result.output
