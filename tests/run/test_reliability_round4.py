"""Reliability, round four (issue 31): no write through a planted link, no silent hole in the data, nothing of
the user's counted as sakecli's, a closed stdout or a vanished input named, every signal honoured.

The signals (M1) are in tests/run/test_reliability_runtime.py beside the earlier ones.
"""

import errno
import json
import os
import subprocess
import sys

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sakecli.data.generators import swiss_roll
from sakecli.io import hdf5 as art
from sakecli.io import safety

from ..conftest import snapshot

ROLL = {
    "data": {"generator": "swiss_roll", "n": 400, "seed": 0},
    "dim": 2,
    "graph": {"k": 10},
    "neighborhoods": {"K": 14},
}
ARTIFACTS = ("graph.h5", "neighborhoods.h5", "local.h5", "assemble.h5", "embedding.h5")


def _bytes(path):
    with open(path, "rb") as fh:
        return fh.read()


@pytest.fixture
def victim(tmp_path):
    """A user's file that a link planted by someone else points at."""
    path = tmp_path / "precious.txt"
    path.write_text("the user's own file\n")
    return path


def _refused(res, *needles):
    assert res.exit_code == 2, res.output
    assert res.output.startswith("Error:") and "Traceback" not in res.output, res.output
    for needle in needles:
        assert needle in res.output, res.output


# -- M2: temporaries created exclusively, never through a link ---------------------------------------------------


def test_temporary_names_are_unpredictable_and_created_exclusively(tmp_path, victim, monkeypatch):
    import tempfile

    target = str(tmp_path / "graph.h5")
    planted = tmp_path / f".graph.h5{safety.TEMP_TAG}planted1"
    planted.symlink_to(victim)
    names = iter(["planted1", "fresh001"])
    monkeypatch.setattr(tempfile, "_get_candidate_names", lambda: names)  # the next name is the planted one
    fd, tmp = safety.open_temp(target)
    os.write(fd, b"x")
    os.close(fd)
    assert os.path.basename(tmp) == f".graph.h5{safety.TEMP_TAG}fresh001" and os.path.islink(planted)
    assert victim.read_text() == "the user's own file\n"
    monkeypatch.undo()
    a, b = safety.open_temp(target), safety.open_temp(target)
    for fd, _ in (a, b):
        os.close(fd)
    assert a[1] != b[1] and str(os.getpid()) not in os.path.basename(a[1])


def test_links_at_the_old_predictable_temporary_names_are_never_written_through(sake, write_config, tmp_path, victim):
    run = tmp_path / "run"
    run.mkdir()
    names = [*ARTIFACTS, "view.html"]
    for name in names:  # where 6f49797 wrote its temporaries: .NAME.sakecli-tmp-PID
        (run / f".{name}.sakecli-tmp-{os.getpid()}").symlink_to(victim)
    cfg = write_config(ROLL)
    assert sake("run", cfg, "-q").exit_code == 0
    assert sake("view", str(run)).exit_code == 0
    assert victim.read_text() == "the user's own file\n"
    for name in names:
        assert safety.is_regular_file(run / name) and not os.path.islink(run / name)


def test_an_artifact_that_is_a_link_is_refused_even_when_fresh(sake, write_config, tmp_path):
    cfg = write_config(ROLL)
    assert sake("run", cfg, "-q").exit_code == 0
    run = tmp_path / "run"
    os.replace(run / "local.h5", tmp_path / "elsewhere.h5")
    (run / "local.h5").symlink_to(tmp_path / "elsewhere.h5")
    before = _bytes(tmp_path / "elsewhere.h5")
    res = sake("run", cfg, "-q")
    _refused(res, "local.h5", "link")
    assert _bytes(tmp_path / "elsewhere.h5") == before and os.path.islink(run / "local.h5")


# -- M4: the cache prunes only what it wrote -----------------------------------------------------------------------


