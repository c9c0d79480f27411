"""Out-of-core benchmark: peak RSS and placement rate of `sake run` in landmark mode on a Swiss roll .npy.

Each row is one `sake run` of ``solve.landmarks: auto`` in its own process
(``/usr/bin/time -v``: wall seconds and the peak resident set), on a clean
Swiss roll of n points written to a .npy file (no ground truth), with the
package of ``--tree`` (a checkout of sakecli; default this repository), so the
same rows can be measured before and after a change.  The placement rate is n
over the placement's seconds, from the last progress line on stderr.  Each tree
first runs a small config, so that no row includes compiling the kernels.

    python benchmarks/bench_ooc.py --n 1000000 10000000 [--tree /path/to/other/checkout] [--label before]
        [--engine local|dask|cluster|api] [-o benchmarks/results/out_of_core.md]

``--engine cluster`` starts a `dask scheduler` and two single-threaded `dask worker` processes on
127.0.0.1 (as a user's cluster, started on their own) and runs `sake run --scheduler ADDRESS`: the peak
RSS is the client's alone (``/usr/bin/time -v`` of `sake run`), the workers' peaks (``VmHWM``) are
printed beside it.
"""

import argparse
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np
import yaml

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
GENERATE_CHUNK = 1_000_000


def write_roll(path, n, seed=0):
    """A clean Swiss roll of n points written to ``path`` (.npy) a chunk at a time (each chunk its own seed)."""
    sys.path.insert(0, ROOT)
    from sakecli.data.generators import swiss_roll

    out = np.lib.format.open_memmap(path, mode="w+", dtype=np.float64, shape=(n, 3))
    for i, start in enumerate(range(0, n, GENERATE_CHUNK)):
        stop = min(n, start + GENERATE_CHUNK)
        out[start:stop] = swiss_roll(stop - start, seed=seed * 100_003 + i)[0]
    out.flush()
    del out


def sake_run(folder, tree, engine, scheduler=None):
    """(wall s, peak RSS GiB, placement s, stderr) of `sake run config.yaml` in ``folder`` with ``tree``'s package
    (on the cluster at ``scheduler`` when given)."""
    cfg = {"output": "run", "data": {"path": "roll.npy"}, "dim": 2, "solve": {"landmarks": "auto"}}
    if engine == "dask":
        cfg["engine"] = {"kind": "dask", "workers": 2}
    with open(os.path.join(folder, "config.yaml"), "w") as fh:
        yaml.safe_dump(cfg, fh)
    shutil.rmtree(os.path.join(folder, "run"), ignore_errors=True)
    env = dict(os.environ, PYTHONPATH=tree)
    extra = ["--scheduler", scheduler] if scheduler else []
    res = subprocess.run(
        ["/usr/bin/time", "-v", sys.executable, "-m", "sakecli.cli.main", "run", "config.yaml", *extra],
        cwd=folder,
        env=env,
        capture_output=True,
        text=True,
    )
    if res.returncode:
        raise RuntimeError(res.stdout + res.stderr)
    rss = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", res.stderr).group(1)) / 2**20
    clock = re.search(r"Elapsed \(wall clock\) time \(h:mm:ss or m:ss\): ([\d:.]+)", res.stderr).group(1)
    wall = sum(float(p) * 60**i for i, p in enumerate(reversed(clock.split(":"))))
    placed = re.findall(r"placement: (\d+)/(\d+) \(100%, ([\d.]+) s", res.stderr)
    return wall, rss, float(placed[-1][2]) if placed else float("nan"), res.stdout + res.stderr


API_SCRIPT = """
import resource, sys, time
import h5py, numpy as np
from sakecli.core import landmarks as L
from sakecli.core.embed import embed_points, landmark_fit
from sakecli.io.loaders import load_data
from sakecli.params import EmbedOptions

ds = load_data({"path": "roll.npy"}, lazy=True)
X = ds.X
count = L.resolve_landmarks("auto", X.shape[0], 2)
rows = L.select_landmarks(X, count)
Xl = np.asarray(X[rows])
opts = EmbedOptions.from_values({"solve.landmarks": "none"})
res = embed_points(Xl, opts)
fit = landmark_fit(res, Xl, res.solve.Z[res.graph.unique_rows], opts)
with h5py.File("Z.h5", "w") as f:
    Z = f.create_dataset("Z", (X.shape[0], fit.Z.shape[1]), np.float64)
    start = time.perf_counter()

    def sink(a, b, chunk):
        Z[a:b] = chunk["Z"]

    L.place_points(X, fit, sink=sink)
    place = time.perf_counter() - start
print("RESULT", resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20, place)
"""


