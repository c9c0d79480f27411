"""HDF5 artifacts: schemas, atomic writes, provenance, checksums, freshness.

Every artifact carries as HDF5 attributes: the stage name, the package version,
a hash of the config that stage depends on, the checksum of each input, and a
checksum of its own datasets and attributes.  Writes go to a temporary file in
the same folder that is renamed into place only once complete, so an
interrupted run never leaves a half-written artifact under the final name; and
a truncated or edited artifact fails its checksum and is never read as good.
"""

import contextlib
import errno
import io
import json
import os
import re
import signal
import stat
import threading

import h5py
import numpy as np

from . import __version__
from .digest import hasher
from .errors import ArtifactError

MAGIC = "sakecli-artifact-1"

#: part of the name of every temporary file this package writes (``.NAME.sakecli-tmp-PID``)
TEMP_TAG = ".sakecli-tmp-"
_TEMP_NAME = re.compile(r"^\..+\.sakecli-tmp-\d+(\.old)?$")

#: how far into a file the marker written when a temporary file is created is looked for
MARKER_SCAN_BYTES = 1 << 20

#: stage -> file name and the datasets it must hold
SCHEMAS = {
    "graph": ("graph.h5", ("unique_rows", "inverse", "labels", "knn_indices", "knn_distances",
                           "graph_indptr", "graph_indices", "graph_data")),
    "neighborhoods": ("neighborhoods.h5", ("index", "distance")),
    "local": ("local.h5", ("Y", "basis", "rank", "mds_residual")),
    "assemble": ("assemble.h5", ("data", "indices", "indptr", "shape")),
    "solve": ("embedding.h5", ("Z", "input_rows", "eigenvalues", "eigenvectors", "mds_residual",
                               "relative_position_error", "distortion")),
    # written where the user asks (sake transform -o FILE); the name is only a default
    "transform": ("transform.h5", ("Z", "neighbors", "weights", "mds_residual")),
    # the steps of `sake deform` before its result (sakecli.deform_stage)
    "deform_neighborhoods": ("deform_neighborhoods.h5", ("P", "centre", "nb_ptr", "nb_idx", "pole_ptr", "pole_idx",
                                                         "pole_radii")),
    "deform_spectral": ("deform_spectral.h5", ("positions", "affine", "eigenvalues", "handle_residual")),
    "deform": ("deform.h5", ("positions", "handle_indices", "handle_targets", "handle_residual", "eigenvalues")),
}


def artifact_path(output, stage):
    """Path of a stage's artifact inside the run folder."""
    return os.path.join(output, SCHEMAS[stage][0])


def temp_path(path, suffix=""):
    """Name of the temporary file that becomes ``path``: same folder, hidden, tagged with the pid."""
    folder, base = os.path.split(os.path.abspath(path))
    return os.path.join(folder, f".{base}{TEMP_TAG}{os.getpid()}{suffix}")


def is_regular_file(path):
    """True for a regular file (not a folder, link, pipe, socket or device)."""
    try:
        return stat.S_ISREG(os.lstat(path).st_mode)
    except OSError:
        return False


def holds_marker(path):
    """True when the first bytes of a regular file hold the artifact marker."""
    try:
        with open(path, "rb") as fh:
            return MAGIC.encode() in fh.read(MARKER_SCAN_BYTES)
    except OSError:
        return False


def is_sakecli_file(path):
    """True when a regular file was written by sakecli: an artifact, or one of its temporary files.

    A file that HDF5 can open must carry the marker attribute; a damaged one
    (truncated, say) must hold the marker in its first bytes, where every
    artifact writer puts it when the file is created.
    """
    if not is_regular_file(path):
        return False
    try:
        with h5py.File(path, "r") as f:
            return MAGIC in (_from_attr(f.attrs.get("_magic")), _from_attr(f.attrs.get("_writer")))
    except Exception:  # h5py raises several types for files it cannot parse
        return holds_marker(path)


