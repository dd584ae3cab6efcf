"""The action repeat latentwrap trains with: Gymnasium's ``RepeatAction`` that counts env steps.

A checkpoint trained at action repeat ``k`` acts once per ``k`` env steps. The pipeline counts
its budget in env steps, and an episode that ends inside a repeat takes fewer than ``k``, so
:class:`CountedRepeatAction` reports the number it took in ``info["env_steps"]``; everything else
is :class:`gymnasium.wrappers.RepeatAction`.

Example:
    >>> import gymnasium as gym
    >>> env = CountedRepeatAction(gym.make("Pendulum-v1"), num_repeats=2)
    >>> _ = env.reset(seed=0)
    >>> _, _, _, _, info = env.step(env.action_space.sample())
    >>> info["env_steps"]
    2
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
from gymnasium.core import ActType, ObsType
from gymnasium.wrappers import RepeatAction

from latentwrap.validation import check_box_actions, check_int

__all__ = ["CountedRepeatAction"]


class CountedRepeatAction(RepeatAction[ObsType, ActType]):
    """Repeats each action ``num_repeats`` times, summing rewards, and counts the env steps.

    The episode may end inside a repeat; the loop then stops early and ``info["env_steps"]``
    says how many env steps the action really took.

    Args:
        env: Env with a bounded ``Box`` action space.
        num_repeats: Env steps per agent step (>= 1).

    Raises:
        TypeError: If the action space is not a ``Box``, or ``num_repeats`` is not an integer.
        ValueError: If ``num_repeats < 1`` or the action bounds are not finite.

    Example:
        >>> env = CountedRepeatAction(gym.make("Pendulum-v1"), num_repeats=3)
        >>> _ = env.reset(seed=0)
        >>> env.step(env.action_space.sample())[4]["env_steps"]
        3
    """

    def __init__(self, env: gym.Env[ObsType, ActType], num_repeats: int) -> None:
        check_box_actions(env.action_space, "CountedRepeatAction")
        num_repeats = check_int("num_repeats", num_repeats, minimum=1,
                                expected="an integer >= 1")
        super().__init__(env, num_repeats)

    @property
    def repeat(self) -> int:
        """Env steps per agent step (``num_repeats``)."""
        return self.num_repeats

    def step(self, action: ActType) -> tuple[ObsType, SupportsFloat, bool, bool, dict[str, Any]]:
        """Steps ``num_repeats`` times (fewer if the episode ends); ``info["env_steps"]`` says how
        many were taken."""
        total, taken = 0.0, 0
        while True:
            obs, reward, terminated, truncated, info = self.env.step(action)
            total += float(reward)
            taken += 1
            if terminated or truncated or taken == self.num_repeats:
                return obs, total, terminated, truncated, {**info, "env_steps": taken}
