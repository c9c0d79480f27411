"""Stages on artifacts: freshness, resumption, provenance, determinism, API = CLI."""

import os
import re
import shutil

import h5py
import imageio.v3 as iio
import numpy as np
import pytest
import scipy.io

from sakecli import SAKE
from sakecli.core.steps import NEUTRAL, STEP, STEP_NAMES, STEPS
from sakecli.data.generators import swiss_roll
from sakecli.io.hdf5 import read_artifact
from sakecli.io.schema import SCHEMAS
from sakecli.run import store
from sakecli.run.config import SCHEMA, load_config
from sakecli.run.report import Reporter
from sakecli.run.runner import run_all

from ..conftest import snapshot

ROLL = {
    "data": {"generator": "swiss_roll", "n": 800, "seed": 0},
    "dim": 2,
    "graph": {"k": 10},
    "neighborhoods": {"K": 14},
}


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
    assert actions(report) == {
        "graph": "skipped",
        "neighborhoods": "ran",
        "local": "ran",
        "assemble": "ran",
        "solve": "ran",
    }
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

    import sakecli.io.hdf5 as art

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
    assert actions(report) == {
        "graph": "skipped",
        "neighborhoods": "skipped",
        "local": "ran",
        "assemble": "skipped",
        "solve": "skipped",
    }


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
    Z_cli = run.load("solve").Z
    X, _ = swiss_roll(800, seed=0)
    Z_api = SAKE(n_components=2, n_neighbors=10, n_geodesic_neighbors=14).fit_transform(X)
    assert Z_api.tobytes() == Z_cli.tobytes()


def test_same_config_gives_same_Z_bit_for_bit(write_config, tmp_path):
    a = load_config(write_config({**ROLL, "output": str(tmp_path / "a")}))
    b = load_config(write_config({**ROLL, "output": str(tmp_path / "b")}, name="b.yaml"))
    _, ra = run_all(a)
    _, rb = run_all(b)
    assert ra.load("solve").Z.tobytes() == rb.load("solve").Z.tobytes()


def test_duplicates_are_merged_and_mapped_back(write_config, tmp_path):
    X, _ = swiss_roll(500, seed=0)
    X = np.vstack([X, X[:20]])
    data = tmp_path / "dup.npy"
    np.save(data, X)
    cfg = load_config(write_config({**ROLL, "data": {"path": str(data)}}))
    _, run = run_all(cfg)
    Z = run.load("solve").Z
    assert Z.shape == (520, 2)
    np.testing.assert_array_equal(Z[500:], Z[:20])
    assert run.load("graph").n_duplicates == 20


def test_run_folder_holds_one_artifact_per_stage_of_the_table(write_config):
    cfg = load_config(write_config(ROLL))
    run_all(cfg)
    names = set(os.listdir(cfg["output"])) - {".sake.lock", ".sake-cache"}  # the run cache: sakecli/run/cache.py
    assert names == {"graph.h5", "neighborhoods.h5", "local.h5", "assemble.h5", "embedding.h5"}
    assert names == {SCHEMAS[stage.schema].file for stage in STEPS}


# -- artifact schemas: declared once, enforced by the writer, documented from the declaration ---------------


def _write(tmp_path, stage, datasets, attrs):
    from sakecli.io.hdf5 import write_artifact

    return write_artifact(str(tmp_path / f"{stage}.h5"), stage, datasets, attrs)


