"""Deformation options checked in one place, the reusable Deformer, and frame sequences through `sake deform`."""

import math
import os

import numpy as np
import pytest

import sakecli
from sakecli.core.deform import inputs as deform_inputs
from sakecli.core.deform import steps as deform_steps
from sakecli.core.deform.mesh import bar_mesh, mesh_edges
from sakecli.core.deform.metrics import edge_length_change, section_roundness
from sakecli.io.mesh import read_geometry
from sakecli.params import DEFORM_DEFAULTS, DEFORM_PARAMS, DeformOptions
from sakecli.run.deform_config import SCHEMA, load_deform_config

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.fixture(scope="module")
def small_bar():
    return bar_mesh(segments=16)


def ends(V):
    return np.flatnonzero(V[:, 2] < 0.2), np.flatnonzero(V[:, 2] > 3.8)


def bend(V, bottom, top, angle):
    """Targets of a bend of the bar's top by ``angle`` degrees about y through (0, 0, 4)."""
    return np.vstack([V[bottom], deform_inputs.rigid_motion(V[top], (0, 1, 0), angle, (0, 0, 4), (0.02 * angle, 0, 0))])


# -- the options: one table, the same rules in the API and the config ---------------------------------


BAD_API = [
    ("w_c", math.nan, ValueError, "finite"),
    ("w_H", -1, ValueError, "greater than 0"),
    ("w_H", 0, ValueError, "greater than 0"),
    ("poles", -3, ValueError, "at least 0"),
    ("w_v", math.inf, ValueError, "finite"),
    ("seed", -1, ValueError, "at least 0"),
    ("tol", 0.0, ValueError, "greater than 0"),
    ("K", 3, ValueError, "at least 4"),
    ("refine", 2.5, TypeError, "integer"),
    ("w_H", "5", TypeError, "number"),
    ("poles", True, TypeError, "integer"),
    ("w_b", -0.5, ValueError, "at least 0"),
]


@pytest.mark.parametrize("name, value, error, message", BAD_API, ids=[f"{n}={v!r}" for n, v, _, _ in BAD_API])
def test_api_refuses_what_the_config_refuses(small_bar, name, value, error, message):
    V, F = small_bar
    H = np.r_[ends(V)]
    with pytest.raises(error, match=f"{name} must be .*{message}"):
        sakecli.deform(V, H, V[H], faces=F, **{name: value})
    with pytest.raises(error, match=f"{name} must be .*{message}"):
        sakecli.Deformer(V, H, faces=F, **{name: value})


@pytest.mark.parametrize("name, value, error, message", BAD_API, ids=[f"{n}={v!r}" for n, v, _, _ in BAD_API])
def test_config_refuses_the_same_values(sake, write_config, tmp_path, small_bar, name, value, error, message):
    V, F = small_bar
    np.save(tmp_path / "bar.npy", V)
    key = {p.name: p.key for p in DEFORM_PARAMS}[name]
    cfg = {"input": "bar.npy", "handles": [{"name": "bottom", "box": {"min": [-1, -1, -1], "max": [1, 1, 0.2]}}]}
    path = write_config(cfg)
    shown = {math.nan: ".nan", math.inf: ".inf"}.get(value, repr(value) if isinstance(value, str) else value)
    res = sake("deform", path, "--set", f"{key}={str(shown).lower() if isinstance(value, bool) else shown}")
    assert res.exit_code == 2, res.output
    assert "Error:" in res.output and f"'{key}'" in res.output and "Traceback" not in res.output
    assert not os.path.exists(tmp_path / "run")


def test_negative_seed_is_refused_before_anything_is_written(sake, write_config, tmp_path, small_bar):
    np.save(tmp_path / "bar.npy", small_bar[0])
    cfg = {
        "input": "bar.npy",
        "solve": {"seed": -1},
        "handles": [{"name": "bottom", "box": {"min": [-1, -1, -1], "max": [1, 1, 0.2]}}],
    }
    res = sake("deform", write_config(cfg))
    assert res.exit_code == 2
    assert "'solve.seed' must be at least 0, got -1" in res.output and "Traceback" not in res.output
    assert not os.path.exists(tmp_path / "run")


