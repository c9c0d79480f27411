"""Golden check: SAKE's affine_error on the quality and noise tables' cases against a stored golden file.

Cases (SAKE only, at its defaults: ``SAKE(n_components=d)``, the precomputed rows with
``metric='precomputed'``):

- ``quality``: every dataset of ``bench_quality.py``'s table (``DATASETS``);
- ``precomputed``: ``bench_quality.py``'s precomputed section (its shapes, tuned and not, valences 10, 13,
  20, 30, seeds 0 - 2, n = 1500) on ``kneighbors_graph(X, g, mode='distance')``;
- ``noise``: ``bench_noise.py``'s rows of n = 2000 (Gaussian sigma 0.1, 0.28, 0.5 and sparse 10 %, 20 %,
  seeds 0 - 2);
- ``3-box``: ``bent_box`` and ``rolled_box`` at 4000 points, seeds 0 - 3.

``make bench-golden`` reruns every case with the code on the path, prints its ratio to the golden error
and exits 1 listing the cases more than 20 % worse (errors below 1e-8, rounding, are not compared).  ``--write`` stores the current code's errors as the
golden; ``--write-reference NAME`` stores them as a reference column (another commit's code on
PYTHONPATH, the golden's own values unchanged).

    python benchmarks/check_golden.py [--golden benchmarks/results/quality_golden.json] [--only TEXT]
                                      [--tolerance 1.2] [--write | --write-reference NAME]
"""

# sakecli first, from the path as given (PYTHONPATH may name another commit's code), before
# bench_quality puts this repository on sys.path
import sakecli  # noqa: I001
from sakecli import SAKE
from sakecli.core.quality import affine_error
from sakecli.data import generators as gen
from sakecli.errors import SakeWarning

import argparse
import datetime
import json
import os
import subprocess
import sys
import time
import warnings

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import bench_quality  # noqa: E402 (after the path insert above)

GOLDEN = os.path.join(HERE, "results", "quality_golden.json")
TOLERANCE = 1.2
#: errors below this are rounding (a flat patch is recovered to 1e-13): a case is flagged when its error
#: exceeds tolerance x max(golden, FLOOR)
FLOOR = 1e-8


def cases():
    """[(key, group, d, precomputed, make)]: ``make()`` -> (X or a distance graph, U)."""
    from sklearn.neighbors import kneighbors_graph

    out = [
        (title, "quality", d, False, lambda name=name, params=params: getattr(gen, name)(**params))
        for title, name, params, d, _ in bench_quality.DATASETS
    ]
    shapes = dict(bench_quality.PRECOMPUTED_SHAPES, **bench_quality.PRECOMPUTED_UNTUNED)
    for shape, make in shapes.items():
        for g in bench_quality.PRECOMPUTED_VALENCES:
            for seed in bench_quality.PRECOMPUTED_SEEDS:

                def graph(make=make, g=g, seed=seed):
                    X, U = make(bench_quality.PRECOMPUTED_N, seed)
                    return kneighbors_graph(X, g, mode="distance"), U

                out.append((f"precomputed {shape}, g={g}, seed {seed}", "precomputed", 2, True, graph))
    for sigma in (0.1, 0.28, 0.5):
        for seed in range(3):
            out.append(
                (
                    f"noise gaussian {sigma:g}, n=2000, seed {seed}",
                    "noise",
                    2,
                    False,
                    lambda sigma=sigma, seed=seed: gen.swiss_roll_gaussian_noise(2000, seed=seed, noise=sigma),
                )
            )
    for fraction in (0.1, 0.2):
        for seed in range(3):
            out.append(
                (
                    f"noise sparse {fraction:g}, n=2000, seed {seed}",
                    "noise",
                    2,
                    False,
                    lambda fraction=fraction, seed=seed: gen.swiss_roll_sparse_noise(
                        2000, seed=seed, noise=1.0, noise_fraction=fraction
                    ),
                )
            )
    for name in ("bent_box", "rolled_box"):
        for seed in range(4):
            out.append(
                (
                    f"{name.replace('_', ' ')} in R^5, n=4000, seed {seed}",
                    "3-box",
                    3,
                    False,
                    lambda name=name, seed=seed: getattr(gen, name)(4000, seed=seed),
                )
            )
    return out


