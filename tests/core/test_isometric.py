"""The isometric finish and the self-check's building blocks against exact oracles."""

import numpy as np

from sakecli.core import assemble, isometric, selfcheck, solve


def test_closed_form_2d_rotations_match_the_svd():
    M = np.random.default_rng(0).standard_normal((500, 2, 2))
    U, _, Vt = np.linalg.svd(M)
    assert np.abs(isometric._best_rotations_2d(M) - U @ Vt).max() < 1e-12


def test_local_variance_form_is_the_star_energy():
    rng = np.random.default_rng(1)
    index = np.column_stack([np.arange(30), rng.integers(0, 30, (30, 4))])
    z = rng.standard_normal(30)
    N = assemble.local_variance_form(index)
    energy = sum((z[j] - z[i[0]]) ** 2 for i in index for j in i[1:])
    assert abs(z @ N @ z - energy) < 1e-9 * energy
    assert np.abs(N @ np.ones(30)).max() < 1e-12


def test_grounded_solve_is_exact_for_zero_sum_right_hand_sides():
    index = np.column_stack([np.arange(40), (np.arange(40) + 1) % 40, (np.arange(40) + 2) % 40])
    N = assemble.local_variance_form(index)
    b = np.random.default_rng(2).standard_normal(40)
    b -= b.mean()
    x = solve.factorize(solve.grounded(N))[0](b)
    assert np.abs(N @ x - b).max() < 1e-10


def test_alignment_recovers_an_isometry_of_a_flat_patch():
    rng = np.random.default_rng(3)
    U = rng.uniform(0, 1, (300, 2))
    from scipy.spatial import cKDTree

    _, index = cKDTree(U).query(U, 9)
    Y = U[index] - U[index[:, :1]]  # exact local coordinates, each in its own frame
    angles = rng.uniform(0, 2 * np.pi, 300)
    rot = np.stack([np.stack([np.cos(angles), -np.sin(angles)], 1), np.stack([np.sin(angles), np.cos(angles)], 1)], 1)
    Y = np.matmul(Y, rot)
    start = U @ np.array([[1.3, 0.2], [0.1, 0.7]])  # an affine distortion of the truth
    Z, info = isometric.align_to_local(start, index, Y, assemble.local_variance_form(index), iterations=200, tol=0.0)
    from sakecli.core.quality import rigid_error

    assert rigid_error(Z, U) < 1e-3
    assert info["energy"] < 1e-6


def test_foreign_fraction_sees_an_overlap():
    rng = np.random.default_rng(4)
    U = rng.uniform(0, 1, (400, 2))
    from scipy.spatial import cKDTree

    _, index = cKDTree(U).query(U, 13)
    assert selfcheck.foreign_fraction(U, index) < 0.02
    folded = U.copy()
    folded[:, 0] = np.abs(folded[:, 0] - 0.5)  # fold the square onto itself
    assert selfcheck.foreign_fraction(folded, index) > 0.3


def test_the_finish_runs_until_a_plain_sweep_stops_moving_and_reaches_the_converged_answer():
    # a 4:1 strip, local unfoldings with small errors in frames of their own, a start bent along the soft
    # mode (a smooth, nearly affine distortion): what the spectral map hands the finish
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(5)
    U = rng.uniform(0, 1, (4000, 2)) * [8, 2]
    _, index = cKDTree(U).query(U, 11)
    Y = U[index] - U[index[:, :1]] + 0.01 * rng.standard_normal((4000, 11, 2))
    Y[:, 0] = 0
    angles = rng.uniform(0, 2 * np.pi, 4000)
    c, s = np.cos(angles), np.sin(angles)
    Y = np.matmul(Y, np.stack([np.stack([c, -s], 1), np.stack([s, c], 1)], 1))
    start = np.column_stack([1.02 * U[:, 0], U[:, 1] + 0.002 * (U[:, 0] - 4) ** 2])
    N = assemble.local_variance_form(index)
    converged, _ = isometric.align_to_local(start, index, Y, N, iterations=400, tol=0.0)

    def off(Z):
        return np.linalg.norm(Z - converged) / np.linalg.norm(converged)

    Z, info = isometric.align_to_local(start, index, Y, N)
    assert info["residual"] < isometric.ALIGN_TOL and info["sweeps"] < isometric.ALIGN_ITERATIONS
    assert off(Z) < 3e-5
    # the former cap of six sweeps stopped far from it (measured 2.0e-3)
    assert off(isometric.align_to_local(start, index, Y, N, iterations=6)[0]) > 1e-3
