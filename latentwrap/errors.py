"""The library's own exception types, in one module that every other module may import.

Example:
    >>> from latentwrap.errors import CheckpointError
    >>> issubclass(CheckpointError, ValueError)
    True
"""

from __future__ import annotations

__all__ = ["CheckpointError"]


class CheckpointError(ValueError):
    """A file that is not a readable latentwrap checkpoint."""