def test_the_writer_refuses_an_artifact_that_does_not_fit_its_schema(tmp_path):
    from sakecli.errors import ArtifactError

    n, m, d = 5, 4, 2
    good = {
        name: np.zeros(shape, dtype)
        for name, (shape, dtype) in (
            (name, SCHEMAS["local"].layout(name, n=n, m=m, d=d)) for name in SCHEMAS["local"].required
        )
    }
    attrs = {"n_degenerate": 0, "n_pairs_without_local_path": 0, "mean_mds_residual": 0.0}
    _write(tmp_path, "local", good, attrs)
    bad_cases = [
        ({**good, "extra": np.zeros(n)}, attrs, "dataset 'extra' is not in the schema"),
        ({k: v for k, v in good.items() if k != "rank"}, attrs, "dataset 'rank' is missing"),
        ({**good, "rank": np.zeros(n)}, attrs, "dataset 'rank' has dtype float64, not int"),
        ({**good, "basis": np.zeros((n, m, d))}, attrs, "'basis' has m-1 = 4 where 'Y' has m = 4"),
        ({**good, "mds_residual": np.zeros((n, 1))}, attrs, "'mds_residual' has shape (5, 1), not (n)"),
        (good, {**attrs, "note": 1}, "attribute 'note' is not in the schema"),
        (good, {"n_degenerate": 0, "mean_mds_residual": 0.0}, "attribute 'n_pairs_without_local_path' is missing"),
    ]
    for datasets, bad_attrs, message in bad_cases:
        with pytest.raises(ArtifactError, match=re.escape(message)):
            _write(tmp_path / "bad", "local", datasets, bad_attrs)
        assert not os.path.exists(tmp_path / "bad" / "local.h5")


def _documented_artifact_rows():
    """{stage: (file, backticked names of the 'holds' cell)} of the user guide's table of stages and artifacts."""
    text = open(
        os.path.join(os.path.dirname(__file__), "..", "..", "docs", "guide", "stages.md"), encoding="utf-8"
    ).read()
    section = text.split("## What each stage writes", 1)[1].split("\n## ", 1)[0]
    rows = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 4 and cells[0].startswith("`"):
            rows[cells[0].strip("`")] = (cells[2].strip("`"), set(re.findall(r"`([^`]+)`", cells[3])))
    return rows


def test_documented_artifact_table_matches_the_declared_schemas():
    rows = _documented_artifact_rows()
    assert set(rows) == set(STEP_NAMES)
    for stage, (file, names) in rows.items():
        schema = SCHEMAS[STEP[stage].schema]
        assert file == schema.file, stage
        datasets = {f.name for f in schema.datasets}
        attrs = {a.name for a in schema.attrs}
        assert datasets <= names, (stage, sorted(datasets - names))  # every dataset is documented
        for name in names - datasets:  # and every other name is an attribute (a config key, or a family a_*)
            assert (
                name in attrs
                or name in config_keys()
                or (name.endswith("*") and any(a.startswith(name[:-1]) for a in attrs))
            ), (stage, name)


def test_the_entries_the_front_ends_read_are_declared():
    import sakecli.cli.main
    import sakecli.cli.plot
    import sakecli.cli.view_run
    from sakecli.core.steps.results import RESULTS

    declared = {e.name for schema in SCHEMAS.values() for e in schema.attrs + schema.datasets}
    # what a result has beside its entries: the methods and derived facts of its class
    members = {name for cls in RESULTS.values() for name in dir(cls) if not name.startswith("_")} | {"artifact"}
    for module in (sakecli.cli.main, sakecli.cli.plot, sakecli.cli.view_run):
        text = open(module.__file__, encoding="utf-8").read()
        read = set(re.findall(r"\b(?:res|sol|nb)\.([A-Za-z_]\w*)", text))
        read |= set(re.findall(r"\.has\([\"']([A-Za-z_]\w*)[\"']\)", text))
        read |= set(re.findall(r"attrs(?:\.get\(|\[)[\"']([A-Za-z_]\w*)[\"']", text))
        for names in re.findall(r"for key in \(([^)]*)\):\s*\n\s*if (?:res|sol)\.has\(key\)", text):
            read |= set(re.findall(r"[\"'](\w+)[\"']", names))
        assert read - members, module.__name__
        assert read <= declared | members, (module.__name__, sorted(read - declared - members))


# -- the stage table: every config key has one place ---------------------------------------------------


def config_keys(schema=SCHEMA, prefix=""):
    """Every leaf key of the config schema, dotted ('graph.k'); 'data.params' is one key."""
    keys = []
    for key, spec in schema.items():
        if isinstance(spec, dict):
            keys += config_keys(spec, f"{prefix}{key}.")
        else:
            keys.append(prefix + key)
    return keys