def test_option_rows_feed_the_config_schema_and_the_options():
    for param in DEFORM_PARAMS:
        section, _, name = param.key.rpartition(".")
        entry = (SCHEMA[section] if section else SCHEMA)[name]
        assert entry[1] == param.default and entry[2] == param.doc
    assert DeformOptions().values() == {p.key: p.default for p in DEFORM_PARAMS}
    assert DEFORM_DEFAULTS == {p.name: p.default for p in DEFORM_PARAMS}


# -- the Deformer ----------------------------------------------------------------------------------


def test_deform_is_one_spectral_update_of_a_deformer(small_bar):
    V, F = small_bar
    bottom, top = ends(V)
    H, T = np.r_[bottom, top], bend(V, bottom, top, 40)
    Z, info = sakecli.deform(V, H, T, faces=F, refine=5, return_info=True)
    d = sakecli.Deformer(V, H, faces=F, refine=5)
    assert np.array_equal(d.update(T, start="spectral"), Z)
    assert d.info["start"] == "spectral" and np.array_equal(d.info["spectral"], info["spectral"])


def test_deformer_frames_follow_the_targets_warm(small_bar):
    V, F = small_bar
    bottom, top = ends(V)
    H = np.r_[bottom, top]
    d = sakecli.Deformer(V, H, faces=F, refine=8)
    E = mesh_edges(F)
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    for k in range(1, 6):
        T = bend(V, bottom, top, 8 * k)
        Z = d.update(T)
        assert d.info["start"] == "previous"  # small steps: warm-started, no spectral solve
        assert np.linalg.norm(Z[H] - T, axis=1).max() <= 1e-9 * diag
    # as rigid as the single-pose chain with many more iterations
    ref = sakecli.deform(V, H, T, faces=F, refine=40)
    assert edge_length_change(V, Z, E) <= 1.05 * edge_length_change(V, ref, E)
    assert d.frames == 5


def test_deformer_defaults_are_the_animation_mode(small_bar):
    """refine left out: a Deformer refines every frame (ANIMATION_REFINE iterations) from the previous pose, as
    rigid as warm-started ARAP; sakecli.deform (one pose) keeps the spectral solution."""
    from sakecli.core.deform.deformer import ANIMATION_REFINE

    V, F = small_bar
    bottom, top = ends(V)
    H = np.r_[bottom, top]
    d = sakecli.Deformer(V, H, faces=F)
    assert d.options.refine == ANIMATION_REFINE > 0
    E = mesh_edges(F)
    for k in range(1, 5):
        Z = d.update(bend(V, bottom, top, 8 * k))
        assert d.info["start"] == "previous"
    T = bend(V, bottom, top, 32)
    spectral = sakecli.deform(V, H, T, faces=F)
    assert np.array_equal(spectral, sakecli.deform(V, H, T, faces=F, refine=0))
    assert edge_length_change(V, Z, E) < 0.8 * edge_length_change(V, spectral, E)


def test_deformer_jump_keeps_the_start_of_lower_energy_and_refuses_bad_targets(small_bar):
    from sakecli.core.deform.deformer import FROM_SCRATCH_REFINE

    V, F = small_bar
    bottom, top = ends(V)
    H = np.r_[bottom, top]
    d = sakecli.Deformer(V, H, faces=F, refine=3)
    Z = d.update(bend(V, bottom, top, 90))
    energies = d.info["start_energies"]
    assert d.info["start"] == min(energies, key=energies.get)
    assert d.info["iterations"] == 3 * FROM_SCRATCH_REFINE
    # the kept pose is the one that start gives on its own
    again = sakecli.Deformer(V, H, faces=F, refine=3 * FROM_SCRATCH_REFINE)
    assert np.allclose(again.update(bend(V, bottom, top, 90), start=d.info["start"]), Z)
    d.update(bend(V, bottom, top, 91))
    assert d.info["start"] == "previous" and d.info["iterations"] == 3
    with pytest.raises(ValueError, match="handle targets must be"):
        d.update(V[:3])
    with pytest.raises(ValueError, match="NaN"):
        d.update(np.full((H.size, 3), np.nan))
    with pytest.raises(ValueError, match="needs refine > 0"):
        sakecli.Deformer(V, H, faces=F, refine=0).update(V[H], start="previous")
    with pytest.raises(TypeError, match="unknown deformation option 'refin'"):
        sakecli.Deformer(V, H, faces=F, refin=3)


