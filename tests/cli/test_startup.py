"""The command line starts at once: help, inspect and refused configs leave the numerical stack unimported.

Each case runs in a fresh interpreter and lists the heavy modules it ended up importing; the
times themselves are measured by benchmarks/bench_startup.py, not here.
"""

import json
import subprocess
import sys

import pytest

#: modules that `sake --help`, `sake inspect` and a refused config must not import
HEAVY = ("sklearn", "numba", "dask", "scipy.sparse.linalg", "matplotlib", "plotly")

PROBE = """
import json, sys
from sakecli.cli.main import main
try:
    main({args!r}, standalone_mode=True)
except SystemExit as exc:
    code = exc.code
else:
    code = 0
print(json.dumps({{"code": code, "loaded": [m for m in {heavy!r} if m in sys.modules]}}))
"""


def probe(args, cwd):
    """Run ``sake ARGS`` in a fresh interpreter; return (exit code, heavy modules imported, stderr)."""
    out = subprocess.run(
        [sys.executable, "-c", PROBE.format(args=list(args), heavy=HEAVY)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=120,
    )
    result = json.loads(out.stdout.strip().splitlines()[-1])
    return result["code"], result["loaded"], out.stderr


def test_import_of_the_cli_leaves_the_numerical_stack_out():
    code = f"import sys, sakecli.cli.main; print([m for m in {HEAVY!r} if m in sys.modules])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


@pytest.mark.parametrize(
    "body, message",
    [
        ("output: out\ndata: {generator: swiss_roll, n: 100}\ngraph: {kk: 3}\n", "unknown config key 'graph.kk'"),
        ("output: out\ndata: {generator: swiss_roll, n: 100}\nneighborhoods: {K: 2}\n", "at least dim + 2"),
        ("output: out\ndata: {generator: swiss_roll, n: 100}\nsolve: {method: lu}\n", "solve.method"),
        ("output: out\ndata: {generator: swiss_roll, n: 100}\ndim: two\n", "dim"),
    ],
)
def test_a_refused_config_imports_no_numerical_library(tmp_path, body, message):
    (tmp_path / "bad.yaml").write_text(body)
    code, loaded, err = probe(["run", "bad.yaml"], tmp_path)
    assert code == 2 and message in err, err
    assert loaded == []
    assert not (tmp_path / "out").exists()


def test_help_and_inspect_import_no_numerical_library(tmp_path):
    from sakecli.io.hdf5 import write_artifact

    code, loaded, _ = probe(["--help"], tmp_path)
    assert (code, loaded) == (0, [])
    import numpy as np

    write_artifact(
        str(tmp_path / "neighborhoods.h5"),
        "neighborhoods",
        {"index": np.zeros((3, 2), np.int64), "distance": np.zeros((3, 2))},
        {"K": 1},
    )
    code, loaded, err = probe(["inspect", "neighborhoods.h5"], tmp_path)
    assert (code, loaded) == (0, []), err


def test_every_stage_has_its_command_in_order():
    import click

    from sakecli.cli.main import add_stage_commands, main
    from sakecli.core.steps import STEPS, Step

    assert all(main.commands[s.name].help == s.help and s.help for s in STEPS)
    # a new row of the table gets its command by itself
    group = click.Group()
    add_stage_commands(group, STEPS + (Step("smooth", ("solve",), (), (), "solve", "Smooth Z."),))
    assert list(group.commands) == [s.name for s in STEPS] + ["smooth"]
    assert group.commands["smooth"].help == "Smooth Z."
