"""`sake deform` and `sakecli.deform`: spectral as-rigid-as-possible editing (paper §4)."""

import os
import time

import numpy as np
import pytest

import sakecli
from sakecli.core.deform import inputs as deform_inputs
from sakecli.core.deform import steps as deform_steps
from sakecli.core.deform.mesh import bar_mesh, mesh_edges, point_normals, vertex_normals
from sakecli.core.deform.metrics import edge_length_change, mesh_volume, section_roundness
from sakecli.core.deform.neighborhoods import MAX_ALL_HANDLES, handle_neighborhoods
from sakecli.core.deform.poles import inside_poles, winding_numbers
from sakecli.core.deform.refine import best_rotations
from sakecli.errors import DataError
from sakecli.io.hdf5 import read_artifact
from sakecli.io.mesh import read_geometry, write_geometry

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
MESHES = os.path.join(ROOT, "data", "meshes")
ARC_RADIUS = 4 / (2 * np.pi / 3)
ARC_END = np.array([ARC_RADIUS * (1 - np.cos(2 * np.pi / 3)), 0.0, ARC_RADIUS * np.sin(2 * np.pi / 3)])


@pytest.fixture(scope="module")
def small_bar():
    return bar_mesh(segments=16)


@pytest.fixture(scope="module")
def bar():
    return read_geometry(os.path.join(MESHES, "bar.off"))


def ends(V):
    return np.flatnonzero(V[:, 2] < 0.2), np.flatnonzero(V[:, 2] > 3.8)


def arc_bend(V):
    bottom, top = ends(V)
    H = np.r_[bottom, top]
    T = V[H].copy()
    T[bottom.size :] = deform_inputs.rigid_motion(V[top], (0, 1, 0), 120, (0, 0, 4), ARC_END - [0, 0, 4])
    return H, T


def twist(V):
    bottom, top = ends(V)
    H = np.r_[bottom, top]
    T = V[H].copy()
    T[bottom.size :] = deform_inputs.rigid_motion(V[top], (0, 0, 1), 90, (0, 0, 4))
    return H, T


def mid_ring(V):
    zc = V[np.argmin(np.abs(V[:, 2] - 2.0)), 2]
    return np.flatnonzero((np.abs(V[:, 2] - zc) < 1e-9) & (np.linalg.norm(V[:, :2], axis=1) > 0.49))


def diag(V):
    return float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))


# -- the API ------------------------------------------------------------------


def test_api_is_exported(small_bar):
    V, F = small_bar
    H = np.r_[ends(V)]
    Z = sakecli.deform(V, H, V[H], faces=F)
    assert Z.shape == V.shape


@pytest.mark.parametrize("kind", ["knn", "rings", "points"])
def test_identity_reproduces_input(small_bar, kind):
    V, F = small_bar
    H = np.r_[ends(V)]
    kw = {"faces": F, "rings": 2} if kind == "rings" else {"faces": F} if kind == "knn" else {}
    Z = sakecli.deform(V, H, V[H], **kw)
    assert np.abs(Z - V).max() <= 1e-8


def test_rigid_motion_reproduced(small_bar):
    V, F = small_bar
    H = np.r_[ends(V)]
    moved = deform_inputs.rigid_motion(V, (1, 2, 3), 40, (0, 0, 2), (1, -2, 0.5))
    Z = sakecli.deform(V, H, moved[H], faces=F)
    assert np.abs(Z - moved).max() <= 1e-6


@pytest.mark.parametrize("motion", [arc_bend, twist])
def test_bar_handle_error(bar, motion):
    V, F = bar
    H, T = motion(V)
    Z, info = sakecli.deform(V, H, T, faces=F, return_info=True)
    err = np.linalg.norm(Z[H] - T, axis=1).max() / diag(V)
    assert err <= 1e-3
    assert np.allclose(info["handle_residual"], np.linalg.norm(Z[H] - T, axis=1) / diag(V))
    assert info["eigenvalues"].shape == (4,)