def test_every_config_key_is_declared_by_exactly_one_stage_or_neutral():
    declared = [key for stage in STEPS for key in stage.params] + list(NEUTRAL)
    keys = config_keys()
    for key in keys:
        assert declared.count(key) == 1, f"config key {key} is declared {declared.count(key)} times"
    assert sorted(declared) == sorted(keys)  # nothing declared that the schema lacks


def test_every_embedding_option_is_one_parameter_row():
    # besides the data source and the output, the config keys are the parameter table's, and each key's
    # schema entry (types, default, help) is generated from its row: a new option is one row
    from sakecli.params import PARAMS, Param
    from sakecli.run.config import param_entry, with_params

    rows = {p.key: p for p in PARAMS if p.key is not None}
    options = [key for key in config_keys() if key != "output" and not key.startswith("data.")]
    assert sorted(options) == sorted(rows)
    for key, param in rows.items():
        node = SCHEMA
        for part in key.split("."):
            node = node[part]
        assert node == param_entry(param), key
    row = Param("local.example", None, "int", 3, low=1, doc="an example")
    assert with_params({"local": {}}, [row]) == {"local": {"example": ((int,), 3, "an example")}}
    with pytest.raises(ValueError, match="declared both"):
        with_params({"local": {"example": ((int,), 3, "")}}, [row])


def test_stages_read_only_the_data_and_earlier_stages():
    for position, stage in enumerate(STEPS):
        for name in stage.inputs:
            assert name == "data" or STEP_NAMES.index(name) < position, (stage.name, name)


def _h5_data(path, seed):
    X, U = swiss_roll(300, seed=seed)
    with h5py.File(path, "w") as f:
        f["X"], f["U"] = X, U
        f["X2"], f["U2"] = swiss_roll(300, seed=seed + 1)[0], 2.0 * U


def _mat_data(path):
    scipy.io.savemat(path, {"X": swiss_roll(300, seed=0)[0], "X2": swiss_roll(300, seed=1)[0]})


def _image_folder(folder, seed):
    """200 8 x 8 images of a shaded plane whose slope (2 parameters) varies."""
    folder.mkdir()
    rng = np.random.default_rng(seed)
    g = np.linspace(0.0, 1.0, 8)
    x, y = np.meshgrid(g, g)
    for i, (a, b) in enumerate(rng.uniform(0.2, 1.0, (200, 2))):
        iio.imwrite(folder / f"im_{i:03d}.png", np.round(255 * (a * x + b * y) / 2).astype(np.uint8))


BASE = {
    "generator": {
        "data": {"generator": "swiss_roll", "n": 300, "seed": 0},
        "dim": 2,
        "graph": {"k": 10},
        "neighborhoods": {"K": 14},
    },
    "h5": {"data": {"path": "a.h5", "dataset": "X", "truth": "U"}, "graph": {"k": 10}, "neighborhoods": {"K": 14}},
    "mat": {"data": {"path": "a.mat", "variable": "X"}, "graph": {"k": 10}, "neighborhoods": {"K": 14}},
    "images": {"data": {"images": "imgs"}, "graph": {"k": 10}, "neighborhoods": {"K": 14}},
    # a square matrix of distances: rows of points (euclidean) or a distance graph (precomputed)
    "square": {"data": {"path": "d.npy"}, "graph": {"k": 10}, "neighborhoods": {"K": 14}},
}

