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
import hashlib
import json
import os

import h5py
import numpy as np

from . import __version__
from .errors import ArtifactError

MAGIC = "sakecli-artifact-1"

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


def _dataset_hasher(dtype, shape):
    """A blake2b of one dataset, fed with its bytes in row order after its dtype and shape."""
    h = hashlib.blake2b(digest_size=16)
    h.update(f"{np.dtype(dtype).str}|{tuple(shape)}|".encode())
    return h


def _feed(h, arr):
    arr = np.ascontiguousarray(arr)
    if arr.size:
        h.update(memoryview(arr).cast("B"))


def _combine(digests, attrs):
    """Artifact checksum from the per-dataset digests (name -> hex) and the user attributes."""
    h = hashlib.blake2b(digest_size=16)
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
        self.tmp = os.path.join(self.folder, f".{os.path.basename(path)}.tmp-{os.getpid()}")
        self._file = None
        self._hashers = {}
        self._rows = {}
        self.digest = None

    def __enter__(self):
        try:
            os.makedirs(self.folder, exist_ok=True)
            self._file = h5py.File(self.tmp, "w")
        except OSError as exc:
            self._fail(exc)
        return self

    def __exit__(self, kind, exc, tb):
        if self._file is not None:
            with contextlib.suppress(Exception):
                self._file.close()
        if kind is not None:
            with contextlib.suppress(OSError):
                os.remove(self.tmp)
            if isinstance(exc, OSError) and not isinstance(exc, ArtifactError):
                self._fail(exc)
        return False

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
        self._file.create_dataset(name, shape=shape, dtype=dtype,
                                  chunks=(rows,) + shape[1:] if rows else None)
        self._hashers[name] = _dataset_hasher(dtype, shape)
        self._rows[name] = 0

    def append(self, name, block):
        """Write the next rows of a dataset made by :meth:`create`."""
        ds = self._file[name]
        start = self._rows[name]
        block = np.asarray(block, dtype=ds.dtype)
        ds[start:start + block.shape[0]] = block
        _feed(self._hashers[name], block)
        self._rows[name] = start + block.shape[0]

    def put(self, name, arr):
        """Write a whole dataset."""
        arr = np.asarray(arr)
        big = arr.nbytes > (1 << 20) and arr.ndim >= 1
        self._file.create_dataset(name, data=arr, chunks=True if big else None)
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
        with open(self.tmp, "rb+") as fh:
            os.fsync(fh.fileno())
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


def read_provenance(path):
    """Provenance attributes of an artifact, without reading its data.

    Raises ArtifactError when the file is not a readable sakecli artifact.
    """
    try:
        with h5py.File(path, "r") as f:
            if _from_attr(f.attrs.get("_magic")) != MAGIC:
                raise ArtifactError(f"'{path}' is not a sakecli artifact")
            return {
                "stage": _from_attr(f.attrs["_stage"]),
                "version": _from_attr(f.attrs["_version"]),
                "config_hash": _from_attr(f.attrs["_config_hash"]),
                "inputs": json.loads(_from_attr(f.attrs["_inputs"])),
                "checksum": _from_attr(f.attrs["_checksum"]),
            }
    except (OSError, KeyError, ValueError) as exc:
        raise ArtifactError(f"'{path}' is not a readable sakecli artifact ({exc})") from None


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
            names = json.loads(_from_attr(f.attrs["_user_attrs"]))
            attrs = {name: _from_attr(f.attrs[name]) for name in names}
    except (OSError, KeyError, ValueError) as exc:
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
        lines.append(f"  input        {name}: {digest}")
    with h5py.File(path, "r") as f:
        lines.append("  datasets")
        for name in f.keys():
            ds = f[name]
            lines.append(f"    {name:28s} {str(ds.shape):20s} {ds.dtype}")
        names = json.loads(_from_attr(f.attrs["_user_attrs"]))
        if names:
            lines.append("  attributes")
            for name in names:
                lines.append(f"    {name:28s} {_from_attr(f.attrs[name])}")
    return "\n".join(lines)
