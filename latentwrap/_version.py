"""The library's version, kept in one place: the package, the checkpoints it writes and the
build (``pyproject.toml`` reads it from here) all take it from this module."""

__version__ = "0.1.0"
