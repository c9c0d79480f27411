"""Deformation options checked in one place, the reusable Deformer, and frame sequences through `sake deform`."""

import math
import os

import numpy as np
import pytest

import sakecli
from sakecli.core import deform as core
from sakecli.core.deform_metrics import edge_length_change, section_roundness
from sakecli.core.deform_options import OPTIONS
from sakecli.core.mesh import bar_mesh, mesh_edges
from sakecli.deform_stage import SCHEMA, load_deform_config
from sakecli.mesh_io import read_geometry

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def small_bar():
    return bar_mesh(segments=16)


def ends(V):
    return np.flatnonzero(V[:, 2] < 0.2), np.flatnonzero(V[:, 2] > 3.8)


def bend(V, bottom, top, angle):
    """Targets of a bend of the bar's top by ``angle`` degrees about y through (0, 0, 4)."""
    return np.vstack([V[bottom], core.rigid_motion(V[top], (0, 1, 0), angle, (0, 0, 4), (0.02 * angle, 0, 0))])


# -- the options: one table, the same rules in the API and the config ---------------------------------


BAD_API = [("w_c", math.nan, ValueError, "finite"), ("w_H", -1, ValueError, "greater than 0"),
           ("w_H", 0, ValueError, "greater than 0"), ("poles", -3, ValueError, "at least 0"),
           ("w_v", math.inf, ValueError, "finite"), ("seed", -1, ValueError, "at least 0"),
           ("tol", 0.0, ValueError, "greater than 0"), ("K", 3, ValueError, "at least 4"),
           ("refine", 2.5, TypeError, "integer"), ("w_H", "5", TypeError, "number"),
           ("poles", True, TypeError, "integer"), ("w_b", -0.5, ValueError, "at least 0")]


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
    key = {o.name: o.key for o in OPTIONS}[name]
    cfg = {"input": "bar.npy", "handles": [{"name": "bottom", "box": {"min": [-1, -1, -1], "max": [1, 1, 0.2]}}]}
    path = write_config(cfg)
    shown = {math.nan: ".nan", math.inf: ".inf"}.get(value, repr(value) if isinstance(value, str) else value)
    res = sake("deform", path, "--set", f"{key}={str(shown).lower() if isinstance(value, bool) else shown}")
    assert res.exit_code == 2, res.output
    assert "Error:" in res.output and f"'{key}'" in res.output and "Traceback" not in res.output
    assert not os.path.exists(tmp_path / "run")


def test_negative_seed_is_refused_before_anything_is_written(sake, write_config, tmp_path, small_bar):
    np.save(tmp_path / "bar.npy", small_bar[0])
    cfg = {"input": "bar.npy", "solve": {"seed": -1},
           "handles": [{"name": "bottom", "box": {"min": [-1, -1, -1], "max": [1, 1, 0.2]}}]}
    res = sake("deform", write_config(cfg))
    assert res.exit_code == 2
    assert "'solve.seed' must be at least 0, got -1" in res.output and "Traceback" not in res.output
    assert not os.path.exists(tmp_path / "run")


def test_option_rows_feed_the_config_schema():
    for option in OPTIONS:
        section, _, name = option.key.rpartition(".")
        entry = (SCHEMA[section] if section else SCHEMA)[name]
        assert entry[1] == option.default and entry[2] == option.doc
    assert set(core.DEFAULT_OPTIONS) == {o.name for o in OPTIONS}
