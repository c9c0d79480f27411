import os

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from sakecli.cli.main import main


@pytest.fixture
def write_config(tmp_path):
    """Write a YAML config into tmp_path and return its path; output defaults to tmp_path/run."""

    def write(cfg, name="config.yaml"):
        cfg = dict(cfg)
        cfg.setdefault("output", str(tmp_path / "run"))
        path = tmp_path / name
        path.write_text(yaml.safe_dump(cfg))
        return str(path)

    return write


@pytest.fixture
def sake():
    """Invoke the CLI through click's runner; returns the Result."""
    runner = CliRunner()

    def invoke(*args):
        return runner.invoke(main, [str(a) for a in args], catch_exceptions=False)

    return invoke


def snapshot(folder):
    """{name: bytes} of every file of a folder (for byte-identity checks)."""
    out = {}
    if os.path.isdir(folder):
        for name in sorted(os.listdir(folder)):
            path = os.path.join(folder, name)
            if os.path.isfile(path) and not name.startswith(".sake.lock"):
                with open(path, "rb") as fh:
                    out[name] = fh.read()
    return out


@pytest.fixture
def rng():
    return np.random.default_rng(0)


def landmark_fit_of(X, k, K):
    """The LandmarkFit of the full embedding of the rows X (landmarks) at (k, K), as the chain builds it."""
    from sakecli.core.embed import embed_points
    from sakecli.core.landmarks import landmark_fit
    from sakecli.params import EmbedOptions

    opts = EmbedOptions.from_values({"graph.k": k, "neighborhoods.K": K, "solve.landmarks": "none"})
    emb = embed_points(X, opts)
    return landmark_fit(emb, X, emb.solve.Z[emb.graph.unique_rows], opts)