#: result-changing config key -> (base, new value as YAML, the first stage it changes), written out independently
#: of the stage table so that a key declared in the wrong stage fails
CHANGES = {
    "data.path": ("h5", "b.h5", "graph"),
    "data.dataset": ("h5", "X2", "graph"),
    "data.truth": ("h5", "U2", "graph"),
    "data.variable": ("mat", "X2", "graph"),
    "data.images": ("images", "imgs2", "graph"),
    "data.generator": ("generator", "s_shape", "graph"),
    "data.params": ("generator", "{height: 20.0}", "graph"),
    "data.n": ("generator", "301", "graph"),
    "data.seed": ("generator", "1", "graph"),
    "data.noise": ("generator", "0.01", "graph"),
    "dim": ("generator", "1", "graph"),
    "graph.metric": ("square", "precomputed", "graph"),
    "graph.k": ("generator", "11", "graph"),
    "graph.algorithm": ("generator", "brute", "graph"),
    "graph.components": ("generator", "largest", "graph"),
    "graph.denoise": ("generator", "none", "graph"),
    "graph.outliers": ("generator", "nan", "graph"),
    "neighborhoods.K": ("generator", "16", "neighborhoods"),
    "local.correction": ("generator", "false", "local"),
    "local.smooth": ("generator", "true", "local"),
    "solve.rescale": ("generator", "false", "solve"),
    "solve.modes": ("generator", "3", "solve"),
    "solve.tol": ("generator", "1.0e-9", "solve"),
    "solve.seed": ("generator", "1", "solve"),
    "solve.method": ("generator", "superlu", "solve"),
    "solve.warm_start": ("generator", "true", "solve"),
    "solve.landmarks": ("generator", "150", "graph"),
}


@pytest.fixture(scope="module")
def full_runs(tmp_path_factory):
    """{base: folder} of a full run of each base config, with its data files."""
    folders = {}
    for name, raw in BASE.items():
        folder = tmp_path_factory.mktemp(name)
        if name == "h5":
            _h5_data(folder / "a.h5", 0)
            _h5_data(folder / "b.h5", 5)
        elif name == "mat":
            _mat_data(folder / "a.mat")
        elif name == "images":
            _image_folder(folder / "imgs", 0)
            _image_folder(folder / "imgs2", 1)
        elif name == "square":
            X = swiss_roll(300, seed=0, height=5.0)[0]
            np.save(folder / "d.npy", np.linalg.norm(X[:, None] - X[None], axis=2))
        cwd = os.getcwd()
        os.chdir(folder)
        try:
            report, _ = run_all(config_in_cwd(raw), reporter=Reporter(quiet=True))
        finally:
            os.chdir(cwd)
        assert set(actions(report).values()) == {"ran"}
        folders[name] = folder
    return folders


def config_in_cwd(raw, *overrides):
    """``raw`` written to config.yaml in the working directory, loaded with ``overrides``."""
    import yaml

    with open("config.yaml", "w") as fh:
        yaml.safe_dump({**raw, "output": "run"}, fh)
    return load_config("config.yaml", overrides)


def test_the_changes_cover_every_result_changing_key():
    assert sorted(CHANGES) == sorted(set(config_keys()) - set(NEUTRAL))
    for key, (_, _, first) in CHANGES.items():
        assert key in STEP[first].params


@pytest.mark.parametrize("key", sorted(CHANGES))
def test_changing_a_key_reruns_its_stage_and_every_later_one_only(key, full_runs, tmp_path, monkeypatch):
    base, value, first = CHANGES[key]
    shutil.copytree(full_runs[base], tmp_path / "copy")
    monkeypatch.chdir(tmp_path / "copy")
    report, _ = run_all(config_in_cwd(BASE[base], f"{key}={value}"), reporter=Reporter(quiet=True))
    position = STEP_NAMES.index(first)
    assert actions(report) == {s: "ran" if i >= position else "skipped" for i, s in enumerate(STEP_NAMES)}


def test_neutral_keys_rerun_nothing(full_runs, tmp_path, monkeypatch):
    shutil.copytree(full_runs["generator"], tmp_path / "copy")
    monkeypatch.chdir(tmp_path / "copy")
    report, _ = run_all(config_in_cwd(BASE["generator"], "local.chunk_size=7"), reporter=Reporter(quiet=True))
    assert set(actions(report).values()) == {"skipped"}
    # a keyed default spelled out is the same resolved value: solve.modes null means dim + 2
    report, _ = run_all(config_in_cwd(BASE["generator"], "solve.modes=4"), reporter=Reporter(quiet=True))
    assert set(actions(report).values()) == {"skipped"}


# -- three reproductions: a changed key served from a stale artifact, a result that depended on history ---

