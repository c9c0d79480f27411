"""Datasets: generators' ground truth, the spherical cap's geodesics, image folders and .mat files."""

import json
import os

import h5py
import imageio.v3 as iio
import numpy as np
import pytest
import scipy.io
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from paper import render
from sakecli.core.deform.mesh import mesh_edges
from sakecli.data import generators
from sakecli.io.loaders import generator_registry, load_data

# generators whose U -> X is an isometry on clean data (noise switched off where there is any)
ISOMETRIC = {
    "swiss_roll": {"n": 1500},
    "swiss_roll_irregular": {"n": 1500},
    "swiss_roll_sparse_noise": {"n": 1500, "noise": 0.0},
    "swiss_roll_gaussian_noise": {"n": 1500, "noise": 0.0},
    "flat_patch": {"n": 1500},
    "s_shape": {"n": 1500},
    "s_shape_hole": {"n": 1500},
    "s_shape_variable_density": {"n": 1500, "noise": 0.0},
    "s_curve_2d": {"n": 1500, "width": 0.0},
    "bent_box": {"n": 3000},
    "helix": {"n": 500},
}


def test_every_public_generator_is_registered_and_reproducible():
    assert set(generator_registry()) == set(generators.__all__)
    for name in generators.__all__:
        X1, U1 = getattr(generators, name)()
        X2, U2 = getattr(generators, name)()
        assert X1.ndim == 2 and U1.ndim == 2 and X1.shape[0] == U1.shape[0], name
        assert np.array_equal(X1, X2) and np.array_equal(U1, U2), name
        assert np.isfinite(X1).all() and np.isfinite(U1).all(), name


@pytest.mark.parametrize("name", sorted(ISOMETRIC))
def test_ground_truth_is_arc_length_correct(name):
    """Distances between neighbouring points agree in R^D and in U to second order."""
    X, U = getattr(generators, name)(**ISOMETRIC[name])
    dist, idx = cKDTree(U).query(U, 4)
    du = dist[:, 1:].ravel()
    dx = np.linalg.norm(X[np.repeat(np.arange(len(X)), 3)] - X[idx[:, 1:].ravel()], axis=1)
    rel = np.abs(dx - du) / du
    # chords of a curved surface are shorter by ~ (kappa |du|)^2 / 24: tiny at neighbour scale
    assert np.median(rel) < 1e-3, name
    assert rel.max() < 2e-2, name
    assert np.all(dx <= du * (1 + 1e-9)), name  # a chord is never longer than the arc


def test_noise_moves_points_along_the_normal_only():
    clean, U0 = generators.swiss_roll_gaussian_noise(1000, seed=3, noise=0.0)
    noisy, U1 = generators.swiss_roll_gaussian_noise(1000, seed=3)
    assert np.array_equal(U0, U1)
    step = noisy - clean
    assert np.allclose(step[:, 1], 0.0)  # the roll's normal has no height component
    assert 0.25 < np.std(np.linalg.norm(step, axis=1) * np.sign(step[:, 0] + 1e-300)) < 0.31
    sparse, _ = generators.swiss_roll_sparse_noise(1000, seed=3, noise=1.0)
    moved = np.linalg.norm(sparse - generators.swiss_roll(1000, seed=3)[0], axis=1) > 0
    assert moved.sum() == 100


def test_uniform_in_area_and_hole():
    X, U = generators.s_shape_hole(4000, seed=1, hole_radius=1.0)
    centre = np.array([1.5 * np.pi, 2.0])
    assert np.linalg.norm(U - centre, axis=1).min() > 1.0
    # uniform in area: each half of the S (equal areas) holds about half the points
    left = (U[:, 0] < 1.5 * np.pi).mean()
    assert abs(left - 0.5) < 0.03
    # planar band: equal areas on the inner and outer side of each bend
    X2, U2 = generators.s_curve_2d(20000, seed=0, width=0.6)
    p, nrm, _ = generators._s_profile(U2[:, 0])
    w = np.sum((X2 - p) * nrm, axis=1)
    first = U2[:, 0] < 1.5 * np.pi
    # on the first bend the centre of curvature lies at +normal: its inner side is w > 0
    inner = (w[first] > 0).mean()
    expected = (0.3 - 0.3**2 / 2) / 0.6  # integral of (1 - w) over w in (0, 0.3), over the band's area
    assert abs(inner - expected) < 0.02


def test_variable_density_grows_along_the_arc():
    _, U = generators.s_shape_variable_density(8000, seed=0, density_ratio=8.0, noise=0.0)
    counts, _ = np.histogram(U[:, 0], bins=4, range=(0, 3 * np.pi))
    assert np.all(np.diff(counts) > 0) and counts[-1] / counts[0] > 3


