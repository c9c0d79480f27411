"""Stages on artifacts: freshness, resumption, provenance, determinism, API = CLI."""

import os

import h5py
import numpy as np
import pytest

from sakecli import SAKE
from sakecli.artifacts import read_artifact
from sakecli.config import load_config
from sakecli.data.generators import swiss_roll
from sakecli.stages import STAGES, run_all

from .conftest import snapshot

ROLL = {"data": {"generator": "swiss_roll", "n": 800, "seed": 0}, "dim": 2, "graph": {"k": 10},
        "neighborhoods": {"K": 14}}


def actions(report):
    return {stage: action for stage, action, _, _ in report}


def test_second_run_skips_every_stage(write_config):
    cfg = load_config(write_config(ROLL))
    first, _ = run_all(cfg)
    assert set(actions(first).values()) == {"ran"}
    second, _ = run_all(cfg)
    assert set(actions(second).values()) == {"skipped"}
    forced, _ = run_all(cfg, force=True)
    assert set(actions(forced).values()) == {"ran"}


def test_changing_K_reruns_from_neighborhoods(write_config):
    path = write_config(ROLL)
    run_all(load_config(path))
    report, _ = run_all(load_config(path, ["neighborhoods.K=16"]))
    assert actions(report) == {"graph": "skipped", "neighborhoods": "ran", "local": "ran", "assemble": "ran",
                               "solve": "ran"}
    report, _ = run_all(load_config(path, ["neighborhoods.K=16", "solve.rescale=false"]))
    assert actions(report)["solve"] == "ran" and actions(report)["assemble"] == "skipped"


def test_editing_the_data_file_makes_everything_stale(write_config, tmp_path):
    X, _ = swiss_roll(600, seed=0)
    data = tmp_path / "points.npy"
    np.save(data, X)
    path = write_config({**ROLL, "data": {"path": str(data)}})
    run_all(load_config(path))
    X[0, 0] += 1e-3
    np.save(data, X)
    report, _ = run_all(load_config(path))
    assert actions(report)["graph"] == "ran"


def test_artifacts_carry_provenance(write_config):
    cfg = load_config(write_config(ROLL))
    _, run = run_all(cfg)
    emb = read_artifact(os.path.join(cfg["output"], "embedding.h5"), "solve")
    assert emb["Z"].shape == (800, 2)
    assert set(emb.provenance["inputs"]) == {"data", "graph", "neighborhoods", "local", "assemble"}
    assert emb.provenance["inputs"]["assemble"] == run.load("assemble").checksum
    assert emb.attrs["affine_error"] < 1e-2
    with h5py.File(os.path.join(cfg["output"], "graph.h5")) as f:
        assert f.attrs["_stage"] == "graph" and f.attrs["_version"]


def test_interrupted_write_leaves_no_fresh_artifact(write_config, monkeypatch):
    cfg = load_config(write_config(ROLL))
    run_all(cfg)
    before = snapshot(cfg["output"])
    cfg2 = load_config(write_config({**ROLL, "neighborhoods": {"K": 18}}))

    import sakecli.artifacts as art

    real = art.h5py.File

    class Exploding:
        def __new__(cls, path, mode="r", *a, **k):
            if mode == "r":
                return real(path, mode, *a, **k)
            return super().__new__(cls)

        def __init__(self, path, mode="r", *a, **k):
            self.f = real(path, mode, *a, **k)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.f.close()

        def create_dataset(self, *a, **k):
            self.f.create_dataset(*a, **k)
            raise KeyboardInterrupt  # killed in the middle of writing

        def __getattr__(self, name):
            return getattr(self.f, name)

    monkeypatch.setattr(art.h5py, "File", Exploding)
    with pytest.raises(KeyboardInterrupt):
        run_all(cfg2)
    monkeypatch.undo()
    assert snapshot(cfg["output"]) == before  # no temp file left, old artifacts byte-identical
    report, _ = run_all(cfg2)
    assert actions(report)["neighborhoods"] == "ran"


def test_truncated_artifact_is_not_taken_as_fresh(write_config):
    cfg = load_config(write_config(ROLL))
    run_all(cfg)
    path = os.path.join(cfg["output"], "local.h5")
    size = os.path.getsize(path)
    with open(path, "r+b") as fh:
        fh.truncate(size // 2)
    report, _ = run_all(cfg)
    assert actions(report) == {"graph": "skipped", "neighborhoods": "skipped", "local": "ran",
                               "assemble": "skipped", "solve": "skipped"}


def test_modified_dataset_fails_checksum(write_config):
    cfg = load_config(write_config(ROLL))
    run_all(cfg)
    path = os.path.join(cfg["output"], "neighborhoods.h5")
    with h5py.File(path, "r+") as f:
        f["distance"][0, 1] += 1.0
    report, _ = run_all(cfg)
    assert actions(report)["neighborhoods"] == "ran"


def test_api_equals_cli_bit_for_bit(write_config):
    cfg = load_config(write_config(ROLL))
    _, run = run_all(cfg)
    Z_cli = run.load("solve")["Z"]
    X, _ = swiss_roll(800, seed=0)
    Z_api = SAKE(n_components=2, n_neighbors=10, n_geodesic_neighbors=14).fit_transform(X)
    assert Z_api.tobytes() == Z_cli.tobytes()


def test_same_config_gives_same_Z_bit_for_bit(write_config, tmp_path):
    a = load_config(write_config({**ROLL, "output": str(tmp_path / "a")}))
    b = load_config(write_config({**ROLL, "output": str(tmp_path / "b")}, name="b.yaml"))
    _, ra = run_all(a)
    _, rb = run_all(b)
    assert ra.load("solve")["Z"].tobytes() == rb.load("solve")["Z"].tobytes()


def test_duplicates_are_merged_and_mapped_back(write_config, tmp_path):
    X, _ = swiss_roll(500, seed=0)
    X = np.vstack([X, X[:20]])
    data = tmp_path / "dup.npy"
    np.save(data, X)
    cfg = load_config(write_config({**ROLL, "data": {"path": str(data)}}))
    _, run = run_all(cfg)
    Z = run.load("solve")["Z"]
    assert Z.shape == (520, 2)
    np.testing.assert_array_equal(Z[500:], Z[:20])
    assert run.load("graph").attrs["n_duplicates"] == 20


def test_all_stage_files_exist(write_config):
    cfg = load_config(write_config(ROLL))
    run_all(cfg)
    names = set(os.listdir(cfg["output"]))
    assert {"graph.h5", "neighborhoods.h5", "local.h5", "assemble.h5", "embedding.h5"} <= names
    assert len(STAGES) == 5
