"""Every shipped config in configs/ runs from another working folder, as a user calls it.

The configs name their output and inputs relative to their own folder (``../runs/...``,
``../data/...``). Each one is run from a copy of the repository's layout (so nothing is written into
the repository) with the config path given relative to an unrelated working folder; the overrides only
shrink the inputs, never the paths.
"""

import glob
import os
import shutil

import numpy as np
import pytest
import yaml

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
CONFIGS = sorted(os.path.basename(p) for p in glob.glob(os.path.join(REPO, "configs", "*.yaml")))

#: overrides that keep each run small; a config not named here runs as shipped
SMALLER = {
    "demo_swiss_roll.yaml": ["data.n=400"],
    "fig02_flat_patch.yaml": ["data.n=300"],
    "fig03_s_shape_hole.yaml": ["data.n=400"],
    "fig04_spherical_cap.yaml": ["data.params.n_rings=6"],
    "fig05_swiss_roll_irregular.yaml": ["data.n=400"],
    "fig06_two_bumps.yaml": ["data.params.n_side=16"],
    "fig07_swiss_roll_sparse_noise.yaml": ["data.n=400"],
    "fig08_swiss_roll_gaussian_noise.yaml": ["data.n=400", "neighborhoods.K=40"],
    "fig10_s_shape_variable_density.yaml": ["data.n=400"],
    "fig15_s_curve_2d.yaml": ["data.n=300"],
    "scale_swiss_roll_1m.yaml": ["data.n=2000"],
}
IMAGE_FOLDERS = {"fig11_faces.yaml": "faces", "fig12_lightstage.yaml": "lightstage"}


def blob_images(folder, n, size=12, seed=0):
    """n small grayscale PNGs of a Gaussian blob at random positions: a 2-manifold in pixel space."""
    import imageio.v3 as iio

    os.makedirs(folder)
    rng = np.random.default_rng(seed)
    centres = rng.uniform(3, size - 3, (n, 2))
    yy, xx = np.mgrid[:size, :size]
    for i, (cy, cx) in enumerate(centres):
        img = np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / 8.0)
        iio.imwrite(os.path.join(folder, f"img_{i:03d}.png"), (255 * img).astype(np.uint8))


@pytest.fixture(scope="module")
def clone(tmp_path_factory):
    """The repository's configs/ and data/meshes/ in a fresh folder, with small image folders beside them."""
    root = tmp_path_factory.mktemp("clone")
    shutil.copytree(os.path.join(REPO, "configs"), root / "configs")
    shutil.copytree(os.path.join(REPO, "data", "meshes"), root / "data" / "meshes")
    for sub in IMAGE_FOLDERS.values():
        blob_images(str(root / "data" / sub), 120)
    return root


@pytest.mark.parametrize("name", CONFIGS)
def test_shipped_config_runs_from_another_folder(name, clone, tmp_path, monkeypatch, sake):
    with open(clone / "configs" / name) as fh:
        cfg = yaml.safe_load(fh)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    config = os.path.relpath(clone / "configs" / name, elsewhere)
    sets = [a for o in SMALLER.get(name, []) for a in ("--set", o)]
    command = "deform" if "input" in cfg else "run"
    res = sake(command, config, "-q", *sets)
    assert res.exit_code == 0, res.output[-2000:]
    output = clone / "configs" / cfg["output"]
    assert (output / ("deform.h5" if command == "deform" else "embedding.h5")).is_file()
    assert not any(elsewhere.iterdir())  # nothing lands in the working folder
    assert sake(command, config, "-q", *sets).exit_code == 0  # the rerun, from the same folder, skips
