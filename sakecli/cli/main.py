"""The ``sake`` command: a thin click shell over the stage layer."""

import atexit
import functools
import os
import signal
import sys

import click

from .._version import __version__
from ..core.steps import STEPS
from ..errors import SakeError
from ..run.config import load_config
from .signals import (
    INTERRUPTED,
    INTERRUPTS,
    console_interrupt,
    console_state,
    exit_now_if_native_calls_run,
    interrupt,
    stop_retry,
)

# the stage layer (h5py, scipy, numba, ...) is imported by the commands that run stages, so that
# `sake --help`, `sake inspect` and a refused config start at once (tests/cli/test_startup.py)


def _echo(text):
    """A line on stdout that never fails the command: once the reader has gone (``sake run CONFIG | head -1``)
    stdout is pointed at the null device and the command goes on to its end."""
    try:
        click.echo(text)
    except BrokenPipeError:
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            os.close(devnull)
        except (OSError, ValueError, AttributeError):  # no file descriptor (a test runner's stream)
            pass


def _fail(message):
    click.echo(f"Error: {message}", err=True)
    sys.exit(2)


def handle_errors(fn):
    """Turn user errors into 'Error: ...' on stderr and exit code 2."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        from ..core.native import end_on_signal_in_gil_calls

        old = {sig: signal.signal(sig, interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
        end_on_signal_in_gil_calls(True)
        try:
            return fn(*args, **kwargs)
        except SakeError as exc:
            _fail(str(exc))
        except KeyboardInterrupt:
            click.echo(INTERRUPTED, err=True)
            exit_now_if_native_calls_run(130)
            sys.exit(130)
        except MemoryError:
            _fail("out of memory; lower local.chunk_size or use fewer points")
        except OSError as exc:
            if exc.errno is None:
                raise
            where = f" '{exc.filename}'" if exc.filename else ""
            _fail(f"cannot access{where}: {exc.strerror or exc}")
        finally:
            console_state["finished"] = True
            end_on_signal_in_gil_calls(False)
            stop_retry()
            for sig, handler in old.items():
                signal.signal(sig, handler if handler is not None else signal.SIG_DFL)

    return wrapper


def config_options(fn):
    fn = click.option(
        "--set",
        "overrides",
        multiple=True,
        metavar="KEY=VALUE",
        help="Override a config key, e.g. --set neighborhoods.K=30 (repeatable).",
    )(fn)
    fn = click.option("--quiet", "-q", is_flag=True, help="No progress messages on stderr.")(fn)
    fn = click.argument("config", type=click.Path(dir_okay=False))(fn)
    return fn


def _stage_line(stage, action, seconds, reason):
    _echo(f"{stage:14s} {action:8s} {seconds:8.2f} s   ({reason})")


def print_summary(run):
    """Final lines of `sake run`: the embedding and its errors against ground truth."""

    sol = run.load("solve")
    rows, cols = sol.shape_of("Z")  # not read: a landmark run's Z may be large
    lines = [
        f"embedding      {run.path('solve')}  Z {rows} x {cols}",
        "eigenvalues    " + " ".join(f"{v:.3e}" for v in sol.eigenvalues),
        f"diagnostics    mds_residual {sol.mean_mds_residual:.2e} (mean), relative_position_error "
        f"{sol.mean_relative_position_error:.2e} (mean), selection ambiguity {sol.selection_ambiguity:.2f}",
        f"self-check     distortion {sol.check_distortion:.2e} (median), folded {sol.check_folded:.3f}, foreign "
        f"neighbours {sol.check_foreign:.3f}, spectral gap {sol.spectral_gap:.3g} "
        f"({'passed' if not sol.check_failures else 'FAILED'})",
    ]
    if sol.n_outliers:
        lines.append(
            f"outliers       {sol.n_outliers} input rows lie off the manifold: left out of the graph and the "
            f"solve, their rows of Z {OUTLIER_ROWS[run.load('graph').outliers or 'place']} (graph.outliers; graph.h5 "
            f"'outlier')"
        )
    if sol.has("edge_stretch"):
        lines.append(f"edge_stretch   {sol.edge_stretch:.3e}  (median relative change of the distance graph's edges)")
    if sol.has("spectral_failures"):
        lines.append(
            f"finish         started from the graph's geodesic distances: the spectral start's output failed "
            f"{len(sol.spectral_failures)} checks (median distortion {sol.spectral_distortion:.2e})"
        )
    for key in ("affine_error", "rigid_error"):
        if sol.has(key):
            lines.append(f"{key:14s} {getattr(sol, key):.3e}")
    _echo("\n".join(lines))


#: what the summary says of the outliers' rows, by graph.outliers
OUTLIER_ROWS = {"place": "placed by the out-of-sample map", "nan": "NaN", "keep": "embedded"}


#: the sections of `sake --help`, in order, each with its commands in order (every command is in one)
HELP_SECTIONS = (
    ("Pipeline (run, or one stage at a time in this order)", ("run",) + tuple(stage.name for stage in STEPS)),
    ("Tools", ("transform", "dimension", "deform")),
    ("Look at results", ("inspect", "plot", "view")),
    ("Setup", ("init", "info", "compile")),
)


class SectionedGroup(click.Group):
    """A click group whose help lists its commands by task (:data:`HELP_SECTIONS`), not alphabetically."""

    sections = HELP_SECTIONS

    def list_commands(self, ctx):
        ordered = [name for _, names in self.sections for name in names if name in self.commands]
        return ordered + sorted(set(self.commands) - set(ordered))

    def format_commands(self, ctx, formatter):
        listed = set()
        width = max(len(name) for name in self.commands)  # one column for every section
        limit = formatter.width - 6 - width
        for title, names in self.sections + (("Other", tuple(sorted(self.commands))),):
            rows = []
            for name in names:
                command = self.commands.get(name)
                if command is None or command.hidden or name in listed:
                    continue
                listed.add(name)
                rows.append((name.ljust(width), command.get_short_help_str(limit)))
            if rows:
                with formatter.section(title):
                    formatter.write_dl(rows)


@click.group(cls=SectionedGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="sake")
def main():
    """SAKE: spectral affine-kernel embeddings.

    Each stage reads and writes HDF5 artifacts in the config's output folder;
    `sake run CONFIG` runs every stage that is missing or stale.
    """


@main.command()
@config_options
@click.option("--force", is_flag=True, help="Rerun every stage, fresh or not.")
@click.option(
    "--verify",
    is_flag=True,
    help="Rehash every artifact before trusting it, even one unchanged since it was last verified.",
)
@click.option(
    "--scheduler",
    metavar="ADDRESS",
    default=None,
    help="Run the landmark placement on the Dask cluster at ADDRESS (e.g. tcp://host:8786); "
    "the same as --set engine.kind=dask --set engine.scheduler=ADDRESS.",
)
@handle_errors
def run(config, quiet, overrides, force, verify, scheduler):
    """Run every missing or stale stage of CONFIG; skip fresh ones."""
    if scheduler is not None:  # an empty address is refused by the config check, not taken for none
        overrides = tuple(overrides) + ("engine.kind=dask", f"engine.scheduler='{scheduler}'")
    cfg = load_config(config, overrides)
    from ..run.report import Reporter
    from ..run.runner import run_all

    _, r = run_all(cfg, force=force, reporter=Reporter(quiet), on_stage=_stage_line, verify=verify)
    print_summary(r)
    # with k and K left to the defaults, sake run has tried the other pairs itself
    auto = cfg["graph"]["k"] is None and cfg["neighborhoods"]["K"] is None
    warn_about_result(r.load("solve"), suggest=not auto)


def warn_about_result(sol, suggest=True):
    """The self-check's failures of an embedding (its solve result) on stderr: never silenced by --quiet."""
    from ..core.policy import folded_graph_warning

    failures = sol.check_failures or []
    for failure in failures:
        click.echo(f"warning: {failure}", err=True)
    folded = folded_graph_warning(sol.edge_stretch) if sol.has("edge_stretch") else None
    if folded:
        click.echo(f"warning: {folded}", err=True)
    if failures:
        pairs = (sol.suggested_neighbors or []) if suggest else []
        tries = " or ".join(f"--set graph.k={k} --set neighborhoods.K={K}" for k, K in pairs)
        click.echo(
            "warning: this embedding failed its self-check (embedding.h5 attrs check_*, per-point "
            "dataset 'distortion'); check dim with `sake dimension`" + (f", or rerun with {tries}" if tries else ""),
            err=True,
        )