def is_own_temp(folder, name):
    """True for a temporary file that sakecli made in ``folder`` (its name pattern and its marker)."""
    return bool(_TEMP_NAME.match(name)) and is_sakecli_file(os.path.join(folder, name))


def remove_own_temps(folder):
    """Remove the temporary files a killed sakecli run left in ``folder``; nothing else is touched."""
    for name in os.listdir(folder):
        if is_own_temp(folder, name):
            with contextlib.suppress(OSError):
                os.remove(os.path.join(folder, name))


def same_file(a, b):
    """True when two paths name the same existing file."""
    try:
        return os.path.samefile(a, b)
    except (OSError, ValueError):
        return False


def check_target(path, protected=None):
    """Refuse to write ``path`` unless it is absent or a regular file that sakecli wrote.

    Parameters
    ----------
    path : str
    protected : dict path -> description, optional
        Files that must never be replaced (the inputs of the command).

    Raises
    ------
    ArtifactError
    """
    for other, what in (protected or {}).items():
        if other and same_file(path, other):
            raise ArtifactError(f"'{path}' is {what}; sakecli never writes over its inputs: choose another "
                                f"output")
    if not os.path.lexists(path):
        return
    if not is_regular_file(path):
        raise ArtifactError(f"'{path}' exists and is not a regular file (a folder, link, pipe or device); "
                            f"sakecli writes only regular files it owns: choose another output")
    if not is_sakecli_file(path):
        raise ArtifactError(f"'{path}' exists and is not a sakecli artifact; sakecli never overwrites a file "
                            f"it did not write: move it away or choose another output")


@contextlib.contextmanager
def signals_deferred():
    """Hold SIGINT and SIGTERM while HDF5 works; deliver them once it is done.

    An interrupt raised inside HDF5 (or inside the file callbacks it calls)
    can be swallowed or leave the library in a broken state, so it waits for
    the end of the operation and is then delivered as usual.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught = []

    def hold(signum, frame):
        caught.append(signum)

    old = {sig: signal.signal(sig, hold) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler if handler is not None else signal.SIG_DFL)
        if caught:
            signal.raise_signal(caught[0])


class _GuardedFile(io.FileIO):
    """The file under an artifact being written: a failed write is recorded instead of raised into HDF5.

    HDF5 left with a failed write (a full disk) can crash the process when it
    later flushes or closes the file, so every write reports success to it and
    :class:`ArtifactWriter` checks :attr:`error` after each operation.
    """

    def __init__(self, path):
        super().__init__(path, "w+")
        self.error = None

    def _write_bytes(self, data):
        """Write all of ``data`` (OSError on failure)."""
        view = memoryview(data).cast("B")
        while view.nbytes:
            done = super().write(view)
            view = view[done:]

    def write(self, data):
        size = memoryview(data).nbytes
        if self.error is None:
            try:
                self._write_bytes(data)
            except OSError as exc:
                self.error = exc
        return size

    def truncate(self, size=None):
        if self.error is None:
            try:
                return super().truncate(size)
            except OSError as exc:
                self.error = exc
        return size


def _dataset_hasher(dtype, shape):
    """A blake2b of one dataset, fed with its bytes in row order after its dtype and shape."""
    h = hasher()
    h.update(f"{np.dtype(dtype).str}|{tuple(shape)}|".encode())
    return h


def _feed(h, arr):
    arr = np.ascontiguousarray(arr)
    if arr.size:
        h.update(memoryview(arr).cast("B"))


def _combine(digests, attrs):
    """Artifact checksum from the per-dataset digests (name -> hex) and the user attributes."""
    h = hasher()
    for name in sorted(digests):
        h.update(f"{name}|{digests[name]}|".encode())
    h.update(json.dumps(attrs, sort_keys=True, default=str).encode())
    return h.hexdigest()


def checksum(datasets, attrs):
    """blake2b over every dataset's digest (dtype, shape, bytes) and the user attributes."""
    digests = {}
    for name, arr in datasets.items():
        arr = np.asarray(arr)
        h = _dataset_hasher(arr.dtype, arr.shape)
        _feed(h, arr)
        digests[name] = h.hexdigest()
    return _combine(digests, attrs)