def test_deformer_continues_a_steady_motion_and_resumes_as_it_goes_on(small_bar):
    """A warm frame starts from the previous pose moved on by the share of its last change the handles repeat:
    all of it in a steady bend, none where the handles turn back; resume() goes on as the sequence would."""
    V, F = small_bar
    bottom, top = ends(V)
    H = np.r_[bottom, top]
    targets = [bend(V, bottom, top, a) for a in (6, 12, 18, 24, 18)]
    d = sakecli.Deformer(V, H, faces=F)
    poses, alphas = [], []
    for T in targets:
        d.update(T)
        poses.append(d.pose)
        alphas.append(d.info.get("extrapolation"))
    assert alphas[0] == 0.0  # from the rest shape: no change before it to go on with
    assert alphas[1:4] == pytest.approx([1.0, 1.0, 1.0], abs=0.01)  # steady steps of the top
    assert alphas[4] == 0.0  # the handles turn back
    again = sakecli.Deformer(V, H, faces=F)
    again.resume(poses[:3])
    assert np.array_equal(again.update(targets[3]), deform_steps.in_input_frame(d.rest, poses[3]))
    assert again.info["extrapolation"] == alphas[3]


def test_bending_term_keeps_the_bent_bar_round():
    # the shipped arc bend without poles: the surface energy alone flattens the tube further at every
    # iteration (0.70 -> 0.40 -> 0.11); with the bending term the section gets rounder instead
    from sakecli.run.deform_config import select_handles

    cfg = load_deform_config(os.path.join(ROOT, "configs", "fig13_bar_bend.yaml"))
    V, F = read_geometry(cfg["input"])
    H, T, _ = select_handles(V, cfg["handles"])
    zc = V[np.argmin(np.abs(V[:, 2] - 2.0)), 2]
    ring = np.flatnonzero((np.abs(V[:, 2] - zc) < 1e-9) & (np.linalg.norm(V[:, :2], axis=1) > 0.49))
    flat = [section_roundness(sakecli.deform(V, H, T, faces=F, refine=r)[ring]) for r in (0, 10, 30)]
    bent = [section_roundness(sakecli.deform(V, H, T, faces=F, refine=r, w_b=5.0)[ring]) for r in (0, 10, 30)]
    assert flat[2] < flat[1] < flat[0]
    assert bent[0] <= bent[1] <= bent[2]


# -- frames through `sake deform` ------------------------------------------------------------------


def frames_config(tmp_path, small_bar, angles=(10, 20, 30, 40, 50)):
    V, F = small_bar
    from sakecli.io.mesh import write_geometry

    write_geometry(str(tmp_path / "bar.off"), V, F)
    return {
        "input": "bar.off",
        "refine": 4,
        "handles": [
            {"name": "bottom", "box": {"min": [-1, -1, -1], "max": [1, 1, 0.2]}},
            {"name": "top", "box": {"min": [-1, -1, 3.8], "max": [1, 1, 5]}},
        ],
        "frames": {
            "keyframes": [{"top": {"motion": {"axis": [0, 1, 0], "angle": a, "center": [0, 0, 4]}}} for a in angles]
        },
    }


