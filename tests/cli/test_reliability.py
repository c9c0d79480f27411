"""Reliability: bad input is a clear error (exit 2, nothing touched), faults lose nothing, artifacts cannot lie."""

import errno
import fcntl
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import warnings

import h5py
import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from sakecli import SAKE
from sakecli.core import solve as solve_mod
from sakecli.data.generators import flat_patch, swiss_roll
from sakecli.run.config import MAX_CONFIG_VALUES, expanded_size

from ..conftest import snapshot

ROLL = {
    "data": {"generator": "swiss_roll", "n": 500, "seed": 0},
    "dim": 2,
    "graph": {"k": 10},
    "neighborhoods": {"K": 12},
}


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
    _bad(
        sake,
        write_config,
        tmp_path,
        done_run,
        {**ROLL, "data": _save(tmp_path, "nan.npy", X)},
        "4 rows with NaN or inf",
        "rows 3, 7, 11, 20",
    )


def test_fewer_points_than_K_plus_one(sake, write_config, tmp_path, done_run):
    X, _ = swiss_roll(12, seed=0)
    _bad(
        sake,
        write_config,
        tmp_path,
        done_run,
        {**ROLL, "data": _save(tmp_path, "few.npy", X)},
        "neighborhoods.K = 12",
        "K+1 = 13",
    )


@pytest.mark.parametrize(
    "dim,needle", [(4, "dim = 4 must not exceed the data's dimension D = 3"), (0, "'dim' must be a positive integer")]
)
def test_dim_out_of_range(sake, write_config, tmp_path, done_run, dim, needle):
    _bad(sake, write_config, tmp_path, done_run, {**ROLL, "dim": dim, "neighborhoods": {"K": 12}}, needle)


def test_k_and_K_out_of_range(sake, write_config, tmp_path, done_run):
    X, _ = swiss_roll(40, seed=0)
    data = _save(tmp_path, "small.npy", X)
    _bad(sake, write_config, tmp_path, done_run, {**ROLL, "data": data, "graph": {"k": 45}}, "graph.k = 45")
    _bad(sake, write_config, tmp_path, done_run, {**ROLL, "graph": {"k": 0}}, "'graph.k' must be at least 1")
    _bad(
        sake,
        write_config,
        tmp_path,
        done_run,
        {**ROLL, "neighborhoods": {"K": 2}},
        "'neighborhoods.K' must be at least dim + 2",
    )


def test_empty_and_wrongly_shaped_files(sake, write_config, tmp_path, done_run):
    (tmp_path / "empty.csv").write_text("")
    _bad(sake, write_config, tmp_path, done_run, {**ROLL, "data": {"path": str(tmp_path / "empty.csv")}}, "empty")
    _bad(
        sake,
        write_config,
        tmp_path,
        done_run,
        {**ROLL, "data": _save(tmp_path, "cube.npy", np.zeros((4, 4, 4)))},
        "shape (4, 4, 4)",
    )
    _bad(
        sake,
        write_config,
        tmp_path,
        done_run,
        {**ROLL, "data": _save(tmp_path, "none.npy", np.zeros((0, 3)))},
        "empty or too small",
    )
    (tmp_path / "junk.npy").write_bytes(b"not a numpy file")
    _bad(
        sake,
        write_config,
        tmp_path,
        done_run,
        {**ROLL, "data": {"path": str(tmp_path / "junk.npy")}},
        "cannot read .npy file",
    )


def test_unknown_key_suggests_the_closest(sake, write_config, tmp_path, done_run):
    _bad(
        sake,
        write_config,
        tmp_path,
        done_run,
        {**ROLL, "neighborhoods": {"KK": 12}},
        "unknown config key 'neighborhoods.KK'",
        "did you mean 'K'?",
    )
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
    res = sake(
        "run",
        write_config({**ROLL, "data": _save(tmp_path, "tail.npy", X), "graph": {"k": 8}, "neighborhoods": {"K": 12}}),
    )
    assert res.exit_code == 0, res.output
    assert "degenerate neighborhoods" in res.output
    with h5py.File(tmp_path / "run" / "embedding.h5") as f:
        assert np.isfinite(f["Z"][()]).all()
    with h5py.File(tmp_path / "run" / "local.h5") as f:
        assert f.attrs["n_degenerate"] > 0