def test_two_bumps_grid_and_bent_box_dimension():
    X, U = generators.two_bumps(n_side=20)
    assert X.shape == (400, 3)
    assert np.allclose(X[:, :2], U)
    assert X[:, 2].max() > 0.35
    X, U = generators.bent_box(500)
    assert X.shape == (500, 5) and U.shape == (500, 3)
    # bent in two directions: the points span all 5 dimensions
    assert np.linalg.svd(X - X.mean(0), compute_uv=False)[-1] > 1e-2


def test_spherical_cap_mesh_exact_geodesics():
    V, F, geodesic = generators.spherical_cap_mesh(n_rings=8, theta_max=np.pi / 3, radius=2.0)
    assert np.allclose(np.linalg.norm(V, axis=1), 2.0)
    G = geodesic()
    assert G.shape == (len(V), len(V))
    assert np.allclose(G, G.T) and np.allclose(np.diag(G), 0.0)
    # distances from the cap's centre are radius * polar angle
    assert np.allclose(G[0], 2.0 * np.arccos(np.clip(V[:, 2] / 2.0, -1, 1)), atol=1e-12)
    # elementwise form agrees; antipodal-free cap: chord = 2 R sin(g / 2R)
    i, j = np.array([1, 5, 40]), np.array([30, 80, 2])
    assert np.allclose(geodesic(i, j), G[i, j])
    chord = np.linalg.norm(V[:, None] - V[None], axis=2)
    assert np.allclose(chord, 4.0 * np.sin(G / 4.0), atol=1e-12)
    # a great-circle polyline of many vertices has the geodesic's length
    a, b = V[3], V[-1]
    t = np.linspace(0, 1, 20001)[:, None]
    w = np.arccos(np.dot(a, b) / 4.0)
    arc = (np.sin((1 - t) * w) * a + np.sin(t * w) * b) / np.sin(w)
    assert abs(np.linalg.norm(np.diff(arc, axis=0), axis=1).sum() - G[3, -1]) < 1e-6
    # well-shaped triangles, outward orientation, and the paper's Fig. 4 point:
    # shortest paths along edges (zigzagging chords) overestimate the geodesics
    e = np.linalg.norm(V[F] - V[np.roll(F, 1, axis=1)], axis=2)
    assert e.max() / e.min() < 2.5
    normals = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    assert np.all(np.sum(normals * V[F].mean(axis=1), axis=1) > 0)
    edges = mesh_edges(F)
    A = csr_matrix(
        (np.linalg.norm(V[edges[:, 0]] - V[edges[:, 1]], axis=1), (edges[:, 0], edges[:, 1])), shape=(len(V), len(V))
    )
    D = dijkstra(A, directed=False)
    far = G > 1.0
    assert np.mean(D[far] / G[far]) > 1.03 and np.linalg.norm(D - G) / np.linalg.norm(G) > 0.03


def test_spherical_cap_generator_truth():
    X, U = generators.spherical_cap(n_rings=6)
    V, _, geodesic = generators.spherical_cap_mesh(n_rings=6)
    assert np.array_equal(X, V)
    assert np.allclose(np.linalg.norm(U, axis=1), geodesic()[0], atol=1e-12)


def test_head_render_and_light_stage_small():
    images, params = render.faces_images(n=3, size=16, seed=1)
    assert images.shape == (3, 16, 16) and params.shape == (3, 3)
    assert 0.05 < (images > 0).mean() < 0.9 and images.max() <= 1.0
    lights, imgs = render.lightstage_images(n=4, width=40, height=30)
    imgs = list(imgs)
    assert len(imgs) == 4 and imgs[0].shape == (30, 40, 3) and imgs[0].dtype == np.float32
    assert np.allclose(np.linalg.norm(lights, axis=1), 1.0)
    ang = render.light_angles(lights)
    assert np.allclose(np.sin(np.radians(ang[:, 1])), lights[:, 1])


def _folder(tmp_path, images, name="imgs"):
    folder = tmp_path / name
    folder.mkdir()
    for i, img in enumerate(images):
        iio.imwrite(folder / f"im_{i:03d}.png", img)
    return folder


