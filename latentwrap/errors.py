"""Every exception type of latentwrap and of its pretraining pipeline, one line each.

Each is raised where its docstring says and importable from here (and, for the older import
paths, from the module that raises it).

Example:
    >>> from latentwrap.errors import CheckpointError, UnknownLatentError
    >>> issubclass(CheckpointError, ValueError), issubclass(UnknownLatentError, FileNotFoundError)
    (True, True)
"""

from __future__ import annotations

__all__ = ["CheckpointError", "MovedNameError", "NonFiniteLossError", "ResumeStateError",
           "SharedStorageError", "UnknownLatentError"]


class CheckpointError(ValueError):
    """A file that is not a readable latentwrap checkpoint."""


class UnknownLatentError(FileNotFoundError):
    """A checkpoint argument that is neither an existing path nor a zoo name."""


class MovedNameError(ImportError):
    """A name that latentwrap no longer has at that path; the message says where it lives now.

    An ``ImportError`` so that ``from old.module import name`` shows the message.
    """


class ResumeStateError(ValueError):
    """A pretraining resume state that cannot be read (damaged, truncated, or not one at all)."""


class NonFiniteLossError(FloatingPointError):
    """A training loss became NaN or inf; the message names the loss.

    Args:
        message: What became non-finite.
        env_step: The env step of the update whose loss it was, where the raiser knows it.
    """

    def __init__(self, message: str, env_step: int | None = None) -> None:
        super().__init__(message)
        self.env_step = env_step


class SharedStorageError(RuntimeError):
    """A sweep worker cannot see the directory the launching machine wrote: a sweep needs it on
    storage shared by every node."""
