"""The MLS projection of noisy points (core/denoise.py) and its place in the chain."""

import warnings

import h5py
import numpy as np
import pytest

from sakecli import SAKE
from sakecli.core import denoise as dn
from sakecli.core import policy
from sakecli.core.graph import knn
from sakecli.core.quality import affine_error
from sakecli.data import generators as gen
from sakecli.data import shapes


def _patches(X, m):
    ind, _ = knn(X, m - 1)
    return np.concatenate([np.arange(X.shape[0])[:, None], ind], axis=1)


def test_projection_weights_are_the_hat_matrix_row_of_the_quadratic_fit(rng):
    P = rng.normal(size=(30, 25, 3)) * [3.0, 2.0, 0.3]
    w = dn.projection_weights(P, 2)
    # oracle: least squares of each patch's normal coordinates on the quadratic design, by lstsq
    T, N = dn._tangent_frames(P, 2)
    for c in range(P.shape[0]):
        F = dn.design_matrix(T[c : c + 1])[0]
        coef, *_ = np.linalg.lstsq(F, N[c], rcond=None)
        fitted_normal = F[0] @ coef
        mean = P[c].mean(axis=0)
        assert np.allclose(w[c] @ (P[c] - mean) @ np.eye(3), w[c] @ P[c] - mean)
        # the projection keeps the tangent coordinates and replaces the normal one by the fit's value
        projected = w[c] @ T[c], w[c] @ N[c]
        assert np.allclose(projected[0], T[c, 0]) and np.allclose(projected[1], fitted_normal)
    assert np.allclose(w.sum(axis=1), 1.0)


def test_clean_points_stay_where_they_are(rng):
    uv = rng.uniform(-1, 1, (400, 2))
    R = gen.random_rotation(3, seed=4)
    plane = np.c_[uv, np.zeros(400)] @ R
    assert np.abs(dn.mls_project(plane, _patches(plane, 30), 2) - plane).max() < 1e-10
    # a curved surface: the height over each patch's tilted PCA plane is quadratic up to higher-order terms
    bowl = np.c_[uv, 0.3 * uv[:, 0] ** 2 - 0.2 * uv[:, 0] * uv[:, 1] + 0.1 * uv[:, 1] ** 2]
    assert np.abs(dn.mls_project(bowl, _patches(bowl, 30), 2) - bowl).max() < 1e-3


def test_noise_sigma_is_recovered_on_a_noisy_plane(rng):
    for sigma in (0.01, 0.05):
        uv = rng.uniform(0, 10, (3000, 2))
        X = np.c_[uv, sigma * rng.normal(size=3000)]
        members = _patches(X, 60)[::10]
        assert abs(dn.noise_sigma(X, members, 2) / sigma - 1) < 0.1


def test_the_projection_puts_a_noisy_roll_back_near_the_roll():
    X, _ = gen.swiss_roll_gaussian_noise(3000, seed=1, noise=0.28)
    clean, _ = gen.swiss_roll_gaussian_noise(3000, seed=1, noise=0.0)
    ind, dist = knn(X, 15)
    Y, m, sigma = dn.denoise(X, ind, dist, 2)
    assert abs(sigma / 0.28 - 1) < 0.15
    assert dn.min_patch(2) <= m <= dn.MAX_PATCH
    before, after = np.linalg.norm(X - clean, axis=1), np.linalg.norm(Y - clean, axis=1)
    assert np.sqrt(np.mean(after**2)) < 0.5 * np.sqrt(np.mean(before**2))
    assert not np.shares_memory(X, Y)


def test_noisy_points_get_the_clean_defaults_after_the_projection_and_the_noisy_ones_without():
    X, U = gen.swiss_roll_gaussian_noise(1500, seed=0, noise=0.28)
    model = SAKE().fit(X)
    assert policy.is_noisy(model.noise_level_)
    assert (model.n_neighbors_, model.n_geodesic_neighbors_) == policy.default_neighbors(2, noisy=False)
    assert model.denoise_patch_ >= dn.min_patch(2) and abs(model.noise_sigma_ / 0.28 - 1) < 0.15
    raw = SAKE(denoise="none").fit(X)
    assert (raw.n_neighbors_, raw.n_geodesic_neighbors_) == policy.default_neighbors(2, noisy=True)
    assert raw.denoise_patch_ == 0 and np.isnan(raw.noise_sigma_)
    clean = SAKE().fit(gen.swiss_roll(800, seed=0)[0])
    assert clean.denoise_patch_ == 0  # clean data are never projected