# a roll the defaults embed (400 points of the height-21 roll are too sparse: every (k, K) fails the
# self-check there, and `sake run` would move on to other pairs)
DEFAULTS = {"data": {"generator": "swiss_roll", "n": 400, "seed": 0, "params": {"height": 5.0}}, "dim": 2}


def fresh_run(write_config, tmp_path, raw):
    """A run of ``raw`` in a new folder."""
    cfg = load_config(write_config({**raw, "output": str(tmp_path / "fresh")}, name="fresh.yaml"))
    _, run = run_all(cfg, reporter=Reporter(quiet=True))
    return run


def test_local_smooth_after_a_default_run_reruns_local(write_config, tmp_path):
    path = write_config(DEFAULTS)
    _, plain = run_all(load_config(path), reporter=Reporter(quiet=True))
    Z_plain = plain.load("solve").Z
    report, run = run_all(load_config(path, ["local.smooth=true"]), reporter=Reporter(quiet=True))
    assert actions(report) == {
        "graph": "skipped",
        "neighborhoods": "skipped",
        "local": "ran",
        "assemble": "ran",
        "solve": "ran",
    }
    fresh = fresh_run(write_config, tmp_path, {**DEFAULTS, "local": {"smooth": True}})
    assert run.load("solve").Z.tobytes() == fresh.load("solve").Z.tobytes()
    assert not np.array_equal(run.load("solve").Z, Z_plain)  # smoothing changes the embedding


def test_K_null_after_K_30_uses_the_default_K_of_a_fresh_run(write_config, tmp_path):
    path = write_config({**DEFAULTS, "neighborhoods": {"K": 30}})
    _, run30 = run_all(load_config(path), reporter=Reporter(quiet=True))
    assert run30.load("neighborhoods").index.shape == (400, 31)
    report, run = run_all(load_config(path, ["neighborhoods.K=null"]), reporter=Reporter(quiet=True))
    assert actions(report)["graph"] == "skipped" and actions(report)["neighborhoods"] == "ran"
    fresh = fresh_run(write_config, tmp_path, DEFAULTS)
    index = run.load("neighborhoods").index
    assert index.shape == fresh.load("neighborhoods").index.shape
    assert index.shape[1] - 1 == fresh.load("graph").default_K != 30
    assert run.load("solve").Z.tobytes() == fresh.load("solve").Z.tobytes()


def test_dim_1_after_a_dim_2_run_reruns_the_graph(write_config, tmp_path):
    # on a flat patch dim = 2 is clean (k = 8) and dim = 1 noisy (k = 15): dim decides the graph
    patch = {"data": {"generator": "flat_patch", "n": 400, "seed": 0}, "dim": 2}
    path = write_config(patch)
    _, run2 = run_all(load_config(path), reporter=Reporter(quiet=True))
    k2 = run2.load("graph").k
    report, run = run_all(load_config(path, ["dim=1"]), reporter=Reporter(quiet=True))
    assert set(actions(report).values()) == {"ran"}
    fresh = fresh_run(write_config, tmp_path, {**patch, "dim": 1})
    assert fresh.load("graph").k != k2
    for key in ("k", "default_K", "noise_level"):
        assert getattr(run.load("graph"), key) == getattr(fresh.load("graph"), key)
    assert run.load("solve").Z.shape == (400, 1)
    assert run.load("solve").Z.tobytes() == fresh.load("solve").Z.tobytes()


# -- the code fingerprint --------------------------------------------------------------------------------


def test_changed_code_of_one_stage_makes_it_and_later_stages_stale(write_config, monkeypatch):
    cfg = load_config(write_config(ROLL))
    run_all(cfg, reporter=Reporter(quiet=True))
    real = store.module_digest

    def edited(name):
        return "edited" if name == "sakecli.core.assemble" else real(name)

    monkeypatch.setattr(store, "module_digest", edited)
    report, _ = run_all(cfg, reporter=Reporter(quiet=True))
    assert actions(report) == {
        "graph": "skipped",
        "neighborhoods": "skipped",
        "local": "skipped",
        "assemble": "ran",
        "solve": "ran",
    }
    _, reasons = zip(*[(s, r) for s, _, _, r in report])
    assert reasons[3] == "its config or code changed"


