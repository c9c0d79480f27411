"""`sake run` of a distance graph (graph.metric: precomputed): the estimator's steps and bits, its summary,
and clear refusals (exit 2, nothing written) where the data and the metric do not fit."""

import os

import h5py
import numpy as np
import pytest
import scipy.sparse as sp
import yaml
from scipy.spatial.distance import cdist
from sklearn.neighbors import kneighbors_graph

from sakecli import SAKE
from sakecli.data.generators import swiss_roll
from sakecli.io.hdf5 import read_result


@pytest.fixture
def graph_folder(tmp_path, monkeypatch):
    X, _ = swiss_roll(n=600, seed=0)
    sp.save_npz(tmp_path / "graph.npz", kneighbors_graph(X, 10, mode="distance"))
    small, _ = swiss_roll(n=400, seed=0, height=5.0)  # a roll the defaults embed at this size
    np.save(tmp_path / "distances.npy", cdist(small, small))
    np.save(tmp_path / "points.npy", X)
    monkeypatch.chdir(tmp_path)
    return tmp_path


def _config(name, data, **graph):
    with open(name, "w") as f:
        yaml.safe_dump({"data": data, "graph": {"metric": "precomputed", **graph}, "output": f"runs/{name}"}, f)
    return name


def test_sake_run_of_a_sparse_distance_graph_gives_the_estimators_bits(graph_folder, sake):
    result = sake("run", _config("pre.yaml", {"path": "graph.npz"}))
    assert result.exit_code == 0, result.output
    assert "edge_stretch" in result.output
    sol = read_result("runs/pre.yaml/embedding.h5", "solve")
    g = read_result("runs/pre.yaml/graph.h5", "graph")
    assert g.precomputed and not g.has("knn_indices") and g.k == 10
    model = SAKE(metric="precomputed").fit(sp.load_npz("graph.npz"))
    assert sol.Z.tobytes() == model.embedding_.tobytes()
    assert sol.edge_stretch == model.edge_stretch_ < 0.12
    again = sake("run", "pre.yaml")
    assert again.exit_code == 0 and again.output.count("skipped") == 5
    assert sake("view", "runs/pre.yaml", "-o", "page.html").exit_code == 0
    assert sake("plot", "runs/pre.yaml/embedding.h5").exit_code == 0


def test_a_dense_square_matrix_keeps_the_k_nearest_of_each_row(graph_folder, sake):
    assert sake("run", _config("dense.yaml", {"path": "distances.npy"}, k=9)).exit_code == 0
    model = SAKE(metric="precomputed", n_neighbors=9).fit(np.load("distances.npy"))
    assert read_result("runs/dense.yaml/embedding.h5", "solve").Z.tobytes() == model.embedding_.tobytes()


@pytest.mark.parametrize(
    "data, extra, words",
    [
        ({"path": "points.npy"}, {}, "needs an n x n matrix of distances"),
        ({"generator": "swiss_roll", "n": 300}, {}, "not the points of data.generator"),
        ({"path": "graph.npz"}, {"solve": {"landmarks": 200}}, "needs point coordinates"),
        ({"path": "graph.npz"}, {"graph": {"metric": "precomputed", "components": "largest"}}, "point coordinates"),
        ({"path": "junk.npz"}, {}, "scipy.sparse.save_npz"),
        ({"path": "graph.npz"}, {"graph": {"metric": "euclidean"}}, "a distance graph, not points"),
    ],
)
def test_data_that_do_not_fit_the_metric_are_refused_before_anything_is_written(graph_folder, sake, data, extra, words):
    (graph_folder / "junk.npz").write_text("not a matrix")
    cfg = {"data": data, "graph": {"metric": "precomputed"}, "output": "runs/bad", **extra}
    with open("bad.yaml", "w") as f:
        yaml.safe_dump(cfg, f)
    result = sake("run", "bad.yaml")
    assert result.exit_code == 2 and words in result.output, result.output
    assert not os.path.exists("runs/bad")


def test_sake_transform_refuses_a_run_of_a_distance_graph(graph_folder, sake):
    assert sake("run", _config("pre.yaml", {"path": "graph.npz"})).exit_code == 0
    result = sake("transform", "pre.yaml", "--data", "points.npy", "-o", "new.h5")
    assert result.exit_code == 2 and "metric='precomputed'" in result.output
    assert not os.path.exists("new.h5")


def test_the_graph_artifact_of_a_distance_graph_fits_its_schema(graph_folder, sake):
    assert sake("run", _config("pre.yaml", {"path": "graph.npz"})).exit_code == 0
    with h5py.File("runs/pre.yaml/graph.h5") as f:
        assert "knn_indices" not in f and f.attrs["metric"] == "precomputed"
