"""Scale benchmark: `sake run` in landmark mode and with the full solve, 50k to 10M points (``make bench-scale``).

Each row is one `sake run` (or one scikit-learn fit) in its own process on the
clean Swiss roll; wall seconds end to end, peak RSS (``/usr/bin/time -v``, the
largest process), per-stage seconds, the placement's seconds, and affine_error
against the ground truth of every point.  The 10M roll is generated in chunks
into an HDF5 file (X, U), the 100M one into HDF5 or into a Zarr group
(``100m-zarr``), and its affine_error computed in chunks
(:func:`sakecli.core.quality.affine_error_chunked`).  Not run in CI.

    python benchmarks/bench_scale.py [-o benchmarks/results/scale.md] [--rows 50k 200k selection 500k 1m 1m-full 10m
                                     100m 100m-zarr]
"""

import argparse
import json
import os
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # the repository: paper.compare

#: rows of the benchmark: name -> (n, solve.landmarks or a peer's name)
ROWS = {
    "50k": [(50_000, "auto"), (50_000, "LTSA")],
    "200k": [(200_000, "none"), (200_000, 20_000), (200_000, 50_000), (200_000, 100_000)],
    "selection": [],  # filled by selection_rows
    "500k": [(500_000, "none"), (500_000, 50_000)],
    "1m": [(1_000_000, "auto"), (1_000_000, 100_000)],
    "1m-full": [(1_000_000, "none")],  # about 5-7 minutes and up to 12 GiB
    "10m": [(10_000_000, "auto")],
    "100m": [(100_000_000, "auto")],  # 4 GB of HDF5 (X, U) in a temporary folder; about 20 minutes
    "100m-zarr": [(100_000_000, "auto-zarr")],  # the same points in a Zarr group (X, U)
    "1m-dask": [(1_000_000, "auto-dask")],  # engine.kind: dask, a loopback LocalCluster of 2 workers
}
#: rows left out of the default run (``make bench-huge`` runs them)
HUGE_ROWS = ("100m", "100m-zarr")
#: landmark selections compared at 200k (same counts, same run)
SELECTION_COUNTS = (20_000, 50_000)
PEER_K = 15
GENERATE_CHUNK = 1_000_000


def generate_roll_h5(path, n, seed=0, chunk=GENERATE_CHUNK):
    """A clean Swiss roll of n points written chunk by chunk into ``path`` (datasets X, U); i.i.d. uniform in
    area, each chunk from its own seed."""
    import h5py

    from sakecli.data.generators import swiss_roll

    with h5py.File(path, "w") as f:
        X = f.create_dataset("X", (n, 3), np.float64)
        U = f.create_dataset("U", (n, 2), np.float64)
        for i, start in enumerate(range(0, n, chunk)):
            stop = min(n, start + chunk)
            X[start:stop], U[start:stop] = swiss_roll(stop - start, seed=seed * 100_003 + i)


def generate_roll_zarr(path, n, seed=0, chunk=GENERATE_CHUNK):
    """The points of :func:`generate_roll_h5` written chunk by chunk into a Zarr group (arrays X, U)."""
    import zarr

    from sakecli.data.generators import swiss_roll

    group = zarr.open_group(path, mode="w")
    X = group.create_array("X", shape=(n, 3), dtype=np.float64, chunks=(chunk, 3))
    U = group.create_array("U", shape=(n, 2), dtype=np.float64, chunks=(chunk, 2))
    for i, start in enumerate(range(0, n, chunk)):
        stop = min(n, start + chunk)
        X[start:stop], U[start:stop] = swiss_roll(stop - start, seed=seed * 100_003 + i)


def roll_config(folder, n, landmarks):
    """A `sake run` config for the clean roll of n points (a chunked HDF5 file from 5M points on); a
    landmarks setting ending in '-dask' runs on a loopback LocalCluster of 2 workers, one ending in '-zarr'
    reads a Zarr group instead of the HDF5 file."""
    import yaml

    engine, kind = {"kind": "local"}, "hdf5"
    if str(landmarks).endswith("-dask"):
        landmarks, engine = str(landmarks)[: -len("-dask")], {"kind": "dask", "workers": 2}
    if str(landmarks).endswith("-zarr"):
        landmarks, kind = str(landmarks)[: -len("-zarr")], "zarr"
    cfg = {"output": os.path.join(folder, "run"), "dim": 2, "solve": {"landmarks": landmarks}, "engine": engine}
    if n >= 5_000_000:
        path = os.path.join(folder, "roll.h5" if kind == "hdf5" else "roll.zarr")
        start = time.perf_counter()
        (generate_roll_h5 if kind == "hdf5" else generate_roll_zarr)(path, n)
        print(f"  generated {n} points in chunks in {time.perf_counter() - start:.1f} s", file=sys.stderr)
        cfg["data"] = {"path": path, "dataset": "X", "truth": "U"}
    else:
        cfg["data"] = {"generator": "swiss_roll", "n": n, "seed": 0}
    config = os.path.join(folder, "config.yaml")
    with open(config, "w") as fh:
        yaml.safe_dump(cfg, fh)
    return config, cfg