def api_run(folder, tree):
    """(wall s, peak RSS GiB, placement s) of the streaming API: a lazy X, the selection, the landmark
    embedding, the placement into an HDF5 dataset through a sink (nothing of size n held)."""
    env = dict(os.environ, PYTHONPATH=tree)
    res = subprocess.run(
        ["/usr/bin/time", "-v", sys.executable, "-c", API_SCRIPT], cwd=folder, env=env, capture_output=True, text=True
    )
    if res.returncode:
        raise RuntimeError(res.stdout + res.stderr)
    rss, place = map(float, res.stdout.split("RESULT")[-1].split()[:2])
    clock = re.search(r"Elapsed \(wall clock\) time \(h:mm:ss or m:ss\): ([\d:.]+)", res.stderr).group(1)
    wall = sum(float(p) * 60**i for i, p in enumerate(reversed(clock.split(":"))))
    return wall, rss, place, ""


def cluster_run(folder, tree):
    """:func:`sake_run` on a scheduler and two workers started here as processes of their own; the workers'
    peak RSS (GiB, VmHWM) is appended to the log."""
    env = dict(os.environ, PYTHONPATH=tree)
    procs, info = [], os.path.join(folder, "scheduler.json")
    try:
        procs.append(
            subprocess.Popen(
                [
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
                    info,
                ],
                env=env,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        )
        address = _wait(lambda: os.path.exists(info) and json.load(open(info)).get("address"))
        for i in range(2):
            procs.append(
                subprocess.Popen(
                    [
                        sys.executable,
                        "-m",
                        "distributed.cli.dask_worker",
                        address,
                        "--nthreads",
                        "1",
                        "--no-nanny",
                        "--host",
                        "127.0.0.1",
                        "--dashboard-address",
                        ":0",
                        "--local-directory",
                        os.path.join(folder, f"worker{i}"),
                    ],
                    env=env,
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                )
            )
        wall, rss, place, log = sake_run(folder, tree, "dask", scheduler=address)
        peaks = [_peak_rss_gib(p.pid) for p in procs[1:]]
        return wall, rss, place, log + "\nworkers' peak RSS (GiB): " + ", ".join(f"{p:.2f}" for p in peaks)
    finally:
        for proc in procs[::-1]:
            proc.send_signal(signal.SIGTERM)
        for proc in procs[::-1]:
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()


def _wait(check, limit=120):
    end = time.monotonic() + limit
    while time.monotonic() < end:
        value = check()
        if value:
            return value
        time.sleep(0.2)
    raise RuntimeError("the scheduler did not start")


def _peak_rss_gib(pid):
    """A live process's peak resident set (VmHWM) in GiB."""
    with open(f"/proc/{pid}/status") as fh:
        kib = int(re.search(r"VmHWM:\s+(\d+) kB", fh.read()).group(1))
    return kib / 2**20


def warm(tree):
    """One small run with ``tree``'s package (compiles its kernels once)."""
    with tempfile.TemporaryDirectory() as folder:
        write_roll(os.path.join(folder, "roll.npy"), 60_000)
        sake_run(folder, tree, "local")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, nargs="+", default=[1_000_000])
    parser.add_argument("--tree", default=ROOT)
    parser.add_argument("--label", default="this tree")
    parser.add_argument(
        "--engine",
        default="local",
        choices=("local", "dask", "cluster", "api"),
        help="dask: a LocalCluster started by sake run; cluster: a scheduler and two workers "
        "started on their own (the client's RSS measured alone); api: the streaming API "
        "(place_points into an HDF5 sink) instead of `sake run`",
    )
    parser.add_argument("-o", "--output", default=None, help="append the rows to this Markdown file")
    parser.add_argument("--workdir", default=None, help="folder for the data (default a temporary one)")
    args = parser.parse_args()
    warm(args.tree)
    rows = []
    for n in args.n:
        folder = tempfile.mkdtemp(dir=args.workdir)
        try:
            write_roll(os.path.join(folder, "roll.npy"), n)
            if args.engine == "api":
                wall, rss, place, log = api_run(folder, args.tree)
            elif args.engine == "cluster":
                wall, rss, place, log = cluster_run(folder, args.tree)
            else:
                wall, rss, place, log = sake_run(folder, args.tree, args.engine)
        finally:
            shutil.rmtree(folder, ignore_errors=True)
        rate = n / place if place == place else float("nan")
        row = f"| {args.label} | {n:,} | {args.engine} | {wall:.1f} | {rss:.2f} | {place:.1f} | {rate:,.0f} |"
        print(row, flush=True)
        print(
            "\n".join(
                line for line in log.splitlines() if " ran " in line or "placing" in line or "workers' peak" in line
            ),
            flush=True,
        )
        rows.append(row)
    if args.output:
        new = not os.path.exists(args.output)
        with open(args.output, "a") as fh:
            if new:
                fh.write(
                    "| tree | n | engine | wall s | peak RSS GiB | placement s | placed points/s |\n"
                    "|---|---|---|---|---|---|---|\n"
                )
            fh.write("\n".join(rows) + "\n")


if __name__ == "__main__":
    main()
