"""Reliability at run time: remembered state that cannot lie, an engine that cannot hang, interrupts honoured."""

import contextlib
import json
import os
import signal
import subprocess
import sys

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from sakecli.cli.main import main
from sakecli.data.generators import swiss_roll
from sakecli.run.cache import FOLDER, NEIGHBORS

from ..conftest import snapshot

# -- the (k, K) pair remembered after a failed self-check ------------------------------------------------------------

#: a Swiss roll seen as 4 x 4 16-bit images and embedded in one dimension: every default pair fails the
#: self-check, so `sake run` searches the candidates and remembers the pair it keeps
IMAGES_N = 200


def _write_images(folder, n=IMAGES_N, seed=0):
    import imageio.v3 as iio

    X, _ = swiss_roll(n, seed=seed)
    Y = X @ np.random.default_rng(1).normal(size=(3, 16))
    Y = (Y - Y.min()) / (Y.max() - Y.min())
    os.makedirs(folder, exist_ok=True)
    for i, y in enumerate(Y):
        iio.imwrite(os.path.join(folder, f"{i:05d}.png"), np.round(y.reshape(4, 4) * 65535).astype(np.uint16))


def _invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def _Z(folder):
    with h5py.File(os.path.join(folder, "embedding.h5")) as f:
        return f["Z"][()]


@pytest.fixture(scope="module")
def searched_folder(tmp_path_factory):
    """A folder with images, config.yaml (output ``run``) and a finished run that searched and remembered its
    pair, and the Z of a fresh run of the same config in another folder."""
    root = tmp_path_factory.mktemp("searched")
    _write_images(root / "img")
    (root / "config.yaml").write_text("output: run\ndata: {images: img}\ndim: 1\n")
    (root / "fresh.yaml").write_text("output: fresh\ndata: {images: img}\ndim: 1\n")
    res = _invoke("run", root / "fresh.yaml", "-q", "--force")
    assert res.exit_code == 0 and "trying (" in res.stderr, res.output  # the defaults failed: it searched
    assert _invoke("run", root / "config.yaml", "-q").exit_code == 0
    again = _invoke("run", root / "config.yaml")
    assert again.stdout.count("skipped") == 5 and "kept by an earlier run" in again.stderr  # served from it
    assert _Z(root / "run").tobytes() == _Z(root / "fresh").tobytes()
    return root, _Z(root / "fresh")


@pytest.fixture
def searched(searched_folder):
    """:func:`searched_folder` as it was after its run (images and run folder put back; paths are part of the
    config, so it cannot be copied elsewhere): (its root, the memory's path, the memory's record, the fresh Z)."""
    import shutil

    root = searched_folder[0]
    for name in ("run", "img"):
        if not (root / f"{name}.saved").exists():
            shutil.copytree(root / name, root / f"{name}.saved", symlinks=True)
        shutil.rmtree(root / name)
        shutil.copytree(root / f"{name}.saved", root / name, symlinks=True)
    path = root / "run" / FOLDER / NEIGHBORS
    assert not (root / "run" / ".sake-neighbors.json").exists()  # the record is the run cache's, no side file
    return root, path, json.loads(path.read_text()), searched_folder[1]


def _searched_again(root, res, fresh):
    """The run ignored the memory, searched as a first run does, and gave the fresh run's Z."""
    assert res.exit_code == 0, res.output  # never an error about a key the user never set
    assert "kept by an earlier run" not in res.output and "trying (" in res.output and "Traceback" not in res.output
    assert _Z(root / "run").tobytes() == fresh.tobytes()


def test_a_changed_image_makes_the_remembered_pair_be_chosen_again(searched):
    import imageio.v3 as iio

    from sakecli.io.loaders import data_fingerprint

    root, path, memory, _ = searched
    # one PNG replaced in place by another image: the same config, new data
    iio.imwrite(root / "img" / "00003.png", iio.imread(root / "img" / "00150.png"))
    res = _invoke("run", root / "config.yaml")
    assert _invoke("run", root / "fresh.yaml", "-q", "--force").exit_code == 0
    _searched_again(root, res, _Z(root / "fresh"))
    assert json.loads(path.read_text())["data"] == data_fingerprint({"images": str(root / "img")})