def test_image_folder_errors_exit_2(tmp_path, sake, write_config):
    mixed = _folder(tmp_path, [np.zeros((8, 8), np.uint8), np.zeros((8, 9), np.uint8)], "mixed")
    res = sake("run", write_config({"data": {"images": str(mixed)}}, "mixed.yaml"))
    assert res.exit_code == 2 and "differ in size" in res.output and "im_001.png" in res.output
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "notes.txt").write_text("no images here")
    res = sake("run", write_config({"data": {"images": str(empty)}}, "empty.yaml"))
    assert res.exit_code == 2 and "no PNG/JPEG/TIFF images" in res.output
    res = sake("run", write_config({"data": {"images": str(tmp_path / "nowhere")}}, "nowhere.yaml"))
    assert res.exit_code == 2 and "does not exist" in res.output
    bad_truth = _folder(tmp_path, [np.full((8, 8), i, np.uint8) for i in range(5)], "badtruth")
    np.save(bad_truth / "truth.npy", np.zeros((4, 2)))
    res = sake("run", write_config({"data": {"images": str(bad_truth)}}, "badtruth.yaml"))
    assert res.exit_code == 2 and "one row per image" in res.output


def test_mat_without_expected_variables_exit_2(tmp_path, sake, write_config):
    path = tmp_path / "faces.mat"
    scipy.io.savemat(path, {"pictures": np.zeros((16, 5)), "angles": np.zeros((2, 5))})
    res = sake("run", write_config({"data": {"path": str(path)}}, "mat.yaml"))
    assert res.exit_code == 2
    assert "no variable" in res.output and "pictures" in res.output and "images" in res.output


def test_mat_faces_layout(tmp_path):
    rng = np.random.default_rng(0)
    images = rng.random((16, 7))
    poses = rng.random((2, 7))
    path = tmp_path / "faces.mat"
    scipy.io.savemat(path, {"images": images, "poses": poses, "lights": rng.random((1, 7))})
    ds = load_data({"path": str(path)})
    assert np.allclose(ds.X, images.T) and np.allclose(ds.U, poses.T)


def _sphere_images(n, size=24, seed=0):
    """A Lambertian ball lit from n directions on a cap: a 2-D image manifold with known truth."""
    rng = np.random.default_rng(seed)
    az = rng.uniform(-50, 50, n)
    el = rng.uniform(-35, 35, n)
    a, e = np.radians(az), np.radians(el)
    L = np.column_stack([np.sin(a) * np.cos(e), np.sin(e), np.cos(a) * np.cos(e)])
    g = (np.arange(size) + 0.5) / size * 2.2 - 1.1
    x, y = np.meshgrid(g, -g)
    z = np.sqrt(np.maximum(0.0, 1.0 - x * x - y * y))
    N = np.stack([x, y, z], axis=-1)
    inside = x * x + y * y < 1.0
    imgs = np.clip(N @ L.T, 0, 1) * inside[..., None]
    return np.round(np.moveaxis(imgs, -1, 0) * 255).astype(np.uint8), np.column_stack([az, el])


def test_small_image_folder_end_to_end(tmp_path, sake, write_config):
    images, truth = _sphere_images(150)
    folder = _folder(tmp_path, images, "balls")
    np.save(folder / "truth.npy", truth)
    cfg = write_config({"data": {"images": str(folder)}, "dim": 2, "graph": {"k": 8}, "neighborhoods": {"K": 16}})
    res = sake("run", cfg, "-q")
    assert res.exit_code == 0, res.output
    with h5py.File(tmp_path / "run" / "embedding.h5", "r") as f:
        assert f["Z"].shape == (150, 2)
        names = [n.decode() for n in f["names"][()]]
        assert names == [f"im_{i:03d}.png" for i in range(150)]
        assert np.allclose(f["truth"][()], truth)
        assert f.attrs["affine_error"] < 0.2


def test_data_script_writes_h5_with_params(tmp_path):
    import importlib.util

    here = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    spec = importlib.util.spec_from_file_location(
        "make_synthetic", os.path.join(here, "data_scripts", "make_synthetic.py")
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    mod.main(["--out", str(tmp_path), "--only", "fig03_s_shape_hole", "fig04_spherical_cap"])
    with h5py.File(tmp_path / "fig03_s_shape_hole.h5", "r") as f:
        X, U = f["X"][()], f["U"][()]
        params = json.loads(f.attrs["params"])
        assert f.attrs["generator"] == "s_shape_hole" and params["hole_radius"] == 1.0
    X2, U2 = generators.s_shape_hole(**{k: v for k, v in params.items()})
    assert np.array_equal(X, X2) and np.array_equal(U, U2)
    with h5py.File(tmp_path / "fig04_spherical_cap.h5", "r") as f:
        assert f["geodesic"].shape == (f["X"].shape[0],) * 2 and f["faces"].shape[1] == 3
    ds = load_data({"path": str(tmp_path / "fig03_s_shape_hole.h5")})
    assert np.array_equal(ds.U, U)
