"""Held-out benchmark: SAKE at its defaults against Isomap and LTSA on random manifolds with exact truth.

Each case is one random manifold of ``random_manifolds.py`` (a developable sheet, a flat torus patch or a
3-box, with random density, noise and clutter), drawn from its own seed; the case seeds are drawn from
the run's ``--seed`` (default: the time, printed), so a run is replayed with ``--seed`` and one case
with ``--case SEED``.  On the same points: ``SAKE(n_components=d)``, Isomap with k = 10 and 15 (the
better of the two kept) and LTSA (scikit-learn's ``LocallyLinearEmbedding(method='ltsa')``) with
k = 12 and 15 (the better kept; a failure counts as inf).  Score: ``affine_error`` against the truth on
the inliers (the clutter rows are embedded with the rest and left out of the score).  SAKE wins a case
when its error is below both peers'.

    python benchmarks/bench_random.py [--seed S] [--count 200] [--families sheet_bent torus ...] [--jobs 2]
                                      [-o benchmarks/results/random.md]
    python benchmarks/bench_random.py --case SEED [SEED ...]     # replay cases (printed, nothing written)

Writes the markdown table and summary to ``-o`` and the rows beside it (``.csv`` and ``.json``).
"""

import argparse
import csv
import json
import multiprocessing
import os
import sys
import time
import warnings

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)  # random_manifolds
sys.path.insert(1, os.path.dirname(HERE))  # the repository: paper.compare

from random_manifolds import FAMILIES, draw_case  # noqa: E402 (after the path insert above)

ISOMAP_K = (10, 15)
LTSA_K = (12, 15)


def _warm_up(threads):
    """Load the compiled kernels before anything is timed; one thread per process when several run."""
    if threads:
        from threadpoolctl import threadpool_limits

        threadpool_limits(threads)
        import numba

        numba.set_num_threads(threads)
    from sakecli import SAKE
    from sakecli.data.generators import swiss_roll

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        SAKE(n_components=2).fit(swiss_roll(400, seed=0)[0])


def _best_peer(name, ks, X, d, U, inlier):
    """(best affine_error over ks (inf if every k failed), its k, its seconds) of a scikit-learn peer."""
    from paper.compare import run_peer
    from sakecli.core.quality import affine_error

    results = []
    for k in ks:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            Z, seconds = run_peer(name, X, d, k)
        results.append((np.inf if Z is None else affine_error(Z[inlier], U[inlier]), k, seconds))
    return min(results, key=lambda r: r[0])


def run_case(seed):
    """One case's row (dict): what was drawn, each method's affine_error and seconds, SAKE's warnings."""
    from sakecli import SAKE
    from sakecli.core.quality import affine_error
    from sakecli.errors import SakeWarning

    case = draw_case(seed)
    X, U, inlier, d = case.X, case.U, case.inlier, case.U.shape[1]
    row = {"seed": seed, **{k: case.info[k] for k in ("family", "n", "D", "d", "shape", "density", "noise", "clutter")}}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        start = time.perf_counter()
        try:
            Z = SAKE(n_components=d).fit_transform(X)
            row["sake"] = affine_error(Z[inlier], U[inlier]) if np.all(np.isfinite(Z[inlier])) else np.inf
            row["sake_failure"] = ""
        except Exception as exc:  # noqa: BLE001 (reported in the row, as the peers' failures are)
            row["sake"], row["sake_failure"] = np.inf, f"{type(exc).__name__}: {exc}"[:200]
        row["sake_s"] = time.perf_counter() - start
    said = [str(w.message) for w in caught if issubclass(w.category, SakeWarning)]
    row["sake_warnings"] = len(said)
    row["sake_warning_text"] = " | ".join(sorted({m.split(".")[0][:120] for m in said}))
    row["isomap"], row["isomap_k"], row["isomap_s"] = _best_peer("Isomap", ISOMAP_K, X, d, U, inlier)
    row["ltsa"], row["ltsa_k"], row["ltsa_s"] = _best_peer("LTSA", LTSA_K, X, d, U, inlier)
    row["best_peer"] = min(row["isomap"], row["ltsa"])
    row["ratio"] = (
        row["sake"] / row["best_peer"]
        if np.isfinite(row["best_peer"])
        else (1.0 if not np.isfinite(row["sake"]) else 0.0)
    )
    row["win"] = bool(row["sake"] < row["best_peer"])
    return row


def case_seeds(seed, count, families):
    """``count`` case seeds drawn from the run's seed, each of a family in ``families``."""
    rng = np.random.default_rng(seed)
    seeds = []
    while len(seeds) < count:
        s = int(rng.integers(0, 2**31 - 1))
        if FAMILIES[s % len(FAMILIES)] in families:
            seeds.append(s)
    return seeds


