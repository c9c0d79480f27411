"""YAML config: schema, validation, defaults, ``--set`` overrides, per-stage hashes.

Relative paths in a config file (``output``, ``data.path``, ``data.images``, a
deform config's ``input``) are taken relative to the folder of the config file,
as docker-compose and dvc.yaml do, so ``sake run path/to/config.yaml`` works from
any folder; a path given with ``--set`` is relative to the working directory.
"""

import copy
import difflib
import math
import os
import reprlib

import yaml

from ..errors import ConfigError, ParameterError
from ..io.digest import json_digest
from ..params import BY_KEY as CONFIG_PARAMS
from ..params import OPTION_KEYS, EmbedOptions, check_settings, config_range_error
from .engine import is_distributed, scheduler_error, workers_error

#: a config file larger than this is refused unread
MAX_CONFIG_BYTES = 1 << 20
#: a config whose YAML aliases expand to more values than this is refused
MAX_CONFIG_VALUES = 100_000

_SHORT = reprlib.Repr()
_SHORT.maxstring = _SHORT.maxother = 60
_SHORT.maxlist = _SHORT.maxdict = _SHORT.maxtuple = 6
_SHORT.maxlevel = 3


def shown(value):
    """A short repr of a config value for messages: never longer than about a hundred characters."""
    return _SHORT.repr(value)


def cut(text, limit=300):
    """``text`` cut to ``limit`` characters (for parser messages that quote the input)."""
    return text if len(text) <= limit else text[:limit] + " ..."


def expanded_size(value, limit=MAX_CONFIG_VALUES):
    """Number of values in a loaded YAML document, counting each alias use again; stops past ``limit``."""
    count, stack = 0, [value]
    while stack and count <= limit:
        node = stack.pop()
        count += 1
        if isinstance(node, dict):
            stack.extend(node.keys())
            stack.extend(node.values())
        elif isinstance(node, list):
            stack.extend(node)
    return count


def check_expansion(raw, where):
    """Refuse a config whose aliases expand beyond :data:`MAX_CONFIG_VALUES` values."""
    if expanded_size(raw) > MAX_CONFIG_VALUES:
        raise ConfigError(
            f"{where} expands to more than {MAX_CONFIG_VALUES} values (nested YAML aliases?); write the values out"
        )


_ANY_NUMBER = (int, float)
#: the config type of each kind of parameter row (sakecli/params.py)
_KIND_TYPES = {"int": (int,), "real": _ANY_NUMBER, "bool": (bool,), "str": (str,)}


def param_entry(param):
    """The schema entry (allowed types, default, help) of a parameter row."""
    words = (str,) if param.kind == "int" and param.options else ()  # an integer or one of some words
    return _KIND_TYPES[param.kind] + words + ((type(None),) if param.optional else ()), param.default, param.doc


def with_params(schema, params):
    """``schema`` with the entry of every row of ``params`` that has a config key, at that key."""
    for param in params:
        node = schema
        *sections, name = param.key.split(".")
        for section in sections:
            node = node.setdefault(section, {})
        if name in node:
            raise ValueError(f"config key '{param.key}' is declared both in the config schema and as a parameter row")
        node[name] = param_entry(param)
    return schema


# key -> (allowed types, default, help).  Nested dicts are sections.  The keys that change an embedding
# come from the parameter table (sakecli/params.py); only the data source and the output are declared here.
SCHEMA = with_params(
    {
        "output": ((str,), None, "folder for this run's artifacts (required)"),
        "data": {
            "path": (
                (str,),
                None,
                ".npy, .csv, .h5/.hdf5 (with dataset), .zarr (a Zarr store), .mat (with variable) file",
            ),
            "dataset": ((str,), None, "HDF5 dataset, or array of a Zarr group, holding X (default 'X')"),
            "truth": ((str,), None, "HDF5/Zarr/.mat variable holding the ground truth U (default 'U' when present)"),
            "variable": ((str,), None, ".mat variable holding X (default 'X', or 'images' as D x n)"),
            "images": ((str,), None, "folder of PNG/JPEG/TIFF images, each image a point"),
            "generator": ((str,), None, "built-in synthetic dataset with ground truth (see sakecli.data.generators)"),
            "params": ((dict,), {}, "generator parameters (n, seed, noise, ...)"),
            "n": ((int,), None, "generator: number of points"),
            "seed": ((int,), None, "generator: random seed"),
            "noise": (_ANY_NUMBER, None, "generator: noise level"),
        },
        "graph": {},
        "neighborhoods": {},
        "local": {},
        "assemble": {},
        "solve": {},
        "engine": {},
    },
    CONFIG_PARAMS.values(),
)


def _suggest(key, options):
    close = difflib.get_close_matches(key, list(options), n=1)
    return f" (did you mean '{close[0]}'?)" if close else ""


