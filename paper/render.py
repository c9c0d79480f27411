"""A small numpy renderer for the image datasets' stand-ins (paper §3.3).

Two scenes, both under an orthographic camera looking down -z (image rows go
down +y is up in the scene):

- a triangle mesh (the head of ``meshes/head.off``) rasterized with a z-buffer
  and Phong-interpolated normals, seen from a (pan, tilt) pose and lit by one
  directional light: the faces stand-in (Tenenbaum et al.'s 698 images, 64 x 64);
- a static figure made of ellipsoids, ray cast once into a G-buffer (normal,
  albedo, specularity) and then shaded for each of many light directions: the
  light-stage stand-in (221 images, 608 x 456 RGB).

Everything here is arrays in, arrays out; writing the images is the job of
``data_scripts/``.
"""

import os

import numpy as np

import sakecli.data
from sakecli.core.deform.mesh import vertex_normals
from sakecli.io.mesh import read_geometry

__all__ = [
    "pose_rotation",
    "rasterize",
    "render_mesh",
    "head_mesh",
    "faces_images",
    "knight_scene",
    "raycast_ellipsoids",
    "shade",
    "cap_directions",
    "light_angles",
    "lightstage_images",
]

MESH_DIR = os.path.join(os.path.dirname(sakecli.data.__file__), "meshes")  # the meshes shipped with the package


# --------------------------------------------------------------------------- meshes
def head_mesh():
    """The shipped head mesh (CGAL example data, CC0), centred, facing +z, up = +y, unit bounding radius.

    Returns
    -------
    vertices : (nv, 3), faces : (nf, 3)
    """
    V, F = read_geometry(os.path.join(MESH_DIR, "head.off"))
    V = V - 0.5 * (V.min(axis=0) + V.max(axis=0))
    # the scan looks down -x with +y up: turn it (about +y) to look at the camera (+z)
    V = V[:, [2, 1, 0]] * np.array([1.0, 1.0, -1.0])
    return V / np.linalg.norm(V, axis=1).max(), F


def pose_rotation(pan, tilt):
    """Rotation (3, 3) turning the object by ``pan`` about +y, then ``tilt`` about +x (radians)."""
    cp, sp_ = np.cos(pan), np.sin(pan)
    ct, st = np.cos(tilt), np.sin(tilt)
    Ry = np.array([[cp, 0.0, sp_], [0.0, 1.0, 0.0], [-sp_, 0.0, cp]])
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, ct, -st], [0.0, st, ct]])
    return Rx @ Ry


