"""Landmark mode: the count, the selection, the placement, both front ends."""

import os
import warnings

import h5py
import numpy as np
import pytest

from sakecli import SAKE
from sakecli.core import landmarks as L
from sakecli.core.quality import affine_error
from sakecli.data.generators import swiss_roll
from sakecli.errors import ParameterError

from ..conftest import landmark_fit_of, snapshot


def test_resolve_landmarks_counts_and_refusals():
    assert L.resolve_landmarks("none", 10**7) is None
    assert L.resolve_landmarks("auto", L.AUTO_MIN_POINTS - 1) is None
    assert L.resolve_landmarks("auto", 50_000) == 10_000
    assert L.resolve_landmarks("auto", 120_000) == 24_000
    assert L.resolve_landmarks("auto", 10**6) == L.AUTO_LANDMARKS
    assert L.resolve_landmarks("auto", 100_000, d=3) is None
    assert L.resolve_landmarks("auto", L.AUTO_MIN_POINTS_3D, d=3) == L.AUTO_LANDMARKS
    assert L.resolve_landmarks(500, 1000) == 500
    with pytest.raises(ParameterError, match=r"solve.landmarks = 3 is too few.*at least 100"):
        L.resolve_landmarks(3, 1000)
    with pytest.raises(ParameterError, match=r"must be smaller than the number of points \(1000\)"):
        L.resolve_landmarks(1000, 1000)


@pytest.mark.parametrize("method", L.SELECTIONS)
def test_selection_gives_exactly_count_distinct_sorted_rows(method):
    X, _ = swiss_roll(5000, seed=0)
    rows = L.select_landmarks(X, 700, 0, method)
    assert rows.shape == (700,) and rows.dtype == np.int64
    assert np.all(np.diff(rows) > 0) and rows[0] >= 0 and rows[-1] < 5000


def test_voxel_landmarks_cover_the_points_more_evenly_than_random():
    from sklearn.neighbors import NearestNeighbors

    X, _ = swiss_roll(20000, seed=0)

    def spacing(rows):  # smallest distance between two landmarks: random draws cluster, a grid does not
        d, _ = NearestNeighbors(n_neighbors=2).fit(X[rows]).kneighbors(X[rows])
        return d[:, 1].min()

    assert spacing(L.voxel_landmarks(X, 2000)) > 2 * spacing(L.random_landmarks(20000, 2000))


def test_placement_does_not_depend_on_the_chunking():
    X, _ = swiss_roll(3000, seed=0)
    rows = L.select_landmarks(X, 600)
    fit = landmark_fit_of(X[rows], 8, 16)
    a = L.place_points(X, fit, chunk_size=4096)
    b = L.place_points(X, fit, chunk_size=257)
    for key in a:
        assert np.array_equal(a[key], b[key]), key
    assert a["snapped"][rows].all() and a["snapped"].sum() == rows.size
    np.testing.assert_array_equal(a["Z"][rows], fit.Z[np.searchsorted(rows, rows)])


@pytest.fixture(scope="module")
def roll():
    return swiss_roll(6000, seed=0)


def test_estimator_landmarks_fit_every_sample_and_transform_new_points(roll):
    X, U = roll
    model = SAKE(landmarks=1500).fit(X)
    full = SAKE(landmarks="none").fit(X)
    assert model.embedding_.shape == (6000, 2) and model.landmark_rows_.shape == (1500,)
    assert full.landmark_rows_ is None
    # the landmark solve of 1500 points places 6000 about as well as the full solve embeds them (measured:
    # 3.3e-4 against 4.2e-4)
    assert affine_error(model.embedding_, U) < 1.5 * affine_error(full.embedding_, U)
    assert np.isnan(model.distortion_).sum() == 6000 - 1500
    assert np.isfinite(model.distortion_[model.landmark_rows_]).all()
    assert not model.check_["failures"]
    # training points given to transform get their fitted coordinates; new points land as well as the fit
    np.testing.assert_array_equal(
        model.transform(X[model.landmark_rows_[:50]]), model.embedding_[model.landmark_rows_[:50]]
    )
    Xn, Un = swiss_roll(500, seed=1)
    assert affine_error(model.transform(Xn), Un) < 2 * affine_error(model.embedding_, U)


def test_estimator_refuses_too_few_landmarks_in_its_own_names(roll):
    with pytest.raises(ValueError, match=r"landmarks = 3 is too few"):
        SAKE(landmarks=3).fit(roll[0][:1000])
    with pytest.raises(ValueError, match="landmarks"):
        SAKE(landmarks=-5).fit(roll[0][:1000])
    with pytest.raises(ValueError, match="landmarks"):
        SAKE(landmarks="some").fit(roll[0][:1000])


