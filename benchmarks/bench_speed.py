"""Speed and scale benchmark: SAKE per stage and end to end against scikit-learn, same data, same run.

Each measurement runs in its own process (peak RSS is that process's).  Writes
a markdown table of seconds, peak RSS and affine_error (``make bench``; not in CI).

    python benchmarks/bench_speed.py [-o benchmarks/results/speed.md] [--sizes 2000 10000 50000]
                                     [--sake-only 200000 1000000]
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # the repository: paper.compare

PEER_K = 15
#: scikit-learn methods and the largest n each is run at (Isomap is O(n^2) memory)
PEER_LIMITS = {"LTSA": 50000, "MLLE": 50000, "Isomap": 10000}


def measure_one(method, n):
    """Run one method on the clean Swiss roll of n points; return a dict of measurements."""
    from sakecli.core.quality import affine_error
    from sakecli.data.generators import swiss_roll

    X, U = swiss_roll(n, seed=0)
    out = {"method": method, "n": n}
    if method == "SAKE":
        from sakecli.core.embed import embed_points
        from sakecli.core.store import MemoryStore
        from sakecli.params import EmbedOptions

        start = time.perf_counter()
        store = MemoryStore()
        result = embed_points(
            X, EmbedOptions.from_values({"graph.k": 10, "neighborhoods.K": 20, "solve.landmarks": "none"}), store=store
        )
        out["seconds"] = time.perf_counter() - start
        out["stages"] = store.seconds
        out["factorization"] = result.solve.factorization
        out["n_solves"] = result.solve.n_solves
        Z = result.solve.Z
    else:
        from paper.compare import run_peer

        Z, out["seconds"] = run_peer(method, X, 2, PEER_K)
    out["affine_error"] = None if Z is None else affine_error(Z, U)
    out["peak_rss_gib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    return out


def run_isolated(method, n, timeout):
    """measure_one in a fresh interpreter; None on failure or timeout."""
    cmd = [sys.executable, os.path.abspath(__file__), "--one", method, str(n)]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"method": method, "n": n, "error": f"over {timeout} s"}
    if proc.returncode != 0:
        return {"method": method, "n": n, "error": (proc.stderr.strip().splitlines() or ["failed"])[-1][:80]}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def fmt(r):
    if "error" in r:
        return f"| {r['method']} | {r['n']} | – | – | – | {r['error']} |"
    stages = " / ".join(f"{v:.1f}" for v in r.get("stages", {}).values())
    err = "failed" if r["affine_error"] is None else f"{r['affine_error']:.2e}"
    return f"| {r['method']} | {r['n']} | {r['seconds']:.1f} | {r['peak_rss_gib']:.2f} | {err} | {stages} |"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--one", nargs=2, metavar=("METHOD", "N"), help=argparse.SUPPRESS)
    parser.add_argument("-o", "--output", default="benchmarks/results/speed.md")
    parser.add_argument("--sizes", type=int, nargs="*", default=[2000, 10000, 50000])
    parser.add_argument("--sake-only", type=int, nargs="*", default=[200000, 1000000])
    parser.add_argument("--timeout", type=int, default=1800)
    args = parser.parse_args(argv)
    if args.one:
        print(json.dumps(measure_one(args.one[0], int(args.one[1]))))
        return
    rows = []
    for n in args.sizes:
        for method in ["SAKE"] + [m for m, limit in PEER_LIMITS.items() if n <= limit]:
            rows.append(run_isolated(method, n, args.timeout))
            print(fmt(rows[-1]), file=sys.stderr, flush=True)
    for n in args.sake_only:
        rows.append(run_isolated("SAKE", n, args.timeout))
        print(fmt(rows[-1]), file=sys.stderr, flush=True)
    sake = {r["n"]: r["seconds"] for r in rows if r["method"] == "SAKE" and "error" not in r}
    lines = [
        "# Speed benchmark",
        "",
        f"Clean Swiss roll, d = 2. SAKE with (k, K) = (10, 20); scikit-learn with k = {PEER_K} (ARPACK). "
        "Each row is its own process.",
        "",
        "| method | n | seconds | peak RSS (GiB) | affine_error | SAKE stages (graph / neighborhoods / "
        "local / assemble / solve) |",
        "|---|---|---|---|---|---|",
    ]
    lines += [fmt(r) for r in rows]
    for r in rows:
        if r["method"] == "LTSA" and "error" not in r and r["n"] in sake:
            lines.append(f"\nn = {r['n']}: SAKE / LTSA time ratio = {sake[r['n']] / r['seconds']:.3f}")
    big = sorted(sake)
    if len(big) >= 2 and big[-1] > big[0]:
        lo = [n for n in big if n >= 10000] or big
        slope = np.polyfit(np.log(lo), np.log([sake[n] for n in lo]), 1)[0]
        lines.append(f"\nFitted growth of SAKE's end-to-end time over n in {lo}: n^{slope:.2f}")
    os.makedirs(os.path.dirname(os.path.abspath(args.output)), exist_ok=True)
    with open(args.output, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print(f"wrote {args.output}", file=sys.stderr)


if __name__ == "__main__":
    main()
