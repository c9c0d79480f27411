"""Random manifolds with exact ground truth, each drawn from one integer seed (``bench_random.py``'s cases).

Families (the seed picks one: ``FAMILIES[seed % len(FAMILIES)]``, so a seed alone replays a case):

- ``sheet_bent`` / ``sheet_rolled``: a developable sheet, a smooth planar curve times a segment.  The
  curve is a fine polyline (``CURVE_STEPS`` steps) parameterised by its arc length, so (s, t) -> (curve(s),
  t) is an isometry of the sheet onto its image; bent: the tangent angle is a random sum of sines of the
  arc length; rolled: an Archimedean spiral of 1 - 2.5 turns (0.5 - 1.25 in a 3-box).  Aspect (long side / short side) log-uniform
  in [1, 30], the curve being either side.
- ``torus``: a patch of the flat torus in R^4, (u, v) -> (R1 cos(u/R1), R1 sin(u/R1), R2 cos(v/R2),
  R2 sin(v/R2)): isometric, angular extents 0.3 pi - 1.5 pi.
- ``box_bent`` / ``box_rolled``: a 3-box of random proportions (longest / shortest up to 8) in R^5,
  (u1, u2, u3) -> (curve(u1), arc(u2), u3) with a bent or rolled curve as above and a circular arc of
  total angle 0 - pi (``sakecli.data.generators.bent_box`` / ``rolled_box`` are fixed members).

Every case is rotated by a random rotation into R^D (D >= the family's own dimension, sometimes larger),
sampled with a random density (uniform, a linear gradient of ratio 2 - 8, or 3 - 6 Gaussian bumps) by
rejection in the intrinsic box, and given a random noise (none; Gaussian along the normal space;
anisotropic Gaussian in the ambient space, tangential part included; Student t with 2 - 3 degrees of
freedom along the normal space; Gaussian along the normal space whose scale varies 20x across the
manifold) of a random scale (0.05 - 0.5 neighbour spacings, at most a sixth of the reach) and random
clutter (none or 1 %, 3 %, 10 % extra points uniform in the bounding box, shuffled in).  The truth U is
the clean point's intrinsic coordinates (NaN on clutter rows); the shapes are redrawn until their reach
(the smaller of the smallest radius of curvature and half the narrowest gap between parts that are far
apart along the manifold) is at least four neighbour spacings (two for 3-boxes), so that the truth is
recoverable.

    from random_manifolds import draw_case
    case = draw_case(12345)   # case.X (n, D), case.U (n, d), case.inlier (n,), case.info (dict)
"""

from dataclasses import dataclass, field

import numpy as np

FAMILIES = ("sheet_bent", "sheet_rolled", "torus", "box_bent", "box_rolled")
NOISE_KINDS = ("none", "gaussian", "anisotropic", "student_t", "varying")
CLUTTER_FRACTIONS = (0.0, 0.0, 0.0, 0.01, 0.03, 0.1)
#: polyline steps of a random curve (its deviation from a smooth curve is below 1e-7 of its length)
CURVE_STEPS = 8192
#: the reach must be at least this many neighbour spacings (by intrinsic dimension: a 3-box of 2000 points
#: has few points across its short side, so its neighbour spacing is a larger part of it)
MIN_REACH_SPACINGS = {2: 4.0, 3: 2.0}


@dataclass
class Case:
    """One random manifold: points, truth and what was drawn.

    Attributes
    ----------
    seed : int
    X : (n, D) points, clutter included
    U : (n, d) intrinsic coordinates of the clean points (NaN rows on clutter)
    inlier : (n,) bool, False on clutter
    info : dict, what was drawn (family, n, D, d, shape, density, noise, noise_scale, clutter)
    """

    seed: int
    X: np.ndarray
    U: np.ndarray
    inlier: np.ndarray
    info: dict = field(default_factory=dict)


