"""Exceptions raised by sakecli: :mod:`sakecli.core.errors`, where the numerical core raises them."""

from .core.errors import (ArtifactError, ConfigError, DataError, ParameterError, ParameterTypeError,  # noqa: F401
                          SakeError, SakeWarning, SolverError)
