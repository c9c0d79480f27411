"""What a new user meets first: config paths, failed runs, messages in each front end's names, ties."""

import os
import re

import h5py
import numpy as np
import pytest
import yaml

from sakecli import SAKE
from sakecli.data.generators import swiss_roll
from sakecli.params import PARAMS

from ..conftest import snapshot

ROLL = {"dim": 2, "graph": {"k": 10}, "neighborhoods": {"K": 12}}
#: estimator names that are not also the last part of a config key
ESTIMATOR_ONLY = sorted({p.name for p in PARAMS if p.name} - {p.key.rsplit(".", 1)[-1] for p in PARAMS if p.key})
ESTIMATOR_WORDS = re.compile(r"\b(" + "|".join(ESTIMATOR_ONLY) + r")\b")


def write(folder, cfg, name="cfg.yaml"):
    os.makedirs(folder, exist_ok=True)
    path = os.path.join(folder, name)
    with open(path, "w") as fh:
        yaml.safe_dump(cfg, fh)
    return path


def test_config_paths_are_relative_to_the_config_folder(sake, tmp_path, monkeypatch):
    X, _ = swiss_roll(500, seed=0)
    project = tmp_path / "project" / "cfg"
    project.mkdir(parents=True)
    np.save(project / "points.npy", X)
    path = write(str(project), {**ROLL, "output": "../runs/roll", "data": {"path": "points.npy"}})
    monkeypatch.chdir(tmp_path)  # a folder above the config's
    res = sake("run", "project/cfg/cfg.yaml", "-q")
    assert res.exit_code == 0, res.output
    assert os.path.isfile(tmp_path / "project" / "runs" / "roll" / "embedding.h5")
    assert not os.path.exists(tmp_path / "runs")
    # --set paths are the command line's: relative to the working directory
    res = sake("run", path, "-q", "--set", "output=elsewhere")
    assert res.exit_code == 0, res.output
    assert os.path.isfile(tmp_path / "elsewhere" / "embedding.h5")


def test_failed_run_leaves_the_output_folder_as_it_was(sake, tmp_path):
    X, _ = swiss_roll(300, seed=0)
    np.save(tmp_path / "points.npy", X)
    fresh = tmp_path / "fresh"
    res = sake(
        "run",
        write(
            str(tmp_path), {**ROLL, "output": "fresh", "graph": {"k": 400}, "data": {"path": "points.npy"}}, "bad.yaml"
        ),
    )
    assert res.exit_code == 2 and "graph.k = 400" in res.output
    assert not os.path.exists(fresh)  # no folder, no lock file
    good = write(str(tmp_path), {**ROLL, "output": "run", "data": {"path": "points.npy"}}, "good.yaml")
    assert sake("run", good, "-q").exit_code == 0
    os.remove(tmp_path / "run" / ".sake.lock")
    before = sorted(os.listdir(tmp_path / "run")), snapshot(str(tmp_path / "run"))
    res = sake("run", good, "--set", "neighborhoods.K=400")
    assert res.exit_code == 2 and "neighborhoods.K = 400" in res.output
    assert (sorted(os.listdir(tmp_path / "run")), snapshot(str(tmp_path / "run"))) == before


def _cli_messages(sake, tmp_path):
    """Outputs of the command line's error and warning paths."""
    X, _ = swiss_roll(300, seed=0)
    np.save(tmp_path / "points.npy", X)
    patch = X[np.argsort(np.linalg.norm(X - X[0], axis=1))[:40]]  # a small piece far away
    np.save(tmp_path / "two.npy", np.r_[X, patch + 100.0])
    base = {**ROLL, "output": "run", "data": {"path": "points.npy"}}
    cases = [
        {"graph": {"k": 400}},
        {"neighborhoods": {"K": 400}},
        {"neighborhoods": {"K": 2}},
        {"dim": 4},
        {"dim": 0},
        {"graph": {"k": 0}},
        {"local": {"chunk_size": 0}},
        {"solve": {"tol": -1.0}},
        {"solve": {"modes": 1}},
        {"graph": {"components": "some"}},
        {"graph": {"algorithm": "fast"}},
        {"data": {"path": "two.npy"}, "graph": {"k": 5, "components": "refuse"}},
        {"data": {"path": "missing.npy"}},
    ]
    outputs = []
    for i, case in enumerate(cases):
        res = sake("run", write(str(tmp_path), {**base, **case}, f"bad{i}.yaml"))
        assert res.exit_code == 2, (case, res.output)
        outputs.append(res.output)
    # (the far piece spans two layers of the sparse roll, so the data count as noisy: not projected here,
    # so that the components stay those of the points as given)
    res = sake(
        "run",
        write(
            str(tmp_path),
            {
                **base,
                "output": "two",
                "data": {"path": "two.npy"},
                "graph": {"k": 5, "denoise": "none"},
                "neighborhoods": {"K": 50},
            },
            "two.yaml",
        ),
        "-q",
    )
    assert res.exit_code == 0, res.output
    outputs.append(res.output)
    return outputs


