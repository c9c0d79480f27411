"""The figure driver's smoke mode (`make figures-smoke`, as a user runs it) and `sake plot`."""

import os
import re
import shutil
import subprocess
import sys

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    """`make -C CLONE figures-smoke` from another folder, on a copy of the files the smoke run reads.

    The driver's default relative paths (``--runs runs/figures-smoke``, ``--out figures/smoke``) are used
    as the Makefile gives them; the copy keeps the repository's layout, so nothing is written into it.
    """
    tmp = tmp_path_factory.mktemp("figures")
    clone = tmp / "clone"
    for folder in ("paper", "configs"):
        shutil.copytree(os.path.join(REPO, folder), clone / folder, ignore=shutil.ignore_patterns("__pycache__"))
    (clone / "data" / "meshes").mkdir(parents=True)
    shutil.copy(os.path.join(REPO, "data", "meshes", "bar.off"), clone / "data" / "meshes")
    shutil.copy(os.path.join(REPO, "Makefile"), clone)
    elsewhere = tmp / "elsewhere"
    elsewhere.mkdir()
    proc = subprocess.run(
        ["make", "-C", str(clone), "figures-smoke"], cwd=elsewhere, capture_output=True, text=True, timeout=900
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert not any(elsewhere.iterdir())  # everything went into the clone, as `make -C` promises
    return clone


def test_the_driver_resolves_the_repository_from_any_folder(tmp_path):
    """Configs and data come from the repository; relative --out and the default --runs from the working folder."""
    env = {**os.environ, "PYTHONPATH": REPO + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.run(
        [sys.executable, "-m", "paper.figures", "--smoke", "--only", "fig02", "--out", "out"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (tmp_path / "out" / "fig02_flat_patch.png").is_file()
    assert (tmp_path / "runs" / "figures-smoke" / "fig02" / "embedding.h5").is_file()


def parse_summary(path):
    """Rows (figure, method, affine_error, rigid_error, seconds) of the summary's main table."""
    rows = []
    with open(path) as fh:
        for line in fh:
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if len(cells) == 5 and re.fullmatch(r"fig\d\d", cells[0]):
                aff, rig = (None, None) if cells[2] == "failed" else (float(cells[2]), float(cells[3]))
                rows.append((cells[0], cells[1], aff, rig, float(cells[4])))
    return rows


def test_smoke_writes_figures_and_summary(smoke):
    out = smoke / "figures" / "smoke"
    for name in ("fig02_flat_patch", "fig04_spherical_cap", "fig13_bending_bars", "fig15_s_curve_2d"):
        path = out / f"{name}.png"
        assert path.is_file() and path.stat().st_size > 5000, name
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = (out / "summary.md").read_text()
    rows = parse_summary(out / "summary.md")
    methods = {(f, m) for f, m, *_ in rows}
    assert {
        ("fig02", "SAKE"),
        ("fig02", "SpectralEmbedding (k=12)"),
        ("fig04", "SAKE"),
        ("fig15", "SAKE dim=1"),
        ("fig15", "SAKE dim=2"),
        ("fig15", "SAKE dim=3"),
    } <= methods
    sake_flat = next(r for r in rows if r[:2] == ("fig02", "SAKE"))
    assert sake_flat[2] < 1e-8  # affine precision on a flat patch
    # every row's seconds were measured: more than zero, and within the whole build's time
    built = float(re.search(r"in ([0-9.]+) s\.", text).group(1))
    assert all(0 < r[4] <= built + 1 for r in rows), (built, [r for r in rows if not 0 < r[4] <= built + 1])
    m = re.search(r"\| ratio Dijkstra / corrected \| ([0-9.]+) \|", text)
    assert m and float(m.group(1)) > 1.5  # the correction beats Dijkstra on the cap
    assert re.search(r"\| fig13 \| twist \| [0-9.e+-]+ \|", text)


def test_plot_embedding_is_deterministic(smoke, sake, tmp_path):
    art = smoke / "runs" / "figures-smoke" / "fig02" / "embedding.h5"
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    assert sake("plot", art, "-o", a).exit_code == 0
    assert sake("plot", art, "-o", b).exit_code == 0
    assert a.read_bytes() == b.read_bytes()
    r = sake("plot", art, "-o", tmp_path / "c.png", "--color", "relative_position_error")
    assert r.exit_code == 0 and (tmp_path / "c.png").is_file()


def test_plot_deformation_and_errors(smoke, sake, tmp_path):
    art = smoke / "runs" / "figures-smoke" / "fig13_0" / "deform.h5"
    r = sake("plot", art, "-o", tmp_path / "d.png", "--rest", os.path.join(REPO, "data", "meshes", "bar.off"))
    assert r.exit_code == 0 and (tmp_path / "d.png").is_file()
    r = sake("plot", smoke / "runs" / "figures-smoke" / "fig02" / "graph.h5", "-o", tmp_path / "e.png")
    assert r.exit_code == 2 and "embedding.h5" in r.output
    r = sake("plot", tmp_path / "missing.h5")
    assert r.exit_code == 2 and "does not exist" in r.output