def test_cli_frames_rerun_and_change(sake, write_config, tmp_path, small_bar):
    from sakecli.io.hdf5 import read_artifact

    cfg = frames_config(tmp_path, small_bar)
    res = sake("deform", write_config(cfg), "-q")
    assert res.exit_code == 0, res.output
    files = [tmp_path / "run" / "frames" / f"deformed_{f:04d}.off" for f in range(1, 6)]
    assert all(p.exists() for p in files)
    art = read_artifact(str(tmp_path / "run" / "deform.h5"), "deform")
    assert art.attrs["n_frames"] == 5 and art.attrs["frames_ran"] == 5
    assert art["frame_positions"].shape == (5, len(small_bar[0]), 3)
    assert art["frame_residual"].max() <= 1e-9
    for f, p in enumerate(files):
        assert np.abs(read_geometry(str(p))[0] - art["frame_positions"][f]).max() < 1e-6
    stamps = [p.stat().st_mtime_ns for p in files]
    # a rerun skips everything and writes nothing
    res = sake("deform", write_config(cfg))
    assert res.exit_code == 0 and "ran" not in res.output.replace("frames", "")
    assert [p.stat().st_mtime_ns for p in files] == stamps
    # a changed keyframe 4: frames 1-3 are reused, 4 and 5 (which starts from 4) are computed again
    cfg["frames"]["keyframes"][3]["top"]["motion"]["angle"] = 45
    res = sake("deform", write_config(cfg))
    assert res.exit_code == 0, res.output
    assert "2 computed, 3 reused" in res.output
    assert "deform_neighborhoods  skipped" in res.output and "deform_spectral" not in res.output
    assert [p.stat().st_mtime_ns for p in files[:3]] == stamps[:3]
    new = read_artifact(str(tmp_path / "run" / "deform.h5"), "deform")
    assert np.array_equal(new["frame_positions"][:3], art["frame_positions"][:3])
    assert not np.array_equal(new["frame_positions"][3], art["frame_positions"][3])
    # back to the first keyframe 4: frames 4 and 5, resumed from the stored frame 3, are the first run's
    cfg["frames"]["keyframes"][3]["top"]["motion"]["angle"] = 40
    assert "2 computed, 3 reused" in sake("deform", write_config(cfg)).output
    again = read_artifact(str(tmp_path / "run" / "deform.h5"), "deform")
    assert np.array_equal(again["frame_positions"], art["frame_positions"])


def test_cli_frames_solve_no_single_pose(sake, write_config, tmp_path, small_bar, monkeypatch):
    """A frames config does not solve the pose of ``handles``, which nothing uses: no deform_spectral step or
    deform_spectral.h5, no spectral solve or refinement besides the frames' own updates (counted), and the
    mesh_out file and deform.h5's pose are the last frame's."""
    from sakecli.core.deform import refine
    from sakecli.io.hdf5 import read_artifact

    calls = {"spectral": 0, "refine": 0}
    spectral, run = deform_steps.deform_spectral, refine.Refiner.run

    def counted_spectral(*args, **kwargs):
        calls["spectral"] += 1
        return spectral(*args, **kwargs)

    def counted_run(self, *args, **kwargs):
        calls["refine"] += 1
        return run(self, *args, **kwargs)

    monkeypatch.setattr(deform_steps, "deform_spectral", counted_spectral)
    monkeypatch.setattr(refine.Refiner, "run", counted_run)
    cfg = frames_config(tmp_path, small_bar)  # five frames, steps of 10 degrees: every frame warm-started
    res = sake("deform", write_config(cfg))
    assert res.exit_code == 0, res.output
    assert "deform_spectral" not in res.output and not (tmp_path / "run" / "deform_spectral.h5").exists()
    assert calls == {"spectral": 0, "refine": 5}
    art = read_artifact(str(tmp_path / "run" / "deform.h5"), "deform")
    assert list(art["frame_start"]) == [0] * 5
    assert np.array_equal(art["positions"], art["frame_positions"][-1])
    assert np.array_equal(art["handle_targets"], art["frame_targets"][-1])
    assert "eigenvalues" not in art.datasets and art.attrs["eigensolver_iterations"] == 0
    mesh = read_geometry(str(tmp_path / "run" / "deformed.off"))[0]
    assert np.abs(mesh - art["frame_positions"][-1]).max() < 1e-6