def test_bunny_two_groups_handle_error():
    V, F = read_geometry(os.path.join(MESHES, "bunny10k.obj"))
    base = np.flatnonzero(V[:, 1] < -0.47)
    ears = np.flatnonzero((V[:, 1] > 0.38) & (V[:, 0] < 0.1))
    H = np.r_[base, ears]
    T = np.vstack([V[base], deform_inputs.rigid_motion(V[ears], (0, 0, 1), -30, (-0.1, 0.25, 0))])
    Z = sakecli.deform(V, H, T, faces=F)
    assert np.linalg.norm(Z[H] - T, axis=1).max() / diag(V) <= 1e-3


@pytest.mark.slow
def test_bunny_speed():
    V, F = read_geometry(os.path.join(MESHES, "bunny10k.obj"))
    base = np.flatnonzero(V[:, 1] < -0.47)
    ears = np.flatnonzero((V[:, 1] > 0.38) & (V[:, 0] < 0.1))
    H = np.r_[base, ears]
    T = np.vstack([V[base], deform_inputs.rigid_motion(V[ears], (0, 0, 1), -30, (-0.1, 0.25, 0))])
    sakecli.deform(V, H, T, faces=F)  # warm-up (numba cache, imports)
    best = np.inf
    for _ in range(5):  # best of 5: the machine may be shared
        _, info = sakecli.deform(V, H, T, faces=F, return_info=True)
        t = info["timings"]
        best = min(best, t["build"] + t["factor"] + t["eigensolve"])
    assert best <= 0.5


def test_arc_bend_with_poles_keeps_volume_and_section(bar):
    V, F = bar
    H, T = arc_bend(V)
    Z, info = sakecli.deform(V, H, T, faces=F, poles=20, refine=20, return_info=True)
    assert info["n_poles"] == 20
    # the poles sit on the axis segment of the bar's medial axis
    assert np.all(np.linalg.norm(info["rest_poles"][:, :2], axis=1) < 0.05)
    assert abs(mesh_volume(Z, F) / mesh_volume(V, F) - 1) <= 0.05
    assert section_roundness(Z[mid_ring(V)]) >= 0.9
    assert np.linalg.norm(Z[H] - T, axis=1).max() / diag(V) <= 1e-3


def test_point_set_poles(bar):
    # no faces: normals are estimated and oriented, the inside test uses them
    V, F = bar
    H, T = arc_bend(V)
    Z, info = sakecli.deform(V, H, T, poles=20, refine=20, return_info=True)
    assert info["n_poles"] == 20
    assert np.all(np.linalg.norm(info["rest_poles"][:, :2], axis=1) < 0.05)
    assert abs(mesh_volume(Z, F) / mesh_volume(V, F) - 1) <= 0.05
    assert section_roundness(Z[mid_ring(V)]) >= 0.9


def test_point_normals_are_outward():
    V, F = read_geometry(os.path.join(MESHES, "bunny10k.obj"))
    agree = np.einsum("nk,nk->n", point_normals(V), vertex_normals(V, F))
    assert np.mean(agree > 0.5) > 0.99


def test_poles_on_another_shape():
    V, F = read_geometry(os.path.join(MESHES, "bunny10k.obj"))
    Xn = (V - V.mean(axis=0)) / diag(V)
    P, R, contacts = inside_poles(Xn, vertex_normals(Xn, F), 15, faces=F)
    assert len(P) == 15
    assert np.all(winding_numbers(P, Xn, F) > 0.5)
    # each pole's contacts lie on its medial ball
    for p, r, c in zip(P, R, contacts):
        dist = np.linalg.norm(Xn[c] - p, axis=1)
        assert dist.min() >= r * (1 - 1e-4) and dist.max() <= r * 1.1 + 1e-9


