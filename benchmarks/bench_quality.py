"""Quality benchmark: SAKE against scikit-learn's manifold learners on every synthetic dataset of the paper.

Same data, same run.  Writes a markdown table of affine_error, rigid_error and
seconds (``make bench-quality``; not part of the test suite), then the
precomputed section: ``SAKE(metric='precomputed')`` against
``Isomap(metric='precomputed')`` on the same kNN distance graph of g
neighbours (Isomap's n_neighbors = g - 1: it asks for one more than it uses).

    python benchmarks/bench_quality.py [-o benchmarks/results/quality.md] [--quick] [--precomputed-only]
"""

import argparse
import os
import sys
import time
import warnings

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # the repository: paper.compare

from paper.compare import PEERS, run_peer, run_sake
from sakecli.core.quality import affine_error, rigid_error
from sakecli.data import generators as gen
from sakecli.data import shapes
from sakecli.errors import SakeWarning

#: why SAKE may not have the lowest affine_error on a dataset (printed under the table when it does not)
NOTES = {
    "Fig. 6 two bumps": "the two-bump surface is not developable, so no isometric flattening exists; its ground "
    "truth is the grid parameter (x, y), which methods that ignore the curvature (MLLE, "
    "HLLE/LTSA: close to a projection on the support plane, as the paper observes) match "
    "more closely than the most isometric embedding does",
}

#: figure, generator, parameters, d, the peers' k (the paper's where the figure gives one)
DATASETS = [
    ("Fig. 2 flat patch", "flat_patch", {"n": 2000}, 2, 12),
    ("Fig. 3 S-shape with hole", "s_shape_hole", {"n": 2000}, 2, 12),
    ("Fig. 5 irregular Swiss roll", "swiss_roll_irregular", {}, 2, 12),
    ("Fig. 6 two bumps", "two_bumps", {}, 2, 24),
    ("Fig. 7 sparse-noise roll", "swiss_roll_sparse_noise", {"n": 2000}, 2, 15),
    ("Fig. 8 Gaussian-noise roll", "swiss_roll_gaussian_noise", {"n": 2000}, 2, 15),
    ("Fig. 10 variable-density noisy S", "s_shape_variable_density", {"n": 2000}, 2, 12),
    # beyond the paper: a long, thin manifold and 3-manifolds (a short axis must not be lost)
    ("Swiss roll of height 5", "swiss_roll", {"n": 2000, "height": 5.0}, 2, 12),
    ("Bent 3-D box in R^5", "bent_box", {"n": 3000}, 3, 15),
] + [(f"Rolled 3-D box in R^5, seed {s}", "rolled_box", {"n": 2000, "seed": s}, 3, 15) for s in range(5)]


#: the precomputed section: shapes (name -> points, truth of n points and a seed), graph valences, seeds
PRECOMPUTED_N = 1500
PRECOMPUTED_VALENCES = (10, 13, 20, 30)
PRECOMPUTED_SEEDS = (0, 1, 2)


def _s_curve(n, seed, noise=0.0):
    from sklearn.datasets import make_s_curve

    X, t = make_s_curve(n, random_state=seed, noise=noise)
    return X, np.c_[t, X[:, 1]]


def _helix_band(n, seed, turns=2.0, radius=2.0, rise=0.6, width=2.0):
    """A band wound on a cylinder (developable: (angle, v) is an affine image of its unrolled coordinates)."""
    rng = np.random.default_rng(seed)
    u = rng.uniform(0.0, 2 * np.pi * turns, n)
    v = rng.uniform(0.0, width, n)
    return np.c_[radius * np.cos(u), radius * np.sin(u), rise * u + v], np.c_[u, v]


PRECOMPUTED_SHAPES = {
    "S-curve": _s_curve,
    "Swiss roll": lambda n, seed: gen.swiss_roll(n, seed=seed),
    "thin cone strip": lambda n, seed: shapes.cone_strip(n, seed=seed),
}
#: shapes the precomputed policy was not tuned on (reported, not tuned)
PRECOMPUTED_UNTUNED = {
    "flat patch": lambda n, seed: gen.flat_patch(n, seed=seed),
    "helix band": _helix_band,
    "S-curve, noise 0.05": lambda n, seed: _s_curve(n, seed, noise=0.05),
}