def test_cache_pruning_removes_only_the_caches_own_files(sake, write_config, tmp_path):
    cfg = write_config(ROLL)
    cache = tmp_path / "run" / ".sake-cache"
    cache.mkdir(parents=True)
    foreign = {".notes": b"mine", "graph-mine.h5": b"not an entry", ".graph.h5.sakecli-tmp-abc": b"mine too"}
    for name, data in foreign.items():
        (cache / name).write_bytes(data)
    with h5py.File(cache / "graph-0123456789abcdef0123456789abcdef.h5", "w") as f:  # an HDF5 file of the user's
        f["X"] = np.zeros(3)
    foreign["graph-0123456789abcdef0123456789abcdef.h5"] = _bytes(cache / "graph-0123456789abcdef0123456789abcdef.h5")
    for k in (8, 9, 10, 11, 12):  # more (k, K) pairs than the cache keeps per stage: pruning runs
        assert sake("run", cfg, "-q", "--set", f"graph.k={k}").exit_code == 0
    for name, data in foreign.items():
        assert _bytes(cache / name) == data, name
    assert len([n for n in os.listdir(cache) if n.startswith("graph-") and n not in foreign]) == 3


# -- M5: ownership by the marker at its fixed place ----------------------------------------------------------------


def test_a_user_file_that_mentions_the_marker_is_never_replaced(sake, write_config, tmp_path):
    cfg = write_config(ROLL)
    assert sake("run", cfg, "-q").exit_code == 0
    notes = tmp_path / "notes.html"
    notes.write_text(f"<p>my notes on sakecli: every file starts with {safety.MAGIC}</p>\n")
    before = _bytes(notes)
    _refused(sake("view", str(tmp_path / "run"), "-o", str(notes)), "never overwrites a file it did not write")
    data = tmp_path / "new.npy"
    np.save(data, swiss_roll(50, seed=3)[0])
    report = tmp_path / "report.h5"
    report.write_bytes(b"my report " + safety.MAGIC.encode() + b" " * 2000)
    _refused(sake("transform", cfg, "--data", str(data), "-o", str(report)), "never overwrites")
    assert _bytes(notes) == before and _bytes(report).startswith(b"my report")
    # sakecli's own page and result are still replaced
    page = tmp_path / "page.html"
    assert sake("view", str(tmp_path / "run"), "-o", str(page)).exit_code == 0
    assert sake("view", str(tmp_path / "run"), "-o", str(page)).exit_code == 0
    out = tmp_path / "t.h5"
    assert sake("transform", cfg, "--data", str(data), "-o", str(out)).exit_code == 0
    assert _bytes(out).startswith(safety.HEAD_MARKER)
    with open(out, "r+b") as fh:  # damaged: HDF5 cannot open it, the marker at the head still says whose it is
        fh.truncate(1000)
    assert safety.is_sakecli_file(str(out))
    assert sake("transform", cfg, "--data", str(data), "-o", str(out)).exit_code == 0


# -- M7: ctime in the cheap status, --verify reaches the remembered pair ---------------------------------------


def test_an_edit_in_place_that_keeps_size_and_mtime_is_verified(write_config, tmp_path):
    from sakecli.run.config import load_config
    from sakecli.run.report import Reporter
    from sakecli.run.runner import run_all

    cfg = load_config(write_config(ROLL))
    run_all(cfg, reporter=Reporter(quiet=True))
    path = tmp_path / "run" / "neighborhoods.h5"
    with h5py.File(path, "r") as f:
        offset = f["distance"].id.get_offset()
    info = os.stat(path)
    with open(path, "r+b") as fh:  # one float of the data changed, the size kept
        fh.seek(offset + 8 * 3)
        value = fh.read(8)
        fh.seek(offset + 8 * 3)
        fh.write(bytes(b ^ 0x40 for b in value))
    os.utime(path, ns=(info.st_atime_ns, info.st_mtime_ns))  # and the mtime set back
    assert os.stat(path).st_size == info.st_size and os.stat(path).st_mtime_ns == info.st_mtime_ns
    report, _ = run_all(cfg, reporter=Reporter(quiet=True))
    assert {s: a for s, a, _, _ in report}["neighborhoods"] in ("ran", "restored")


# -- M3: a Zarr store with a hole -------------------------------------------------------------------------------