def test_cli_a_users_mesh_at_a_written_name_is_refused_on_a_rerun(sake, write_config, tmp_path, small_bar):
    """A file is the deform step's own only with the digest deform.h5 records for its name: a valid mesh of the
    user's put at a frame's or the deformed mesh's name is refused (exit 2) when the step would run again and
    write there, and stays as it was; the step's own files are replaced as before."""
    import shutil

    cfg = frames_config(tmp_path, small_bar)
    assert sake("deform", write_config(cfg), "-q").exit_code == 0
    run = tmp_path / "run"
    for name in ("frames/deformed_0002.off", "deformed.off"):
        planted = run / name
        shutil.copyfile(run / "frames" / "deformed_0001.off", planted)  # a mesh, at a name deform.h5 records
        mine = planted.read_bytes()
        cfg["refine"] = 4  # every frame is computed again
        res = sake("deform", write_config(cfg))
        assert res.exit_code == 2 and "was not written by `sake deform`" in res.output, res.output
        assert planted.read_bytes() == mine
        planted.unlink()
    res = sake("deform", write_config(cfg), "-q")
    assert res.exit_code == 0, res.output
    cfg["refine"] = 5
    assert sake("deform", write_config(cfg), "-q").exit_code == 0  # its own files, replaced


def test_cli_frames_interpolated_count(sake, write_config, tmp_path, small_bar):
    from sakecli.io.hdf5 import read_artifact

    cfg = frames_config(tmp_path, small_bar, angles=(60,))
    cfg["frames"]["count"] = 3
    assert sake("deform", write_config(cfg), "-q").exit_code == 0
    art = read_artifact(str(tmp_path / "run" / "deform.h5"), "deform")
    V = small_bar[0]
    top = np.flatnonzero(V[:, 2] >= 3.8)
    H = art["handle_indices"]
    for f, angle in enumerate((20, 40, 60)):
        expect = deform_inputs.rigid_motion(V[top], (0, 1, 0), angle, (0, 0, 4))
        got = art["frame_targets"][f][np.isin(H, top)]
        assert np.allclose(got, expect, atol=1e-12)


@pytest.mark.parametrize(
    "frames, message",
    [
        ({"keyframes": []}, "'frames.keyframes' must be a list of 1 to"),
        ({"keyframes": [{"nose": {"motion": {"angle": 3}}}]}, "names handle group 'nose'"),
        ({"keyframes": [{"top": {"motion": {"angle": 3}, "targets_file": "t.npy"}}]}, "give one way of placing"),
        ({"keyframes": [{"top": {"targets": [[0, 0, 0]]}}]}, "explicit targets need an index selection"),
        ({"count": 0, "keyframes": [{"top": {"motion": {"angle": 3}}}]}, "'frames.count' must be an integer"),
        ({"cuont": 3, "keyframes": [{"top": {"motion": {"angle": 3}}}]}, "unknown config key 'frames.cuont'"),
        ({"keyframes": [{"top": {"motion": {"angle": ".nan"}}}]}, "motion.angle must be a finite number"),
    ],
)
def test_cli_bad_frames_exit_2(sake, write_config, tmp_path, small_bar, frames, message):
    cfg = frames_config(tmp_path, small_bar)
    cfg["frames"] = frames
    res = sake("deform", write_config(cfg))
    assert res.exit_code == 2
    assert "Error:" in res.output and message in res.output and "Traceback" not in res.output
    assert not os.path.exists(tmp_path / "run")