def add_stage_commands(group, table):
    """One command ``sake <name>`` per stage of ``table`` (:data:`sakecli.core.steps.STEPS`), in order."""
    for stage in table:
        _stage_command(group, stage.name, stage.help)


def _stage_command(group, stage, doc):
    @config_options
    @handle_errors
    def command(config, quiet, overrides):
        cfg = load_config(config, overrides)
        from ..run.report import Reporter
        from ..run.runner import run_stage

        result, seconds = run_stage(cfg, stage, Reporter(quiet))
        _echo(f"{stage:14s} ran      {seconds:8.2f} s   -> {result.artifact.path}")
        if stage == "solve":
            warn_about_result(result)

    command.__doc__ = doc
    return group.command(name=stage)(command)


add_stage_commands(main, STEPS)


@main.command()
@click.argument("file", type=click.Path(dir_okay=False))
@handle_errors
def inspect(file):
    """Print an artifact's datasets, shapes and provenance."""
    from ..io.hdf5 import describe

    if not os.path.exists(file):
        raise SakeError(f"'{file}' does not exist")
    _echo(describe(file))


@main.command()
@config_options
@click.option(
    "--data",
    "data_path",
    required=True,
    type=click.Path(),
    help="New points (.npy, .csv, .h5 with X and optional truth U, .mat, or a folder of images) "
    "with the training data's D.",
)
@click.option(
    "-o",
    "--output",
    "out_path",
    required=True,
    type=click.Path(dir_okay=False),
    help="HDF5 file to write (Z, neighbors, weights, mds_residual, snapped).",
)
@handle_errors
def transform(config, quiet, overrides, data_path, out_path):
    """Place new points into the fitted embedding of CONFIG without refitting."""
    from ..run.report import Reporter
    from ..run.transform import transform_file

    cfg = load_config(config, overrides)
    path, datasets, attrs = transform_file(cfg, data_path, out_path, Reporter(quiet), config_path=config)
    Z = datasets["Z"]
    _echo(f"transform      {path}  Z {Z.shape[0]} x {Z.shape[1]}  ({attrs['n_snapped']} equal to training points)")
    if "affine_error_training_frame" in attrs:
        _echo(f"affine_error   {attrs['affine_error_training_frame']:.3e}  (in the training points' frame)")