EDITS = {
    "another pair": {"k": 10, "K": 30},
    "pair beyond the points": {"k": 10**6, "K": 10**6},
    "K below the kernel's minimum": {"K": 1},
    "not a number": {"K": "many"},
    "a bool": {"k": True},
    "no pair": {"k": None},
    "another embedding": {"embedding": "0" * 32},
}
SLOW_EDITS = ()


@pytest.mark.parametrize("edit", [pytest.param(e, marks=pytest.mark.slow) if e in SLOW_EDITS else e for e in EDITS])
def test_an_edited_remembered_pair_is_ignored_then_rewritten(searched, edit):
    root, path, memory, fresh = searched
    path.write_text(json.dumps({**memory, **EDITS[edit]}))  # under the right config key
    _searched_again(root, _invoke("run", root / "config.yaml"), fresh)
    assert json.loads(path.read_text()) == memory  # rewritten as sakecli chose it


def test_a_remembered_pair_whose_embedding_was_replaced_is_chosen_again(searched):
    # the record is intact but the folder's embedding is no longer the one it names
    root, path, memory, fresh = searched
    explicit = _invoke("run", root / "config.yaml", "-q", "--set", "graph.k=10", "--set", "neighborhoods.K=30")
    assert explicit.exit_code == 0
    _searched_again(root, _invoke("run", root / "config.yaml"), fresh)


def _cli(*args, timeout=180):
    """`sake` in a subprocess, with a hang guard far above its run time: (exit code, stdout + stderr)."""
    proc = subprocess.run(
        [sys.executable, "-m", "sakecli.cli.main", *map(str, args)], capture_output=True, text=True, timeout=timeout
    )
    return proc.returncode, proc.stdout + proc.stderr


def _fifo(path):
    os.mkfifo(path)


def _folder(path):
    os.mkdir(path)


def _link_to_fifo(path):
    os.mkfifo(str(path) + ".fifo")
    os.symlink(os.path.basename(path) + ".fifo", path)


def _padded(path, memory):
    # a valid record, edited, behind 8 MiB of blanks (JSON allows them): longer than sakecli ever writes
    with open(path, "w") as fh:
        fh.write(" " * (8 << 20) + json.dumps({**memory, "k": 10, "K": 30}))


def _sparse(path, memory):
    with open(path, "wb") as fh:
        fh.truncate(1 << 40)  # a terabyte of holes: must not be read


SPECIAL = {
    "fifo": _fifo,
    "folder": _folder,
    "link to a fifo": _link_to_fifo,
    "padded": _padded,
    "sparse terabyte": _sparse,
}


SLOW_SPECIAL = ("folder", "link to a fifo", "padded", "sparse terabyte")


@pytest.mark.parametrize("kind", [pytest.param(k, marks=pytest.mark.slow) if k in SLOW_SPECIAL else k for k in SPECIAL])
def test_a_special_or_huge_file_at_the_memory_s_name_is_never_read(searched, kind):
    root, path, memory, fresh = searched
    os.remove(path)
    make = SPECIAL[kind]
    make(path, memory) if make in (_padded, _sparse) else make(path)
    before = os.lstat(path)
    code, out = _cli("run", root / "config.yaml")  # a blocking open would hang past the guard
    _searched_again(root, type("Result", (), {"exit_code": code, "output": out}), fresh)
    after = os.lstat(path)  # not sakecli's: left as it was
    assert (after.st_mode, after.st_size, after.st_ino) == (before.st_mode, before.st_size, before.st_ino)


# -- the Dask engine: bounded waits, checked addresses, a bounded cluster --------------------------------------------

ROLL = {
    "data": {"generator": "swiss_roll", "n": 400, "seed": 0},
    "dim": 2,
    "graph": {"k": 10},
    "neighborhoods": {"K": 12},
}


class _Server:
    """A loopback TCP server (127.0.0.1, a free port) that accepts connections and never speaks, or answers
    each with ``reply`` (bytes that are not Dask's protocol); it stops when closed or after ``lifetime`` s."""

    def __init__(self, reply=None, lifetime=120.0):
        import socket
        import threading
        import time

        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(16)
        self.sock.settimeout(0.2)
        self.address = f"tcp://127.0.0.1:{self.sock.getsockname()[1]}"
        self.reply, self.conns, self.stop = reply, [], time.monotonic() + lifetime
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self):
        import time

        while time.monotonic() < self.stop:
            try:
                conn, _ = self.sock.accept()
            except (TimeoutError, OSError):
                continue
            self.conns.append(conn)
            if self.reply is not None:
                with contextlib.suppress(OSError):
                    conn.sendall(self.reply)
        for conn in self.conns:
            conn.close()
        self.sock.close()

    def close(self):
        self.stop = 0
        self.thread.join(5)


