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
import tempfile
import threading
from collections.abc import Mapping
from dataclasses import dataclass

import h5py
import numpy as np

from ._version import __version__
from .digest import hasher
from .errors import ArtifactError

MAGIC = "sakecli-artifact-1"

#: part of the name of every temporary file this package writes (``.NAME.sakecli-tmp-RANDOM[.SUFFIX]``)
TEMP_TAG = ".sakecli-tmp-"
_TEMP_NAME = re.compile(r"^\..+\.sakecli-tmp-[A-Za-z0-9_]+(\.[A-Za-z0-9]+)?$")

#: the first bytes of every artifact (HDF5's user block, which HDF5 itself never writes): the marker by
#: which even a damaged artifact is known as sakecli's
HEAD_MARKER = (MAGIC + "\n").encode()
#: the user block's size (HDF5 puts its superblock after it)
USER_BLOCK = 512
#: the first line of every page `sake view` writes (:mod:`sakecli.view_page`): the marker of a page it may replace
PAGE_HEAD = "<!DOCTYPE html>\n<!-- sakecli-artifact-1: a page written by sake view -->\n"

#: how far into a file its marker at the head is looked for (the PNG chunks before the image data)
MARKER_SCAN_BYTES = 1 << 20

#: the PNG text chunk (keyword, text) that marks a figure written by ``sake plot``
PNG_MARKER = ("sakecli", "sakecli-figure-1")
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@dataclass(frozen=True)
class Field:
    """One dataset of an artifact.

    Attributes
    ----------
    name : str
    kind : {'float', 'int', 'bytes'}
        float64, a signed integer type, or fixed-length bytes.
    shape : tuple of str
        One entry per axis: a size symbol shared by the artifact's datasets
        (``"n"``), a symbol plus or minus a number (``"K+1"``), a number
        (``"3"``), or ``"*"`` for any size.
    doc : str
    optional : bool
        Written only in some runs (ground truth, refinement, ...).
    """

    name: str
    kind: str
    shape: tuple
    doc: str
    optional: bool = False


@dataclass(frozen=True)
class Attr:
    """One user attribute of an artifact (any JSON-able value)."""

    name: str
    doc: str
    optional: bool = False


@dataclass(frozen=True)
class Schema:
    """The layout of one artifact: its file name, datasets and attributes."""

    file: str
    datasets: tuple
    attrs: tuple

    @property
    def required(self):
        """Names of the datasets every artifact of this schema holds."""
        return tuple(f.name for f in self.datasets if not f.optional)

    def field(self, name):
        """The :class:`Field` called ``name``."""
        for f in self.datasets:
            if f.name == name:
                return f
        raise KeyError(name)

    def layout(self, name, **sizes):
        """(shape, dtype) of a dataset for the given size symbols, e.g. ``layout("Y", n=10, m=13, d=2)``."""
        f = self.field(name)
        return tuple(_axis_size(axis, sizes) for axis in f.shape), _KIND_DTYPE[f.kind]


_KIND_DTYPE = {"float": np.float64, "int": np.int64, "bytes": np.bytes_}
_KIND_LETTERS = {"float": "f", "int": "iu", "bytes": "S"}
_AXIS = re.compile(r"^([A-Za-z_]\w*)([+-]\d+)?$")


def _axis_size(axis, sizes):
    """The size an axis entry of :class:`Field` names, given the symbols' sizes (None for '*' or unknown)."""
    if axis == "*":
        return None
    if axis.isdigit():
        return int(axis)
    symbol, offset = _AXIS.match(axis).groups()
    if symbol not in sizes:
        return None
    return sizes[symbol] + int(offset or 0)


