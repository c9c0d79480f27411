"""Point files read block by block of rows: ``.npy`` (memory-mapped), HDF5 datasets, Zarr arrays, and
folders of images (each image decoded when its row is read, :mod:`sakecli.io.images`).

A :class:`RowSource` stands for the (n, D) point matrix of a file without
holding it: it answers ``shape`` and ``dtype``, row slices ``X[a:b]``, row
lists ``X[rows]`` (any order) and ``np.asarray(X)`` (the whole matrix), each
read from the file when asked.  Blocks are read as float64 (float32 kept, as
:func:`sakecli.io.checks.check_points` does), so a block of the source and
the same rows of the loaded array are the same numbers.

It pickles as a small descriptor (format, absolute path, dataset name and the
file's size and modification time), so a Dask worker that receives it opens
the shared file itself and refuses one that changed since the run opened it.

A ``.npy`` block is read through a memory map opened for that read only: the
pages it touched leave the process with it, so reading the whole file in
blocks keeps the resident memory at one block.
"""

import errno
import os

import numpy as np

from ..errors import DataError

#: formats a RowSource reads
FORMATS = ("npy", "hdf5", "zarr", "images")
#: bytes of float64 rows read at a time (checks, selection passes, ``X[rows]``)
BLOCK_BYTES = 1 << 24


def file_stamp(path):
    """(size, mtime_ns) of a file, or of the newest file under a folder (a Zarr store)."""
    if os.path.isdir(path):
        size, newest = 0, 0
        for folder, _, files in os.walk(path):
            for name in files:
                st = os.stat(os.path.join(folder, name))
                size, newest = size + st.st_size, max(newest, st.st_mtime_ns)
        return size, newest
    st = os.stat(path)
    return st.st_size, st.st_mtime_ns


def vanished(path, exc):
    """The error of a data file that can no longer be opened while a run reads it (deleted, moved, unmounted)."""
    gone = isinstance(exc, FileNotFoundError) or getattr(exc, "errno", None) == errno.ENOENT
    what = "is gone (deleted or moved)" if gone else f"can no longer be read ({exc.strerror or exc})"
    return DataError(
        f"the data file '{path}' {what} while sakecli was reading it; put it back and rerun the "
        f"command (finished artifacts are kept)"
    )


def open_zarr(path, name=None, mode="r"):
    """The Zarr array at ``path`` (a store holding one array, or a group with the array ``name``)."""
    from ..extras import require

    zarr = require("zarr", "dask", "Zarr data (.zarr)")

    node = zarr.open(store=path, mode=mode)
    if isinstance(node, zarr.Group):
        key = name or "X"
        if key not in node:
            found = ", ".join(sorted(node.array_keys())[:20]) or "none"
            raise DataError(f"Zarr store '{path}' has no array '{key}' (it has {found}); set data.dataset")
        node = node[key]
        if not isinstance(node, zarr.Array):
            raise DataError(f"'{key}' in Zarr store '{path}' is a group, not an array; set data.dataset")
    return node