def test_eigensolver_retries_then_falls_back(monkeypatch):
    X, U = swiss_roll(400, seed=0)
    monkeypatch.setattr(solve_mod, "DENSE_MAX", 0)  # Lanczos even for 400 points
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

    def spurious(*a, **k):  # converged, says ARPACK, but not eigenpairs: a failed attempt
        values, vectors = real(*a, **k)
        return values - 0.2 * values.max(), vectors

    monkeypatch.setattr(solve_mod.spla, "eigsh", spurious)
    Z3 = SAKE(n_neighbors=10, n_geodesic_neighbors=12).fit_transform(X)
    assert affine_error(Z3, Z) < 1e-6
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
    import sakecli.io.hdf5 as art

    def no_space(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(art.h5py, "File", no_space)
    res = sake("run", write_config(ROLL), "--force")
    assert res.exit_code == 2 and "no space left" in res.output
    monkeypatch.undo()
    assert snapshot(str(tmp_path / "run")) == done_run


def _kill_during(tmp_path, cfg_path, marker):
    """Start `sake run`, SIGKILL it once ``marker`` exists (the stage after it is running)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "sakecli.cli.main", "run", cfg_path, "-q"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.time() + 120
    while not os.path.exists(marker) and time.time() < deadline and proc.poll() is None:
        time.sleep(0.01)
    time.sleep(0.05)  # well inside the next stage, which takes about a second on 30k points
    killed = proc.poll() is None
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    return killed


def test_sigkill_during_local_and_solve_then_resume(sake, write_config, tmp_path):
    cfg = {
        "data": {"generator": "swiss_roll", "n": 30000, "seed": 0},
        "dim": 2,
        "graph": {"k": 10},
        "neighborhoods": {"K": 30},
    }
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


# -- issue 15: data loss ---------------------------------------------------------------------------------------------

FILE_ROLL = {"dim": 2, "graph": {"k": 10}, "neighborhoods": {"K": 12}}


@pytest.fixture
def file_run(sake, write_config, tmp_path):
    """A finished run on a .npy data file: (config path, data path, new-points path)."""
    X, _ = swiss_roll(500, seed=0)
    np.save(tmp_path / "data.npy", X)
    np.save(tmp_path / "new.npy", swiss_roll(20, seed=1)[0])
    cfg = write_config({**FILE_ROLL, "data": {"path": str(tmp_path / "data.npy")}})
    assert sake("run", cfg, "-q").exit_code == 0
    return cfg, str(tmp_path / "data.npy"), str(tmp_path / "new.npy")


def _bytes(path):
    return open(path, "rb").read()


def _refused(res, *needles):
    """A clear refusal: exit 2, an 'Error:' line (ours or click's usage error), no traceback, the needles."""
    assert res.exit_code == 2, res.output
    assert "Error:" in res.output and "Traceback" not in res.output, res.output
    for needle in needles:
        assert needle in res.output, res.output
    return res


@pytest.mark.parametrize("target", ["graph.h5", "embedding.h5", "data", "new", "config", "foreign", "fifo", "folder"])
def test_transform_output_never_replaces_an_input_or_foreign_file(sake, file_run, tmp_path, target):
    cfg, data, new = file_run
    run = str(tmp_path / "run")
    paths = {
        "graph.h5": os.path.join(run, "graph.h5"),
        "embedding.h5": os.path.join(run, "embedding.h5"),
        "data": data,
        "new": new,
        "config": cfg,
        "foreign": str(tmp_path / "notes.h5"),
        "fifo": str(tmp_path / "pipe.h5"),
        "folder": str(tmp_path / "folder.h5"),
    }
    out = paths[target]
    if target == "foreign":
        (tmp_path / "notes.h5").write_text("my notes")
    elif target == "fifo":
        os.mkfifo(out)
    elif target == "folder":
        os.mkdir(out)
    before = None if target in ("fifo", "folder") else _bytes(out)
    run_before = snapshot(run)
    _refused(_with_time_limit(sake, "transform", cfg, "--data", new, "-o", out))  # opening a FIFO would block
    if before is not None:
        assert _bytes(out) == before
    assert snapshot(run) == run_before


def test_transform_refuses_while_another_sake_works_in_the_run_folder(sake, file_run, tmp_path):
    cfg, _, new = file_run
    run_before = snapshot(str(tmp_path / "run"))
    with open(tmp_path / "run" / ".sake.lock", "a+") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)  # a `sake run` rewriting the fitted artifacts
        _refused(sake("transform", cfg, "--data", new, "-o", str(tmp_path / "t.h5")), "another sake process")
    assert not os.path.exists(tmp_path / "t.h5") and snapshot(str(tmp_path / "run")) == run_before


def test_transform_output_may_replace_its_own_earlier_result(sake, file_run, tmp_path):
    cfg, _, new = file_run
    out = str(tmp_path / "t.h5")
    assert sake("transform", cfg, "--data", new, "-o", out).exit_code == 0
    res = sake("transform", cfg, "--data", new, "-o", out)
    assert res.exit_code == 0, res.output


def test_only_temporary_files_sakecli_made_are_removed(sake, write_config, tmp_path):
    from sakecli.io.safety import MAGIC, TEMP_TAG

    user = tmp_path / "userdir"
    user.mkdir()
    notes = [user / ".notes.tmp-2024", user / ".graph.h5.sakecli-tmp-999"]  # a user's file, even with our pattern
    for path in notes:
        path.write_text("notes")
    leftover = str(user / f".local.h5{TEMP_TAG}k3x9q2ab")  # left by a killed run
    with h5py.File(leftover, "w") as f:
        f.attrs["_writer"] = MAGIC
    res = sake("graph", write_config({**ROLL, "output": str(user)}))
    assert res.exit_code == 0, res.output
    assert [p.read_text() for p in notes] == ["notes", "notes"]
    assert not os.path.exists(leftover)


def test_data_under_an_artifact_name_is_refused_untouched(sake, write_config, tmp_path):
    dd = tmp_path / "dd"
    dd.mkdir()
    with h5py.File(dd / "graph.h5", "w") as f:
        f["X"] = swiss_roll(300, seed=0)[0]
    before = _bytes(dd / "graph.h5")
    res = sake("run", write_config({**ROLL, "data": {"path": str(dd / "graph.h5")}, "output": str(dd)}))
    assert res.exit_code == 2 and "is the output folder's graph.h5" in res.output, res.output
    assert _bytes(dd / "graph.h5") == before
    assert os.listdir(dd) == ["graph.h5"]


def test_foreign_file_at_a_later_artifact_name_is_refused_before_anything_is_written(
    sake, write_config, tmp_path, done_run
):
    (tmp_path / "run" / "embedding.h5").write_text("my embedding")
    expected = {**done_run, "embedding.h5": b"my embedding"}
    res = sake("run", write_config({**ROLL, "neighborhoods": {"K": 14}}))
    assert res.exit_code == 2 and "embedding.h5' exists and is not a sakecli artifact" in res.output, res.output
    assert snapshot(str(tmp_path / "run")) == expected


def _two_pieces(tmp_path):
    X = np.vstack([flat_patch(300, seed=1)[0], flat_patch(8, seed=2)[0] * 0.05 + 100.0])
    return _save(tmp_path, "two.npy", X)


def test_switching_to_each_with_a_component_smaller_than_K_embeds_it(sake, write_config, tmp_path):
    cfg = {**ROLL, "data": _two_pieces(tmp_path), "graph": {"k": 6, "components": "largest"}}
    assert sake("run", write_config(cfg), "-q").exit_code == 0
    res = sake("run", write_config(cfg), "-q", "--set", "graph.components=each")
    assert res.exit_code == 0, res.output  # the small component's points take it whole as their neighborhood
    with h5py.File(tmp_path / "run" / "embedding.h5") as f:
        assert f["Z"].shape == (308, 2) and np.isfinite(f["Z"][()]).all()


def test_error_in_a_later_stage_puts_the_replaced_artifacts_back(sake, write_config, tmp_path, done_run, monkeypatch):
    from sakecli.core import steps
    from sakecli.errors import SolverError

    def fail(*a, **k):
        raise SolverError("the eigensolver failed")

    monkeypatch.setattr(steps, "step_solve_components", fail)
    res = sake("run", write_config({**ROLL, "neighborhoods": {"K": 14}}))  # three stages rewritten, then solve fails
    assert res.exit_code == 2 and "the eigensolver failed" in res.output
    assert snapshot(str(tmp_path / "run")) == done_run
    assert not [n for n in os.listdir(tmp_path / "run") if ".sakecli-tmp-" in n]


# -- issue 15: silent wrong answers ----------------------------------------------------------------------------------


def _h5_case(tmp_path, case):
    """An HDF5 data file with one defect (or a link the fingerprint would miss)."""
    X, U = swiss_roll(300, seed=0)
    src = tmp_path / "source.h5"
    with h5py.File(src, "w") as f:
        f["X"] = X
    path = tmp_path / f"{case}.h5"
    with h5py.File(path, "w") as f:
        if case == "external_link":
            f["X"] = h5py.ExternalLink(str(src), "X")
        elif case == "external_link_missing":
            f["X"] = h5py.ExternalLink(str(tmp_path / "gone.h5"), "X")
        elif case == "virtual":
            layout = h5py.VirtualLayout(shape=X.shape, dtype=X.dtype)
            layout[:] = h5py.VirtualSource(str(src), "X", shape=X.shape)
            f.create_virtual_dataset("X", layout)
        elif case == "virtual_missing":
            layout = h5py.VirtualLayout(shape=X.shape, dtype=X.dtype)
            layout[:] = h5py.VirtualSource(str(tmp_path / "gone.h5"), "X", shape=X.shape)
            f.create_virtual_dataset("X", layout)
        elif case == "group":
            f.create_group("X")
        elif case == "soft_loop":
            f["X"] = h5py.SoftLink("/Y")
            f["Y"] = h5py.SoftLink("/X")
        elif case == "truth_bytes":
            f["X"] = X
            f["U"] = np.array([b"a"] * X.shape[0])
        elif case == "names_short":
            f["X"] = X
            f["names"] = np.array([b"p"] * 10)
        elif case == "complex":
            f["X"] = X + 1j
    return {"path": str(path)}


H5_CASES = {
    "external_link": "external link",
    "external_link_missing": "external link",
    "virtual": "virtual",
    "virtual_missing": "virtual",
    "group": "is a group",
    "soft_loop": "cannot be opened",
    "truth_bytes": "must be numeric",
    "names_short": "'names'",
    "complex": "complex",
}


@pytest.mark.parametrize("case", sorted(H5_CASES))
def test_hdf5_inputs_that_escape_the_fingerprint_or_are_malformed_are_refused(
    sake, write_config, tmp_path, done_run, case
):
    _bad(sake, write_config, tmp_path, done_run, {**ROLL, "data": _h5_case(tmp_path, case)}, H5_CASES[case])


def test_K_too_small_for_the_affine_kernel_is_refused_by_config_and_core(sake, write_config, tmp_path, done_run):
    from sakecli.core.neighborhoods import minimum_neighborhood_size

    assert [minimum_neighborhood_size(d) for d in (1, 2, 3)] == [3, 4, 5]
    _bad(
        sake,
        write_config,
        tmp_path,
        done_run,
        {**ROLL, "neighborhoods": {"K": 3}},
        "'neighborhoods.K' must be at least dim + 2 = 4",
    )
    X, _ = swiss_roll(200, seed=0)
    with pytest.raises(ValueError, match="at least n_components \\+ 2 = 4"):
        SAKE(n_neighbors=3, n_geodesic_neighbors=3).fit(X)


def test_rows_equal_but_for_the_sign_of_zero_are_one_point():
    from sakecli.core.graph import merge_duplicates

    for D in (3, 70):  # sorted rows and hashed (wide) rows
        X = np.zeros((4, D))
        X[:, 1] = [1.0, 1.0, 2.0, 1.0]
        X[1, 0] = -0.0
        X[3, 2] = -0.0
        first, inverse = merge_duplicates(X)
        assert first.tolist() == [0, 2] and inverse.tolist() == [0, 0, 1, 0]


def test_complex_data_is_refused(sake, write_config, tmp_path, done_run):
    X = swiss_roll(300, seed=0)[0] + 0.5j
    _bad(sake, write_config, tmp_path, done_run, {**ROLL, "data": _save(tmp_path, "c.npy", X)}, "complex")


def test_new_points_out_of_range_are_refused(sake, file_run, tmp_path):
    cfg, _, new = file_run
    np.save(tmp_path / "huge.npy", np.load(new) * 1e300)
    _refused(sake("transform", cfg, "--data", tmp_path / "huge.npy", "-o", tmp_path / "t.h5"), "rescale")
    assert not os.path.exists(tmp_path / "t.h5")


def test_plot_writes_exactly_the_file_it_reports(sake, done_run, tmp_path):
    art = tmp_path / "run" / "embedding.h5"
    _refused(sake("plot", art, "-o", tmp_path / "out" / "p13"), "ending in .png")
    assert not os.path.exists(tmp_path / "out" / "p13.png") and not os.path.exists(tmp_path / "out" / "p13")
    res = sake("plot", art, "-o", tmp_path / "out" / "p13.png")
    assert res.exit_code == 0 and str(tmp_path / "out" / "p13.png") in res.output
    assert _bytes(tmp_path / "out" / "p13.png")[:8] == b"\x89PNG\r\n\x1a\n"


# -- issue 15: hangs and resource exhaustion -------------------------------------------------------------------------


def _cli(*args, timeout=300):
    """Run `sake` in a subprocess with a time limit: (exit code, stdout + stderr)."""
    proc = subprocess.run(
        [sys.executable, "-m", "sakecli.cli.main", *map(str, args)], capture_output=True, text=True, timeout=timeout
    )
    return proc.returncode, proc.stdout + proc.stderr


def _alias_bomb(levels=9, width=9):
    """A YAML flow list whose aliases expand to width**levels values (a few hundred bytes)."""
    names = "abcdefghijklmnop"
    parts = ["&a [" + ",".join(["1"] * width) + "]"]
    for i in range(1, levels):
        parts.append(f"&{names[i]} [" + ",".join([f"*{names[i - 1]}"] * width) + "]")
    return "[" + ",".join(parts) + "]"


@pytest.mark.parametrize("where", ["dim", "set", "deform_name"])
def test_yaml_alias_expansion_is_refused_after_bounded_work_with_a_short_message(write_config, tmp_path, where):
    bomb = _alias_bomb()
    if where == "deform_name":
        path = tmp_path / "d.yaml"
        path.write_text(f"output: {tmp_path / 'd'}\ninput: x.off\nhandles:\n  - name: {bomb}\n    indices: [1]\n")
        args = ("deform", path)
    elif where == "set":
        args = ("run", write_config(ROLL), "--set", f"dim={bomb}")
    else:
        path = tmp_path / "bomb.yaml"
        path.write_text(f"output: {tmp_path / 'run'}\ndata: {{generator: swiss_roll}}\ndim: {bomb}\n")
        args = ("run", path)
    assert len(bomb) < 300
    # the work is bounded by the count, not by a clock: the check visits one node past the limit and stops
    # (the bomb stands for 9**9 values; loaded, its aliases share one list per level)
    loaded = yaml.safe_load(bomb)
    assert expanded_size(loaded) == MAX_CONFIG_VALUES + 1
    # a subprocess: an expansion in memory would not stop at an alarm; the timeout only guards against a hang
    code, out = _cli(*args, timeout=300)
    assert code == 2 and "expands to more than" in out and "Traceback" not in out, out[:500]
    assert len(out) < 500, len(out)


def test_long_values_are_cut_in_messages(sake, write_config, tmp_path):
    res = _refused(sake("run", write_config({**ROLL, "dim": "x" * 100000})))
    assert len(res.output) < 300, len(res.output)
    res = _refused(sake("run", write_config({**ROLL, "dim": list(range(5000))})))
    assert len(res.output) < 300, len(res.output)


def test_special_files_in_an_image_folder_are_not_read(write_config, tmp_path):
    import imageio.v3 as iio

    folder = tmp_path / "imgs"
    folder.mkdir()
    rng = np.random.default_rng(0)
    for i in range(40):
        iio.imwrite(folder / f"a{i:02d}.png", (rng.random((6, 6)) * 255).astype(np.uint8))
    os.mkfifo(folder / "zz.png")  # a reader that opens it blocks forever
    os.mkfifo(folder / "truth.npy")
    cfg = write_config({"data": {"images": str(folder)}, "dim": 2, "graph": {"k": 8}, "neighborhoods": {"K": 12}})
    code, out = _cli("graph", cfg, "-q")
    assert code in (0, 2) and "Traceback" not in out, out
    assert code == 2 and "truth.npy' is not a regular file" in out, out
    os.remove(folder / "truth.npy")
    code, out = _cli("graph", cfg, "-q")
    assert code == 0, out
    with h5py.File(tmp_path / "run" / "graph.h5") as f:
        assert f.attrs["n_input"] == 40  # the FIFO is no image


# -- issue 15: crashes -----------------------------------------------------------------------------------------------


def _deform_config(tmp_path, **extra):
    """A small deform config on a bar point set (.npy) with two handle groups."""
    from sakecli.core.deform.mesh import bar_mesh

    V, _ = bar_mesh(segments=16)
    np.save(tmp_path / "bar.npy", V)
    cfg = {
        "output": str(tmp_path / "d"),
        "input": str(tmp_path / "bar.npy"),
        "neighborhoods": {"K": 12},
        "handles": [
            {"name": "bottom", "box": {"min": [-1, -1, -1], "max": [1, 1, 0.1]}},
            {
                "name": "top",
                "box": {"min": [-1, -1, 3.9], "max": [1, 1, 5]},
                "motion": {"axis": [0, 0, 1], "angle": 30, "center": [0, 0, 4], "translate": [0.1, 0, 0]},
            },
        ],
    }
    cfg.update(extra)
    return cfg


def test_sigint_during_an_artifact_write_is_never_swallowed(sake, write_config, tmp_path, done_run, monkeypatch):
    import sakecli.io.safety as art

    real = art.GuardedFile._write_bytes
    calls = []

    def interrupted(self, data):
        calls.append(1)
        if len(calls) == 3:
            os.kill(os.getpid(), signal.SIGINT)  # arrives while HDF5 is inside a write
        return real(self, data)

    monkeypatch.setattr(art.GuardedFile, "_write_bytes", interrupted)
    res = sake("run", write_config(ROLL), "--force")
    assert res.exit_code == 130 and "Interrupted" in res.output, res.output
    monkeypatch.undo()
    assert snapshot(str(tmp_path / "run")) == done_run  # nothing half-written, no temp file
    assert not [n for n in os.listdir(tmp_path / "run") if ".sakecli-tmp-" in n]


def test_an_interrupt_inside_a_native_callback_waits_for_sakecli_code(monkeypatch):
    import types

    from sakecli.cli import signals

    def frame(path, back=None):
        return types.SimpleNamespace(f_code=types.SimpleNamespace(co_filename=path, co_name="f"), f_back=back)

    monkeypatch.setattr(signals, "INTERRUPT_RETRY_SECONDS", 30.0)
    ours = frame(os.path.join(os.sep, "x", "sakecli", "core", "local.py"))
    assert (
        signals.interrupt(signal.SIGINT, frame(os.path.join(os.sep, "x", "numba", "core", "serialize.py"), ours))
        is None
    )  # inside numba's cache loader: not raised there
    assert signals.retry_pending and signal.getitimer(signal.ITIMER_REAL)[0] > 0
    assert signals.interrupt(signal.SIGALRM, frame(os.path.join(os.sep, "lib", "weakref.py"), ours)) is None
    with pytest.raises(KeyboardInterrupt):
        signals.interrupt(signal.SIGALRM, ours)  # the retry, back in sakecli's code
    assert not signals.retry_pending and signal.getitimer(signal.ITIMER_REAL)[0] == 0


@pytest.mark.slow
def test_sigint_at_random_moments_always_exits_130(tmp_path, write_config):
    import random

    cfg = write_config(
        {
            "data": {"generator": "swiss_roll", "n": 20000, "seed": 0},
            "dim": 2,
            "graph": {"k": 10},
            "neighborhoods": {"K": 30},
        }
    )
    rnd = random.Random(0)
    for trial in range(16):
        run = tmp_path / "run"
        proc = subprocess.Popen(
            [sys.executable, "-m", "sakecli.cli.main", "run", cfg, "-q", "--force"],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        marker = run / ("graph.h5" if trial % 2 else "neighborhoods.h5")
        deadline = time.time() + 120
        while (
            not (marker.exists() and marker.stat().st_mtime > deadline - 120)
            and proc.poll() is None
            and time.time() < deadline
        ):
            time.sleep(0.005)
        time.sleep(rnd.uniform(0.0, 0.6))
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=120)
        assert proc.returncode in (0, 130), (trial, proc.returncode, out[-500:])
        assert "Exception ignored" not in out and "Traceback" not in out, out[-500:]
        if proc.returncode == 0:
            continue
        assert "Interrupted" in out
        assert not [n for n in os.listdir(run) if ".sakecli-tmp-" in n] or proc.returncode == 130


@pytest.mark.parametrize("where", ["data", "truth", "transform", "deform_input", "indices_file"])
def test_zero_byte_npy_is_a_clear_error(sake, write_config, tmp_path, file_run, where):
    empty = tmp_path / "empty.npy"
    empty.write_bytes(b"")
    cfg, _, _ = file_run
    if where == "data":
        res = sake("run", write_config({**FILE_ROLL, "data": {"path": str(empty)}}, "e.yaml"))
    elif where == "truth":
        import imageio.v3 as iio

        folder = tmp_path / "imgs"
        folder.mkdir()
        for i in range(3):
            iio.imwrite(folder / f"a{i}.png", np.full((4, 4), i * 50, np.uint8))
        (folder / "truth.npy").write_bytes(b"")
        res = sake("run", write_config({**FILE_ROLL, "data": {"images": str(folder)}}, "e.yaml"))
    elif where == "transform":
        res = sake("transform", cfg, "--data", empty, "-o", tmp_path / "t.h5")
    elif where == "deform_input":
        res = sake("deform", write_config(_deform_config(tmp_path, input=str(empty)), "d.yaml"))
    else:
        d = _deform_config(tmp_path)
        d["handles"][0] = {"name": "bottom", "indices_file": str(empty)}
        res = sake("deform", write_config(d, "d.yaml"))
    _refused(res, "empty")


@pytest.mark.parametrize(
    "scale,needle", [(1e55, "overflow"), (1e160, "overflow"), (1e-55, "underflow"), (1e-310, "underflow")]
)
def test_coordinates_outside_the_dynamic_range_are_refused(sake, write_config, tmp_path, done_run, scale, needle):
    X = swiss_roll(300, seed=0)[0] * scale
    _bad(sake, write_config, tmp_path, done_run, {**ROLL, "data": _save(tmp_path, "s.npy", X)}, needle, "rescale")


@pytest.mark.parametrize("scale", [1e55, 1e-55])
def test_api_refuses_coordinates_outside_the_dynamic_range(scale):
    with pytest.raises(ValueError, match="rescale the data"):
        SAKE(n_neighbors=10, n_geodesic_neighbors=12).fit(swiss_roll(300, seed=0)[0] * scale)


def test_coordinates_inside_the_dynamic_range_are_embedded_at_their_scale():
    X = swiss_roll(300, seed=0)[0]
    size = np.abs(SAKE(n_neighbors=10, n_geodesic_neighbors=12).fit_transform(X)).max()
    for scale in (1e45, 1e-45):
        Zs = SAKE(n_neighbors=10, n_geodesic_neighbors=12).fit_transform(X * scale)
        assert np.isfinite(Zs).all()
        assert 0.5 < np.abs(Zs).max() / (scale * size) < 2.0  # the metric rescale keeps the input's units


CONFIG_TEXTS = {
    "non_utf8": (b"output: run\ndim: \xff\xfe\n", "not UTF-8"),
    "integer_key": (b"output: run\n1: 2\ndata: {generator: swiss_roll}\n", "must be a name"),
    "nul_in_output": (b'output: "ru\\0n"\ndata: {generator: swiss_roll}\n', "NUL"),
    "deep_nesting": (b"dim: " + b"[" * 5000 + b"]" * 5000 + b"\n", "Error:"),
    "recursive_alias": (b"output: run\ndim: &a [*a]\n", "expands to more than"),
}


@pytest.mark.parametrize("case", sorted(CONFIG_TEXTS))
def test_malformed_config_files_are_clear_errors(sake, tmp_path, case):
    text, needle = CONFIG_TEXTS[case]
    (tmp_path / "c.yaml").write_bytes(text)
    _refused(sake("run", tmp_path / "c.yaml"), needle)


BAD_VALUES = {
    "solve.seed=-1": "'solve.seed' must be at least 0",
    "solve.seed=4294967296": "'solve.seed' must be between 0 and",
    "solve.modes=1000000": "'solve.modes' must be between",
    "data.noise=-1": "'data.noise' must be at least 0",
    "data.noise=.nan": "'data.noise' must be a finite number",
    "data.params={noise: -1}": "'data.params.noise' must be at least 0",
    "solve.tol=.inf": "'solve.tol' must be a finite number",
    "data.n=0": "'data.n' must be at least 1",
}


@pytest.mark.parametrize("override", sorted(BAD_VALUES))
def test_out_of_range_config_values_are_refused_before_any_stage(sake, write_config, tmp_path, done_run, override):
    _refused(sake("run", write_config(ROLL), "--set", override), BAD_VALUES[override])
    assert snapshot(str(tmp_path / "run")) == done_run


def test_modes_beyond_the_points_are_refused_before_any_stage(sake, write_config, tmp_path, done_run):
    X = swiss_roll(60, seed=0)[0]
    _bad(
        sake,
        write_config,
        tmp_path,
        done_run,
        {**ROLL, "data": _save(tmp_path, "s.npy", X), "solve": {"modes": 100}},
        "solve.modes = 100 must be smaller",
    )


def test_identical_points_are_a_clear_error(sake, write_config, tmp_path, done_run):
    _bad(
        sake,
        write_config,
        tmp_path,
        done_run,
        {**ROLL, "data": _save(tmp_path, "same.npy", np.ones((50, 3)))},
        "the data has 1 distinct points",
    )


@pytest.mark.parametrize("n_distinct", [1, 2])
def test_api_names_too_few_distinct_points(n_distinct):
    X = np.ones((50, 3))
    X[: n_distinct - 1] = 0.0
    for k, K in ((None, None), (3, 4)):
        with pytest.raises(ValueError, match=f"the data has {n_distinct} distinct points; .* needs at least 5"):
            SAKE(n_neighbors=k, n_geodesic_neighbors=K).fit(X)


def test_dimension_max_dim_must_be_positive(sake, write_config):
    _refused(sake("dimension", write_config(ROLL), "--max-dim", "0"), "--max-dim")


DEFORM_VALUES = {
    "weights.handle=.nan": "'weights.handle' must be a finite number",
    "weights.handle=0": "'weights.handle' must be greater than 0, got 0",
    "weights.volume=-1": "'weights.volume' must be greater than 0, got -1",
    "poles=-3": "'poles' must be at least 0, got -3",
    "mesh_out=/tmp/elsewhere.npy": "'mesh_out' must be a file name inside output",
    "mesh_out=../up.npy": "'mesh_out' must be a file name inside output",
}


@pytest.mark.parametrize("override", sorted(DEFORM_VALUES))
def test_deform_values_and_paths_are_validated(sake, write_config, tmp_path, override):
    res = sake("deform", write_config(_deform_config(tmp_path), "d.yaml"), "--set", override)
    _refused(res, DEFORM_VALUES[override])
    assert not os.path.exists(tmp_path / "up.npy") and not os.path.exists(tmp_path / "d")


def test_deform_translation_beyond_the_range_is_refused(sake, write_config, tmp_path):
    d = _deform_config(tmp_path)
    d["handles"][1]["motion"]["translate"] = [1e300, 0, 0]
    _refused(sake("deform", write_config(d, "d.yaml")), "magnitude at most")


def test_deform_never_overwrites_its_input_or_a_foreign_mesh(sake, write_config, tmp_path):
    d = _deform_config(tmp_path, output=str(tmp_path), mesh_out="bar.npy")  # the input itself
    before = _bytes(tmp_path / "bar.npy")
    _refused(sake("deform", write_config(d, "d.yaml")), "the input geometry")
    assert _bytes(tmp_path / "bar.npy") == before
    (tmp_path / "mine.npy").write_bytes(b"user data")
    d = _deform_config(tmp_path, output=str(tmp_path), mesh_out="mine.npy")
    _refused(sake("deform", write_config(d, "d.yaml")), "was not written by `sake deform`")
    assert _bytes(tmp_path / "mine.npy") == b"user data"
    d = _deform_config(tmp_path)  # its own earlier result is replaced
    assert sake("deform", write_config(d, "d.yaml"), "-q").exit_code == 0
    assert sake("deform", write_config(d, "d.yaml"), "-q").exit_code == 0


def test_complex_deform_input_is_refused(sake, write_config, tmp_path):
    from sakecli.core.deform.mesh import bar_mesh

    np.save(tmp_path / "c.npy", bar_mesh(segments=16)[0] + 1j)
    _refused(sake("deform", write_config(_deform_config(tmp_path, input=str(tmp_path / "c.npy")), "d.yaml")), "complex")


@pytest.mark.parametrize(
    "out,needle", [("x.jpg", "ending in .png"), ("x.xyz", "ending in .png"), ("file.txt/x.png", "cannot write")]
)
def test_plot_output_paths(sake, done_run, tmp_path, out, needle):
    (tmp_path / "file.txt").write_text("text")
    _refused(sake("plot", tmp_path / "run" / "embedding.h5", "-o", tmp_path / out), needle)
    assert (tmp_path / "file.txt").read_text() == "text"


def test_plot_into_an_unwritable_folder_is_a_clear_error(sake, done_run, tmp_path, monkeypatch):
    from matplotlib.figure import Figure

    def read_only(self, *a, **k):
        raise PermissionError(errno.EROFS, "Read-only file system", a[0] if a else None)

    monkeypatch.setattr(Figure, "savefig", read_only)
    _refused(sake("plot", tmp_path / "run" / "embedding.h5"), "Read-only file system", "choose a writable place")
    assert snapshot(str(tmp_path / "run")) == done_run


@pytest.mark.parametrize("case", ["no_user_attrs", "inputs_list", "user_attrs_number", "stage_unknown"])
def test_inspect_of_crafted_hdf5_is_a_clear_error(sake, tmp_path, done_run, case):
    path = tmp_path / "crafted.h5"
    import shutil

    shutil.copy(tmp_path / "run" / "graph.h5", path)
    with h5py.File(path, "r+") as f:
        if case == "no_user_attrs":
            del f.attrs["_user_attrs"]
        elif case == "inputs_list":
            f.attrs["_inputs"] = "[1,2]"
        elif case == "user_attrs_number":
            f.attrs["_user_attrs"] = "3"
        else:
            f.attrs["_stage"] = "nonsense"
    _refused(sake("inspect", path), "not a readable sakecli artifact")


def test_transform_places_a_single_new_point(sake, file_run, tmp_path):
    cfg, data, _ = file_run
    np.save(tmp_path / "one.npy", np.load(data)[:1] + 0.01)
    res = sake("transform", cfg, "--data", tmp_path / "one.npy", "-o", tmp_path / "one.h5")
    assert res.exit_code == 0, res.output
    with h5py.File(tmp_path / "one.h5") as f:
        Z = f["Z"][()]
    assert Z.shape == (1, 2) and np.isfinite(Z).all()


# -- issue 15: a full disk at every artifact write -------------------------------------------------------------------


def _count_writes(monkeypatch, fail_at=None):
    """Patch the writer's file handle: record the file of every write; raise ENOSPC at write ``fail_at``."""
    import sakecli.io.safety as art

    real = art.GuardedFile._write_bytes
    files = []

    def write(self, data):
        files.append(os.path.basename(self.name).split(".sakecli-tmp-")[0].lstrip("."))
        if fail_at is not None and len(files) - 1 == fail_at:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(self, data)

    monkeypatch.setattr(art.GuardedFile, "_write_bytes", write)
    return files


def _sampled_writes(files):
    """The first, a middle and the last write of each artifact: index -> artifact."""
    picks = {}
    for name in dict.fromkeys(files):
        at = [i for i, f in enumerate(files) if f == name]
        for i in (at[0], at[len(at) // 2], at[-1]):
            picks[i] = name
    return picks


def test_full_disk_at_every_artifact_write(sake, write_config, tmp_path, monkeypatch):
    from sakecli.io.hdf5 import read_artifact

    cfg = write_config(ROLL)
    files = _count_writes(monkeypatch)
    assert sake("run", cfg, "-q").exit_code == 0
    monkeypatch.undo()
    order = list(dict.fromkeys(files))
    assert order == ["graph.h5", "neighborhoods.h5", "local.h5", "assemble.h5", "embedding.h5"]
    run = tmp_path / "run"
    done = snapshot(str(run))
    for k, name in sorted(_sampled_writes(files).items()):
        for name_ in order:
            os.remove(run / name_)
        shutil.rmtree(run / ".sake-cache")  # else the stages are restored from the run cache, nothing written
        _count_writes(monkeypatch, fail_at=k)
        res = sake("run", cfg, "-q")
        monkeypatch.undo()
        _refused(res, f"no space left on the device while writing '{run / name}'")
        left = sorted(n for n in os.listdir(run) if n not in (".sake.lock", ".sake-cache"))
        assert left == sorted(order[: order.index(name)]), (k, left)  # the finished ones, no temp file
        for earlier in left:
            assert _bytes(run / earlier) == done[earlier]
            read_artifact(str(run / earlier))
        assert sake("run", cfg, "-q").exit_code == 0  # and the run resumes
        assert snapshot(str(run)) == done
    # a forced rerun over a finished one: every artifact stays as it was
    for k in (0, len(files) // 2, len(files) - 1):
        _count_writes(monkeypatch, fail_at=k)
        res = sake("run", cfg, "-q", "--force")
        monkeypatch.undo()
        _refused(res, "no space left on the device")
        assert snapshot(str(run)) == done


def test_full_disk_while_writing_transform_and_deform(sake, write_config, file_run, tmp_path, monkeypatch):
    cfg, _, new = file_run
    _count_writes(monkeypatch, fail_at=2)
    _refused(sake("transform", cfg, "--data", new, "-o", tmp_path / "t.h5"), "no space left on the device")
    monkeypatch.undo()
    d = write_config(_deform_config(tmp_path), "d.yaml")
    _count_writes(monkeypatch, fail_at=2)
    _refused(sake("deform", d, "-q"), "no space left on the device")
    monkeypatch.undo()
    assert not os.path.exists(tmp_path / "t.h5") and not os.path.exists(tmp_path / "d" / "deform.h5")
    assert not [n for n in os.listdir(tmp_path) if ".sakecli-tmp-" in n]


def _tmpfs(path, size):
    """Mount a tmpfs of ``size`` at path (root only); False when it cannot be mounted."""
    path.mkdir()
    try:
        return (
            subprocess.run(
                ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True, timeout=10
            ).returncode
            == 0
        )
    except (OSError, subprocess.SubprocessError):
        return False


@pytest.mark.slow
@pytest.mark.parametrize("size", ["420k", "600k"])  # full during the streamed local.h5, during assemble.h5
def test_real_full_disk_is_a_clean_error_without_a_crash(tmp_path, write_config, size):
    disk = tmp_path / "disk"
    if not _tmpfs(disk, size):
        pytest.skip("needs root to mount a small tmpfs")
    try:
        cfg = write_config({**ROLL, "output": str(disk / "run")})
        code, out = _cli("run", cfg, "-q", timeout=120)
        assert code == 2 and "no space left on the device while writing" in out, (code, out)
        assert "Traceback" not in out and "Segmentation" not in out
        assert not [n for n in os.listdir(disk / "run") if ".sakecli-tmp-" in n]
    finally:
        subprocess.run(["umount", str(disk)], capture_output=True, timeout=10)


# -- issue 15: no input or config ends in a traceback, a signal or a hang --------------------------------------------

#: seconds one property case may take before it counts as a hang
CASE_TIME_LIMIT = 60


class CaseTimeout(Exception):
    """A property case ran past CASE_TIME_LIMIT."""


def _with_time_limit(fn, *args):
    """Run fn(*args) with a SIGALRM time limit; CaseTimeout when it is exceeded."""

    def expire(signum, frame):
        raise CaseTimeout(f"ran past {CASE_TIME_LIMIT} s")

    old = signal.signal(signal.SIGALRM, expire)
    signal.alarm(CASE_TIME_LIMIT)
    try:
        return fn(*args)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


class Draw:
    """Weighted random choices for one property case (hypothesis picks the seed, and shrinks it)."""

    def __init__(self, seed):
        import random

        self.rnd = random.Random(seed)

    def pick(self, options):
        return self.rnd.choice(options)

    def integer(self, low, high):
        return self.rnd.randint(low, high)

    def bytes(self, size):
        return self.rnd.randbytes(self.rnd.randint(0, size))


def _points(draw):
    """An array of points with the oddities a user may feed: dtypes, shapes, special values, duplicates."""
    n = draw.pick([120, 60, 200] * 3 + [0, 1, 2, 5, 13])
    D = draw.pick([3, 3, 3, 4, 2, 1])
    rng = np.random.default_rng(draw.integer(0, 1000))
    X = rng.standard_normal((n, D))
    oddity = draw.pick(
        ["none"] * 24
        + ["nan", "huge", "tiny", "negzero", "dup", "same", "int", "float32", "complex", "bool", "1d", "3d"]
    )
    if oddity == "nan" and n:
        X[rng.integers(n)] = np.nan
    elif oddity == "huge":
        X *= 10.0 ** draw.pick([45, 55, 80, 300])
    elif oddity == "tiny":
        X *= 10.0 ** -draw.pick([45, 55, 80, 310])
    elif oddity == "negzero" and n > 1:
        X[1] = X[0]
        X[0, 0] = X[1, 0] = 0.0
        X[1, 0] = -0.0
    elif oddity == "dup" and n > 2:
        X[1:3] = X[0]
    elif oddity == "same":
        X[:] = 1.0
    elif oddity == "int":
        X = (X * 10).astype(np.int64)
    elif oddity == "float32":
        X = X.astype(np.float32)
    elif oddity == "complex":
        X = X + 1j
    elif oddity == "bool":
        X = X > 0
    elif oddity == "1d":
        X = X[:, 0]
    elif oddity == "3d" and n:
        X = X.reshape(n, D, 1)
    return X


def _h5_with(path, X, kind, folder):
    with h5py.File(folder / "src.h5", "w") as f:
        f["X"] = X
    with h5py.File(path, "w") as f:
        if kind == "plain":
            f["X"] = X
        elif kind == "external":
            f["X"] = h5py.ExternalLink(str(folder / "src.h5"), "X")
        elif kind == "virtual" and X.ndim >= 1:
            layout = h5py.VirtualLayout(shape=X.shape, dtype=X.dtype)
            layout[...] = h5py.VirtualSource(str(folder / ("src.h5" if X.size % 2 else "gone.h5")), "X", shape=X.shape)
            f.create_virtual_dataset("X", layout)
        elif kind == "group":
            f.create_group("X")
        else:
            f["X"] = h5py.SoftLink("/X")


def _write_data(draw, folder, X):
    """Write X as one of the data sources; returns the config's data section."""
    kind = draw.pick(
        ["npy"] * 4
        + ["csv", "h5", "images"] * 2
        + ["empty_npy", "truncated_npy", "junk_csv", "h5_link", "h5_virtual", "h5_group", "h5_loop", "generator"]
    )
    if kind == "npy":
        np.save(folder / "x.npy", X)
        return {"path": str(folder / "x.npy")}
    if kind in ("empty_npy", "truncated_npy"):
        np.save(folder / "x.npy", X)
        data = (folder / "x.npy").read_bytes()
        (folder / "x.npy").write_bytes(b"" if kind == "empty_npy" else data[: len(data) // 2])
        return {"path": str(folder / "x.npy")}
    if kind == "csv":
        np.savetxt(
            folder / "x.csv",
            np.atleast_2d(X.real if np.iscomplexobj(X) else X).reshape(X.shape[0], -1) if X.size else np.zeros((0, 1)),
            delimiter=",",
        )
        return {"path": str(folder / "x.csv")}
    if kind == "junk_csv":
        (folder / "x.csv").write_bytes(draw.bytes(60))
        return {"path": str(folder / "x.csv")}
    if kind.startswith("h5"):
        _h5_with(
            folder / "x.h5",
            X,
            {"h5": "plain", "h5_link": "external", "h5_virtual": "virtual", "h5_group": "group", "h5_loop": "loop"}[
                kind
            ],
            folder,
        )
        return {"path": str(folder / "x.h5")}
    if kind == "images":
        import imageio.v3 as iio

        images = folder / "imgs"
        images.mkdir()
        for i in range(draw.pick([40, 0, 3])):
            t = 2 * np.pi * i / 40
            iio.imwrite(
                images / f"i{i:02d}.png", (127 + 120 * np.sin(t + np.arange(16).reshape(4, 4))).astype(np.uint8)
            )
        special = draw.pick(["none", "fifo", "dir", "devlink", "truth_fifo", "truth_empty"])
        if special == "fifo":
            os.mkfifo(images / "zz.png")
        elif special == "dir":
            (images / "d.png").mkdir()
        elif special == "devlink":
            os.symlink("/dev/zero", images / "zero.png")
        elif special == "truth_fifo":
            os.mkfifo(images / "truth.npy")
        elif special == "truth_empty":
            (images / "truth.npy").write_bytes(b"")
        return {"images": str(images)}
    return {"generator": "swiss_roll", "n": draw.integer(-2, 80), "noise": draw.pick([0, -1, 0.1])}


ODD_VALUES = [None, -1, 0, 2.5, "2", True, [1], {"a": 1}, 10**30, float("nan"), "\x00"]
#: values a user may write for one key: words, sizes and addresses near the accepted ones
ODD_KEY_VALUES = {
    "solve.landmarks": ["auto", "none", "all", 5, 10**9, 1.5],
    "graph.denoise": ["auto", "none", "yes", False],
    "engine.kind": ["dask", "local", "spark"],
    "engine.workers": [1, 1000, 2**40],
    "engine.scheduler": [
        "",
        "garbage",
        "tcp://",
        "http://127.0.0.1:1",
        "tcp://127.0.0.1:1",
        "tcp://[::1]:99999",
        "tcp://127.0.0.1:abc",
        "inproc://x",
    ],
}


def _config(draw, folder, data):
    """A config with the odd keys and values a user may write; returns its YAML text."""
    cfg = {
        "output": str(folder / "run"),
        "data": data,
        "dim": draw.pick([2] * 12 + [1, 3, 0, -1]),
        "graph": {"k": draw.pick([None] * 8 + [8, 12, 1, -1, 30])},
        "neighborhoods": {"K": draw.pick([None] * 8 + [16, 4, 3, 40, -1])},
    }
    mutation = draw.pick(["none"] * 16 + ["odd_value"] * 2 + ["odd_key", "int_key", "alias"])
    if mutation == "odd_value":
        key = draw.pick(
            [
                "dim",
                "graph.k",
                "neighborhoods.K",
                "solve.modes",
                "solve.seed",
                "solve.tol",
                "local.chunk_size",
                "output",
                "graph.components",
                "graph.denoise",
                "solve.landmarks",
                "engine.kind",
                "engine.workers",
                "engine.scheduler",
            ]
        )
        node, *rest = key.split(".")
        value = draw.pick(ODD_VALUES + ODD_KEY_VALUES.get(key, []))
        if rest:
            cfg.setdefault(node, {})[rest[0]] = value
        else:
            cfg[node] = value
    elif mutation == "odd_key":
        cfg[draw.pick(["dimm", "solv", "graph.k"])] = 1
    text = yaml.safe_dump(cfg)
    if mutation == "int_key":
        text += "7: 8\n"
    elif mutation == "alias":
        text = text.replace(f"dim: {cfg['dim']}", f"dim: {_alias_bomb(draw.integer(2, 9), 9)}")
    return text


def _invoke_clean(*args):
    """Invoke the CLI in-process: exit 0, or 2 with a short 'Error:' message and no traceback."""
    from click.testing import CliRunner

    from sakecli.cli.main import main

    res = CliRunner().invoke(main, [str(a) for a in args])
    assert res.exit_code in (0, 2), (args, res.exit_code, res.output, res.exception)
    if res.exit_code == 2:
        assert "Error:" in res.output and "Traceback" not in res.output, res.output
        assert len(res.output) < 2000, len(res.output)
    return res


def _check_cli_case(folder, draw):
    cwd = os.getcwd()
    os.chdir(folder)  # an odd relative output (say "2") lands in the case's folder
    try:
        _run_transform_plot_inspect(folder, draw)
    finally:
        os.chdir(cwd)


def _plant_remembered_state(folder, draw):
    """What a user (or a crash) may leave at the name of the remembered (k, K) pair of a run folder."""
    kind = draw.pick(["none"] * 6 + ["junk", "fifo", "dir", "pair", "huge"])
    if kind == "none":
        return
    (folder / "run" / ".sake-cache").mkdir(parents=True, exist_ok=True)
    path = folder / "run" / ".sake-cache" / "neighbors.json"
    if kind == "junk":
        path.write_bytes(b"\x00{not json")
    elif kind == "fifo":
        os.mkfifo(path)
    elif kind == "dir":
        path.mkdir()
    elif kind == "pair":  # a hand-written pair, out of range or not
        path.write_text(f'{{"pair": [{draw.pick([1, 8, 10**6])}, {draw.pick([2, 16, 10**6])}]}}')
    else:
        path.write_bytes(b" " * (1 << 20))


def _run_transform_plot_inspect(folder, draw):
    _plant_remembered_state(folder, draw)
    if _invoke_clean("run", folder / "c.yaml", "-q").exit_code == 0:
        with h5py.File(folder / "run" / "embedding.h5") as f:
            assert np.isfinite(f["Z"][()]).all()
        new = draw.pick(sorted(str(p) for p in folder.iterdir() if not p.name.startswith(".")))
        _invoke_clean("transform", folder / "c.yaml", "--data", new, "-o", folder / draw.pick(["t.h5", "c.yaml"]))
        # sake plot -o onto a new name or any file the user has (the data, an image, the config): a file
        # that sake plot did not write keeps its bytes
        files = [p for p in folder.rglob("*") if p.is_file() and ".sake" not in p.name and "run" not in p.parts]
        target = draw.pick([folder / "p.png", folder / "p"] + sorted(files))
        before = target.read_bytes() if target.is_file() else None
        _invoke_clean("plot", folder / "run" / "embedding.h5", "-o", target)
        if before is not None:
            assert target.read_bytes() == before, f"sake plot -o replaced the user's {target.name}"
    _invoke_clean("inspect", draw.pick(sorted(str(p) for p in folder.rglob("*") if not p.is_dir()) or ["none"]))


#: what an estimator error may name: a parameter, or the property of X that is wrong
API_ERROR_SUBJECT = re.compile(
    r"n_components|n_neighbors|n_geodesic_neighbors|sample|feature|distinct points|"
    r"NaN|infinity|2D|array with dim|dtype|complex|rescale the data",
    re.IGNORECASE,
)
#: the CLI's vocabulary, which the estimator must never speak (it accepts no config keys)
CONFIG_WORDS = re.compile(r"\b(graph|neighborhoods|local|solve)\.[a-z_]+|\bdim = ")


def _api_case_is_valid(X, dim, k, K):
    """True when X and the parameters are plainly fine, so that fitting them must succeed."""
    if X.ndim != 2 or X.dtype.kind not in "fi" or X.shape[0] < 60 or dim > X.shape[1]:
        return False
    n = X.shape[0]
    magnitude = float(np.abs(X).max())
    if not np.isfinite(X).all() or not 1e-30 < magnitude < 1e30 or np.unique(X, axis=0).shape[0] < n:
        return False
    # K well above its minimum dim + 2: with fewer the neighborhoods of a sparse sample may not overlap
    return k != 1 and (K is None or K >= 2 * (dim + 2)) and max(k or 0, K or 0) < n // 2


def _check_api_case(X, dim, k, K):
    import warnings

    from sakecli.errors import SakeError

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            Z = SAKE(n_components=dim, n_neighbors=k, n_geodesic_neighbors=K).fit_transform(X)
        except (ValueError, TypeError, RuntimeError, SakeError) as exc:  # the estimator's documented errors
            message = str(exc)
            assert not _api_case_is_valid(X, dim, k, K), f"a plainly valid fit failed: {message}"
            assert isinstance(exc, (ValueError, TypeError)), f"{type(exc).__name__}: {message}"
            assert API_ERROR_SUBJECT.search(message), f"the error names neither a parameter nor the data: {message}"
            assert not CONFIG_WORDS.search(message), f"the estimator words its error in config keys: {message}"
            return
    assert Z.shape == (X.shape[0], dim) and np.isfinite(Z).all()


def _property_case(tmp_path_factory, seed):
    data_draw = Draw(seed)
    folder = tmp_path_factory.mktemp("prop")
    X = _points(data_draw)
    data = _write_data(data_draw, folder, X)
    (folder / "c.yaml").write_text(_config(data_draw, folder, data))
    _with_time_limit(_check_cli_case, folder, data_draw)
    if X.dtype != bool and not np.iscomplexobj(X):
        dim, k, K = data_draw.pick([2, 1, 3]), data_draw.pick([None, 8, 1, 20]), data_draw.pick([None, 16, 3, 30])
        _with_time_limit(_check_api_case, X, dim, k, K)


def test_neighborhoods_that_do_not_tie_the_points_are_refused_clearly(tmp_path_factory):
    # found by the property test: 60 points, n_components=1, n_neighbors=8, n_geodesic_neighbors=3 ended in
    # SuperLU's "RuntimeError: Factor is exactly singular" (the local variance form of the isometric finish)
    _property_case(tmp_path_factory, 17445)


@settings(
    max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow]
)
@given(seed=st.integers(0, 2**32 - 1))
@example(seed=3720)  # noisy points of scale 1e-45: the projection's patch count overflowed to inf
def test_property_no_input_or_config_ends_in_a_traceback_signal_or_hang(tmp_path_factory, seed):
    _property_case(tmp_path_factory, seed)


@pytest.mark.slow
@settings(
    max_examples=400, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow]
)
@given(seed=st.integers(0, 2**32 - 1))
def test_property_sweep_no_input_or_config_ends_in_a_traceback_signal_or_hang(tmp_path_factory, seed):
    _property_case(tmp_path_factory, seed)


def test_small_problems_repeat_bit_for_bit_and_dense_matches_lanczos(monkeypatch):
    # two 15-point blobs: ARPACK's own random restarts (seeded once per process) made repeated identical
    # fits differ by 3e-9 and sometimes return spurious eigenpairs; small problems are solved densely
    from sklearn.datasets import make_blobs

    X, _ = make_blobs(n_samples=30, centers=[[0, 0, 0], [1, 1, 1]], random_state=0, n_features=2, cluster_std=0.1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        runs = [SAKE().fit_transform(X) for _ in range(4)]
    assert all(np.array_equal(Z, runs[0]) for Z in runs[1:])
    # above DENSE_MAX Lanczos: the same lowest pairs as the dense solve, N-orthonormal, zero-sum
    from sakecli.core import assemble, embed, steps
    from sakecli.params import EmbedOptions

    X, _ = swiss_roll(1200, seed=1)
    r = embed.embed_points(X, EmbedOptions.from_values({"graph.k": 10, "neighborhoods.K": 20}), stop_after="local")
    Q = steps.step_assemble(r.neighborhoods.index, r.local.basis)
    N = assemble.local_variance_form(r.neighborhoods.index)
    w, V, info = solve_mod.lowest_eigenvectors(Q, 4, normalization=N)
    assert info["method"] != "dense"
    wd, Vd, infod = solve_mod._dense_lowest(Q, 4, N)
    assert infod["method"] == "dense"
    assert np.allclose(w, wd, rtol=1e-8, atol=1e-12 * w.max())
    assert np.abs(V - Vd).max() <= 1e-7 * np.abs(V).max()
    assert np.abs(Vd.T @ (N @ Vd) - np.eye(4)).max() < 1e-10 and np.abs(Vd.sum(axis=0)).max() < 1e-10