def check_layout(stage, shapes, dtypes, attrs):
    """Raise ArtifactError unless datasets (name -> shape, dtype) and attribute names fit ``SCHEMAS[stage]``.

    Every required dataset is there, nothing undeclared is, each dtype is of
    its field's kind and each shape has its field's axes, with every size
    symbol standing for one size across the artifact.
    """
    schema = SCHEMAS[stage]
    declared = {f.name for f in schema.datasets}
    problems = [f"dataset '{name}' is not in the schema" for name in shapes if name not in declared]
    problems += [f"dataset '{name}' is missing" for name in schema.required if name not in shapes]
    names = {a.name for a in schema.attrs}
    problems += [f"attribute '{name}' is not in the schema" for name in attrs if name not in names]
    problems += [f"attribute '{a.name}' is missing" for a in schema.attrs if not a.optional and a.name not in attrs]
    sizes = {}
    for f in schema.datasets:
        if f.name not in shapes:
            continue
        shape, kind = tuple(shapes[f.name]), np.dtype(dtypes[f.name]).kind
        if kind not in _KIND_LETTERS[f.kind]:
            problems.append(f"dataset '{f.name}' has dtype {np.dtype(dtypes[f.name])}, not {f.kind}")
        if len(shape) != len(f.shape):
            problems.append(f"dataset '{f.name}' has shape {shape}, not ({', '.join(f.shape)})")
            continue
        for axis, size in zip(f.shape, shape):
            if axis == "*" or axis.isdigit():
                if axis.isdigit() and int(axis) != size:
                    problems.append(f"dataset '{f.name}' has shape {shape}, not ({', '.join(f.shape)})")
                continue
            symbol, offset = _AXIS.match(axis).groups()
            value = size - int(offset or 0)
            if sizes.setdefault(symbol, (value, f.name))[0] != value:
                problems.append(
                    f"dataset '{f.name}' has {axis} = {size} where '{sizes[symbol][1]}' has "
                    f"{symbol} = {sizes[symbol][0]}"
                )
    if problems:
        raise ArtifactError(f"the {stage} artifact does not fit its schema: {'; '.join(problems)}")


