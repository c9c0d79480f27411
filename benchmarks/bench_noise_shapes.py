"""Noisy data the noise benchmark does not tune on: SAKE at its defaults against Isomap, same points.

Rows (each one fit per method in this process, seeds given on the command line):

- scikit-learn's ``make_swiss_roll(noise=0.3)`` and ``make_s_curve(noise=0.1)``: isotropic noise, along
  the surface as well as across it, from another generator than ours (truth: arc length and height);
- our Swiss roll with heavy-tailed noise along the normal (Student t, 3 degrees of freedom, scale 0.15);
- a noisy 3-manifold: a rolled 3-box in R^5 with isotropic noise 0.03;
- a noisy cylinder patch of radius 3 (normal noise 0.2): one curvature everywhere.

affine_error and rigid_error against the clean intrinsic coordinates; Isomap with k = 15.

    python benchmarks/bench_noise_shapes.py [-o benchmarks/results/noise_shapes.md] [--n 3000] [--seeds 0 1 2]
"""

import argparse
import os
import sys
import time
import warnings

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # the repository: paper.compare

from paper.compare import run_peer  # noqa: E402
from sakecli import SAKE  # noqa: E402
from sakecli.core.quality import affine_error, rigid_error  # noqa: E402
from sakecli.data import generators as gen  # noqa: E402
from sakecli.errors import SakeWarning  # noqa: E402


def _clean_height(n, seed, scale):
    """The clean height scikit-learn's generators draw second (``scale`` x uniform), from the same seed."""
    generator = np.random.RandomState(seed)
    generator.uniform(size=n)
    return scale * generator.uniform(size=n)


def sklearn_roll(n, seed):
    """scikit-learn's Swiss roll with isotropic noise 0.3; truth (arc length of the spiral r = t, height)."""
    from sklearn.datasets import make_swiss_roll

    X, t = make_swiss_roll(n, noise=0.3, random_state=seed)
    return X, np.column_stack([gen._spiral_arclength(t), _clean_height(n, seed, 21.0)])


def sklearn_s_curve(n, seed):
    """scikit-learn's S-curve with isotropic noise 0.1; truth (arc length t of the unit-speed S, height)."""
    from sklearn.datasets import make_s_curve

    X, t = make_s_curve(n, noise=0.1, random_state=seed)
    return X, np.column_stack([t, _clean_height(n, seed, 2.0)])


def heavy_tailed_roll(n, seed):
    """Our Swiss roll, normal noise 0.15 t_3 (Student t, 3 degrees of freedom)."""
    clean, U = gen.swiss_roll(n, seed=seed)
    s_lo = gen._spiral_arclength(gen.ROLL_T_RANGE[0])
    _, normal, _ = gen._roll_points(U[:, 0] + s_lo, U[:, 1], gen.ROLL_T_RANGE)
    amount = 0.15 * np.random.default_rng(seed + 100).standard_t(3, n)
    return clean + amount[:, None] * normal, U


def noisy_rolled_box(n, seed):
    """A rolled 3-box in R^5 (``gen.rolled_box``) with isotropic noise 0.03."""
    X, U = gen.rolled_box(n, seed=seed)
    return X + 0.03 * np.random.default_rng(seed + 100).normal(size=X.shape), U


def noisy_cylinder(n, seed):
    """A cylinder patch of radius 3, angle 0-4 rad, height 0-10, normal noise 0.2."""
    rng = np.random.default_rng(seed)
    theta, h = rng.uniform(0, 4.0, n), rng.uniform(0, 10.0, n)
    r = 3.0 + 0.2 * rng.normal(size=n)
    return np.column_stack([r * np.cos(theta), h, r * np.sin(theta)]), np.column_stack([3.0 * theta, h])


SHAPES = {
    "scikit-learn roll, isotropic 0.3": sklearn_roll,
    "scikit-learn S-curve, isotropic 0.1": sklearn_s_curve,
    "roll, Student t3 normal noise 0.15": heavy_tailed_roll,
    "rolled 3-box in R^5, isotropic 0.03": noisy_rolled_box,
    "cylinder R = 3, normal 0.2": noisy_cylinder,
}


def fit_sake(X, d):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", SakeWarning)
        start = time.perf_counter()
        model = SAKE(n_components=d)
        Z = model.fit_transform(X)
        seconds = time.perf_counter() - start
    return Z, seconds, sum(issubclass(w.category, SakeWarning) for w in caught), model


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default="benchmarks/results/noise_shapes.md")
    ap.add_argument("--n", type=int, default=3000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    args = ap.parse_args(argv)
    lines = [
        "# Noisy shapes the noise benchmark does not tune on",
        "",
        f"SAKE at its defaults against Isomap (k = 15) on the same points, n = {args.n} "
        "(`benchmarks/bench_noise_shapes.py`; the shapes are described there).",
        "",
        "| data | seed | dim | SAKE affine_error | rigid / affine | Isomap affine_error | SAKE s | warnings |"
        " self-check failures |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, make in SHAPES.items():
        for seed in args.seeds:
            X, U = make(args.n, seed)
            d = U.shape[1]
            Z, secs, warned, model = fit_sake(X, d)
            aff, rig = affine_error(Z, U), rigid_error(Z, U)
            Zi, _ = run_peer("Isomap", X, d, 15)
            iso = float("nan") if Zi is None else affine_error(Zi, U)
            row = (
                f"| {name} | {seed} | {d} | {aff:.2e} | {rig / aff:.2f} | {iso:.2e} | {secs:.2f} | {warned} | "
                f"{len(model.check_['failures'])} |"
            )
            print(row, file=sys.stderr, flush=True)
            lines.append(row)
    os.makedirs(os.path.dirname(os.path.abspath(args.output)), exist_ok=True)
    with open(args.output, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print(f"wrote {args.output}", file=sys.stderr)


if __name__ == "__main__":
    main()
