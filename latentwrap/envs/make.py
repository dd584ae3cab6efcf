"""Building envs as a checkpoint was trained on them: the id, the action repeat, pixel
observations, and the rebuild-from-checkpoint path that users and the pipeline share.

Observation specs live in :mod:`latentwrap.observation`, the action repeat in
:mod:`latentwrap.envs.action_repeat`, pixel wrappers in :mod:`latentwrap.envs.pixels`; this module
puts them together.

Example:
    >>> env = make_env("Pendulum-v1", action_repeat=2)
    >>> type(env).__name__, env.repeat
    ('CountedRepeatAction', 2)
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import gymnasium as gym

from latentwrap.checkpoint.format import Checkpoint, load_checkpoint
from latentwrap.envs.action_repeat import CountedRepeatAction
from latentwrap.envs.dmc import require_dmc
from latentwrap.envs.pixels import make_pixel_env
from latentwrap.envs.rendering import register_dm_control
from latentwrap.validation import check_box_actions, check_int

__all__ = ["make_env", "make_env_from_checkpoint"]


def make_env(
    env_id: str,
    *,
    action_repeat: int = 1,
    pixels: Mapping[str, Any] | None = None,
    **kwargs: Any,
) -> gym.Env:
    """Builds ``env_id`` with the observation handling and action repeat latentwrap trains with.

    ``dm_control/<domain>-<task>-v0`` ids are registered through shimmy on demand; they need
    the ``dmc`` extra (``pip install 'latentwrap[dmc]'``; on Python 3.13 the uv command that
    :func:`latentwrap.envs.dmc.dmc_install_command` gives).

    Args:
        env_id: Any registered Gymnasium id with a Box action space.
        action_repeat: Env steps per agent step.
        pixels: Pixel settings (``frame_stack``, ``size``, ``camera_id``), or ``None`` for states.
        **kwargs: Passed to ``gymnasium.make``.

    Raises:
        TypeError: For a non-Box action space.
        ModuleNotFoundError: For a ``dm_control/`` id without the ``dmc`` extra installed.

    Example:
        >>> env = make_env("Pendulum-v1", action_repeat=2)
        >>> env.observation_space.shape
        (3,)
    """
    require_dmc(env_id)  # before any rendering set-up, which would probe dm_control
    register_dm_control(env_id)
    action_repeat = check_int("action_repeat", action_repeat, minimum=1,
                              expected="an integer >= 1")
    if pixels:
        # the repeat goes under the pixel wrappers: one render per agent step, and stacked
        # frames one agent step apart, as the replay buffer stacks them
        return make_pixel_env(env_id, action_repeat=action_repeat, **pixels, **kwargs)
    env = gym.make(env_id, **kwargs)
    try:
        check_box_actions(env.action_space, f"env {env_id!r}")
    except (TypeError, ValueError):
        env.close()
        raise
    if action_repeat != 1:
        env = CountedRepeatAction(env, action_repeat)
    return env


def make_env_from_checkpoint(ckpt: str | os.PathLike | Checkpoint, **kwargs: Any) -> gym.Env:
    """Rebuilds the env a checkpoint was trained on: id, action repeat, observation handling.

    Args:
        ckpt: A checkpoint path or a loaded :class:`latentwrap.checkpoint.Checkpoint`.
        **kwargs: Extra ``gymnasium.make`` arguments (e.g. ``render_mode``).

    Raises:
        ValueError: If the checkpoint records no env id.
    """
    ckpt = ckpt if isinstance(ckpt, Checkpoint) else load_checkpoint(ckpt)
    env_cfg = ckpt.config["env"]
    if not env_cfg.get("id"):
        raise ValueError("this checkpoint records no env id; build the env yourself")
    merged = {**env_cfg.get("kwargs", {}), **kwargs}
    return make_env(
        env_cfg["id"], action_repeat=int(env_cfg.get("action_repeat", 1)),
        pixels=ckpt.config.get("pixels") or None, **merged,
    )

