"""A Dask cluster started on its own (a `dask scheduler` and two `dask worker` processes on 127.0.0.1), reached by
`sake run --scheduler`: the workers read their rows from the shared .npy, the embedding is the in-process one's
bits, also when a worker is killed after the first placed chunk."""

import json
import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest
import yaml

from sakecli.data.generators import swiss_roll

pytest.importorskip("distributed")

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
#: hang guard of every wait (seconds); the whole test takes a few
GUARD = 240

#: a scheduler preload that SIGKILLs the worker holding the first placed chunk's result, once
KILLER = """
import os, signal
from distributed.diagnostics.plugin import SchedulerPlugin

MARK = {mark!r}


class KillAfterFirstPlacedChunk(SchedulerPlugin):
    def __init__(self, scheduler):
        self.scheduler = scheduler

    def transition(self, key, start, finish, *args, **kwargs):
        if finish != "memory" or "place_chunk" not in str(key) or os.path.exists(MARK):
            return
        ts = self.scheduler.tasks.get(key)
        victims = [ws for ws in (ts.who_has if ts is not None else ()) if ws.pid]
        if victims:
            with open(MARK, "w") as fh:
                fh.write(str(victims[0].pid))
            os.kill(victims[0].pid, signal.SIGKILL)


def dask_setup(scheduler):
    scheduler.add_plugin(KillAfterFirstPlacedChunk(scheduler))
"""


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _wait_for(what, check, limit=GUARD):
    end = time.monotonic() + limit
    while time.monotonic() < end:
        value = check()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"no {what} within {limit} s")


class Cluster:
    """A scheduler (free port) and two single-threaded workers without nannies, as subprocesses."""

    def __init__(self, folder, preload=None):
        self.procs = []
        try:
            self._start_all(folder, preload)
        except BaseException:
            self.close()  # nothing outlives a failed start
            raise

    def _start_all(self, folder, preload):
        info = folder / "scheduler.json"
        cmd = [
            sys.executable,
            "-m",
            "distributed.cli.dask_scheduler",
            "--host",
            "127.0.0.1",
            "--port",
            "0",
            "--dashboard-address",
            ":0",
            "--scheduler-file",
            str(info),
        ]
        if preload:
            cmd += ["--preload", str(preload)]
        self._start(cmd, folder / "scheduler.log")
        self.address = _wait_for(
            "scheduler file", lambda: info.exists() and json.loads(info.read_text() or "{}").get("address")
        )
        for i in range(2):
            self._start(
                [
                    sys.executable,
                    "-m",
                    "distributed.cli.dask_worker",
                    self.address,
                    "--nthreads",
                    "1",
                    "--no-nanny",
                    "--host",
                    "127.0.0.1",
                    "--dashboard-address",
                    ":0",
                    "--local-directory",
                    str(folder / f"worker{i}"),
                ],
                folder / f"worker{i}.log",
            )
        from distributed import Client

        with Client(self.address, timeout=GUARD) as client:
            client.wait_for_workers(2, timeout=GUARD)
            self.pids = sorted(client.run(os.getpid).values())

    def _start(self, cmd, log):
        with open(log, "wb") as fh:
            self.procs.append(subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, env=_env(), cwd=ROOT))

    def close(self):
        for proc in self.procs[::-1]:  # the workers, then the scheduler
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in self.procs[::-1]:
            try:
                proc.wait(20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(20)


@pytest.fixture
def roll_config(tmp_path):
    """A landmark config whose data is a .npy in tmp_path, and the Z of its in-process run."""
    np.save(tmp_path / "roll.npy", swiss_roll(12_000, seed=0)[0])
    cfg = {
        "output": "run",
        "data": {"path": "roll.npy"},
        "dim": 2,
        "solve": {"landmarks": 600},
        "local": {"chunk_size": 200},
    }
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(cfg))
    _sake(tmp_path, "run", "config.yaml", "-q")
    with h5py.File(tmp_path / "run" / "embedding.h5") as f:
        return tmp_path / "config.yaml", f["Z"][:]


def _sake(folder, *args):
    """`sake ...` as a process of its own in ``folder`` (a relative config, as users call it)."""
    res = subprocess.run(
        [sys.executable, "-m", "sakecli.cli.main", *args],
        cwd=folder,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=GUARD,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    return res.stdout + res.stderr


@pytest.mark.parametrize("kill", [False, True], ids=["all-workers", "a-worker-killed"])
def test_sake_run_on_a_separately_started_cluster_writes_the_in_process_embedding(tmp_path, roll_config, kill):
    config, want = roll_config
    mark = tmp_path / "killed"
    preload = None
    if kill:
        preload = tmp_path / "killer.py"
        preload.write_text(KILLER.format(mark=str(mark)))
    cluster = Cluster(tmp_path, preload)
    try:
        out = _sake(tmp_path, "run", config.name, "--force", "--scheduler", cluster.address)
        assert f"placing 12000 points from 600 landmarks (the Dask scheduler {cluster.address})" in out, out
        with h5py.File(tmp_path / "run" / "embedding.h5") as f:
            assert np.array_equal(f["Z"][:], want)
        if kill:
            assert int(mark.read_text()) in cluster.pids
            assert sum(proc.poll() is not None for proc in cluster.procs) == 1  # that worker stayed dead
        else:
            assert not mark.exists() and all(proc.poll() is None for proc in cluster.procs)
    finally:
        cluster.close()
