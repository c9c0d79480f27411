"""Exceptions raised by sakecli: :mod:`sakecli.core.errors`, where the numerical core raises them."""

from .core.errors import (  # noqa: F401
    ArtifactError,
    ConfigError,
    DataError,
    ParameterError,
    ParameterTypeError,
    SakeError,
    SakeWarning,
    SolverError,
)
