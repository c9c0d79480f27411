"""Noise benchmark: SAKE at its defaults on noisy rolls against Isomap, and against the clean roll's time.

Every row is one fit in this process (the estimator, only ``n_components``
given).  Gaussian normal noise of sigma 0.1, 0.28 and 0.5 on the Swiss roll,
and sparse noise (a fraction of the points moved by U(-1, 1) along the
normal); Isomap (k = 15) on the same points where it fits in memory (n up
to 20,000); the clean roll of the same n in the same run for the time ratio.
A row passes when SAKE's affine_error is below Isomap's, rigid_error is at
most 1.5 x affine_error, no SakeWarning fired and the time is at most 3 x the
clean roll's (sparse rows: affine_error at most 5e-3).

    python benchmarks/bench_noise.py [-o benchmarks/results/noise.md] [--n 2000 20000] [--seeds 0 1 2]
                                     [--sigmas 0.1 0.28 0.5] [--sparse 0.1 0.2] [--no-isomap]
                                     [--isomap-max-n 20000]
"""

import argparse
import os
import sys
import time
import warnings

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # the repository: paper.compare

from paper.compare import run_peer  # noqa: E402
from sakecli import SAKE  # noqa: E402
from sakecli.core.quality import affine_error, rigid_error  # noqa: E402
from sakecli.data import generators as gen  # noqa: E402
from sakecli.errors import SakeWarning  # noqa: E402

#: Isomap is run up to this n (its dense geodesic matrix grows as n^2)
ISOMAP_MAX_N = 20000


def fit_sake(X):
    """(Z, seconds, warnings, fitted model) of SAKE at its defaults."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", SakeWarning)
        start = time.perf_counter()
        model = SAKE(n_components=2)
        Z = model.fit_transform(X)
        seconds = time.perf_counter() - start
    return Z, seconds, [str(w.message) for w in caught if issubclass(w.category, SakeWarning)], model


def noisy_row(kind, level, n, seed, clean_seconds, isomap):
    if kind == "gaussian":
        X, U = gen.swiss_roll_gaussian_noise(n, seed=seed, noise=level)
    else:
        X, U = gen.swiss_roll_sparse_noise(n, seed=seed, noise=1.0, noise_fraction=level)
    Z, secs, warned, model = fit_sake(X)
    aff, rig = affine_error(Z, U), rigid_error(Z, U)
    iso = None
    if isomap:
        Zi, _ = run_peer("Isomap", X, 2, 15)
        iso = None if Zi is None else affine_error(Zi, U)
    ratio = secs / clean_seconds
    if kind == "gaussian":
        ok = (iso is None or aff < iso) and rig <= 1.5 * aff and not warned and ratio <= 3.0
    else:
        ok = aff <= 5e-3 and (not warned or bool(model.check_["failures"]))
    return {
        "data": f"{kind} {level:g}",
        "n": n,
        "seed": seed,
        "affine": aff,
        "rigid": rig,
        "isomap": iso,
        "seconds": secs,
        "ratio": ratio,
        "warned": len(warned),
        "k": model.n_neighbors_,
        "K": model.n_geodesic_neighbors_,
        "ok": ok,
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default="benchmarks/results/noise.md")
    ap.add_argument("--n", type=int, nargs="+", default=[2000, 20000, 200000])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--sigmas", type=float, nargs="+", default=[0.1, 0.28, 0.5])
    ap.add_argument("--sparse", type=float, nargs="*", default=[0.1, 0.2])
    ap.add_argument("--sparse-n", type=int, nargs="*", default=[2000, 50000])
    ap.add_argument("--no-isomap", action="store_true")
    ap.add_argument(
        "--isomap-max-n",
        type=int,
        default=ISOMAP_MAX_N,
        help="largest n Isomap is run at (its geodesic matrix is n x n)",
    )
    args = ap.parse_args(argv)
    rows = []
    clean = {}
    fit_sake(gen.swiss_roll(500, seed=0)[0])  # compiled kernels loaded before anything is timed
    fit_sake(gen.swiss_roll_gaussian_noise(500, seed=0)[0])
    cases = [("gaussian", s, n) for n in args.n for s in args.sigmas]
    cases += [("sparse", f, n) for n in args.sparse_n for f in args.sparse]
    for kind, level, n in sorted(cases, key=lambda c: c[2]):
        if n not in clean:  # the clean roll of this n, timed just before its noisy rows
            _, clean[n], _, _ = fit_sake(gen.swiss_roll(n, seed=0)[0])
            print(f"clean roll n={n}: {clean[n]:.2f} s", file=sys.stderr, flush=True)
        for seed in args.seeds:
            row = noisy_row(kind, level, n, seed, clean[n], not args.no_isomap and n <= args.isomap_max_n)
            rows.append(row)
            print(
                " ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()),
                file=sys.stderr,
                flush=True,
            )
    lines = [
        "# Noise benchmark",
        "",
        "SAKE at its defaults (`SAKE(n_components=2)`) on noisy Swiss rolls, one fit per row in one process "
        f"(`benchmarks/bench_noise.py`). Isomap: k = 15 on the same points (n <= {args.isomap_max_n:,}). "
        "Time ratio: against "
        "SAKE on the clean roll of the same n in the same run "
        + ", ".join(f"({n}: {clean[n]:.2f} s)" for n in sorted(clean))
        + ". Passes: affine_error below "
        "Isomap's, rigid_error <= 1.5 x affine_error, no SakeWarning, time ratio <= 3 (sparse rows: "
        "affine_error <= 5e-3, a warning only with a failed self-check).",
        "",
        "| noise | n | seed | k, K | affine_error | rigid_error | rigid / affine | Isomap | seconds | "
        "x clean | warnings | passes |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        iso = "" if r["isomap"] is None else f"{r['isomap']:.2e}"
        lines.append(
            f"| {r['data']} | {r['n']} | {r['seed']} | {r['k']}, {r['K']} | {r['affine']:.2e} | "
            f"{r['rigid']:.2e} | {r['rigid'] / r['affine']:.2f} | {iso} | {r['seconds']:.2f} | "
            f"{r['ratio']:.2f} | {r['warned']} | {'yes' if r['ok'] else 'no'} |"
        )
    os.makedirs(os.path.dirname(os.path.abspath(args.output)), exist_ok=True)
    with open(args.output, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print(f"wrote {args.output}", file=sys.stderr)
    return rows


if __name__ == "__main__":
    main()
