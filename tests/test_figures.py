"""The figure driver's smoke mode and `sake plot`."""

import os
import re

import pytest

from sakecli import figures

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    """One smoke run of the figure driver (small inputs, a few figures) from the repository root."""
    tmp = tmp_path_factory.mktemp("figures")
    cwd = os.getcwd()
    os.chdir(REPO)
    try:
        figures.main(["--smoke", "--out", str(tmp / "figures"), "--runs", str(tmp / "runs")])
    finally:
        os.chdir(cwd)
    return tmp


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
    out = smoke / "figures"
    for name in ("fig02_flat_patch", "fig04_spherical_cap", "fig13_bending_bars", "fig15_s_curve_2d"):
        path = out / f"{name}.png"
        assert path.is_file() and path.stat().st_size > 5000, name
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = (out / "summary.md").read_text()
    rows = parse_summary(out / "summary.md")
    methods = {(f, m) for f, m, *_ in rows}
    assert {("fig02", "SAKE"), ("fig02", "SpectralEmbedding (k=12)"), ("fig04", "SAKE"),
            ("fig15", "SAKE dim=1"), ("fig15", "SAKE dim=2"), ("fig15", "SAKE dim=3")} <= methods
    sake_flat = next(r for r in rows if r[:2] == ("fig02", "SAKE"))
    assert sake_flat[2] < 1e-8  # affine precision on a flat patch
    # every row's seconds were measured: more than zero, and within the whole build's time
    built = float(re.search(r"in ([0-9.]+) s\.", text).group(1))
    assert all(0 < r[4] <= built + 1 for r in rows), (built, [r for r in rows if not 0 < r[4] <= built + 1])
    m = re.search(r"\| ratio Dijkstra / corrected \| ([0-9.]+) \|", text)
    assert m and float(m.group(1)) > 1.5  # the correction beats Dijkstra on the cap
    assert re.search(r"\| fig13 \| twist \| [0-9.e+-]+ \|", text)


def test_plot_embedding_is_deterministic(smoke, sake, tmp_path):
    art = smoke / "runs" / "fig02" / "embedding.h5"
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    assert sake("plot", art, "-o", a).exit_code == 0
    assert sake("plot", art, "-o", b).exit_code == 0
    assert a.read_bytes() == b.read_bytes()
    r = sake("plot", art, "-o", tmp_path / "c.png", "--color", "relative_position_error")
    assert r.exit_code == 0 and (tmp_path / "c.png").is_file()


def test_plot_deformation_and_errors(smoke, sake, tmp_path):
    art = smoke / "runs" / "fig13_0" / "deform.h5"
    r = sake("plot", art, "-o", tmp_path / "d.png", "--rest", os.path.join(REPO, "data", "meshes", "bar.off"))
    assert r.exit_code == 0 and (tmp_path / "d.png").is_file()
    r = sake("plot", smoke / "runs" / "fig02" / "graph.h5", "-o", tmp_path / "e.png")
    assert r.exit_code == 2 and "embedding.h5" in r.output
    r = sake("plot", tmp_path / "missing.h5")
    assert r.exit_code == 2 and "does not exist" in r.output