def test_a_zarr_store_with_a_missing_chunk_is_refused_before_any_stage(sake, write_config, tmp_path):
    import zarr

    X, U = swiss_roll(2000, seed=0)
    store = tmp_path / "roll.zarr"
    group = zarr.open_group(str(store), mode="w")
    group.create_array("X", shape=X.shape, chunks=(200, 3), dtype="f8")[:] = X
    group.create_array("U", shape=U.shape, chunks=(200, 2), dtype="f8")[:] = U
    os.remove(store / "X" / "c" / "3" / "0")  # rows 600:800 lost
    res = sake("run", write_config({**ROLL, "data": {"path": str(store)}}), "-q")
    _refused(res, "1 of its 10 chunks missing", "roll.zarr")
    assert not os.path.exists(tmp_path / "run" / "graph.h5")


# -- M12: a vanished input ---------------------------------------------------------------------------------------


def test_a_data_file_that_vanishes_during_a_run_is_named_as_such(tmp_path):
    from sakecli.errors import DataError
    from sakecli.io.sources import RowSource

    path = tmp_path / "X.npy"
    np.save(path, swiss_roll(100, seed=0)[0])
    source = RowSource("npy", str(path))
    os.remove(path)
    with pytest.raises(DataError, match="X.npy' is gone"):
        source.read(0, 10)
    # and an artifact being written when an input vanishes does not take the blame
    with pytest.raises(FileNotFoundError), art.ArtifactWriter(str(tmp_path / "out" / "graph.h5"), "graph"):
        raise FileNotFoundError(errno.ENOENT, "No such file or directory", str(path))


# -- M13: a closed stdout ----------------------------------------------------------------------------------------


def test_a_closed_stdout_never_aborts_a_run(write_config, tmp_path):
    cfg = write_config(ROLL)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [os.getcwd(), os.environ.get("PYTHONPATH")]))}
    proc = subprocess.Popen(
        [sys.executable, "-m", "sakecli.cli.main", "run", cfg], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env
    )
    proc.stdout.readline()  # `| head -1`
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=300) == 0, err
    assert "Error" not in err and "Broken pipe" not in err
    assert safety.is_regular_file(tmp_path / "run" / "embedding.h5")


# -- M15: a truth of another width -----------------------------------------------------------------------------


def test_a_named_truth_of_another_width_than_dim_is_refused(sake, write_config, tmp_path):
    X, U = swiss_roll(400, seed=0)
    path = tmp_path / "roll.h5"
    with h5py.File(path, "w") as f:
        f["X"], f["U"], f["U3"] = X, U, X  # U3: three columns
    res = sake("run", write_config({**ROLL, "data": {"path": str(path), "truth": "U3"}}), "-q")
    _refused(res, "'U3' (data.truth)", "3 columns, but dim = 2")
    assert snapshot(str(tmp_path / "run")) == {}
    assert sake("run", write_config({**ROLL, "data": {"path": str(path), "truth": "U"}}), "-q").exit_code == 0


# -- untried cases (issue 31, item 3) ----------------------------------------------------------------------------


def test_a_long_frame_sequence_gets_one_size_note():
    from sakecli.run.deform_config import frames_size_note

    note = frames_size_note(10_000, 3314, 40)  # the bar: about 1.6 GB
    assert "10000 frames of 3314 vertices" in note and "1.6 GB" in note and "frames.count" in note
    assert frames_size_note(100, 3314, 40) is None  # the shipped sequences: no note


