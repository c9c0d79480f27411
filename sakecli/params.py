"""The parameters that change an embedding, in both front ends' names.

One row per parameter: its config key (``graph.k``), its name in the
scikit-learn estimator (``n_neighbors``), its constraint and its default.
The estimator's ``_parameter_constraints`` are generated from these rows, the
config validation checks the same ranges and options, and an error raised by
the numerical core names a parameter by its config key inside braces
(:class:`sakecli.errors.ParameterError`) so that each front end can word it
in its own names.
"""

import re
from dataclasses import dataclass
from numbers import Integral, Real

from sklearn.utils._param_validation import Interval, StrOptions


class StrictInterval(Interval):
    """:class:`sklearn.utils._param_validation.Interval` that refuses booleans (``True`` is not 1)."""

    def is_satisfied_by(self, val):
        return not isinstance(val, bool) and super().is_satisfied_by(val)


@dataclass(frozen=True)
class Param:
    """One parameter.

    Attributes
    ----------
    key : str or None
        Config key (None: the estimator only).
    name : str or None
        Estimator parameter name (None: the config only).
    kind : {'int', 'real', 'bool', 'str'}
    default : object
        Default value in both front ends.
    low : number, optional
        Smallest allowed value (inclusive) for 'int' and 'real'.
    options : tuple of str, optional
        Allowed values for 'str'; for 'int', words accepted beside the integers.
    optional : bool
        None is allowed (chosen from the data).
    estimator_options : tuple of str, optional
        Options the estimator accepts when they differ from ``options``.
    """

    key: object
    name: object
    kind: str
    default: object
    low: object = None
    options: tuple = ()
    optional: bool = False
    estimator_options: tuple = ()


KNN_ALGORITHMS = ("auto", "kd_tree", "ball_tree", "brute")
#: 'largest' leaves the smaller components without a coordinate: not a transformer's output
COMPONENT_POLICIES = ("each", "refuse", "largest")
METRICS = ("euclidean", "precomputed")

PARAMS = (
    Param("dim", "n_components", "int", 2, low=1),
    Param("graph.k", "n_neighbors", "int", None, low=1, optional=True),
    Param("graph.algorithm", "neighbors_algorithm", "str", "auto", options=KNN_ALGORITHMS),
    Param("graph.components", "components", "str", "each", options=COMPONENT_POLICIES,
          estimator_options=("each", "refuse")),
    Param("neighborhoods.K", "n_geodesic_neighbors", "int", None, low=2, optional=True),
    Param("local.correction", "geodesic_correction", "bool", True),
    Param("local.smooth", "smooth", "bool", False),
    Param("local.chunk_size", "chunk_size", "int", 4096, low=1),
    Param("solve.rescale", "rescale", "bool", True),
    Param("solve.modes", "modes", "int", None, low=1, optional=True),
    Param("solve.tol", "tol", "real", 0.0, low=0.0),
    Param("solve.seed", "random_state", "int", 0, low=0, optional=True),
    Param("solve.landmarks", "landmarks", "int", "auto", low=1, options=("auto", "none")),
    Param(None, "metric", "str", "euclidean", options=METRICS),
)

BY_KEY = {p.key: p for p in PARAMS if p.key is not None}
BY_NAME = {p.name: p for p in PARAMS if p.name is not None}


def sklearn_constraint(param):
    """The scikit-learn constraint list of one row."""
    if param.kind == "int":
        out = [StrictInterval(Integral, param.low, None, closed="left")]
        out += [StrOptions(set(param.options))] if param.options else []
    elif param.kind == "real":
        out = [StrictInterval(Real, param.low, None, closed="left")]
    elif param.kind == "bool":
        out = ["boolean"]
    else:
        out = [StrOptions(set(param.estimator_options or param.options))]
    return out + ([None] if param.optional else [])


def parameter_constraints():
    """``_parameter_constraints`` of :class:`sakecli.SAKE`: {estimator name: constraint list}."""
    return {p.name: sklearn_constraint(p) for p in PARAMS if p.name is not None}


def estimator_defaults():
    """{estimator name: default}."""
    return {p.name: p.default for p in PARAMS if p.name is not None}


def config_range_error(key, value):
    """Why a config value is out of its row's range or options (None when it is fine).

    Only the range and options are checked here; the type is checked by the
    config schema.
    """
    param = BY_KEY.get(key)
    if param is None or value is None:
        return None
    if param.kind == "int" and isinstance(value, str):
        if value in param.options:
            return None
        return f"config key '{key}' must be an integer or one of {', '.join(param.options)}, got '{value}'"
    if param.kind != "int" and param.options and value not in param.options:
        return f"config key '{key}' must be one of {', '.join(param.options)}, got '{value}'"
    if param.low is not None and value < param.low:
        return f"config key '{key}' must be at least {param.low}, got {value}"
    return None


_PLACEHOLDER = re.compile(r"\{([A-Za-z_][\w.]*)\}")


def word(template, frontend):
    """Replace each ``{config.key}`` of a message template by the parameter's name in a front end.

    Parameters
    ----------
    template : str
    frontend : {'config', 'estimator'}
    """
    def name(match):
        param = BY_KEY.get(match.group(1))
        if param is None:
            return match.group(0)
        return param.key if frontend == "config" else param.name

    return _PLACEHOLDER.sub(name, template)


_CONFIG_KEY = re.compile(r"(?<![\w.])(" + "|".join(re.escape(k) for k in sorted(BY_KEY, key=len, reverse=True))
                         + r")(?![\w])")


def estimator_wording(message):
    """A core message in the estimator's names: ``{key}`` placeholders and bare config keys renamed."""
    message = word(message, "estimator")
    return _CONFIG_KEY.sub(lambda m: BY_KEY[m.group(1)].name, message)