@pytest.fixture
def server():
    made = []

    def make(reply=None):
        made.append(_Server(reply))
        return made[-1]

    yield make
    for s in made:
        s.close()


#: `sake` with the connect timeout at 2 s (the hang guard of the test is far above it)
SHORT_TIMEOUT_CLI = (
    "import sakecli.run.engine as e; e.CONNECT_TIMEOUT = 2; from sakecli.cli.main import main; main(prog_name='sake')"
)


def test_a_scheduler_that_accepts_but_never_speaks_is_refused_after_the_timeout(server, write_config, tmp_path):
    mute = server()
    proc = subprocess.run(
        [sys.executable, "-c", SHORT_TIMEOUT_CLI, "run", write_config(ROLL), "--scheduler", mute.address],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert mute.conns, "the run never connected"
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.startswith(f"Error: cannot reach the Dask scheduler at '{mute.address}' (no answer in 2 s)")
    assert "Traceback" not in proc.stderr and not (tmp_path / "run").exists()  # nothing written


@pytest.mark.parametrize(
    "reply",
    [b"HTTP/1.1 200 OK\r\nContent-Length: 5\r\n\r\nhello" * 40, bytes(range(256)) * 8, b"\xff" * 64],
    ids=["http", "all bytes", "ones"],
)
def test_a_server_that_is_not_a_dask_scheduler_is_named_so(server, sake, write_config, tmp_path, monkeypatch, reply):
    from sakecli.run import engine

    monkeypatch.setattr(engine, "CONNECT_TIMEOUT", 2)
    other = server(reply)
    res = sake("run", write_config(ROLL), "--scheduler", other.address)
    assert res.exit_code == 2, res.output
    assert res.output.startswith("Error:") and "Traceback" not in res.output and "out of memory" not in res.output
    assert (
        f"'{other.address}' did not answer as a Dask scheduler" in res.output
        or f"cannot reach the Dask scheduler at '{other.address}'" in res.output
    )  # it hung up before a reply
    assert not (tmp_path / "run").exists()


BAD_ADDRESSES = [
    "garbage",
    "tcp://",
    "http://127.0.0.1:1",
    "",
    "inproc://x",
    "127.0.0.1:0",
    "tcp://127.0.0.1:65536",
    "tcp://127.0.0.1:80x",
    "tcp://:8786",
    "tcp://a b:8786",
]


@pytest.mark.parametrize("address", BAD_ADDRESSES)
def test_a_malformed_scheduler_address_is_refused_at_config_load(sake, write_config, tmp_path, address):
    for args in (("--scheduler", address), ("--set", f"engine.scheduler='{address}'")):
        res = sake("run", write_config(ROLL), *args)
        assert res.exit_code == 2, res.output
        assert res.output.startswith("Error: config key 'engine.scheduler'") and "tcp://HOST:PORT" in res.output
        assert "Traceback" not in res.output and not (tmp_path / "run").exists()
    path = write_config({**ROLL, "engine": {"scheduler": address}}, "in_file.yaml")
    res = sake("run", path)
    assert res.exit_code == 2 and "Error: config key 'engine.scheduler'" in res.output, res.output


def test_more_workers_than_cores_are_refused_naming_the_limit(sake, write_config, tmp_path):
    from sakecli.run.config import validate
    from sakecli.run.engine import max_workers

    limit = max_workers()
    res = sake("run", write_config({**ROLL, "engine": {"kind": "dask", "workers": 1000}}))
    assert res.exit_code == 2, res.output
    assert res.output.startswith("Error: config key 'engine.workers' = 1000") and f"at most {limit}" in res.output
    assert not (tmp_path / "run").exists()  # refused before anything started or was written
    ok = validate({**ROLL, "output": "x", "engine": {"kind": "dask", "workers": limit}})
    assert ok["engine"]["workers"] == limit
    # with a scheduler the cluster's own workers run the chunks: engine.workers is not used
    assert validate({**ROLL, "output": "x", "engine": {"workers": 1000, "scheduler": "tcp://127.0.0.1:8786"}})


def test_a_worker_that_dies_while_the_local_cluster_starts_is_a_clear_error(sake, write_config, tmp_path, monkeypatch):
    from distributed import nanny

    async def dies(self):
        raise RuntimeError("the worker process exited")

    full = {**ROLL, "solve": {"landmarks": "none"}, "engine": {"kind": "dask", "workers": 2}}
    monkeypatch.setattr(nanny.Nanny, "start_unsafe", dies)
    res = sake("run", write_config(full))
    assert res.exit_code == 2, res.output
    assert "Error: cannot start a local Dask cluster of 2 workers (RuntimeError" in res.output
    assert "engine.kind: local" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "run" / "local.h5").exists()
    monkeypatch.undo()
    res = sake("run", write_config({**full, "engine": {"kind": "local"}}))  # resumes from the stages before
    assert res.exit_code == 0 and "graph          skipped" in res.output, res.output