@pytest.mark.parametrize("failure", ["ENOSPC", "EROFS"], ids=["full disk", "read-only cache folder"])
def test_a_cache_that_cannot_be_written_leaves_the_run_and_the_cache_consistent(
    sake, write_config, tmp_path, monkeypatch, failure
):
    """A full disk while the run cache links its entries, or a read-only cache folder (simulated: the tests
    may run as root, whom permissions do not stop), costs the cache only: the run ends as it would."""
    from sakecli.run import cache as run_cache

    cfg = write_config(ROLL)
    code = getattr(errno, failure)
    real_link = os.link

    def link(src, dst, *a, **k):
        if f"{os.sep}.sake-cache{os.sep}" in str(dst):
            raise OSError(code, os.strerror(code), str(dst))
        return real_link(src, dst, *a, **k)

    def open_temp(path, *a, **k):
        raise OSError(code, os.strerror(code), str(path))

    monkeypatch.setattr(os, "link", link)
    monkeypatch.setattr(run_cache, "open_temp", open_temp)
    res = sake("run", cfg, "-q")
    assert res.exit_code == 0, res.output
    cache = tmp_path / "run" / ".sake-cache"
    assert not [n for n in os.listdir(cache) if safety.TEMP_TAG in n or n.endswith(".h5")]  # nothing half-made
    monkeypatch.undo()
    report = sake("run", cfg)
    assert report.exit_code == 0 and report.output.count("skipped") == 5, report.output
    assert sake("run", cfg, "-q", "--set", "graph.k=11").exit_code == 0  # and the cache works again
    assert len([n for n in os.listdir(cache) if n.endswith(".h5")]) == 5


# -- the planted-link sweep (issue 31, item 2) ---------------------------------------------------------------------
#
# Every file sakecli writes, with a link to a user's file or a foreign file planted at its final name or at the
# temporary name it is written through first: never followed, never replaced.  At a final name the command is
# refused (exit 2) where the file is the command's output, and the file is left alone (the command ends as it
# would, exit 0) where it is the run cache's; at a temporary name the command ends as it would, through another
# temporary name.  The neighbour memory (.sake-cache/neighbors.json) has its own sweep of special files in
# tests/run/test_reliability_runtime.py (test_a_special_or_huge_file_at_the_memory_s_name_is_never_read).

#: written path -> (the command that writes it, the exit code with a file planted at its final name)
WRITTEN = {
    **{f"run/{name}": ("run", 2) for name in ARTIFACTS},
    "run/.sake-cache/ENTRY": ("run", 0),
    "run/.sake-cache/verified.json": ("run", 0),
    "run/view.html": ("view", 2),
    "run/embedding.png": ("plot", 2),
    "t.h5": ("transform", 2),
    "deform/deform.h5": ("deform", 2),
    "deform/deformed.off": ("deform", 2),
    "deform/frames/deformed_0002.off": ("deform", 2),
}
FAST_SWEEP = {
    ("run/embedding.h5", "link", "temporary"),
    ("run/view.html", "link", "final"),
    ("run/.sake-cache/verified.json", "link", "final"),
    ("deform/frames/deformed_0002.off", "link", "temporary"),
}
#: a mesh `sake deform` wrote is known by its name in deform.h5 (mesh_file, frames_written) and by the digest of
#: the bytes it wrote there (mesh_digests): a user's file put under that name is refused, not taken for the mesh
SWEEP = [
    pytest.param(
        path,
        planted,
        where,
        id=f"{path}-{planted}-{where}",
        marks=() if (path, planted, where) in FAST_SWEEP else (pytest.mark.slow,),
    )
    for path in WRITTEN
    for planted in ("link", "foreign")
    for where in ("final", "temporary")
]


@pytest.fixture(scope="module")
def sweep_root(tmp_path_factory):
    """A finished run, its page, figure and transform, and a finished deform with frames, in one folder whose
    configs name their paths relative to it (so a copy of it is a working copy)."""
    import yaml
    from click.testing import CliRunner

    from sakecli.cli.main import main
    from sakecli.core.deform.mesh import bar_mesh
    from sakecli.io.mesh import write_geometry

    root = tmp_path_factory.mktemp("sweep")
    (root / "run.yaml").write_text(yaml.safe_dump({**ROLL, "output": "run"}))
    np.save(root / "new.npy", swiss_roll(40, seed=5)[0])
    V, F = bar_mesh(segments=8)
    write_geometry(str(root / "bar.off"), V, F)
    top = {"motion": {"axis": [0, 1, 0], "angle": 10, "center": [0, 0, 4]}}
    (root / "deform.yaml").write_text(
        yaml.safe_dump(
            {
                "input": "bar.off",
                "output": "deform",
                "refine": 2,
                "handles": [
                    {"name": "bottom", "box": {"min": [-1, -1, -1], "max": [1, 1, 0.2]}},
                    {"name": "top", "box": {"min": [-1, -1, 3.8], "max": [1, 1, 5]}},
                ],
                "frames": {"keyframes": [{"top": top}, {"top": {**top, "motion": {**top["motion"], "angle": 20}}}]},
            }
        )
    )
    old = os.getcwd()
    os.chdir(root)
    try:
        for args in _commands():
            res = CliRunner().invoke(main, list(args), catch_exceptions=False)
            assert res.exit_code == 0, (args, res.output)
    finally:
        os.chdir(old)
    return root


