"""The package around the algorithm: sake init, sake info, sake compile, the sections of sake --help,
python -m sakecli, and the files a release carries."""

import os
import subprocess
import sys

import h5py
import pytest
import yaml

from sakecli.cli.main import HELP_SECTIONS, main

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_init_writes_a_commented_config_that_runs(sake, tmp_path):
    folder = tmp_path / "demo"
    res = sake("init", folder)
    assert res.exit_code == 0, res.output
    assert sorted(os.listdir(folder)) == ["bar.off", "config.yaml", "deform.yaml", "roll.h5"]
    text = (folder / "config.yaml").read_text()
    assert text.count("#") > 10  # commented
    cfg = yaml.safe_load(text)
    assert cfg["data"]["path"] == "roll.h5" and cfg["dim"] == 2
    with h5py.File(folder / "roll.h5") as f:
        assert f["X"].shape == (2000, 3) and f["U"].shape == (2000, 2)
    assert f"sake run {folder / 'config.yaml'}" in res.output
    from sakecli.run.config import load_config
    from sakecli.run.deform_config import load_deform_config

    assert load_config(str(folder / "config.yaml"), ())["output"] == str(folder / "run")
    assert load_deform_config(str(folder / "deform.yaml"), ())["input"] == str(folder / "bar.off")


def test_init_deform_config_bends_the_shipped_bar(sake, tmp_path):
    folder = tmp_path / "demo"
    assert sake("init", folder).exit_code == 0
    res = sake("deform", folder / "deform.yaml", "-q", "--set", "refine=2")
    assert res.exit_code == 0, res.output
    assert (folder / "deform" / "deform.h5").is_file()


def test_init_refuses_to_overwrite_and_writes_nothing(sake, tmp_path):
    folder = tmp_path / "demo"
    folder.mkdir()
    (folder / "config.yaml").write_text("mine\n")
    res = sake("init", folder)
    assert res.exit_code == 2
    assert "already exist" in res.output and "config.yaml" in res.output
    assert sorted(os.listdir(folder)) == ["config.yaml"]
    assert (folder / "config.yaml").read_text() == "mine\n"
    (tmp_path / "file").write_text("x")
    res = sake("init", tmp_path / "file")
    assert res.exit_code == 2 and (tmp_path / "file").read_text() == "x"


def test_info_names_the_solver_the_blas_and_the_kernels(sake):
    res = sake("info")
    assert res.exit_code == 0, res.output
    out = res.output
    assert "sakecli        0.1.0" in out
    from sakecli.core.solve import cholmod_available

    assert ("CHOLMOD" if cholmod_available() else "SuperLU") in out.split("sparse solver")[1].splitlines()[0]
    blas = out.split("BLAS and OpenMP (threadpoolctl)")[1].split("numba")[0]
    assert "blas" in blas and "threads" in blas
    assert "compiled and cached" in out and "NUMBA_NUM_THREADS" in out
    for name in ("numpy", "scipy", "scikit-learn", "numba", "threadpoolctl", "plotly", "trimesh"):
        assert f"  {name} " in out


def test_cached_kernels_follow_numba_cache_dir(tmp_path):
    script = "from sakecli.cli.compile_kernels import cache_folder, cached_kernels\nprint(cache_folder()); print(*cached_kernels())"
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=120)
    assert res.returncode == 0, res.stderr
    folder, counts = res.stdout.splitlines()
    assert folder.startswith(str(tmp_path))
    cached, total = map(int, counts.split())
    assert cached == 0 and total > 40  # an empty cache folder holds no kernel


def test_compile_reports_each_group_and_the_cache(monkeypatch):
    from sakecli.cli import compile_kernels as kernel_cache
    from sakecli.data.generators import swiss_roll
    from sakecli.estimator import SAKE

    X = swiss_roll(300, seed=0, height=5.0)[0]
    monkeypatch.setattr(kernel_cache, "_embedding_workloads", lambda: [("a small fit", lambda: SAKE().fit(X))])
    monkeypatch.setattr(kernel_cache, "_deform_workloads", lambda: [])
    lines = []
    seconds = kernel_cache.compile_all(lines.append)
    assert seconds > 0
    assert lines[0].startswith("numba cache    ") and lines[0].endswith(kernel_cache.cache_folder())
    assert lines[1].startswith("compiled       a small fit: ") and " s" in lines[1]
    assert lines[-1].startswith("cached         ") and "kernels" in lines[-1]