_N = ("n",)
#: stage -> the layout of its artifact (the table of artifacts in docs/guide/stages.md is checked against these)
SCHEMAS = {
    "graph": Schema(
        "graph.h5",
        (
            Field("unique_rows", "int", ("m",), "the input row kept for each distinct point"),
            Field(
                "inverse",
                "int",
                _N,
                "the distinct point of each input row (-1: dropped, graph.components: largest, or an outlier)",
            ),
            Field("labels", "int", ("m",), "component of each distinct point (0 = the largest)"),
            Field("knn_indices", "int", ("m", "k"), "k nearest neighbours"),
            Field("knn_distances", "float", ("m", "k"), "their distances"),
            Field("graph_indptr", "int", ("m+1",), "symmetric proximity graph, CSR"),
            Field("graph_indices", "int", ("e",), "symmetric proximity graph, CSR"),
            Field("graph_data", "float", ("e",), "symmetric proximity graph, CSR: edge lengths"),
            Field(
                "gram", "float", ("m", "m"), "centred Gram matrix of the distinct points (huge D only)", optional=True
            ),
            Field("landmark_rows", "int", ("l",), "landmark mode: the input rows the graph is built on", optional=True),
            Field(
                "outlier",
                "int",
                _N,
                "1 where the input row lies off the manifold (graph.outliers): left out of the graph (inverse -1)",
                optional=True,
            ),
            Field(
                "denoised",
                "float",
                ("m", "p"),
                "noisy data: the distinct points projected onto their manifold "
                "(graph.denoise), on which every later stage measures lengths; in principal coordinates "
                "(p of them) where those were taken",
                optional=True,
            ),
            Field(
                "principal_mean", "float", ("D",), "noisy huge-D data: the mean of the distinct points", optional=True
            ),
            Field(
                "principal_basis",
                "float",
                ("D", "p"),
                "noisy huge-D data: the principal directions above the "
                "noise; a point's principal coordinates are (x - principal_mean) @ principal_basis",
                optional=True,
            ),
        ),
        (
            Attr("n_input", "input rows"),
            Attr("n_points", "distinct points"),
            Attr("n_duplicates", "merged rows"),
            Attr("n_edges", "graph edges"),
            Attr("component_sizes", "sizes of the graph's components, largest first"),
            Attr("k", "the valence used"),
            Attr("default_K", "the K a null neighborhoods.K means"),
            Attr("noise_level", "noise share of the 90th percentile of the quadratic patch fits' residual fractions"),
            Attr("denoise_patch", "points per patch of the projection (0: not projected)", optional=True),
            Attr("noise_sigma", "the noise sigma measured for the projection (NaN: not projected)", optional=True),
            Attr(
                "placement_patch",
                "points per patch new points are projected onto before placement (0: none)",
                optional=True,
            ),
            Attr("ambient_dim", "D"),
            Attr("landmarks", "landmark mode: number of landmarks", optional=True),
            Attr("n_data", "landmark mode: input rows, landmarks or not", optional=True),
            Attr("n_outliers", "input rows left out as outliers (graph.outliers)", optional=True),
            Attr(
                "outliers",
                "graph.outliers: what the solve makes of their rows (place, nan; keep: none found)",
                optional=True,
            ),
        ),
    ),
    "neighborhoods": Schema(
        "neighborhoods.h5",
        (
            Field("index", "int", ("n", "m"), "geodesic neighborhoods, column 0 the point (m = K + 1)"),
            Field("distance", "float", ("n", "m"), "their graph distances"),
        ),
        (Attr("K", "the neighborhood size used"),),
    ),
    "local": Schema(
        "local.h5",
        (
            Field("Y", "float", ("n", "m", "d"), "local MDS coordinates"),
            Field("basis", "float", ("n", "m-1", "d"), "affine-kernel basis"),
            Field("rank", "int", _N, "rank of each edge matrix"),
            Field("mds_residual", "float", _N, "residual of each local MDS"),
        ),
        (
            Attr("n_degenerate", "neighborhoods of rank < dim"),
            Attr("n_pairs_without_local_path", "pairs with no path inside their neighborhood"),
            Attr("mean_mds_residual", "mean of mds_residual"),
        ),
    ),
    "assemble": Schema(
        "assemble.h5",
        (
            Field("data", "float", ("nnz",), "Q, CSR"),
            Field("indices", "int", ("nnz",), "Q, CSR"),
            Field("indptr", "int", ("n+1",), "Q, CSR"),
            Field("shape", "int", ("2",), "Q's shape"),
        ),
        (Attr("nnz", "stored entries of Q"),),
    ),
    "solve": Schema(
        "embedding.h5",
        (
            Field("Z", "float", ("r", "d"), "the embedding, one row per input row that gets a coordinate"),
            Field("input_rows", "int", ("r",), "those input rows (all unless graph.components: largest)"),
            Field("eigenvalues", "float", ("modes",), "the lowest eigenvalues of Q v = lambda N v"),
            Field("eigenvectors", "float", ("m", "modes"), "their eigenvectors, one row per distinct point"),
            Field("metric", "float", ("*", "*"), "the selection metric of the chosen modes"),
            Field("metric_spectrum", "float", ("*",), "its eigenvalues"),
            Field("mds_residual", "float", ("r",), "local MDS residual of each row's point"),
            Field("relative_position_error", "float", ("r",), "affine error of each neighborhood in Z"),
            Field("distortion", "float", ("r",), "self-check: distortion of each point's local map"),
            Field("truth", "float", ("r", "*"), "the ground truth, when the data have one", optional=True),
            Field("names", "bytes", ("r",), "point names (images: file names)", optional=True),
            Field(
                "landmark_rows",
                "int",
                ("l",),
                "landmark mode: the input rows solved for (the others placed)",
                optional=True,
            ),
            Field(
                "nearest_landmark",
                "int",
                ("r",),
                "landmark mode: each row's nearest distinct landmark (the graph's points)",
                optional=True,
            ),
        ),
        (
            Attr("n_solves", "factor solves of the eigensolver"),
            Attr("factorization", "the factorization used"),
            Attr("metric_residual", "residual of the metric fit"),
            Attr("selection_ambiguity", "mu_{d+1} / mu_d"),
            Attr("modes", "eigenvectors searched"),
            Attr("spectral_gap", "lambda_{d+1} / lambda_d"),
            Attr("selected_modes", "'first' or 'metric'"),
            Attr("mean_mds_residual", "mean local MDS residual"),
            Attr("mean_relative_position_error", "mean of relative_position_error"),
            Attr("check_distortion", "self-check: median distortion"),
            Attr("check_folded", "self-check: folded fraction"),
            Attr("check_foreign", "self-check: fraction with foreign neighbours"),
            Attr("check_local_residual", "self-check: local residual"),
            Attr("check_failures", "self-check failures (empty: passed)"),
            Attr("suggested_neighbors", "(k, K) pairs to try after a failed self-check"),
            Attr("affine_error", "against the ground truth", optional=True),
            Attr("rigid_error", "against the ground truth", optional=True),
            Attr("image_folder", "the images' folder, for the thumbnails of sake plot", optional=True),
            Attr("landmarks", "landmark mode: number of landmarks", optional=True),
            Attr("n_snapped", "landmark mode: rows placed at a landmark they equal", optional=True),
            Attr("n_outliers", "rows left out of the solve as outliers, placed or NaN (graph.outliers)", optional=True),
        ),
    ),
    # written where the user asks (sake transform -o FILE); the name is only a default
    "transform": Schema(
        "transform.h5",
        (
            Field("Z", "float", ("n", "d"), "coordinates of the new points"),
            Field("neighbors", "int", ("n", "*"), "their neighborhoods among the training points"),
            Field("weights", "float", ("n", "*"), "the weights of the affine placement"),
            Field("mds_residual", "float", _N, "local MDS residual of each new neighborhood"),
            Field("snapped", "int", _N, "1 where a new point equals a training point"),
            Field("truth", "float", ("n", "*"), "the new points' ground truth, when given", optional=True),
        ),
        (
            Attr("n_points", "new points"),
            Attr("n_snapped", "new points equal to a training point"),
            Attr("k", "the fit's k"),
            Attr("K", "the fit's K"),
            Attr("run", "the fitted run's folder"),
            Attr("data", "the new points' file"),
            Attr(
                "affine_error_training_frame", "error in the affine frame fitted on the training points", optional=True
            ),
            Attr("affine_error", "against the new points' ground truth", optional=True),
        ),
    ),
    # the steps of `sake deform` (sakecli.deform_stage)
    "deform_neighborhoods": Schema(
        "deform_neighborhoods.h5",
        (
            Field("P", "float", ("p", "3"), "normalized rest positions: the samples, then the inside poles"),
            Field("centre", "float", ("3",), "the normalization's centre"),
            Field("nb_ptr", "int", ("n+1",), "the samples' neighborhoods, ragged"),
            Field("nb_idx", "int", ("*",), "the samples' neighborhoods, ragged"),
            Field("pole_ptr", "int", ("poles+1",), "the poles' neighborhoods, ragged (global indices)"),
            Field("pole_idx", "int", ("*",), "the poles' neighborhoods, ragged (global indices)"),
            Field("pole_radii", "float", ("poles",), "the poles' medial radii (normalized)"),
        ),
        (Attr("diag", "the normalization's bounding-box diagonal"), Attr("seconds", "time of the step")),
    ),
    "deform_spectral": Schema(
        "deform_spectral.h5",
        (
            Field("positions", "float", ("p", "3"), "spectral positions, normalized (samples, then poles)"),
            Field("affine", "float", ("3", "4"), "the fitted affine map, normalized frame"),
            Field("eigenvalues", "float", ("3",), "the eigenvalues of q2, q3, q4"),
            Field("handle_residual", "float", ("h",), "distance of each handle to its target, normalized"),
        ),
        (
            Attr("timings", "seconds per phase"),
            Attr("factorization", "the factorization used"),
            Attr("diagnostics", "sizes of Q and the eigensolver's counts"),
        ),
    ),
    "deform": Schema(
        "deform.h5",
        (
            Field("positions", "float", ("n", "3"), "the deformed positions"),
            Field("handle_indices", "int", ("h",), "the handle vertices"),
            Field("handle_targets", "float", ("h", "3"), "their targets"),
            Field("handle_group", "int", ("h",), "the handle group of each"),
            Field("handle_residual", "float", ("h",), "distance to the target (of the bounding-box diagonal)"),
            Field("group_residual", "float", ("g",), "the largest of each group"),
            Field("eigenvalues", "float", ("4",), "the lowest eigenvalues of Q, the constant's first"),
            Field("poles", "float", ("poles", "3"), "deformed inside poles"),
            Field("rest_poles", "float", ("poles", "3"), "their rest positions"),
            Field("spectral_positions", "float", ("n", "3"), "before the refinement", optional=True),
            Field("spectral_handle_residual", "float", ("h",), "before the refinement", optional=True),
            Field(
                "frame_positions", "float", ("frames", "n", "3"), "the deformed positions of every frame", optional=True
            ),
            Field(
                "frame_state",
                "float",
                ("frames", "p", "3"),
                "every frame's pose, normalized (samples, then poles): where the next frame starts",
                optional=True,
            ),
            Field("frame_targets", "float", ("frames", "h", "3"), "the handle targets of every frame", optional=True),
            Field(
                "frame_residual",
                "float",
                ("frames",),
                "the largest handle error of each frame (of the diagonal)",
                optional=True,
            ),
            Field("frame_seconds", "float", ("frames",), "time of each frame's update", optional=True),
            Field(
                "frame_start",
                "int",
                ("frames",),
                "1 where a frame started from the spectral solution, 0 from the previous frame",
                optional=True,
            ),
        ),
        (
            Attr("n_vertices", "vertices"),
            Attr("n_faces", "faces (0: a point set)"),
            Attr("n_handles", "handles"),
            Attr("groups", "handle group names"),
            Attr("max_handle_residual", "of handle_residual"),
            Attr("bbox_diagonal", "the input's bounding-box diagonal"),
            Attr("n_poles", "inside poles"),
            Attr("eigensolver_iterations", "block iterations"),
            Attr("timings", "seconds per phase"),
            Attr("mesh_file", "the deformed geometry's file name inside output"),
            Attr("edge_length_rms", "RMS relative edge-length change (meshes)", optional=True),
            Attr("volume_change", "relative volume change (closed meshes)", optional=True),
            Attr("n_frames", "frames of the sequence", optional=True),
            Attr(
                "frame_hashes",
                "what each frame depends on (reruns reuse the frames whose hash is unchanged)",
                optional=True,
            ),
            Attr("frame_files", "the frames' mesh files, relative to output", optional=True),
            Attr(
                "frames_written",
                "every frame mesh `sake deform` wrote into output, also of earlier, longer "
                "sequences (it may replace them)",
                optional=True,
            ),
            Attr(
                "frames_ran", "frames computed by the run that wrote this file (the others were reused)", optional=True
            ),
            Attr("frame_edge_length_rms", "RMS relative edge-length change of each frame (meshes)", optional=True),
        ),
    ),
}