@pytest.mark.parametrize(
    "module, first",
    [
        ("sakecli.core.steps.graph", "graph"),
        ("sakecli.core.steps.neighborhoods", "neighborhoods"),
        ("sakecli.core.steps.local", "local"),
        ("sakecli.core.steps.assemble", "assemble"),
        ("sakecli.core.steps.solve", "solve"),
    ],
)
def test_editing_a_step_module_reruns_that_step_and_the_later_ones_only(module, first, write_config, monkeypatch):
    cfg = load_config(write_config(ROLL))
    run_all(cfg, reporter=Reporter(quiet=True))
    real = store.module_digest
    monkeypatch.setattr(store, "module_digest", lambda name: "edited" if name == module else real(name))
    report, _ = run_all(cfg, reporter=Reporter(quiet=True))
    order = list(STEP_NAMES)
    assert actions(report) == {s: "ran" if order.index(s) >= order.index(first) else "skipped" for s in order}


def test_editing_the_chain_reruns_nothing(write_config, monkeypatch):
    # core/embed.py is the loop over the steps; what it decides reaches each step's hash as its parameters
    cfg = load_config(write_config(ROLL))
    run_all(cfg, reporter=Reporter(quiet=True))
    real = store.module_digest
    monkeypatch.setattr(store, "module_digest", lambda name: "edited" if name == "sakecli.core.embed" else real(name))
    report, _ = run_all(cfg, reporter=Reporter(quiet=True))
    assert set(actions(report).values()) == {"skipped"}


def test_module_digest_is_the_hash_of_the_module_source():
    import hashlib

    import sakecli.core.assemble as module

    with open(module.__file__, "rb") as fh:
        expected = hashlib.blake2b(fh.read(), digest_size=16).hexdigest()
    assert store.module_digest("sakecli.core.assemble") == expected
    assert store.code_fingerprint("assemble") != store.code_fingerprint("local")


# -- sake deform: its steps are stages too ---------------------------------------------------------------


def _bar_deform_config(tmp_path, angle=30.0, refine=0):
    from sakecli.core.deform.mesh import bar_mesh
    from sakecli.io.mesh import write_geometry

    mesh = tmp_path / "bar.off"
    if not mesh.exists():
        write_geometry(str(mesh), *bar_mesh(segments=16))
    return {
        "output": str(tmp_path / "deform"),
        "input": str(mesh),
        "refine": refine,
        "handles": [
            {"name": "bottom", "box": {"min": [None, None, None], "max": [None, None, 0.1]}},
            {
                "name": "top",
                "box": {"min": [None, None, 3.9], "max": [None, None, None]},
                "motion": {"axis": [0, 1, 0], "angle": angle, "center": [0, 0, 4]},
            },
        ],
    }


def deform_actions(result):
    return {step: action for step, action, _, _ in result["steps"]}