def _fmt(x):
    return "inf" if not np.isfinite(x) else f"{x:.2e}"


def replay(seed):
    return f"python benchmarks/bench_random.py --case {seed}"


def summary_lines(rows):
    """Markdown summary: win rate (overall, per family, with and without clutter), worst ratio, the losses."""
    wins = sum(r["win"] for r in rows)
    ratios = np.array([r["ratio"] for r in rows])
    worst = rows[int(np.argmax(ratios))]
    lines = [
        (
            f"- SAKE lowest on **{wins} / {len(rows)}** cases ({100.0 * wins / len(rows):.1f} %); "
            f"SAKE / best peer: median {np.median(ratios):.2f}, worst **{worst['ratio']:.2f}** "
            f"(seed {worst['seed']}, {worst['family']}); losses within 5 % of the best peer: "
            f"{int(np.sum((ratios >= 1.0) & (ratios <= 1.05)))}; cases worse than 1.5 x the best peer: "
            f"{int(np.sum(ratios > 1.5))}."
        ),
        (
            f"- SAKE warned on {sum(r['sake_warnings'] > 0 for r in rows)} cases "
            f"({sum(r['sake_warnings'] > 0 and r['win'] for r in rows)} of them won); failed on "
            f"{sum(bool(r['sake_failure']) for r in rows)}; LTSA failed (both k) on "
            f"{sum(not np.isfinite(r['ltsa']) for r in rows)}."
        ),
        "",
        "| subset | cases | SAKE lowest | median SAKE / best peer | worst |",
        "|---|---|---|---|---|",
    ]
    groups = [(f, [r for r in rows if r["family"] == f]) for f in FAMILIES]
    groups += [
        ("no clutter", [r for r in rows if r["clutter"] == 0]),
        ("clutter", [r for r in rows if r["clutter"] > 0]),
        ("no noise", [r for r in rows if r["noise"] == "none"]),
        ("noise", [r for r in rows if r["noise"] != "none"]),
        ("Student-t noise", [r for r in rows if r["noise"].startswith("student")]),
        ("no clutter, no Student-t", [r for r in rows if r["clutter"] == 0 and not r["noise"].startswith("student")]),
    ]
    for name, group in groups:
        if group:
            rs = np.array([r["ratio"] for r in group])
            lines.append(
                f"| {name} | {len(group)} | {sum(r['win'] for r in group)} | {np.median(rs):.2f} | {rs.max():.2f} |"
            )
    losses = sorted((r for r in rows if not r["win"]), key=lambda r: -r["ratio"])
    lines += ["", f"### Losses ({len(losses)})", ""]
    if losses:
        lines += [
            "| seed | family | shape | noise | clutter | SAKE | Isomap | LTSA | ratio | warnings | replay |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        lines += [
            f"| {r['seed']} | {r['family']} | {r['shape']} | {r['noise']} | {r['clutter']:g} | "
            f"{_fmt(r['sake'])} | {_fmt(r['isomap'])} | {_fmt(r['ltsa'])} | {r['ratio']:.2f} | "
            f"{r['sake_warnings']} | `{replay(r['seed'])}` |"
            for r in losses
        ]
    return lines


def table_lines(rows):
    lines = [
        (
            "| seed | family | n | D | d | shape | density | noise | clutter | SAKE | s | warnings | "
            "Isomap (k) | s | LTSA (k) | s | SAKE / best | |"
        ),
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['seed']} | {r['family']} | {r['n']} | {r['D']} | {r['d']} | {r['shape']} | "
            f"{r['density']} | {r['noise']} | {r['clutter']:g} | {_fmt(r['sake'])} | {r['sake_s']:.2f} | "
            f"{r['sake_warnings']} | {_fmt(r['isomap'])} ({r['isomap_k']}) | {r['isomap_s']:.2f} | "
            f"{_fmt(r['ltsa'])} ({r['ltsa_k']}) | {r['ltsa_s']:.2f} | {r['ratio']:.2f} | "
            f"{'win' if r['win'] else 'LOSS'} |"
        )
    return lines


def _print_row(r):
    print(
        f"seed {r['seed']:>10} {r['family']:12s} n={r['n']} D={r['D']} {r['noise']:28s} clutter {r['clutter']:<4g} "
        f"SAKE {_fmt(r['sake'])} ({r['sake_s']:.1f} s, {r['sake_warnings']} warnings)  Isomap {_fmt(r['isomap'])}"
        f"  LTSA {_fmt(r['ltsa'])}  ratio {r['ratio']:.2f} {'win' if r['win'] else 'LOSS'}",
        file=sys.stderr,
        flush=True,
    )