@main.command()
@config_options
@click.option(
    "--max-dim", type=click.IntRange(min=1), default=None, help="Largest dimension considered (default min(D, 6))."
)
@handle_errors
def dimension(config, quiet, overrides, max_dim):
    """Estimate the intrinsic dimension of CONFIG's data, with the evidence."""
    from ..run.dimension import describe_dimension, dimension_of

    cfg = load_config(config, overrides)
    _echo("\n".join(describe_dimension(dimension_of(cfg, max_dim))))


@main.command()
@config_options
@handle_errors
def deform(config, quiet, overrides):
    """Deform a mesh or point set from moved handles (deform.h5 + the deformed mesh)."""
    from ..run.deform import run_deform
    from ..run.deform_config import load_deform_config
    from ..run.report import Reporter

    cfg = load_deform_config(config, overrides)
    r = run_deform(cfg, Reporter(quiet))
    res = r["result"]
    for step, action, seconds, reason in r["steps"]:
        _echo(f"{step:21s} {action:8s} {seconds:8.2f} s   ({reason})")
    lines = [
        f"deform         {r['path']}",
        f"mesh           {r['mesh_path']}",
        f"handle error   {res.max_handle_residual:.3e} (of the bounding-box diagonal)",
        "timings        " + "  ".join(f"{k} {v:.3f} s" for k, v in res.timings.items()),
    ]
    for key in ("edge_length_rms", "volume_change"):
        if res.has(key):
            lines.append(f"{key:14s} {getattr(res, key):+.4f}")
    if res.frames:
        lines.append(
            f"frames         {res.n_frames} in {os.path.join(cfg['output'], 'frames')} "
            f"({r['frames_ran']} computed, {res.n_frames - r['frames_ran']} reused; largest handle error "
            f"{max(res.frame_residual):.3e})"
        )
    _echo("\n".join(lines))