@pytest.mark.slow
def test_compile_command_reaches_every_kernel_from_an_empty_cache(tmp_path):
    # an empty cache: a kernel only the tests reach would be cached by them, and pass unseen
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))
    res = subprocess.run([sys.executable, "-m", "sakecli", "compile"], capture_output=True, text=True, env=env)
    assert res.returncode == 0, res.stderr
    for label in ("embedding", "denoise", "landmark placement", "transform", "precomputed", "deform", "deform frames"):
        assert f"compiled       {label}" in res.stdout
    script = "from sakecli.cli.compile_kernels import cached_kernels\nprint(*cached_kernels())"
    counts = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=120)
    cached, total = map(int, counts.stdout.split())
    assert cached == total, f"{total - cached} kernels the workloads do not reach"


def test_help_lists_the_commands_in_sections_in_order(sake):
    out = sake("--help").output
    titles = [title for title, _ in HELP_SECTIONS]
    assert [out.index(f"{t}:") for t in titles] == sorted(out.index(f"{t}:") for t in titles)
    pipeline = out.split(f"{titles[0]}:")[1].split(f"{titles[1]}:")[0]
    names = [line.split()[0] for line in pipeline.strip().splitlines()]
    assert names == ["run", "graph", "neighborhoods", "local", "assemble", "solve"]
    tools = out.split(f"{titles[1]}:")[1].split(f"{titles[2]}:")[0]
    assert [line.split()[0] for line in tools.strip().splitlines()] == ["transform", "dimension", "deform"]
    look = out.split(f"{titles[2]}:")[1].split(f"{titles[3]}:")[0]
    assert [line.split()[0] for line in look.strip().splitlines()] == ["inspect", "plot", "view"]
    listed = [line.split()[0] for line in out.split("Options:")[1].splitlines()[3:] if line.startswith("  ")]
    assert sorted(listed) == sorted(main.commands)  # every command once, none left out


def test_python_m_sakecli_is_the_command():
    res = subprocess.run([sys.executable, "-m", "sakecli", "--help"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert "Pipeline" in res.stdout and "init" in res.stdout
    res = subprocess.run([sys.executable, "-m", "sakecli", "--version"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0 and "0.1.0" in res.stdout


def test_release_files_are_there():
    with open(os.path.join(ROOT, "LICENSE")) as fh:
        text = fh.read()
    assert text.startswith("MIT License") and "the sakecli authors" in text
    with open(os.path.join(ROOT, "CITATION.cff")) as fh:
        cff = yaml.safe_load(fh)
    paper = cff["preferred-citation"]
    assert paper["title"] == "Spectral Affine-Kernel Embeddings" and paper["year"] == 2017
    assert [a["family-names"] for a in paper["authors"]] == ["Budninskiy", "Liu", "Tong", "Desbrun"]
    with open(os.path.join(ROOT, "CHANGELOG.md")) as fh:
        changelog = fh.read()
    assert "## [Unreleased]" in changelog and "## [0.1.0]" in changelog


@pytest.mark.slow
def test_the_wheel_carries_the_package_data(tmp_path):
    import zipfile

    res = subprocess.run(
        [sys.executable, "-m", "build", "--wheel", "--outdir", str(tmp_path), ROOT],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    (wheel,) = tmp_path.glob("sakecli-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for name in (
        "sakecli/cli/templates/config.yaml",
        "sakecli/cli/templates/deform.yaml",
        "sakecli/data/meshes/bar.off",
        "sakecli/__main__.py",
    ):
        assert name in names
    assert any(n.endswith("licenses/LICENSE") for n in names)
    assert not any(n.endswith((".nbi", ".nbc")) for n in names)  # no compiled kernels of this machine
