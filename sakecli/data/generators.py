"""Synthetic datasets with ground-truth intrinsic coordinates (the paper's §3.2 figures).

Each public generator (listed in ``__all__``, usable as ``data.generator: NAME``)
returns ``(X, U)``: points (n, D) and intrinsic coordinates (n, d), reproducibly
from ``seed``. Where the manifold is developable, U is arc-length correct: the
map U -> X is an isometry, so |x_i - x_j| ~ |u_i - u_j| for neighbouring points.
Points are uniform in area unless the generator says otherwise; noise, where
asked for, moves points along the surface normal and leaves U at the clean point.

| generator | paper | manifold |
|---|---|---|
| ``flat_patch`` | Fig. 2 | irregularly sampled flat rectangle, rotated into R^3 |
| ``s_shape_hole`` | Fig. 3 | S-shape with a round hole (``s_shape`` without one) |
| ``spherical_cap`` | Fig. 4 | vertices of a triangulated spherical cap (``spherical_cap_mesh``) |
| ``swiss_roll_irregular`` | Fig. 5 | Swiss roll, strongly non-uniform density |
| ``two_bumps`` | Fig. 6 | height field with two bumps on a regular grid |
| ``swiss_roll_sparse_noise`` | Fig. 7 | roll, 10 % of points moved uniformly along the normal |
| ``swiss_roll_gaussian_noise`` | Fig. 8 | roll, Gaussian normal noise, sigma = 0.28 |
| ``s_shape_variable_density`` | Fig. 10 | S-shape, density varying 8x, Gaussian normal noise |
| ``s_curve_2d`` | Fig. 15 | planar S-shaped band in R^2, U = arc length (1-D) |
| ``bent_box`` | - | flat 3-D box bent isometrically into R^5 |
| ``rolled_box`` | - | 3-D box with its first factor rolled like a Swiss roll, in R^5 |
| ``helix`` | - | a curve (1-D) in R^3, U = arc length |

``spherical_cap_mesh`` (not a generator: it returns a mesh) gives the cap's
vertices, triangles and its exact geodesic distances.
"""

import numpy as np

__all__ = [
    "swiss_roll",
    "swiss_roll_irregular",
    "swiss_roll_sparse_noise",
    "swiss_roll_gaussian_noise",
    "flat_patch",
    "s_shape",
    "s_shape_hole",
    "s_shape_variable_density",
    "spherical_cap",
    "two_bumps",
    "s_curve_2d",
    "bent_box",
    "rolled_box",
    "helix",
]

ROLL_T_RANGE = (1.5 * np.pi, 4.5 * np.pi)


# --------------------------------------------------------------------------- Swiss roll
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


def _normal_noise(rng, n, noise, noise_kind, noise_fraction):
    """Signed displacements along the normal: (n,) array."""
    if noise_kind == "gaussian":
        return rng.normal(0.0, noise, n)
    if noise_kind == "sparse":
        amount = np.zeros(n)
        hit = rng.choice(n, int(round(noise_fraction * n)), replace=False)
        amount[hit] = rng.uniform(-noise, noise, hit.size)
        return amount
    raise ValueError(f"noise_kind must be 'gaussian' or 'sparse', not {noise_kind!r}")


def _roll_points(s_abs, h, t_range):
    """Roll points, unit normals and U from the spiral's arc length s_abs (from t = 0) and height h."""
    s_lo = _spiral_arclength(float(t_range[0]))
    t = _invert_arclength(s_abs, *t_range)
    X = np.column_stack([t * np.cos(t), h, t * np.sin(t)])
    tangent = np.column_stack([np.cos(t) - t * np.sin(t), np.zeros_like(t), np.sin(t) + t * np.cos(t)])
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = np.column_stack([tangent[:, 2], np.zeros_like(t), -tangent[:, 0]])
    return X, normal, np.column_stack([s_abs - s_lo, h])


def _roll_length(t_range):
    lo, hi = _spiral_arclength(np.asarray(t_range, float))
    return float(hi - lo)


