"""The parameters that change an embedding, in both front ends' names.

One row per parameter: its config key (``graph.k``), its name in the
scikit-learn estimator (``n_neighbors``), its constraint, its default and
what it does.  The estimator's ``_parameter_constraints`` and the config
schema's entries for these keys (type, default, help; see
:data:`sakecli.config.SCHEMA`) are generated from these rows, the config
validation checks the same ranges and options, and an error raised by the
numerical core names a parameter by its config key inside braces
(:class:`sakecli.errors.ParameterError`) so that each front end can word it
in its own names.  A new option is one row here plus the code that uses it.
"""

import re
from dataclasses import dataclass
from numbers import Integral, Real

from sklearn.utils._param_validation import Interval, StrOptions

from .core.solve import FACTORIZATIONS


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
    estimator_optional : bool
        None is allowed by the estimator only (``random_state=None``).
    doc : str
        What it does, as the config schema's help says it.
    """

    key: object
    name: object
    kind: str
    default: object
    low: object = None
    options: tuple = ()
    optional: bool = False
    estimator_options: tuple = ()
    estimator_optional: bool = False
    doc: str = ""


KNN_ALGORITHMS = ("auto", "kd_tree", "ball_tree", "brute")
#: 'largest' leaves the smaller components without a coordinate: not a transformer's output
COMPONENT_POLICIES = ("each", "refuse", "largest")
METRICS = ("euclidean", "precomputed")
#: where the chunked work (the local stage, the landmark placement) runs (sakecli/engine.py)
ENGINES = ("local", "dask")

PARAMS = (
    Param("dim", "n_components", "int", 2, low=1, doc="target dimension d"),
    Param("graph.k", "n_neighbors", "int", None, low=1, optional=True,
          doc="proximity-graph valence (default from the data's noise level: max(8, 4*dim) clean, "
              "max(15, 4*dim) noisy)"),
    Param("graph.algorithm", "neighbors_algorithm", "str", "auto", options=KNN_ALGORITHMS,
          doc="kNN search: auto, kd_tree, ball_tree or brute"),
    Param("graph.components", "components", "str", "each", options=COMPONENT_POLICIES,
          estimator_options=("each", "refuse"),
          doc="a disconnected graph: each (embed every component at its own scale, side by side, with a "
              "warning), refuse, or largest (embed only the largest component)"),
    Param("neighborhoods.K", "n_geodesic_neighbors", "int", None, low=2, optional=True,
          doc="geodesic neighborhood size (default 2*k clean, 5*k noisy)"),
    Param("local.correction", "geodesic_correction", "bool", True, doc="geodesic curvature correction (paper §2.3)"),
    Param("local.smooth", "smooth", "bool", False,
          doc="fit the normal offsets used by the correction with a quadratic (noise)"),
    Param("local.chunk_size", "chunk_size", "int", 4096, low=1,
          doc="neighborhoods processed per batch (memory bound)"),
    Param("solve.rescale", "rescale", "bool", True, doc="metric rescale to true lengths"),
    Param("solve.modes", "modes", "int", None, low=1, optional=True,
          doc="eigenvectors searched for the embedding (default dim + 2)"),
    Param("solve.tol", "tol", "real", 0.0, low=0.0, doc="eigensolver relative tolerance (0 = machine precision)"),
    Param("solve.seed", "random_state", "int", 0, low=0, estimator_optional=True,
          doc="seed of the eigensolver start vector"),
    Param("solve.method", None, "str", "auto", options=FACTORIZATIONS,
          doc="factorization of Q: auto (CHOLMOD when scikit-sparse imports, else SuperLU), cholmod or superlu"),
    Param("solve.warm_start", None, "bool", False,
          doc="start the eigensolver from the previous embedding.h5 (faster after a solve-only change, but not "
              "bit-identical to a fresh run)"),
    Param("solve.landmarks", "landmarks", "int", "auto", low=1, options=("auto", "none"),
          doc="landmark mode: auto (landmarks on large inputs, core/landmarks.py), none (the full solve), or a "
              "count N of landmarks embedded by the full solve, every other point placed from them"),
    Param("engine.kind", None, "str", "local", options=ENGINES,
          doc="where the local stage and the landmark placement run: local (this process) or dask"),
    Param("engine.workers", None, "int", 2, low=1,
          doc="dask: worker processes of the loopback LocalCluster it starts (at most one per CPU core)"),
    Param("engine.scheduler", None, "str", None, optional=True,
          doc="dask: address of a running scheduler (tcp://host:8786, tls://host:port or host:port) instead of a "
              "LocalCluster"),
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
    return out + ([None] if param.optional or param.estimator_optional else [])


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
        return param.key if frontend == "config" or param.name is None else param.name

    return _PLACEHOLDER.sub(name, template)


_CONFIG_KEY = re.compile(r"(?<![\w.])(" + "|".join(re.escape(k) for k in sorted(BY_KEY, key=len, reverse=True)
                                                     if BY_KEY[k].name is not None)
                         + r")(?![\w])")


def estimator_wording(message):
    """A core message in the estimator's names: ``{key}`` placeholders and bare config keys renamed."""
    message = word(message, "estimator")
    return _CONFIG_KEY.sub(lambda m: BY_KEY[m.group(1)].name, message)