def test_refine_makes_edges_more_rigid(bar):
    V, F = bar
    H, T = arc_bend(V)
    E = mesh_edges(F)
    spectral = sakecli.deform(V, H, T, faces=F)
    refined = sakecli.deform(V, H, T, faces=F, refine=20)
    assert edge_length_change(V, refined, E) < 0.8 * edge_length_change(V, spectral, E)
    assert np.abs(refined[H] - T).max() <= 1e-9


@pytest.mark.slow
def test_refine_against_libigl_arap(bar):
    igl = pytest.importorskip("igl")
    V, F = bar
    H, T = arc_bend(V)
    E = mesh_edges(F)
    t0 = time.perf_counter()
    data = igl.ARAPData()
    data.max_iter = 200
    igl.arap_precomputation(V, F, 3, H.astype(np.int32), data)
    U = igl.arap_solve(T, data, V.copy())
    t_arap = time.perf_counter() - t0
    sakecli.deform(V, H, T, faces=F, refine=1)
    t0 = time.perf_counter()
    Z = sakecli.deform(V, H, T, faces=F, refine=50)
    t_sake = time.perf_counter() - t0
    assert edge_length_change(V, Z, E) <= 1.1 * edge_length_change(V, U, E)
    assert t_sake < t_arap


def test_best_rotations_match_svd():
    rng = np.random.default_rng(1)
    S = rng.standard_normal((200, 3, 3))
    S[0] = 0.0
    S[1] = np.diag([1.0, 1.0, 0.0])
    R = best_rotations(S)
    assert np.allclose(np.swapaxes(R, 1, 2) @ R, np.eye(3), atol=1e-9)
    assert np.allclose(np.linalg.det(R), 1.0)
    U, _, Vt = np.linalg.svd(S[2:])
    ref = np.swapaxes(Vt, 1, 2) @ np.swapaxes(U, 1, 2)
    flip = np.linalg.det(ref) < 0
    U[flip, :, 2] *= -1
    ref[flip] = np.swapaxes(Vt[flip], 1, 2) @ np.swapaxes(U[flip], 1, 2)
    assert np.allclose(R[2:], ref, atol=1e-8)
    # flat neighbourhoods (rank 2 and nearly so) and reflections: the Jacobi fallback's tr(R S) is the largest
    flat = rng.standard_normal((100, 3, 2)) @ rng.standard_normal((100, 2, 3))
    flat[50:] += 1e-7 * rng.standard_normal((50, 3, 3))
    flat[::3] *= -1.0
    R = best_rotations(flat)
    assert np.allclose(np.linalg.det(R), 1.0) and np.allclose(np.swapaxes(R, 1, 2) @ R, np.eye(3), atol=1e-9)
    U, sv, Vt = np.linalg.svd(flat)
    d = np.sign(np.linalg.det(np.swapaxes(Vt, 1, 2) @ np.swapaxes(U, 1, 2)))
    best = sv[:, 0] + sv[:, 1] + d * sv[:, 2]
    assert np.allclose(np.einsum("cij,cji->c", R, flat), best, atol=1e-8)


def test_clustered_handles_stay_tied(bar):
    # many handles in two rigid clusters: the far anchors must tie the clusters together
    V, F = bar
    H, T = twist(V)
    assert H.size > MAX_ALL_HANDLES
    nbs = handle_neighborhoods(V[H])
    bottom = V[H][:, 2] < 2
    assert all(np.any(bottom[nb[1:]] != bottom[nb[0]]) for nb in nbs)


# -- bad input, API -------------------------------------------------------------