def _commands(which=None):
    table = {
        "run": ("run", "run.yaml", "-q"),
        "view": ("view", "run"),
        "plot": ("plot", "run/embedding.h5"),
        "transform": ("transform", "run.yaml", "--data", "new.npy", "-o", "t.h5"),
        "deform": ("deform", "deform.yaml", "-q"),
    }
    return [table[which]] if which else list(table.values())


def _planted_name(folder, path):
    """The final name a sweep case plants at (a cache entry: the embedding's)."""
    if not path.endswith("ENTRY"):
        return folder / path
    cache = folder / "run" / ".sake-cache"
    return cache / next(n for n in os.listdir(cache) if n.startswith("solve-"))


@pytest.mark.parametrize("path, planted, where", SWEEP)
def test_planted_link_sweep(sweep_root, tmp_path, monkeypatch, path, planted, where):
    import shutil
    import tempfile

    from click.testing import CliRunner

    from sakecli.cli.main import main

    folder = tmp_path / "copy"
    shutil.copytree(sweep_root, folder, symlinks=True)
    victim = tmp_path / "victim.txt"
    victim.write_text("the user's own file\n")
    foreign = f"a user's notes that mention {safety.MAGIC}\n"
    command, refused = WRITTEN[path]
    final = _planted_name(folder, path)
    if command == "run":  # the file is written again: the embedding is computed or restored
        (folder / "run" / "embedding.h5").unlink()
        if path.endswith(".h5") and "sake-cache" not in path:
            final.unlink(missing_ok=True)
            shutil.rmtree(folder / "run" / ".sake-cache")  # computed, not restored
    elif command == "deform" and where == "temporary":  # the last step runs again and writes every file
        for name in ("deform.h5", "deformed.off"):
            os.remove(folder / "deform" / name)
        for name in os.listdir(folder / "deform" / "frames"):
            os.remove(folder / "deform" / "frames" / name)
    if where == "final":
        final.unlink(missing_ok=True)
        target = final
    else:  # written through the temporary name its first try draws
        suffix = final.suffix if final.suffix in (".off", ".obj", ".ply", ".npy") else ""
        target = final.parent / f".{final.name}{safety.TEMP_TAG}planted0{suffix}"
        real = tempfile._get_candidate_names

        def names():  # every temporary name's first draw is the planted one, then tempfile's own
            yield "planted0"
            yield from real()

        monkeypatch.setattr(tempfile, "_get_candidate_names", names)
    if planted == "link":
        target.symlink_to(victim)
    else:
        target.write_text(foreign)
    old = os.getcwd()
    os.chdir(folder)
    try:
        res = CliRunner().invoke(main, list(_commands(command)[0]), catch_exceptions=False)
    finally:
        os.chdir(old)
    expected = refused if where == "final" else 0
    assert res.exit_code == expected, res.output
    if expected:
        assert res.output.startswith("Error:") and "Traceback" not in res.output, res.output
    assert victim.read_text() == "the user's own file\n"
    if planted == "link":
        assert os.path.islink(target)
    else:
        assert target.read_text() == foreign
    if where == "temporary":
        assert safety.is_regular_file(final) and not os.path.islink(final)  # written, through another name


# -- the property test on the new surfaces (issue 31, item 2) ----------------------------------------------------
#
# Whatever happens to the run cache, the verification record, an artifact (edited in place with its size and
# mtime kept), or a Zarr or HDF5 row source (a chunk gone, bytes flipped, truncated), `sake run` either ends in
# a clear error (exit 2, never a traceback) or gives the fresh run's bits.

