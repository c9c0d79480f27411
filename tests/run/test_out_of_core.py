"""Points that stay in their file: .npy (memory-mapped), HDF5 and Zarr row sources, checked and read block by
block; the landmark selection and the placement over them give the in-memory bits."""

import os
import pickle
import tracemalloc

import h5py
import numpy as np
import pytest

from sakecli.core import landmarks as L
from sakecli.data.generators import swiss_roll
from sakecli.errors import DataError
from sakecli.io import loaders, sources
from sakecli.io.zarr_rows import ZarrRows

from ..conftest import landmark_fit_of

zarr = pytest.importorskip("zarr")


@pytest.fixture(scope="module")
def roll():
    return swiss_roll(6000, seed=0)[0]


def _write(folder, X, kind):
    """X stored in ``folder`` as ``kind``; returns the data section naming it."""
    if kind == "npy":
        np.save(folder / "X.npy", X)
        return {"path": str(folder / "X.npy")}
    if kind == "npy-fortran":
        np.save(folder / "F.npy", np.asfortranarray(X))
        return {"path": str(folder / "F.npy")}
    if kind == "hdf5":
        with h5py.File(folder / "X.h5", "w") as f:
            f.create_dataset("points", data=X, chunks=(500, X.shape[1]))
        return {"path": str(folder / "X.h5"), "dataset": "points"}
    z = zarr.open_array(str(folder / "X.zarr"), mode="w", shape=X.shape, dtype=X.dtype, chunks=(700, X.shape[1]))
    z[:] = X
    return {"path": str(folder / "X.zarr")}


KINDS = ["npy", "npy-fortran", "hdf5", "zarr"]


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("dtype", [np.float64, np.float32, np.int32])
def test_a_row_source_reads_the_numbers_the_whole_load_reads(tmp_path, roll, kind, dtype):
    X = (roll * 100).astype(dtype)
    cfg = _write(tmp_path, X, kind)
    whole = loaders.load_data(dict(cfg), lazy=False)
    lazy = loaders.load_data(dict(cfg), lazy=True)
    assert isinstance(lazy.X, sources.RowSource) and isinstance(whole.X, np.ndarray)
    assert lazy.X.shape == whole.X.shape and lazy.X.dtype == whole.X.dtype
    assert lazy.fingerprint == whole.fingerprint
    rows = np.array([5999, 3, 3, 1200, 0, 4321])
    for key in (slice(10, 20), slice(None, None, 7), slice(5990, 7000), rows, rows[::-1].tolist(), 17):
        assert np.array_equal(lazy.X[key], whole.X[key])
    assert np.array_equal(np.asarray(lazy.X), whole.X)
    # a worker gets a descriptor of the file, not the rows
    assert len(pickle.dumps(lazy.X)) < 1000 and np.array_equal(pickle.loads(pickle.dumps(lazy.X))[:50], whole.X[:50])
    # a file loaded whole still names its rows' source, for workers that read their own
    assert whole.source is not None and np.array_equal(whole.source[100:200], whole.X[100:200])


def test_large_files_stay_in_the_file_small_ones_are_read(tmp_path, roll, monkeypatch):
    cfg = _write(tmp_path, roll, "npy")
    assert isinstance(loaders.load_data(dict(cfg), lazy=None).X, np.ndarray)  # 144 kB
    monkeypatch.setattr(loaders, "LAZY_MIN_BYTES", roll.nbytes)
    assert isinstance(loaders.load_data(dict(cfg), lazy=None).X, sources.RowSource)


@pytest.mark.parametrize("kind", KINDS)
def test_checks_in_blocks_refuse_with_the_whole_load_s_words(tmp_path, roll, kind, monkeypatch):
    monkeypatch.setattr(sources, "BLOCK_BYTES", 8 * 3 * 256)  # 256 rows a block: the bad rows span blocks
    bad = roll.copy()
    bad[[7, 300, 301, 2000, 2001, 2002, 5999]] = np.nan
    huge = roll * 1e60
    for X, message in (
        (bad, r"has 7 rows with NaN or inf values \(rows 7, 300, 301, 2000, 2001, \.\.\.\)"),
        (huge, "coordinates up to"),
        (roll * 1e-60, "spans only"),
    ):
        folder = tmp_path / str(abs(hash(message)))
        folder.mkdir()
        cfg = _write(folder, X, kind)
        for lazy in (False, True):
            with pytest.raises(DataError, match=message):
                loaders.load_data(dict(cfg), lazy=lazy)
    z = (roll[:, :2] + 1j).astype(np.complex128)
    np.save(tmp_path / "c.npy", z)
    with pytest.raises(DataError, match="is complex"):
        loaders.load_data({"path": str(tmp_path / "c.npy")}, lazy=True)
    np.save(tmp_path / "one.npy", roll[:1])
    with pytest.raises(DataError, match="empty or too small"):
        loaders.load_data({"path": str(tmp_path / "one.npy")}, lazy=True)


