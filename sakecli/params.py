"""The parameters that change an embedding or a deformation, in every front end's names.

One row per parameter: its config key (``graph.k``), its name in the
scikit-learn estimator (``n_neighbors``), its constraint, its default and
what it does.  The estimator's ``_parameter_constraints`` and the config
schema's entries for these keys (type, default, help; see
:data:`sakecli.run.config.SCHEMA`) are generated from these rows, the config
validation checks the same ranges and options, and an error raised by the
numerical core names a parameter by its config key inside braces
(:class:`sakecli.errors.ParameterError`) so that each front end can word it
in its own names.  A new option is one row here plus the code that uses it.

The deformation's rows (:data:`DEFORM_PARAMS`) are a second table of the same
rows: their API keyword (``w_H``) and their deform config key
(``weights.handle``).  ``sakecli.deform``, ``sakecli.Deformer`` and the deform
config (``sake deform``) check values by them (:func:`deform_option_error`),
and each hands the core a :class:`DeformOptions` generated from them.
"""

import math
import re
from dataclasses import dataclass
from functools import cache
from numbers import Integral, Real

from .core.errors import CONFIG_WORDS
from .core.limits import FACTORIZATIONS, MAX_SEED, check_neighborhood_size, minimum_neighborhood_size  # noqa: F401 (the table's limits)
from .errors import DataError, ParameterError, ParameterTypeError