def time_command(cmd, timeout):
    """(wall seconds, peak RSS GiB or None, stdout, stderr, return code) of a command under /usr/bin/time -v."""
    timer = shutil.which("time") or ("/usr/bin/time" if os.path.exists("/usr/bin/time") else None)
    full = [timer, "-v"] + cmd if timer else cmd
    start = time.perf_counter()
    proc = subprocess.run(full, capture_output=True, text=True, timeout=timeout)
    wall = time.perf_counter() - start
    match = re.search(r"Maximum resident set size \(kbytes\): (\d+)", proc.stderr)
    rss = int(match.group(1)) / 2**20 if match else None
    return wall, rss, proc.stdout, proc.stderr, proc.returncode


def sake_row(n, landmarks, timeout):
    """One `sake run` of the roll; a dict of measurements."""
    import h5py

    from sakecli.core.quality import affine_error_chunked
    from sakecli.io.sources import RowSource

    folder = tempfile.mkdtemp(prefix="sake-scale-")
    try:
        config, cfg = roll_config(folder, n, landmarks)
        wall, rss, out, err, code = time_command([sys.executable, "-m", "sakecli.cli.main", "run", config], timeout)
        row = {"method": f"SAKE landmarks={landmarks}", "n": n, "seconds": wall, "peak_rss_gib": rss}
        if code != 0:
            row["error"] = (err.strip().splitlines() or ["failed"])[-1][:100]
            return row
        row["stages"] = {
            m.group(1): float(m.group(2))
            for m in re.finditer(r"^(graph|neighborhoods|local|assemble|solve)\s+ran\s+([\d.]+) s", out, re.M)
        }
        check = re.search(r"^self-check .*\((passed|FAILED)\)$", out, re.M)
        row["self_check"] = check.group(1) if check else None
        placed = re.findall(r"placement: \d+/\d+ \(100%, ([\d.]+) s[,)]", err)
        row["placement_seconds"] = float(placed[-1]) if placed else None
        with h5py.File(os.path.join(cfg["output"], "embedding.h5"), "r") as f:
            row["landmarks"] = int(f.attrs.get("landmarks", n))
            if n >= 5_000_000:  # against every point's truth, read from the data file in chunks
                truth = RowSource("zarr" if cfg["data"]["path"].endswith(".zarr") else "hdf5", cfg["data"]["path"], "U")
                row["affine_error"] = affine_error_chunked(lambda a, b: (f["Z"][a:b], truth[a:b]), n)
            else:
                row["affine_error"] = float(f.attrs["affine_error"])
        return row
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def peer_row(n, method):
    """scikit-learn's method on the same roll, in this process."""
    from paper.compare import run_peer
    from sakecli.core.quality import affine_error
    from sakecli.data.generators import swiss_roll

    X, U = swiss_roll(n, seed=0)
    Z, seconds = run_peer(method, X, 2, PEER_K)
    return {
        "method": f"scikit-learn {method} (k={PEER_K})",
        "n": n,
        "seconds": seconds,
        "peak_rss_gib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
        "affine_error": None if Z is None else affine_error(Z, U),
    }


def selection_row(n, count, method):
    """Landmark selection compared in memory: the landmark chain (core/embed.py) with one selection."""
    from sakecli.core import landmarks
    from sakecli.core.embed import embed_points
    from sakecli.core.quality import affine_error
    from sakecli.data.generators import swiss_roll
    from sakecli.params import EmbedOptions

    X, U = swiss_roll(n, seed=0)
    start = time.perf_counter()
    landmarks.DEFAULT_SELECTION = method  # this process only: the front ends always take the default
    out = embed_points(X, EmbedOptions.from_values({"solve.landmarks": count}))
    return {
        "method": f"selection {method}, {count} landmarks",
        "n": n,
        "seconds": time.perf_counter() - start,
        "peak_rss_gib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
        "affine_error": affine_error(out.solve.Z, U),
        "landmarks": count,
    }