# -- interrupts inside long compiled calls -----------------------------------------------------------------------------

#: a local stage far beyond any run's patience: n = 3000 neighbourhoods of K + 1 = 3000 points.  One compiled call
#: holds one neighbourhood per thread (core.local.neighborhoods_per_call), 2.7e10 units of O(K^3) work each: at the
#: fastest rate measured (5e-9 s per unit on each of 2 threads) a call lasts over 130 s, the stage ~9 CPU-days
HUGE_K = {
    "data": {"generator": "swiss_roll", "n": 3000, "seed": 0},
    "dim": 2,
    "graph": {"k": 10},
    "neighborhoods": {"K": 2999},
}
#: the hang guard after a signal: far below one call's work, so a process that waits for the call fails
AFTER_SIGNAL_GUARD = 60


def _start(cfg_path):
    return subprocess.Popen(
        [sys.executable, "-m", "sakecli.cli.main", "run", cfg_path],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _signal_inside_the_local_stage(proc, sig, guard=300):
    """Read stderr until the local stage says it starts, send ``sig``: (exit code, stdout, stderr)."""
    import threading

    timer = threading.Timer(guard, proc.kill)  # a hang guard on reaching the stage
    timer.start()
    seen = []
    try:
        for line in proc.stderr:
            seen.append(line)
            if "note: the local stage is O(n K^3)" in line:
                break
        assert proc.poll() is None, "".join(seen)
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=AFTER_SIGNAL_GUARD)
    finally:
        timer.cancel()
    return proc.returncode, out, "".join(seen) + err


@pytest.mark.parametrize(
    "sig", [signal.SIGINT, pytest.param(signal.SIGTERM, marks=pytest.mark.slow)], ids=["SIGINT", "SIGTERM"]
)
def test_an_interrupt_inside_a_long_compiled_call_ends_the_run_at_once(write_config, tmp_path, sig):
    path = write_config(HUGE_K)
    run = tmp_path / "run"
    code, out, err = _signal_inside_the_local_stage(_start(path), sig)
    assert code == 130, err[-2000:]  # SIGTERM as SIGINT: the artifacts' convention (Interrupted, 130)
    assert "Interrupted: finished artifacts are kept" in err and "Traceback" not in err
    assert "about 13500 CPU-minutes for 3000 neighbourhoods of K + 1 = 3000 points" in err  # the cost, named
    assert sorted(set(os.listdir(run)) - {".sake.lock", ".sake-cache"}) == ["graph.h5", "neighborhoods.h5"]
    cached = sorted(n.split("-")[0] for n in os.listdir(run / ".sake-cache") if n.endswith(".h5"))
    assert cached == ["graph", "neighborhoods"]  # nothing partial, in the cache neither
    before = snapshot(str(run))
    # a rerun resumes from the finished stages, and is interrupted as promptly
    code, out, err = _signal_inside_the_local_stage(_start(path), sig)
    assert code == 130 and "graph          skipped" in out and "neighborhoods  skipped" in out, err[-2000:]
    assert snapshot(str(run)) == before


