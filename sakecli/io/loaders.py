"""Load the points named by a config's ``data`` section.

Supported: ``.npy``, ``.csv``/``.txt``, ``.h5``/``.hdf5`` (``dataset``, optional
``truth``), ``.zarr`` (a Zarr array, or a group with the array ``dataset``),
``.mat`` (``variable``; the Isomap faces layout ``images`` D x n with
``poses``), a folder of images (``images``), or a built-in ``generator``.

A 2-D ``.npy``, HDF5 or Zarr matrix of at least :data:`LAZY_MIN_BYTES` (as
float64) stays in its file: ``Dataset.X`` is then a
:class:`sakecli.io.sources.RowSource`, checked block by block, whose rows
are read when asked.
"""

import inspect
import json
import os
import warnings
from dataclasses import dataclass, field

import numpy as np

from .._version import __version__
from ..data import generators
from ..errors import DataError, SakeError
from .checks import (
    check_points,
    check_real,
    check_source,
    check_truth,
    check_truth_source,
)
from .digest import feed_file, hasher, text_digest
from .images import ImageFolder, list_images
from .sources import RowSource, open_zarr


def generator_registry():
    """name -> generator function (every public function returning (X, U))."""
    return {
        name: fn
        for name, fn in vars(generators).items()
        if inspect.isfunction(fn)
        and not name.startswith("_")
        and fn.__module__ == generators.__name__
        and name in generators.__all__
    }


@dataclass
class Dataset:
    """Points, optional ground truth, labels, and a fingerprint of the source."""

    X: np.ndarray
    U: object = None
    names: list = field(default_factory=list)
    fingerprint: str = ""
    description: str = ""
    #: the file's rows as a :class:`~sakecli.io.sources.RowSource` (X itself when lazy), or None; what Dask
    #: workers read their chunks from
    source: object = None


#: point matrices from this many bytes (as float64) on stay in their file (``load_data(lazy=None)``)
LAZY_MIN_BYTES = 1 << 24
#: extensions whose points can be read block by block (a Zarr store is a folder)
ROW_FORMATS = {".npy": "npy", ".h5": "hdf5", ".hdf5": "hdf5", ".zarr": "zarr"}


def load_npy(path, what):
    """An array from a .npy file (no pickles); a clear error for empty, truncated or foreign files."""
    if not is_regular(path):
        raise DataError(f"{what} '{path}' is not a regular file")
    try:
        return np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        reason = "it is empty" if os.path.getsize(path) == 0 else str(exc)
        raise DataError(f"cannot read .npy file '{path}' ({what}): {reason}") from None


def is_regular(path):
    """True for a regular file or a link to one (not a folder, pipe, socket or device)."""
    return os.path.isfile(path)


#: generator parameters that the data section holds as keys of its own (``data.n``, not ``data.params.n``)
SECTION_PARAMS = ("n", "seed", "noise")


def _value_problem(value, default):
    """Why ``value`` cannot stand for a generator parameter whose default is ``default`` (None: it can).

    Numbers must be finite and of the default's kind (an integer where the
    default is one), strings and booleans stay what they are, and a sequence
    holds the kind of values its default holds (as many numbers, or any
    number of sequences such as the centres of ``two_bumps``).
    """
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if isinstance(default, bool):
        return None if isinstance(value, bool) else f"must be true or false, got {value!r}"
    if isinstance(default, int):
        return None if number and isinstance(value, int) else f"must be an integer, got {value!r}"
    if isinstance(default, float):
        if not number:
            return f"must be a number, got {value!r}"
        return None if np.isfinite(value) else f"must be a finite number, got {value}"
    if isinstance(default, str):
        return None if isinstance(value, str) else f"must be a string, got {value!r}"
    if isinstance(default, (tuple, list)):
        if not isinstance(value, (tuple, list)):
            return f"must be a list like {list(default)}, got {value!r}"
        flat = all(isinstance(v, (int, float)) for v in default)
        if flat and len(value) != len(default) or not value:
            return f"must be a list of {len(default)} values like {list(default)}, got {value!r}"
        for i, item in enumerate(value):
            problem = _value_problem(item, default[i] if flat else default[0])
            if problem:
                return f"[{i}] {problem}"
    return None


