"""The files a deform run writes besides its artifacts, and which of them are its own: the deformed mesh and the frames, each owned by the digest deform.h5 records for its name."""

import os

from ..errors import ArtifactError
from ..io.digest import file_digest
from ..io.hdf5 import read_provenance
from ..io.safety import check_target, same_file
from ..io.schema import decode_attr


def _deform_attr(path, name):
    """The attribute ``name`` a deform.h5 records, decoded (None when there is none or no readable deform
    artifact)."""
    import h5py

    try:
        if read_provenance(path)["stage"] != "deform":
            return None
        with h5py.File(path, "r") as f:
            value = f.attrs.get(name)
    except (ArtifactError, OSError, KeyError):
        return None
    return decode_attr(value) if value is not None else None


def recorded_mesh_file(path):
    """The ``mesh_file`` a deform.h5 records (None when there is no readable deform artifact)."""
    return _deform_attr(path, "mesh_file")


def recorded_mesh_digests(path):
    """The ``mesh_digests`` a deform.h5 records: file name (relative to output) -> digest of the bytes `sake
    deform` wrote there; None when the deform.h5 has no such record (written before it was kept) or there is
    no readable deform artifact."""
    value = _deform_attr(path, "mesh_digests")
    return {str(k): str(v) for k, v in value.items()} if isinstance(value, dict) else None


def _ours(file, name, digests):
    """Whether the regular file ``file`` holds the bytes `sake deform` recorded writing at ``name``: its digest
    is the recorded one (a deform.h5 without digests, from before they were kept: the recorded name decides)."""
    if digests is None:
        return True
    return name in digests and file_digest(file) == digests[name]


def recorded_frame_files(path):
    """The ``frames_written`` a deform.h5 records: every frame mesh `sake deform` wrote into its folder (empty
    when there is no readable deform artifact)."""
    value = _deform_attr(path, "frames_written")
    return [str(v) for v in value] if isinstance(value, list) else []


def check_deform_outputs(cfg, paths, mesh_path, frame_paths=()):
    """Refuse, before anything is computed, outputs that are inputs or files sakecli did not write.

    ``paths`` are the artifacts of the deform steps, the last one deform.h5; an
    existing deformed mesh may be replaced only when that deform.h5 records it
    as its own: its name, and the digest of the bytes written there (a user's
    file put at that name is not ours, whatever its name).
    """
    protected = {cfg["input"]: "the input geometry (input)"}
    for g in cfg["handles"]:
        for key in ("indices_file", "targets_file"):
            if key in g:
                protected[g[key]] = f"a handle file ({key})"
    for path in paths:
        check_target(path, protected)
    path = paths[-1]
    for other, what in protected.items():
        if same_file(mesh_path, other):
            raise ArtifactError(
                f"'{mesh_path}' is {what}; sakecli never writes over its inputs: choose another mesh_out or output"
            )
    if os.path.lexists(mesh_path):
        if not os.path.isfile(mesh_path) or os.path.islink(mesh_path):
            raise ArtifactError(f"'{mesh_path}' exists and is not a regular file; choose another mesh_out")
        name = os.path.basename(mesh_path)
        if recorded_mesh_file(path) != name or not _ours(mesh_path, name, recorded_mesh_digests(path)):
            raise ArtifactError(
                f"'{mesh_path}' exists and was not written by `sake deform` into this folder; "
                f"sakecli never overwrites a file it did not write: move it away or choose "
                f"another mesh_out"
            )
    if frame_paths:
        folder = os.path.dirname(frame_paths[0])
        if os.path.lexists(folder) and (not os.path.isdir(folder) or os.path.islink(folder)):
            raise ArtifactError(f"'{folder}' exists and is not a folder; move it away (the frames' meshes go there)")
        recorded = set(recorded_frame_files(path))
        digests = recorded_mesh_digests(path)
        for frame in frame_paths:
            name = os.path.relpath(frame, os.path.dirname(path))
            if os.path.lexists(frame) and (
                name not in recorded
                or not os.path.isfile(frame)
                or os.path.islink(frame)
                or not _ours(frame, name, digests)
            ):
                raise ArtifactError(
                    f"'{frame}' exists and was not written by `sake deform` into this folder; "
                    f"sakecli never overwrites a file it did not write: move it away"
                )
