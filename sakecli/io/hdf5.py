"""HDF5 artifacts: atomic writes, provenance, checksums, freshness, lazy reads (schemas: :mod:`sakecli.io.schema`).

Every artifact carries as HDF5 attributes: the stage name, the package version,
a hash of the config that stage depends on, the checksum of each input, and a
checksum of its own datasets and attributes.  Writes go to a temporary file in
the same folder that is renamed into place only once complete, so an
interrupted run never leaves a half-written artifact under the final name; and
a truncated or edited artifact fails its checksum and is never read as good.
"""

import contextlib
import errno
import json
import os
from collections.abc import Mapping

import h5py
import numpy as np

from .._version import __version__
from ..core.steps.results import RESULTS
from ..errors import ArtifactError
from .digest import hasher
from .safety import (
    HEAD_MARKER,
    MAGIC,
    USER_BLOCK,
    GuardedFile,
    check_target,
    is_regular_file,
    open_temp,
    signals_deferred,
)
from .schema import (
    SCHEMAS,
    check_layout,
    decode_attr,
    encode_attr,
)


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
        self.tmp = None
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
                fd, self.tmp = open_temp(self.path)
                self._handle = GuardedFile(fd, self.tmp)
                self._file = h5py.File(self._handle, "w", userblock_size=USER_BLOCK)
                self._file.attrs["_writer"] = MAGIC
                self._file.flush()
                # the marker in the first bytes (the user block), so even a damaged file is known as sakecli's
                os.pwrite(fd, HEAD_MARKER, 0)
            self._check_io()
        except OSError as exc:
            self._close()
            self._fail(exc)
        except BaseException:  # an interrupt: __exit__ is not called when __enter__ raises
            self._close()
            self._remove_temp()
            raise
        return self

    def __exit__(self, kind, exc, tb):
        self._close()
        if kind is not None:
            self._remove_temp()
            # an error of this file's writing; one about another file (an input that vanished) is its own
            if (
                isinstance(exc, OSError)
                and not isinstance(exc, ArtifactError)
                and getattr(exc, "filename", None) in (None, self.tmp, self.path)
            ):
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

    def _remove_temp(self):
        if self.tmp is not None:
            with contextlib.suppress(OSError):
                os.remove(self.tmp)

    def _fail(self, exc):
        self._remove_temp()
        if exc.errno == errno.ENOSPC or "No space left" in str(exc):
            raise ArtifactError(
                f"no space left on the device while writing '{self.path}'; free some space and "
                f"run again (the previous artifact, if any, is intact)"
            ) from None
        raise ArtifactError(f"cannot write '{self.path}': {exc.strerror or exc}") from None

    def create(self, name, shape, dtype):
        """An empty dataset to be filled by :meth:`append` (chunked by rows)."""
        shape = tuple(int(v) for v in shape)
        row_bytes = int(np.prod(shape[1:], dtype=np.int64)) * np.dtype(dtype).itemsize
        rows = max(1, min(shape[0], (1 << 20) // max(row_bytes, 1))) if shape and shape[0] else None
        with signals_deferred():
            self._file.create_dataset(name, shape=shape, dtype=dtype, chunks=(rows,) + shape[1:] if rows else None)
        self._check_io()
        self._hashers[name] = _dataset_hasher(dtype, shape)
        self._rows[name] = 0

    def append(self, name, block):
        """Write the next rows of a dataset made by :meth:`create`."""
        ds = self._file[name]
        start = self._rows[name]
        block = np.asarray(block, dtype=ds.dtype)
        with signals_deferred():
            ds[start : start + block.shape[0]] = block
        self._check_io()
        _feed(self._hashers[name], block)
        self._rows[name] = start + block.shape[0]

    def read(self, name, start, stop):
        """Rows start:stop of a dataset already written (e.g. to compute a summary in chunks)."""
        with signals_deferred():
            block = self._file[name][start:stop]
        self._check_io()
        return block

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
        check_layout(
            self.stage,
            {name: self._file[name].shape for name in self._rows},
            {name: self._file[name].dtype for name in self._rows},
            attrs,
        )
        digest = _combine({name: h.hexdigest() for name, h in self._hashers.items()}, attrs)
        with signals_deferred():
            f = self._file
            for key, value in attrs.items():
                f.attrs[key] = encode_attr(value)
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


class DeclaredAttrs(dict):
    """The attributes of an artifact; asking for one its schema does not declare is an error, not a None."""

    def __init__(self, values, schema):
        super().__init__(values)
        self._declared = None if schema is None else {a.name for a in schema.attrs}

    def _check(self, name):
        if self._declared is not None and name not in self._declared:
            raise KeyError(f"this artifact's schema declares no attribute '{name}' (sakecli.io.schema.SCHEMAS)")

    def __getitem__(self, name):
        self._check(name)
        return super().__getitem__(name)

    def get(self, name, default=None):
        self._check(name)
        return super().get(name, default)


class Artifact:
    """A verified artifact: ``datasets`` (dict of arrays), ``attrs`` and provenance.

    Reading a dataset or an attribute its schema (:data:`SCHEMAS`) does not
    declare raises KeyError: a reader cannot depend on something no writer
    promises.
    """

    def __init__(self, path, stage, datasets, attrs, provenance):
        self.path = path
        self.stage = stage
        self.datasets = datasets
        self.attrs = DeclaredAttrs(attrs, SCHEMAS.get(stage))
        self.provenance = provenance

    @property
    def checksum(self):
        return self.provenance["checksum"]

    def shape(self, name):
        """The shape of a dataset, without reading it when it is not read yet."""
        if isinstance(self.datasets, LazyDatasets):
            return self.datasets.shape(name)
        return np.shape(self[name])

    def __getitem__(self, name):
        schema = SCHEMAS.get(self.stage)
        if schema is not None and name not in {f.name for f in schema.datasets}:
            raise KeyError(f"{self.stage} artifacts declare no dataset '{name}' (sakecli.io.schema.SCHEMAS)")
        return self.datasets[name]


def _json_attr(f, name, kind):
    """A JSON-valued provenance attribute, checked to be of ``kind`` (dict or list)."""
    value = json.loads(decode_attr(f.attrs[name]))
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
            if decode_attr(f.attrs.get("_magic")) != MAGIC:
                raise ArtifactError(f"'{path}' is not a sakecli artifact")
            prov = {
                "stage": decode_attr(f.attrs["_stage"]),
                "version": decode_attr(f.attrs["_version"]),
                "config_hash": decode_attr(f.attrs["_config_hash"]),
                "inputs": _json_attr(f, "_inputs", dict),
                "checksum": decode_attr(f.attrs["_checksum"]),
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
            attrs = {name: decode_attr(f.attrs[name]) for name in prov["user_attrs"]}
    except (OSError, KeyError, ValueError, TypeError, AttributeError, RuntimeError) as exc:
        raise ArtifactError(f"'{path}' is damaged and cannot be read ({exc}); rerun its stage") from None
    if verify and checksum(datasets, attrs) != prov["checksum"]:
        raise ArtifactError(f"'{path}' fails its checksum (truncated or modified); rerun its stage")
    if stage is not None:
        missing = [d for d in SCHEMAS[stage].required if d not in datasets]
        if missing:
            raise ArtifactError(f"'{path}' lacks datasets {missing}; rerun its stage")
    return Artifact(path, prov["stage"], datasets, attrs, prov)


class LazyDatasets(Mapping):
    """The datasets of an artifact file, each read when first asked for (:func:`read_artifact_lazily`)."""

    def __init__(self, path, names):
        self.path = path
        self._names = tuple(names)
        self._loaded = {}

    def __getitem__(self, name):
        if name not in self._names:
            raise KeyError(name)
        if name not in self._loaded:
            try:
                with h5py.File(self.path, "r") as f:
                    self._loaded[name] = f[name][()]
            except (OSError, KeyError, ValueError, TypeError, AttributeError, RuntimeError) as exc:
                raise ArtifactError(f"'{self.path}' is damaged and cannot be read ({exc}); rerun its stage") from None
        return self._loaded[name]

    def shape(self, name):
        """The shape of a dataset, read from the file's metadata when the dataset is not loaded."""
        if name in self._loaded:
            return self._loaded[name].shape
        if name not in self._names:
            raise KeyError(name)
        try:
            with h5py.File(self.path, "r") as f:
                return tuple(f[name].shape)
        except (OSError, KeyError, ValueError, TypeError, AttributeError, RuntimeError) as exc:
            raise ArtifactError(f"'{self.path}' is damaged and cannot be read ({exc}); rerun its stage") from None

    def __contains__(self, name):
        return name in self._names  # without reading it

    def __iter__(self):
        return iter(self._names)

    def __len__(self):
        return len(self._names)


def read_artifact_lazily(path, stage):
    """An artifact already verified as it is now (:mod:`sakecli.run.cache`): provenance and attributes read,
    datasets read when first used, the checksum not recomputed.

    Returns
    -------
    Artifact whose ``datasets`` is a :class:`LazyDatasets`
    """
    prov = read_provenance(path)
    if prov["stage"] != stage:
        raise ArtifactError(f"'{path}' was written by stage '{prov['stage']}', not '{stage}'")
    try:
        with h5py.File(path, "r") as f:
            names = list(f.keys())
            attrs = {name: decode_attr(f.attrs[name]) for name in prov["user_attrs"]}
    except (OSError, KeyError, ValueError, TypeError, AttributeError, RuntimeError) as exc:
        raise ArtifactError(f"'{path}' is damaged and cannot be read ({exc}); rerun its stage") from None
    missing = [d for d in SCHEMAS[stage].required if d not in names]
    if missing:
        raise ArtifactError(f"'{path}' lacks datasets {missing}; rerun its stage")
    return Artifact(path, stage, LazyDatasets(path, names), attrs, prov)


def typed_result(art):
    """The typed result (:data:`sakecli.core.steps.results.RESULTS`) over an artifact, its datasets read when
    first used."""
    return RESULTS[art.stage].lazily(art.datasets, art.attrs, art)


def read_result(path, stage):
    """The verified artifact at ``path`` as its step's typed result (:func:`typed_result`)."""
    return typed_result(read_artifact(path, stage))


def describe(path):
    """Text listing of an artifact's datasets, shapes, attributes and provenance."""
    prov = read_provenance(path)
    lines = [
        f"{path}",
        f"  stage        {prov['stage']}",
        f"  version      {prov['version']}",
        f"  config hash  {prov['config_hash']}",
        f"  checksum     {prov['checksum']}",
    ]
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
                    lines.append(f"    {name:28s} {shorten(decode_attr(f.attrs[name]))}")
    except (OSError, KeyError, ValueError, TypeError, RuntimeError) as exc:
        raise ArtifactError(f"'{path}' is damaged and cannot be listed ({exc}); rerun its stage") from None
    return "\n".join(lines)


def shorten(value, limit=200):
    """``str(value)``, cut to ``limit`` characters (for messages and listings)."""
    text = str(value)
    return text if len(text) <= limit else text[:limit] + f"... ({len(text)} characters)"