CACHE_DAMAGE = (
    "truncate entry",
    "flip entry byte",
    "junk record",
    "link entry",
    "delete entry",
    "edit artifact",
    "foreign record",
    "empty cache file",
)
SOURCE_DAMAGE = ("zarr chunk gone", "zarr chunk flipped", "zarr chunk truncated", "h5 truncated", "h5 flipped", "none")


@pytest.fixture(scope="module")
def property_root(tmp_path_factory):
    """A fresh run of a Zarr and of an HDF5 copy of one roll, and the embedding they must give."""
    import zarr
    from click.testing import CliRunner

    from sakecli.cli.main import main

    root = tmp_path_factory.mktemp("property")
    X = swiss_roll(400, seed=0)[0]
    group = zarr.open_group(str(root / "roll.zarr"), mode="w")
    group.create_array("X", shape=X.shape, chunks=(50, 3), dtype="f8")[:] = X
    with h5py.File(root / "roll.h5", "w") as f:
        f.create_dataset("X", data=X, chunks=(50, 3))
    for name in ("roll.zarr", "roll.h5"):
        cfg = {**ROLL, "data": {"path": name}, "output": f"run-{name}"}
        import yaml

        (root / f"{name}.yaml").write_text(yaml.safe_dump(cfg))
    old = os.getcwd()
    os.chdir(root)
    try:
        for name in ("roll.zarr", "roll.h5"):
            assert CliRunner().invoke(main, ["run", f"{name}.yaml", "-q"]).exit_code == 0
            with h5py.File(root / f"run-{name}" / "embedding.h5", "r") as f:
                Z = f["Z"][()]  # the answer at the config's settings
            # another pair last: the folder holds its artifacts, the cache both pairs'
            assert CliRunner().invoke(main, ["run", f"{name}.yaml", "-q", "--set", "graph.k=11"]).exit_code == 0
    finally:
        os.chdir(old)
    return root, Z


def _damage_cache(folder, what, rng):
    cache = folder / ".sake-cache"
    entries = sorted(n for n in os.listdir(cache) if n.endswith(".h5"))
    entry = cache / entries[int(rng.integers(len(entries)))]
    if what == "truncate entry":
        os.truncate(entry, int(rng.integers(0, entry.stat().st_size)))
    elif what == "flip entry byte":
        data = bytearray(entry.read_bytes())
        data[int(rng.integers(len(data)))] ^= 1 << int(rng.integers(8))
        entry.unlink()  # a new file: the run folder's link to the entry keeps its bytes
        entry.write_bytes(bytes(data))
    elif what == "junk record":
        (cache / "verified.json").write_bytes(bytes(rng.integers(0, 256, 200, dtype=np.uint8)))
    elif what == "foreign record":
        (cache / "verified.json").write_text(json.dumps({"embedding.h5": [1, 2, 3, 4, "0" * 32]}))
    elif what == "link entry":
        entry.unlink()
        entry.symlink_to(folder / "graph.h5")
    elif what == "delete entry":
        entry.unlink()
    elif what == "empty cache file":
        (cache / f".{entry.name}{safety.TEMP_TAG}zzzzzzzz").write_bytes(b"")
    else:  # an artifact edited in place, its size and mtime kept
        path = folder / ARTIFACTS[int(rng.integers(len(ARTIFACTS)))]
        info = os.stat(path)
        data = bytearray(path.read_bytes())
        at = int(rng.integers(safety.USER_BLOCK, len(data)))
        data[at] ^= 1 << int(rng.integers(8))
        with open(path, "r+b") as fh:
            fh.write(bytes(data))
        os.utime(path, ns=(info.st_atime_ns, info.st_mtime_ns))