def test_estimator_warns_when_the_landmark_solve_fails_its_self_check():
    # a plane embedded into one dimension: the landmark solve cannot pass the check
    rng = np.random.default_rng(0)
    X = np.column_stack([rng.uniform(0, 1, 1500), rng.uniform(0, 1, 1500), np.zeros(1500)])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model = SAKE(n_components=1, landmarks=300).fit(X)
    assert model.check_["failures"]
    assert any("self-check" in str(w.message) for w in caught)


ROLL_CFG = {"data": {"generator": "swiss_roll", "n": 4000, "seed": 0}, "dim": 2, "solve": {"landmarks": 800}}


def test_sake_run_landmarks_writes_every_point(sake, write_config, tmp_path):
    res = sake("run", write_config(ROLL_CFG))
    assert res.exit_code == 0, res.output
    assert "landmark mode: 800 of 4000" in res.output and "placing 4000 points" in res.output
    with h5py.File(tmp_path / "run" / "embedding.h5") as f:
        Z, rows = f["Z"][:], f["landmark_rows"][:]
        assert Z.shape == (4000, 2) and rows.shape == (800,)
        assert f.attrs["landmarks"] == 800 and f.attrs["n_snapped"] == 800
        assert f.attrs["affine_error"] < 1e-3
        assert np.isnan(f["distortion"][:]).sum() == 3200
    with h5py.File(tmp_path / "run" / "graph.h5") as f:
        assert f.attrs["n_points"] == 800 and f["unique_rows"][:].max() < 4000
    # the same config again is served from the artifacts; `sake transform` places new points from the landmarks
    assert sake("run", write_config(ROLL_CFG)).output.count("skipped") == 5
    Xn, _ = swiss_roll(300, seed=5)
    np.save(tmp_path / "new.npy", Xn)
    res = sake("transform", write_config(ROLL_CFG), "--data", tmp_path / "new.npy", "-o", tmp_path / "new.h5")
    assert res.exit_code == 0, res.output
    with h5py.File(tmp_path / "new.h5") as f:
        assert f["Z"].shape == (300, 2) and np.isfinite(f["Z"][:]).all()
    # another count reruns every stage
    res = sake("run", write_config(ROLL_CFG), "--set", "solve.landmarks=none", "-q")
    assert res.exit_code == 0 and res.output.count("ran") == 5
    with h5py.File(tmp_path / "run" / "embedding.h5") as f:
        assert "landmark_rows" not in f and f["Z"].shape == (4000, 2)


BAD_COUNTS = [
    ("3", "solve.landmarks = 3 is too few"),
    ("-2", "solve.landmarks' must be at least 1"),
    ("many", "solve.landmarks' must be an integer or one of auto, none"),
    ("4000", "must be smaller than the number of points (4000)"),
]


def test_sake_run_refuses_bad_landmark_counts_touching_nothing(sake, write_config, tmp_path):
    path = write_config(ROLL_CFG)
    assert sake("run", path, "-q", "--set", "solve.landmarks=1000").exit_code == 0
    before = snapshot(str(tmp_path / "run"))
    for value, message in BAD_COUNTS:
        res = sake("run", path, "--set", f"solve.landmarks={value}")
        assert res.exit_code == 2 and message in res.output, (value, res.output)
        assert snapshot(str(tmp_path / "run")) == before


def test_sake_run_refuses_landmarks_with_the_largest_component_only(sake, write_config, tmp_path):
    res = sake("run", write_config({**ROLL_CFG, "graph": {"components": "largest"}}))
    assert res.exit_code == 2 and "graph.components: largest" in res.output
    assert not os.path.exists(tmp_path / "run" / "graph.h5")


@pytest.mark.parametrize("value", ["true", "null", "2.5"])
def test_a_landmark_setting_of_the_wrong_type_names_what_is_allowed(sake, write_config, tmp_path, value):
    res = sake("run", write_config(ROLL_CFG), "--set", f"solve.landmarks={value}")
    assert res.exit_code == 2
    assert "solve.landmarks' must be an integer or one of auto, none" in res.output, res.output
    assert not os.path.exists(tmp_path / "run" / "graph.h5")


def test_placement_neighbourhoods_are_k_on_clean_data_and_at_most_2k_on_noise():
    assert L.placement_neighbors(8, 16, False) == 8
    assert L.placement_neighbors(19, 95, True) == 38
    assert L.placement_neighbors(10, 12, True) == 12
    X, _ = swiss_roll(3000, seed=2)
    fit = landmark_fit_of(X[:1500], 8, 16)
    assert (fit.k, fit.K) == (8, 8)
