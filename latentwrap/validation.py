"""Checks of user-given numbers and flags, shared by every constructor that takes them.

Each check returns the value as a plain Python value, raising ``TypeError`` for a wrong type
and ``ValueError`` for a wrong value, both starting with the argument's name.

Example:
    >>> check_int("horizon", 12, minimum=1)
    12
    >>> check_int("size", 0, minimum=1, expected="an int >= 1")
    Traceback (most recent call last):
    ...
    ValueError: size must be an int >= 1, got 0
    >>> check_bool("check_finite", "False")
    Traceback (most recent call last):
    ...
    TypeError: check_finite must be a bool (True or False), got str 'False'
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["FLOAT32_MAX", "check_bool", "check_box_actions", "check_float", "check_int"]

#: The largest finite float32; a setting used in float32 math must stay below it.
FLOAT32_MAX = float(np.finfo(np.float32).max)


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


def check_float(
    name: str,
    value: Any,
    *,
    minimum: float | None = None,
    maximum: float | None = None,
    open_minimum: bool = False,
    open_maximum: bool = False,
    float32: bool = False,
) -> float:
    """Returns ``value`` as a ``float`` if it is a finite real number (not a bool) in range.

    Args:
        name: The argument's name; every message starts with it.
        value: What was given.
        minimum: The smallest value accepted (``None``: no lower bound).
        maximum: The largest value accepted (``None``: no upper bound).
        open_minimum: Refuse ``minimum`` itself (``> minimum``), e.g. a temperature.
        open_maximum: Refuse ``maximum`` itself.
        float32: Also refuse values whose magnitude float32 cannot hold (``> 3.4e38``), and
            nonzero values that round to 0 in float32, for settings used in float32 tensors.

    Returns:
        ``float(value)``.

    Raises:
        TypeError: If ``value`` is not a Python or numpy real number, or is a bool.
        ValueError: If ``value`` is NaN, infinite, outside the range or (with ``float32``)
            overflows or underflows float32.

    Example:
        >>> check_float("gamma", np.float32(0.5))
        0.5
        >>> check_float("temperature", 0.0, minimum=0.0, open_minimum=True)
        Traceback (most recent call last):
        ...
        ValueError: temperature must be > 0.0, got 0.0
        >>> check_float("scale", 1e39, float32=True)
        Traceback (most recent call last):
        ...
        ValueError: scale must fit in float32 (magnitude <= 3.4e+38), got 1e+39
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(
        value, (int, float, np.integer, np.floating)
    ):
        raise TypeError(f"{name} must be a number, got {type(value).__name__} {value!r}")
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    out = float(value)
    if minimum is not None and (out < minimum or (open_minimum and out == minimum)):
        raise ValueError(f"{name} must be {'>' if open_minimum else '>='} {minimum}, got {out}")
    if maximum is not None and (out > maximum or (open_maximum and out == maximum)):
        raise ValueError(f"{name} must be {'<' if open_maximum else '<='} {maximum}, got {out}")
    if float32:
        if abs(out) > FLOAT32_MAX:
            raise ValueError(f"{name} must fit in float32 (magnitude <= {FLOAT32_MAX:.2g}), "
                             f"got {out}")
        if out != 0.0 and np.float32(out) == 0.0:
            raise ValueError(f"{name} is {out}, which rounds to 0 in float32; use a value of "
                             f"magnitude >= {float(np.finfo(np.float32).smallest_subnormal):.2g}")
    return out


def check_bool(name: str, value: Any) -> bool:
    """Returns ``value`` if it is ``True`` or ``False`` (a numpy bool too), else raises.

    A string such as ``"False"`` is refused rather than taken as true.

    Raises:
        TypeError: If ``value`` is not a bool.

    Example:
        >>> check_bool("fine_tune", np.bool_(True))
        True
    """
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(
            f"{name} must be a bool (True or False), got {type(value).__name__} {value!r}"
        )
    return bool(value)


def check_box_actions(space: gym.Space, what: str) -> gym.spaces.Box:
    """Returns ``space`` if it is a bounded ``Box``, else raises ``TypeError``/``ValueError``.

    Args:
        space: An action space.
        what: Who needs it, for the message (e.g. ``"CountedRepeatAction"``).
    """
    if not isinstance(space, gym.spaces.Box):
        raise TypeError(
            f"{what} needs a continuous Box action space, got {space}; TCRL models continuous "
            "control, so discrete action spaces are not supported"
        )
    if not (np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))):
        raise ValueError(
            f"{what} needs finite action bounds, got low={space.low} high={space.high}; wrap the "
            "env with gymnasium.wrappers.ClipAction/RescaleAction to give it finite bounds"
        )
    return space
