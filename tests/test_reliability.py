"""Reliability: bad input is a clear error (exit 2, nothing touched), faults lose nothing, artifacts cannot lie."""

import errno
import fcntl
import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sakecli import SAKE
from sakecli.core import solve as solve_mod
from sakecli.data.generators import flat_patch, swiss_roll

from .conftest import snapshot

ROLL = {"data": {"generator": "swiss_roll", "n": 500, "seed": 0}, "dim": 2, "graph": {"k": 10},
        "neighborhoods": {"K": 12}}


@pytest.fixture
def done_run(sake, write_config, tmp_path):
    """A finished run in tmp_path/run and the bytes of its artifacts."""
    assert sake("run", write_config(ROLL), "-q").exit_code == 0
    return snapshot(str(tmp_path / "run"))


def _bad(sake, write_config, tmp_path, done_run, cfg, *needles, name="bad.yaml"):
    """Run a bad config into the finished run's folder: exit 2, message, artifacts byte-identical."""
    res = sake("run", write_config({**cfg, "output": str(tmp_path / "run")}, name))
    assert res.exit_code == 2, res.output
    assert res.output.startswith("Error:") and "Traceback" not in res.output
    for needle in needles:
        assert needle in res.output, res.output
    assert snapshot(str(tmp_path / "run")) == done_run
    return res


def _save(tmp_path, name, X):
    path = tmp_path / name
    np.save(path, X)
    return {"path": str(path)}


def test_nan_rows_are_named(sake, write_config, tmp_path, done_run):
    X, _ = swiss_roll(300, seed=0)
    X[[3, 7, 11]] = np.nan
    X[20, 1] = np.inf
    _bad(sake, write_config, tmp_path, done_run, {**ROLL, "data": _save(tmp_path, "nan.npy", X)},
         "4 rows with NaN or inf", "rows 3, 7, 11, 20")


def test_fewer_points_than_K_plus_one(sake, write_config, tmp_path, done_run):
    X, _ = swiss_roll(12, seed=0)
    _bad(sake, write_config, tmp_path, done_run, {**ROLL, "data": _save(tmp_path, "few.npy", X)},
         "neighborhoods.K = 12", "K+1 = 13")


@pytest.mark.parametrize("dim,needle", [(4, "dim = 4 must not exceed the data's dimension D = 3"),
                                        (0, "'dim' must be a positive integer")])
def test_dim_out_of_range(sake, write_config, tmp_path, done_run, dim, needle):
    _bad(sake, write_config, tmp_path, done_run, {**ROLL, "dim": dim, "neighborhoods": {"K": 12}}, needle)


def test_k_and_K_out_of_range(sake, write_config, tmp_path, done_run):
    X, _ = swiss_roll(40, seed=0)
    data = _save(tmp_path, "small.npy", X)
    _bad(sake, write_config, tmp_path, done_run, {**ROLL, "data": data, "graph": {"k": 45}}, "graph.k = 45")
    _bad(sake, write_config, tmp_path, done_run, {**ROLL, "graph": {"k": 0}}, "'graph.k' must be at least 1")
    _bad(sake, write_config, tmp_path, done_run, {**ROLL, "neighborhoods": {"K": 2}}, "'neighborhoods.K' must be at least dim + 2")


def test_empty_and_wrongly_shaped_files(sake, write_config, tmp_path, done_run):
    (tmp_path / "empty.csv").write_text("")
    _bad(sake, write_config, tmp_path, done_run, {**ROLL, "data": {"path": str(tmp_path / "empty.csv")}}, "empty")
    _bad(sake, write_config, tmp_path, done_run, {**ROLL, "data": _save(tmp_path, "cube.npy", np.zeros((4, 4, 4)))},
         "shape (4, 4, 4)")
    _bad(sake, write_config, tmp_path, done_run, {**ROLL, "data": _save(tmp_path, "none.npy", np.zeros((0, 3)))},
         "empty or too small")
    (tmp_path / "junk.npy").write_bytes(b"not a numpy file")
    _bad(sake, write_config, tmp_path, done_run, {**ROLL, "data": {"path": str(tmp_path / "junk.npy")}},
         "cannot read .npy file")


def test_unknown_key_suggests_the_closest(sake, write_config, tmp_path, done_run):
    _bad(sake, write_config, tmp_path, done_run, {**ROLL, "neighborhoods": {"KK": 12}},
         "unknown config key 'neighborhoods.KK'", "did you mean 'K'?")
    _bad(sake, write_config, tmp_path, done_run, {**ROLL, "solv": {}}, "did you mean 'solve'?")


