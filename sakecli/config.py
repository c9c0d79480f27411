"""YAML config: schema, validation, defaults, ``--set`` overrides, per-stage hashes.

Relative paths in a config file (``output``, ``data.path``, ``data.images``, a
deform config's ``input``) are taken relative to the folder of the config file,
as docker-compose and dvc.yaml do, so ``sake run path/to/config.yaml`` works from
any folder; a path given with ``--set`` is relative to the working directory.
"""

import copy
import difflib
import hashlib
import json
import os

import yaml

from .errors import ConfigError
from .params import BY_KEY as CONFIG_PARAMS
from .params import KNN_ALGORITHMS as _PARAM_KNN_ALGORITHMS
from .params import config_range_error

# key -> (allowed types, default, help).  Nested dicts are sections.
_ANY_NUMBER = (int, float)
SCHEMA = {
    "output": ((str,), None, "folder for this run's artifacts (required)"),
    "data": {
        "path": ((str,), None, ".npy, .csv, .h5/.hdf5 (with dataset), .mat (with variable) file"),
        "dataset": ((str,), None, "HDF5 dataset holding X (default 'X')"),
        "truth": ((str,), None, "HDF5/.mat variable holding the ground truth U (default 'U' when present)"),
        "variable": ((str,), None, ".mat variable holding X (default 'X', or 'images' as D x n)"),
        "images": ((str,), None, "folder of PNG/JPEG/TIFF images, each image a point"),
        "generator": ((str,), None, "built-in synthetic dataset with ground truth (see sakecli.data.generators)"),
        "params": ((dict,), {}, "generator parameters (n, seed, noise, ...)"),
        "n": ((int,), None, "generator: number of points"),
        "seed": ((int,), None, "generator: random seed"),
        "noise": (_ANY_NUMBER, None, "generator: noise level"),
    },
    "dim": ((int,), 2, "target dimension d"),
    "graph": {
        "k": ((int, type(None)), None, "proximity-graph valence (default from the data's noise level: "
                                       "max(8, 4*dim) clean, max(15, 4*dim) noisy)"),
        "algorithm": ((str,), "auto", "kNN search: auto, kd_tree, ball_tree or brute"),
        "components": ((str,), "each", "a disconnected graph: each (embed every component at its own scale, "
                                       "side by side, with a warning), refuse, or largest (embed only the "
                                       "largest component)"),
    },
    "neighborhoods": {
        "K": ((int, type(None)), None, "geodesic neighborhood size (default 2*k clean, 5*k noisy)"),
    },
    "local": {
        "correction": ((bool,), True, "geodesic curvature correction (paper §2.3)"),
        "chunk_size": ((int,), 4096, "neighborhoods processed per batch (memory bound)"),
        "smooth": ((bool,), False, "fit the normal offsets used by the correction with a quadratic (noise)"),
    },
    "assemble": {},
    "solve": {
        "rescale": ((bool,), True, "metric rescale to true lengths"),
        "modes": ((int, type(None)), None, "eigenvectors searched for the embedding (default dim + 2)"),
        "tol": (_ANY_NUMBER, 0.0, "eigensolver relative tolerance (0 = machine precision)"),
        "seed": ((int,), 0, "seed of the eigensolver start vector"),
        "method": ((str,), "auto", "factorization of Q: auto (CHOLMOD when scikit-sparse imports, else "
                                   "SuperLU), cholmod or superlu"),
        "warm_start": ((bool,), False, "start the eigensolver from the previous embedding.h5 (faster after a "
                                       "solve-only change, but not bit-identical to a fresh run)"),
    },
}

KNN_ALGORITHMS = _PARAM_KNN_ALGORITHMS


def _suggest(key, options):
    close = difflib.get_close_matches(key, list(options), n=1)
    return f" (did you mean '{close[0]}'?)" if close else ""


def _type_name(types):
    names = {int: "an integer", float: "a number", str: "a string", bool: "true/false", dict: "a mapping",
             type(None): "null"}
    return " or ".join(names.get(t, t.__name__) for t in types)


def _check_section(values, schema, prefix):
    if not isinstance(values, dict):
        raise ConfigError(f"'{prefix.rstrip('.') or 'config'}' must be a mapping of keys, got {values!r}")
    out = {}
    for key, value in values.items():
        name = f"{prefix}{key}"
        if key not in schema:
            raise ConfigError(f"unknown config key '{name}'{_suggest(key, schema)}")
        spec = schema[key]
        if isinstance(spec, dict):
            out[key] = _check_section(value if value is not None else {}, spec, name + ".")
            continue
        types = spec[0]
        ok = isinstance(value, types) and not (isinstance(value, bool) and bool not in types)
        if value is None and spec[1] is None:
            ok = True
        if isinstance(value, int) and not isinstance(value, bool) and float in types:
            ok = True
        if not ok:
            raise ConfigError(f"config key '{name}' must be {_type_name(types)}, got {value!r}")
        out[key] = value
    return out