def test_the_check_and_the_fingerprint_hold_one_block_and_catch_one_edited_value(tmp_path, monkeypatch):
    X = np.random.default_rng(0).normal(size=(400_000, 8))  # 25.6 MB
    np.save(tmp_path / "X.npy", X)
    cfg = {"path": str(tmp_path / "X.npy")}
    monkeypatch.setattr(sources, "BLOCK_BYTES", 1 << 20)
    del X
    tracemalloc.start()
    try:
        ds = loaders.load_data(dict(cfg), lazy=True)
        before = loaders.data_fingerprint(dict(cfg))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert ds.fingerprint == before
    assert peak < 12 << 20, peak  # 1 MiB blocks and 4 MiB hash reads, not the 25.6 MB file
    edit = np.load(tmp_path / "X.npy", mmap_mode="r+")
    edit[123_456, 5] = np.nextafter(edit[123_456, 5], np.inf)  # one value, one ulp, in place
    edit.flush()
    del edit
    assert loaders.data_fingerprint(dict(cfg)) != before


def test_a_file_changed_under_a_row_source_is_refused(tmp_path, roll):
    cfg = _write(tmp_path, roll, "npy")
    source = loaders.load_data(dict(cfg), lazy=True).X
    np.save(tmp_path / "X.npy", roll[::-1])
    os.utime(tmp_path / "X.npy", ns=(1, 1))
    with pytest.raises(DataError, match="changed while sakecli was reading it"):
        source[0:10]


def test_block_voxel_representatives_are_the_in_memory_ones(roll):
    ties = np.random.default_rng(1).integers(0, 5, size=(3000, 3)).astype(float)  # many equal distances
    for X in (roll, ties):
        for size in (0.3, 1.0, 2.5):
            want = L.voxel_representatives(X, size)
            for rows in (None, 13, 1000):
                assert np.array_equal(L.voxel_representatives_blocks(X, size, rows=rows), want)


@pytest.mark.parametrize("kind", KINDS)
def test_landmarks_selected_from_a_file_are_the_in_memory_ones(tmp_path, roll, kind, monkeypatch):
    monkeypatch.setattr(sources, "BLOCK_BYTES", 8 * 3 * 1000)
    source = loaders.load_data(_write(tmp_path, roll, kind), lazy=True).X
    for count in (300, 1500):
        assert np.array_equal(L.select_landmarks(source, count), L.select_landmarks(roll, count))


@pytest.fixture(scope="module")
def fit(roll):
    rows = L.select_landmarks(roll, 800)
    return landmark_fit_of(roll[rows], 8, 16)


def test_placement_into_a_sink_or_a_zarr_store_gives_the_gathered_rows(tmp_path, roll, fit):
    want = L.place_points(roll, fit, chunk_size=500)
    got = []
    assert L.place_points(roll, fit, chunk_size=500, sink=lambda a, b, res: got.append((a, b, res))) is None
    assert [a for a, _, _ in got] == list(range(0, 6000, 500)) and got[-1][1] == 6000
    for key in want:
        assert np.array_equal(np.concatenate([res[key] for _, _, res in got]), want[key])
    source = loaders.load_data(_write(tmp_path, roll, "npy"), lazy=True).X
    res = L.place_points(source, fit, chunk_size=500, store=ZarrRows(str(tmp_path / "Z.zarr")))
    assert res["n_snapped"] == int(want["snapped"].sum())
    group = zarr.open_group(str(tmp_path / "Z.zarr"), mode="r")
    for key in want:
        assert np.array_equal(group[key][:], want[key])


class _NoRows:
    """An (n, D) stand-in whose rows must not be read here (the workers read them from the source)."""

    def __init__(self, shape):
        self.shape = shape

    def __getitem__(self, key):
        raise AssertionError("the client read rows of X")


def test_dask_tasks_read_their_rows_from_the_file_and_give_the_in_process_bits(tmp_path, roll, fit):
    from sakecli.run.engine import DaskEngine

    want = L.place_points(roll, fit, chunk_size=500)
    source = loaders.load_data(_write(tmp_path, roll, "hdf5"), lazy=True).X
    with DaskEngine(workers=2) as engine:
        got = L.place_points(_NoRows(roll.shape), fit, chunk_size=500, engine=engine, source=source)
        stored = L.place_points(source, fit, chunk_size=500, engine=engine, store=ZarrRows(str(tmp_path / "Z.zarr")))
    for key in want:
        assert np.array_equal(got[key], want[key]), key
    group = zarr.open_group(str(tmp_path / "Z.zarr"), mode="r")
    assert stored["n_snapped"] == 800 and all(np.array_equal(group[key][:], want[key]) for key in want)