def test_a_call_that_releases_the_gil_is_not_waited_for(monkeypatch):
    import threading
    import time

    from sakecli.core import native

    def handler(signum, frame):
        raise KeyboardInterrupt

    started, release = threading.Event(), threading.Event()

    def long_native_call():  # waiting releases the GIL as the nogil kernels do
        started.set()
        release.wait(600)

    old = signal.signal(signal.SIGINT, handler)
    try:
        threading.Thread(target=lambda: (started.wait(60), os.kill(os.getpid(), signal.SIGINT)), daemon=True).start()
        with pytest.raises(KeyboardInterrupt):
            native.call_interruptibly(long_native_call)
        assert native.abandoned_calls() == 1  # unwound while the call still runs: not waited for
    finally:
        signal.signal(signal.SIGINT, old)
        release.set()  # the abandoned call ends; a later call would wait for it (one native call at a time)
    deadline = time.monotonic() + 60
    while native.abandoned_calls() and time.monotonic() < deadline:
        time.sleep(0.01)
    assert native.abandoned_calls() == 0
    assert native.call_interruptibly(lambda a, b=0: a + b, 2, b=3) == 5
    with pytest.raises(ZeroDivisionError):
        native.call_interruptibly(lambda: 1 / 0)


#: a CHOLMOD factorization (scikit-sparse holds the GIL) of a 3-D grid Laplacian: seconds of fill-in
CHOLMOD_SCRIPT = """
import scipy.sparse as sp, signal, sys
from sakecli.core import native
from sakecli.core.solve import factorize
s = 44
L = sp.diags([-1.0, 2.0, -1.0], [-1, 0, 1], shape=(s, s))
I = sp.identity(s)
A = (sp.kron(sp.kron(L, I), I) + sp.kron(sp.kron(I, L), I) + sp.kron(sp.kron(I, I), L)
     + 0.01 * sp.identity(s ** 3)).tocsc()
factorize(sp.identity(10, format="csc") * 2.0, "cholmod")  # imported and warm: the next call is the long one
signal.signal(signal.SIGINT, signal.SIG_IGN)  # outside the calls a signal changes nothing
signal.signal(signal.SIGTERM, signal.SIG_IGN)
native.end_on_signal_in_gil_calls(True)
import sksparse.cholmod
real = sksparse.cholmod.cholesky


def announced(*args, **kwargs):  # says so as the call starts: a signal now finds it running
    print("factorizing", flush=True)
    return real(*args, **kwargs)


sksparse.cholmod.cholesky = announced
for _ in range(20):
    factorize(A, "cholmod")
print("finished", flush=True)
"""


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_inside_a_factorization_that_holds_the_gil_ends_the_process(sig):
    from sakecli.core.solve import cholmod_available

    if not cholmod_available():
        pytest.skip("scikit-sparse is not installed (SuperLU releases the GIL: the nogil path)")
    proc = subprocess.Popen([sys.executable, "-c", CHOLMOD_SCRIPT], stdout=subprocess.PIPE, text=True)
    import time

    assert proc.stdout.readline().strip() == "factorizing"
    guard = time.monotonic() + 120  # 20 factorizations of seconds each if the signals waited
    while proc.poll() is None and time.monotonic() < guard:
        proc.send_signal(sig)  # again while the process lives: one that lands between two calls is ignored
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(0.5)
    out, _ = proc.communicate(timeout=10)
    assert proc.returncode == -sig and "finished" not in out  # the shell reports 128 + the signal: 130 / 143


#: CHOLMOD's METIS ordering alone (the analysis of a 3-D grid Laplacian, about a second): METIS traps
#: SIGTERM with a handler of its own while it runs
METIS_SCRIPT = (
    CHOLMOD_SCRIPT.split("import sksparse.cholmod")[0]
    + """
from sksparse.cholmod import analyze
native.call_interruptibly(analyze, sp.identity(10, format="csc") * 2.0, holds_gil=True)  # the waiter compiled
for _ in range(20):
    print("ordering", flush=True)
    native.call_interruptibly(analyze, A, mode="supernodal", ordering_method="metis", holds_gil=True)
print("finished", flush=True)
"""
)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_one_signal_during_cholmods_metis_ordering_ends_the_process(sig):
    """One signal in the ordering (METIS installs its own SIGTERM handler there) is never swallowed."""
    import time

    from sakecli.core.solve import cholmod_available

    if not cholmod_available():
        pytest.skip("scikit-sparse is not installed")
    proc = subprocess.Popen([sys.executable, "-c", METIS_SCRIPT], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "ordering"
    time.sleep(0.3)  # inside METIS (the ordering takes about a second)
    proc.send_signal(sig)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == -sig and "finished" not in out, (proc.returncode, out.count("ordering"))