def _defaults(schema):
    return {k: (_defaults(v) if isinstance(v, dict) else copy.deepcopy(v[1])) for k, v in schema.items()}


def _merge(base, extra):
    for key, value in extra.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            _merge(base[key], value)
        else:
            base[key] = value
    return base


def parse_override(text):
    """'a.b=value' -> (['a', 'b'], parsed YAML value)."""
    if "=" not in text:
        raise ConfigError(f"--set expects key.sub=value, got '{text}'")
    key, raw = text.split("=", 1)
    parts = [p for p in key.strip().split(".") if p]
    if not parts:
        raise ConfigError(f"--set expects key.sub=value, got '{text}'")
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError as exc:
        raise ConfigError(f"--set {key}: cannot parse value '{raw}': {exc}") from None
    return parts, value


def apply_overrides(raw, overrides):
    """Apply ``--set`` overrides to a raw (unvalidated) config mapping."""
    raw = copy.deepcopy(raw)
    for text in overrides:
        parts, value = parse_override(text)
        node = raw
        for part in parts[:-1]:
            if not isinstance(node.get(part), dict):
                node[part] = {}
            node = node[part]
        node[parts[-1]] = value
    return raw


def validate(raw):
    """Validate a raw config mapping and fill in defaults.

    Returns
    -------
    dict: the full config with defaults filled in (``graph.k`` / ``neighborhoods.K``
    left None are chosen from the data by the graph stage).
    """
    if raw is None:
        raw = {}
    checked = _check_section(raw, SCHEMA, "")
    cfg = _merge(_defaults(SCHEMA), checked)
    if not cfg["output"]:
        raise ConfigError("config key 'output' is required: the folder for this run's artifacts")
    sources = [s for s in ("path", "images", "generator") if cfg["data"].get(s)]
    if len(sources) != 1:
        raise ConfigError("config section 'data' needs exactly one of 'path', 'images' or 'generator'"
                          + (f"; got {', '.join(sources)}" if sources else ""))
    if cfg["dim"] < 1:
        raise ConfigError(f"config key 'dim' must be a positive integer, got {cfg['dim']}")
    for key in CONFIG_PARAMS:  # ranges and options from the one parameter table
        node = cfg
        for part in key.split("."):
            node = node[part]
        problem = config_range_error(key, node)
        if problem:
            raise ConfigError(problem)
    dim = cfg["dim"]
    K = cfg["neighborhoods"]["K"]
    if K is not None and K <= dim:
        raise ConfigError(f"config key 'neighborhoods.K' must exceed dim = {dim} (an affine kernel needs "
                          f"more neighbours than dimensions), got {K}")
    modes = cfg["solve"]["modes"]
    if modes is not None and modes < dim:
        raise ConfigError(f"config key 'solve.modes' must be at least dim = {dim}, got {modes}")
    if cfg["solve"]["method"] not in ("auto", "cholmod", "superlu"):
        raise ConfigError(f"config key 'solve.method' must be auto, cholmod or superlu, got "
                          f"'{cfg['solve']['method']}'")
    return cfg


def read_yaml(path, overrides=()):
    """A YAML config file as a raw mapping, with ``--set`` overrides applied (not validated)."""
    if not os.path.isfile(path):
        raise ConfigError(f"config file '{path}' does not exist")
    try:
        with open(path) as fh:
            raw = yaml.safe_load(fh)
    except yaml.YAMLError as exc:
        raise ConfigError(f"config file '{path}' is not valid YAML: {exc}") from None
    if raw is not None and not isinstance(raw, dict):
        raise ConfigError(f"config file '{path}' must hold a mapping of keys")
    return apply_overrides(resolve_paths(raw or {}, os.path.dirname(os.path.abspath(path))), overrides)


#: config keys that name files or folders
PATH_KEYS = (("output",), ("input",), ("data", "path"), ("data", "images"))


def resolve_paths(raw, base):
    """The raw config with its relative paths (:data:`PATH_KEYS`) joined to ``base``, the config's folder."""
    raw = copy.deepcopy(raw)
    for keys in PATH_KEYS:
        node = raw
        for key in keys[:-1]:
            node = node.get(key) if isinstance(node, dict) else None
        if isinstance(node, dict) and isinstance(node.get(keys[-1]), str) and node[keys[-1]]:
            path = os.path.expanduser(node[keys[-1]])
            node[keys[-1]] = os.path.normpath(os.path.join(base, path))
    return raw


def load_config(path, overrides=()):
    """Read, override and validate an embedding config file."""
    return validate(read_yaml(path, overrides))


def config_hash(*parts):
    """Stable hash of JSON-able config parts."""
    text = json.dumps(parts, sort_keys=True, default=str)
    return hashlib.blake2b(text.encode(), digest_size=16).hexdigest()
