"""Quality benchmark: SAKE against scikit-learn's manifold learners on every synthetic dataset of the paper.

Same data, same run.  Writes a markdown table of affine_error, rigid_error and
seconds (``make bench-quality``; not part of the test suite).

    python benchmarks/bench_quality.py [-o benchmarks/results/quality.md] [--quick]
"""

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # the repository: paper.compare

from paper.compare import PEERS, run_peer, run_sake
from sakecli.core.quality import affine_error, rigid_error
from sakecli.data import generators as gen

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


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-o", "--output", default="benchmarks/results/quality.md")
    parser.add_argument("--quick", action="store_true", help="only the first two datasets")
    args = parser.parse_args(argv)
    rows = []
    not_lowest = []
    datasets = DATASETS[:2] if args.quick else DATASETS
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
            rows.append((title, method, f"{aff:.2e}", f"{rigid_error(Z, U):.2e}", f"{secs:.2f}",
                         "lowest" if aff == best else ""))
            print(f"{title:34s} {method:28s} affine {aff:.2e}  {secs:6.2f} s", file=sys.stderr, flush=True)
    lines = ["# Quality benchmark", "", "SAKE at its defaults (only `dim` given) against scikit-learn, same data, "
             "same run. affine_error / rigid_error against the ground truth.", "",
             "| dataset | method | affine_error | rigid_error | seconds | |", "|---|---|---|---|---|---|"]
    lines += [f"| {' | '.join(r)} |" for r in rows]
    if not_lowest:
        lines += ["", "SAKE does not have the lowest affine_error on: " + ", ".join(not_lowest) + "."]
        lines += [f"- {t}: {NOTES.get(t, 'no explanation recorded')}." for t in not_lowest]
    os.makedirs(os.path.dirname(os.path.abspath(args.output)), exist_ok=True)
    with open(args.output, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print(f"wrote {args.output}", file=sys.stderr)
    return rows


if __name__ == "__main__":
    main()