class RowSource:
    """The point matrix of a file, read when asked (see the module docstring).

    Parameters
    ----------
    kind : one of :data:`FORMATS`
    path : str, the file (a folder for Zarr and images)
    name : str or None, the HDF5 dataset or the Zarr array in a group
    stamp : (size, mtime_ns) the file must still have (default: as it is now)

    Attributes
    ----------
    shape : (n, D)
    dtype : float32 or float64, the dtype of every block read
    stored_dtype : the file's dtype
    """

    def __init__(self, kind, path, name=None, stamp=None):
        if kind not in FORMATS:
            raise ValueError(f"RowSource kind must be one of {', '.join(FORMATS)}, got {kind!r}")
        self.kind, self.path, self.name = kind, os.path.abspath(path), name
        self.stamp = tuple(stamp) if stamp is not None else file_stamp(self.path)
        self._handle = None
        array = self._array()
        self.shape = tuple(int(s) for s in array.shape)
        self.stored_dtype = np.dtype(array.dtype)
        self.dtype = np.dtype(np.float32 if self.stored_dtype == np.float32 else np.float64)

    # -- descriptor -----------------------------------------------------
    def __reduce__(self):
        return reopen, (self.descriptor(),)

    def descriptor(self):
        """The picklable description a worker reopens the file from: (kind, path, name, stamp)."""
        return self.kind, self.path, self.name, self.stamp

    def __repr__(self):
        where = f"{self.path}" + (f":{self.name}" if self.name else "")
        return f"RowSource({self.kind} {where}, shape {self.shape})"

    # -- array protocol ---------------------------------------------------
    ndim = 2

    @property
    def size(self):
        return self.shape[0] * self.shape[1]

    @property
    def nbytes(self):
        return self.size * self.dtype.itemsize

    def __len__(self):
        return self.shape[0]

    def __array__(self, dtype=None, copy=None):
        whole = self.read(0, self.shape[0])
        return whole if dtype is None else whole.astype(dtype, copy=False)

    def __getitem__(self, key):
        if isinstance(key, tuple):
            rows, cols = (key + (slice(None),))[:2] if len(key) < 2 else key[:2]
            return self[rows][:, cols]
        if key is Ellipsis:
            return self.read(0, self.shape[0])
        if isinstance(key, slice):
            start, stop, step = key.indices(self.shape[0])
            if step == 1:
                return self.read(start, max(start, stop))
            return self.take(np.arange(start, stop, step))
        if isinstance(key, (int, np.integer)):
            return self.take(np.asarray([key]))[0]
        key = np.asarray(key)
        if key.dtype == bool:
            if key.shape != (self.shape[0],):
                raise IndexError(f"a boolean row mask needs {self.shape[0]} values, got shape {key.shape}")
            key = np.flatnonzero(key)
        return self.take(key)

    # -- reads ------------------------------------------------------------
    def block_rows(self):
        """Rows per block read (:data:`BLOCK_BYTES` of float64)."""
        return max(1, BLOCK_BYTES // (8 * max(1, self.shape[1])))

    def read(self, start, stop):
        """Rows start:stop as a C-ordered (stop - start, D) array of :attr:`dtype`."""
        array = self._array()  # a .npy map is closed when this returns (its last reference)
        try:
            return np.array(array[start:stop], dtype=self.dtype, order="C")
        except (OSError, RuntimeError, ValueError, TypeError) as exc:
            raise DataError(f"cannot read rows {start}:{stop} of '{self.path}': {exc}") from None

    def take(self, rows):
        """Rows ``rows`` (int array, any order, repeats allowed) as an (len(rows), D) array of :attr:`dtype`."""
        rows = np.asarray(rows, np.int64).ravel()
        n = self.shape[0]
        if rows.size and (rows.min() < -n or rows.max() >= n):
            raise IndexError(f"row index out of range for {n} rows")
        rows = np.where(rows < 0, rows + n, rows)
        out = np.empty((rows.size, self.shape[1]), self.dtype)
        order = np.argsort(rows, kind="stable")
        ordered = rows[order]
        block = self.block_rows()
        cuts = np.flatnonzero(np.diff(ordered // block)) + 1
        for part in np.split(np.arange(ordered.size), cuts):
            if not part.size:
                continue
            wanted = ordered[part]
            lo, hi = int(wanted[0]), int(wanted[-1]) + 1
            if self.kind == "npy":  # the memory map touches the wanted rows' pages only
                out[order[part]] = self._array()[wanted]
            elif self.kind == "images":  # the wanted images only, not the ones between them
                out[order[part]] = self._array().rows(wanted)
            else:
                out[order[part]] = self.read(lo, hi)[wanted - lo]
        return out

    def blocks(self, rows=None):
        """(start, stop, X[start:stop]) for consecutive blocks of ``rows`` rows (default :meth:`block_rows`)."""
        rows = rows or self.block_rows()
        for start in range(0, self.shape[0], rows):
            stop = min(self.shape[0], start + rows)
            yield start, stop, self.read(start, stop)

    # -- the file ---------------------------------------------------------
    def _array(self):
        """The file's array object (a fresh memory map for .npy; an open dataset or Zarr array otherwise)."""
        if self.kind == "npy":
            self._check_stamp()
            try:
                return np.load(self.path, mmap_mode="r", allow_pickle=False)
            except OSError as exc:
                raise vanished(self.path, exc) from None
        if self._handle is None:
            self._check_stamp()
            if self.kind == "hdf5":
                import h5py

                self._file = h5py.File(self.path, "r")
                self._handle = self._file[self.name or "X"]
            elif self.kind == "images":
                from .images import ImageFolder

                self._handle = ImageFolder(self.path)
            else:
                self._handle = open_zarr(self.path, self.name)
        return self._handle

    def _check_stamp(self):
        if self.kind == "zarr" and self._handle is not None:
            return
        try:
            stamp = file_stamp(self.path)
        except OSError as exc:
            raise vanished(self.path, exc) from None
        if stamp != self.stamp:
            raise DataError(
                f"the data file '{self.path}' changed while sakecli was reading it (its size or "
                f"modification time differs from the run's start); rerun the command"
            )

    def close(self):
        """Close the open file (reopened on the next read)."""
        f = getattr(self, "_file", None)
        if f is not None:
            f.close()
            self._file = None
        self._handle = None


#: sources reopened in this process, by descriptor (a worker opens each file once, not once per task)
_OPENED = {}


def reopen(descriptor):
    """The :class:`RowSource` of a descriptor (:meth:`RowSource.descriptor`), opened once per process."""
    descriptor = tuple(descriptor[:3]) + (tuple(descriptor[3]),)
    if descriptor not in _OPENED:
        if len(_OPENED) > 16:
            _OPENED.clear()
        _OPENED[descriptor] = RowSource(*descriptor)
    return _OPENED[descriptor]


def is_source(X):
    """True for a :class:`RowSource` (rows read from a file when asked)."""
    return isinstance(X, RowSource)
