"""Exceptions raised by sakecli.

Every error that a user can cause (a bad config, bad data, a missing or stale
artifact) is a :class:`SakeError`; the command-line shell turns it into a clear
message on stderr and exit code 2.  Anything else is a bug.
"""


class SakeError(Exception):
    """A user-facing error: the message says what is wrong and how to fix it."""

    exit_code = 2


class ConfigError(SakeError, ValueError):
    """The YAML config (or a ``--set`` override) is invalid."""


class DataError(SakeError, ValueError):
    """The input data cannot be embedded as given."""


class ParameterError(DataError):
    """A data error that names parameters: the message is a template with ``{config.key}`` fields.

    ``str(error)`` words it with config keys (the command line);
    :func:`sakecli.params.word` words it with the estimator's names.
    """

    def __init__(self, template):
        from .params import word

        self.template = template
        super().__init__(word(template, "config"))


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