def generator_params(data):
    """The checked keyword arguments of a data section's generator (``data.generator``).

    ``data.n``, ``data.seed`` and ``data.noise`` are passed as ``n``, ``seed``
    and ``noise``; ``data.params`` holds the others (``n`` and ``seed`` there
    would be overridden, so they are refused, as is a noise set twice).  Every
    value is checked against the type of the generator's default
    (:func:`_value_problem`).

    Raises
    ------
    DataError naming the config key
    """
    name = data["generator"]
    registry = generator_registry()
    if name not in registry:
        raise DataError(f"unknown data.generator '{name}'; choose one of {', '.join(sorted(registry))}")
    params = dict(data.get("params") or {})
    for key in SECTION_PARAMS:
        if key in params and (key != "noise" or data.get(key) is not None):
            raise DataError(
                f"config key 'data.params.{key}' is not where the generator's {key} goes: set "
                f"'data.{key}' instead (and remove it from data.params)"
            )
    where = {key: f"data.params.{key}" for key in params}
    for key in SECTION_PARAMS:
        if data.get(key) is not None:
            params[key], where[key] = data[key], f"data.{key}"
    accepted = inspect.signature(registry[name]).parameters
    unknown = [p for p in params if p not in accepted]
    if unknown:
        raise DataError(f"generator '{name}' has no parameter {unknown[0]!r}; it takes {', '.join(accepted)}")
    for key, value in params.items():
        problem = _value_problem(value, accepted[key].default)
        if problem:
            raise DataError(f"config key '{where[key]}' {problem}")
    return params


def _load_generator(cfg, fingerprint_only=False):
    name = cfg["generator"]
    fn = generator_registry().get(name)
    params = generator_params(cfg)
    text = json.dumps({"generator": name, "params": params, "version": __version__}, sort_keys=True, default=str)
    digest = text_digest(text)
    if fingerprint_only:
        return digest
    try:
        X, U = fn(**params)
    except (TypeError, ValueError, OverflowError) as exc:
        raise DataError(f"generator '{name}' rejected its parameters {params}: {exc}") from None
    return Dataset(check_points(X, f"generator '{name}'"), U, [], digest, f"generator {name} {params}")


def _h5_dataset(f, path, name, what):
    """The array of one dataset stored in the file itself (:func:`_h5_object`), or None when it is absent."""
    obj = _h5_object(f, path, name, what)
    if obj is None:
        return None
    try:
        return obj[()]
    except (OSError, RuntimeError, ValueError, TypeError) as exc:
        raise DataError(f"cannot read {what} '{name}' in '{path}': {exc}") from None


def _h5_object(f, path, name, what):
    """One h5py dataset stored in the file itself (no external link, virtual or external storage), or None.

    Data kept in another file would escape the data fingerprint (a changed
    source would go unnoticed), so such datasets are refused.
    """
    import h5py

    try:
        link = f.get(name, getlink=True)
        if link is None:
            return None
        if isinstance(link, h5py.ExternalLink):
            raise DataError(
                f"{what} '{name}' in '{path}' is an external link to '{link.filename}'; sakecli reads "
                f"only data stored in the file itself: copy the data into '{path}'"
            )
        obj = f[name]
    except (KeyError, RuntimeError, OSError, ValueError) as exc:
        raise DataError(f"{what} '{name}' in '{path}' cannot be opened ({exc}); check its links") from None
    if not isinstance(obj, h5py.Dataset):
        raise DataError(
            f"{what} '{name}' in '{path}' is a {type(obj).__name__.lower()}, not a dataset; set "
            f"data.dataset to the dataset holding the points"
        )
    if obj.file.filename != f.filename:
        raise DataError(
            f"{what} '{name}' in '{path}' lies in another file ('{obj.file.filename}'); sakecli reads "
            f"only data stored in the file itself"
        )
    if obj.is_virtual or obj.external:
        raise DataError(
            f"{what} '{name}' in '{path}' is a {'virtual' if obj.is_virtual else 'externally stored'} "
            f"dataset whose values live in other files; store the values in '{path}'"
        )
    return obj


def _load_h5(path, cfg, lazy=False):
    """(X, U, names) of an HDF5 file; X a RowSource where :func:`_stays_lazy` says so."""
    import h5py

    name = cfg.get("dataset") or "X"
    try:
        with h5py.File(path, "r") as f:
            obj = _h5_object(f, path, name, "dataset")
            if obj is None:
                raise DataError(
                    f"'{path}' has no dataset '{name}' (it has {', '.join(list(f.keys())[:20]) or 'none'})"
                    f"; set data.dataset"
                )
            if _stays_lazy(obj.shape, lazy):
                X = RowSource("hdf5", path, name)
            else:
                X = _h5_dataset(f, path, name, "dataset")
            truth = cfg.get("truth") or ("U" if "U" in f else None)
            stored = _h5_object(f, path, truth, "truth dataset") if truth else None
            if truth is not None and stored is None:
                raise DataError(f"'{path}' has no truth dataset '{truth}'")
            if stored is not None and isinstance(X, RowSource) and _stays_lazy(stored.shape, True):
                U = RowSource("hdf5", path, truth)  # read alongside Z's chunks (check_truth_source)
            else:
                U = _h5_dataset(f, path, truth, "truth dataset") if truth else None
            raw_names = _h5_dataset(f, path, "names", "dataset") if "names" in f else None
    except OSError as exc:
        raise DataError(f"cannot read HDF5 file '{path}': {exc}") from None
    names = _point_names(raw_names, path)
    return X, U, names