def test_api_errors(small_bar):
    V, F = small_bar
    H = np.r_[ends(V)]
    with pytest.raises(DataError, match="out of range"):
        sakecli.deform(V, np.r_[H, len(V)], np.vstack([V[H], [0, 0, 0]]))
    bad = V.copy()
    bad[3, 1] = np.nan
    with pytest.raises(DataError, match="NaN"):
        sakecli.deform(bad, H, V[H])
    with pytest.raises(DataError, match="too few"):
        sakecli.deform(V, H[:4], V[H[:4]])
    flat = np.flatnonzero(V[:, 2] == 0)
    with pytest.raises(DataError, match="plane"):
        sakecli.deform(V, flat, V[flat])
    with pytest.raises(DataError, match="triangles"):
        sakecli.deform(V, H, V[H], faces=np.zeros((3, 4), int))
    with pytest.raises(DataError, match="out of range"):
        sakecli.deform(V, H, V[H], faces=np.array([[0, 1, len(V)]]))


# the deform config's words for each bad value (sakecli/run/deform.py): the API says the same
BAD_VALUES = [
    ("targets", lambda T: T * 1e300, "coordinates must be at most"),
    ("targets", lambda T: T + 1j, "must be real numbers, got complex"),
    ("targets", lambda T: T.astype(object), "must be real numbers, got dtype object"),
    ("targets", lambda T: np.where(T > 0, np.inf, T), "NaN or infinite"),
    ("vertices", lambda V: V * 1e300, "coordinates must be at most"),
    ("vertices", lambda V: V + 0j, "must be real numbers, got complex"),
    ("vertices", lambda V: V.astype(str), "must be real numbers, got dtype <U"),
]


@pytest.mark.parametrize("what, spoil, message", BAD_VALUES, ids=[f"{w}-{m[:24]}" for w, _, m in BAD_VALUES])
def test_api_refuses_overflowing_complex_and_object_values(small_bar, what, spoil, message):
    """Overflowing targets ended in a numba SystemError, huge vertices in scipy's "array must not contain
    infs or NaNs", complex targets lost their imaginary part silently: each is a DataError naming the input."""
    V, F = small_bar
    H = np.r_[ends(V)]
    T = V[H].copy()
    V_in, T_in = (V, spoil(T)) if what == "targets" else (spoil(V), T)
    label = "handle targets" if what == "targets" else "vertices"
    with pytest.raises(DataError, match=f"{label} (must be|reach|contain)") as err:
        sakecli.deform(V_in, H, T_in, faces=F, refine=2)
    assert message in str(err.value)
    if what == "targets":
        deformer = sakecli.Deformer(V, H, faces=F, refine=2)
        deformer.update(T)
        with pytest.raises(DataError, match=message.replace("(", r"\(")):
            deformer.update(T_in)
        assert deformer.frames == 1  # the refused update changed nothing
    else:
        with pytest.raises(DataError, match=message):
            sakecli.Deformer(V_in, H, faces=F)


@pytest.mark.parametrize("offset", [0.0, 0.01], ids=["coincident", "near"])
def test_unused_vertices_of_a_mesh_follow_their_neighbours(small_bar, offset):
    """50 vertices that no face uses, at one point beside vertex 40: the refinement ("Factor is exactly
    singular": they had no mesh edge) ties them to their nearest neighbours, so they move with vertex 40."""
    V, F = small_bar
    bottom, top = ends(V)
    H = np.r_[bottom, top]
    T = np.vstack([V[bottom], V[top] + [0.3, 0.0, 0.0]])
    V2 = np.vstack([V, np.tile(V[40] + [offset, 0.0, 0.0], (50, 1))])
    Z = sakecli.deform(V2, H, T, faces=F, refine=5)
    assert np.isfinite(Z).all()
    moved = np.linalg.norm(Z[len(V) :] - Z[40], axis=1)
    assert moved.max() <= offset + 0.01  # the stray points kept their place beside vertex 40
    assert np.linalg.norm(Z[40] - V[40]) > 0.02  # which moved with the bar
    deformer = sakecli.Deformer(V2, H, faces=F, refine=5)
    deformer.update(T)
    assert np.isfinite(deformer.update(T + [0.01, 0.0, 0.0])).all()


