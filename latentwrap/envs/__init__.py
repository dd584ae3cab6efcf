"""Envs built as a checkpoint was trained on them: id, action repeat, pixels, the DMC extra.

:func:`make_env_from_checkpoint` rebuilds the env a checkpoint records, and :func:`make_env`
builds one by id (:mod:`~latentwrap.envs.make`); on the way it applies the action repeat
(:mod:`~latentwrap.envs.action_repeat`), renders, resizes and stacks frames for pixel
checkpoints (:mod:`~latentwrap.envs.pixels`, with the headless GL set-up in
:mod:`~latentwrap.envs.rendering`), and registers ``dm_control/...`` ids through shimmy when the
``dmc`` extra is installed (:mod:`~latentwrap.envs.dmc`).

Example:
    >>> from latentwrap.envs import make_env
    >>> env = make_env("Pendulum-v1", action_repeat=2)
    >>> env.unwrapped.spec.id, env.repeat
    ('Pendulum-v1', 2)
"""

from latentwrap.envs.action_repeat import CountedRepeatAction
from latentwrap.envs.dmc import DMC_PREFIX
from latentwrap.envs.make import make_env, make_env_from_checkpoint
from latentwrap.envs.pixels import ConcatFrameStack, ResizedRenderObservation, make_pixel_env

__all__ = ["DMC_PREFIX", "ConcatFrameStack", "CountedRepeatAction", "ResizedRenderObservation",
           "make_env", "make_env_from_checkpoint", "make_pixel_env"]
