"""Synthetic datasets with ground-truth intrinsic coordinates.

Each generator returns ``(X, U)``: points (n, D) and arc-length-correct
intrinsic coordinates (n, d), reproducibly from ``seed``.
"""

import numpy as np

__all__ = ["swiss_roll", "flat_patch"]


def _spiral_arclength(t):
    """Arc length of the spiral r = t from 0 to t: (t sqrt(1+t^2) + asinh t) / 2."""
    return 0.5 * (t * np.sqrt(1.0 + t * t) + np.arcsinh(t))


def _invert_arclength(s, t_lo, t_hi):
    """t with _spiral_arclength(t) = s (Newton from a tabulated guess)."""
    grid = np.linspace(t_lo, t_hi, 4097)
    t = np.interp(s, _spiral_arclength(grid), grid)
    for _ in range(4):
        t -= (_spiral_arclength(t) - s) / np.sqrt(1.0 + t * t)
    return t


def swiss_roll(n=2000, seed=0, t_range=(1.5 * np.pi, 4.5 * np.pi), height=21.0, noise=0.0,
               noise_kind="gaussian", noise_fraction=0.1):
    """Swiss roll x = t cos t, z = t sin t, y in [0, height], uniform in area.

    Parameters
    ----------
    n : int
    seed : int
    t_range : (float, float)
        Angle range of the spiral.
    height : float
    noise : float
        Normal noise: the standard deviation ('gaussian') or the half-width of a
        uniform displacement ('sparse', applied to ``noise_fraction`` of points).
    noise_kind : {'gaussian', 'sparse'}
    noise_fraction : float

    Returns
    -------
    X : (n, 3)
    U : (n, 2) (arc length, height)
    """
    rng = np.random.default_rng(seed)
    s_lo, s_hi = _spiral_arclength(np.asarray(t_range, float))
    s = rng.uniform(s_lo, s_hi, n)
    h = rng.uniform(0.0, height, n)
    t = _invert_arclength(s, *t_range)
    X = np.column_stack([t * np.cos(t), h, t * np.sin(t)])
    if noise > 0:
        # unit normal of the spiral in the x-z plane: (sin t + t cos t, -(t sin t - cos t))... rotated tangent
        tangent = np.column_stack([np.cos(t) - t * np.sin(t), np.zeros(n), np.sin(t) + t * np.cos(t)])
        tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
        normal = np.column_stack([tangent[:, 2], np.zeros(n), -tangent[:, 0]])
        if noise_kind == "gaussian":
            amount = rng.normal(0.0, noise, n)
        elif noise_kind == "sparse":
            amount = np.zeros(n)
            hit = rng.choice(n, int(round(noise_fraction * n)), replace=False)
            amount[hit] = rng.uniform(-noise, noise, hit.size)
        else:
            raise ValueError(f"noise_kind must be 'gaussian' or 'sparse', not {noise_kind!r}")
        X = X + amount[:, None] * normal
    return X, np.column_stack([s - s_lo, h])


def random_rotation(D, seed=0):
    """A (D, D) orthogonal matrix drawn uniformly (QR of a Gaussian matrix)."""
    Qm, R = np.linalg.qr(np.random.default_rng(seed).standard_normal((D, D)))
    return Qm * np.sign(np.diag(R))


def flat_patch(n=2000, seed=0, size=(1.0, 1.0), ambient=3):
    """Irregular (uniform random) samples of a flat rectangle, rotated into R^ambient.

    Returns
    -------
    X : (n, ambient)
    U : (n, 2)
    """
    rng = np.random.default_rng(seed)
    U = rng.uniform(0.0, 1.0, (n, 2)) * np.asarray(size, float)
    frame = random_rotation(ambient, seed + 1)[:, :2]
    return U @ frame.T, U