def test_disconnected_neighborhoods_refused(small_bar):
    V, F = small_bar
    far = V + [10, 0, 0]
    both = np.vstack([V, far])
    H = np.r_[ends(V)]
    with pytest.raises(DataError, match="pieces"):
        sakecli.deform(both, np.r_[H, H + len(V)], both[np.r_[H, H + len(V)]])


# -- the command ---------------------------------------------------------------


def bar_config(path, **extra):
    cfg = {
        "input": str(path),
        "neighborhoods": {"K": 12},
        "handles": [
            {"name": "bottom", "box": {"min": [-1, -1, -1], "max": [1, 1, 0.1]}},
            {
                "name": "top",
                "box": {"min": [-1, -1, 3.9], "max": [1, 1, 5]},
                "motion": {"axis": [0, 0, 1], "angle": 30, "center": [0, 0, 4], "translate": [0.1, 0, 0]},
            },
        ],
    }
    cfg.update(extra)
    return cfg


@pytest.fixture
def bar_file(tmp_path, small_bar):
    path = tmp_path / "bar.off"
    write_geometry(str(path), *small_bar)
    return path


def test_cli_deform_writes_artifact_and_mesh(sake, write_config, tmp_path, bar_file):
    V, F = read_geometry(str(bar_file))
    cfg = write_config(bar_config(bar_file))
    result = sake("deform", cfg, "-q")
    assert result.exit_code == 0, result.output
    assert "handle error" in result.output
    art = read_artifact(str(tmp_path / "run" / "deform.h5"), "deform")
    assert art.stage == "deform"
    for name in ("positions", "handle_residual", "group_residual", "eigenvalues", "handle_indices"):
        assert name in art.datasets
    assert set(art.attrs["timings"]) >= {"build", "factor", "eigensolve"}
    Vd, Fd = read_geometry(str(tmp_path / "run" / "deformed.off"))
    assert np.array_equal(Fd, F)
    assert np.abs(Vd - art["positions"]).max() < 1e-6
    # the same as the library call
    bottom, top = np.flatnonzero(V[:, 2] <= 0.1), np.flatnonzero(V[:, 2] >= 3.9)
    H = np.r_[bottom, top]
    T = np.vstack([V[bottom], deform_inputs.rigid_motion(V[top], (0, 0, 1), 30, (0, 0, 4), (0.1, 0, 0))])
    assert np.array_equal(np.sort(art["handle_indices"]), np.sort(H))
    Z = sakecli.deform(V, H, T, faces=F, K=12)
    assert np.abs(Z - art["positions"]).max() < 1e-8


def test_a_failing_deform_run_puts_back_the_artifacts_and_the_mesh_it_replaced(
    sake, write_config, tmp_path, bar_file, monkeypatch
):
    from sakecli.errors import SolverError

    assert sake("deform", write_config(bar_config(bar_file)), "-q").exit_code == 0
    run = tmp_path / "run"
    before = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file() and not p.name.startswith(".")}
    real = deform_steps.deform_refine
    calls = []

    def fails_after_writing(*a, **k):
        calls.append(1)
        raise SolverError("the refinement failed")

    monkeypatch.setattr(deform_steps, "deform_refine", fails_after_writing)
    changed = bar_config(bar_file, neighborhoods={"K": 14})  # every step reruns; the first two are rewritten
    res = sake("deform", write_config(changed), "-q")
    assert res.exit_code == 2 and "the refinement failed" in res.output and calls
    after = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file() and not p.name.startswith(".")}
    assert after == before
    monkeypatch.setattr(deform_steps, "deform_refine", real)