def precomputed_rows(shapes, valences=PRECOMPUTED_VALENCES, seeds=PRECOMPUTED_SEEDS, n=PRECOMPUTED_N):
    """(shape, g, seed, SAKE affine_error, Isomap affine_error, SAKE s, Isomap s, SAKE's warnings) rows."""
    from sklearn.manifold import Isomap
    from sklearn.neighbors import kneighbors_graph

    from sakecli import SAKE

    with warnings.catch_warnings():  # compile the kernels first, so the first row times only its own fit
        warnings.simplefilter("ignore")
        SAKE(metric="precomputed").fit(kneighbors_graph(_s_curve(300, 0)[0], 10, mode="distance"))
    rows = []
    for title, make in shapes.items():
        for g in valences:
            for seed in seeds:
                X, U = make(n, seed)
                A = kneighbors_graph(X, g, mode="distance")
                clock = time.perf_counter()
                with warnings.catch_warnings(record=True) as caught:
                    warnings.simplefilter("always")
                    Z = SAKE(metric="precomputed").fit_transform(A)
                sake_s = time.perf_counter() - clock
                clock = time.perf_counter()
                try:
                    iso = affine_error(Isomap(n_neighbors=g - 1, metric="precomputed").fit_transform(A), U)
                except RuntimeError:  # a disconnected graph
                    iso = float("nan")
                iso_s = time.perf_counter() - clock
                said = sorted(
                    {
                        "too sparse"
                        if "too sparse" in str(w.message)
                        else "folds"
                        if "folds the precomputed graph" in str(w.message)
                        else "self-check"
                        if "self-check" in str(w.message)
                        else "other"
                        for w in caught
                        if issubclass(w.category, SakeWarning)
                    }
                )
                rows.append((title, g, seed, affine_error(Z, U), iso, sake_s, iso_s, ", ".join(said)))
                print(
                    f"precomputed {title:20s} g={g:2d} seed {seed}: SAKE {rows[-1][3]:.2e}  Isomap {iso:.2e}  "
                    f"{sake_s:.2f} s / {iso_s:.2f} s  {rows[-1][7]}",
                    file=sys.stderr,
                    flush=True,
                )
    return rows


def precomputed_lines(rows, untuned):
    """Markdown of :func:`precomputed_rows`."""
    lines = [
        "## Precomputed distance graph",
        "",
        f"`SAKE(metric='precomputed')` at its defaults against `Isomap(n_neighbors=g-1, metric='precomputed')` "
        f"on the same `kneighbors_graph(X, g, mode='distance')`, n = {PRECOMPUTED_N}. Warnings: the "
        "SakeWarnings SAKE raised (self-check, folds the graph, too sparse to tell).",
        "",
        "| shape | g | seed | SAKE affine_error | Isomap affine_error | SAKE / Isomap | SAKE s | Isomap s | warnings |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for title, g, seed, sake, iso, sake_s, iso_s, said in rows:
        shown = title + (" (not tuned on)" if title in untuned else "")
        lines.append(
            f"| {shown} | {g} | {seed} | {sake:.2e} | {iso:.2e} | {sake / iso:.2f} | {sake_s:.2f} | "
            f"{iso_s:.2f} | {said} |"
        )
    ratios = [r[3] / r[4] for r in rows if np.isfinite(r[4])]
    times = sum(r[5] for r in rows) / max(sum(r[6] for r in rows), 1e-300)
    lines += [
        "",
        f"SAKE / Isomap affine_error: at most {max(ratios):.2f}, median {np.median(ratios):.2f}; "
        f"total time SAKE / Isomap {times:.2f}.",
    ]
    return lines


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-o", "--output", default="benchmarks/results/quality.md")
    parser.add_argument("--quick", action="store_true", help="only the first two datasets")
    parser.add_argument("--precomputed-only", action="store_true", help="only the precomputed section")
    args = parser.parse_args(argv)
    rows = []
    not_lowest = []
    datasets = [] if args.precomputed_only else DATASETS[:2] if args.quick else DATASETS
    for title, name, params, d, k in datasets:
        X, U = getattr(gen, name)(**params)
        results = []
        Z, secs = run_sake(X, d)
        results.append(("SAKE (defaults)", Z, secs))
        for peer in PEERS:
            Z, secs = run_peer(peer, X, d, k)
            results.append((f"{peer} (k={k})", Z, secs))
        best = min(affine_error(Z, U) for _, Z, _ in results if Z is not None)
        if results[0][1] is None or affine_error(results[0][1], U) > best:
            not_lowest.append(title)
        for method, Z, secs in results:
            if Z is None:
                rows.append((title, method, "failed", "failed", f"{secs:.2f}", ""))
                continue
            aff = affine_error(Z, U)
            rows.append(
                (
                    title,
                    method,
                    f"{aff:.2e}",
                    f"{rigid_error(Z, U):.2e}",
                    f"{secs:.2f}",
                    "lowest" if aff == best else "",
                )
            )
            print(f"{title:34s} {method:28s} affine {aff:.2e}  {secs:6.2f} s", file=sys.stderr, flush=True)
    lines = ["# Quality benchmark", ""]
    if datasets:
        lines += [
            "SAKE at its defaults (only `dim` given) against scikit-learn, same data, "
            "same run. affine_error / rigid_error against the ground truth.",
            "",
            "| dataset | method | affine_error | rigid_error | seconds | |",
            "|---|---|---|---|---|---|",
        ]
        lines += [f"| {' | '.join(r)} |" for r in rows]
    if not_lowest:
        lines += ["", "SAKE does not have the lowest affine_error on: " + ", ".join(not_lowest) + "."]
        lines += [f"- {t}: {NOTES.get(t, 'no explanation recorded')}." for t in not_lowest]
    shapes = dict(PRECOMPUTED_SHAPES) if args.quick else dict(PRECOMPUTED_SHAPES, **PRECOMPUTED_UNTUNED)
    valences = PRECOMPUTED_VALENCES[:1] if args.quick else PRECOMPUTED_VALENCES
    lines += [""] + precomputed_lines(precomputed_rows(shapes, valences), PRECOMPUTED_UNTUNED)
    os.makedirs(os.path.dirname(os.path.abspath(args.output)), exist_ok=True)
    with open(args.output, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print(f"wrote {args.output}", file=sys.stderr)
    return rows


if __name__ == "__main__":
    main()