def _type_name(types):
    names = {
        int: "an integer",
        float: "a number",
        str: "a string",
        bool: "true/false",
        dict: "a mapping",
        type(None): "null",
    }
    return " or ".join(names.get(t, t.__name__) for t in types)


def check_section(values, schema, prefix):
    """The checked values of one config section (types, NUL bytes, finite numbers); unknown keys refused.

    ``schema`` maps keys to (allowed types, default, help) or to nested sections;
    ``prefix`` is the section's dotted name with a trailing dot ('' at the top).
    """
    if not isinstance(values, dict):
        raise ConfigError(f"'{prefix.rstrip('.') or 'config'}' must be a mapping of keys, got {shown(values)}")
    out = {}
    for key, value in values.items():
        if not isinstance(key, str):
            raise ConfigError(
                f"config key {shown(key)} in '{prefix.rstrip('.') or 'config'}' must be a name, "
                f"not {type(key).__name__}"
            )
        name = f"{prefix}{key}"
        if key not in schema:
            raise ConfigError(f"unknown config key '{name}'{_suggest(key, schema)}")
        spec = schema[key]
        if isinstance(spec, dict):
            out[key] = check_section(value if value is not None else {}, spec, name + ".")
            continue
        types = spec[0]
        ok = isinstance(value, types) and not (isinstance(value, bool) and bool not in types)
        if value is None and spec[1] is None:
            ok = True
        if isinstance(value, int) and not isinstance(value, bool) and float in types:
            ok = True
        if not ok:
            row = CONFIG_PARAMS.get(name)
            wanted = (
                f"an integer or one of {', '.join(row.options)}"
                if row is not None and row.kind == "int" and row.options
                else _type_name(types)
            )
            raise ConfigError(f"config key '{name}' must be {wanted}, got {shown(value)}")
        if isinstance(value, str) and "\x00" in value:
            raise ConfigError(f"config key '{name}' holds a NUL character; remove it")
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"config key '{name}' must be a finite number, got {value}")
        out[key] = value
    return out


def schema_defaults(schema):
    """The default value of every key of a schema, nested as its sections."""
    return {k: (schema_defaults(v) if isinstance(v, dict) else copy.deepcopy(v[1])) for k, v in schema.items()}


def merge(base, extra):
    """Merge the nested mapping ``extra`` into ``base`` (in place; ``extra`` wins) and return ``base``."""
    for key, value in extra.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            merge(base[key], value)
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
        raise ConfigError(f"--set {key}: cannot parse value {shown(raw)}: {cut(str(exc))}") from None
    except RecursionError:
        raise ConfigError(f"--set {key}: the value nests too deeply") from None
    check_expansion(value, f"--set {key}")
    return parts, value


def apply_overrides(raw, overrides):
    """Apply ``--set`` overrides to a raw (unvalidated) config mapping.

    A key's parts name mapping keys, or the entries of a list by their index from 0
    (``handles.1.motion.angle=30``: the second handle group's angle).
    """
    raw = copy.deepcopy(raw)
    for text in overrides:
        parts, value = parse_override(text)
        node = raw
        for depth, part in enumerate(parts[:-1]):
            if isinstance(node, list):
                index = _list_index(node, part, parts[:depth])
                if not isinstance(node[index], (dict, list)):
                    node[index] = {}  # as a mapping's value is replaced: the validation then names the key
                node = node[index]
                continue
            if not isinstance(node.get(part), (dict, list)):
                node[part] = {}
            node = node[part]
        if isinstance(node, list):
            node[_list_index(node, parts[-1], parts[:-1])] = value
        else:
            node[parts[-1]] = value
    return raw


def _list_index(entries, part, path):
    """The index ``part`` names in the list at config key ``path`` (a ConfigError unless it is one)."""
    key = ".".join(path)
    if not part.isdigit() or int(part) >= len(entries):
        raise ConfigError(
            f"--set {key}.{part}: '{key}' is a list of {len(entries)} entries; name one by its index, "
            f"0 to {len(entries) - 1}"
            if entries
            else f"--set {key}.{part}: '{key}' is an empty list; give it entries in the config file"
        )
    return int(part)


