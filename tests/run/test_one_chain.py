"""One chain: `sake run` and the estimator run core/embed.py's embed_points, and give the same bits.

The chain and its policy (k, K resolution, the retry and its best-attempt
rule, the landmark branch) are written out only in :mod:`sakecli.core.embed`;
the command line's store checkpoints the steps, the estimator's keeps them in
memory.  These tests pin the parity over the cases where the two front ends
used to take different routes, and the layering that keeps it so.
"""

import ast
import os
import re
import warnings

import numpy as np
import pytest
from click.testing import CliRunner

import sakecli
from sakecli import SAKE
from sakecli.cli.main import main
from sakecli.core import embed, policy
from sakecli.core import steps as table
from sakecli.core import store as core_store
from sakecli.data import generators as gen
from sakecli.io.schema import SCHEMAS
from sakecli.params import BY_KEY, OPTION_KEYS, EmbedOptions
from sakecli.run import store

PACKAGE = os.path.dirname(sakecli.__file__)


def _two_rolls(n):
    X, U = gen.swiss_roll(n, seed=0)
    return np.vstack([X, X + [40.0, 0.0, 0.0]]), np.vstack([U, U + [100.0, 0.0]])


#: (name, data, estimator parameters, config settings, candidates forced or None)
CASES = [
    ("defaults", lambda: gen.swiss_roll(700, seed=0), {}, {}, None),
    ("graph.k alone", lambda: gen.swiss_roll(700, seed=0), {"n_neighbors": 12}, {"graph": {"k": 12}}, None),
    (
        "neighborhoods.K alone",
        lambda: gen.swiss_roll(700, seed=0),
        {"n_geodesic_neighbors": 30},
        {"neighborhoods": {"K": 30}},
        None,
    ),
    ("landmarks", lambda: gen.swiss_roll(1500, seed=1), {"landmarks": 400}, {"solve": {"landmarks": 400}}, None),
    (
        "landmarks through a retry",
        lambda: gen.rolled_box(2000, seed=1),
        {"n_components": 3, "landmarks": 1200},
        {"dim": 3, "solve": {"landmarks": 1200}},
        [(15, 30), (12, 24)],
    ),
    (
        "a retry that goes back to the first pair",
        lambda: gen.rolled_box(2000, seed=1),
        {"n_components": 3},
        {"dim": 3},
        [(15, 30), (40, 40)],
    ),
    ("components: each", lambda: _two_rolls(400), {"components": "each"}, {"graph": {"components": "each"}}, None),
]


@pytest.mark.parametrize("name, data, params, settings, candidates", CASES, ids=[c[0] for c in CASES])
def test_the_estimator_and_sake_run_give_the_same_bits(name, data, params, settings, candidates, tmp_path, monkeypatch):
    if candidates is not None:  # the first pair fails its self-check on this data (tests/core/test_axes.py)
        monkeypatch.setattr(policy, "default_neighbors", lambda d, noisy: candidates[0])
        monkeypatch.setattr(embed, "neighbor_candidates", lambda d, noisy: list(candidates))
    X, _ = data()
    np.save(tmp_path / "X.npy", X)
    import yaml

    (tmp_path / "c.yaml").write_text(yaml.safe_dump({"output": "run", "data": {"path": "X.npy"}, **settings}))
    res = CliRunner().invoke(main, ["run", str(tmp_path / "c.yaml"), "-q"])
    assert res.exit_code == 0, res.output
    from sakecli.io.hdf5 import read_artifact

    art = read_artifact(str(tmp_path / "run" / "embedding.h5"), "solve")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = SAKE(**params).fit(X)
    assert model.embedding_.tobytes() == art["Z"].tobytes()
    assert np.array_equal(model.distortion_, art["distortion"], equal_nan=True)
    if candidates is not None:
        assert len(model.tried_neighbors_) == 2 and model.tried_neighbors_[0][2]  # the first pair failed
        assert ("trying " + str(candidates[1])) in res.stderr
        kept = min(model.tried_neighbors_, key=lambda t: len(t[2]))[:2]  # fewer failures (then distortion)
        assert (model.n_neighbors_, model.n_geodesic_neighbors_) == kept


def test_the_local_layout_is_the_local_schema():
    n, m, d = 7, 5, 2
    schema = {name: SCHEMAS["local"].layout(name, n=n, m=m, d=d) for name in SCHEMAS["local"].required}
    assert {k: (s, np.dtype(t)) for k, (s, t) in table.local_layout(n, m, d).items()} == {
        k: (s, np.dtype(t)) for k, (s, t) in schema.items()
    }


def test_each_step_resolves_what_its_stage_declares():
    """The params the chain hands the store are the keys the stage table declares (the data's aside)."""
    seen = {}

    class Recording(core_store.MemoryStore):
        def step(self, name, params, inputs, compute, streamed=False):
            seen[name] = (set(params), set(inputs))
            return super().step(name, params, inputs, compute, streamed)

    X, _ = gen.swiss_roll(300, seed=0)
    embed.embed_points(X, EmbedOptions(), store=Recording())
    for stage in table.STEPS:
        declared = {key for key in stage.params if not key.startswith("data.")}
        assert seen[stage.name][0] == declared, stage.name
        assert seen[stage.name][1] == set(stage.inputs), stage.name
    assert tuple(seen) == table.STEP_NAMES


