"""Outliers and heavy tails: SAKE at its defaults against Isomap and LTSA on a cluttered or heavy-tailed roll.

Cases (the package's Swiss roll, n = 2000 points on the roll, seeds 0-2 by default):

- ``clutter 0 / 3 / 10 %``: the clean roll plus that share of extra points uniform in its bounding box,
  shuffled in (scanner clutter); scored on the roll's own points (the inliers);
- ``gaussian 0.12`` / ``student-t nu=3 0.12`` / ``student-t nu=2 0.12``: the roll moved along its normal by
  0.12 times a standard normal or Student t sample (every point is an inlier and scored).

On the same points: ``SAKE()`` (``graph.outliers = 'place'``: the outliers found are left out of the fit
and placed by the out-of-sample map), ``SAKE(outliers='keep')`` (nothing looked for: the embedding before
outliers were found), Isomap k = 10, 15 and LTSA k = 12, 15.  Score: ``affine_error`` against the truth on the
inliers (the project's metric, ``sakecli.core.quality``); for SAKE also on the inliers it did not flag
(the far-moved samples of a heavy tail that landed past the next layer of the roll are placed there by
any map: 'not crossed' leaves out the samples moved more than pi, half the gap between two layers, for
every method), the precision and recall of its flags against the clutter, its SakeWarnings and seconds.

    python benchmarks/bench_outliers.py [--seeds 0 1 2] [--n 2000] [-o benchmarks/results/outliers.md]
"""

import argparse
import os
import sys
import time
import warnings

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))  # the repository: paper.compare

from sakecli import SAKE  # noqa: E402
from sakecli.core.quality import affine_error  # noqa: E402
from sakecli.data import generators as gen  # noqa: E402
from sakecli.errors import SakeWarning  # noqa: E402

PEERS = (("Isomap", 10), ("Isomap", 15), ("LTSA", 12), ("LTSA", 15))
SCALE = 0.12


def cluttered_roll(n, seed, fraction):
    """The roll plus ``fraction`` x n points uniform in its bounding box: X, U (NaN on clutter), inlier."""
    X, U = gen.swiss_roll(n, seed=seed)
    rng = np.random.default_rng(seed + 1000)
    m = int(round(fraction * n))
    lo, hi = X.min(axis=0), X.max(axis=0)
    X = np.vstack([X, lo + (hi - lo) * rng.uniform(size=(m, 3))])
    U = np.vstack([U, np.full((m, 2), np.nan)])
    inlier = np.r_[np.ones(n, bool), np.zeros(m, bool)]
    order = rng.permutation(n + m)
    return X[order], U[order], inlier[order], np.zeros(n + m)


def normal_noise_roll(n, seed, nu=None):
    """The roll moved along its normal by SCALE x N(0, 1) (nu None) or SCALE x Student t with nu degrees."""
    X, U = gen.swiss_roll(n, seed=seed)
    s_lo = gen._spiral_arclength(gen.ROLL_T_RANGE[0])
    _, normal, _ = gen._roll_points(U[:, 0] + s_lo, U[:, 1], gen.ROLL_T_RANGE)
    rng = np.random.default_rng(seed + 100)
    amount = SCALE * (rng.standard_normal(n) if nu is None else rng.standard_t(nu, n))
    return X + amount[:, None] * normal, U, np.ones(n, bool), np.abs(amount)


CASES = {
    "clutter 0 %": lambda n, s: cluttered_roll(n, s, 0.0),
    "clutter 3 %": lambda n, s: cluttered_roll(n, s, 0.03),
    "clutter 10 %": lambda n, s: cluttered_roll(n, s, 0.10),
    f"gaussian {SCALE}": lambda n, s: normal_noise_roll(n, s),
    f"student-t nu=3 {SCALE}": lambda n, s: normal_noise_roll(n, s, 3),
    f"student-t nu=2 {SCALE}": lambda n, s: normal_noise_roll(n, s, 2),
}


def fit_sake(X, **kw):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        start = time.perf_counter()
        model = SAKE(**kw).fit(X)
        seconds = time.perf_counter() - start
    return model, seconds, sum(issubclass(w.category, SakeWarning) for w in caught)


def run_case(name, n, seed):
    from paper.compare import run_peer

    X, U, inlier, moved = CASES[name](n, seed)
    row = {"case": name, "seed": seed, "n": X.shape[0], "n_out": int((~inlier).sum())}
    # samples moved past half the gap between two layers of the roll (2 pi): nearer another layer than their own,
    # where any map places them
    near = inlier & (moved < np.pi)
    row["n_crossed"] = int(np.sum(inlier & ~near))
    model, row["sake_s"], row["sake_warnings"] = fit_sake(X)
    Z, flagged = model.embedding_, model.outliers_
    row["sake"] = affine_error(Z[inlier], U[inlier])
    row["sake_unflagged"] = affine_error(Z[inlier & ~flagged], U[inlier & ~flagged])
    row["sake_near"] = affine_error(Z[near], U[near])
    row["flagged"] = int(flagged.sum())
    hit = int(np.sum(flagged & ~inlier))
    row["precision"] = hit / flagged.sum() if flagged.any() and row["n_out"] else float("nan")  # (no clutter: -)
    row["recall"] = hit / row["n_out"] if row["n_out"] else float("nan")
    keep, row["keep_s"], row["keep_warnings"] = fit_sake(X, outliers="keep")
    row["keep"] = affine_error(keep.embedding_[inlier], U[inlier])
    for peer, k in PEERS:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            Zp, seconds = run_peer(peer, X, 2, k)
        row[f"{peer}{k}"] = np.inf if Zp is None else affine_error(Zp[inlier], U[inlier])
        row[f"{peer}{k}_near"] = np.inf if Zp is None else affine_error(Zp[near], U[near])
        row[f"{peer}{k}_s"] = seconds
    return row