def _point_names(raw, path):
    """The 'names' dataset of an HDF5 file as a list of str (one per point; checked against X later)."""
    if raw is None:
        return []
    raw = np.asarray(raw)
    if raw.ndim != 1:
        raise DataError(f"'names' in '{path}' must be a 1-D list of strings, got shape {raw.shape}")
    try:
        return [n.decode() if isinstance(n, bytes) else str(n) for n in raw]
    except UnicodeDecodeError:
        raise DataError(f"'names' in '{path}' are not UTF-8 text") from None


def _load_mat(path, cfg):
    import scipy.io

    try:
        mat = scipy.io.loadmat(path)
    except Exception as exc:  # scipy raises several types for bad files
        raise DataError(f"cannot read .mat file '{path}': {exc}") from None
    var = cfg.get("variable")
    if var is None:
        var = "X" if "X" in mat else "images" if "images" in mat else None
    if var is None or var not in mat:
        found = ", ".join(k for k in mat if not k.startswith("__")) or "none"
        raise DataError(
            f"'{path}' has no variable '{var or 'X'}' (it has {found}); set data.variable "
            f"(the faces layout needs 'images' as D x n)"
        )
    X = np.asarray(mat[var])
    if var == "images":
        X = X.T  # the faces layout stores one image per column
    truth = cfg.get("truth") or ("U" if "U" in mat else "poses" if "poses" in mat else None)
    U = None
    if truth is not None:
        if truth not in mat:
            raise DataError(f"'{path}' has no truth variable '{truth}'")
        U = np.asarray(mat[truth])
        check_real(U, f"ground truth '{truth}' in '{path}'")
        U = U.astype(float)
        if U.ndim == 2 and U.shape[0] != X.shape[0] and U.shape[1] == X.shape[0]:
            U = U.T
    return X, U, []


def _stays_lazy(shape, lazy):
    """Whether a stored matrix of ``shape`` stays in its file: ``lazy`` True/False, or None: from
    :data:`LAZY_MIN_BYTES` on (2-D only; anything else is read whole and refused by :func:`check_points`)."""
    if len(shape) != 2 or lazy is False:
        return False
    return lazy is True or int(shape[0]) * int(shape[1]) * 8 >= LAZY_MIN_BYTES


def _npy_header(path):
    """The memory-mapped array of a .npy file (nothing read yet), or None when it cannot be mapped."""
    try:
        return np.load(path, mmap_mode="r", allow_pickle=False)
    except (ValueError, OSError, EOFError):
        return None  # load_npy gives the error