def _damage_source(root, what, rng):
    if what.startswith("zarr"):
        chunk = root / "roll.zarr" / "X" / "c" / str(int(rng.integers(8))) / "0"
        if what == "zarr chunk gone":
            chunk.unlink()
        elif what == "zarr chunk truncated":
            os.truncate(chunk, int(rng.integers(0, chunk.stat().st_size)))
        else:
            data = bytearray(chunk.read_bytes())
            data[int(rng.integers(len(data)))] ^= 1 << int(rng.integers(8))
            chunk.write_bytes(bytes(data))
    elif what.startswith("h5"):
        path = root / "roll.h5"
        if what == "h5 truncated":
            os.truncate(path, int(rng.integers(0, path.stat().st_size)))
        else:
            data = bytearray(path.read_bytes())
            data[int(rng.integers(len(data)))] ^= 1 << int(rng.integers(8))
            path.write_bytes(bytes(data))


def _property_round4(property_root, tmp_path_factory, cache_damage, source_damage, seed, lazy):
    import shutil

    from click.testing import CliRunner

    from sakecli.cli.main import main
    from sakecli.io import loaders

    root, Z = property_root
    copy = tmp_path_factory.mktemp("case") / "root"
    shutil.copytree(root, copy, symlinks=True)
    rng = np.random.default_rng(seed)
    name = "roll.h5" if source_damage.startswith("h5") else "roll.zarr"
    _damage_cache(copy / f"run-{name}", cache_damage, rng)
    _damage_source(copy, source_damage, rng)
    old, limit = os.getcwd(), loaders.LAZY_MIN_BYTES
    os.chdir(copy)
    loaders.LAZY_MIN_BYTES = 0 if lazy else limit  # the file stays a row source, read block by block
    try:
        res = CliRunner().invoke(main, ["run", f"{name}.yaml", "-q"])
    finally:
        os.chdir(old)
        loaders.LAZY_MIN_BYTES = limit
    assert res.exception is None or isinstance(res.exception, SystemExit), (cache_damage, source_damage, res.output)
    assert res.exit_code in (0, 2), res.output
    if res.exit_code == 2:
        assert res.output.startswith("Error:") and "Traceback" not in res.output, res.output
        return
    with h5py.File(copy / f"run-{name}" / "embedding.h5", "r") as f:
        got = f["Z"][()]
    if source_damage == "none" or got.shape != Z.shape or got.tobytes() != Z.tobytes():
        # a flipped byte a codec does not notice is other data, not a damage sakecli can see
        assert source_damage in ("none", "zarr chunk flipped", "h5 flipped") or got.tobytes() == Z.tobytes()
        if source_damage == "none":
            assert got.tobytes() == Z.tobytes(), cache_damage  # the cache never gives another answer


@settings(
    max_examples=3, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow]
)
@given(
    cache_damage=st.sampled_from(CACHE_DAMAGE),
    source_damage=st.sampled_from(SOURCE_DAMAGE),
    seed=st.integers(0, 2**32 - 1),
    lazy=st.booleans(),
)
def test_property_damaged_caches_and_row_sources(
    property_root, tmp_path_factory, cache_damage, source_damage, seed, lazy
):
    _property_round4(property_root, tmp_path_factory, cache_damage, source_damage, seed, lazy)


@pytest.mark.slow
@settings(
    max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow]
)
@given(
    cache_damage=st.sampled_from(CACHE_DAMAGE),
    source_damage=st.sampled_from(SOURCE_DAMAGE),
    seed=st.integers(0, 2**32 - 1),
    lazy=st.booleans(),
)
def test_property_sweep_damaged_caches_and_row_sources(
    property_root, tmp_path_factory, cache_damage, source_damage, seed, lazy
):
    _property_round4(property_root, tmp_path_factory, cache_damage, source_damage, seed, lazy)


# -- M6, M14: the workers' row folder ------------------------------------------------------------------------------