@main.command()
@click.argument("artifact", type=click.Path(dir_okay=False))
@click.option(
    "-o",
    "--output",
    "out_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="PNG to write (default: the artifact's path with .png).",
)
@click.option(
    "--color",
    type=click.Choice(["truth", "mds_residual", "relative_position_error"]),
    default="truth",
    show_default=True,
    help="Colour an embedding by its ground truth or a per-point diagnostic.",
)
@click.option(
    "--rest",
    "rest_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="deform.h5 only: the input mesh or point set, drawn as 'before'.",
)
@handle_errors
def plot(artifact, out_path, color, rest_path):
    """Draw an embedding.h5 / transform.h5 (coloured) or a deform.h5 (before/after) into a PNG."""
    from .plot import plot_artifact

    _echo(f"plot           {plot_artifact(artifact, out_path, color, rest_path)}")


@main.command()
@click.argument("run", metavar="RUN_FOLDER_OR_ARTIFACT", type=click.Path())
@click.option(
    "-o",
    "--output",
    "out_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="HTML page to write (default: view.html in the run folder).",
)
@click.option(
    "--color",
    default=None,
    metavar="KEY",
    help="Colour by truth, truth[j], distortion, mds_residual, relative_position_error, component, "
    "or a .npy/.csv/.txt file of one value per point (the page offers the others too).",
)
@handle_errors
def view(run, out_path, color):
    """One self-contained interactive HTML page of an embedding (2-D/3-D) or a deformation."""
    from .view_run import write_view

    _echo(f"view           {write_view(run, out_path, color)}")


@main.command()
@click.argument("folder", type=click.Path(file_okay=False))
@handle_errors
def init(folder):
    """Write a commented example config (and the small files it reads) into FOLDER."""
    from .init import demo_files, write_demo

    described = demo_files()
    for path in write_demo(folder):
        click.echo(f"wrote          {path}  ({described[os.path.basename(path)]})")
    config = os.path.join(folder, "config.yaml")
    click.echo(f"next           sake run {config}")


@main.command()
@handle_errors
def info():
    """Versions, the sparse solver, the BLAS and its threads, numba's threads and kernel cache."""
    from .info import describe_install

    click.echo(describe_install())


@main.command(name="compile")
@click.option("--quiet", "-q", is_flag=True, help="Only the final line.")
@handle_errors
def compile_command(quiet):
    """Compile every numerical kernel once for this install (numba's cache; NUMBA_CACHE_DIR honoured)."""
    from .compile_kernels import compile_all

    total = compile_all(report=None if quiet else lambda line: click.echo(line))
    click.echo(f"compiled       every kernel in {total:.1f} s (cached for every later process)")


def _flush():
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed or broken pipe: nothing more can be said
            pass


def console_main(args=None):
    """The `sake` command: :func:`main`, then an exit whose code no late interrupt can change.

    An interrupt (SIGINT, SIGTERM) at any moment before the process ends gives
    exit code 130 and the one line :data:`INTERRUPTED`.  Inside a command
    :func:`handle_errors` handles it; once the command has returned an
    interrupt is only counted (:func:`console_interrupt`), both signals are
    then blocked, the output is flushed and the exit handlers run, a signal
    that arrived meanwhile turns the exit code into 130, and the process ends
    by ``os._exit``: the interpreter's own teardown (about a second of
    finalizers), where an interrupt gave exit code 0 or death by the signal,
    is not run.
    """
    for sig in INTERRUPTS:
        signal.signal(sig, console_interrupt)
    said = False
    try:
        try:
            code = main.main(args, standalone_mode=False)
        finally:
            console_state["finished"] = True
    except SystemExit as exc:
        code = exc.code
        said = code == 130  # handle_errors printed the line
    except click.ClickException as exc:
        exc.show()
        code = exc.exit_code
    except (KeyboardInterrupt, click.Abort):
        console_state["finished"] = console_state["caught"] = True
        code = 130
    signal.pthread_sigmask(signal.SIG_BLOCK, INTERRUPTS)  # from here an interrupt waits to be counted
    console_state["finished"] = True
    stop_retry()
    code = code if isinstance(code, int) else (0 if code is None else 1)
    _flush()
    atexit._run_exitfuncs()
    if console_state["caught"] or set(INTERRUPTS) & signal.sigpending():
        if not said:
            click.echo(INTERRUPTED, err=True)
        code = 130
    _flush()
    os._exit(code)


if __name__ == "__main__":  # pragma: no cover
    console_main()