def artifact_path(output, stage):
    """Path of a stage's artifact inside the run folder."""
    return os.path.join(output, SCHEMAS[stage].file)


def _file_mode():
    """The mode a new file gets under the process's umask (tempfile's own files are 0600)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return 0o666 & ~mask


def open_temp(path, suffix=""):
    """A new temporary file that becomes ``path``: (descriptor open for writing, its name).

    Same folder, hidden, named ``.NAME.sakecli-tmp-RANDOM[SUFFIX]`` with an
    unpredictable part, and created exclusively (``O_CREAT | O_EXCL |
    O_NOFOLLOW``, Python's :func:`tempfile.mkstemp`): a file or a link already
    at that name is never opened, followed or replaced.
    """
    folder, base = os.path.split(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(suffix=suffix, prefix=f".{base}{TEMP_TAG}", dir=folder)
    try:
        os.fchmod(fd, _file_mode())
    except OSError:
        os.close(fd)
        os.remove(tmp)
        raise
    return fd, tmp


def link_temp(source, path, suffix=""):
    """Hard-link the regular file ``source`` under a new temporary name for ``path``; returns that name.

    The name is unpredictable (tempfile's own random names, as :func:`open_temp`'s) and ``link`` never
    follows or replaces what is at it (EEXIST: another name is tried); ``source`` itself is linked, not a
    file a link there points to.
    """
    folder, base = os.path.split(os.path.abspath(path))
    names = tempfile._get_candidate_names()  # the generator mkstemp draws from
    for _ in range(tempfile.TMP_MAX):
        tmp = os.path.join(folder, f".{base}{TEMP_TAG}{next(names)}{suffix}")
        try:
            os.link(source, tmp, follow_symlinks=False)
            return tmp
        except FileExistsError:
            continue
    raise FileExistsError(errno.EEXIST, "no free temporary name", path)


def is_regular_file(path):
    """True for a regular file (not a folder, link, pipe, socket or device)."""
    try:
        return stat.S_ISREG(os.lstat(path).st_mode)
    except OSError:
        return False


def read_head(path, size=MARKER_SCAN_BYTES):
    """The first ``size`` bytes of a regular file (never through a link, a pipe or a device), or None."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except OSError:
        return None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            return None
        chunks, left = [], size
        while left > 0:
            chunk = os.read(fd, left)
            if not chunk:
                break
            chunks.append(chunk)
            left -= len(chunk)
        return b"".join(chunks)
    except OSError:
        return None
    finally:
        os.close(fd)


def _png_marked(head):
    """True when the PNG bytes ``head`` carry :data:`PNG_MARKER` in a text chunk before the image data."""
    wanted = PNG_MARKER[0].encode() + b"\x00" + PNG_MARKER[1].encode()
    at = len(_PNG_SIGNATURE)
    while at + 8 <= len(head):
        size, kind = int.from_bytes(head[at : at + 4], "big"), head[at + 4 : at + 8]
        if kind == b"tEXt" and head[at + 8 : at + 8 + size] == wanted:
            return True
        if kind in (b"IDAT", b"IEND"):
            return False
        at += 12 + size
    return False


def is_sakecli_png(path):
    """True when a regular file is a PNG whose text chunks hold :data:`PNG_MARKER` (``sake plot`` wrote it).

    The chunks before the image data are read (matplotlib writes its text
    chunks there), at most :data:`MARKER_SCAN_BYTES` bytes.
    """
    head = read_head(path)
    return head is not None and head.startswith(_PNG_SIGNATURE) and _png_marked(head)


def is_sakecli_file(path):
    """True when a regular file was written by sakecli, by its marker at the marker's fixed place.

    The first bytes of an artifact (:data:`HEAD_MARKER`, its HDF5 user block,
    there from the moment the file is created, so even a damaged one is
    known), the marker attribute of an artifact HDF5 can open (also one
    written before the user block), the first line of a page
    (:data:`PAGE_HEAD`), the text chunk of a figure (:data:`PNG_MARKER`).
    The marker text anywhere else in a file counts for nothing.
    """
    head = read_head(path)
    if head is None:
        return False
    if head.startswith((HEAD_MARKER, PAGE_HEAD.encode())):
        return True
    if head.startswith(_PNG_SIGNATURE):
        return _png_marked(head)
    try:
        with h5py.File(path, "r") as f:
            return MAGIC in (_from_attr(f.attrs.get("_magic")), _from_attr(f.attrs.get("_writer")))
    except Exception:  # h5py raises several types for files it cannot parse
        return False


def is_own_temp(folder, name):
    """True for a temporary file that sakecli made in ``folder`` (its name pattern and its marker)."""
    return bool(_TEMP_NAME.match(name)) and is_sakecli_file(os.path.join(folder, name))


def remove_own_temps(folder):
    """Remove the temporary files a killed sakecli run left in ``folder``; nothing else is touched."""
    for name in os.listdir(folder):
        if is_own_temp(folder, name):
            with contextlib.suppress(OSError):
                os.remove(os.path.join(folder, name))


def read_small_file(path, limit):
    """The bytes of a regular file of at most ``limit`` bytes, or None.

    Never opens a pipe, device, socket or folder (``O_NONBLOCK``, checked
    with ``fstat`` on the open descriptor), never follows a link, and reads
    at most ``limit + 1`` bytes whatever the file's size.
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except OSError:
        return None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode) or info.st_size > limit:
            return None
        data = os.read(fd, limit + 1)
        return data if len(data) <= limit else None
    except OSError:
        return None
    finally:
        os.close(fd)


def same_file(a, b):
    """True when two paths name the same existing file."""
    try:
        return os.path.samefile(a, b)
    except (OSError, ValueError):
        return False


def check_target(path, protected=None, owned=is_sakecli_file, foreign="is not a sakecli artifact"):
    """Refuse to write ``path`` unless it is absent or a regular file that ``owned`` says sakecli wrote.

    Parameters
    ----------
    path : str
    protected : dict path -> description, optional
        Files that must never be replaced (the inputs of the command); a folder
        (of images) is never written into.
    owned : callable path -> bool
        Which existing files may be replaced (default: :func:`is_sakecli_file`; ``sake plot`` passes
        :func:`is_sakecli_png`, so it replaces only its own figures).
    foreign : str
        What a file that ``owned`` refuses is, in the message.

    Raises
    ------
    ArtifactError
    """
    for other, what in (protected or {}).items():
        inside = bool(other) and os.path.isdir(other) and same_file(os.path.dirname(os.path.abspath(path)), other)
        if other and (same_file(path, other) or inside):
            where = what if not inside else f"in {what}"
            raise ArtifactError(f"'{path}' is {where}; sakecli never writes over its inputs: choose another output")
    if not os.path.lexists(path):
        return
    if not is_regular_file(path):
        raise ArtifactError(
            f"'{path}' exists and is not a regular file (a folder, link, pipe or device); "
            f"sakecli writes only regular files it owns: choose another output"
        )
    if not owned(path):
        raise ArtifactError(
            f"'{path}' exists and {foreign}; sakecli never overwrites a file it did not write: "
            f"move it away or choose another output"
        )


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

    def __init__(self, fd, name):
        super().__init__(fd, "w+")
        self.name = name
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


#: (file, function) of the code HDF5 calls back into while it writes (also from a finalizer, at any
#: moment): a signal handler must not raise there (sakecli.cli retries the interrupt a moment later)
HDF5_CALLBACKS = frozenset(
    (f.__code__.co_filename, f.__code__.co_name)
    for f in (_GuardedFile._write_bytes, _GuardedFile.write, _GuardedFile.truncate)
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
                self._handle = _GuardedFile(fd, self.tmp)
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


class DeclaredAttrs(dict):
    """The attributes of an artifact; asking for one its schema does not declare is an error, not a None."""

    def __init__(self, values, schema):
        super().__init__(values)
        self._declared = None if schema is None else {a.name for a in schema.attrs}

    def _check(self, name):
        if self._declared is not None and name not in self._declared:
            raise KeyError(f"this artifact's schema declares no attribute '{name}' (sakecli.artifacts.SCHEMAS)")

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
            raise KeyError(f"{self.stage} artifacts declare no dataset '{name}' (sakecli.artifacts.SCHEMAS)")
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

    def __iter__(self):
        return iter(self._names)

    def __len__(self):
        return len(self._names)


def read_artifact_lazily(path, stage):
    """An artifact already verified as it is now (:mod:`sakecli.run_cache`): provenance and attributes read,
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
            attrs = {name: _from_attr(f.attrs[name]) for name in prov["user_attrs"]}
    except (OSError, KeyError, ValueError, TypeError, AttributeError, RuntimeError) as exc:
        raise ArtifactError(f"'{path}' is damaged and cannot be read ({exc}); rerun its stage") from None
    missing = [d for d in SCHEMAS[stage].required if d not in names]
    if missing:
        raise ArtifactError(f"'{path}' lacks datasets {missing}; rerun its stage")
    return Artifact(path, stage, LazyDatasets(path, names), attrs, prov)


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
                    lines.append(f"    {name:28s} {shorten(_from_attr(f.attrs[name]))}")
    except (OSError, KeyError, ValueError, TypeError, RuntimeError) as exc:
        raise ArtifactError(f"'{path}' is damaged and cannot be listed ({exc}); rerun its stage") from None
    return "\n".join(lines)


def shorten(value, limit=200):
    """``str(value)``, cut to ``limit`` characters (for messages and listings)."""
    text = str(value)
    return text if len(text) <= limit else text[:limit] + f"... ({len(text)} characters)"
