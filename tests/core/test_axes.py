"""Never lose an axis: long, thin and 3-D manifolds, and a self-check that cannot stay silent."""

import warnings

import numpy as np
import pytest
from click.testing import CliRunner
from sklearn.datasets import make_s_curve
from sklearn.manifold import Isomap

from sakecli import SAKE
from sakecli.cli.main import main
from sakecli.core.quality import affine_error, rigid_error
from sakecli.data import generators as gen
from sakecli.errors import SakeWarning

SETTINGS = [None, (10, 10), (12, 12), (10, 20), (8, 24), (10, 30)]


def axis_residual(Z, h):
    """min over a, b of ||Z a + b - h|| / ||h - mean h||: how much of the axis h the output lost."""
    A = np.column_stack([Z, np.ones(len(Z))])
    coef, *_ = np.linalg.lstsq(A, h, rcond=None)
    return float(np.linalg.norm(A @ coef - h) / np.linalg.norm(h - h.mean()))


def _fit(X, d=2, setting=None):
    kw = {} if setting is None else {"n_neighbors": setting[0], "n_geodesic_neighbors": setting[1]}
    with warnings.catch_warnings():
        warnings.simplefilter("error", SakeWarning)  # a correct embedding must not warn
        model = SAKE(n_components=d, **kw)
        return model.fit_transform(X), model


def _check_roll(height, seed, n, h_limit):
    X, U = gen.swiss_roll(n, seed=seed, height=height)
    for setting in SETTINGS:
        Z, _ = _fit(X, 2, setting)
        aff, h = affine_error(Z, U), axis_residual(Z, U[:, 1])
        assert aff <= 5e-3, (height, seed, setting, aff)
        assert h <= h_limit, (height, seed, setting, h)


# the height-3 roll at (10, 20), seed 3, keeps 0.056 of its height axis out (every other run <= 0.050):
# its neighborhoods span two thirds of the strip's width
@pytest.mark.parametrize("height,h_limit", [(3, 6e-2), (5, 5e-2), (8, 5e-2), (21, 5e-2)])
@pytest.mark.parametrize("seed", range(5))
def test_rolls_of_every_height_keep_both_axes(height, h_limit, seed):
    _check_roll(height, seed, 2000, h_limit)


@pytest.mark.slow
@pytest.mark.parametrize("height", [3, 5, 8, 21])
@pytest.mark.parametrize("seed", range(5))
def test_rolls_of_every_height_keep_both_axes_10000(height, seed):
    _check_roll(height, seed, 10000, 5e-2)


@pytest.mark.parametrize("seed", range(5))
def test_rolled_3_box_beats_isomap(seed):
    X, U = gen.rolled_box(2000, seed=seed)
    Z, model = _fit(X, 3)
    isomap = affine_error(Isomap(n_neighbors=15, n_components=3).fit_transform(X), U)
    aff = affine_error(Z, U)
    assert aff <= 1e-2, (seed, aff)
    assert aff < isomap, (seed, aff, isomap)
    assert model.noise_level_ < 3e-4  # curvature is not noise


def test_small_clean_s_curve_gets_clean_defaults():
    X, t = make_s_curve(200, random_state=0)
    Z, model = _fit(X)
    assert model.n_neighbors_ == 8
    assert affine_error(Z, np.column_stack([t, X[:, 1]])) <= 2e-2


def test_rigid_follows_affine_on_the_clean_roll():
    X, U = gen.swiss_roll(2000, seed=0)
    for k, K in [(10, 10), (12, 12), (10, 20), (8, 24), (10, 30)]:
        Z, _ = _fit(X, 2, (k, K))
        aff, rig = affine_error(Z, U), rigid_error(Z, U)
        # measured rigid / affine 1.03-1.29 (n = 2000); what is left is a scale error of about 3e-5
        assert rig <= 1.1 * aff + 1e-4, (k, K, aff, rig)


@pytest.mark.parametrize("case", ["dim below the truth", "3-box in 2-D", "no correction"])
def test_self_check_fires_in_the_estimator(case):
    if case == "dim below the truth":
        X, _ = gen.swiss_roll(2000, seed=0)
        model = SAKE(n_components=1)
    elif case == "3-box in 2-D":
        X, _ = gen.bent_box(2000, seed=0)
        model = SAKE(n_components=2)
    else:
        X, _ = gen.swiss_roll(2000, seed=0)
        model = SAKE(n_neighbors=12, n_geodesic_neighbors=12, geodesic_correction=False)
    with pytest.warns(SakeWarning, match="self-check"):
        model.fit(X)
    assert model.check_["failures"]
    assert model.distortion_.shape == (X.shape[0],)