@pytest.mark.parametrize("where", ["cli", "estimator"])
def test_the_projection_is_a_stage_result_and_the_data_stay_untouched(where, sake, write_config, tmp_path):
    X, _ = gen.swiss_roll_gaussian_noise(1200, seed=2, noise=0.28)
    np.save(tmp_path / "points.npy", X)
    before = (tmp_path / "points.npy").read_bytes()
    cfg = write_config({"data": {"path": str(tmp_path / "points.npy")}, "dim": 2})
    res = sake("run", cfg)
    assert res.exit_code == 0, res.output
    assert "projected onto the manifold" in res.output
    assert (tmp_path / "points.npy").read_bytes() == before
    with h5py.File(tmp_path / "run" / "graph.h5") as f:
        denoised = f["denoised"][()]
        assert f.attrs["denoise_patch"] >= dn.min_patch(2) and denoised.shape == (1200, 3)
        rows = f["unique_rows"][()]
    moved = np.linalg.norm(denoised - X[rows], axis=1)
    assert 0 < np.median(moved) < 0.28  # about the noise, along the normals
    with h5py.File(tmp_path / "run" / "embedding.h5") as f:
        Z = f["Z"][()]
    if where == "estimator":  # the two front ends: the same projection, the same bits
        assert np.array_equal(SAKE().fit_transform(X), Z)
    else:
        assert sake("run", cfg, "--set", "graph.denoise=none").exit_code == 0
        with h5py.File(tmp_path / "run" / "graph.h5") as f:
            assert "denoised" not in f and f.attrs["denoise_patch"] == 0


def test_a_new_point_is_projected_as_a_point_of_the_patch_would_be(rng):
    X = rng.normal(size=(500, 3)) * [1.0, 1.0, 0.1]
    members = _patches(X, 30)
    assert np.allclose(dn.project_onto(X[members], X, 2), dn.mls_project(X, members, 2, debias=False), atol=1e-12)


def test_landmark_mode_on_noisy_data_places_projected_points_and_keeps_the_landmarks_coordinates(
    sake, write_config, tmp_path
):
    X, U = gen.swiss_roll_gaussian_noise(3000, seed=4, noise=0.28)
    np.save(tmp_path / "points.npy", X)
    cfg = write_config({"data": {"path": str(tmp_path / "points.npy")}, "dim": 2, "solve": {"landmarks": 1000}})
    assert sake("run", cfg, "-q").exit_code == 0
    with h5py.File(tmp_path / "run" / "embedding.h5") as f:
        Z, rows = f["Z"][()], f["landmark_rows"][()]
    with h5py.File(tmp_path / "run" / "graph.h5") as f:
        assert f.attrs["denoise_patch"] > 0
    model = SAKE(landmarks=1000)
    assert np.array_equal(model.fit_transform(X), Z)  # both front ends: the same bits
    # the landmark rows keep the landmark solve's coordinates; the placed ones are as accurate
    assert np.array_equal(Z[rows], model.embedding_[rows])
    from sakecli.core.quality import affine_error

    placed = np.setdiff1d(np.arange(3000), rows)
    assert affine_error(Z[placed], U[placed]) < 2 * affine_error(Z[rows], U[rows]) + 1e-3


def test_the_reweighted_fit_is_not_pulled_by_outliers(rng):
    uv = rng.uniform(-1, 1, (40, 2))
    P = np.c_[uv, 0.01 * rng.normal(size=40)]
    P[5:9, 2] += 1.0  # four outliers in the patch
    plain = dn.projection_weights(P[None], 2)[0] @ P
    robust = dn.projection_weights(P[None], 2, scale=0.01)[0] @ P
    assert abs(robust[2]) < 0.03 < abs(plain[2])


def test_transform_of_training_rows_of_a_projected_fit_gives_their_coordinates(sake, write_config, tmp_path):
    X, _ = gen.swiss_roll_gaussian_noise(1000, seed=5, noise=0.28)
    model = SAKE().fit(X)
    assert model.denoise_patch_ > 0
    assert np.array_equal(model.transform(X[:40]), model.embedding_[:40])
    np.save(tmp_path / "points.npy", X)
    np.save(tmp_path / "rows.npy", X[:40])
    cfg = write_config({"data": {"path": str(tmp_path / "points.npy")}, "dim": 2})
    assert sake("run", cfg, "-q").exit_code == 0
    res = sake("transform", cfg, "--data", tmp_path / "rows.npy", "-o", tmp_path / "t.h5")
    assert res.exit_code == 0, res.output
    with h5py.File(tmp_path / "t.h5") as f, h5py.File(tmp_path / "run" / "embedding.h5") as e:
        assert np.array_equal(f["Z"][()], e["Z"][:40])


