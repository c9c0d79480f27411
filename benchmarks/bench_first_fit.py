"""The first fit of an install: with an empty numba cache, after `sake compile`, against the next process.

For each case (a 50,000-point Swiss roll, a 10,000-point noisy roll) the same
``SAKE().fit`` runs in a fresh process right after ``sake compile`` filled an
empty cache (a temporary ``NUMBA_CACHE_DIR``), then again in new processes:
the ratio first / next is what a user who times the first fit sees (target
<= 1.5).  Each process also reports the kernels it had to compile (none, when
``sake compile`` reached them all).  ``--cold`` adds the first fit on an empty
cache without ``sake compile`` (the cost ``sake compile`` moves out of the fit).

    python benchmarks/bench_first_fit.py -o benchmarks/results/first_fit.md
"""

import argparse
import json
import os
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

#: name -> (generator call, description)
CASES = {
    "roll50k": ("swiss_roll(50000, seed=0)", "Swiss roll, 50,000 points (landmarks: auto)"),
    "noisy10k": ("swiss_roll_gaussian_noise(10000, seed=0)", "noisy roll (Gaussian sigma 0.28), 10,000 points"),
}

FIT = """
import json, time
t0 = time.perf_counter()
from sakecli import SAKE
from sakecli.data.generators import swiss_roll, swiss_roll_gaussian_noise
from sakecli.cli.compile_kernels import compiled_in_this_process
X = {call}[0]
t1 = time.perf_counter()
SAKE().fit(X)
t2 = time.perf_counter()
print(json.dumps({{"fit_s": t2 - t1, "import_s": t1 - t0, "compiled": compiled_in_this_process()}}))
"""


def children_cpu():
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def run(cmd, env):
    """(result, wall seconds, CPU seconds) of a subprocess."""
    t0, c0 = time.perf_counter(), children_cpu()
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
    wall, cpu = time.perf_counter() - t0, children_cpu() - c0
    if res.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{res.stderr}")
    return res, wall, cpu


def fit(case, env):
    res, wall, cpu = run([sys.executable, "-c", FIT.format(call=CASES[case][0])], env)
    out = json.loads(res.stdout.strip().splitlines()[-1])
    out["wall_s"], out["cpu_s"] = wall, cpu
    out["announced"] = "compiling the numerical kernels" in res.stderr
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default=None, help="Markdown results file")
    ap.add_argument("--next", type=int, default=2, help="fits in later processes per case")
    ap.add_argument("--cold", action="store_true", help="also the first fit on an empty cache without sake compile")
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    args = ap.parse_args()

    base = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    folder = tempfile.mkdtemp(prefix="sake-numba-cache-")
    rows, lines = {}, []
    try:
        env = dict(base, NUMBA_CACHE_DIR=os.path.join(folder, "compiled"))
        res, compile_s, compile_cpu = run([sys.executable, "-m", "sakecli", "compile"], env)
        print(res.stdout, flush=True)
        lines += ["```", res.stdout.strip(), "```"]
        for case in args.cases:
            first = fit(case, env)
            nxt = [fit(case, env) for _ in range(args.next)]
            rows[case] = {"first": first, "next": nxt}
            if args.cold:
                cold_env = dict(base, NUMBA_CACHE_DIR=os.path.join(folder, f"cold-{case}"))
                rows[case]["cold"] = fit(case, cold_env)
            print(case, json.dumps(rows[case]), flush=True)
    finally:
        shutil.rmtree(folder, ignore_errors=True)

    out = [
        f"# First fit after `sake compile` ({time.strftime('%Y-%m-%d')})",
        "",
        f"`python benchmarks/bench_first_fit.py{' --cold' if args.cold else ''}` on {platform.node()} "
        f"({os.cpu_count()} CPU cores, Python {platform.python_version()}); every figure is one process's "
        f"`SAKE().fit` at the defaults (data generation and imports not counted), the numba cache an empty "
        f"temporary NUMBA_CACHE_DIR filled by `sake compile` first.",
        "",
        f"`sake compile` on the empty cache: **{compile_s:.1f} s** wall, {compile_cpu:.1f} s CPU (user + system; "
        f"the load average was {os.getloadavg()[0]:.1f} at the end on {os.cpu_count()} cores).",
        "",
        "| case | first fit after compile | next processes | first / next (mean) | kernels compiled in the "
        "first fit | first fit, empty cache, no compile |",
        "|---|---|---|---|---|---|",
    ]
    for case, r in rows.items():
        nexts = [x["fit_s"] for x in r["next"]]
        mean = sum(nexts) / len(nexts)
        compiled = sum(r["first"]["compiled"].values())
        cold = (
            f"{r['cold']['fit_s']:.1f} s ({r['cold']['cpu_s']:.0f} s CPU in the process)" if "cold" in r else "not run"
        )
        out.append(
            f"| {CASES[case][1]} | {r['first']['fit_s']:.2f} s | "
            f"{', '.join(f'{x:.2f} s' for x in nexts)} | {r['first']['fit_s'] / mean:.2f} | {compiled} | "
            f"{cold} |"
        )
    out += ["", "`sake compile`'s report:", ""] + lines
    text = "\n".join(out) + "\n"
    print(text)
    if args.output:
        with open(args.output, "w") as fh:
            fh.write(text)


if __name__ == "__main__":
    main()