def test_cli_fewer_then_more_frames(sake, write_config, tmp_path, small_bar):
    # frames of a longer earlier sequence stay (sakecli removes no result) and may be replaced later
    cfg = frames_config(tmp_path, small_bar, angles=(10, 20, 30))
    assert sake("deform", write_config(cfg), "-q").exit_code == 0
    cfg["frames"]["keyframes"] = cfg["frames"]["keyframes"][:1]
    assert sake("deform", write_config(cfg), "-q").exit_code == 0
    assert (tmp_path / "run" / "frames" / "deformed_0003.off").exists()
    cfg["frames"]["keyframes"] = frames_config(tmp_path, small_bar, angles=(10, 20, 35))["frames"]["keyframes"]
    res = sake("deform", write_config(cfg))
    assert res.exit_code == 0, res.output
    assert "2 computed, 1 reused" in res.output


def test_cli_frames_never_overwrite_a_foreign_file(sake, write_config, tmp_path, small_bar):
    cfg = frames_config(tmp_path, small_bar)
    (tmp_path / "run" / "frames").mkdir(parents=True)
    (tmp_path / "run" / "frames" / "deformed_0002.off").write_text("mine")
    res = sake("deform", write_config(cfg))
    assert res.exit_code == 2 and "was not written by `sake deform`" in res.output
    assert (tmp_path / "run" / "frames" / "deformed_0002.off").read_text() == "mine"


# -- any weights: a pose or a clear refusal, never a crash --------------------------------------------------

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

ODD_NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-5, 50),
    st.sampled_from([0, 0.0, -0.0, 1e-300, 1e300, True, None, "1", [1]]),
)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(w_H=ODD_NUMBERS, w_c=ODD_NUMBERS, w_v=ODD_NUMBERS, w_b=ODD_NUMBERS, poles=ODD_NUMBERS, K=ODD_NUMBERS)
def test_property_deform_api_deforms_or_refuses_clearly(small_bar, w_H, w_c, w_v, w_b, poles, K):
    V, F = small_bar
    bottom, top = ends(V)
    H = np.r_[bottom, top]
    T = bend(V, bottom, top, 30)
    kwargs = {
        name: value
        for name, value in dict(w_H=w_H, w_c=w_c, w_v=w_v, w_b=w_b, poles=poles, K=K).items()
        if value is not None
    }
    try:
        P = sakecli.deform(V, H, T, faces=F, **kwargs)
    except (ValueError, TypeError) as exc:  # the documented refusals: they name the option
        assert any(name in str(exc) for name in kwargs), str(exc)
        return
    assert P.shape == V.shape and np.isfinite(P).all()


def test_sequence_with_poles_keeps_volume_at_every_frame():
    """A bar bent along its arc to 90 degrees in 15 frames by a default Deformer with 20 inside poles: the
    enclosed volume stays within 1% of the rest volume at every frame (measured -0.67% at worst; without
    poles the surface refinement loses 6.5% by the last frame)."""
    from sakecli.core.deform.metrics import mesh_volume

    V, F = bar_mesh(segments=24)
    bottom, top = ends(V)
    H = np.r_[bottom, top]
    v0 = mesh_volume(V, F)
    d = sakecli.Deformer(V, H, faces=F, poles=20)
    volumes = []
    for k in range(1, 16):
        a = np.deg2rad(6.0 * k)
        r = 4.0 / a  # the arc of the bar's length turning a: the top's centre at its end, facing along it
        end = np.array([r * (1 - np.cos(a)), 0.0, r * np.sin(a)])
        T = np.vstack(
            [V[bottom], deform_inputs.rigid_motion(V[top], (0, 1, 0), np.rad2deg(a), (0, 0, 4), end - [0, 0, 4])]
        )
        volumes.append(mesh_volume(d.update(T), F) / v0 - 1.0)
        assert d.info["start"] == "previous"
    assert np.max(np.abs(volumes)) <= 0.01, np.round(volumes, 4)
    assert np.min(volumes) < -0.002  # the measure is not idle: the bend does change the volume a little
