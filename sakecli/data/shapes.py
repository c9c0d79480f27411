"""Shapes beyond the paper's datasets, for the benchmarks and tests that measure where nobody tuned.

Not config generators (``data.generator`` names only :mod:`sakecli.data.generators`' public ones); each
returns ``(X, U)`` as those do, reproducibly from ``seed``, U exact intrinsic coordinates up to an affine map.
"""

import numpy as np


def wavy_sheet(n=2000, seed=0, length=10.0, width=3.0, amplitude=3.5, frequency=5.0, noise=0.0):
    """A developable wavy sheet in R^3: a planar curve of curvature ``amplitude * sin(frequency * s)`` x a segment.

    The curve is parameterised by arc length s in [0, ``length``], so (s, t) are exact intrinsic
    coordinates; points are uniform in the (s, t) rectangle, with optional isotropic normal noise.

    Returns
    -------
    X : (n, 3)
    U : (n, 2)
    """
    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, length, 8001)
    angle = np.concatenate([[0.0], np.cumsum(np.diff(-amplitude / frequency * np.cos(frequency * s)))])
    step = np.diff(s)
    x = np.concatenate([[0.0], np.cumsum(step * (np.cos(angle[1:]) + np.cos(angle[:-1])) / 2)])
    z = np.concatenate([[0.0], np.cumsum(step * (np.sin(angle[1:]) + np.sin(angle[:-1])) / 2)])
    u, t = rng.uniform(0.0, length, n), rng.uniform(0.0, width, n)
    X = np.column_stack([np.interp(u, s, x), t, np.interp(u, s, z)])
    if noise:
        X = X + noise * rng.standard_normal(X.shape)
    return X, np.column_stack([u, t])


def cone_strip(n=1500, seed=0, half_angle=0.4, radii=(4.0, 4.3), turn=0.6):
    """A thin strip of a cone (developable; aspect about 20 at the defaults), uniform in area.

    The strip is the annular sector radii[0] <= r <= radii[1] of the cone's unrolled plane, wound ``turn``
    of the way around the cone of that half angle (in radians); U is the unrolled plane's coordinates.

    Returns
    -------
    X : (n, 3)
    U : (n, 2)
    """
    rng = np.random.default_rng(seed)
    r = np.sqrt(rng.uniform(radii[0] ** 2, radii[1] ** 2, n))
    p = rng.uniform(0.0, turn * 2 * np.pi * np.sin(half_angle), n)
    theta = p / np.sin(half_angle)
    ring = r * np.sin(half_angle)
    return np.c_[ring * np.cos(theta), ring * np.sin(theta), r * np.cos(half_angle)], np.c_[
        r * np.cos(p), r * np.sin(p)
    ]


def texture_crops(n=2000, seed=0, size=16, shift=8.0, noise=0.0, waves=12):
    """Crops of a smooth random texture (a sum of plane waves) at random 2-D sub-pixel shifts: an image manifold.

    Each image is the ``size`` x ``size`` window of the texture at a shift uniform in [0, ``shift``]^2, sampled
    exactly (the texture is analytic, no interpolation), plus optional pixel noise of that standard deviation.
    The texture is a sum of plane waves, so the collection is flat: the shifts are its intrinsic coordinates up
    to an affine map.

    Returns
    -------
    X : (n, size * size)
    U : (n, 2) the shifts
    """
    rng = np.random.default_rng(seed)
    freq = rng.normal(0.0, 0.35, (waves, 2))
    phase = rng.uniform(0.0, 2 * np.pi, waves)
    amp = rng.uniform(0.5, 1.0, waves)
    U = rng.uniform(0.0, shift, (n, 2))
    rows, cols = np.mgrid[0:size, 0:size].reshape(2, -1).astype(float)
    X = np.zeros((n, size * size))
    for f, p, a in zip(freq, phase, amp):
        X += a * np.cos((rows[None] + U[:, :1]) * f[0] + (cols[None] + U[:, 1:]) * f[1] + p)
    X /= np.sqrt(waves)
    if noise:
        X = X + noise * rng.standard_normal(X.shape)
    return X, U
