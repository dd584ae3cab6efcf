"""What latentwrap needs of an env's actions, and the action repeat it trains with.

TCRL models continuous control: every env, checkpoint and planner takes a ``Box`` action space
with finite bounds (:func:`require_box_actions`). :class:`ActionRepeat` applies one agent action
for several env steps, as the pipeline trains.

Example:
    >>> import gymnasium as gym
    >>> env = ActionRepeat(gym.make("Pendulum-v1"), repeat=2)
    >>> _ = env.reset(seed=0)
    >>> _, _, _, _, info = env.step(env.action_space.sample())
    >>> info["env_steps"]
    2
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.core import ActType, ObsType

from latentwrap.validation import check_int

__all__ = ["ActionRepeat", "recorded_action_bounds", "require_box_actions"]


def require_box_actions(space: gym.Space, what: str) -> gym.spaces.Box:
    """Returns ``space`` if it is a bounded ``Box``, else raises ``TypeError``/``ValueError``.

    Args:
        space: An action space.
        what: Who needs it, for the message (e.g. ``"ActionRepeat"``).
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


def recorded_action_bounds(
    recorded: Any, action_dim: int, what: str
) -> tuple[np.ndarray, np.ndarray]:
    """The env's action bounds as a checkpoint records them, checked: a finite Box of the model's
    size.

    Args:
        recorded: The checkpoint config's ``action_space`` entry.
        action_dim: The model's action size.
        what: Who needs the bounds, for the messages.

    Returns:
        ``(low, high)``, float32 arrays of shape ``(action_dim,)``.

    Raises:
        ValueError: If the record is not a Box, its bounds are not finite, do not have the model's
            size, or have ``low > high``.
    """
    if (
        not isinstance(recorded, Mapping)
        or recorded.get("type", "Box") != "Box"
        or "low" not in recorded
        or "high" not in recorded
    ):
        raise ValueError(
            f"{what} needs a continuous Box action space, but the checkpoint records "
            f"{recorded!r}; it samples continuous actions, so retrain on an env with a Box action "
            "space"
        )
    low = np.asarray(recorded["low"], dtype=np.float64)
    high = np.asarray(recorded["high"], dtype=np.float64)
    expected = (action_dim,)
    if low.shape != expected or high.shape != expected:
        raise ValueError(
            f"the checkpoint's action bounds have shapes {low.shape} and {high.shape}, but its "
            f"model acts in {expected}; the checkpoint is inconsistent, re-save it"
        )
    if np.any(low > high):
        raise ValueError(f"the checkpoint's action bounds have low > high: low={low} high={high}")
    require_box_actions(gym.spaces.Box(low, high, dtype=np.float64), what)
    return low.astype(np.float32), high.astype(np.float32)


class ActionRepeat(
    gym.Wrapper[ObsType, ActType, ObsType, ActType], gym.utils.RecordConstructorArgs
):
    """Repeats each action ``repeat`` times, summing rewards; stops early when the episode ends.

    Args:
        env: Env with a ``Box`` action space.
        repeat: Env steps per agent step (>= 1).

    Raises:
        TypeError: If the action space is not a ``Box``, or ``repeat`` is not an integer.
        ValueError: If ``repeat < 1``.

    Example:
        >>> env = ActionRepeat(gym.make("Pendulum-v1"), repeat=2)
        >>> _ = env.reset(seed=0)
        >>> _, reward, *_ = env.step(env.action_space.sample())
    """

    def __init__(self, env: gym.Env[ObsType, ActType], repeat: int) -> None:
        require_box_actions(env.action_space, "ActionRepeat")
        repeat = check_int("repeat", repeat, minimum=1, expected="an integer >= 1")
        gym.utils.RecordConstructorArgs.__init__(self, repeat=repeat)
        gym.Wrapper.__init__(self, env)
        self.repeat = repeat

    def step(self, action: ActType) -> tuple[ObsType, float, bool, bool, dict[str, Any]]:
        """Steps ``repeat`` times (fewer if the episode ends); ``info["env_steps"]`` says how
        many were taken."""
        total, taken = 0.0, 0
        while taken < self.repeat:
            obs, reward, terminated, truncated, info = self.env.step(action)
            total += float(reward)
            taken += 1
            if terminated or truncated:
                break
        info = {**info, "env_steps": taken}
        return obs, total, terminated, truncated, info
