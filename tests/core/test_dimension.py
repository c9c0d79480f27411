"""Intrinsic dimension: the estimators, the vote, and `sake dimension`."""

import inspect

import numpy as np
import pytest

from sakecli.core.dimension import estimate_dimension, mle_dimension, pca_dimension, q_dimension, vote
from sakecli.core.graph import knn
from sakecli.data import generators
from sakecli.params import EmbedOptions

#: generators whose intrinsic dimension is not U's column count: s_curve_2d is the paper's
#: "2D S-shaped pointset" (Fig. 15), a band of width 0.3 in R^2 whose ground truth is only its arc length
EXPECTED = {"s_curve_2d": 2, "helix": 1, "bent_box": 3}
SIZES = {"bent_box": 1500}


def _dataset(name):
    fn = getattr(generators, name)
    kw = {"n": SIZES.get(name, 1000)} if "n" in inspect.signature(fn).parameters else {}
    return fn(**kw)


@pytest.mark.parametrize("name", generators.__all__)
def test_dimension_of_every_generator(name):
    X, U = _dataset(name)
    expected = EXPECTED.get(name, None if U is None else np.asarray(U).reshape(len(X), -1).shape[1])
    if expected is None:
        pytest.skip(f"{name} has no ground truth")
    res = estimate_dimension(X, EmbedOptions())
    assert res["estimate"] == expected, {k: res[k] for k in ("mle", "pca", "q", "q_errors")}


def test_the_paper_2d_datasets_and_the_curve_and_the_bent_solid_are_covered():
    assert {"swiss_roll", "flat_patch", "helix", "bent_box"} <= set(generators.__all__)


def test_a_3d_solid_bent_into_r5_built_here():
    # independent of the generators: a box [0,3]x[0,2]x[0,1] with its first side rolled on a circle
    rng = np.random.default_rng(0)
    u = rng.uniform(size=(1500, 3)) * [3.0, 2.0, 1.0]
    X = np.column_stack([np.cos(u[:, 0]), np.sin(u[:, 0]), u[:, 1], u[:, 2], np.zeros(1500)])
    R, _ = np.linalg.qr(rng.standard_normal((5, 5)))
    res = estimate_dimension(X @ R.T, EmbedOptions())
    assert res["estimate"] == 3
    assert list(res["q_candidates"]) == [1, 2, 3, 4]
    assert res["q_errors"][1] > 0.15 > res["q_errors"][2]


def test_mle_on_uniform_cubes():
    rng = np.random.default_rng(1)
    for d in (1, 2, 3, 4):
        X = np.column_stack([rng.uniform(size=(3000, d)), np.zeros((3000, 2))])
        _, dist = knn(X, 20)
        estimate, per_k, local = mle_dimension(dist)
        assert abs(estimate - d) < 0.25 * d  # boundary effects bias it down in higher d
        assert per_k.shape == (11,) and local.shape == (3000,)
    with pytest.raises(ValueError):
        mle_dimension(dist[:, :5])


def test_rules():
    assert pca_dimension([0.6, 0.38, 0.02], 3)[0] == 2
    assert pca_dimension([0.4, 0.3, 0.3], 3)[0] == 3
    assert q_dimension([0.5, 0.01], [1, 2]) == 2
    assert q_dimension([0.5, 0.4], [1, 2]) == 3
    assert q_dimension([], []) is None
    assert vote(2.4, 3, 3) == 3
    assert vote(2.4, 3, None) == 2
    assert vote(1.6, 1, 3) == 2


def test_cli_dimension(write_config, sake):
    cfg = write_config({"data": {"generator": "swiss_roll", "n": 800, "seed": 0}})
    result = sake("dimension", cfg)
    assert result.exit_code == 0, result.output
    lines = result.output.strip().splitlines()
    assert lines[-1].split() == ["dimension", "2"]
    assert any(line.startswith("mle") for line in lines) and any(line.startswith("q test") for line in lines)
    assert sake("dimension", cfg, "--max-dim", "1").output.strip().splitlines()[-1].split() == ["dimension", "1"]


def test_the_public_estimate_takes_the_estimators_parameters_for_its_q_test():
    import sakecli

    X = generators.swiss_roll(800, seed=0)[0]
    res = sakecli.estimate_dimension(X)
    assert res["estimate"] == 2 and res["q"] == 2
    same = estimate_dimension(X, EmbedOptions())
    assert res["q_errors"].tobytes() == same["q_errors"].tobytes()  # the core's, at SAKE's defaults
    wider = sakecli.estimate_dimension(X, n_neighbors=12, max_dim=3)
    assert list(wider["q_candidates"]) == [1, 2] and wider["q_errors"].tobytes() != res["q_errors"].tobytes()
    with pytest.raises(ValueError, match="n_neighbors"):
        sakecli.estimate_dimension(X, n_neighbors=0)
    with pytest.raises(ValueError, match="max_dim"):
        sakecli.estimate_dimension(X, max_dim=0)
    with pytest.raises(TypeError):
        sakecli.estimate_dimension(X, not_a_parameter=1)
    with pytest.raises(ValueError, match="metric = 'precomputed' gives distances only"):
        sakecli.estimate_dimension(X, metric="precomputed")


def test_cli_dimension_refuses_a_distance_graph(write_config, sake, tmp_path):
    import scipy.sparse as sp

    from sakecli.core.graph import knn

    X = generators.swiss_roll(300, seed=0)[0]
    ind, dist = knn(X, 8)
    A = sp.csr_matrix((dist.ravel(), ind.ravel(), np.arange(0, ind.size + 1, 8)), shape=(300, 300))
    sp.save_npz(tmp_path / "graph.npz", A)
    cfg = write_config({"data": {"path": str(tmp_path / "graph.npz")}, "graph": {"metric": "precomputed"}})
    result = sake("dimension", cfg)
    assert result.exit_code == 2 and "graph.metric = 'precomputed' gives distances only" in result.output
