"""The engines: a loopback Dask cluster gives the in-process bits, survives a killed worker, fails clearly."""

import os
import signal

import h5py
import numpy as np
import pytest

from sakecli.core import landmarks as L
from sakecli.data.generators import swiss_roll
from sakecli.errors import SakeError
from sakecli.io import zarr_rows
from sakecli.run import engine as _engine

from ..conftest import landmark_fit_of, snapshot

pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def problem():
    X, _ = swiss_roll(4000, seed=0)
    rows = L.select_landmarks(X, 800)
    fit = landmark_fit_of(X[rows], 8, 16)
    return X, fit, L.place_points(X, fit, chunk_size=250)


@pytest.fixture(scope="module")
def cluster():
    with _engine.DaskEngine(workers=2) as engine:
        yield engine


def _same(a, b):
    return all(np.array_equal(a[key], b[key]) for key in a)


def test_two_worker_processes_give_the_bits_of_the_local_engine(problem, cluster):
    X, fit, local = problem
    assert cluster.workers() == 2
    assert _same(local, L.place_points(X, fit, chunk_size=250, engine=cluster))


def _failing_chunk(chunk, fit):
    raise FloatingPointError("a broken chunk")


def test_a_failing_task_is_a_clear_error(problem, cluster):
    X, fit, _ = problem
    message = r"the Dask task of rows (0:250|250:500) failed \(FloatingPointError: a broken chunk"
    with pytest.raises(SakeError, match=message):
        cluster.map_chunks(_failing_chunk, X, [(0, 250), (250, 500)], fit, lambda i, r: None)


def test_a_worker_killed_mid_run_leaves_the_result_unchanged(problem, cluster):
    X, fit, local = problem
    pids = cluster.client.run(os.getpid)
    killed = []

    def progress(done, total):
        if not killed and done >= 500:  # a few chunks finished, most still to run
            victim = sorted(pids.values())[0]
            os.kill(victim, signal.SIGKILL)
            killed.append(victim)

    out = L.place_points(X, fit, chunk_size=250, engine=cluster, progress=progress)
    assert killed and _same(local, out)


ROLL = {"data": {"generator": "swiss_roll", "n": 3000, "seed": 0}, "dim": 2, "solve": {"landmarks": 600}}


def test_sake_run_on_a_local_cluster_writes_the_in_process_embedding(sake, write_config, tmp_path, monkeypatch):
    assert sake("run", write_config(ROLL), "-q").exit_code == 0
    with h5py.File(tmp_path / "run" / "embedding.h5") as f:
        local = f["Z"][:]
    with h5py.File(tmp_path / "run" / "local.h5") as f:
        local_Y = f["Y"][:]
    written = []
    real = zarr_rows.stored_chunks
    monkeypatch.setattr(zarr_rows, "stored_chunks", lambda w: written.append(w) or real(w))
    res = sake(
        "run", write_config({**ROLL, "engine": {"kind": "dask", "workers": 2}, "local": {"chunk_size": 100}}), "--force"
    )
    assert res.exit_code == 0, res.output
    # the workers wrote the placed rows into the run folder themselves; read back, then removed
    assert written and written[0]["store"].path == str(tmp_path / "run" / zarr_rows.PLACED_ROWS_STORE)
    assert len(written[0]["digests"]) == len(written[0]["bounds"]) > 1 and not os.path.exists(written[0]["store"].path)
    assert "unfolding 600 neighborhoods on a local Dask cluster of 2 workers" in res.output
    assert "placing 3000 points from 600 landmarks (a local Dask cluster of 2 workers)" in res.output
    with h5py.File(tmp_path / "run" / "local.h5") as f:  # the local stage's chunks ran as tasks too
        assert np.array_equal(f["Y"][:], local_Y)
    with h5py.File(tmp_path / "run" / "embedding.h5") as f:
        assert np.array_equal(f["Z"][:], local)
    # the engine keys (and local.chunk_size) are result-neutral: served from the artifacts
    assert sake("run", write_config(ROLL)).output.count("skipped") == 5


def test_an_unreachable_scheduler_is_refused_before_anything_is_written(sake, write_config, tmp_path, monkeypatch):
    monkeypatch.setattr(_engine, "CONNECT_TIMEOUT", 1)
    path = write_config(ROLL)
    assert sake("run", path, "-q").exit_code == 0
    before = snapshot(str(tmp_path / "run"))
    res = sake("run", path, "--force", "--scheduler", "tcp://127.0.0.1:9")
    assert res.exit_code == 2
    assert "cannot reach the Dask scheduler at 'tcp://127.0.0.1:9'" in res.output and "engine.kind" in res.output
    assert snapshot(str(tmp_path / "run")) == before


def test_chunks_finishing_out_of_order_reach_the_sink_in_order():
    seen = []
    sink = _engine.in_order(lambda i, r: seen.append((i, r)))
    for i in (2, 0, 3, 1, 4):
        sink(i, 10 * i)
    assert seen == [(0, 0), (1, 10), (2, 20), (3, 30), (4, 40)]


def test_the_full_solve_s_local_stage_runs_on_the_cluster_with_the_same_bits(sake, write_config, tmp_path):
    full = {**ROLL, "solve": {"landmarks": "none"}, "data": {"generator": "swiss_roll", "n": 800, "seed": 1}}
    assert sake("run", write_config(full), "-q").exit_code == 0
    with h5py.File(tmp_path / "run" / "local.h5") as f:
        before = {key: f[key][:] for key in f}
    res = sake(
        "run", write_config({**full, "engine": {"kind": "dask", "workers": 2}, "local": {"chunk_size": 64}}), "--force"
    )
    assert res.exit_code == 0 and "unfolding 800 neighborhoods on a local Dask cluster" in res.output, res.output
    with h5py.File(tmp_path / "run" / "local.h5") as f:
        assert set(f) == set(before) and all(np.array_equal(f[key][:], before[key]) for key in f)


def test_rows_read_back_from_the_workers_store_are_checked_against_what_they_wrote(problem, tmp_path):
    X, fit, want = problem
    written = L.place_points(X, fit, chunk_size=250, store=zarr_rows.ZarrRows(str(tmp_path / "rows.zarr")))
    got = list(zarr_rows.stored_chunks(written))
    assert [a for a, _, _ in got] == [a for a, _ in written["bounds"]]
    assert np.array_equal(np.concatenate([p["Z"] for _, _, p in got]), want["Z"])
    # a worker that wrote into a folder of its own host: the client reads other rows, and says why
    zarr = pytest.importorskip("zarr")
    zarr.open_group(str(tmp_path / "rows.zarr"), mode="r+")["Z"][300:310] = 0.0
    with pytest.raises(SakeError, match="storage every worker sees at the same path"):
        list(zarr_rows.stored_chunks(written))