def run_isolated(args, timeout):
    """A row in a fresh interpreter (its own peak RSS); a dict."""
    cmd = [sys.executable, os.path.abspath(__file__), "--one"] + [str(a) for a in args]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"method": " ".join(map(str, args)), "n": args[1], "error": f"over {timeout} s"}
    if proc.returncode != 0:
        return {
            "method": " ".join(map(str, args)),
            "n": args[1],
            "error": (proc.stderr.strip().splitlines() or ["failed"])[-1][:100],
        }
    return json.loads(proc.stdout.strip().splitlines()[-1])


def fmt(r):
    if "error" in r:
        return f"| {r['method']} | {r['n']} | – | – | – | – | – | – | {r['error']} |"
    stages = " / ".join(f"{v:.1f}" for v in r.get("stages", {}).values()) or "–"
    err = "failed" if r.get("affine_error") is None else f"{r['affine_error']:.2e}"
    rss = "–" if r.get("peak_rss_gib") is None else f"{r['peak_rss_gib']:.2f}"
    placed = "–" if r.get("placement_seconds") is None else f"{r['placement_seconds']:.1f}"
    per_point = f"{1e6 * r['seconds'] / r['n']:.1f}"
    check = r.get("self_check") or "–"
    return (
        f"| {r['method']} | {r['n']} | {r['seconds']:.1f} | {per_point} | {rss} | {err} | {check} | {placed} "
        f"| {stages} |"
    )


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--one", nargs="+", help=argparse.SUPPRESS)
    parser.add_argument("-o", "--output", default="benchmarks/results/scale.md")
    parser.add_argument("--rows", nargs="*", default=[r for r in ROWS if r not in HUGE_ROWS], choices=list(ROWS))
    parser.add_argument("--timeout", type=int, default=1800)
    parser.add_argument(
        "--render",
        nargs="+",
        metavar="JSON",
        help="write the table of rows saved by earlier runs (their .json files) instead of running",
    )
    args = parser.parse_args(argv)
    if args.one:
        kind, n = args.one[0], int(args.one[1])
        if kind == "sake":
            value = args.one[2]
            row = sake_row(n, int(value) if value.isdigit() else value, args.timeout)
        elif kind == "peer":
            row = peer_row(n, args.one[2])
        else:
            row = selection_row(n, int(args.one[2]), args.one[3])
        print(json.dumps(row))
        return
    jobs = []
    for name in args.rows:
        if name == "selection":
            jobs += [("select", 200_000, count, method) for count in SELECTION_COUNTS for method in ("random", "voxel")]
        for n, what in ROWS[name]:
            jobs.append(("peer", n, what) if what == "LTSA" else ("sake", n, what))
    rows = []
    for path in args.render or []:
        with open(path) as fh:
            rows += json.load(fh)
    for job in jobs if not args.render else []:
        print("running", *job, file=sys.stderr, flush=True)
        rows.append(run_isolated(job, args.timeout))
        print("  ", fmt(rows[-1]), file=sys.stderr, flush=True)
    header = [
        "# Scale: `sake run` in landmark mode and with the full solve",
        "",
        f"Generated by `make bench-scale` (benchmarks/bench_scale.py) on {os.cpu_count()} cores; clean Swiss "
        f"roll (height 21), dim 2, default k and K; each row its own process. Seconds are wall seconds end "
        f"to end (data generation included, except the chunked HDF5 file of 10M points); peak RSS is the "
        f"largest process's. Stages: graph / neighborhoods / local / assemble / solve (landmark mode: the "
        f"solve stage includes the placement of every point).",
        "",
        "| method | n | seconds | µs per point | peak RSS (GiB) | affine_error | self-check | placement (s) "
        "| stages (s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    text = "\n".join(header + [fmt(r) for r in rows]) + "\n"
    os.makedirs(os.path.dirname(os.path.abspath(args.output)), exist_ok=True)
    with open(args.output, "w") as fh:
        fh.write(text)
    with open(os.path.splitext(args.output)[0] + ".json", "w") as fh:
        json.dump(rows, fh, indent=1)
    print(text)


if __name__ == "__main__":
    main()