def _row_store(path, n=300, chunk=100):
    """A row store as the Dask tasks write it: (the written record :func:`stored_chunks` reads back)."""
    from types import SimpleNamespace

    from sakecli.core import landmarks as L
    from sakecli.io import zarr_rows

    rng = np.random.default_rng(0)
    zarr_rows.create_store(str(path), n, SimpleNamespace(Z=np.zeros((1, 2))), chunk)
    import zarr

    group = zarr.open_group(str(path), mode="r+")
    bounds, digests = [], []
    for start in range(0, n, chunk):
        placed = {
            "Z": rng.normal(size=(chunk, 2)),
            "mds_residual": rng.random(chunk),
            "nearest": rng.integers(0, 9, chunk),
            "snapped": np.zeros(chunk, bool),
        }
        for key in L.PLACED:
            group[key][start : start + chunk] = placed[key]
        bounds.append((start, start + chunk))
        digests.append(L.placed_digest(placed))
    return {"store": zarr_rows.ZarrRows(str(path)), "bounds": bounds, "digests": digests}


def test_a_damaged_row_store_chunk_ends_in_the_digest_refusal(tmp_path):
    from sakecli.errors import SakeError
    from sakecli.io.zarr_rows import stored_chunks

    written = _row_store(tmp_path / ".placed-rows.zarr")
    assert len(list(stored_chunks(written))) == 3
    chunk = tmp_path / ".placed-rows.zarr" / "Z" / "c" / "1" / "0"
    data = bytearray(chunk.read_bytes())
    data[0] ^= 0xFF  # one flipped byte, in the frame's magic number: Zstd refuses to decode it
    chunk.write_bytes(bytes(data))
    with pytest.raises(SakeError, match="rows 100:200 the Dask workers wrote"):
        list(stored_chunks(written))


def test_a_stale_row_store_of_a_killed_client_is_removed_on_rerun(sake, write_config, tmp_path):
    cfg = write_config(ROLL)
    assert sake("run", cfg, "-q").exit_code == 0
    run = tmp_path / "run"
    _row_store(run / ".placed-rows.zarr")  # left by a client killed in the placement (SIGKILL)
    (tmp_path / "mine.zarr").mkdir()
    (tmp_path / "mine.zarr" / "zarr.json").write_text('{"attributes": {}}')
    res = sake("run", cfg, "-q")  # every stage fresh: no placement runs, the folder goes all the same
    assert res.exit_code == 0, res.output
    assert not os.path.exists(run / ".placed-rows.zarr")
    assert (tmp_path / "mine.zarr" / "zarr.json").exists()


# -- M8: an interrupt during the placement ------------------------------------------------------------------------


def test_an_interrupt_during_a_placement_chunk_is_not_waited_for(monkeypatch):
    import signal
    import threading
    import time

    from sakecli.core import landmarks, native
    from sakecli.core.kernels import placement as placement_kernels

    from ..conftest import landmark_fit_of

    X, _ = swiss_roll(1500, seed=0)
    fit = landmark_fit_of(X, 10, 14)
    X_new = swiss_roll(40_000, seed=1)[0]  # a chunk of about a second
    started, real = threading.Event(), placement_kernels.place_kernel

    def announced(*args):  # runs where the kernel runs: a signal after this finds the kernel running
        started.set()
        return real(*args)

    monkeypatch.setattr(placement_kernels, "place_kernel", announced)

    def handler(signum, frame):
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGINT, handler)
    try:
        threading.Thread(
            target=lambda: (started.wait(120), time.sleep(0.05), os.kill(os.getpid(), signal.SIGINT)), daemon=True
        ).start()
        with pytest.raises(KeyboardInterrupt):
            landmarks.place_chunk(X_new, fit)
        assert native.abandoned_calls() == 1  # unwound while the chunk's kernel still runs
    finally:
        signal.signal(signal.SIGINT, old)
    deadline = time.monotonic() + 300
    while native.abandoned_calls() and time.monotonic() < deadline:  # the next compiled call waits for it
        time.sleep(0.05)
    # and a chunk placed as before gives the same bits as one placed in the caller's thread
    monkeypatch.undo()
    part = X_new[:2000]
    via_thread = landmarks.place_chunk(part, fit)
    monkeypatch.setattr(native, "call_interruptibly", lambda fn, *a, **k: fn(*a, **k))
    direct = landmarks.place_chunk(part, fit)
    for key in via_thread:
        assert np.asarray(via_thread[key]).tobytes() == np.asarray(direct[key]).tobytes(), key