def test_cli_messages_never_name_an_estimator_parameter(sake, tmp_path):
    outputs = _cli_messages(sake, tmp_path)
    assert any("graph.k" in o for o in outputs) and any("neighborhoods.K" in o for o in outputs)
    # the two warnings of a disconnected run, even with --quiet
    assert "3 components of sizes 300, 30, 10" in outputs[-1]
    assert "30 points (K = 29), 10 points (K = 9)" in outputs[-1]
    assert [o for o in outputs if ESTIMATOR_WORDS.search(o)] == []


def _binary_images(n=240, side=7, seed=0):
    """Binary images of a moving 3 x 3 square with a random pixel flipped: many tied distances."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        img = np.zeros((side, side), np.uint8)
        r, c = rng.integers(0, side - 2, size=2)
        img[r : r + 3, c : c + 3] = 1
        img.flat[rng.integers(side * side)] ^= 1
        out.append(img)
    return np.unique(np.array(out).reshape(n, -1), axis=0).reshape(-1, side, side)


def test_same_images_as_npy_and_png_give_bit_identical_z(sake, tmp_path):
    import imageio.v3 as iio

    images = _binary_images()
    (tmp_path / "png").mkdir()
    for i, img in enumerate(images):
        iio.imwrite(tmp_path / "png" / f"img{i:04d}.png", img * 255)
    np.save(tmp_path / "x.npy", images.reshape(len(images), -1).astype(np.float64))  # float64 0/1
    cfg = {"dim": 2, "graph": {"k": 8}, "neighborhoods": {"K": 16}}
    a = sake("run", write(str(tmp_path), {**cfg, "output": "npy", "data": {"path": "x.npy"}}, "a.yaml"), "-q")
    b = sake("run", write(str(tmp_path), {**cfg, "output": "png_run", "data": {"images": "png"}}, "b.yaml"), "-q")
    assert a.exit_code == 0 and b.exit_code == 0, a.output + b.output
    with h5py.File(tmp_path / "npy" / "embedding.h5") as fa, h5py.File(tmp_path / "png_run" / "embedding.h5") as fb:
        assert np.array_equal(fa["Z"][:], fb["Z"][:])
    X = images.reshape(len(images), -1)
    Z64 = SAKE(n_neighbors=8, n_geodesic_neighbors=16).fit_transform(X.astype(np.float64))
    Z32 = SAKE(n_neighbors=8, n_geodesic_neighbors=16).fit_transform(X.astype(np.float32))
    assert np.array_equal(Z64, Z32)


@pytest.mark.filterwarnings("ignore::sakecli.errors.SakeWarning")
def test_digits_cli_defaults_lay_the_two_components_side_by_side(sake, tmp_path):
    from sklearn.datasets import load_digits

    from ..test_sklearn import component_layout

    np.save(tmp_path / "digits.npy", load_digits().data)
    res = sake("run", write(str(tmp_path), {"output": "run", "data": {"path": "digits.npy"}, "graph": {"k": 6}}), "-q")
    assert res.exit_code == 0, res.output
    assert "2 components of sizes 1770, 27" in res.output
    with h5py.File(tmp_path / "run" / "embedding.h5") as f, h5py.File(tmp_path / "run" / "graph.h5") as g:
        Z, labels = f["Z"][:], g["labels"][:][g["inverse"][:]]
    overlap, ratio = component_layout(Z, labels)
    assert not overlap and ratio <= 1.0


def test_a_process_that_compiles_a_kernel_says_so_once():
    import subprocess
    import sys
    import textwrap

    script = textwrap.dedent("""
        from numba import njit
        from sakecli.core.kernels.jit import announce_first_compile

        announce_first_compile()

        def foreign(x):
            return x - 1

        njit(foreign)(1)  # not sakecli's: no line
        print("after foreign", flush=True)
        for name in ("first", "second"):
            def kernel(x):
                return x + 1
            kernel.__module__ = "sakecli.core.probe"  # as a kernel of the package (numba's cache lacks it)
            njit(kernel)(1)
    """)
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stderr.count("compiling the numerical kernels") == 1
    assert "sake compile" in res.stderr


def test_a_run_on_a_warm_kernel_cache_says_nothing_of_compiling(sake, tmp_path):
    import subprocess
    import sys

    path = write(str(tmp_path), {**ROLL, "output": "run", "data": {"generator": "swiss_roll", "n": 300}})
    assert sake("run", path).exit_code == 0  # compiles what the cache lacks, if anything
    res = subprocess.run(
        [sys.executable, "-m", "sakecli", "run", path, "--force"], capture_output=True, text=True, timeout=300
    )  # a new process: every kernel loaded from numba's cache
    assert res.returncode == 0, res.stderr
    assert "ran" in res.stdout and "compiling" not in res.stderr


def test_knn_ties_are_broken_by_index_whatever_the_search():
    from sklearn.neighbors import NearestNeighbors

    from sakecli.core.graph import knn

    X = _binary_images().reshape(-1, 49).astype(np.float64)

    def raw(alg):
        return NearestNeighbors(n_neighbors=9, algorithm=alg).fit(X).kneighbors(X)[1]

    assert (raw("brute") != raw("kd_tree")).mean() > 0.1  # scikit-learn's searches order ties differently
    ind, dist = knn(X, 8)
    for Y in (X, X.astype(np.float32), (X * np.float32(1 / 255)).astype(np.float32)):
        for alg in ("brute", "kd_tree", "ball_tree"):
            assert np.array_equal(knn(Y, 8, alg)[0], ind)
    ties = dist[:, 1:] == dist[:, :-1]
    assert ties.mean() > 0.5 and np.all(ind[:, 1:][ties] > ind[:, :-1][ties])


def test_the_nearest_index_finds_the_exact_nearest_of_every_search_as_the_oracle_does():
    from sakecli.core.graph import NearestIndex

    rng = np.random.default_rng(7)
    X, Q = rng.standard_normal((400, 3)), rng.standard_normal((50, 3))
    d2 = ((Q[:, None, :] - X[None, :, :]) ** 2).sum(axis=2)
    want = np.sort(np.sqrt(d2), axis=1)[:, :6]
    for alg in ("auto", "kd_tree", "ball_tree", "brute"):
        index = NearestIndex(X, alg)
        dist, ind = index.kneighbors(Q, 6)
        assert ind.dtype == np.int64 and ind.shape == (50, 6)
        assert np.allclose(dist, want) and np.allclose(np.sqrt(np.take_along_axis(d2, ind, 1)), want)
        assert np.array_equal(index(Q, 6), ind) and index(Q[:1], 1).shape == (1, 1)
    assert NearestIndex(X).algorithm == "kd_tree" and NearestIndex(rng.standard_normal((40, 30))).algorithm == "brute"


def test_plot_without_truth_colours_by_distortion_and_shows_thumbnails(sake, tmp_path, monkeypatch):
    import imageio.v3 as iio

    from sakecli.cli import plot
    from sakecli.io.hdf5 import read_result

    (tmp_path / "png").mkdir()
    for i, img in enumerate(_binary_images()):
        iio.imwrite(tmp_path / "png" / f"img{i:04d}.png", img * 255)
    cfg = {"output": "run", "data": {"images": "png"}, "dim": 2, "graph": {"k": 8}, "neighborhoods": {"K": 16}}
    assert sake("run", write(str(tmp_path), cfg), "-q").exit_code == 0
    sol = read_result(str(tmp_path / "run" / "embedding.h5"), "solve")
    c, label = plot.truth_or_distortion(sol)
    assert label == "relative_position_error (no ground truth)"
    assert np.array_equal(c, sol.relative_position_error) and np.ptp(c) > 0
    drawn = []
    monkeypatch.setattr(plot, "save", lambda fig, out: drawn.append(fig) or out)
    res = sake("plot", str(tmp_path / "run" / "embedding.h5"))
    assert res.exit_code == 0, res.output
    from matplotlib.offsetbox import AnnotationBbox

    boxes = [a for a in drawn[0].axes[0].artists if isinstance(a, AnnotationBbox)]
    assert len(boxes) == plot.THUMBNAILS
    assert "no ground truth" in drawn[0].axes[1].get_ylabel()


def test_gram_knn_breaks_boundary_ties_by_index():
    from sakecli.core.graph import knn, knn_from_gram

    X = _binary_images().reshape(-1, 49).astype(np.float64)
    ind, _ = knn_from_gram(X @ X.T, 8)  # integer Gram matrix: the tied distances are exactly equal
    assert np.array_equal(ind, knn(X, 8)[0])
