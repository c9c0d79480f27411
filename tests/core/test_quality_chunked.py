"""The chunked affine error equals the in-memory one."""

import numpy as np

from sakecli.core.quality import affine_error, affine_error_chunked, rigid_error, rigid_error_chunked


def test_chunked_affine_error_matches_the_in_memory_one():
    rng = np.random.default_rng(0)
    U = rng.uniform(0, 50, (10007, 2)) + 1e3
    Z = U @ np.array([[0.3, 2.0], [-1.1, 0.4]]) + 7.0 + 1e-4 * rng.normal(size=U.shape)
    exact = affine_error(Z, U)
    assert 1e-7 < exact < 1e-3
    np.testing.assert_allclose(affine_error_chunked(lambda a, b: (Z[a:b], U[a:b]), 10007, chunk=1000), exact, rtol=1e-9)


def test_chunked_rigid_error_matches_the_in_memory_one():
    rng = np.random.default_rng(1)
    U = rng.uniform(0, 50, (10007, 2)) + 1e3
    R = np.array([[np.cos(0.3), np.sin(0.3)], [-np.sin(0.3), np.cos(0.3)]])
    Z = (U - 5.0) @ R.T + 1e-3 * rng.normal(size=U.shape)
    exact = rigid_error(Z, U)
    assert 1e-7 < exact < 1e-3
    np.testing.assert_allclose(rigid_error_chunked(lambda a, b: (Z[a:b], U[a:b]), 10007, chunk=1000), exact, rtol=1e-9)