ROLL = {"dim": 2, "solve": {"landmarks": 600}, "local": {"chunk_size": 300}}


@pytest.mark.parametrize("kind", ["npy", "hdf5", "zarr"])
def test_sake_run_on_a_file_left_in_place_writes_the_in_memory_embedding(
    sake, write_config, tmp_path, roll, kind, monkeypatch
):
    data = _write(tmp_path, roll, kind)
    config = write_config({**ROLL, "data": data})
    assert sake("run", config, "-q").exit_code == 0
    with h5py.File(tmp_path / "run" / "embedding.h5") as f:
        want = {key: f[key][:] for key in ("Z", "landmark_rows", "mds_residual")}
    monkeypatch.setattr(loaders, "LAZY_MIN_BYTES", 0)  # every file stays in place
    loaded = []
    real = loaders.check_source
    monkeypatch.setattr(loaders, "check_source", lambda *a, **k: loaded.append(a[0]) or real(*a, **k))
    res = sake("run", config, "--force")
    assert res.exit_code == 0, res.output
    assert loaded and isinstance(loaded[0], sources.RowSource)
    with h5py.File(tmp_path / "run" / "embedding.h5") as f:
        for key, value in want.items():
            assert np.array_equal(f[key][:], value), key
    # an edit of one value in the file is seen: every stage runs again
    if kind == "npy":
        edit = np.load(data["path"], mmap_mode="r+")
        edit[5, 0] += 1e-9
        edit.flush()
        del edit
        assert sake("run", config).output.count("skipped") == 0


def test_the_full_solve_of_a_file_left_in_place_reads_it_whole(sake, write_config, tmp_path, monkeypatch):
    X = swiss_roll(700, seed=2)[0]
    config = write_config({"dim": 2, "data": _write(tmp_path, X, "npy"), "solve": {"landmarks": "none"}})
    assert sake("run", config, "-q").exit_code == 0
    with h5py.File(tmp_path / "run" / "embedding.h5") as f:
        want = f["Z"][:]
    monkeypatch.setattr(loaders, "LAZY_MIN_BYTES", 0)
    assert sake("run", config, "-q", "--force").exit_code == 0
    with h5py.File(tmp_path / "run" / "embedding.h5") as f:
        assert np.array_equal(f["Z"][:], want)


def test_landmarks_topped_up_at_random_are_the_rows_of_a_draw_from_the_others():
    X = np.repeat(swiss_roll(60, seed=3)[0], 50, axis=0)  # 60 distinct points: fewer cells than landmarks
    rows = L.select_landmarks(X, 400)
    assert rows.size == 400 and np.unique(rows).size == 400
    cells = np.sort(L.voxel_representatives(X, 1e-9))  # a cell per distinct point, then 340 drawn from the rest
    assert np.isin(cells, rows).all()
    for seed in range(3):
        taken = np.sort(np.random.default_rng(seed + 10).choice(10_000, 600, replace=False))
        rest = np.setdiff1d(np.arange(10_000), taken)
        ranks = np.random.default_rng(seed).choice(rest.size, 900, replace=False)
        assert np.array_equal(L.other_rows(taken, ranks), rest[ranks])


def _write_with_truth(folder, X, U, kind):
    """X and its truth U in one HDF5 file or Zarr group; returns the data section naming X."""
    if kind == "hdf5":
        with h5py.File(folder / "XU.h5", "w") as f:
            f.create_dataset("X", data=X, chunks=(500, X.shape[1]))
            f.create_dataset("U", data=U, chunks=(500, U.shape[1]))
        return {"path": str(folder / "XU.h5")}
    group = zarr.open_group(str(folder / "XU.zarr"), mode="w")
    group.create_array("X", shape=X.shape, dtype=X.dtype, chunks=(700, X.shape[1]))[:] = X
    group.create_array("U", shape=U.shape, dtype=U.dtype, chunks=(700, U.shape[1]))[:] = U
    return {"path": str(folder / "XU.zarr")}