def test_deform_reruns_only_the_steps_whose_inputs_changed(tmp_path):
    from sakecli.run.deform import DEFORM_STAGES, run_deform
    from sakecli.run.deform_config import validate_deform

    quiet = Reporter(quiet=True)
    first = run_deform(validate_deform(_bar_deform_config(tmp_path)), quiet)
    assert set(deform_actions(first).values()) == {"ran"}
    artifacts = snapshot(tmp_path / "deform")
    assert {"deform_neighborhoods.h5", "deform_spectral.h5", "deform.h5", "deformed.off"} <= set(artifacts)
    again = run_deform(validate_deform(_bar_deform_config(tmp_path)), quiet)
    assert set(deform_actions(again).values()) == {"skipped"}
    assert snapshot(tmp_path / "deform") == artifacts  # nothing rewritten
    moved = run_deform(validate_deform(_bar_deform_config(tmp_path, angle=60.0)), quiet)
    assert deform_actions(moved) == {"deform_neighborhoods": "skipped", "deform_spectral": "ran", "deform": "ran"}
    refined = run_deform(validate_deform(_bar_deform_config(tmp_path, angle=60.0, refine=2)), quiet)
    assert deform_actions(refined) == {"deform_neighborhoods": "skipped", "deform_spectral": "skipped", "deform": "ran"}
    assert [s.name for s in DEFORM_STAGES] == list(deform_actions(refined))
    # back to the first handles: the steps' artifacts for them come back from the run cache, and the mesh
    # is written again from the restored deform.h5, the same bytes
    back = run_deform(validate_deform(_bar_deform_config(tmp_path)), quiet)
    assert deform_actions(back) == {
        "deform_neighborhoods": "skipped",
        "deform_spectral": "restored",
        "deform": "restored",
    }
    assert snapshot(tmp_path / "deform") == artifacts
    # the kept steps give what a fresh run gives, bit for bit
    fresh_cfg = {**_bar_deform_config(tmp_path, angle=60.0, refine=2), "output": str(tmp_path / "fresh")}
    fresh = run_deform(validate_deform(fresh_cfg), quiet)
    assert refined["result"].positions.tobytes() == fresh["result"].positions.tobytes()
    assert not np.array_equal(refined["result"].positions, first["result"].positions)


def test_a_restored_deform_whose_mesh_this_environment_writes_otherwise_is_computed_again(tmp_path, monkeypatch):
    from sakecli.io.digest import bytes_digest
    from sakecli.io.hdf5 import read_result
    from sakecli.run import deform as deform_run
    from sakecli.run.deform import run_deform
    from sakecli.run.deform_config import validate_deform

    quiet = Reporter(quiet=True)
    run_deform(validate_deform(_bar_deform_config(tmp_path)), quiet)
    run_deform(validate_deform(_bar_deform_config(tmp_path, angle=60.0)), quiet)
    written = deform_run.geometry_bytes
    monkeypatch.setattr(deform_run, "geometry_bytes", lambda *a: written(*a) + b"# another library\n")
    back = run_deform(validate_deform(_bar_deform_config(tmp_path)), quiet)
    assert deform_actions(back)["deform"] == "ran"
    res = read_result(back["path"], "deform")
    mesh = open(back["mesh_path"], "rb").read()
    assert mesh.endswith(b"# another library\n") and res.mesh_digests[res.mesh_file] == bytes_digest(mesh)


def test_deform_mesh_file_is_rewritten_when_missing(tmp_path):
    from sakecli.run.deform import run_deform
    from sakecli.run.deform_config import validate_deform

    quiet = Reporter(quiet=True)
    first = run_deform(validate_deform(_bar_deform_config(tmp_path)), quiet)
    before = open(first["mesh_path"], "rb").read()
    os.remove(first["mesh_path"])
    again = run_deform(validate_deform(_bar_deform_config(tmp_path)), quiet)
    assert set(deform_actions(again).values()) == {"skipped"}
    assert open(again["mesh_path"], "rb").read() == before


def test_every_deform_config_key_is_declared_by_one_step_or_neutral():
    from sakecli.run.deform import DEFORM_NEUTRAL, DEFORM_STAGES
    from sakecli.run.deform_config import SCHEMA as DEFORM_SCHEMA

    declared = [key for stage in DEFORM_STAGES for key in stage.params] + list(DEFORM_NEUTRAL)
    assert sorted(declared) == sorted(config_keys(DEFORM_SCHEMA) + ["handles", "frames"])