# --------------------------------------------------------------------------- curves
class Curve:
    """A planar polyline parameterised by arc length: ``curve(s)`` for s in [0, length] -> (m, 2).

    Parameters
    ----------
    points : (m, 2) vertices (scaled so that the polyline's length is ``length``)
    length : float
    """

    def __init__(self, points, length):
        steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
        scale = length / steps.sum()
        self.points = points * scale
        self.s = np.concatenate([[0.0], np.cumsum(steps * scale)])
        self.length = float(length)

    def __call__(self, s):
        return np.column_stack([np.interp(s, self.s, self.points[:, 0]), np.interp(s, self.s, self.points[:, 1])])

    def reach(self, at_least=0.0, samples=1500):
        """min(smallest radius of curvature, half the narrowest gap between far-apart parts) (float).

        Where the radius of curvature alone is below ``at_least``, it is returned without the gap.
        """
        tangent = np.diff(self.points, axis=0)
        angle = np.unwrap(np.arctan2(tangent[:, 1], tangent[:, 0]))
        ds = np.diff(self.s)
        curvature = np.abs(np.diff(angle)) / (0.5 * (ds[1:] + ds[:-1]))
        radius = 1.0 / max(curvature.max(), 1e-300)
        if radius < at_least:
            return float(radius)
        s = np.linspace(0.0, self.length, samples)
        P = self(s)
        chord = np.linalg.norm(P[:, None] - P[None], axis=2)
        arc = np.abs(s[:, None] - s[None])
        far = arc > 1.5 * chord + 1e-12  # folded back: the chord is much shorter than the arc
        gap = chord[far].min() / 2.0 if far.any() else np.inf
        return float(min(radius, gap))


def bent_curve(rng, length):
    """A curve whose tangent angle is a sum of 1 - 3 random sines of the arc length (total turn up to ~2 pi)."""
    s = (np.arange(CURVE_STEPS) + 0.5) / CURVE_STEPS
    angle = np.zeros_like(s)
    for k in range(1, rng.integers(1, 4) + 1):
        angle += rng.uniform(-1.0, 1.0) * rng.uniform(0.3, 2.5) / k * np.sin(np.pi * k * s + rng.uniform(0, 2 * np.pi))
    steps = np.column_stack([np.cos(angle), np.sin(angle)])
    return Curve(np.vstack([[0.0, 0.0], np.cumsum(steps, axis=0)]), length)


def rolled_curve(rng, length, turns=(1.0, 2.5)):
    """An Archimedean spiral r = theta of ``turns`` (a range) turns starting at theta0 in [pi, 2.5 pi]."""
    theta0 = rng.uniform(np.pi, 2.5 * np.pi)
    theta = np.linspace(theta0, theta0 + 2 * np.pi * rng.uniform(*turns), CURVE_STEPS + 1)
    return Curve(np.column_stack([theta * np.cos(theta), theta * np.sin(theta)]), length)


def arc_curve(rng, length):
    """A circular arc of total angle 0 - pi (a segment at angle 0)."""
    turn = rng.uniform(0.0, np.pi)
    angle = turn * (np.arange(CURVE_STEPS) + 0.5) / CURVE_STEPS
    steps = np.column_stack([np.cos(angle), np.sin(angle)])
    return Curve(np.vstack([[0.0, 0.0], np.cumsum(steps, axis=0)]), length)


# ---------------------------------------------------- shapes: (size, map, reach(at_least) as in Curve.reach, text)
def _spacing(size, n):
    """Typical neighbour spacing of n points in the box ``size``: (volume / n)^(1/d)."""
    return float(np.prod(size) / n) ** (1.0 / len(size))


def _sheet(rng, n, rolled):
    aspect = float(np.exp(rng.uniform(0.0, np.log(30.0))))
    curve_long = rng.uniform() < 0.5
    size = np.array([aspect, 1.0] if curve_long else [1.0, aspect])
    curve = (rolled_curve if rolled else bent_curve)(rng, size[0])

    def embed(U):
        return np.column_stack([curve(U[:, 0]), U[:, 1]])

    text = f"{'rolled' if rolled else 'bent'} sheet {size[0]:.3g} x {size[1]:.3g}"
    return size, embed, curve.reach, text


