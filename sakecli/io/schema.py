"""The artifacts' schemas: each stage's datasets and attributes, their shapes and kinds, and the file it writes."""

import json
import re
from dataclasses import dataclass

import numpy as np

from ..core.deform import results as deform_results  # noqa: F401  (declares the deformation's results)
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


def _from_result(step, file):
    """The schema of a step's artifact, from the fields of its result (:mod:`sakecli.core.steps.results`,
    :mod:`sakecli.core.deform.results`)."""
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
    "transform": _from_result("transform", "transform.h5"),
    # the steps of `sake deform` (sakecli.run.deform)
    **{step: _from_result(step, f"{step}.h5") for step in ("deform_neighborhoods", "deform_spectral", "deform")},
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
