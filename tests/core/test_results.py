"""The steps' typed results (sakecli/core/steps/results.py): their fields are their artifacts' entries, both
stores hand them out, a lazy one reads a dataset only when it is used, and derived facts are computed once."""

import dataclasses

import numpy as np
import pytest

from sakecli.core.embed import embed_points
from sakecli.core.steps import STEP_NAMES, STEPS
from sakecli.core.steps.results import ATTR, DATASET, RESULTS, GraphResult, SolveResult
from sakecli.data.generators import swiss_roll
from sakecli.io.schema import SCHEMAS
from sakecli.params import EmbedOptions
from sakecli.run.config import load_config
from sakecli.run.runner import run_all


def test_every_artifact_has_a_result_class_whose_fields_are_its_schemas_entries_in_order():
    # the embedding's steps, sake transform's artifact and the deformation's steps
    assert {step.name: step.schema for step in STEPS} == {name: name for name in STEP_NAMES}
    others = {"transform", "deform_neighborhoods", "deform_spectral", "deform"}
    assert set(RESULTS) == set(SCHEMAS) == set(STEP_NAMES) | others
    for name, cls in RESULTS.items():
        schema = SCHEMAS[name]
        assert dataclasses.is_dataclass(cls) and cls.__dataclass_params__.frozen
        assert [f.name for f in cls.entries(DATASET)] == [f.name for f in schema.datasets]
        assert [f.name for f in cls.entries(ATTR)] == [a.name for a in schema.attrs]
        assert [f.metadata["optional"] for f in cls.entries(DATASET)] == [f.optional for f in schema.datasets]
        # a dataset and an attribute never share a name: each field is one entry
        assert len({f.name for f in dataclasses.fields(cls)}) == len(schema.datasets) + len(schema.attrs)


def _neighborhoods_parts():
    return {"index": np.zeros((3, 2), np.int64), "distance": np.zeros((3, 2))}, {"K": 1}


def test_a_result_refuses_a_missing_or_an_undeclared_entry_and_cannot_be_changed():
    datasets, attrs = _neighborhoods_parts()
    nb = RESULTS["neighborhoods"].from_parts(datasets, attrs)
    assert nb.K == 1 and nb.index.shape == (3, 2) and nb.checksum is None
    with pytest.raises(dataclasses.FrozenInstanceError):
        nb.K = 2
    with pytest.raises(KeyError, match="lacks its dataset 'distance'"):
        RESULTS["neighborhoods"].from_parts({"index": datasets["index"]}, attrs)
    with pytest.raises(KeyError, match=r"declares no attr \['k'\]"):
        RESULTS["neighborhoods"].from_parts(datasets, {"K": 1, "k": 3})


class Counting(dict):
    """A mapping that counts the datasets read from it."""

    reads = 0

    def __getitem__(self, name):
        Counting.reads += 1
        return super().__getitem__(name)


def test_a_lazy_result_reads_a_dataset_once_and_only_when_it_is_used():
    datasets, attrs = _neighborhoods_parts()
    Counting.reads = 0
    nb = RESULTS["neighborhoods"].lazily(Counting(datasets), attrs)
    assert Counting.reads == 0 and nb.has("index") and nb.shape_of("index") == (3, 2) and Counting.reads == 1
    assert nb.index is nb.index and Counting.reads == 1
    assert nb.K == 1 and Counting.reads == 1
    with pytest.raises(AttributeError):
        nb.not_an_entry  # noqa: B018


def test_the_estimators_store_and_the_command_lines_give_the_same_classes_and_bits(write_config):
    X, _ = swiss_roll(n=600, seed=0)
    emb = embed_points(X, EmbedOptions.from_values({"graph.k": 10, "neighborhoods.K": 14}))
    cfg = load_config(
        write_config(
            {
                "data": {"generator": "swiss_roll", "n": 600, "seed": 0},
                "dim": 2,
                "graph": {"k": 10},
                "neighborhoods": {"K": 14},
            }
        )
    )
    _, run = run_all(cfg)
    _, again = run_all(cfg)  # every step fresh: read back from the artifacts, lazily
    for name in STEP_NAMES:
        ours, cli = getattr(emb, name), again.load(name)
        assert type(ours) is type(cli) is RESULTS[name]
        assert cli.artifact is not None and cli.checksum == run.load(name).checksum
    sol = again.load("solve")
    assert isinstance(sol, SolveResult) and "Z" not in vars(sol)  # not read until it is used
    assert sol.Z.tobytes() == emb.solve.Z.tobytes()
    assert set(sol.attrs()) - {"affine_error", "rigid_error"} == set(emb.solve.attrs())  # the config has truth


def test_the_graphs_derived_facts_are_computed_once_on_the_result():
    X, _ = swiss_roll(n=500, seed=1)
    g = embed_points(X, EmbedOptions(), stop_after="graph").graph
    assert isinstance(g, GraphResult)
    assert g.proximity_graph is g.proximity_graph and g.proximity_graph.shape == (g.n_points, g.n_points)
    assert not g.noisy and not g.has("denoised")
    np.testing.assert_array_equal(g.points(X), X[g.unique_rows])