def rasterize(xy, depth, faces, attributes, shape):
    """Z-buffer rasterization of triangles (nearest = largest ``depth``).

    Parameters
    ----------
    xy : (nv, 2) vertex positions in pixel units (x = column, y = row; pixel
        (r, c) has its centre at (c + 0.5, r + 0.5))
    depth : (nv,) vertex depth, larger is closer to the camera
    faces : (nf, 3) int
    attributes : (nv, c) per-vertex values, interpolated linearly
    shape : (H, W)

    Returns
    -------
    mask : (H, W) bool, pixels covered by a triangle
    values : (H, W, c) interpolated attributes of the nearest triangle (0 elsewhere)
    """
    H, W = shape
    tri = xy[faces]
    x, y = tri[..., 0], tri[..., 1]
    area = (x[:, 1] - x[:, 0]) * (y[:, 2] - y[:, 0]) - (x[:, 2] - x[:, 0]) * (y[:, 1] - y[:, 0])
    c0 = np.clip(np.ceil(x.min(axis=1) - 0.5), 0, W).astype(np.int64)
    c1 = np.clip(np.floor(x.max(axis=1) - 0.5), -1, W - 1).astype(np.int64)
    r0 = np.clip(np.ceil(y.min(axis=1) - 0.5), 0, H).astype(np.int64)
    r1 = np.clip(np.floor(y.max(axis=1) - 0.5), -1, H - 1).astype(np.int64)
    live = (np.abs(area) > 1e-12) & (c1 >= c0) & (r1 >= r0)
    # bucket triangles by the power-of-two size of their pixel bounding box: each bucket tests a Bw x Bh block
    bw = np.ceil(np.log2(np.maximum(c1 - c0 + 1, 1))).astype(np.int64)
    bh = np.ceil(np.log2(np.maximum(r1 - r0 + 1, 1))).astype(np.int64)
    bucket = np.where(live, bw * 64 + bh, -1)
    pix, fid, lam, zs = [], [], [], []
    for b in np.unique(bucket[bucket >= 0]):
        Bw, Bh = 1 << int(b // 64), 1 << int(b % 64)
        f = np.flatnonzero(bucket == b)
        oy, ox = np.divmod(np.arange(Bw * Bh), Bw)
        cols = c0[f, None] + ox[None]
        rows = r0[f, None] + oy[None]
        valid = (cols <= c1[f, None]) & (rows <= r1[f, None])
        px, py = cols + 0.5, rows + 0.5
        xf, yf, af = x[f], y[f], area[f, None]
        l0 = ((xf[:, 1, None] - px) * (yf[:, 2, None] - py) - (xf[:, 2, None] - px) * (yf[:, 1, None] - py)) / af
        l1 = ((xf[:, 2, None] - px) * (yf[:, 0, None] - py) - (xf[:, 0, None] - px) * (yf[:, 2, None] - py)) / af
        l2 = 1.0 - l0 - l1
        inside = valid & (l0 >= -1e-9) & (l1 >= -1e-9) & (l2 >= -1e-9)
        ti, ci = np.nonzero(inside)
        L = np.stack([l0[ti, ci], l1[ti, ci], l2[ti, ci]], axis=1)
        ff = f[ti]
        pix.append(rows[ti, ci] * W + cols[ti, ci])
        fid.append(ff)
        lam.append(L)
        zs.append((L * depth[faces[ff]]).sum(axis=1))
    mask = np.zeros(H * W, bool)
    values = np.zeros((H * W, attributes.shape[1]))
    if pix:
        pix, fid, lam, zs = (np.concatenate(a) for a in (pix, fid, lam, zs))
        order = np.lexsort((-zs, pix))
        first = order[np.r_[True, pix[order][1:] != pix[order][:-1]]]
        p, f, L = pix[first], fid[first], lam[first]
        values[p] = np.einsum("pk,pkc->pc", L, attributes[faces[f]])
        mask[p] = True
    return mask.reshape(H, W), values.reshape(H, W, -1)


def render_mesh(V, F, N, rotation, light, size=64, scale=0.92, ambient=0.15, albedo=0.85, supersample=3):
    """Grayscale image of a mesh turned by ``rotation`` and lit by a directional light.

    Parameters
    ----------
    V, F, N : vertices (nv, 3) within the unit ball, faces (nf, 3), unit vertex normals (nv, 3)
    rotation : (3, 3) pose of the object in front of the camera
    light : (3,) unit direction towards the light, in the object's frame (the
        light turns with the object: only the camera moves around it)
    size : int, image side in pixels
    scale : float, radius of the unit ball in units of half the image side
    ambient, albedo : float, Lambertian shading ambient + albedo * max(0, n . l)
    supersample : int, anti-aliasing: render s times larger, then average s x s blocks

    Returns
    -------
    (size, size) float64 image in [0, 1], black background
    """
    P = V @ rotation.T
    s = int(supersample)
    half = 0.5 * size * s
    xy = np.column_stack([half + scale * half * P[:, 0], half - scale * half * P[:, 1]])
    # interpolate the object-frame normal and the camera-frame one (for back faces of the open scan)
    attrs = np.column_stack([N, N @ rotation.T])
    mask, val = rasterize(xy, P[:, 2], F, attrs, (size * s, size * s))
    n = val[..., :3]
    n /= np.maximum(np.linalg.norm(n, axis=2, keepdims=True), 1e-12)
    facing = np.where(val[..., 5] < 0, -1.0, 1.0)  # seen from behind: use the side facing the camera
    lambert = np.maximum(0.0, facing * (n @ np.asarray(light, float)))
    img = np.where(mask, ambient + albedo * lambert, 0.0).clip(0.0, 1.0)
    return img.reshape(size, s, size, s).mean(axis=(1, 3))


def faces_images(
    n=698,
    seed=0,
    size=64,
    pan_range=(-45.0, 45.0),
    tilt_range=(-30.0, 30.0),
    light_range=(-5.0, 5.0),
    light_elevation=20.0,
    zoom=0.92,
    head_centre=(0.0, 0.0, 0.0),
):
    """The faces stand-in: the head from n random (pan, tilt, light) combinations.

    Parameters
    ----------
    n, seed : int
    size : int, image side
    pan_range, tilt_range : (deg, deg), uniform ranges of the camera pose
    light_range : (deg, deg), uniform range of the light's azimuth (about +y)
    light_elevation : float, the light's fixed elevation in degrees
    zoom : float, image half-side in units of the mesh's bounding radius is 1 / zoom
    head_centre : (3,) point of the mesh the camera orbits and centres (the head, not the neck)

    Returns
    -------
    images : (n, size, size) float64 in [0, 1]
    params : (n, 3) (pan, tilt, light azimuth) in degrees
    """
    rng = np.random.default_rng(seed)
    params = np.column_stack([rng.uniform(*pan_range, n), rng.uniform(*tilt_range, n), rng.uniform(*light_range, n)])
    V, F = head_mesh()
    N = vertex_normals(V, F)
    V = V - np.asarray(head_centre, float)
    el = np.radians(light_elevation)
    images = np.empty((n, size, size))
    for i, (pan, tilt, az) in enumerate(np.radians(params)):
        light = np.array([np.sin(az) * np.cos(el), np.sin(el), np.cos(az) * np.cos(el)])
        images[i] = render_mesh(V, F, N, pose_rotation(pan, tilt), light, size, scale=zoom)
    return images, params


# --------------------------------------------------------------------------- light stage
def knight_scene():
    """A static figure of ellipsoids (a kneeling armoured knight with shield and sword).

    Returns
    -------
    list of dicts with centre (3,), radii (3,), rotation (3, 3), colour (3,),
    specular (float), shininess (float), stripes (float, albedo modulation frequency)
    """

    def rot(ax, deg):
        a = np.radians(deg)
        c, s = np.cos(a), np.sin(a)
        i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[ax]
        R = np.eye(3)
        R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
        return R

    steel, dark, cloth, gold = ((0.62, 0.64, 0.70), (0.30, 0.31, 0.35), (0.55, 0.08, 0.10), (0.80, 0.62, 0.20))
    parts = [
        # centre, radii, rotation, colour, specular, shininess, stripes
        ((0.00, 0.42, 0.00), (0.17, 0.16, 0.16), np.eye(3), steel, 0.9, 60.0, 0.0),  # helmet
        ((0.00, 0.40, 0.14), (0.11, 0.025, 0.04), np.eye(3), dark, 0.1, 8.0, 0.0),  # visor slit
        ((0.00, 0.60, -0.02), (0.03, 0.08, 0.10), rot("x", -15), cloth, 0.05, 4.0, 0.0),  # plume
        ((0.00, 0.05, 0.00), (0.27, 0.30, 0.17), np.eye(3), cloth, 0.05, 4.0, 30.0),  # tabard / torso
        ((0.00, 0.05, 0.12), (0.09, 0.20, 0.06), np.eye(3), gold, 0.6, 30.0, 0.0),  # cross on the tabard
        ((-0.31, 0.22, 0.00), (0.13, 0.11, 0.12), np.eye(3), steel, 0.9, 60.0, 0.0),  # pauldrons
        ((0.31, 0.22, 0.00), (0.13, 0.11, 0.12), np.eye(3), steel, 0.9, 60.0, 0.0),
        ((-0.40, -0.05, 0.10), (0.07, 0.22, 0.07), rot("z", -20), steel, 0.8, 40.0, 0.0),  # arms
        ((0.40, -0.02, 0.12), (0.07, 0.22, 0.07), rot("z", 25), steel, 0.8, 40.0, 0.0),
        ((0.00, -0.30, 0.00), (0.26, 0.10, 0.18), np.eye(3), dark, 0.5, 20.0, 0.0),  # belt / hips
        ((-0.16, -0.48, 0.22), (0.09, 0.08, 0.26), np.eye(3), steel, 0.8, 40.0, 0.0),  # thigh (kneeling)
        ((-0.18, -0.68, 0.42), (0.08, 0.22, 0.08), np.eye(3), steel, 0.8, 40.0, 0.0),  # shin
        ((0.18, -0.62, -0.05), (0.08, 0.26, 0.08), rot("x", 20), steel, 0.8, 40.0, 0.0),  # other leg
        ((0.18, -0.88, 0.02), (0.09, 0.05, 0.16), np.eye(3), dark, 0.4, 20.0, 0.0),  # foot
        ((-0.72, -0.10, 0.20), (0.24, 0.34, 0.04), rot("y", 30), gold, 0.5, 25.0, 0.0),  # shield
        ((-0.72, -0.10, 0.21), (0.13, 0.23, 0.045), rot("y", 30), cloth, 0.2, 10.0, 0.0),  # shield boss
        ((0.66, -0.05, 0.18), (0.022, 0.62, 0.012), rot("z", -12), steel, 1.0, 120.0, 0.0),  # sword blade
        ((0.78, 0.50, 0.18), (0.14, 0.02, 0.02), rot("z", -12), gold, 0.7, 40.0, 0.0),  # cross guard
        ((0.80, 0.60, 0.18), (0.02, 0.08, 0.02), rot("z", -12), dark, 0.3, 10.0, 0.0),  # grip
        ((0.82, 0.69, 0.18), (0.035, 0.035, 0.035), np.eye(3), gold, 0.8, 60.0, 0.0),  # pommel
    ]
    keys = ("centre", "radii", "rotation", "colour", "specular", "shininess", "stripes")
    return [
        dict(zip(keys, (np.asarray(c, float), np.asarray(r, float), R, np.asarray(col, float), s, p, st)))
        for c, r, R, col, s, p, st in parts
    ]


def raycast_ellipsoids(scene, width, height, extent=1.0):
    """G-buffer of ellipsoids under an orthographic camera looking down -z.

    Parameters
    ----------
    scene : list of dicts (see ``knight_scene``)
    width, height : int, image size in pixels
    extent : float, half the image height in scene units (square pixels)

    Returns
    -------
    dict with mask (H, W) bool, normal (H, W, 3), albedo (H, W, 3), specular (H, W), shininess (H, W)
    """
    px = extent * 2.0 / height
    xs = (np.arange(width) + 0.5 - 0.5 * width) * px
    ys = (0.5 * height - np.arange(height) - 0.5) * px
    X, Y = np.meshgrid(xs, ys)
    best = np.full(X.shape, -np.inf)
    normal = np.zeros(X.shape + (3,))
    albedo = np.zeros(X.shape + (3,))
    spec = np.zeros(X.shape)
    shin = np.ones(X.shape)
    for part in scene:
        c, R = part["centre"], part["rotation"]
        M = R @ np.diag(1.0 / part["radii"] ** 2) @ R.T
        dx, dy = X - c[0], Y - c[1]
        # (p - c)^T M (p - c) = 1 along the ray p = (x, y, c_z + t): a t^2 + 2 b t + e = 0
        a = M[2, 2]
        b = M[2, 0] * dx + M[2, 1] * dy
        e = M[0, 0] * dx * dx + 2 * M[0, 1] * dx * dy + M[1, 1] * dy * dy - 1.0
        disc = b * b - a * e
        hit = disc >= 0
        t = np.where(hit, (-b + np.sqrt(np.where(hit, disc, 0.0))) / a, -np.inf)  # front (larger z) root
        z = c[2] + t
        closer = hit & (z > best)
        if not closer.any():
            continue
        best = np.where(closer, z, best)
        P = np.stack([dx, dy, t], axis=-1)[closer]
        nrm = P @ M.T
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        normal[closer] = nrm
        col = np.broadcast_to(part["colour"], (P.shape[0], 3))
        if part["stripes"]:
            # woven-cloth look: albedo modulated along the surface
            col = col * (0.8 + 0.2 * np.sin(part["stripes"] * (P[:, 0] + P[:, 1]))[:, None])
        albedo[closer] = col
        spec[closer] = part["specular"]
        shin[closer] = part["shininess"]
    return {"mask": np.isfinite(best), "normal": normal, "albedo": albedo, "specular": spec, "shininess": shin}


def shade(gbuffer, light, exposure=1.0):
    """One image of the G-buffer lit from direction ``light`` (Lambert + Blinn-Phong, viewer at +z).

    Parameters
    ----------
    gbuffer : dict from ``raycast_ellipsoids``
    light : (3,) unit vector towards the light
    exposure : float

    Returns
    -------
    (H, W, 3) float32 in [0, 1]
    """
    light = np.asarray(light, float)
    n = gbuffer["normal"]
    ndl = n @ light
    half = light + np.array([0.0, 0.0, 1.0])
    hn = np.linalg.norm(half)
    ndh = np.maximum(0.0, n @ (half / hn)) if hn > 1e-9 else np.zeros_like(ndl)
    lit = ndl > 0
    diffuse = gbuffer["albedo"] * np.maximum(ndl, 0.0)[..., None]
    specular = np.where(lit, gbuffer["specular"] * ndh ** gbuffer["shininess"], 0.0)[..., None]
    img = exposure * (diffuse + 0.6 * specular)
    img[~gbuffer["mask"]] = 0.0
    return np.clip(img, 0.0, 1.0).astype(np.float32)


def cap_directions(n=221, theta_max_deg=110.0):
    """n roughly uniform unit directions within ``theta_max_deg`` of +z (a Fibonacci spiral on the cap).

    Returns
    -------
    (n, 3) unit vectors
    """
    i = np.arange(n) + 0.5
    cos_t = 1.0 - (1.0 - np.cos(np.radians(theta_max_deg))) * i / n
    phi = i * np.pi * (3.0 - np.sqrt(5.0))
    s = np.sqrt(1.0 - cos_t**2)
    return np.column_stack([s * np.cos(phi), s * np.sin(phi), cos_t])


def light_angles(L):
    """(azimuth about +y from +z, elevation above the x-z plane) in degrees of unit directions (n, 3)."""
    return np.degrees(np.column_stack([np.arctan2(L[:, 0], L[:, 2]), np.arcsin(np.clip(L[:, 1], -1.0, 1.0))]))


def lightstage_images(n=221, width=608, height=456, theta_max_deg=110.0, seed=0):
    """The light-stage stand-in: one static scene under n light directions, in random order.

    Yields images one at a time so that the caller can write them without holding all of them.

    Returns
    -------
    lights : (n, 3) unit light directions, in the (shuffled) order of the images
    images : generator of (height, width, 3) float32 images in [0, 1]
    """
    order = np.random.default_rng(seed).permutation(n)
    lights = cap_directions(n, theta_max_deg)[order]
    gbuffer = raycast_ellipsoids(knight_scene(), width, height)
    return lights, (shade(gbuffer, light) for light in lights)
