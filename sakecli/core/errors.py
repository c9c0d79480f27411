"""Exceptions raised by sakecli (imported as :mod:`sakecli.errors` by everything above the core).

Every error that a user can cause (a bad config, bad data, a missing or stale
artifact) is a :class:`SakeError`; the command-line shell turns it into a clear
message on stderr and exit code 2.  Anything else is a bug.
"""

import re

_PLACEHOLDER = re.compile(r"\{([A-Za-z_][\w.]*)\}")
#: words for properties of the data where a template names them (every other placeholder is a config key)
CONFIG_WORDS = {"data.D": "the data's dimension D"}


def config_wording(template):
    """A message template in the command line's words: ``{graph.k}`` -> ``graph.k``."""
    return _PLACEHOLDER.sub(lambda m: CONFIG_WORDS.get(m.group(1), m.group(1)), template)


class SakeError(Exception):
    """A user-facing error: the message says what is wrong and how to fix it."""

    exit_code = 2


class ConfigError(SakeError, ValueError):
    """The YAML config (or a ``--set`` override) is invalid."""


class DataError(SakeError, ValueError):
    """The input data cannot be embedded as given."""


class ParameterError(DataError):
    """A data error that names parameters: the message is a template with ``{config.key}`` fields.

    ``str(error)`` words it with config keys (the command line,
    :func:`config_wording`); :func:`sakecli.params.word` words the template
    with the estimator's names.
    """

    def __init__(self, template):
        self.template = template
        super().__init__(config_wording(template))


class ParameterTypeError(SakeError, TypeError):
    """An API argument of the wrong type (a string where a number is wanted)."""


class ArtifactError(SakeError):
    """An artifact is missing, stale, corrupted or not a sakecli artifact."""


class SolverError(SakeError, RuntimeError):
    """The sparse eigensolver failed even after its fallbacks."""


class SakeWarning(UserWarning):
    """A warning about a result: the embedding may not be what the data supports.

    The estimator raises it with :func:`warnings.warn`; the command line prints
    it on stderr even with ``--quiet``.
    """
