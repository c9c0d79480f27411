"""The artifacts' schemas: each stage's datasets and attributes, their shapes and kinds, and the file it writes."""

import json
import re
from dataclasses import dataclass

import numpy as np

from ..core.steps.results import ATTR, DATASET, RESULTS
from ..errors import ArtifactError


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


def _from_result(step, file):
    """The schema of a step of the embedding, from the fields of its result (:mod:`sakecli.core.steps.results`)."""
    cls = RESULTS[step]
    return Schema(
        file,
        tuple(
            Field(f.name, f.metadata["kind"], f.metadata["shape"], f.metadata["doc"], f.metadata["optional"])
            for f in cls.entries(DATASET)
        ),
        tuple(Attr(f.name, f.metadata["doc"], f.metadata["optional"]) for f in cls.entries(ATTR)),
    )


#: stage -> the layout of its artifact (the table of artifacts in docs/guide/stages.md is checked against these)
SCHEMAS = {
    **{step: _from_result(step, f"{step}.h5") for step in ("graph", "neighborhoods", "local", "assemble")},
    "solve": _from_result("solve", "embedding.h5"),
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
    # the steps of `sake deform` (sakecli.run.deform)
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
            Field(
                "eigenvalues",
                "float",
                ("4",),
                "the lowest eigenvalues of Q, the constant's first (a single pose; none with frames)",
                optional=True,
            ),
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
            Attr("eigensolver_iterations", "block iterations (0 with frames: no single pose is solved)"),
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
            Attr(
                "mesh_digests",
                "file name (relative to output) -> digest of the bytes `sake deform` wrote there: the deformed "
                "mesh and every frame mesh of frames_written; a file at such a name is its own only with that digest",
                optional=True,
            ),
        ),
    ),
}


def encode_attr(value):
    """An attribute value as HDF5 stores it: dicts, lists, tuples and None as ``json:`` text."""
    if isinstance(value, (dict, list, tuple)) or value is None:
        return "json:" + json.dumps(value, default=str)
    return value


def decode_attr(value):
    """The value :func:`encode_attr` stored: text decoded, ``json:`` parsed, numpy scalars as Python's."""
    if isinstance(value, bytes):
        value = value.decode()
    if isinstance(value, str) and value.startswith("json:"):
        return json.loads(value[5:])
    if isinstance(value, np.generic):
        return value.item()
    return value