def write(rows, path, header):
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as fh:
        fh.write(
            "\n".join(header + ["", "## Summary", ""] + summary_lines(rows) + ["", "## Cases", ""] + table_lines(rows))
            + "\n"
        )
    stem = os.path.splitext(path)[0]
    with open(stem + ".csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    with open(stem + ".json", "w") as fh:
        json.dump(
            [{k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in r.items()} for r in rows],
            fh,
            indent=1,
        )
    print(f"wrote {path}, {stem}.csv, {stem}.json", file=sys.stderr)


def rewrite(path, output):
    """The markdown of a run's .json (its header kept from the markdown beside it, when there is one)."""
    with open(path) as fh:
        rows = [{k: (np.inf if v is None else v) for k, v in r.items()} for r in json.load(fh)]
    old = os.path.splitext(path)[0] + ".md"
    header = ["# Random manifolds: SAKE at its defaults against Isomap and LTSA", ""]
    if os.path.exists(old):
        with open(old) as fh:
            header = fh.read().split("\n## Summary")[0].rstrip("\n").split("\n")
    write(rows, output, header)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=None, help="the run's seed (default: the time)")
    ap.add_argument("--count", type=int, default=200)
    ap.add_argument("--families", nargs="+", default=list(FAMILIES), choices=FAMILIES)
    ap.add_argument("--jobs", type=int, default=1, help="processes (each one thread)")
    ap.add_argument("--case", type=int, nargs="+", default=None, help="replay these case seeds only")
    ap.add_argument(
        "--from-json",
        metavar="PATH",
        default=None,
        help="rewrite the markdown of a finished or stopped run from its .json (nothing is run)",
    )
    ap.add_argument(
        "-o", "--output", default=None, help="markdown output (default benchmarks/results/random.md; none with --case)"
    )
    args = ap.parse_args(argv)
    if args.from_json:
        return rewrite(args.from_json, args.output or os.path.splitext(args.from_json)[0] + ".md")
    if args.case:
        seeds, seed = args.case, None
    else:
        seed = int(time.time()) if args.seed is None else args.seed
        print(
            f"run seed {seed} (replay: python benchmarks/bench_random.py --seed {seed} --count {args.count}"
            f"{' --families ' + ' '.join(args.families) if len(args.families) < len(FAMILIES) else ''})",
            file=sys.stderr,
            flush=True,
        )
        seeds = case_seeds(seed, args.count, args.families)
    output = args.output or (None if args.case else "benchmarks/results/random.md")
    threads = 1 if args.jobs > 1 else None
    start = time.perf_counter()
    rows = []

    def header():
        wall = time.perf_counter() - start
        done = "" if len(rows) == len(seeds) else f" (of {len(seeds)} asked for: the run was stopped)"
        return [
            "# Random manifolds: SAKE at its defaults against Isomap and LTSA",
            "",
            "`benchmarks/bench_random.py` (generator `benchmarks/random_manifolds.py`), "
            + (f"run seed {seed}, " if seed is not None else "replayed cases, ")
            + f"{len(rows)} cases{done}, {args.jobs} process(es){' of one thread each' if threads else ''}, "
            f"{wall / 60:.1f} min. Each method on the same points; affine_error on the inliers (clutter "
            f"rows embedded, not scored); Isomap k = {ISOMAP_K[0]}, {ISOMAP_K[1]} and LTSA k = {LTSA_K[0]}, "
            f"{LTSA_K[1]}, the better k of each kept (its seconds shown); 'win': SAKE below both peers. "
            f"Rerun: `python benchmarks/bench_random.py --seed {seed} --count {len(rows)}"
            f"{' --families ' + ' '.join(args.families) if len(args.families) < len(FAMILIES) else ''}`; "
            "one case: `python benchmarks/bench_random.py --case SEED`.",
        ]

    def done(row):
        _print_row(row)
        rows.append(row)
        if output and len(rows) % 10 == 0 and len(rows) < len(seeds):  # a stopped run keeps what it measured
            write(rows, output, header())

    if args.jobs > 1:
        with multiprocessing.get_context("spawn").Pool(args.jobs, _warm_up, (threads,)) as pool:
            for row in pool.imap(run_case, seeds):
                done(row)
    else:
        _warm_up(threads)
        for s in seeds:
            done(run_case(s))
    print("\n".join(summary_lines(rows)), file=sys.stderr)
    if output:
        write(rows, output, header())
    return rows


if __name__ == "__main__":
    main()