def test_the_options_are_the_table():
    """EmbedOptions has one field per option row, with the row's default; the estimator builds them."""
    opts = EmbedOptions()
    assert set(opts.values()) == set(OPTION_KEYS)
    assert all(opts.values()[key] == BY_KEY[key].default for key in OPTION_KEYS)
    model = SAKE(n_neighbors=9, random_state=None, smooth=True)
    built = model._options()
    assert (built.graph_k, built.solve_seed, built.local_smooth) == (9, 0, True)
    with pytest.raises(KeyError):
        EmbedOptions.from_values({"engine.kind": "dask"})  # where chunks run is not an option of the result


def _imports():
    """{module: set of sakecli modules it imports (anywhere in its source)}."""
    modules = {}
    for folder, _, files in os.walk(PACKAGE):
        for f in files:
            if f.endswith(".py"):
                path = os.path.join(folder, f)
                name = "sakecli." + os.path.relpath(path, PACKAGE)[:-3].replace(os.sep, ".")
                modules[name.removesuffix(".__init__")] = path
    graph = {}
    for name, path in modules.items():
        package = name if path.endswith("__init__.py") else name.rsplit(".", 1)[0]
        deps = set()
        for node in ast.walk(ast.parse(open(path).read())):
            targets = []
            if isinstance(node, ast.ImportFrom):
                base = package.split(".")[: len(package.split(".")) - node.level + 1] if node.level else []
                target = ".".join(base + ([node.module] if node.module else []))
                targets = [f"{target}.{a.name}" if f"{target}.{a.name}" in modules else target for a in node.names]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            for t in targets:
                while t not in modules and "." in t:
                    t = t.rsplit(".", 1)[0]
                if t in modules and t != name:
                    deps.add(t)
        graph[name] = deps
    return graph


def test_the_core_imports_nothing_above_it_and_no_module_imports_itself_back():
    graph = _imports()
    up = {
        m: sorted(d for d in deps if not d.startswith("sakecli.core"))
        for m, deps in graph.items()
        if m.startswith("sakecli.core")
    }
    assert not {m: d for m, d in up.items() if d}, up
    # circles (the package's lazy front doors, `sakecli.SAKE` and the like, are not imports of a module)
    graph["sakecli"] = set()
    state = {}

    def visit(m, path):
        state[m] = "open"
        for dep in graph[m]:
            assert state.get(dep) != "open", " -> ".join(path + [m, dep])
            if dep not in state:
                visit(dep, path + [m])
        state[m] = "done"

    for m in graph:
        if m not in state:
            visit(m, [])


def test_the_chain_is_written_out_only_in_core_embed():
    steps = re.compile(r"\bstep_(graph|neighborhoods|local|assemble|solve(_components)?)\(|steps\._")
    # the chain (and the steps themselves, core/steps/, a distance graph's too); the Q test of
    # core/dimension.py runs the chain
    allowed = {"core/embed.py"}
    found = []
    for folder, _, files in os.walk(PACKAGE):
        for f in files:
            rel = os.path.relpath(os.path.join(folder, f), PACKAGE)
            if f.endswith(".py") and rel not in allowed and not rel.startswith("core/steps"):
                for i, line in enumerate(open(os.path.join(folder, f)), 1):
                    if steps.search(line) and not line.lstrip().startswith("def "):
                        found.append(f"{rel}:{i}: {line.strip()}")
    assert not found, found


def test_a_new_option_is_one_row_plus_the_code_that_uses_it(monkeypatch, tmp_path):
    """A dummy row reaches the config schema, the estimator's constraint, EmbedOptions and the step hash."""
    import copy

    from sakecli import params
    from sakecli.core.steps import STEP
    from sakecli.run import config

    row = params.Param("local.dummy", "dummy", "real", 0.5, low=0.0, doc="a dummy option")
    monkeypatch.setattr(params, "PARAMS", params.PARAMS + (row,))
    monkeypatch.setitem(params.BY_KEY, row.key, row)
    monkeypatch.setattr(params, "OPTION_KEYS", params.OPTION_KEYS + (row.key,))
    schema = config.with_params(copy.deepcopy({k: v for k, v in config.SCHEMA.items()}), [row])
    assert schema["local"]["dummy"] == ((int, float), 0.5, "a dummy option")
    assert config.param_entry(row)[1] == 0.5
    assert params.sklearn_constraint(row)[0].is_satisfied_by(0.7)
    assert not params.sklearn_constraint(row)[0].is_satisfied_by(-1.0)
    options = params._options_class()
    assert options().local_dummy == 0.5 and options.from_values({"local.dummy": 2.0}).local_dummy == 2.0
    # declared by its stage, the value the chain hands over is part of that stage's hash
    local = STEP["local"]
    stages_table = {
        **STEP,
        "local": table.Step(local.name, local.inputs, local.params + (row.key,), local.code, local.schema, local.help),
    }

    class Data:
        checksum = "data"

    checkpoints = store.CheckpointStore({"output": str(tmp_path)}, stages_table)
    checkpoints.fingerprint = lambda: "data"
    checkpoints._hashes.update(graph="g", neighborhoods="n")
    inputs = {"data": None, "graph": Data(), "neighborhoods": Data()}
    base = {"local.correction": True, "local.smooth": False}
    one = checkpoints.step_hash("local", {**base, row.key: 0.5}, inputs)[0]
    two = checkpoints.step_hash("local", {**base, row.key: 2.0}, inputs)[0]
    assert one != two
    with pytest.raises(KeyError):  # an option no stage declares cannot be handed to a step
        store.CheckpointStore({"output": str(tmp_path)}, STEP).step_hash("local", {**base, row.key: 0.5}, inputs)