@pytest.mark.parametrize("kind", ["hdf5", "zarr"])
def test_a_truth_beside_a_file_left_in_place_stays_in_the_file_and_gives_the_same_errors(
    sake, write_config, tmp_path, kind, monkeypatch
):
    X, U = swiss_roll(6000, seed=0)
    data = _write_with_truth(tmp_path, X, U, kind)
    whole = loaders.load_data(dict(data), lazy=False)
    lazy = loaders.load_data(dict(data), lazy=True)
    assert isinstance(whole.U, np.ndarray) and isinstance(lazy.U, sources.RowSource)
    assert np.array_equal(np.asarray(lazy.U), whole.U) and np.array_equal(whole.U, U)
    config = write_config({**ROLL, "data": data})
    assert sake("run", config, "-q").exit_code == 0
    with h5py.File(tmp_path / "run" / "embedding.h5") as f:
        want = dict(f["/"].attrs) if "affine_error" in f.attrs else dict(f["Z"].attrs)
        want_truth = f["truth"][:]
    monkeypatch.setattr(loaders, "LAZY_MIN_BYTES", 0)  # X (and so its truth) stay in the file
    assert sake("run", config, "-q", "--force").exit_code == 0
    with h5py.File(tmp_path / "run" / "embedding.h5") as f:
        got = dict(f["/"].attrs) if "affine_error" in f.attrs else dict(f["Z"].attrs)
        assert np.array_equal(f["truth"][:], want_truth)
    assert got["affine_error"] == want["affine_error"] and got["rigid_error"] == want["rigid_error"]


@pytest.mark.parametrize("kind", ["hdf5", "zarr"])
def test_a_truth_left_in_its_file_is_checked_block_by_block(tmp_path, kind, monkeypatch):
    X, U = swiss_roll(3000, seed=1)
    U[2500, 1] = np.nan
    data = _write_with_truth(tmp_path, X, U, kind)
    monkeypatch.setattr(sources, "BLOCK_BYTES", 8 * 2 * 400)  # several blocks
    with pytest.raises(DataError, match="holds NaN or inf values"):
        loaders.load_data(dict(data), lazy=True)
    with pytest.raises(DataError, match="has no truth"):
        loaders.load_data({**data, "truth": "V"}, lazy=True)


def _image_folder(folder, n=300, size=12, seed=0):
    """n PNG images of a bright disc moving on a dark field (a 2-D family), named in a shuffled order."""
    import imageio.v3 as iio

    rng = np.random.default_rng(seed)
    folder.mkdir()
    yy, xx = np.mgrid[:size, :size]
    for i, (cx, cy) in enumerate(rng.uniform(3, size - 3, (n, 2))):
        img = np.clip(255 * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / 4.0), 0, 255).astype(np.uint8)
        iio.imwrite(folder / f"img{(i * 7919) % n:04d}.png", img)
    return {"images": str(folder)}


def test_an_image_folder_left_in_place_decodes_the_rows_the_whole_load_reads(tmp_path):
    data = _image_folder(tmp_path / "imgs")
    whole = loaders.load_data(dict(data), lazy=False)
    lazy = loaders.load_data(dict(data), lazy=True)
    assert isinstance(lazy.X, sources.RowSource) and isinstance(whole.X, np.ndarray)
    assert lazy.X.shape == whole.X.shape == (300, 144) and lazy.X.dtype == whole.X.dtype == np.float32
    assert lazy.names == whole.names and lazy.fingerprint == whole.fingerprint
    rows = np.array([299, 3, 3, 120, 0, 17])
    for key in (slice(10, 20), slice(None, None, 7), rows, rows[::-1].tolist(), 17):
        assert np.array_equal(lazy.X[key], whole.X[key])
    assert np.array_equal(np.asarray(lazy.X), whole.X)
    assert len(pickle.dumps(lazy.X)) < 1000 and np.array_equal(pickle.loads(pickle.dumps(lazy.X))[5:9], whole.X[5:9])
    # an image of another size is refused as the whole load refuses it
    import imageio.v3 as iio

    iio.imwrite(tmp_path / "imgs" / "zz.png", np.zeros((5, 5), np.uint8))
    for lazy_mode in (False, True):
        with pytest.raises(DataError, match="differ in size or channels"):
            loaders.load_data(dict(data), lazy=lazy_mode)


@pytest.mark.parametrize("landmarks", [150, "none"])
def test_sake_run_on_an_image_folder_left_in_place_writes_the_in_memory_embedding(
    sake, write_config, tmp_path, monkeypatch, landmarks
):
    config = write_config(
        {"dim": 2, "data": _image_folder(tmp_path / "imgs", n=400), "solve": {"landmarks": landmarks}}
    )
    assert sake("run", config, "-q").exit_code == 0
    keys = ("Z", "names") + (("landmark_rows",) if landmarks != "none" else ())
    with h5py.File(tmp_path / "run" / "embedding.h5") as f:
        want = {key: f[key][:] for key in keys}
    monkeypatch.setattr(loaders, "LAZY_MIN_BYTES", 0)  # the folder stays a row source
    loaded = []
    real = loaders.check_source
    monkeypatch.setattr(loaders, "check_source", lambda *a, **k: loaded.append(a[0]) or real(*a, **k))
    res = sake("run", config, "--force")
    assert res.exit_code == 0, res.output
    assert loaded and loaded[0].kind == "images"
    with h5py.File(tmp_path / "run" / "embedding.h5") as f:
        for key, value in want.items():
            assert np.array_equal(f[key][:], value), key