@pytest.mark.parametrize(
    "name,params,d",
    [
        ("flat_patch", {"n": 2000}, 2),
        ("s_shape_hole", {"n": 2000}, 2),
        ("swiss_roll_irregular", {}, 2),
        ("two_bumps", {}, 2),
        ("swiss_roll_sparse_noise", {"n": 2000}, 2),
        ("swiss_roll_gaussian_noise", {"n": 2000}, 2),
        ("s_shape_variable_density", {"n": 2000}, 2),
        ("bent_box", {"n": 3000}, 3),
    ],
)
def test_self_check_is_silent_on_the_quality_table(name, params, d):
    X, U = getattr(gen, name)(**params)
    Z, model = _fit(X, d)  # SakeWarning is an error here
    assert model.check_["failures"] == []
    assert model.check_["distortion"] < 0.1


def test_self_check_warns_in_the_cli_even_when_quiet(tmp_path):
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(f"output: {tmp_path / 'run'}\ndata: {{generator: swiss_roll, n: 1500, seed: 0}}\ndim: 1\n")
    result = CliRunner().invoke(main, ["run", str(cfg), "-q"])
    assert result.exit_code == 0, result.output
    assert "warning:" in result.stderr and "self-check" in result.stderr
    assert "trying (" in result.stderr  # k and K left to the defaults: the other pairs were tried
    import h5py

    with h5py.File(tmp_path / "run" / "embedding.h5") as f:
        assert "check_failures" in f.attrs
    # rerun: every stage skipped, the warning still printed
    again = CliRunner().invoke(main, ["run", str(cfg), "-q"])
    assert "self-check" in again.stderr
    # with k and K given, nothing is tried but the pairs to try are named
    explicit = CliRunner().invoke(main, ["run", str(cfg), "-q", "--set", "graph.k=8", "--set", "neighborhoods.K=16"])
    assert "self-check" in explicit.stderr and "trying (" not in explicit.stderr
    assert "--set graph.k=" in explicit.stderr


def test_cli_is_silent_on_a_good_run(tmp_path):
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(
        f"output: {tmp_path / 'run'}\ndata: {{generator: swiss_roll, n: 1500, seed: 0, "
        f"params: {{height: 5}}}}\ndim: 2\n"
    )
    result = CliRunner().invoke(main, ["run", str(cfg)])
    assert result.exit_code == 0, result.output
    assert "warning" not in result.stderr
    assert "self-check     distortion" in result.stdout


def test_a_failed_default_pair_is_replaced_by_the_next_candidate(monkeypatch):
    # the rolled 3-box, seed 1, fails its self-check at (15, 30) (affine_error 0.2): made the first candidate,
    # the estimator must move on to a pair that passes instead of returning the failed embedding
    from sakecli.core import embed, policy

    X, U = gen.rolled_box(2000, seed=1)
    monkeypatch.setattr(policy, "default_neighbors", lambda d, noisy: (15, 30))
    monkeypatch.setattr(embed, "neighbor_candidates", lambda d, noisy: [(15, 30), (12, 24)])
    Z, model = _fit(X, 3)  # no SakeWarning: the kept pair passed
    assert [t[:2] for t in model.tried_neighbors_] == [(15, 30), (12, 24)]
    assert model.tried_neighbors_[0][2]  # the first pair failed
    assert (model.n_neighbors_, model.n_geodesic_neighbors_) == (12, 24)
    assert affine_error(Z, U) <= 1e-2


def test_sake_run_tries_the_next_pair_and_remembers_it(tmp_path, monkeypatch):
    # the rolled 3-box, seed 1, fails at (15, 30): made the default, `sake run` must move on to (12, 24),
    # keep it, and serve the next run from its artifacts
    from sakecli.core import embed, policy

    monkeypatch.setattr(policy, "default_neighbors", lambda d, noisy: (15, 30))
    monkeypatch.setattr(embed, "neighbor_candidates", lambda d, noisy: [(15, 30), (12, 24)])
    X, U = gen.rolled_box(2000, seed=1)
    np.save(tmp_path / "box.npy", X)
    np.save(tmp_path / "truth.npy", U)
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text("output: run\ndata: {path: box.npy}\ndim: 3\n")
    first = CliRunner().invoke(main, ["run", str(cfg), "-q"])
    assert first.exit_code == 0, first.output
    assert "trying (12, 24)" in first.stderr
    assert "failed its self-check" not in first.stderr  # the kept pair passed
    from sakecli.io.hdf5 import read_artifact

    art = read_artifact(str(tmp_path / "run" / "embedding.h5"), "solve")
    assert art.attrs["check_failures"] == []
    assert affine_error(art["Z"], U) <= 1e-2
    again = CliRunner().invoke(main, ["run", str(cfg)])
    assert again.exit_code == 0
    assert again.stdout.count("skipped") == 5 and "trying" not in again.stderr
