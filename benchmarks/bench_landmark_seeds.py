"""Landmark accuracy across samples: affine_error of `SAKE()` (landmarks: auto) on 1,000,000-point Swiss rolls.

Two samplers, seeds 0-4 each: the package's generator (uniform in (arc length, height)) and an
independent one written here (t drawn by rejection with the area weight sqrt(1 + t^2), t in
[1.5 pi, 4.5 pi], h uniform in [0, 21]; truth = (arc length, h)).  Prints one Markdown row per run.

    python benchmarks/bench_landmark_seeds.py [N] [SEEDS]
"""

import sys
import time
import warnings

import numpy as np


def rejection_roll(n, seed):
    """n points of the roll x = t cos t, z = t sin t, y = h, uniform in area, by rejection in t."""
    rng = np.random.default_rng(10_000 + seed)
    lo, hi = 1.5 * np.pi, 4.5 * np.pi
    t = np.empty(0)
    while t.size < n:
        cand = rng.uniform(lo, hi, 2 * n)
        keep = rng.uniform(0, np.sqrt(1 + hi * hi), cand.size) < np.sqrt(1 + cand * cand)
        t = np.concatenate([t, cand[keep]])
    t = t[:n]
    h = rng.uniform(0, 21, n)

    def arclength(u):  # of the spiral r = t from 0 to u
        return 0.5 * (u * np.sqrt(1 + u * u) + np.arcsinh(u))

    X = np.column_stack([t * np.cos(t), h, t * np.sin(t)])
    return X, np.column_stack([arclength(t) - arclength(lo), h])


def main(n=1_000_000, seeds=5):
    from sakecli import SAKE
    from sakecli.core.quality import affine_error
    from sakecli.data.generators import swiss_roll

    print("| sampler | seed | n | affine_error | seconds | landmarks |")
    print("|---|---|---|---|---|---|")
    for name, sample in (("generator", lambda s: swiss_roll(n, seed=s)), ("rejection", lambda s: rejection_roll(n, s))):
        for seed in range(seeds):
            X, U = sample(seed)
            start = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                model = SAKE().fit(X)
            seconds = time.perf_counter() - start
            rows = model.landmark_rows_
            print(
                f"| {name} | {seed} | {n:,} | {affine_error(model.embedding_, U):.2e} | {seconds:.1f} | "
                f"{0 if rows is None else rows.size:,} |",
                flush=True,
            )


if __name__ == "__main__":
    main(*(int(a) for a in sys.argv[1:]))