def _to_attr(value):
    if isinstance(value, (dict, list, tuple)) or value is None:
        return "json:" + json.dumps(value, default=str)
    return value


def _from_attr(value):
    if isinstance(value, bytes):
        value = value.decode()
    if isinstance(value, str) and value.startswith("json:"):
        return json.loads(value[5:])
    if isinstance(value, np.generic):
        return value.item()
    return value


class ArtifactWriter:
    """Write an artifact atomically, whole datasets or row blocks at a time.

    Everything goes to a temporary file in the same folder, renamed into place
    by :meth:`commit` only once complete; on any error or interruption the
    temporary file is removed and a previous artifact of the same name is
    untouched.  Row blocks of a dataset must come in order (their digest is
    computed as they arrive), so the artifact never has to be in memory whole.

    Use as a context manager::

        with ArtifactWriter(path, "local") as w:
            w.create("Y", (n, m, d), float)
            w.append("Y", block)            # rows in order
            w.put("rank", rank)
            w.commit(attrs, config_hash, inputs)
    """

    def __init__(self, path, stage):
        self.path = path
        self.stage = stage
        self.folder = os.path.dirname(os.path.abspath(path))
        self.tmp = temp_path(path)
        self._handle = None
        self._file = None
        self._hashers = {}
        self._rows = {}
        self.digest = None

    def __enter__(self):
        check_target(self.path)
        try:
            os.makedirs(self.folder, exist_ok=True)
            with signals_deferred():
                self._handle = _GuardedFile(self.tmp)
                self._file = h5py.File(self._handle, "w")
                # the marker sits in the first bytes, so even a damaged file is known as sakecli's
                self._file.attrs["_writer"] = MAGIC
                self._file.flush()
            self._check_io()
        except OSError as exc:
            self._close()
            self._fail(exc)
        except BaseException:  # an interrupt: __exit__ is not called when __enter__ raises
            self._close()
            with contextlib.suppress(OSError):
                os.remove(self.tmp)
            raise
        return self

    def __exit__(self, kind, exc, tb):
        self._close()
        if kind is not None:
            with contextlib.suppress(OSError):
                os.remove(self.tmp)
            if isinstance(exc, OSError) and not isinstance(exc, ArtifactError):
                self._fail(exc)
        return False

    def _close(self):
        """Close the HDF5 file and the file under it (no error: writes never fail inside HDF5)."""
        with signals_deferred():
            if self._file is not None:
                with contextlib.suppress(Exception):
                    self._file.close()
                self._file = None
            if self._handle is not None:
                with contextlib.suppress(OSError):
                    self._handle.close()

    def _check_io(self):
        """Raise the clean error of a write that failed under HDF5 (the temporary file is removed)."""
        if self._handle is not None and self._handle.error is not None:
            error = self._handle.error
            self._close()
            self._fail(error)

    def _fail(self, exc):
        with contextlib.suppress(OSError):
            os.remove(self.tmp)
        if exc.errno == errno.ENOSPC or "No space left" in str(exc):
            raise ArtifactError(f"no space left on the device while writing '{self.path}'; free some space and "
                                f"run again (the previous artifact, if any, is intact)") from None
        raise ArtifactError(f"cannot write '{self.path}': {exc.strerror or exc}") from None

    def create(self, name, shape, dtype):
        """An empty dataset to be filled by :meth:`append` (chunked by rows)."""
        shape = tuple(int(v) for v in shape)
        row_bytes = int(np.prod(shape[1:], dtype=np.int64)) * np.dtype(dtype).itemsize
        rows = max(1, min(shape[0], (1 << 20) // max(row_bytes, 1))) if shape and shape[0] else None
        with signals_deferred():
            self._file.create_dataset(name, shape=shape, dtype=dtype,
                                      chunks=(rows,) + shape[1:] if rows else None)
        self._check_io()
        self._hashers[name] = _dataset_hasher(dtype, shape)
        self._rows[name] = 0

    def append(self, name, block):
        """Write the next rows of a dataset made by :meth:`create`."""
        ds = self._file[name]
        start = self._rows[name]
        block = np.asarray(block, dtype=ds.dtype)
        with signals_deferred():
            ds[start:start + block.shape[0]] = block
        self._check_io()
        _feed(self._hashers[name], block)
        self._rows[name] = start + block.shape[0]

    def put(self, name, arr):
        """Write a whole dataset."""
        arr = np.asarray(arr)
        big = arr.nbytes > (1 << 20) and arr.ndim >= 1
        with signals_deferred():
            self._file.create_dataset(name, data=arr, chunks=True if big else None)
        self._check_io()
        h = _dataset_hasher(arr.dtype, arr.shape)
        _feed(h, arr)
        self._hashers[name] = h
        self._rows[name] = arr.shape[0] if arr.ndim else 0

    def commit(self, attrs=None, config_hash="", inputs=None):
        """Write provenance and attributes, then move the file into place. Returns the checksum."""
        attrs = dict(attrs or {})
        for name, rows in self._rows.items():
            expected = self._file[name].shape[0] if self._file[name].ndim else 0
            if rows != expected:
                raise ArtifactError(f"dataset '{name}' of '{self.path}' got {rows} of {expected} rows")
        digest = _combine({name: h.hexdigest() for name, h in self._hashers.items()}, attrs)
        with signals_deferred():
            f = self._file
            for key, value in attrs.items():
                f.attrs[key] = _to_attr(value)
            f.attrs["_magic"] = MAGIC
            f.attrs["_stage"] = self.stage
            f.attrs["_version"] = __version__
            f.attrs["_config_hash"] = config_hash
            f.attrs["_inputs"] = json.dumps(dict(inputs or {}), sort_keys=True)
            f.attrs["_user_attrs"] = json.dumps(sorted(attrs))
            f.attrs["_checksum"] = digest
            f.close()
            self._file = None
            self._check_io()
            try:
                self._handle.flush()
                os.fsync(self._handle.fileno())
            except OSError as exc:
                self._close()
                self._fail(exc)
            self._handle.close()
            check_target(self.path)  # nothing foreign appeared at the name while the artifact was written
            os.replace(self.tmp, self.path)
            with contextlib.suppress(OSError):
                dfd = os.open(self.folder, os.O_RDONLY)
                os.fsync(dfd)
                os.close(dfd)
        self.digest = digest
        return digest


def write_artifact(path, stage, datasets, attrs=None, config_hash="", inputs=None):
    """Write an artifact atomically from whole arrays (see :class:`ArtifactWriter`).

    Parameters
    ----------
    path : str
    stage : str
    datasets : dict name -> array
    attrs : dict of user attributes (JSON-able values)
    config_hash : str, hash of the config this stage depends on
    inputs : dict name -> checksum of each input (artifacts, data)

    Returns
    -------
    str, the artifact's checksum.
    """
    with ArtifactWriter(path, stage) as writer:
        for name, arr in datasets.items():
            writer.put(name, arr)
        return writer.commit(attrs, config_hash, inputs)


class Artifact:
    """A verified artifact: ``datasets`` (dict of arrays), ``attrs`` and provenance."""

    def __init__(self, path, stage, datasets, attrs, provenance):
        self.path = path
        self.stage = stage
        self.datasets = datasets
        self.attrs = attrs
        self.provenance = provenance

    @property
    def checksum(self):
        return self.provenance["checksum"]

    def __getitem__(self, name):
        return self.datasets[name]


def _json_attr(f, name, kind):
    """A JSON-valued provenance attribute, checked to be of ``kind`` (dict or list)."""
    value = json.loads(_from_attr(f.attrs[name]))
    if not isinstance(value, kind):
        raise ValueError(f"attribute {name} is not a JSON {kind.__name__}")
    return value


def read_provenance(path):
    """Provenance attributes of an artifact, without reading its data.

    Raises ArtifactError when the file is not a readable sakecli artifact.
    """
    if not is_regular_file(path) and not os.path.isfile(path):
        raise ArtifactError(f"'{path}' is not a regular file, so not a sakecli artifact")
    try:
        with h5py.File(path, "r") as f:
            if _from_attr(f.attrs.get("_magic")) != MAGIC:
                raise ArtifactError(f"'{path}' is not a sakecli artifact")
            prov = {
                "stage": _from_attr(f.attrs["_stage"]),
                "version": _from_attr(f.attrs["_version"]),
                "config_hash": _from_attr(f.attrs["_config_hash"]),
                "inputs": _json_attr(f, "_inputs", dict),
                "checksum": _from_attr(f.attrs["_checksum"]),
                "user_attrs": _json_attr(f, "_user_attrs", list),
            }
    except (OSError, KeyError, ValueError, TypeError, RuntimeError) as exc:
        raise ArtifactError(f"'{path}' is not a readable sakecli artifact ({exc})") from None
    if prov["stage"] not in SCHEMAS or not all(isinstance(v, str) for v in prov["user_attrs"]):
        raise ArtifactError(f"'{path}' is not a readable sakecli artifact (its provenance is malformed)")
    return prov


def read_artifact(path, stage=None, verify=True):
    """Read and verify an artifact.

    Parameters
    ----------
    path : str
    stage : str, optional, the stage it must come from
    verify : bool, recompute the checksum (a corrupted file raises)

    Returns
    -------
    Artifact
    """
    if not os.path.exists(path):
        raise ArtifactError(f"artifact '{path}' does not exist")
    prov = read_provenance(path)
    if stage is not None and prov["stage"] != stage:
        raise ArtifactError(f"'{path}' was written by stage '{prov['stage']}', not '{stage}'")
    try:
        with h5py.File(path, "r") as f:
            datasets = {name: f[name][()] for name in f.keys()}
            attrs = {name: _from_attr(f.attrs[name]) for name in prov["user_attrs"]}
    except (OSError, KeyError, ValueError, TypeError, AttributeError, RuntimeError) as exc:
        raise ArtifactError(f"'{path}' is damaged and cannot be read ({exc}); rerun its stage") from None
    if verify and checksum(datasets, attrs) != prov["checksum"]:
        raise ArtifactError(f"'{path}' fails its checksum (truncated or modified); rerun its stage")
    if stage is not None:
        missing = [d for d in SCHEMAS[stage][1] if d not in datasets]
        if missing:
            raise ArtifactError(f"'{path}' lacks datasets {missing}; rerun its stage")
    return Artifact(path, prov["stage"], datasets, attrs, prov)


def describe(path):
    """Text listing of an artifact's datasets, shapes, attributes and provenance."""
    prov = read_provenance(path)
    lines = [f"{path}", f"  stage        {prov['stage']}", f"  version      {prov['version']}",
             f"  config hash  {prov['config_hash']}", f"  checksum     {prov['checksum']}"]
    for name, digest in sorted(prov["inputs"].items()):
        lines.append(f"  input        {name}: {shorten(digest)}")
    try:
        with h5py.File(path, "r") as f:
            lines.append("  datasets")
            for name in f.keys():
                ds = f[name]
                lines.append(f"    {name:28s} {str(getattr(ds, 'shape', 'group')):20s} {getattr(ds, 'dtype', '')}")
            if prov["user_attrs"]:
                lines.append("  attributes")
                for name in prov["user_attrs"]:
                    lines.append(f"    {name:28s} {shorten(_from_attr(f.attrs[name]))}")
    except (OSError, KeyError, ValueError, TypeError, RuntimeError) as exc:
        raise ArtifactError(f"'{path}' is damaged and cannot be listed ({exc}); rerun its stage") from None
    return "\n".join(lines)


def shorten(value, limit=200):
    """``str(value)``, cut to ``limit`` characters (for messages and listings)."""
    text = str(value)
    return text if len(text) <= limit else text[:limit] + f"... ({len(text)} characters)"
