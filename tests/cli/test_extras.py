"""The core install without its extras: the core features run with dask, distributed, zarr, plotly, matplotlib
and trimesh refused at import, and each optional feature says which extra to install."""

import os
import subprocess
import sys
import textwrap

import pytest
import yaml

#: the libraries of the extras (pyproject.toml [project.optional-dependencies])
BLOCKED = ("dask", "distributed", "zarr", "plotly", "matplotlib", "trimesh")

#: prepended to every script: a finder that refuses the extras' libraries, as if they were not installed
BLOCKER = textwrap.dedent(f"""
    import sys

    class RefuseExtras:
        blocked = {BLOCKED!r}

        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in self.blocked:
                raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
            return None

    sys.meta_path.insert(0, RefuseExtras())
""")


def run_blocked(script, *args, cwd=None):
    """Run ``script`` (Python source) in a fresh interpreter with the extras refused."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
    return subprocess.run(
        [sys.executable, "-c", BLOCKER + textwrap.dedent(script), *map(str, args)],
        capture_output=True,
        text=True,
        env=env,
        cwd=cwd,
        timeout=300,
    )


def sake_blocked(*args, cwd=None):
    """``sake ARGS`` with the extras refused."""
    return run_blocked(
        "from sakecli.cli.main import console_main\nsys.argv = ['sake'] + sys.argv[1:]\nconsole_main()\n",
        *args,
        cwd=cwd,
    )


def test_core_features_run_without_the_extras(tmp_path):
    cfg = tmp_path / "roll.yaml"
    cfg.write_text(
        yaml.safe_dump(
            {
                "output": "run",
                "dim": 2,
                "data": {"generator": "swiss_roll", "n": 300, "seed": 0, "params": {"height": 5.0}},
            }
        )
    )
    result = run_blocked(
        """
        import numpy as np
        from sakecli import SAKE
        from sakecli.cli.main import main
        from sakecli.data.generators import swiss_roll

        X, U = swiss_roll(300, seed=0, height=5.0)
        model = SAKE(n_components=2)
        Z = model.fit_transform(X)
        assert Z.shape == (300, 2) and np.isfinite(Z).all()
        assert model.transform(X[:5] + 1e-3).shape == (5, 2)
        main.main(["run", sys.argv[1], "-q"], standalone_mode=False)  # sake run, in this process
        loaded = sorted(m for m in sys.modules if m.split(".")[0] in RefuseExtras.blocked)
        print("loaded", loaded)
    """,
        cfg,
        cwd=tmp_path,
    )
    assert result.returncode == 0, result.stderr
    assert "loaded []" in result.stdout
    assert (tmp_path / "run" / "embedding.h5").is_file()
    assert "affine_error" in result.stdout


def test_deform_of_a_point_set_runs_without_trimesh(tmp_path):
    import numpy as np

    from sakecli.core.deform.mesh import bar_mesh

    V, _ = bar_mesh(segments=8)
    np.save(tmp_path / "points.npy", V)
    bottom = np.flatnonzero(V[:, 2] < 0.2).tolist()
    top = np.flatnonzero(V[:, 2] > V[:, 2].max() - 0.2).tolist()
    cfg = tmp_path / "deform.yaml"
    cfg.write_text(
        yaml.safe_dump(
            {
                "output": "run",
                "input": "points.npy",
                "mesh_out": "out.npy",
                "handles": [
                    {"name": "bottom", "indices": bottom},
                    {"name": "top", "indices": top, "motion": {"translate": [0.0, 0.2, 0.0]}},
                ],
            }
        )
    )
    result = sake_blocked("deform", cfg, "-q")
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "run" / "out.npy").is_file()


@pytest.fixture(scope="module")
def fitted_run(tmp_path_factory):
    """A small finished run (made with every library present)."""
    from click.testing import CliRunner

    from sakecli.cli.main import main

    folder = tmp_path_factory.mktemp("extras")
    cfg = folder / "roll.yaml"
    cfg.write_text(
        yaml.safe_dump(
            {
                "output": "run",
                "dim": 2,
                "data": {"generator": "swiss_roll", "n": 300, "seed": 0, "params": {"height": 5.0}},
            }
        )
    )
    result = CliRunner().invoke(main, ["run", str(cfg), "-q"], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return folder


@pytest.mark.parametrize(
    "args, extra",
    [
        (("view", "run"), "view"),
        (("plot", "run/embedding.h5"), "plot"),
        (("run", "roll.yaml", "--set", "engine.kind=dask", "--force"), "dask"),
    ],
)
def test_a_missing_extra_is_named_with_exit_code_2(fitted_run, args, extra):
    before = {name: os.path.getmtime(fitted_run / "run" / name) for name in os.listdir(fitted_run / "run")}
    result = sake_blocked(*args, cwd=fitted_run)
    assert result.returncode == 2, result.stderr
    assert result.stderr.startswith("Error: ")
    assert f'pip install "sakecli[{extra}]"' in result.stderr
    assert "Traceback" not in result.stderr
    after = {name: os.path.getmtime(fitted_run / "run" / name) for name in os.listdir(fitted_run / "run")}
    assert after == before  # nothing written, nothing replaced


def test_a_mesh_file_needs_the_mesh_extra(tmp_path):
    from sakecli.core.deform.mesh import bar_mesh
    from sakecli.io.mesh import write_geometry

    write_geometry(str(tmp_path / "bar.off"), *bar_mesh(segments=8))
    cfg = tmp_path / "deform.yaml"
    cfg.write_text(
        yaml.safe_dump(
            {
                "output": "run",
                "input": "bar.off",
                "handles": [{"name": "bottom", "box": {"min": [-1, -1, -1], "max": [1, 1, 0.2]}}],
            }
        )
    )
    result = sake_blocked("deform", cfg, "-q")
    assert result.returncode == 2, result.stderr
    assert 'pip install "sakecli[mesh]"' in result.stderr
    assert not (tmp_path / "run").exists()


def test_python_features_raise_import_error_naming_the_extra():
    result = run_blocked("""
        import numpy as np
        import sakecli
        from sakecli.extras import MissingExtraError

        try:
            sakecli.view(np.zeros((5, 2)))
        except ImportError as exc:
            assert isinstance(exc, MissingExtraError)
            print("message:", exc)
    """)
    assert result.returncode == 0, result.stderr
    assert 'pip install "sakecli[view]"' in result.stdout