def test_image_folder_with_mixed_sizes(sake, write_config, tmp_path, done_run):
    import imageio.v3 as iio

    folder = tmp_path / "imgs"
    folder.mkdir()
    for i in range(4):
        iio.imwrite(folder / f"a{i}.png", np.zeros((8, 8), np.uint8))
    iio.imwrite(folder / "b.png", np.zeros((9, 8), np.uint8))
    _bad(sake, write_config, tmp_path, done_run, {**ROLL, "data": {"images": str(folder)}}, "differ in size")


def test_disconnected_graph_refused_then_embedded(sake, write_config, tmp_path):
    X1, _ = flat_patch(300, seed=1)
    X2, _ = flat_patch(200, seed=2)
    X = np.vstack([X1, X2 + 100.0])
    cfg = {**ROLL, "data": _save(tmp_path, "two.npy", X)}
    res = sake("run", write_config(cfg), "--set", "graph.components=refuse")
    assert res.exit_code == 2 and "disconnected" in res.output and "2 components of sizes 300, 200" in res.output
    assert not os.path.exists(tmp_path / "run" / "graph.h5")
    res = sake("run", write_config(cfg), "-q")  # the default: each component, with a warning
    assert res.exit_code == 0, res.output
    assert "warning: the proximity graph (graph.k = 10) has 2 components of sizes 300, 200" in res.output
    with h5py.File(tmp_path / "run" / "embedding.h5") as f:
        Z = f["Z"][()]
        assert Z.shape == (500, 2) and np.isfinite(Z).all()
        # both pieces are flat, so each is recovered exactly
        from sakecli.core.quality import affine_error

        assert affine_error(Z[:300], flat_patch(300, seed=1)[1]) < 1e-6
        assert affine_error(Z[300:], flat_patch(200, seed=2)[1]) < 1e-6
    res = sake("run", write_config(cfg), "-q", "--set", "graph.components=largest")
    assert res.exit_code == 0, res.output
    with h5py.File(tmp_path / "run" / "embedding.h5") as f:
        assert f["Z"].shape == (300, 2)
        np.testing.assert_array_equal(f["input_rows"][()], np.arange(300))


def test_degenerate_neighborhoods_give_no_nan(sake, write_config, tmp_path):
    # a flat patch with a collinear tail: neighborhoods on the tail have rank 1 < dim
    rng = np.random.default_rng(0)
    patch = np.column_stack([rng.uniform(0, 1, (400, 2)), np.zeros(400)])
    tail = np.column_stack([1.0 + np.linspace(0.02, 0.6, 30), np.full(30, 0.5), np.zeros(30)])
    frame = np.linalg.qr(rng.standard_normal((3, 3)))[0]
    X = np.vstack([patch, tail]) @ frame.T
    res = sake("run", write_config({**ROLL, "data": _save(tmp_path, "tail.npy", X), "graph": {"k": 8},
                                    "neighborhoods": {"K": 12}}))
    assert res.exit_code == 0, res.output
    assert "degenerate neighborhoods" in res.output
    with h5py.File(tmp_path / "run" / "embedding.h5") as f:
        assert np.isfinite(f["Z"][()]).all()
    with h5py.File(tmp_path / "run" / "local.h5") as f:
        assert f.attrs["n_degenerate"] > 0


def test_eigensolver_retries_then_falls_back(monkeypatch):
    X, U = swiss_roll(400, seed=0)
    real = solve_mod.spla.eigsh
    calls = []

    def flaky(*a, **k):
        calls.append(1)
        if len(calls) == 1:
            raise solve_mod.spla.ArpackNoConvergence("no convergence", np.zeros(0), np.zeros((400, 0)))
        return real(*a, **k)

    monkeypatch.setattr(solve_mod.spla, "eigsh", flaky)
    Z = SAKE(n_neighbors=10, n_geodesic_neighbors=12).fit_transform(X)
    assert len(calls) == 2 and np.isfinite(Z).all()

    def broken(*a, **k):
        raise solve_mod.spla.ArpackNoConvergence("no convergence", np.zeros(0), np.zeros((400, 0)))

    monkeypatch.setattr(solve_mod.spla, "eigsh", broken)
    Z2 = SAKE(n_neighbors=10, n_geodesic_neighbors=12).fit_transform(X)  # dense fallback for small n
    from sakecli.core.quality import affine_error

    assert affine_error(Z2, Z) < 1e-6  # the same embedding as the Lanczos one
    monkeypatch.setattr(solve_mod, "DENSE_FALLBACK_MAX", 10)
    with pytest.raises(solve_mod.SolverError, match="did not converge"):
        solve_mod.lowest_eigenvectors(__import__("scipy.sparse").sparse.identity(400, format="csr"), 2)


