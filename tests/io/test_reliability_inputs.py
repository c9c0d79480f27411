"""Reliability of inputs and outputs: what `sake plot` may replace, where a run may write, which settings
both front ends refuse, transform of training rows after a landmark fit, stage hashes of resolved
settings, and the exit code of a late interrupt."""

import os
import signal
import subprocess
import sys
import time
import warnings

import h5py
import numpy as np
import pytest

from sakecli import SAKE
from sakecli.core import policy, steps
from sakecli.data.generators import swiss_roll
from sakecli.errors import SakeWarning

from ..conftest import snapshot

ROLL = {
    "data": {"generator": "swiss_roll", "n": 500, "seed": 0},
    "dim": 2,
    "graph": {"k": 10},
    "neighborhoods": {"K": 12},
}
REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _refused(res, *needles):
    assert res.exit_code == 2, res.output
    assert res.output.startswith("Error:") and "Traceback" not in res.output, res.output
    for needle in needles:
        assert needle in res.output, res.output


def _foreign_png(path):
    """A PNG that sakecli did not write (matplotlib's own, as any user's)."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(1, 1))
    fig.savefig(path)
    plt.close(fig)
    with open(path, "rb") as fh:
        return fh.read()


def _images(folder, n=120, side=12, seed=0):
    """A folder of n grey images of a bright square moving over a dark field (a 2-D family)."""
    import imageio.v3 as iio

    rng = np.random.default_rng(seed)
    os.makedirs(folder, exist_ok=True)
    yy, xx = np.mgrid[:side, :side]
    for i in range(n):
        cy, cx = rng.uniform(3, side - 3, 2)
        img = np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / 4.0)
        iio.imwrite(os.path.join(folder, f"img{i:03d}.png"), (255 * img).astype(np.uint8))


@pytest.fixture
def roll_run(sake, write_config, tmp_path):
    """A finished run of ROLL in tmp_path/run; returns the config path."""
    path = write_config(ROLL)
    assert sake("run", path, "-q").exit_code == 0
    return path


# -- sake plot replaces only its own figures -------------------------------------------------------------------------


def test_plot_never_overwrites_a_foreign_png(sake, roll_run, tmp_path):
    art = tmp_path / "run" / "embedding.h5"
    mine = tmp_path / "mine.png"
    before = _foreign_png(mine)
    _refused(sake("plot", art, "-o", mine), "is not a figure that `sake plot` wrote")
    assert mine.read_bytes() == before
    # the default output too: a foreign embedding.png next to the artifact stays
    default = tmp_path / "run" / "embedding.png"
    default.write_bytes(before)
    _refused(sake("plot", art), "embedding.png' exists")
    assert default.read_bytes() == before
    # its own figures it replaces (a rerun of the same plot)
    os.remove(default)
    assert sake("plot", art).exit_code == 0
    assert sake("plot", art).exit_code == 0 and default.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sake("plot", art, "-o", tmp_path / "new.png").exit_code == 0
    assert sake("plot", art, "-o", tmp_path / "new.png", "--color", "mds_residual").exit_code == 0


def test_plot_never_overwrites_an_input_image_of_the_run(sake, write_config, tmp_path):
    from PIL import Image, PngImagePlugin

    from sakecli.io.safety import PNG_MARKER, is_sakecli_png

    _images(str(tmp_path / "imgs"))
    # one image of the set carries the mark of sake plot's figures: it is still the run's input
    last = str(tmp_path / "imgs" / "img119.png")
    info = PngImagePlugin.PngInfo()
    info.add_text(*PNG_MARKER)
    Image.open(last).save(last, pnginfo=info)
    assert is_sakecli_png(last)
    cfg = write_config(
        {"data": {"images": str(tmp_path / "imgs")}, "dim": 2, "graph": {"k": 8}, "neighborhoods": {"K": 16}}
    )
    res = sake("run", cfg, "-q")
    assert res.exit_code == 0, res.output
    images = snapshot(str(tmp_path / "imgs"))
    art = tmp_path / "run" / "embedding.h5"
    for target in ("img000.png", "img119.png", "new.png"):
        _refused(sake("plot", art, "-o", tmp_path / "imgs" / target), "the run's image folder")
    assert snapshot(str(tmp_path / "imgs")) == images
    assert sake("run", cfg, "-q").exit_code == 0  # the next run still reads the same images


# -- the output folder is not the image folder ----------------------------------------------------------------------


@pytest.mark.parametrize("output", ["imgs", "imgs/run", "."])
def test_output_folder_and_image_folder_apart(sake, tmp_path, output):
    _images(str(tmp_path / "imgs"), n=20)
    (tmp_path / "c.yaml").write_text(f"output: {output}\ndata: {{images: imgs}}\ndim: 2\n")
    before = sorted(os.listdir(tmp_path)), snapshot(str(tmp_path / "imgs"))
    _refused(sake("run", tmp_path / "c.yaml"), "the image folder data.images", "apart from it")
    assert (sorted(os.listdir(tmp_path)), snapshot(str(tmp_path / "imgs"))) == before


# -- generator parameters ------------------------------------------------------------------------------------------

GENERATOR_VALUES = {
    "data.params={height: .nan}": "'data.params.height' must be a finite number, got nan",
    "data.params={height: .inf}": "'data.params.height' must be a finite number",
    "data.params={height: tall}": "'data.params.height' must be a number",
    "data.params={t_range: [1, .nan]}": "'data.params.t_range' [1] must be a finite number",
    "data.params={t_range: [1, 2, 3]}": "'data.params.t_range' must be a list of 2 values",
    "data.params={noise_kind: 3}": "'data.params.noise_kind' must be a string",
    "data.params={n: 10}": "set 'data.n' instead",
    "data.params={seed: 5}": "set 'data.seed' instead",
}


@pytest.mark.parametrize("override", sorted(GENERATOR_VALUES))
def test_generator_parameters_are_checked_by_type_and_finiteness(sake, write_config, tmp_path, override):
    _refused(sake("run", write_config(ROLL), "--set", override), GENERATOR_VALUES[override])
    assert not os.path.exists(tmp_path / "run")


def test_every_generator_accepts_its_own_defaults():
    import inspect

    from sakecli.io.loaders import SECTION_PARAMS, generator_params, generator_registry

    for name, fn in generator_registry().items():
        params = {k: v.default for k, v in inspect.signature(fn).parameters.items() if k not in SECTION_PARAMS}
        assert generator_params({"generator": name, "params": params}) == params


# -- one set of bounds for both front ends -----------------------------------------------------------------------------

#: (config overrides, estimator parameters, points, what the command line says, what the estimator says)
BOTH_REFUSE = [
    (["solve.modes=1000000000"], {"modes": 10**9}, 300, "must be between 1 and 200", "range [1, 200]"),
    (["solve.modes=500"], {"modes": 500}, 300, "must be between 1 and 200", "range [1, 200]"),
    (
        ["solve.modes=150"],
        {"modes": 150},
        150,
        "solve.modes = 150 must be smaller than the number of distinct points (150)",
        "modes = 150 must be smaller than the number of distinct points (150)",
    ),
    (
        ["solve.modes=1"],
        {"modes": 1},
        300,
        "'solve.modes' must be at least dim = 2",
        "'modes' must be at least n_components = 2",
    ),
    (
        ["solve.seed=1099511627776"],
        {"random_state": 2**40},
        300,
        "'solve.seed' must be between 0 and 4294967295",
        "'random_state' parameter of SAKE must be an int in the range [0, 4294967295]",
    ),
    (
        ["neighborhoods.K=3"],
        {"n_geodesic_neighbors": 3},
        300,
        "'neighborhoods.K' must be at least dim + 2 = 4",
        "'n_geodesic_neighbors' must be at least n_components + 2 = 4",
    ),
    (
        ["dim=4"],
        {"n_components": 4},
        300,
        "dim = 4 must not exceed the data's dimension D = 3",
        "n_components = 4 must not exceed n_features = 3",
    ),
    (
        ["graph.k=300"],
        {"n_neighbors": 300},
        300,
        "graph.k = 300 must be smaller than the number of distinct points",
        "n_neighbors = 300 must be smaller than the number of distinct points",
    ),
]


@pytest.fixture
def no_stage_runs(monkeypatch):
    """Make any step of the pipeline fail the test: a refusal must come before any work."""

    def forbidden(*args, **kwargs):
        raise AssertionError("a pipeline step ran before the settings were refused")

    monkeypatch.setattr(policy, "resolve_neighbors", forbidden)
    for name in ("step_graph", "step_neighborhoods", "step_local"):
        monkeypatch.setattr(steps, name, forbidden)


@pytest.mark.parametrize("overrides, params, n, cli_says, api_says", BOTH_REFUSE)
def test_both_front_ends_refuse_the_same_settings_before_any_stage(
    sake, write_config, tmp_path, no_stage_runs, overrides, params, n, cli_says, api_says
):
    cfg = write_config({**ROLL, "data": {"generator": "swiss_roll", "n": n, "seed": 0}})
    res = sake("run", cfg, *[a for o in overrides for a in ("--set", o)])
    _refused(res, cli_says)
    assert not os.path.exists(tmp_path / "run")
    X = swiss_roll(n, seed=0)[0]
    with pytest.raises(ValueError) as info:
        SAKE(**{"n_neighbors": 10, "n_geodesic_neighbors": 12, **params}).fit(X)
    assert api_says in str(info.value)


def test_the_bounds_live_in_the_parameter_table():
    from sakecli.params import BY_KEY, MAX_MODES, MAX_SEED, parameter_constraints

    assert BY_KEY["solve.modes"].high == MAX_MODES and BY_KEY["solve.seed"].high == MAX_SEED
    interval = parameter_constraints()["random_state"][0]
    assert interval.is_satisfied_by(MAX_SEED) and not interval.is_satisfied_by(MAX_SEED + 1)


# -- transform of training rows after a landmark fit ---------------------------------------------------------------

LANDMARK_ROLL = {
    "data": {"generator": "swiss_roll", "n": 600, "seed": 0, "params": {"height": 10.0}},
    "dim": 2,
    "solve": {"landmarks": 200},
}


def test_landmark_transform_of_training_rows_gives_their_z(sake, write_config, tmp_path):
    cfg = write_config(LANDMARK_ROLL)
    assert sake("run", cfg, "-q").exit_code == 0
    X = swiss_roll(600, seed=0, height=10.0)[0]
    rows = np.arange(0, 600, 12)  # 50 rows, landmarks and placed ones
    np.save(tmp_path / "rows.npy", X[rows])
    res = sake("transform", cfg, "--data", tmp_path / "rows.npy", "-o", tmp_path / "t.h5")
    assert res.exit_code == 0, res.output
    assert "(50 equal to training points)" in res.output
    with h5py.File(tmp_path / "run" / "embedding.h5") as f, h5py.File(tmp_path / "t.h5") as t:
        landmarks = set(f["landmark_rows"][:].tolist())
        assert 0 < len(landmarks & set(rows.tolist())) < 50
        assert np.array_equal(t["Z"][:], f["Z"][:][rows]) and t["snapped"][:].all()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SakeWarning)  # the self-check of a small landmark solve
        model = SAKE(landmarks=200).fit(X)
    assert np.array_equal(model.transform(X[rows]), model.embedding_[rows])
    assert not np.array_equal(model.transform(X[rows] + 1e-3), model.embedding_[rows])  # new points are placed


# -- the stage hash covers what solve.landmarks resolves to --------------------------------------------------------


def _actions(output):
    return {
        line.split()[0]: line.split()[1]
        for line in output.splitlines()
        if line.split() and line.split()[0] in ("graph", "neighborhoods", "local", "assemble", "solve")
    }


def test_landmarks_auto_then_none_skips_every_stage_where_auto_is_the_full_solve(sake, write_config):
    cfg = write_config({**ROLL, "data": {"generator": "swiss_roll", "n": 600, "seed": 0}})
    assert sake("run", cfg, "-q", "--set", "solve.landmarks=auto").exit_code == 0
    res = sake("run", cfg, "-q", "--set", "solve.landmarks=none")
    assert res.exit_code == 0 and set(_actions(res.output).values()) == {"skipped"}, res.output
    res = sake("run", cfg, "-q", "--set", "solve.landmarks=200")
    assert res.exit_code == 0 and set(_actions(res.output).values()) == {"ran"}, res.output
    res = sake("run", cfg, "-q", "--set", "solve.landmarks=auto")  # back to the full solve: from the run cache
    assert res.exit_code == 0 and set(_actions(res.output).values()) == {"restored"}, res.output


# -- a late interrupt ------------------------------------------------------------------------------------------

LATE_EXIT = """
import atexit, sys, time
atexit.register(time.sleep, 3)  # stands for the interpreter's teardown after everything is written
from sakecli.cli.main import console_main
console_main(sys.argv[1:])
"""


def test_an_interrupt_after_the_summary_exits_130_with_one_line(write_config, tmp_path):
    cfg = write_config(ROLL)
    env = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=REPO + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen(
        [sys.executable, "-c", LATE_EXIT, "run", cfg, "-q"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
        text=True,
        cwd=str(tmp_path),
    )
    try:
        lines = []
        for line in proc.stdout:
            lines.append(line)
            if line.startswith("self-check"):  # the summary is out: every artifact is written
                break
        assert lines and lines[-1].startswith("self-check"), "".join(lines)
        time.sleep(1.0)  # not a measurement: lets the command return, so the signal lands while it exits
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)  # a hang guard only
    finally:
        proc.kill()
    assert proc.returncode == 130, (proc.returncode, err)
    assert err.strip().splitlines()[-1].startswith("Interrupted:") and "Traceback" not in err, err
    assert os.path.isfile(tmp_path / "run" / "embedding.h5")


def test_an_interrupt_inside_hdf5s_write_callback_is_retried(monkeypatch):
    """HDF5 writes through safety.GuardedFile also from finalizers, where a raised interrupt is
    swallowed ('Exception ignored') and the run went on: the interrupt waits for sakecli's code."""
    import types

    from sakecli.cli import main as cli
    from sakecli.cli import signals
    from sakecli.io import safety

    def frame(code, back=None):
        return types.SimpleNamespace(
            f_code=types.SimpleNamespace(co_filename=code.co_filename, co_name=code.co_name), f_back=back
        )

    monkeypatch.setattr(signals, "INTERRUPT_RETRY_SECONDS", 30.0)
    ours = frame(cli.print_summary.__code__)
    write = frame(safety.GuardedFile.write.__code__, ours)
    try:
        try:
            assert signals.interrupt(signal.SIGINT, write) is None and signals.retry_pending
        except KeyboardInterrupt:
            pytest.fail("the interrupt was raised inside HDF5's write callback")
        with pytest.raises(KeyboardInterrupt):
            signals.interrupt(signal.SIGALRM, ours)
    finally:
        signals.stop_retry()
    assert not signals.retry_pending