@pytest.mark.parametrize("scale", [None, 0.3])
def test_the_compiled_projection_is_the_batched_one(rng, scale):
    # the kernel (one patch at a time) against its numpy oracle, plain and reweighted, in R^3 and R^5
    for D in (3, 5, 40):
        uv = rng.uniform(-2, 2, (600, 2))
        X = (
            np.c_[uv, 0.2 * uv[:, 0] ** 2, 0.3 * rng.normal(size=(600, D - 3))]
            if D > 3
            else np.c_[uv, 0.2 * uv[:, 0] ** 2 + 0.3 * rng.normal(size=600)]
        )
        members = _patches(X, 40)
        assert (
            np.abs(
                dn.mls_project(X, members, 2, scale, debias=False) - dn.mls_project_batched(X, members, 2, scale)
            ).max()
            < 1e-10
        )


def test_the_compiled_patch_fits_are_the_batched_ones(rng):
    uv = rng.uniform(-2, 2, (500, 2))
    X = np.c_[uv, 0.4 * uv[:, 0] * uv[:, 1] + 0.05 * rng.normal(size=500)]
    members = _patches(X, 30)[::5]
    rss, quadratic, spread = dn.patch_fits(X, members, 2)
    rss_np, quadratic_np = dn.patch_fit(X[members], 2)
    assert np.allclose(rss, rss_np, rtol=1e-9) and np.allclose(quadratic, quadratic_np, atol=1e-10)
    assert quadratic.shape == (members.shape[0], 3, 1) and np.all(rss > 0)


def test_patches_among_candidates_are_the_exact_patches_when_nothing_moved(rng):
    X = rng.normal(size=(800, 3))
    candidates = dn.patches(X, 50)
    among = dn.patches_among(X, candidates, 40)
    exact = dn.patches(X, 40)
    assert (among[:, 0] == np.arange(800)).all()
    assert all(set(a) == set(e) for a, e in zip(among, exact))
    # moved by a little: still the exact patches of the moved points, found among the old candidates
    Y = X + 1e-3 * rng.normal(size=X.shape)
    assert np.mean([set(a) == set(e) for a, e in zip(dn.patches_among(Y, candidates, 40), dn.patches(Y, 40))]) > 0.95


def test_the_retry_reuses_the_projection_instead_of_projecting_again(monkeypatch):
    # the projection does not depend on k: the (k, K) retry's other pairs take the first attempt's
    from sakecli.core import embed
    from sakecli.core import store as core_store
    from sakecli.params import EmbedOptions

    X, _ = gen.swiss_roll_gaussian_noise(1500, seed=3, noise=0.28)
    calls = []
    original = dn.denoise
    monkeypatch.setattr(dn, "denoise", lambda *a, **k: calls.append(1) or original(*a, **k))
    chain = embed._Chain(X, None, EmbedOptions(), core_store.MemoryStore(), None, core_store.Silent(), None, None, {})
    first = chain.attempt((None, None), stop_after="graph")
    other = chain.attempt((12, None), stop_after="graph")
    assert len(calls) == 1 and other.k == 12
    assert np.array_equal(first.graph.denoised, other.graph.denoised)


def test_the_debiased_projection_of_a_noisy_cylinder_shrinks_it_less(rng):
    # normal noise on a curved surface pulls the fit towards the axis (the inner samples are denser, and
    # the patch's rim keeps the samples nearer its plane): the debiased projection removes part of it
    n, R, H, sigma = 20000, 5.0, 120.0, 0.5
    theta, h = rng.uniform(0, 2 * np.pi, n), rng.uniform(0, H, n)
    radius = R + sigma * rng.normal(size=n)
    X = np.c_[radius * np.cos(theta), h, radius * np.sin(theta)]
    members = dn.patches(X, 100)
    inner = (h > 5) & (h < H - 5)  # away from the cylinder's rims
    plain, debiased = (
        np.mean(np.hypot(P[inner, 0], P[inner, 2]) - R) / (sigma**2 / R)
        for P in (dn.mls_project(X, members, 2, sigma, debias=False), dn.mls_project(X, members, 2, sigma))
    )
    assert plain < -1.0 and 0.85 * plain < debiased  # measured: -1.76 and -1.36