def test_cli_point_set_and_indices(sake, write_config, tmp_path, small_bar):
    V, _ = small_bar
    np.save(tmp_path / "points.npy", V)
    bottom, top = ends(V)
    np.save(tmp_path / "top.npy", top)
    targets = V[top] + [0.0, 0.2, 0.0]
    np.save(tmp_path / "top_targets.npy", targets)
    cfg = write_config(
        {
            "input": str(tmp_path / "points.npy"),
            "mesh_out": "out.npy",
            "handles": [
                {"name": "bottom", "indices": bottom.tolist()},
                {
                    "name": "top",
                    "indices_file": str(tmp_path / "top.npy"),
                    "targets_file": str(tmp_path / "top_targets.npy"),
                },
            ],
        }
    )
    result = sake("deform", cfg, "-q")
    assert result.exit_code == 0, result.output
    Z = np.load(tmp_path / "run" / "out.npy")
    assert np.abs(Z[top] - targets).max() / diag(V) <= 1e-3


def _quad_off(path, V, F):
    lines = ["OFF", f"{len(V)} {len(F)} 0"] + [" ".join(map(str, v)) for v in V]
    lines += [f"{len(f)} " + " ".join(map(str, f)) for f in F]
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize(
    "case, message",
    [
        ("quad", "4 corners"),
        ("face_range", "out of range"),
        ("nan", "NaN"),
        ("empty_region", "selects no vertex"),
        ("handle_range", "out of range"),
        ("overlap", "both hold vertex"),
        ("unknown_key", "unknown config key"),
        ("missing_input", "does not exist"),
    ],
)
def test_cli_bad_input_exit_2(sake, write_config, tmp_path, small_bar, bar_file, case, message):
    V, F = small_bar
    cfg = bar_config(bar_file)
    if case == "quad":
        _quad_off(tmp_path / "quad.off", V, [list(F[0]) + [int(F[1][2])]] + [list(f) for f in F[1:]])
        cfg["input"] = str(tmp_path / "quad.off")
    elif case == "face_range":
        _quad_off(tmp_path / "range.off", V, [[0, 1, len(V) + 5]] + [list(f) for f in F[1:]])
        cfg["input"] = str(tmp_path / "range.off")
    elif case == "nan":
        bad = V.copy()
        bad[7] = np.nan
        _quad_off(tmp_path / "nan.off", bad.tolist(), [list(f) for f in F])
        cfg["input"] = str(tmp_path / "nan.off")
    elif case == "empty_region":
        cfg["handles"][1]["box"] = {"min": [5, 5, 5], "max": [6, 6, 6]}
    elif case == "handle_range":
        cfg["handles"][1] = {"name": "top", "indices": [0, 1, len(V) + 3]}
    elif case == "overlap":
        cfg["handles"][1]["box"] = {"min": [-1, -1, -1], "max": [1, 1, 5]}
    elif case == "unknown_key":
        cfg["pols"] = 3
    elif case == "missing_input":
        cfg["input"] = str(tmp_path / "nothing.obj")
    result = sake("deform", write_config(cfg), "-q")
    assert result.exit_code == 2
    assert "Error:" in result.output and message in result.output
    assert "Traceback" not in result.output


def test_mesh_io_roundtrip(tmp_path, small_bar):
    V, F = small_bar
    for ext in (".off", ".obj", ".ply"):
        path = str(tmp_path / f"m{ext}")
        write_geometry(path, V, F)
        V2, F2 = read_geometry(path)
        assert np.array_equal(F2, F)
        assert np.abs(V2 - V).max() < 1e-6
    write_geometry(str(tmp_path / "p.ply"), V)
    P, none = read_geometry(str(tmp_path / "p.ply"))
    assert none is None and P.shape == V.shape


def test_shipped_configs_validate():
    from sakecli.run.deform_config import load_deform_config

    for name in (
        "fig13_bar_bend",
        "fig13_bar_twist",
        "fig14_bunny",
        "fig14_armadillo",
        "fig14_camel",
        "fig13_bar_bend_frames",
    ):
        cfg = load_deform_config(os.path.join(ROOT, "configs", f"{name}.yaml"))
        assert cfg["handles"]
