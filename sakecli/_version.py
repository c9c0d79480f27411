"""The package version (one place; read by the artifacts' provenance and `sake --version`)."""

__version__ = "0.1.0"