def measure(d, precomputed, make):
    """(affine_error, seconds, SakeWarnings) of SAKE at its defaults on one case."""
    X, U = make()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        start = time.perf_counter()
        Z = SAKE(n_components=d, **({"metric": "precomputed"} if precomputed else {})).fit_transform(X)
        seconds = time.perf_counter() - start
    return affine_error(Z, U), seconds, sum(issubclass(w.category, SakeWarning) for w in caught)


def code_version():
    """{'path', 'commit', 'sakecli_last_changed_in'} of the sakecli on the path."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(sakecli.__file__)))
    try:
        commit = subprocess.run(
            ["git", "-C", root, "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", root, "status", "--porcelain", "--untracked-files=no", "sakecli"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        changed = subprocess.run(
            ["git", "-C", root, "log", "-1", "--format=%h", "--", "sakecli"], capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit, dirty, changed = "unknown", "", "unknown"
    return {"path": root, "commit": commit + ("+changes" if dirty else ""), "sakecli_last_changed_in": changed}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--golden", default=GOLDEN)
    ap.add_argument("--only", default=None, help="only the cases whose name contains this text")
    ap.add_argument("--tolerance", type=float, default=TOLERANCE, help="flag a case above this x golden")
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--write", action="store_true", help="store this code's errors as the golden")
    mode.add_argument("--write-reference", metavar="NAME", help="store them as the reference column NAME")
    args = ap.parse_args(argv)
    version = code_version()
    print(f"sakecli from {version['path']} (commit {version['commit']})", file=sys.stderr, flush=True)
    golden = {"cases": {}, "references": {}}
    if os.path.exists(args.golden):
        with open(args.golden) as fh:
            golden = json.load(fh)
    elif not args.write:
        print(f"error: no golden file {args.golden}; write one with --write", file=sys.stderr)
        return 2
    with warnings.catch_warnings():  # compile the kernels before anything is timed
        warnings.simplefilter("ignore")
        SAKE().fit(gen.swiss_roll(400, seed=0)[0])
    worse, measured = [], {}
    for key, group, d, precomputed, make in cases():
        if args.only and args.only not in key:
            continue
        error, seconds, warned = measure(d, precomputed, make)
        measured[key] = {
            "group": group,
            "d": d,
            "affine_error": error,
            "seconds": round(seconds, 2),
            "warnings": warned,
        }
        stored = golden["cases"].get(key, {}).get("affine_error")
        ratio = error / stored if stored else float("nan")
        flagged = bool(stored) and error > args.tolerance * max(stored, FLOOR)
        if flagged:
            worse.append((key, error, stored, ratio))
        print(
            f"{key:52s} affine_error {error:.3e}  golden {stored if stored else float('nan'):.3e}  "
            f"ratio {ratio:5.2f}  {seconds:6.2f} s  {warned} warnings{'  WORSE' if flagged else ''}",
            file=sys.stderr,
            flush=True,
        )
    if args.write or args.write_reference:
        stamp = {**version, "date": datetime.date.today().isoformat()}
        if args.write:
            golden["code"] = stamp
            golden["tolerance"] = args.tolerance
            for key, row in measured.items():
                golden["cases"].setdefault(key, {}).update(row)
        else:
            golden["references"][args.write_reference] = stamp
            for key, row in measured.items():
                golden["cases"].setdefault(key, {})[args.write_reference] = row["affine_error"]
        os.makedirs(os.path.dirname(os.path.abspath(args.golden)), exist_ok=True)
        with open(args.golden, "w") as fh:
            json.dump(golden, fh, indent=1)
        print(f"wrote {args.golden}", file=sys.stderr)
        return 0
    if worse:
        print(
            f"\n{len(worse)} case(s) more than {100 * (args.tolerance - 1):.0f} % worse than the golden:",
            file=sys.stderr,
        )
        for key, error, stored, ratio in worse:
            print(f"  {key}: {error:.3e} against {stored:.3e} ({ratio:.2f} x)", file=sys.stderr)
        return 1
    print(
        f"\nno case more than {100 * (args.tolerance - 1):.0f} % worse than the golden ({len(measured)} cases)",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