@cache
def strict_interval():
    """:class:`sklearn.utils._param_validation.Interval` that refuses booleans (``True`` is not 1).

    Made on first use: scikit-learn is imported only by the estimator, not by the command line.
    """
    from sklearn.utils._param_validation import Interval

    class StrictInterval(Interval):
        def is_satisfied_by(self, val):
            return not isinstance(val, bool) and super().is_satisfied_by(val)

    return StrictInterval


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
    high : number, optional
        Largest allowed value (inclusive) for 'int' and 'real'.
    options : tuple of str, optional
        Allowed values for 'str'; for 'int', words accepted beside the integers.
    optional : bool
        None is allowed (chosen from the data).
    open_low : bool
        ``low`` itself is refused (a positive weight; the deformation's rows).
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
    high: object = None
    options: tuple = ()
    optional: bool = False
    open_low: bool = False
    estimator_options: tuple = ()
    estimator_optional: bool = False
    doc: str = ""


KNN_ALGORITHMS = ("auto", "kd_tree", "ball_tree", "brute")
#: 'largest' leaves the smaller components without a coordinate: not a transformer's output
COMPONENT_POLICIES = ("each", "refuse", "largest")
METRICS = ("euclidean", "precomputed")
#: where the chunked work (the local stage, the landmark placement) runs (sakecli/run/engine.py)
ENGINES = ("local", "dask")
#: largest solve.modes / modes (each mode is one n-vector in the eigensolver; modes = 10**9 asked for 115 GiB)
MAX_MODES = 200

PARAMS = (
    Param("dim", "n_components", "int", 2, low=1, doc="target dimension d"),
    Param(
        "graph.k",
        "n_neighbors",
        "int",
        None,
        low=1,
        optional=True,
        doc="proximity-graph valence (default from the data's noise level: max(8, 4*dim) clean, max(15, 4*dim) noisy)",
    ),
    Param(
        "graph.metric",
        "metric",
        "str",
        "euclidean",
        options=METRICS,
        doc="what the data are: euclidean (one point a row) or precomputed (an n x n distance graph: a sparse "
        "matrix in a .npz file (scipy.sparse.save_npz) whose stored entries are edge lengths, or a square .npy "
        "of every pairwise distance, of which the graph.k nearest a row are kept); with precomputed, "
        "graph.denoise, graph.outliers and graph.algorithm do not apply, and the solve takes the dim lowest "
        "modes unless solve.modes says otherwise",
    ),
    Param(
        "graph.algorithm",
        "neighbors_algorithm",
        "str",
        "auto",
        options=KNN_ALGORITHMS,
        doc="kNN search: auto, kd_tree, ball_tree or brute",
    ),
    Param(
        "graph.components",
        "components",
        "str",
        "each",
        options=COMPONENT_POLICIES,
        estimator_options=("each", "refuse"),
        doc="a disconnected graph: each (embed every component at its own scale, side by side, with a "
        "warning), refuse, or largest (embed only the largest component)",
    ),
    Param(
        "graph.denoise",
        "denoise",
        "str",
        "auto",
        options=("auto", "none"),
        doc="noisy points: auto (projected onto their manifold by moving least squares before lengths are "
        "measured, then embedded with the clean defaults; core/denoise.py) or none",
    ),
    Param(
        "graph.outliers",
        "outliers",
        "str",
        "place",
        options=("place", "nan", "keep"),
        doc="points that lie off the manifold (clutter, far samples; core/outliers.py): place (found, left out of "
        "the graph and the fit, then placed by the out-of-sample map), nan (found, left out, their rows NaN) or "
        "keep (not looked for)",
    ),
    Param(
        "neighborhoods.K",
        "n_geodesic_neighbors",
        "int",
        None,
        low=2,
        optional=True,
        doc="geodesic neighborhood size (default 2*k clean, 5*k noisy)",
    ),
    Param("local.correction", "geodesic_correction", "bool", True, doc="geodesic curvature correction (paper §2.3)"),
    Param(
        "local.smooth",
        "smooth",
        "bool",
        False,
        doc="fit the normal offsets used by the correction with a quadratic (noise)",
    ),
    Param("local.chunk_size", "chunk_size", "int", 4096, low=1, doc="neighborhoods processed per batch (memory bound)"),
    Param("solve.rescale", "rescale", "bool", True, doc="metric rescale to true lengths"),
    Param(
        "solve.modes",
        "modes",
        "int",
        None,
        low=1,
        high=MAX_MODES,
        optional=True,
        doc="eigenvectors searched for the embedding (default dim + 2; from dim to 200, fewer than the distinct "
        "points)",
    ),
    Param("solve.tol", "tol", "real", 0.0, low=0.0, doc="eigensolver relative tolerance (0 = machine precision)"),
    Param(
        "solve.seed",
        "random_state",
        "int",
        0,
        low=0,
        high=MAX_SEED,
        estimator_optional=True,
        doc="seed of the eigensolver start vector",
    ),
    Param(
        "solve.method",
        None,
        "str",
        "auto",
        options=FACTORIZATIONS,
        doc="factorization of Q: auto (CHOLMOD when scikit-sparse imports, else SuperLU), cholmod or superlu",
    ),
    Param(
        "solve.warm_start",
        None,
        "bool",
        False,
        doc="start the eigensolver from the previous embedding.h5 (faster after a solve-only change, but not "
        "bit-identical to a fresh run)",
    ),
    Param(
        "solve.landmarks",
        "landmarks",
        "int",
        "auto",
        low=1,
        options=("auto", "none"),
        doc="landmark mode: auto (landmarks on large inputs, core/landmarks.py), none (the full solve), or a "
        "count N of landmarks embedded by the full solve, every other point placed from them",
    ),
    Param(
        "engine.kind",
        None,
        "str",
        "local",
        options=ENGINES,
        doc="where the local stage and the landmark placement run: local (this process) or dask",
    ),
    Param(
        "engine.workers",
        None,
        "int",
        2,
        low=1,
        doc="dask: worker processes of the loopback LocalCluster it starts (at most one per CPU core)",
    ),
    Param(
        "engine.scheduler",
        None,
        "str",
        None,
        optional=True,
        doc="dask: address of a running scheduler (tcp://host:8786, tls://host:port or host:port) instead of a "
        "LocalCluster",
    ),
)

BY_KEY = {p.key: p for p in PARAMS if p.key is not None}
BY_NAME = {p.name: p for p in PARAMS if p.name is not None}


def sklearn_constraint(param):
    """The scikit-learn constraint list of one row."""
    from sklearn.utils._param_validation import StrOptions

    StrictInterval = strict_interval()
    closed = "left" if param.high is None else "both"
    if param.kind == "int":
        out = [StrictInterval(Integral, param.low, param.high, closed=closed)]
        out += [StrOptions(set(param.options))] if param.options else []
    elif param.kind == "real":
        out = [StrictInterval(Real, param.low, param.high, closed=closed)]
    elif param.kind == "bool":
        out = ["boolean"]
    else:
        out = [StrOptions(set(param.estimator_options or param.options))]
    return out + ([None] if param.optional or param.estimator_optional else [])


def parameter_constraints():
    """``_parameter_constraints`` of :class:`sakecli.SAKE`: {estimator name: constraint list}."""
    return {p.name: sklearn_constraint(p) for p in PARAMS if p.name is not None}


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
    if param.high is not None and value > param.high:
        return f"config key '{key}' must be between {param.low} and {param.high}, got {value}"
    return None


def check_settings(values, n=None, D=None):
    """The rules that tie parameters to each other and to the data, for both front ends.

    The single ranges are in the rows (:data:`PARAMS`); these are the rest:
    K >= dim + 2 (:func:`sakecli.core.neighborhoods.minimum_neighborhood_size`)
    and modes >= dim always; with the data's size, dim <= D, enough distinct
    points (:func:`sakecli.core.graph.check_distinct_points`), k and modes
    below the number of distinct points and K + 1 at most that number.  The
    config loader calls it without the data, the command line's preflight and
    the estimator's ``fit`` with it, before any stage runs.

    Parameters
    ----------
    values : dict
        {config key: value} of the parameters set (a missing key or None: chosen from the data).
    n : int, optional
        Number of distinct points of the data.
    D : int, optional
        Number of coordinates of the data.

    Raises
    ------
    ParameterError, whose template names parameters by config key (see :func:`word`)
    """
    d = values.get("dim", BY_KEY["dim"].default)
    k, K, modes = (values.get(key) for key in ("graph.k", "neighborhoods.K", "solve.modes"))
    if values.get("graph.metric") == "precomputed":
        landmarks = values.get("solve.landmarks", BY_KEY["solve.landmarks"].default)
        if landmarks not in ("auto", "none"):
            raise ParameterError(
                f"{{solve.landmarks}} = {landmarks} needs point coordinates; with {{graph.metric}} = "
                f"'precomputed' set {{solve.landmarks}} to 'none'"
            )
        if values.get("graph.components") == "largest":
            raise ParameterError(
                "{graph.components} = 'largest' needs point coordinates; with {graph.metric} = 'precomputed' "
                "set it to 'each' or 'refuse'"
            )
    if K is not None:
        check_neighborhood_size(K, d)
    if modes is not None and modes < d:
        raise ParameterError(
            f"'{{solve.modes}}' must be at least {{dim}} = {d} (the embedding takes {d} of the modes), got {modes}"
        )
    if D is not None and d > D:
        raise ParameterError(
            f"{{dim}} = {d} must not exceed {{data.D}} = {D}: embed into at most as many "
            f"dimensions as the data have; lower {{dim}}"
        )
    if n is None:
        return
    from .core.graph import check_distinct_points  # with the data only: the numerical stack is loaded then

    check_distinct_points(n, d)
    if k is not None and k >= n:
        raise ParameterError(f"{{graph.k}} = {k} must be smaller than the number of distinct points ({n}); lower it")
    if K is not None and K + 1 > n:
        raise ParameterError(
            f"{{neighborhoods.K}} = {K} needs at least K+1 = {K + 1} distinct points; the data "
            f"has {n}. Lower {{neighborhoods.K}}"
        )
    if modes is not None and modes >= n:
        raise ParameterError(
            f"{{solve.modes}} = {modes} must be smaller than the number of distinct points ({n}); lower it"
        )


_PLACEHOLDER = re.compile(r"\{([A-Za-z_][\w.]*)\}")
#: words for properties of the data in each front end's terms (placeholders beside the config keys)
DATA_WORDS = {"data.D": {"config": CONFIG_WORDS["data.D"], "estimator": "n_features"}}


def word(template, frontend):
    """Replace each ``{config.key}`` of a message template by the parameter's name in a front end.

    Parameters
    ----------
    template : str
    frontend : {'config', 'estimator'}
    """

    def name(match):
        if match.group(1) in DATA_WORDS:
            return DATA_WORDS[match.group(1)][frontend]
        param = BY_KEY.get(match.group(1))
        if param is None:
            return match.group(0)
        return param.key if frontend == "config" or param.name is None else param.name

    return _PLACEHOLDER.sub(name, template)


_CONFIG_KEY = re.compile(
    r"(?<![\w.])("
    + "|".join(re.escape(k) for k in sorted(BY_KEY, key=len, reverse=True) if BY_KEY[k].name is not None)
    + r")(?![\w])"
)


def estimator_wording(message):
    """A core message in the estimator's names: ``{key}`` placeholders and bare config keys renamed."""
    message = word(message, "estimator")
    return _CONFIG_KEY.sub(lambda m: BY_KEY[m.group(1)].name, message)


#: the keys of the embedding's options: every row with a config key outside the engine section (where the
#: chunks run changes no result bit)
OPTION_KEYS = tuple(p.key for p in PARAMS if p.key is not None and not p.key.startswith("engine."))


def option_field(key):
    """The :class:`EmbedOptions` field of a config key: ``graph.k`` -> ``graph_k``."""
    return key.replace(".", "_")


class _Options:
    """Methods of the generated options classes (:class:`EmbedOptions`, :class:`DeformOptions`); ``FIELDS``
    maps each config key to its field."""

    @classmethod
    def from_values(cls, values):
        """The options of {config key: value}; a key not given takes its row's default, an unknown key is an error."""
        unknown = set(values) - set(cls.FIELDS)
        if unknown:
            raise KeyError(f"not {cls.WHAT} options: {sorted(unknown)}")
        return cls(**{cls.FIELDS[key]: value for key, value in values.items()})

    def values(self):
        """{config key: value} of every option."""
        return {key: getattr(self, name) for key, name in self.FIELDS.items()}


def _make_options(name, rows, field_name, what, doc):
    """A frozen dataclass with one field per row (``field_name(row)``, the row's default)."""
    from dataclasses import field, make_dataclass

    fields = {row.key: field_name(row) for row in rows}
    cls = make_dataclass(
        name,
        [(fields[row.key], object, field(default=row.default)) for row in rows],
        bases=(_Options,),
        frozen=True,
        namespace={"FIELDS": fields, "WHAT": what},
    )
    cls.__module__ = __name__
    cls.__doc__ = doc
    return cls


def _options_class():
    """The frozen dataclass of the embedding's options, one field per row of :data:`OPTION_KEYS`."""
    return _make_options(
        "EmbedOptions",
        [BY_KEY[key] for key in OPTION_KEYS],
        lambda row: option_field(row.key),
        "embedding",
        "The options of an embedding (:func:`sakecli.core.embed.embed_points`), generated from "
        ":data:`PARAMS`: one field per config key outside the engine section, ``graph.k`` as "
        "``graph_k``; built by the estimator and by the config loader alike.",
    )


EmbedOptions = _options_class()


# -- the deformation's options ---------------------------------------------------------------------

#: largest weight of Eq. (2) or of the bending term: 1e300 overflowed the quadratic form (w_c: "array must
#: not contain infs or NaNs" from the eigensolver); up to 1e12 every weight gave a finite pose (bar bend)
MAX_WEIGHT = 1e12


def _weight(key, name, default, doc, positive=True):
    return Param(key, name, "real", default, low=0.0, open_low=positive, high=MAX_WEIGHT, doc=doc)


#: the options of :func:`sakecli.deform`, :class:`sakecli.Deformer` and the deform config: ``key`` the deform
#: config key, ``name`` the API keyword
DEFORM_PARAMS = (
    Param(
        "neighborhoods.K", "K", "int", None, low=4, optional=True, doc="nearest neighbours of each point (default 12)"
    ),
    Param(
        "neighborhoods.rings",
        "rings",
        "int",
        None,
        low=1,
        optional=True,
        doc="use the vertices within this many mesh rings instead of K nearest",
    ),
    _weight("weights.handle", "w_H", 5.0, "w_H: weight of the handles' own neighborhoods (Eq. 2)"),
    _weight("weights.constraint", "w_c", 1.0, "w_c: weight of the handle-to-handle constraints H_h"),
    _weight("weights.volume", "w_v", 1.0, "w_v: weight of the inside poles' neighborhoods"),
    _weight(
        "weights.bending",
        "w_b",
        0.0,
        "w_b: bending stiffness of the refinement (smooth rotations; 0 = surface ARAP; about 10 keeps a "
        "bent tube round without poles)",
        positive=False,
    ),
    Param(
        "poles",
        "poles",
        "int",
        0,
        low=0,
        doc="number of inside poles added for volume rigidity (closed shapes; 0 = none)",
    ),
    Param(
        "refine",
        "refine",
        "int",
        None,
        low=0,
        optional=True,
        doc="local/global rigidity iterations: after the spectral solve of one pose (default 0: the paper's "
        "spectral result), and per frame of a sequence, warm-started from the previous frame (default "
        "ANIMATION_REFINE of sakecli.core.deform.deformer)",
    ),
    Param("solve.seed", "seed", "int", 0, low=0, high=MAX_SEED, doc="seed of the eigensolver's random start vector"),
    Param("solve.tol", "tol", "real", 1e-10, low=0.0, open_low=True, doc="eigensolver residual tolerance"),
)

DEFORM_BY_NAME = {p.name: p for p in DEFORM_PARAMS}
#: every deformation option's API keyword and default
DEFORM_DEFAULTS = {p.name: p.default for p in DEFORM_PARAMS}

DeformOptions = _make_options(
    "DeformOptions",
    DEFORM_PARAMS,
    lambda row: row.name,
    "deformation",
    "The options of a deformation (:class:`sakecli.core.deform.deformer.Deformer`), generated from "
    ":data:`DEFORM_PARAMS`: one field per row, named by its API keyword (``w_H``); built by "
    ":func:`deform_options` for the API and from the deform config by ``sake deform``.",
)


def _number(x):
    return str(x) if isinstance(x, int) else f"{x:g}"


def deform_option_error(param, value, label):
    """Why ``value`` is out of a deformation row's range (None when it is fine); the type is not checked here.

    ``label`` names the option in the message (``"w_H"`` or ``"config key 'weights.handle'"``).
    """
    if value is None:
        return None if param.optional else f"{label} must be given, got None"
    if isinstance(value, float) and not math.isfinite(value):
        return f"{label} must be a finite number, got {value}"
    if param.low is not None and (value < param.low or (param.open_low and value == param.low)):
        return f"{label} must be {'greater than' if param.open_low else 'at least'} {_number(param.low)}, got {value}"
    if param.high is not None and value > param.high:
        return f"{label} must be at most {_number(param.high)}, got {value}"
    return None


def deform_options(values):
    """The :class:`DeformOptions` of the API's keywords {name: value}, checked in their order by
    :data:`DEFORM_PARAMS` and made plain Python numbers; a name not given takes its row's default.

    Raises
    ------
    TypeError for a name that is no deformation option; ParameterTypeError (a TypeError) for a value of the
    wrong type, DataError (a ValueError) for one out of range or not finite; the message names the keyword
    and the allowed range.
    """
    unknown = sorted(set(values) - set(DEFORM_BY_NAME))
    if unknown:
        raise TypeError(f"unknown deformation option {unknown[0]!r}; the options are {', '.join(DEFORM_BY_NAME)}")
    out = {}
    for name, value in values.items():
        param = DEFORM_BY_NAME[name]
        if value is not None:
            if isinstance(value, bool) or not isinstance(value, Integral if param.kind == "int" else Real):
                wanted = "an integer" if param.kind == "int" else "a number"
                raise ParameterTypeError(
                    f"{name} must be {wanted}{' or None' if param.optional else ''}, got {value!r}"
                )
            value = int(value) if param.kind == "int" else float(value)
        why = deform_option_error(param, value, name)
        if why:
            raise DataError(why)
        out[name] = value
    return DeformOptions(**out)