def swiss_roll(n=2000, seed=0, t_range=ROLL_T_RANGE, height=21.0, noise=0.0, noise_kind="gaussian", noise_fraction=0.1):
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
    U : (n, 2) (arc length, height) of the clean point
    """
    rng = np.random.default_rng(seed)
    s_lo, s_hi = _spiral_arclength(np.asarray(t_range, float))
    s = rng.uniform(s_lo, s_hi, n)
    h = rng.uniform(0.0, height, n)
    X, normal, U = _roll_points(s, h, t_range)
    if noise > 0:
        X = X + _normal_noise(rng, n, noise, noise_kind, noise_fraction)[:, None] * normal
    return X, U


def _rejection_sample(rng, n, propose, accept_prob, batch=None):
    """n samples of ``propose(rng, m) -> (m, c)`` kept with probability ``accept_prob(samples) -> (m,)``."""
    out, count = [], 0
    batch = batch or max(1024, 2 * n)
    for _ in range(1000):
        cand = propose(rng, batch)
        keep = cand[rng.uniform(0.0, 1.0, batch) < accept_prob(cand)]
        out.append(keep)
        count += keep.shape[0]
        if count >= n:
            return np.concatenate(out)[:n]
    raise ValueError("rejection sampling accepted too few points; the density is almost zero everywhere")


def swiss_roll_irregular(n=1500, seed=0, irregularity=2.0, n_blobs=8, t_range=ROLL_T_RANGE, height=21.0):
    """Swiss roll sampled with strongly varying density (paper Fig. 5).

    The density in (arc length, height) is proportional to
    ``exp(irregularity * (f - 1))`` with f = min(1, sum of ``n_blobs`` random
    Gaussian blobs): dense clusters and sparse gaps, a density ratio of up to
    ``exp(irregularity)``.

    Returns
    -------
    X : (n, 3)
    U : (n, 2) (arc length, height)
    """
    rng = np.random.default_rng(seed)
    length = _roll_length(t_range)
    scale = np.array([length, height])
    centres = rng.uniform(0.0, 1.0, (n_blobs, 2)) * scale
    widths = rng.uniform(0.06, 0.15, n_blobs) * np.sqrt(length * height)

    def density(u):
        d2 = ((u[:, None, :] - centres[None]) ** 2).sum(axis=2)
        f = np.minimum(1.0, np.exp(-0.5 * d2 / widths**2).sum(axis=1))
        return np.exp(irregularity * (f - 1.0))

    U = _rejection_sample(rng, n, lambda r, m: r.uniform(0.0, 1.0, (m, 2)) * scale, density)
    X, _, U = _roll_points(U[:, 0] + _spiral_arclength(float(t_range[0])), U[:, 1], t_range)
    return X, U


def swiss_roll_sparse_noise(n=2000, seed=0, noise=1.0, noise_fraction=0.1, t_range=ROLL_T_RANGE, height=21.0):
    """Swiss roll with ``noise_fraction`` of the points moved along the normal by U(-noise, noise) (Fig. 7).

    Returns
    -------
    X : (n, 3)
    U : (n, 2) (arc length, height) of the clean point
    """
    return swiss_roll(n, seed, t_range, height, noise, "sparse", noise_fraction)


def swiss_roll_gaussian_noise(n=2000, seed=0, noise=0.28, t_range=ROLL_T_RANGE, height=21.0):
    """Swiss roll with Gaussian noise of standard deviation ``noise`` along the normal (Fig. 8).

    Returns
    -------
    X : (n, 3)
    U : (n, 2) (arc length, height) of the clean point
    """
    return swiss_roll(n, seed, t_range, height, noise, "gaussian")


# --------------------------------------------------------------------------- flat patch
def random_rotation(D, seed=0):
    """A (D, D) orthogonal matrix drawn uniformly (QR of a Gaussian matrix)."""
    Qm, R = np.linalg.qr(np.random.default_rng(seed).standard_normal((D, D)))
    return Qm * np.sign(np.diag(R))


def flat_patch(n=2000, seed=0, size=(1.0, 1.0), ambient=3):
    """Irregular (uniform random) samples of a flat rectangle, rotated into R^ambient (Fig. 2).

    Returns
    -------
    X : (n, ambient)
    U : (n, 2)
    """
    rng = np.random.default_rng(seed)
    U = rng.uniform(0.0, 1.0, (n, 2)) * np.asarray(size, float)
    frame = random_rotation(ambient, seed + 1)[:, :2]
    return U @ frame.T, U


# --------------------------------------------------------------------------- S-shape
S_T_RANGE = 1.5 * np.pi


def _s_profile(s):
    """The S profile at arc length s in [0, 3 pi]: points (x, z), unit normals and signed curvature.

    Two unit-circle arcs, c(t) = (sin t, sign(t) (cos t - 1)) for t = s - 3 pi / 2:
    unit speed, so s is the arc length.
    """
    t = s - S_T_RANGE
    sg = np.where(t < 0, -1.0, 1.0)
    point = np.column_stack([np.sin(t), sg * (np.cos(t) - 1.0)])
    # tangent (cos t, -sg sin t); normal = tangent rotated by +90 degrees
    normal = np.column_stack([sg * np.sin(t), np.cos(t)])
    curvature = -sg  # signed curvature kappa with c'' = kappa * normal (radius-1 arcs)
    return point, normal, curvature


def _s_surface(s, h, offset=None):
    p, nrm, _ = _s_profile(s)
    X = np.column_stack([p[:, 0], h, p[:, 1]])
    if offset is not None:
        X = X + offset[:, None] * np.column_stack([nrm[:, 0], np.zeros_like(s), nrm[:, 1]])
    return X


def s_shape(n=2000, seed=0, height=4.0, hole_radius=0.0, noise=0.0):
    """S-shaped surface (two unit-radius half-turns, arc length 3 pi) times [0, height], uniform in area.

    Parameters
    ----------
    n : int
    seed : int
    height : float
    hole_radius : float
        Radius of a hole (geodesic disk) in the middle of the S; 0 for none.
    noise : float
        Standard deviation of Gaussian noise along the normal.

    Returns
    -------
    X : (n, 3)
    U : (n, 2) (arc length, height) of the clean point
    """
    rng = np.random.default_rng(seed)
    length = 2.0 * S_T_RANGE
    if hole_radius < 0 or 2 * hole_radius >= min(length, height):
        raise ValueError(f"hole_radius must be in [0, {min(length, height) / 2:g}), got {hole_radius}")
    scale = np.array([length, height])
    centre = scale / 2.0

    def outside_hole(u):
        return (((u - centre) ** 2).sum(axis=1) > hole_radius**2).astype(float)

    U = _rejection_sample(rng, n, lambda r, m: r.uniform(0.0, 1.0, (m, 2)) * scale, outside_hole)
    offset = rng.normal(0.0, noise, n) if noise > 0 else None
    return _s_surface(U[:, 0], U[:, 1], offset), U


def s_shape_hole(n=2000, seed=0, height=4.0, hole_radius=1.0):
    """S-shape with a round hole in its middle, uniform in area (paper Fig. 3).

    Returns
    -------
    X : (n, 3)
    U : (n, 2) (arc length, height)
    """
    return s_shape(n, seed, height, hole_radius)


def s_shape_variable_density(n=2000, seed=0, height=4.0, density_ratio=8.0, noise=0.05):
    """S-shape whose density grows linearly along the arc, plus Gaussian normal noise (paper Fig. 10).

    The density at arc length s is proportional to 1 + (density_ratio - 1) s / L
    (L = 3 pi), uniform across the height.

    Returns
    -------
    X : (n, 3)
    U : (n, 2) (arc length, height) of the clean point
    """
    if density_ratio <= 0:
        raise ValueError(f"density_ratio must be positive, got {density_ratio}")
    rng = np.random.default_rng(seed)
    length = 2.0 * S_T_RANGE
    a = density_ratio - 1.0
    # inverse CDF of rho(s) = 1 + a s / L on [0, L]: (s/L) + a/2 (s/L)^2 = v (1 + a/2)
    v = rng.uniform(0.0, 1.0, n) * (1.0 + 0.5 * a)
    x = v if abs(a) < 1e-12 else (-1.0 + np.sqrt(1.0 + 2.0 * a * v)) / a
    s = x * length
    h = rng.uniform(0.0, height, n)
    offset = rng.normal(0.0, noise, n) if noise > 0 else None
    return _s_surface(s, h, offset), np.column_stack([s, h])


def s_curve_2d(n=1000, seed=0, width=0.3):
    """A planar S-shaped band in R^2 (paper Fig. 15), uniform in area.

    The S profile (two unit half-circles, arc length 3 pi) thickened by
    ``width`` along its normal (|offset| <= width / 2). Intrinsically it is a
    2-D set in R^2 (its 2-D embedding is itself); its 1-D reduction should be
    the arc length, the ground truth returned.

    Returns
    -------
    X : (n, 2)
    U : (n, 1) arc length along the S
    """
    if not 0 <= width < 2.0:
        raise ValueError(f"width must be in [0, 2) (below twice the bend radius), got {width}")
    rng = np.random.default_rng(seed)
    length = 2.0 * S_T_RANGE
    half = 0.5 * width

    def propose(r, m):
        return np.column_stack([r.uniform(0.0, length, m), r.uniform(-half, half, m)])

    def area_element(u):
        # area element of (s, w) -> c(s) + w n(s) is (1 - kappa w) ds dw
        return (1.0 - _s_profile(u[:, 0])[2] * u[:, 1]) / (1.0 + half)

    sw = _rejection_sample(rng, n, propose, area_element)
    p, nrm, _ = _s_profile(sw[:, 0])
    return p + sw[:, 1:2] * nrm, sw[:, :1]


# --------------------------------------------------------------------------- spherical cap
def sphere_geodesics(A, B=None, radius=1.0):
    """Exact great-circle distances between points of a sphere centred at 0.

    Parameters
    ----------
    A : (p, 3) points on the sphere
    B : (q, 3) points, optional (default A)
    radius : float

    Returns
    -------
    (p, q) array: radius * angle(a, b)
    """
    A = np.asarray(A, float)
    B = A if B is None else np.asarray(B, float)
    # atan2(|a x b|, a.b) is accurate for small and large angles alike
    cross = np.linalg.norm(np.cross(A[:, None, :], B[None, :, :]), axis=2)
    dot = A @ B.T
    return radius * np.arctan2(cross, dot)


def spherical_cap_mesh(n_rings=12, theta_max=np.pi / 3, radius=1.0):
    """Triangulated spherical cap with well-shaped triangles and its exact geodesics (paper Fig. 4).

    Vertices lie on concentric rings of polar angle i h (h = theta_max / n_rings),
    ring i holding round(2 pi sin(i h) / h) vertices, so edges are all close
    to h * radius long; triangles come from a Delaunay triangulation of the
    azimuthal-equidistant projection (polar angle, azimuth).

    Parameters
    ----------
    n_rings : int
    theta_max : float, cap half-angle in radians, in (0, pi)
    radius : float

    Returns
    -------
    vertices : (nv, 3) on the sphere of that radius, centre of the cap at (0, 0, radius)
    faces : (nf, 3) int64, counter-clockwise seen from outside
    geodesic : callable, ``geodesic(i=None, j=None)``: exact geodesic distances,
        the full (nv, nv) matrix when called without arguments, else elementwise
        for index arrays i and j
    """
    from scipy.spatial import Delaunay

    if not 0 < theta_max < np.pi:
        raise ValueError(f"theta_max must be in (0, pi), got {theta_max}")
    if n_rings < 1:
        raise ValueError(f"n_rings must be at least 1, got {n_rings}")
    h = theta_max / n_rings
    theta, phi = [0.0], [0.0]
    for i in range(1, n_rings + 1):
        m = max(6, int(round(2.0 * np.pi * np.sin(i * h) / h)))
        offset = 0.5 * (i % 2) * 2.0 * np.pi / m
        theta.extend([i * h] * m)
        phi.extend(offset + 2.0 * np.pi * np.arange(m) / m)
    theta, phi = np.asarray(theta), np.asarray(phi)
    st = np.sin(theta)
    V = radius * np.column_stack([st * np.cos(phi), st * np.sin(phi), np.cos(theta)])
    flat = np.column_stack([theta * np.cos(phi), theta * np.sin(phi)])
    F = Delaunay(flat).simplices.astype(np.int64)
    # orient counter-clockwise in the projection = outward normals
    a, b, c = flat[F[:, 0]], flat[F[:, 1]], flat[F[:, 2]]
    cw = ((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0]) < 0
    F[cw] = F[cw][:, [0, 2, 1]]

    def geodesic(i=None, j=None):
        if i is None and j is None:
            return sphere_geodesics(V, radius=radius)
        i = np.asarray(i)
        j = np.asarray(j)
        A, B = V[i] / radius, V[j] / radius
        return radius * np.arctan2(np.linalg.norm(np.cross(A, B), axis=-1), np.sum(A * B, axis=-1))

    return V, F, geodesic


def spherical_cap(n_rings=12, theta_max=np.pi / 3, radius=1.0):
    """Vertices of ``spherical_cap_mesh`` with their azimuthal-equidistant coordinates (paper Fig. 4).

    A sphere is not developable, so no isometric U exists; U keeps the geodesic
    distance to the cap's centre exactly (|u| = radius * polar angle).

    Returns
    -------
    X : (nv, 3)
    U : (nv, 2) radius * theta * (cos phi, sin phi)
    """
    V, _, _ = spherical_cap_mesh(n_rings, theta_max, radius)
    theta = np.arccos(np.clip(V[:, 2] / radius, -1.0, 1.0))
    phi = np.arctan2(V[:, 1], V[:, 0])
    return V, radius * theta[:, None] * np.column_stack([np.cos(phi), np.sin(phi)])


# --------------------------------------------------------------------------- two bumps
def two_bumps(n_side=40, seed=0, amplitude=0.4, width=0.25, centres=((-0.5, -0.5), (0.5, 0.5)), noise=0.0):
    """Height field z = a (g(p - c1) + g(p - c2)), g Gaussian, on a regular grid of [-1, 1]^2 (paper Fig. 6).

    Curved in two directions, so no isometric flattening exists; U is the grid
    parameter (x, y), which the most isometric embedding stretches near the bumps.

    Parameters
    ----------
    n_side : int, grid points per side (n = n_side^2)
    seed : int, only used for ``noise``
    amplitude, width : float, bump height and Gaussian width
    centres : two (x, y) bump centres
    noise : float, Gaussian noise on z

    Returns
    -------
    X : (n_side^2, 3)
    U : (n_side^2, 2) grid coordinates (x, y)
    """
    g = np.linspace(-1.0, 1.0, n_side)
    x, y = np.meshgrid(g, g, indexing="ij")
    U = np.column_stack([x.ravel(), y.ravel()])
    z = np.zeros(U.shape[0])
    for c in np.asarray(centres, float):
        z += amplitude * np.exp(-0.5 * ((U - c) ** 2).sum(axis=1) / width**2)
    if noise > 0:
        z = z + np.random.default_rng(seed).normal(0.0, noise, z.size)
    return np.column_stack([U, z]), U


# --------------------------------------------------------------------------- general d and 1-D
def _arc(u, radius):
    """Unit-speed circular arc in a plane: (u,) -> (u, 2)."""
    return np.column_stack([radius * np.sin(u / radius), radius * (1.0 - np.cos(u / radius))])


def _uniform_box(n, seed, size, ambient):
    """n points uniform in the box [0, size] (the intrinsic coordinates of a 3-D box in R^ambient, ambient >= 5)."""
    if ambient < 5:
        raise ValueError(f"ambient must be at least 5, got {ambient}")
    size = np.asarray(size, float)
    return np.random.default_rng(seed).uniform(0.0, 1.0, (n, 3)) * size, size


def bent_box(n=3000, seed=0, size=(4.0, 3.0, 1.0), bends=(0.75 * np.pi, 0.5 * np.pi), ambient=5):
    """A flat 3-D box bent isometrically into R^ambient (ambient >= 5), uniform in volume.

    (u1, u2, u3) -> (arc1(u1), arc2(u2), u3): a product of unit-speed planar arcs
    (u1 bent by total angle ``bends[0]``, u2 by ``bends[1]``), then a random rotation.

    Returns
    -------
    X : (n, ambient)
    U : (n, 3)
    """
    U, size = _uniform_box(n, seed, size, ambient)
    parts = []
    for j in range(2):
        parts.append(_arc(U[:, j], size[j] / bends[j]) if bends[j] > 0 else np.column_stack([U[:, j], 0 * U[:, j]]))
    Y = np.column_stack(parts + [U[:, 2]] + [np.zeros((n, ambient - 5))])
    return Y @ random_rotation(ambient, seed + 1).T, U


def rolled_box(n=2000, seed=0, size=(6.0, 3.0, 1.5), t_range=(1.5 * np.pi, 3.5 * np.pi), bend=0.5 * np.pi, ambient=5):
    """A flat 3-D box whose first factor is rolled like a Swiss roll, bent isometrically into R^ambient.

    (u1, u2, u3) -> (spiral(u1), arc(u2), u3): u1 runs along the spiral r = c t
    (t in ``t_range``, c chosen so that its arc length is ``size[0]``), u2 along
    a circular arc of total angle ``bend``, then a random rotation.  Uniform in
    volume, isometric, noise-free.

    Returns
    -------
    X : (n, ambient)
    U : (n, 3)
    """
    U, size = _uniform_box(n, seed, size, ambient)
    t_lo, t_hi = (float(t) for t in t_range)
    s_lo = _spiral_arclength(t_lo)
    c = size[0] / (_spiral_arclength(t_hi) - s_lo)
    t = _invert_arclength(U[:, 0] / c + s_lo, t_lo, t_hi)
    roll = c * np.column_stack([t * np.cos(t), t * np.sin(t)])
    X = np.column_stack([roll, _arc(U[:, 1], size[1] / bend), U[:, 2], np.zeros((n, ambient - 5))])
    return X @ random_rotation(ambient, seed + 1).T, U


def helix(n=500, seed=0, turns=2.0, radius=1.0, pitch=1.0):
    """A helix (x, y, z) = (r cos t, r sin t, p t / 2 pi), uniform in arc length: a 1-D manifold.

    Returns
    -------
    X : (n, 3)
    U : (n, 1) arc length
    """
    rng = np.random.default_rng(seed)
    t = np.sort(rng.uniform(0.0, 2.0 * np.pi * turns, n))
    c = pitch / (2.0 * np.pi)
    X = np.column_stack([radius * np.cos(t), radius * np.sin(t), c * t])
    return X, (np.sqrt(radius**2 + c**2) * t)[:, None]
