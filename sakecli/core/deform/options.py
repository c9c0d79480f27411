"""The options of a deformation, declared once for :func:`sakecli.deform`, :class:`sakecli.Deformer` and the
deform config (``sake deform``).

One row per option: its API name (``w_H``), its config key (``weights.handle``), its kind, default, range
and what it does.  The config schema's entries for these keys are generated from the rows
(:mod:`sakecli.run.deform`), and both front ends check values with :func:`option_error`, so a value is
refused by the API exactly when the config refuses it, with the same words (its own name for the option).
"""

import math
from dataclasses import dataclass
from numbers import Integral, Real

from ..errors import DataError, ParameterTypeError
from ..limits import MAX_SEED


@dataclass(frozen=True)
class Option:
    """One deformation option.

    Attributes
    ----------
    name : str
        API keyword (``sakecli.deform(..., name=value)``).
    key : str
        Config key (dotted).
    kind : {'int', 'real'}
    default : object
    low : number
        Smallest allowed value.
    open_low : bool
        ``low`` itself is refused (a positive weight).
    high : number or None
        Largest allowed value.
    optional : bool
        None is allowed (a default chosen from the data).
    doc : str
    """

    name: str
    key: str
    kind: str
    default: object
    low: object = None
    open_low: bool = False
    high: object = None
    optional: bool = False
    doc: str = ""


#: largest weight of Eq. (2) or of the bending term: 1e300 overflowed the quadratic form (w_c: "array must
#: not contain infs or NaNs" from the eigensolver); up to 1e12 every weight gave a finite pose (bar bend)
MAX_WEIGHT = 1e12

#: refinement iterations per frame of a sequence (a :class:`sakecli.Deformer`'s ``update``, a config's ``frames``)
#: when ``refine`` is not given: Anderson-accelerated from the previous frame, chosen by the motion suite
#: (benchmarks/bench_deform_motions.py) as the largest budget whose median frame is no slower than warm libigl
#: ARAP-10 on every motion and shape of the suite
ANIMATION_REFINE = 10
#: refinement iterations of one pose (:func:`sakecli.deform`, a config without ``frames``) when ``refine`` is not
#: given: none, the spectral solution of the paper
SINGLE_POSE_REFINE = 0

OPTIONS = (
    Option(
        "K", "neighborhoods.K", "int", None, low=4, optional=True, doc="nearest neighbours of each point (default 12)"
    ),
    Option(
        "rings",
        "neighborhoods.rings",
        "int",
        None,
        low=1,
        optional=True,
        doc="use the vertices within this many mesh rings instead of K nearest",
    ),
    Option(
        "w_H",
        "weights.handle",
        "real",
        5.0,
        low=0.0,
        open_low=True,
        high=MAX_WEIGHT,
        doc="w_H: weight of the handles' own neighborhoods (Eq. 2)",
    ),
    Option(
        "w_c",
        "weights.constraint",
        "real",
        1.0,
        low=0.0,
        open_low=True,
        high=MAX_WEIGHT,
        doc="w_c: weight of the handle-to-handle constraints H_h",
    ),
    Option(
        "w_v",
        "weights.volume",
        "real",
        1.0,
        low=0.0,
        open_low=True,
        high=MAX_WEIGHT,
        doc="w_v: weight of the inside poles' neighborhoods",
    ),
    Option(
        "w_b",
        "weights.bending",
        "real",
        0.0,
        low=0.0,
        high=MAX_WEIGHT,
        doc="w_b: bending stiffness of the refinement (smooth rotations; 0 = surface ARAP; about 10 keeps a "
        "bent tube round without poles)",
    ),
    Option(
        "poles",
        "poles",
        "int",
        0,
        low=0,
        doc="number of inside poles added for volume rigidity (closed shapes; 0 = none)",
    ),
    Option(
        "refine",
        "refine",
        "int",
        None,
        low=0,
        optional=True,
        doc="local/global rigidity iterations: after the spectral solve of one pose (default 0: the paper's "
        "spectral result), and per frame of a sequence, warm-started from the previous frame (default "
        "ANIMATION_REFINE of sakecli.core.deform.options)",
    ),
    Option("seed", "solve.seed", "int", 0, low=0, high=MAX_SEED, doc="seed of the eigensolver's random start vector"),
    Option("tol", "solve.tol", "real", 1e-10, low=0.0, open_low=True, doc="eigensolver residual tolerance"),
)

BY_NAME = {o.name: o for o in OPTIONS}
BY_KEY = {o.key: o for o in OPTIONS}


def _num(x):
    return str(x) if isinstance(x, int) else f"{x:g}"


def option_error(option, value, label):
    """Why ``value`` is out of the option's range (None when it is fine); the type is not checked here.

    ``label`` names the option in the message (``"w_H"`` or ``"config key 'weights.handle'"``).
    """
    if value is None:
        return None if option.optional else f"{label} must be given, got None"
    if isinstance(value, float) and not math.isfinite(value):
        return f"{label} must be a finite number, got {value}"
    if option.low is not None and (value < option.low or (option.open_low and value == option.low)):
        word = "greater than" if option.open_low else "at least"
        return f"{label} must be {word} {_num(option.low)}, got {value}"
    if option.high is not None and value > option.high:
        return f"{label} must be at most {_num(option.high)}, got {value}"
    return None


def check_options(**values):
    """The API's deformation options, checked by the rows of :data:`OPTIONS`, as plain Python numbers.

    Raises
    ------
    ParameterTypeError (a TypeError) for a value of the wrong type, DataError (a ValueError) for one out of
    range or not finite; the message names the keyword and the allowed range.
    """
    out = {}
    for name, value in values.items():
        option = BY_NAME[name]
        if value is not None:
            if isinstance(value, bool) or not isinstance(value, Integral if option.kind == "int" else Real):
                wanted = "an integer" if option.kind == "int" else "a number"
                raise ParameterTypeError(
                    f"{name} must be {wanted}{' or None' if option.optional else ''}, got {value!r}"
                )
            value = int(value) if option.kind == "int" else float(value)
        why = option_error(option, value, name)
        if why:
            raise DataError(why)
        out[name] = value
    return out
