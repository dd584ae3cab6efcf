"""Checks of user-given numbers, shared by every constructor that takes them.

Each check returns the value as a plain Python number, raising ``TypeError`` for a wrong type
and ``ValueError`` for a wrong value, both starting with the argument's name.

Example:
    >>> check_int("horizon", 12, minimum=1)
    12
    >>> check_int("size", 0, minimum=1, expected="an int >= 1")
    Traceback (most recent call last):
    ...
    ValueError: size must be an int >= 1, got 0
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["check_float", "check_int"]


def check_int(name: str, value: Any, *, minimum: int = 0, expected: str | None = None) -> int:
    """Returns ``value`` as an ``int`` if it is an integer (Python or numpy, not a bool)
    ``>= minimum``.

    Args:
        name: The argument's name; both messages start with it.
        value: What was given.
        minimum: The smallest value accepted.
        expected: What ``name`` must be, as both messages state it (e.g. ``"an int >= 1"``);
            ``None`` states the type for a wrong type (``"an int"``) and the bound for a small
            value (``">= minimum"``).

    Returns:
        ``int(value)``.

    Raises:
        TypeError: If ``value`` is not an integer, or is a bool.
        ValueError: If ``value < minimum``.
    """
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(
            f"{name} must be {expected or 'an int'}, got {type(value).__name__} {value!r}"
        )
    if value < minimum:
        raise ValueError(f"{name} must be {expected or f'>= {minimum}'}, got {value!r}")
    return int(value)


def check_float(name: str, value: Any) -> float:
    """Returns ``value`` as a ``float`` if it is a finite real number (not a bool).

    Raises:
        TypeError: If ``value`` is not a Python or numpy number, or is a bool.
        ValueError: If ``value`` is NaN or infinite.

    Example:
        >>> check_float("gamma", np.float32(0.5))
        0.5
    """
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a number, got {type(value).__name__} {value!r}")
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    return float(value)