def _torus(rng, n):
    R = np.exp(rng.uniform(np.log(0.5), np.log(2.0), 2))
    extent = rng.uniform(0.3 * np.pi, 1.5 * np.pi, 2)
    size = R * extent

    def embed(U):
        a, b = U[:, 0] / R[0], U[:, 1] / R[1]
        return np.column_stack([R[0] * np.cos(a), R[0] * np.sin(a), R[1] * np.cos(b), R[1] * np.sin(b)])

    gap = min(R[j] * np.sin(np.pi - extent[j] / 2) if extent[j] > np.pi else np.inf for j in range(2))
    text = f"flat torus patch {size[0]:.3g} x {size[1]:.3g} (R {R[0]:.2f}, {R[1]:.2f})"
    return size, embed, lambda at_least=0.0: float(min(R.min(), gap)), text


def _box(rng, n, rolled):
    size = np.sort(np.exp(rng.uniform(0.0, np.log(8.0), 3)))[::-1]
    size = size / size[-1]  # the shortest side 1, the longest up to 8
    first = rolled_curve(rng, size[0], turns=(0.5, 1.25)) if rolled else bent_curve(rng, size[0])
    second = arc_curve(rng, size[1])

    def embed(U):
        return np.column_stack([first(U[:, 0]), second(U[:, 1]), U[:, 2]])

    text = f"{'rolled' if rolled else 'bent'} 3-box {size[0]:.3g} x {size[1]:.3g} x {size[2]:.3g}"
    return size, embed, lambda at_least=0.0: min(first.reach(at_least), second.reach(at_least)), text


def _shape(rng, family, n):
    """(size (d,), embed: U (m, d) -> (m, D0), reach, text), redrawn until the reach is large enough."""
    for _ in range(200):
        if family.startswith("sheet"):
            size, embed, reach, text = _sheet(rng, n, family == "sheet_rolled")
        elif family == "torus":
            size, embed, reach, text = _torus(rng, n)
        else:
            size, embed, reach, text = _box(rng, n, family == "box_rolled")
        least = MIN_REACH_SPACINGS[size.size] * _spacing(size, n)
        value = reach(least)
        if value >= least:
            return size, embed, value, text
    raise RuntimeError(f"no {family} shape with a large enough reach in 200 draws")


# --------------------------------------------------------------------------- density, noise, clutter
def _density(rng, size):
    """(accept probability of U (m, d) -> (m,) in [0, 1], text)."""
    kind = rng.choice(["uniform", "gradient", "bumps"])
    if kind == "uniform":
        return (lambda U: np.ones(U.shape[0])), "uniform"
    if kind == "gradient":
        ratio, axis = rng.uniform(2.0, 8.0), rng.integers(size.size)
        return (lambda U: (1.0 + (ratio - 1.0) * U[:, axis] / size[axis]) / ratio), f"gradient {ratio:.1f}x"
    count = rng.integers(3, 7)
    centres = rng.uniform(0.0, 1.0, (count, size.size)) * size
    widths = rng.uniform(0.05, 0.2, count) * size.max()
    heights = rng.uniform(1.0, 7.0, count)

    def bumps(U):
        r2 = ((U[:, None, :] - centres[None]) ** 2).sum(axis=2)
        return (1.0 + (heights * np.exp(-0.5 * r2 / widths**2)).sum(axis=1)) / (1.0 + heights.sum())

    return bumps, f"{count} bumps"


def _sample(rng, n, size, accept):
    """n points of the intrinsic box ``size`` with density proportional to ``accept`` (rejection)."""
    out, count = [], 0
    while count < n:
        U = rng.uniform(0.0, 1.0, (4 * n, size.size)) * size
        keep = U[rng.uniform(0.0, 1.0, U.shape[0]) < accept(U)]
        out.append(keep)
        count += keep.shape[0]
    return np.concatenate(out)[:n]


def tangent_bases(embed, U, eps=1e-6):
    """Orthonormal tangent bases of the embedded manifold at U: (m, D0, d), by central differences."""
    J = np.stack([(embed(U + eps * e) - embed(U - eps * e)) / (2 * eps) for e in np.eye(U.shape[1])], axis=2)
    Q, _ = np.linalg.qr(J)
    return Q


