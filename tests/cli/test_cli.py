"""End-to-end CLI through click's runner, including the error cases."""

import os

import numpy as np

from sakecli.data.generators import swiss_roll

from ..conftest import snapshot

ROLL = {
    "data": {"generator": "swiss_roll", "n": 600, "seed": 0},
    "dim": 2,
    "graph": {"k": 10},
    "neighborhoods": {"K": 12},
}


def test_run_prints_stages_and_errors(sake, write_config):
    path = write_config(ROLL)
    res = sake("run", path, "--quiet")
    assert res.exit_code == 0, res.output
    for stage in ("graph", "neighborhoods", "local", "assemble", "solve"):
        assert f"{stage}" in res.output
    assert "affine_error" in res.output and "rigid_error" in res.output
    res = sake("run", path)
    assert res.output.count("skipped") == 5


def test_single_stages_in_order(sake, write_config, tmp_path):
    path = write_config(ROLL)
    res = sake("local", path)
    assert res.exit_code == 2
    assert "run `sake neighborhoods CONFIG` first" in res.output or "sake graph" in res.output
    for stage in ("graph", "neighborhoods", "local", "assemble", "solve"):
        res = sake(stage, path, "-q")
        assert res.exit_code == 0, res.output
    res = sake("inspect", str(tmp_path / "run" / "embedding.h5"))
    assert res.exit_code == 0
    assert "Z" in res.output and "(600, 2)" in res.output and "input" in res.output


def test_stale_input_names_the_stage_to_run(sake, write_config):
    path = write_config(ROLL)
    assert sake("run", path, "-q").exit_code == 0
    res = sake("local", path, "--set", "neighborhoods.K=15")
    assert res.exit_code == 2
    assert "neighborhoods" in res.output and "stale" in res.output


def test_unknown_key_wrong_type_missing_file(sake, write_config, tmp_path):
    assert sake("run", write_config(ROLL), "-q").exit_code == 0
    before = snapshot(str(tmp_path / "run"))
    res = sake("run", write_config({**ROLL, "grpah": {"k": 3}}, "bad1.yaml"))
    assert res.exit_code == 2 and "unknown config key 'grpah'" in res.output and "graph" in res.output
    res = sake("run", write_config({**ROLL, "dim": "two"}, "bad2.yaml"))
    assert res.exit_code == 2 and "'dim'" in res.output
    res = sake("run", write_config({**ROLL, "data": {"path": str(tmp_path / "nope.npy")}}, "bad3.yaml"))
    assert res.exit_code == 2 and "does not exist" in res.output
    res = sake("run", str(tmp_path / "missing.yaml"))
    assert res.exit_code == 2 and "does not exist" in res.output
    res = sake("run", write_config(ROLL), "--set", "graph.k=abc")
    assert res.exit_code == 2 and "graph.k" in res.output
    assert snapshot(str(tmp_path / "run")) == before


def test_set_overrides_any_key(sake, write_config, tmp_path):
    path = write_config(ROLL)
    res = sake("run", path, "-q", "--set", "dim=1", "--set", "neighborhoods.K=8")
    assert res.exit_code == 0, res.output
    assert "Z 600 x 1" in res.output


def test_file_inputs(sake, write_config, tmp_path):
    X, U = swiss_roll(600, seed=0)
    np.savetxt(tmp_path / "p.csv", X, delimiter=",")
    res = sake("run", write_config({**ROLL, "data": {"path": str(tmp_path / "p.csv")}}), "-q")
    assert res.exit_code == 0, res.output
    import h5py

    with h5py.File(tmp_path / "p.h5", "w") as f:
        f["points"] = X
        f["U"] = U
    res = sake(
        "run",
        write_config(
            {**ROLL, "output": str(tmp_path / "h5"), "data": {"path": str(tmp_path / "p.h5"), "dataset": "points"}}
        ),
        "-q",
    )
    assert res.exit_code == 0, res.output
    assert "affine_error" in res.output
    import scipy.io

    scipy.io.savemat(tmp_path / "p.mat", {"pts": X})
    res = sake(
        "run",
        write_config(
            {**ROLL, "output": str(tmp_path / "mat"), "data": {"path": str(tmp_path / "p.mat"), "variable": "pts"}}
        ),
        "-q",
    )
    assert res.exit_code == 0, res.output


def test_bad_data_is_a_clear_error(sake, write_config, tmp_path):
    X, _ = swiss_roll(300, seed=0)
    X[[4, 9]] = np.nan
    np.save(tmp_path / "nan.npy", X)
    res = sake("run", write_config({**ROLL, "data": {"path": str(tmp_path / "nan.npy")}}))
    assert res.exit_code == 2 and "rows 4, 9" in res.output
    assert not os.path.exists(tmp_path / "run" / "graph.h5")
    np.save(tmp_path / "flat.npy", np.arange(10.0))
    res = sake("run", write_config({**ROLL, "data": {"path": str(tmp_path / "flat.npy")}}))
    assert res.exit_code == 2 and "1-D" in res.output
    res = sake("run", write_config({**ROLL, "data": {"generator": "swiss_roll", "n": 12}}))
    assert res.exit_code == 2
    assert "neighborhoods.K = 12 needs at least K+1 = 13 distinct points; the data has 12" in res.output
    res = sake("run", write_config({**ROLL, "data": {"generator": "swiss_roll", "n": 10}}))
    assert res.exit_code == 2
    assert "graph.k = 10 must be smaller than the number of distinct points (10)" in res.output
    assert not os.path.exists(tmp_path / "run" / "graph.h5")


def test_inspect_rejects_foreign_file(sake, tmp_path):
    p = tmp_path / "foreign.h5"
    p.write_bytes(b"not hdf5")
    res = sake("inspect", str(p))
    assert res.exit_code == 2 and "not a" in res.output