def sakecli_imports(module, seen=None):
    """The sakecli modules ``module`` imports, directly or through each other (read from their source)."""
    import ast
    import importlib.util

    seen = set() if seen is None else seen
    with open(_source_of(module)) as fh:
        tree = ast.parse(fh.read())
    package = module.rsplit(".", 1)[0]
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.ImportFrom):
            base = (
                importlib.util.resolve_name("." * node.level + (node.module or ""), package)
                if node.level
                else node.module
            )
            names = [base] + [f"{base}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        for name in names:
            if name.startswith("sakecli") and name not in seen and _source_of(name):
                seen.add(name)
                sakecli_imports(name, seen)
    return seen


def _source_of(name):
    """The source file of module ``name``, or None for a package or a name in a module (a function)."""
    import importlib.util

    try:
        spec = importlib.util.find_spec(name)
    except ModuleNotFoundError:
        return None
    ok = spec is not None and spec.origin and spec.origin.endswith(".py")
    return spec.origin if ok and not spec.origin.endswith("__init__.py") else None  # a package: its modules count


def test_every_module_the_stages_run_is_in_some_stage_code_fingerprint():
    declared = {name for stage in STEPS for name in stage.code}
    # bookkeeping that changes no result bit: artifact I/O, config parsing (its defaults are resolved into
    # the config before it is hashed), the parameter table's wording of messages, errors, the package version,
    # content digests
    bookkeeping = {
        "sakecli.io.hdf5",
        "sakecli.io.schema",
        "sakecli.core.deform.results",  # the deformation's artifacts, declared (as io.schema, no numbers)
        "sakecli.io.safety",
        "sakecli.core.embed",  # the loop over the steps: what it decides, (k, K) and the landmarks, is each step's params
        "sakecli.core.store",  # the estimator's MemoryStore (the command line's is sakecli.run.store)
        "sakecli.io.zarr_rows",  # the workers' rows kept and read back; their numbers are core.landmarks'
        "sakecli.run.config",
        "sakecli.io.digest",
        "sakecli.errors",
        "sakecli.core.errors",
        "sakecli.params",
        "sakecli._version",
        "sakecli.run.cache",
        "sakecli.core.steps",
        "sakecli.run.store",
        "sakecli.run.report",
        "sakecli.core.kernels.jit",
        "sakecli.extras",
    }  # a line on stderr; the missing-extra message
    missing = sakecli_imports("sakecli.run.runner") - declared - bookkeeping
    assert not missing, f"modules run by the stages but in no stage's code: {sorted(missing)}"


def test_every_module_the_deform_steps_run_is_in_some_step_code_fingerprint():
    from sakecli.run.deform import DEFORM_STAGES

    declared = {name for stage in DEFORM_STAGES for name in stage.code}
    # the geometry the steps compute with: every core module and mesh I/O that run/deform.py reaches without
    # going through the embedding's stages (whose runner it shares)
    reached = sakecli_imports("sakecli.run.deform") - sakecli_imports("sakecli.run.runner") - {"sakecli.run.runner"}
    computing = {name for name in reached if name.startswith("sakecli.core.") or name == "sakecli.io.mesh"}
    assert {
        "sakecli.core.deform.multilaplacian",
        "sakecli.core.deform.refine",
        "sakecli.core.deform.poles",
    } <= computing
    missing = computing - declared
    assert not missing, f"modules run by sake deform but in no step's code: {sorted(missing)}"


def test_set_names_a_list_entry_by_its_index_and_refuses_any_other_part(tmp_path):
    import yaml

    from sakecli.errors import ConfigError
    from sakecli.run.deform_config import load_deform_config

    path = tmp_path / "deform.yaml"
    path.write_text(yaml.safe_dump(_bar_deform_config(tmp_path)))
    cfg = load_deform_config(str(path), ["handles.1.motion.angle=60", "handles.0.name=base"])
    assert cfg["handles"][1]["motion"]["angle"] == 60 and cfg["handles"][1]["name"] == "top"
    assert cfg["handles"][0]["name"] == "base" and list(cfg["handles"][1]["motion"]["axis"]) == [0, 1, 0]
    for part in ("2", "top", "-1"):
        with pytest.raises(ConfigError, match=r"'handles' is a list of 2 entries; name one by its index, 0 to 1"):
            load_deform_config(str(path), [f"handles.{part}.motion.angle=60"])
    # a part below a number of a list: refused by the validation, naming the key, as below a mapping's number
    with pytest.raises(ConfigError, match=r"box.max' must be a list of 3 numbers"):
        load_deform_config(str(path), ["handles.0.box.max.2.x=1"])