def _normal_part(V, Q):
    """V (m, D) with its component in the tangent spaces Q (m, D, d) removed."""
    return V - np.einsum("mij,mj->mi", Q, np.einsum("mij,mi->mj", Q, V))


def _noise(rng, kind, scale, U, size, Q):
    """Displacements (m, D) of the clean points (D the ambient dimension of Q), and a text."""
    m, D = Q.shape[0], Q.shape[1]
    if kind == "none":
        return np.zeros((m, D)), "none"
    if kind == "gaussian":
        return _normal_part(scale * rng.standard_normal((m, D)), Q), f"gaussian {scale:.3g}"
    if kind == "anisotropic":
        axes = np.linalg.qr(rng.standard_normal((D, D)))[0]
        spread = np.exp(rng.uniform(np.log(0.2), np.log(1.5), D))
        return (scale * rng.standard_normal((m, D)) * spread) @ axes.T, f"anisotropic {scale:.3g}"
    if kind == "student_t":
        dof = rng.uniform(2.0, 3.0)
        return _normal_part(scale * rng.standard_t(dof, (m, D)), Q), f"student-t nu={dof:.1f} {scale:.3g}"
    axis = rng.integers(size.size)  # varying: 0.1 - 2 x scale along one intrinsic axis
    local = scale * (0.1 + 1.9 * U[:, axis] / size[axis])
    return _normal_part(local[:, None] * rng.standard_normal((m, D)), Q), f"varying {0.1 * scale:.3g}-{2 * scale:.3g}"


def draw_case(seed, n=None, clean=False):
    """The random manifold of ``seed`` (its family: ``FAMILIES[seed % len(FAMILIES)]``).

    Parameters
    ----------
    seed : int
    n : int, optional, the number of points, clutter included (default: drawn, 1500 - 2500)
    clean : bool, no noise and no clutter (every point on the manifold; for the generator's own tests)

    Returns
    -------
    Case
    """
    family = FAMILIES[seed % len(FAMILIES)]
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1500, 2501)) if n is None else int(n)
    clutter = 0.0 if clean else float(rng.choice(CLUTTER_FRACTIONS))
    n_in = round(n / (1.0 + clutter))
    size, embed, reach, text = _shape(rng, family, n_in)
    d = size.size
    accept, density = _density(rng, size)
    U = _sample(rng, n_in, size, accept)
    Y = embed(U)
    D0 = Y.shape[1]
    D = int(max(D0, rng.choice([D0, D0, D0 + 1, D0 + 3, 10])))
    Q = np.concatenate([tangent_bases(embed, U), np.zeros((n_in, D - D0, d))], axis=1)
    Y = np.column_stack([Y, np.zeros((n_in, D - D0))])
    kind = str(rng.choice(NOISE_KINDS))
    kind = "none" if clean else kind
    spacing = _spacing(size, n_in)
    scale = float(min(np.exp(rng.uniform(np.log(0.05), np.log(0.5))) * spacing, reach / 6.0))
    E, noise = _noise(rng, kind, scale, U, size, Q)
    rotation = np.linalg.qr(rng.standard_normal((D, D)))[0]
    X_in = (Y + E) @ rotation.T
    m = n - n_in
    lo, hi = X_in.min(axis=0), X_in.max(axis=0)
    X = np.vstack([X_in, lo + (hi - lo) * rng.uniform(0.0, 1.0, (m, D))])
    U_all = np.vstack([U, np.full((m, d), np.nan)])
    inlier = np.r_[np.ones(n_in, bool), np.zeros(m, bool)]
    order = rng.permutation(n)
    info = {
        "family": family,
        "n": n,
        "D": D,
        "d": d,
        "shape": text,
        "density": density,
        "noise": noise,
        "noise_kind": kind,
        "noise_scale": scale if kind != "none" else 0.0,
        "spacing": spacing,
        "reach": reach,
        "clutter": clutter,
        "n_clutter": m,
    }
    return Case(seed, X[order], U_all[order], inlier[order], info)