def validate(raw):
    """Validate a raw config mapping and fill in defaults.

    Returns
    -------
    dict: the full config with defaults filled in (``graph.k`` / ``neighborhoods.K``
    left None are chosen from the data by the graph stage).
    """
    if raw is None:
        raw = {}
    checked = check_section(raw, SCHEMA, "")
    cfg = merge(schema_defaults(SCHEMA), checked)
    if not cfg["output"]:
        raise ConfigError("config key 'output' is required: the folder for this run's artifacts")
    sources = [s for s in ("path", "images", "generator") if cfg["data"].get(s)]
    if len(sources) != 1:
        raise ConfigError(
            "config section 'data' needs exactly one of 'path', 'images' or 'generator'"
            + (f"; got {', '.join(sources)}" if sources else "")
        )
    if cfg["dim"] < 1:
        raise ConfigError(f"config key 'dim' must be a positive integer, got {cfg['dim']}")
    for key, value in config_values(cfg).items():  # ranges and options from the one parameter table
        problem = config_range_error(key, value)
        if problem:
            raise ConfigError(problem)
    try:  # the rules between parameters, shared with the estimator (sakecli/params.py)
        check_settings(config_values(cfg))
    except ParameterError as exc:
        raise ConfigError(f"config key {exc}") from None
    _check_generator_values(cfg["data"])
    _check_engine(cfg["engine"])
    if cfg["data"].get("generator"):
        from ..io.loaders import generator_params  # the generators' signatures: numpy, imported here only

        generator_params(cfg["data"])  # names, types and finite values of its parameters
    if cfg["data"].get("images"):
        check_output_apart(cfg["output"], cfg["data"]["images"])
    return cfg


def check_output_apart(output, images):
    """Refuse an output folder that is the image folder, or one inside the other.

    The image folder's files are the data: an artifact or a figure written
    there (``sake plot``'s default ``embedding.png``) would be read as an
    image by the next run, and a run folder inside it would be listed with them.
    """
    a, b = os.path.realpath(output), os.path.realpath(images)
    if os.path.commonpath([a, b]) in (a, b):
        how = "is" if a == b else "is inside" if os.path.commonpath([a, b]) == b else "holds"
        raise ConfigError(
            f"config key 'output' ('{output}') {how} the image folder data.images ('{images}'); "
            f"the run's files would mix with the images: choose an output folder apart from it"
        )


def config_values(cfg):
    """{config key: value} of every parameter row (sakecli/params.py) in a validated config."""
    out = {}
    for key in CONFIG_PARAMS:
        node = cfg
        for part in key.split("."):
            node = node[part]
        out[key] = node
    return out


def embed_options(cfg):
    """The :class:`sakecli.params.EmbedOptions` of a validated config."""
    values = config_values(cfg)
    return EmbedOptions.from_values({key: values[key] for key in OPTION_KEYS})


def _check_engine(ecfg):
    """engine.scheduler an address; engine.workers no more than the cores when a local cluster is started."""
    problem = scheduler_error(ecfg["scheduler"])
    if not problem and is_distributed(ecfg["kind"], ecfg["scheduler"]) and ecfg["scheduler"] is None:
        problem = workers_error(ecfg["workers"])
    if problem:
        raise ConfigError(problem)


def _check_generator_values(data):
    """data.n at least 1, data.noise and data.seed not negative (the generators' own ranges)."""
    params = data.get("params") or {}
    for key, low in (("n", 1), ("seed", 0), ("noise", 0)):
        for name, value in ((f"data.{key}", data.get(key)), (f"data.params.{key}", params.get(key))):
            if isinstance(value, float) and not math.isfinite(value):
                raise ConfigError(f"config key '{name}' must be a finite number, got {value}")
            if isinstance(value, (int, float)) and value < low:
                raise ConfigError(f"config key '{name}' must be at least {low}, got {value}")


def _read_text(path):
    """The text of a config file: a regular file of at most MAX_CONFIG_BYTES bytes of UTF-8."""
    if not os.path.exists(path):
        raise ConfigError(f"config file '{path}' does not exist")
    if not os.path.isfile(path):
        raise ConfigError(f"config file '{path}' is not a regular file")
    if os.path.getsize(path) > MAX_CONFIG_BYTES:
        raise ConfigError(
            f"config file '{path}' is larger than {MAX_CONFIG_BYTES >> 20} MiB; a config is a few lines of YAML"
        )
    try:
        with open(path, "rb") as fh:
            data = fh.read(MAX_CONFIG_BYTES + 1)
    except OSError as exc:
        raise ConfigError(f"cannot read config file '{path}': {exc.strerror or exc}") from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"config file '{path}' is not UTF-8 text (byte {exc.start}); save it as UTF-8") from None


def read_yaml(path, overrides=()):
    """A YAML config file as a raw mapping, with ``--set`` overrides applied (not validated)."""
    text = _read_text(path)
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"config file '{path}' is not valid YAML: {cut(str(exc))}") from None
    except RecursionError:
        raise ConfigError(f"config file '{path}' nests too deeply") from None
    check_expansion(raw, f"config file '{path}'")
    if raw is not None and not isinstance(raw, dict):
        raise ConfigError(f"config file '{path}' must hold a mapping of keys")
    raw = apply_overrides(resolve_paths(raw or {}, os.path.dirname(os.path.abspath(path))), overrides)
    check_expansion(raw, f"config file '{path}' with its --set overrides")
    return raw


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
    return json_digest(*parts)