def check_zarr_chunks(array, path, what):
    """Refuse a Zarr array some of whose chunks (or shards) are missing from its storage.

    Zarr reads a missing chunk as the array's fill value without a word, so
    a store with a hole (a lost or unsynced chunk file) would be read as rows
    of zeros.  The stored chunk keys are counted against the chunk grid.
    """
    grid = getattr(array, "shards", None) or array.chunks
    expected = int(np.prod([-(-size // step) for size, step in zip(array.shape, grid)])) if array.size else 0
    stored = int(array.nchunks_initialized)
    if stored < expected:
        raise DataError(
            f"{what} of Zarr store '{path}' has {expected - stored} of its {expected} chunks missing "
            f"from the storage; Zarr would read their rows as the fill value "
            f"({getattr(array, 'fill_value', 0)}), which are not the data: copy the store again from "
            f"its source (or, if those rows really hold the fill value, write it with "
            f"zarr.config.set({{'array.write_empty_chunks': True}}))"
        )


def _load_zarr(path, cfg, lazy):
    """(X, U, []) of a Zarr store; X (and a 2-D truth beside it) a RowSource where :func:`_stays_lazy` says so.

    The truth is the group's array ``truth`` (default ``U`` when the group has one).
    """
    try:
        array = open_zarr(path, cfg.get("dataset"))
        truth = cfg.get("truth") or ("U" if _zarr_has_array(path, "U") else None)
        if truth is not None and not _zarr_has_array(path, truth):
            raise DataError(
                f"Zarr store '{path}' has no truth array '{truth}'; set data.truth to one of its "
                f"arrays, or leave it out"
            )
        stored = open_zarr(path, truth) if truth else None
        check_zarr_chunks(array, path, f"the array '{cfg.get('dataset') or 'X'}'")
        if stored is not None:
            check_zarr_chunks(stored, path, f"the truth array '{truth}'")
    except SakeError:  # DataError, or the [dask] extra missing
        raise
    except Exception as exc:  # zarr raises several types for foreign folders
        raise DataError(f"cannot read Zarr store '{path}': {type(exc).__name__}: {exc}") from None
    lazy_x = _stays_lazy(array.shape, lazy)
    try:
        X = RowSource("zarr", path, cfg.get("dataset")) if lazy_x else np.asarray(array[...])
        if stored is None:
            U = None
        elif lazy_x and _stays_lazy(stored.shape, True):
            U = RowSource("zarr", path, truth)
        else:
            U = np.asarray(stored[...])
    except DataError:
        raise
    except Exception as exc:
        raise DataError(f"cannot read Zarr store '{path}': {type(exc).__name__}: {exc}") from None
    return X, U, []


def _zarr_has_array(path, name):
    """True when the Zarr store at ``path`` is a group holding the array ``name``."""
    from ..extras import require

    zarr = require("zarr", "dask", "Zarr data (.zarr)")

    node = zarr.open(store=path, mode="r")
    return isinstance(node, zarr.Group) and name in node.array_keys()


def _load_file(cfg, min_points=2, lazy=False):
    path = cfg["path"]
    _check_data_file(path)
    ext = os.path.splitext(path.rstrip("/" + os.sep))[1].lower()
    U, names = None, []
    if ext == ".npy":
        mapped = _npy_header(path)
        if mapped is not None and _stays_lazy(mapped.shape, lazy):
            X = RowSource("npy", path)
        else:
            X = load_npy(path, "data file")
        del mapped
    elif ext == ".zarr":
        X, U, names = _load_zarr(path, cfg, lazy)
    elif ext in (".csv", ".txt"):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # an empty file is reported below
                X = np.loadtxt(path, delimiter="," if ext == ".csv" else None, ndmin=2)
        except ValueError as exc:
            raise DataError(f"cannot parse '{path}' as numbers: {exc}") from None
        if X.size == 0:
            raise DataError(f"data file '{path}' is empty")
    elif ext in (".h5", ".hdf5"):
        X, U, names = _load_h5(path, cfg, lazy)
    elif ext == ".mat":
        X, U, names = _load_mat(path, cfg)
    elif ext == ".npz":
        X = load_distance_graph(path, min_points)
    else:
        raise DataError(
            f"data file '{path}' has an unknown extension '{ext}'; use .npy, .csv, .h5/.hdf5, .zarr, .mat, or .npz "
            f"(a sparse distance graph, with graph.metric: precomputed)"
        )
    what = f"data file '{path}'"
    if ext == ".npz":
        return Dataset(X, None, [], data_fingerprint(cfg), f"distance graph {path}", None)
    X = check_source(X, what, min_points) if isinstance(X, RowSource) else check_points(X, what, min_points)
    if U is not None:
        checked = check_truth_source if isinstance(U, RowSource) else check_truth
        U = checked(U, X.shape[0], f"ground truth in '{path}'")
    if names and len(names) != X.shape[0]:
        raise DataError(
            f"'names' in '{path}' has {len(names)} entries for {X.shape[0]} points; give one name "
            f"per point or remove it"
        )
    source = X if isinstance(X, RowSource) else _row_source(path, ext, cfg, X)
    return Dataset(X, U, names, data_fingerprint(cfg), f"file {path}", source)


def load_distance_graph(path, min_points=2):
    """The (n, n) sparse distance graph of a .npz file written by ``scipy.sparse.save_npz``, as CSR.

    Its stored entries are edge lengths (their values are checked where the graph is built,
    :func:`sakecli.core.precomputed.distance_graph`).
    """
    import scipy.sparse as sp

    try:
        A = sp.load_npz(path)
    except (OSError, ValueError, KeyError, EOFError):
        raise DataError(
            f"cannot read '{path}' as a sparse matrix: a distance graph is read from the .npz file that "
            f"scipy.sparse.save_npz writes"
        ) from None
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise DataError(f"the distance graph in '{path}' must be square (n x n), got shape {A.shape}")
    if A.shape[0] < min_points:
        raise DataError(f"the distance graph in '{path}' has {A.shape[0]} rows; at least {min_points} are needed")
    if A.dtype.kind not in "fiu":
        raise DataError(f"the distance graph in '{path}' holds {A.dtype} values, not real distances")
    return sp.csr_matrix(A, dtype=np.float64)


def _row_source(path, ext, cfg, X):
    """The RowSource of a file loaded whole (for workers that read their own rows), or None (other formats)."""
    kind = ROW_FORMATS.get(ext)
    if kind is None:
        return None
    try:
        source = RowSource(kind, path, cfg.get("dataset") if kind != "npy" else None)
    except (DataError, OSError, ValueError, KeyError):
        return None
    return source if source.shape == X.shape and source.dtype == X.dtype else None


def _check_data_file(path):
    """A data file must exist and be a regular file (a pipe or device would block or never end); a Zarr
    store (``.zarr``) is a folder."""
    if not os.path.exists(path):
        raise DataError(f"data file '{path}' does not exist (data.path)")
    if is_zarr_store(path):
        return
    if not is_regular(path):
        raise DataError(f"data file '{path}' is not a regular file (data.path)")


def is_zarr_store(path):
    """True for a folder named ``*.zarr`` (a Zarr store on disk)."""
    return os.path.isdir(path) and path.rstrip("/" + os.sep).lower().endswith(".zarr")


def feed_folder(h, folder):
    """Update the hasher ``h`` with every file under ``folder``: relative names and bytes, in sorted order."""
    for root, dirs, files in os.walk(folder):
        dirs.sort()
        for name in sorted(files):
            path = os.path.join(root, name)
            h.update(os.path.relpath(path, folder).encode() + b"\0")
            feed_file(h, path)
    return h


def load_images(folder):
    """Every image of a folder as one row of X (float32 in [0, 1]; :mod:`sakecli.io.images`).

    Returns
    -------
    X : (n, H*W*C) float32
    names : list of file names
    """
    images = ImageFolder(folder)
    return images[:], [os.path.basename(p) for p in images.files]


def _load_images(cfg, min_points=2, lazy=False):
    """The Dataset of an image folder; X a RowSource of the images (decoded when rows are read) where
    :func:`_stays_lazy` says so."""
    folder = cfg["images"]
    images = ImageFolder(folder)
    names = [os.path.basename(p) for p in images.files]
    what = f"images in '{folder}'"
    if _stays_lazy(images.shape, lazy):
        X = check_source(RowSource("images", folder), what, min_points)
    else:
        X = check_points(images[:], what, min_points)
    truth = os.path.join(folder, "truth.npy")
    U = None
    if os.path.lexists(truth):
        U = check_truth(
            load_npy(truth, "the ground truth"),
            X.shape[0],
            f"ground truth '{truth}' (one row per image, in the sorted order of the file names)",
        )
    source = X if isinstance(X, RowSource) else None
    return Dataset(X, U, names, data_fingerprint(cfg), f"images {folder}", source)


def data_fingerprint(cfg):
    """Checksum of the data source (file bytes, image files, or generator parameters) without decoding it."""
    h = hasher()
    if cfg.get("generator"):
        return _load_generator(cfg, fingerprint_only=True)
    if cfg.get("images"):
        files = list_images(cfg["images"])
        truth = os.path.join(cfg["images"], "truth.npy")
        for path in files + ([truth] if is_regular(truth) else []):
            h.update(os.path.basename(path).encode())
            feed_file(h, path)
        return h.hexdigest()
    _check_data_file(cfg["path"])
    h.update(json.dumps({k: cfg.get(k) for k in ("dataset", "variable", "truth")}, sort_keys=True).encode())
    if is_zarr_store(cfg["path"]):
        feed_folder(h, cfg["path"])
    else:
        feed_file(h, cfg["path"])  # block by block (digest.FILE_BLOCK): bounded memory, every byte counted
    return h.hexdigest()


def load_data(cfg, min_points=2, lazy=False):
    """Load the dataset described by a validated ``data`` config section (at least ``min_points`` points).

    Parameters
    ----------
    cfg : dict, the ``data`` section
    min_points : int
    lazy : bool or None, whether a 2-D .npy, HDF5 or Zarr matrix stays in its file (``X`` a
        :class:`~sakecli.io.sources.RowSource`); None: from :data:`LAZY_MIN_BYTES` on
    """
    if cfg.get("generator"):
        return _load_generator(cfg)
    if cfg.get("images"):
        return _load_images(cfg, min_points, lazy)
    return _load_file(cfg, min_points, lazy)