def test_foreign_hdf5_at_an_artifact_path_is_refused_untouched(sake, write_config, tmp_path, done_run):
    path = tmp_path / "run" / "local.h5"
    with h5py.File(path, "w") as f:
        f["Y"] = np.zeros(3)
    foreign = path.read_bytes()
    res = sake("run", write_config(ROLL))
    assert res.exit_code == 2 and "is not a sakecli artifact" in res.output, res.output
    assert path.read_bytes() == foreign
    assert snapshot(str(tmp_path / "run")) == {**done_run, "local.h5": foreign}  # nothing else written


def test_second_run_on_a_locked_folder_refuses(sake, write_config, tmp_path, done_run):
    with open(tmp_path / "run" / ".sake.lock", "a+") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        res = sake("run", write_config(ROLL), "--force")
        assert res.exit_code == 2 and "another sake process" in res.output
    assert snapshot(str(tmp_path / "run")) == done_run


def test_full_disk_keeps_the_old_artifact(sake, write_config, tmp_path, done_run, monkeypatch):
    import sakecli.artifacts as art

    def no_space(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(art.h5py, "File", no_space)
    res = sake("run", write_config(ROLL), "--force")
    assert res.exit_code == 2 and "no space left" in res.output
    monkeypatch.undo()
    assert snapshot(str(tmp_path / "run")) == done_run


def _kill_during(tmp_path, cfg_path, marker):
    """Start `sake run`, SIGKILL it once ``marker`` exists (the stage after it is running)."""
    proc = subprocess.Popen([sys.executable, "-m", "sakecli.cli", "run", cfg_path, "-q"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while not os.path.exists(marker) and time.time() < deadline and proc.poll() is None:
        time.sleep(0.01)
    time.sleep(0.05)  # well inside the next stage, which takes about a second on 30k points
    killed = proc.poll() is None
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    return killed


def test_sigkill_during_local_and_solve_then_resume(sake, write_config, tmp_path):
    cfg = {"data": {"generator": "swiss_roll", "n": 30000, "seed": 0}, "dim": 2, "graph": {"k": 10},
           "neighborhoods": {"K": 30}}
    clean = write_config({**cfg, "output": str(tmp_path / "clean")}, "clean.yaml")
    assert sake("run", clean, "-q").exit_code == 0
    with h5py.File(tmp_path / "clean" / "embedding.h5") as f:
        Z_clean = f["Z"][()]
    path = write_config(cfg)
    run = tmp_path / "run"
    killed_local = _kill_during(tmp_path, path, str(run / "neighborhoods.h5"))
    assert not os.path.exists(run / "local.h5") or not killed_local
    killed_solve = _kill_during(tmp_path, path, str(run / "assemble.h5"))
    assert killed_local and killed_solve, "the run finished before it could be killed"
    assert not os.path.exists(run / "embedding.h5")
    res = sake("run", path)
    assert res.exit_code == 0
    assert "graph          skipped" in res.output and "solve          ran" in res.output
    with h5py.File(run / "embedding.h5") as f:
        assert f["Z"][()].tobytes() == Z_clean.tobytes()
    assert not [n for n in os.listdir(run) if ".tmp-" in n]


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(n=st.integers(1, 80), D=st.integers(1, 4), dim=st.integers(-1, 4), k=st.one_of(st.none(), st.integers(-1, 30)),
       K=st.one_of(st.none(), st.integers(-1, 40)), dup=st.booleans(), seed=st.integers(0, 10))
def test_property_cli_and_api_never_traceback(tmp_path_factory, n, D, dim, k, K, dup, seed):
    from click.testing import CliRunner

    from sakecli.cli import main

    rng = np.random.default_rng(seed)
    X = rng.standard_normal((n, D))
    if dup and n > 2:
        X[1] = X[0]
    folder = tmp_path_factory.mktemp("prop")
    np.save(folder / "x.npy", X)
    cfg = {"output": str(folder / "run"), "data": {"path": str(folder / "x.npy")}, "dim": dim,
           "graph": {"k": k}, "neighborhoods": {"K": K}}
    (folder / "c.yaml").write_text(yaml.safe_dump(cfg))
    res = CliRunner().invoke(main, ["run", str(folder / "c.yaml"), "-q"])
    assert res.exit_code in (0, 2), res.output
    if res.exit_code == 2:
        assert res.output.startswith("Error:") and "Traceback" not in res.output
    else:
        assert res.exception is None
        with h5py.File(folder / "run" / "embedding.h5") as f:
            Z = f["Z"][()]
        assert Z.shape == (n, dim) and np.isfinite(Z).all()
    try:
        Z = SAKE(n_components=dim, n_neighbors=k, n_geodesic_neighbors=K).fit_transform(X)
    except ValueError as exc:
        assert str(exc)
    else:
        assert Z.shape == (n, dim) and np.isfinite(Z).all()
