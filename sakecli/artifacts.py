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
                               "relative_position_error")),
    # written where the user asks (sake transform -o FILE); the name is only a default
    "transform": ("transform.h5", ("Z", "neighbors", "weights", "mds_residual")),
    "deform": ("deform.h5", ("positions", "handle_indices", "handle_targets", "handle_residual", "eigenvalues")),
}


def artifact_path(output, stage):
    """Path of a stage's artifact inside the run folder."""
    return os.path.join(output, SCHEMAS[stage][0])


def _hash_array(h, name, arr):
    arr = np.ascontiguousarray(arr)
    h.update(f"{name}|{arr.dtype.str}|{arr.shape}|".encode())
    h.update(memoryview(arr).cast("B") if arr.size else b"")


def checksum(datasets, attrs):
    """blake2b of the datasets (name, dtype, shape, bytes) and user attributes."""
    h = hashlib.blake2b(digest_size=16)
    for name in sorted(datasets):
        _hash_array(h, name, np.asarray(datasets[name]))
    h.update(json.dumps(attrs, sort_keys=True, default=str).encode())
    return h.hexdigest()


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


def write_artifact(path, stage, datasets, attrs=None, config_hash="", inputs=None):
    """Write an artifact atomically.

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
    attrs = dict(attrs or {})
    inputs = dict(inputs or {})
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    digest = checksum(datasets, attrs)
    tmp = os.path.join(folder, f".{os.path.basename(path)}.tmp-{os.getpid()}")
    try:
        with h5py.File(tmp, "w") as f:
            for name, arr in datasets.items():
                arr = np.asarray(arr)
                big = arr.nbytes > (1 << 20) and arr.ndim >= 1
                f.create_dataset(name, data=arr, chunks=True if big else None)
            for key, value in attrs.items():
                f.attrs[key] = _to_attr(value)
            f.attrs["_magic"] = MAGIC
            f.attrs["_stage"] = stage
            f.attrs["_version"] = __version__
            f.attrs["_config_hash"] = config_hash
            f.attrs["_inputs"] = json.dumps(inputs, sort_keys=True)
            f.attrs["_user_attrs"] = json.dumps(sorted(attrs))
            f.attrs["_checksum"] = digest
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        with contextlib.suppress(OSError):
            dfd = os.open(folder, os.O_RDONLY)
            os.fsync(dfd)
            os.close(dfd)
    except OSError as exc:
        with contextlib.suppress(OSError):
            os.remove(tmp)
        if exc.errno == errno.ENOSPC or "No space left" in str(exc):
            raise ArtifactError(f"no space left on the device while writing '{path}'; free some space and "
                                f"run again (the previous artifact, if any, is intact)") from None
        raise ArtifactError(f"cannot write '{path}': {exc.strerror or exc}") from None
    except BaseException:
        with contextlib.suppress(OSError):
            os.remove(tmp)
        raise
    return digest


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
