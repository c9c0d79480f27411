"""The random-manifold generator of benchmarks/bench_random.py: its ground truth is exact."""

import os
import sys

import numpy as np
import pytest
from scipy.spatial import cKDTree

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks"))

from random_manifolds import FAMILIES, draw_case


@pytest.mark.parametrize("seed", range(len(FAMILIES)))
def test_intrinsic_coordinates_are_isometric(seed):
    """Near pairs: |x_i - x_j| = |u_i - u_j| up to the chord's O(r^2 / reach^2) shortening, never longer."""
    case = draw_case(seed, n=1500, clean=True)
    assert case.info["family"] == FAMILIES[seed] and case.inlier.all()
    dist_u, pairs = cKDTree(case.U).query(case.U, k=7)
    dist_u, pairs = dist_u[:, 1:], pairs[:, 1:]
    dist_x = np.linalg.norm(case.X[:, None, :] - case.X[pairs], axis=2)
    relative = (dist_u - dist_x) / dist_u
    bound = (dist_u / case.info["reach"]) ** 2 / 6.0  # a chord of an arc of length r and radius R: r^3 / 24 R^2
    assert relative.min() > -1e-6  # the embedded distance never exceeds the intrinsic one
    assert np.all(relative <= bound + 1e-6)
    assert np.median(relative) < 5e-3  # and the shortening is small: the truth is not a scaled copy


def test_cases_replay_and_mark_their_clutter():
    """A seed gives the same case twice; clutter rows are exactly the NaN rows of U."""
    torus = FAMILIES.index("torus")  # the quickest family to draw
    seeds = [s for s in range(torus, 200, len(FAMILIES)) if draw_case(s, n=400).info["n_clutter"] > 0][:2]
    assert seeds, "no case with clutter in 40 seeds"
    for seed in seeds:
        a, b = draw_case(seed, n=400), draw_case(seed, n=400)
        np.testing.assert_array_equal(a.X, b.X)
        assert a.info == b.info
        assert np.array_equal(np.isnan(a.U).any(axis=1), ~a.inlier)
        assert (~a.inlier).sum() == a.info["n_clutter"]
        assert a.X.shape == (400, a.info["D"]) and np.isfinite(a.X).all()
