"""Outliers (clutter off the manifold): found, left out of the fit, reported; nothing found on clean data."""

import h5py
import numpy as np
import pytest

from sakecli import SAKE
from sakecli.core import outliers
from sakecli.core.quality import affine_error
from sakecli.data import generators as gen
from sakecli.data import shapes


def cluttered_roll(n=1200, fraction=0.05, seed=0):
    """The Swiss roll plus ``fraction`` x n points uniform in its bounding box, shuffled in."""
    X, U = gen.swiss_roll(n, seed=seed)
    rng = np.random.default_rng(seed + 1000)
    m = round(fraction * n)
    lo, hi = X.min(axis=0), X.max(axis=0)
    X = np.vstack([X, lo + (hi - lo) * rng.uniform(size=(m, 3))])
    U = np.vstack([U, np.full((m, 2), np.nan)])
    inlier = np.r_[np.ones(n, bool), np.zeros(m, bool)]
    order = rng.permutation(n + m)
    return X[order], U[order], inlier[order]


def precision_recall(flagged, inlier):
    hit = np.sum(flagged & ~inlier)
    return hit / max(flagged.sum(), 1), hit / max((~inlier).sum(), 1)


def test_clutter_is_flagged_with_precision_and_recall_above_0_9():
    X, _, inlier = cluttered_roll()
    precision, recall = precision_recall(outliers.detect(X, 2), inlier)
    assert precision >= 0.9 and recall >= 0.9, (precision, recall)


@pytest.mark.parametrize(
    "make",
    [
        lambda: gen.swiss_roll(400, seed=0),  # coarse against its curvature: borders off their fits
        lambda: gen.swiss_roll_irregular(seed=2),
        lambda: gen.s_shape(seed=0),
        lambda: shapes.wavy_sheet(seed=0),
        lambda: gen.rolled_box(seed=1),
        lambda: gen.swiss_roll_gaussian_noise(seed=0),  # noise on the manifold is not clutter
        lambda: gen.s_shape(seed=0, noise=0.1),
    ],
)
def test_nothing_is_flagged_on_clean_or_gaussian_noisy_data(make):
    X, U = make()[:2]
    assert not outliers.detect(X, U.shape[1]).any()


def test_nothing_is_flagged_below_the_minimum_or_where_d_fills_the_space():
    X, _, _ = cluttered_roll(n=200, fraction=0.1)
    assert X.shape[0] < outliers.minimum_points(2) and not outliers.detect(X, 2).any()
    assert not outliers.detect(np.random.default_rng(0).uniform(size=(600, 2)), 2).any()


def test_without_renumbers_the_distinct_points_and_drops_the_outliers_rows():
    unique_rows, inverse = np.array([0, 1, 3]), np.array([0, 1, 0, 2])
    rows, inv = outliers.without((unique_rows, inverse), np.array([False, True, False]))
    assert rows.tolist() == [0, 3] and inv.tolist() == [0, -1, 0, 1]


@pytest.fixture(scope="module")
def fitted():
    X, U, inlier = cluttered_roll()
    return X, U, inlier, {mode: SAKE(outliers=mode).fit(X) for mode in ("place", "nan")}


def test_the_estimator_reports_the_outliers_and_embeds_the_inliers_as_clean(fitted):
    X, U, inlier, models = fitted
    model = models["place"]
    assert model.outliers_.shape == (X.shape[0],) and model.outliers_.dtype == bool
    precision, recall = precision_recall(model.outliers_, inlier)
    assert precision >= 0.9 and recall >= 0.9
    clean = SAKE().fit_transform(X[inlier])
    ours = affine_error(model.embedding_[inlier], U[inlier])
    assert ours <= 2.0 * affine_error(clean, U[inlier]), ours
    assert not model.check_["failures"]
    assert np.all(model.component_labels_[model.outliers_] == -1)
    assert np.isnan(model.distortion_[model.outliers_]).all()


def test_outlier_rows_are_placed_by_the_out_of_sample_map_or_nan(fitted):
    X, _, _, models = fitted
    placed, nan = models["place"], models["nan"]
    out = placed.outliers_
    assert np.isfinite(placed.embedding_).all()
    assert np.isnan(nan.embedding_[nan.outliers_]).all() and np.isfinite(nan.embedding_[~nan.outliers_]).all()
    assert np.array_equal(placed.embedding_[~out], nan.embedding_[~out])  # the same fit of the inliers
    near = placed.transform(X[~out][:5])
    np.testing.assert_allclose(near, placed.embedding_[~out][:5], atol=1e-9)


def test_keep_and_clean_data_give_the_same_bits():
    X, _ = gen.swiss_roll(800, seed=3)
    found = SAKE().fit(X)
    assert not found.outliers_.any()
    np.testing.assert_array_equal(found.embedding_, SAKE(outliers="keep").fit_transform(X))


def test_graph_h5_holds_the_outlier_dataset_and_the_run_says_so(sake, write_config, tmp_path):
    X, U, inlier = cluttered_roll()
    np.save(tmp_path / "points.npy", X)
    path = write_config({"data": {"path": "points.npy"}, "dim": 2})
    res = sake("run", path, "--quiet")
    assert res.exit_code == 0, res.output
    assert "outliers" in res.output and "off the manifold" in res.output
    with h5py.File(tmp_path / "run" / "graph.h5", "r") as fh:
        flagged = fh["outlier"][()] > 0
        inverse = fh["inverse"][()]
    assert flagged.shape == (X.shape[0],) and np.all(inverse[flagged] == -1)
    assert min(precision_recall(flagged, inlier)) >= 0.9
    with h5py.File(tmp_path / "run" / "embedding.h5", "r") as fh:
        assert fh["Z"].shape == (X.shape[0], 2) and np.isfinite(fh["Z"][()]).all()
    res = sake("run", path, "--quiet", "--set", "graph.outliers=nan")
    assert res.exit_code == 0, res.output
    with h5py.File(tmp_path / "run" / "embedding.h5", "r") as fh:
        Z, rows = fh["Z"][()], fh["input_rows"][()]
    assert np.isnan(Z[flagged[rows]]).all() and np.isfinite(Z[~flagged[rows]]).all()


def test_sake_view_shows_the_outliers_and_leaves_their_nan_rows_out(sake, write_config, tmp_path):
    pytest.importorskip("plotly")
    from ..cli.test_view import page_data

    X, _, inlier = cluttered_roll()
    np.save(tmp_path / "points.npy", X)
    path = write_config({"data": {"path": "points.npy"}, "dim": 2, "graph": {"outliers": "nan"}})
    assert sake("run", path, "--quiet").exit_code == 0
    res = sake("view", str(tmp_path / "run"), "-o", str(tmp_path / "view.html"))
    assert res.exit_code == 0, res.output
    data = page_data(tmp_path / "view.html")
    assert "outlier" in data["colors"]
    n_out = int(np.sum(~inlier))
    assert data["n"] < X.shape[0] and any("not drawn" in note for note in data["notes"])
    assert any("off the manifold" in note for note in data["notes"]), (data["notes"], n_out)