def _e(x):
    return "inf" if not np.isfinite(x) else f"{x:.2e}"


def _p(x):
    return "-" if not np.isfinite(x) else f"{x:.2f}"


def table(rows):
    head = (
        "| case | seed | n (outliers) | SAKE | unflagged | not crossed (crossed) | flagged | precision | recall | "
        "warnings | s | "
        "SAKE keep | warnings | s | " + " | ".join(f"{p} k={k}" for p, k in PEERS) + " | peer s |"
    )
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        peers = " | ".join(_e(r[f"{p}{k}"]) for p, k in PEERS)
        peer_s = "/".join(f"{r[f'{p}{k}_s']:.1f}" for p, k in PEERS)
        lines.append(
            f"| {r['case']} | {r['seed']} | {r['n']} ({r['n_out']}) | {_e(r['sake'])} | {_e(r['sake_unflagged'])} | "
            f"{_e(r['sake_near'])} ({r['n_crossed']}) | {r['flagged']} | {_p(r['precision'])} | {_p(r['recall'])} | {r['sake_warnings']} | {r['sake_s']:.1f} | "
            f"{_e(r['keep'])} | {r['keep_warnings']} | {r['keep_s']:.1f} | {peers} | {peer_s} |"
        )
    return lines


def summary(rows):
    """Per case: the median over seeds of SAKE, SAKE's unflagged inliers, the keep fit and the best peer."""
    lines = [
        "| case | SAKE (median) | unflagged | not crossed | SAKE keep | best peer | best peer, not crossed | "
        "SAKE / best peer (worst seed) | precision (min) | recall (min) | warnings |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name in dict.fromkeys(r["case"] for r in rows):
        rs = [r for r in rows if r["case"] == name]
        best = [min(r[f"{p}{k}"] for p, k in PEERS) for r in rs]
        best_near = [min(r[f"{p}{k}_near"] for p, k in PEERS) for r in rs]
        ratio = max(r["sake"] / b for r, b in zip(rs, best))
        prec = [r["precision"] for r in rs if np.isfinite(r["precision"])]
        rec = [r["recall"] for r in rs if np.isfinite(r["recall"])]
        lines.append(
            f"| {name} | {_e(np.median([r['sake'] for r in rs]))} | {_e(np.median([r['sake_unflagged'] for r in rs]))} | "
            f"{_e(np.median([r['sake_near'] for r in rs]))} | {_e(np.median([r['keep'] for r in rs]))} | "
            f"{_e(np.median(best))} | {_e(np.median(best_near))} | {ratio:.2f} | "
            f"{_p(min(prec)) if prec else '-'} | {_p(min(rec)) if rec else '-'} | "
            f"{sum(r['sake_warnings'] for r in rs)} |"
        )
    return lines


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--n", type=int, default=2000, help="points on the roll (clutter comes on top)")
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    ap.add_argument("-o", "--output", default="benchmarks/results/outliers.md")
    args = ap.parse_args(argv)
    with warnings.catch_warnings():  # compiled kernels loaded before anything is timed
        warnings.simplefilter("ignore")
        SAKE().fit(gen.swiss_roll(400, seed=0)[0])
    rows = []
    for name in args.cases:
        for seed in args.seeds:
            rows.append(run_case(name, args.n, seed))
            r = rows[-1]
            print(
                f"{name:24s} seed {seed}: SAKE {_e(r['sake'])} (unflagged {_e(r['sake_unflagged'])}, flagged "
                f"{r['flagged']}, precision {_p(r['precision'])}, recall {_p(r['recall'])}, {r['sake_warnings']} "
                f"warnings, {r['sake_s']:.1f} s)  keep {_e(r['keep'])}  "
                + "  ".join(f"{p}{k} {_e(r[f'{p}{k}'])}" for p, k in PEERS),
                file=sys.stderr,
                flush=True,
            )
    lines = [
        "# Outliers and heavy-tailed noise",
        "",
        f"`benchmarks/bench_outliers.py` (`make bench-outliers`): the Swiss roll, n = {args.n} points on it, seeds "
        f"{', '.join(map(str, args.seeds))}; the cases and columns are described in the script. `affine_error` on "
        "the inliers (the roll's own points); 'unflagged': SAKE's on the inliers it did not flag; 'SAKE keep': "
        "`SAKE(outliers='keep')`, nothing looked for; 'not crossed': on the samples moved less than half the gap "
        "between two layers of the roll (pi; the others, counted in brackets, lie nearer another layer than "
        "their own, where any map places them); precision and recall of the flags against the clutter; the "
        "summary's figures are medians over the seeds.",
        "",
        "## Summary",
        "",
        *summary(rows),
        "",
        "## Every fit",
        "",
        *table(rows),
        "",
    ]
    if args.output:
        os.makedirs(os.path.dirname(os.path.abspath(args.output)), exist_ok=True)
        with open(args.output, "w") as fh:
            fh.write("\n".join(lines))
        print(f"wrote {args.output}", file=sys.stderr)
    else:
        print("\n".join(lines))
    return rows


if __name__ == "__main__":
    main()
