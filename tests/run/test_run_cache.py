"""The run cache: toggling a key back restores the earlier artifacts; an unchanged run folder is not reread."""

import json
import os

import h5py
import numpy as np

from sakecli.io import hdf5 as artifacts
from sakecli.run import cache as run_cache
from sakecli.run import store
from sakecli.run.config import load_config
from sakecli.run.report import Reporter
from sakecli.run.runner import run_all

ROLL = {
    "data": {"generator": "swiss_roll", "n": 600, "seed": 0},
    "dim": 2,
    "graph": {"k": 10},
    "neighborhoods": {"K": 14},
}


def actions(report):
    return {stage: action for stage, action, _, _ in report}


def _run(path, *overrides, **kw):
    return run_all(load_config(path, list(overrides)), reporter=Reporter(quiet=True), **kw)


def test_toggling_a_key_back_recomputes_nothing(write_config):
    path = write_config(ROLL)
    _, first = _run(path, "local.smooth=true")
    Z = first.load("solve").Z
    report, _ = _run(path, "local.smooth=false")
    assert actions(report)["local"] == "ran"
    report, again = _run(path, "local.smooth=true")
    assert actions(report) == {
        "graph": "skipped",
        "neighborhoods": "skipped",
        "local": "restored",
        "assemble": "restored",
        "solve": "restored",
    }
    assert again.load("solve").Z.tobytes() == Z.tobytes()
    report, _ = _run(path, "local.smooth=true", force=True)  # --force computes, cache or not
    assert set(actions(report).values()) == {"ran"}


def test_a_damaged_cache_entry_is_computed_again(write_config):
    path = write_config(ROLL)
    _, first = _run(path)
    _run(path, "solve.rescale=false")
    cache = run_cache.RunCache(first.output)
    entry = cache.entry("solve", first.config_hash("solve"))
    os.remove(entry)  # the entry of the first run's embedding: replace it by a damaged copy
    with open(first.path("solve"), "rb") as fh:
        data = fh.read()
    with open(entry, "wb") as fh:
        fh.write(data[: len(data) // 2])
    report, again = _run(path)
    assert actions(report)["solve"] == "ran"
    assert again.load("solve").Z.tobytes() == first.load("solve").Z.tobytes()


def test_the_cache_keeps_a_bounded_number_of_entries_per_stage(write_config):
    path = write_config(ROLL)
    for K in (12, 13, 14, 15, 16):
        _run(path, f"neighborhoods.K={K}")
    folder = os.path.join(load_config(path)["output"], run_cache.FOLDER)
    for stage in ("neighborhoods", "local", "solve"):
        assert len([n for n in os.listdir(folder) if n.startswith(stage + "-")]) == run_cache.KEEP


def test_an_unchanged_run_folder_is_not_reread(write_config, monkeypatch):
    path = write_config(ROLL)
    _run(path)
    reads = []
    real = store.read_artifact
    monkeypatch.setattr(store, "read_artifact", lambda *a, **k: reads.append(a[0]) or real(*a, **k))
    report, run = _run(path)
    assert set(actions(report).values()) == {"skipped"}
    assert reads == []  # every artifact is as it was verified: provenance and attributes only
    assert run.load("solve").Z.shape == (600, 2)  # datasets are still there when asked for
    report, _ = _run(path, verify=True)  # sake run --verify rehashes them all
    assert set(actions(report).values()) == {"skipped"} and len(reads) == 5


def test_an_edit_in_place_is_still_caught(write_config):
    path = write_config(ROLL)
    _, run = _run(path)
    with h5py.File(run.path("neighborhoods"), "r+") as f:  # same size, same inode, new mtime
        f["distance"][0, 1] += 1.0
    report, _ = _run(path)
    assert actions(report)["neighborhoods"] == "ran"


def test_a_foreign_or_damaged_verification_record_is_ignored(write_config):
    path = write_config(ROLL)
    _, run = _run(path)
    record = os.path.join(run.output, run_cache.FOLDER, run_cache.VERIFIED)
    with open(record) as fh:
        records = json.load(fh)
    name = os.path.basename(run.path("neighborhoods"))
    with h5py.File(run.path("neighborhoods"), "r+") as f:
        f["distance"][0, 1] += 1.0
    info = os.stat(run.path("neighborhoods"))  # a record forged to the edited file: junk is read as junk
    records[name] = [info.st_ino, info.st_size, info.st_mtime_ns, "not a checksum"]
    with open(record, "w") as fh:
        json.dump(records, fh)
    report, _ = _run(path)
    assert actions(report)["neighborhoods"] == "ran"
    for junk in (b"\x00" * 10, b"[1, 2]", b"{" * 70000):
        with open(record, "wb") as fh:
            fh.write(junk)
        report, _ = _run(path)
        assert set(actions(report).values()) == {"skipped"}


def test_editing_the_solve_code_reruns_only_the_solve(write_config, monkeypatch):
    path = write_config(ROLL)
    _run(path)
    real = store.module_digest
    monkeypatch.setattr(store, "module_digest", lambda name: "edited" if name == "sakecli.core.solve" else real(name))
    report, _ = _run(path)
    assert actions(report) == {
        "graph": "skipped",
        "neighborhoods": "skipped",
        "local": "skipped",
        "assemble": "skipped",
        "solve": "ran",
    }


def test_lazy_datasets_are_the_artifact(write_config):
    path = write_config(ROLL)
    _, run = _run(path)
    eager = artifacts.read_artifact(run.path("local"), "local")
    lazy = artifacts.read_artifact_lazily(run.path("local"), "local")
    assert set(lazy.datasets) == set(eager.datasets) and lazy.attrs == eager.attrs
    assert all(np.array_equal(lazy[name], eager[name]) for name in eager.datasets)