def test_the_patch_grows_with_the_root_of_the_density_and_shrinks_with_the_curvature():
    assert dn.patch_radius(4.0, 0.2, 2) == pytest.approx(dn.RADIUS_CONSTANT * np.sqrt(0.5 / 0.2))
    assert dn.patch_radius(16.0, 0.2, 2) == pytest.approx(dn.patch_radius(4.0, 0.2, 2) / np.sqrt(2))
    assert dn.patch_radius(4.0, 0.8, 2) == pytest.approx(dn.patch_radius(4.0, 0.2, 2) / 2)
    # the roll: about 35 points at n = 2000 and 100 at 20,000, whatever the noise
    for n, expected in ((2000, 35), (20000, 100)):
        for sigma in (0.1, 0.5):
            X, _ = gen.swiss_roll_gaussian_noise(n, seed=0, noise=sigma)
            ind, dist = knn(X, 15)
            m, measured = dn.patch_size(X, ind, dist, 2)
            assert abs(m / expected - 1) < 0.25 and abs(measured / sigma - 1) < 0.15


def test_a_degenerate_patch_is_projected_without_an_error(rng):
    # points on a line: the quadratic design of a 2-d fit has dependent columns (as quantised images do)
    t = np.sort(rng.uniform(0, 10, 300))
    X = np.c_[t, 2 * t, np.zeros(300)]
    members = dn.patches(X, 30)
    for P in (dn.mls_project(X, members, 2, 0.1), dn.mls_project(X, members, 2)):
        assert np.isfinite(P).all() and np.abs(P - X).max() < 1e-6
    rss, quadratic, spread = dn.patch_fits(X, members, 2)
    assert np.isfinite(rss).all() and np.isfinite(quadratic).all() and np.isfinite(spread).all()


def test_noisy_data_get_random_landmarks_and_clean_data_voxel_ones():
    from sakecli.core import landmarks
    from sakecli.params import EmbedOptions

    opts = EmbedOptions()
    count = landmarks.resolve_landmarks("auto", 60000, 2)
    clean, _ = gen.swiss_roll(60000, seed=1)
    noisy, _ = gen.swiss_roll_gaussian_noise(60000, seed=1, noise=0.3)
    assert landmarks.landmark_selection(clean, 2) == "voxel" and landmarks.landmark_selection(noisy, 2) == "random"
    assert np.array_equal(landmarks.landmark_rows(noisy, opts), landmarks.random_landmarks(60000, count, 0))
    assert np.array_equal(landmarks.landmark_rows(clean, opts), landmarks.voxel_landmarks(clean, count, 0))
    assert policy.sampled_noise_level(noisy, 2) > policy.NOISE_THRESHOLD > policy.sampled_noise_level(clean, 2)


def test_the_noise_share_splits_curvature_from_noise_by_how_the_residual_grows():
    assert policy.noise_share(0.5, 2) == 1.0 and policy.noise_share(0.55, 2) > 0.95  # noise: the fraction halves
    assert policy.noise_share(5.5, 2) == 0.0  # third-order terms: it grows as r^4
    assert 0.0 < policy.noise_share(1.5, 3) < 1.0


@pytest.mark.parametrize("seed", [0, 1])
def test_a_strongly_curved_clean_sheet_is_not_taken_for_noisy(seed):
    X, U = shapes.wavy_sheet(2000, seed=seed)
    raw = policy._patch_residual_percentile(X, np.arange(2000), knn(X, 12)[0], 2, None, 4096)
    assert raw > policy.NOISE_THRESHOLD  # the raw residual alone calls it noisy
    model = SAKE().fit(X)
    assert model.noise_level_ < policy.NOISE_THRESHOLD and model.denoise_patch_ == 0
    assert affine_error(model.embedding_, U) < 2e-3  # projected as noisy: 2.4e-3 - 2.7e-3
    noisy = SAKE().fit(shapes.wavy_sheet(2000, seed=seed, amplitude=1.5, frequency=2.0, noise=0.01)[0])
    assert noisy.noise_level_ > 10 * policy.NOISE_THRESHOLD and noisy.denoise_patch_ > 0


def test_noisy_images_are_embedded_in_their_principal_coordinates_in_one_attempt():
    X, U = shapes.texture_crops(800, seed=0, size=12)
    noisy, _ = shapes.texture_crops(800, seed=0, size=12, noise=0.1)
    clean_fit = SAKE().fit(X)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no self-check warning on the noisy collection
        model = SAKE().fit(noisy)
    assert policy.use_global_gram(800, noisy.shape[1]) and model.fit_points_.shape[1] < 30
    assert len(model.tried_neighbors_) == 1
    assert affine_error(model.embedding_, U) < 1.3 * affine_error(clean_fit.embedding_, U)
    new, _ = shapes.texture_crops(50, seed=5, size=12, noise=0.1)  # placed by their own principal coordinates
    assert model.transform(new).shape == (50, 2)
    assert np.array_equal(model.transform(noisy[:5]), model.embedding_[:5])
