"""Observation wrappers that replace raw observations by the checkpoint's latent.

Example:
    >>> import tempfile, gymnasium as gym
    >>> from latentwrap import LatentObservationWrapper, WorldModel, save_checkpoint
    >>> env = gym.make("Pendulum-v1")
    >>> model = WorldModel((3,), 1, latent_dim=8, hidden_dims=(16,))
    >>> with tempfile.TemporaryDirectory() as d:
    ...     _ = save_checkpoint(d, model, observation_space=env.observation_space,
    ...                         action_space=env.action_space, env_id="Pendulum-v1")
    ...     wrapped = LatentObservationWrapper(env, d)
    >>> obs, info = wrapped.reset(seed=0)
    >>> obs.shape, obs.dtype
    ((8,), dtype('float32'))
"""

from __future__ import annotations

import os

import gymnasium as gym
import numpy as np
import torch
from gymnasium.core import ActType, ObsType
from gymnasium.vector import VectorEnv, VectorObservationWrapper
from gymnasium.vector.utils import batch_space
from gymnasium.vector.vector_env import ArrayType

from latentwrap.checkpoint import Checkpoint
from latentwrap.encoder import LatentEncoder

__all__ = ["LatentObservationWrapper", "LatentObservationVectorWrapper"]


def _ckpt_arg(ckpt: str | os.PathLike | Checkpoint) -> str | Checkpoint:
    # check_env rebuilds the env from its spec: record a path, not a model, when we have one,
    # and as a str so that the spec stays JSON-serialisable (EnvSpec.to_json).
    if isinstance(ckpt, Checkpoint):
        return str(ckpt.path) if ckpt.path is not None else ckpt
    return os.fspath(ckpt)


class LatentObservationWrapper(
    gym.ObservationWrapper[np.ndarray, ActType, ObsType], gym.utils.RecordConstructorArgs
):
    """Replaces each observation by its TCRL latent, ``Box(-inf, inf, (latent_dim,), float32)``.

    Dict observations are flattened in the key order recorded in the checkpoint, whatever order
    the env lists its keys in. Encoding runs without gradients, in eval mode. Build the env as the
    model was trained (same action repeat) with :func:`latentwrap.make_env_from_checkpoint`.

    Args:
        env: The env whose observations to encode.
        ckpt: Checkpoint path (directory or ``.safetensors`` file) or a loaded
            :class:`~latentwrap.checkpoint.Checkpoint`.
        encoder: ``"online"`` (default) or ``"momentum"`` (the EMA encoder).
        device: ``"auto"`` picks CUDA when present.
        check_finite: By default a NaN/inf observation raises ``ValueError``; ``False`` encodes it.

    Raises:
        ValueError: If the env's observation shape, Dict keys or dtype kind differ from the
            checkpoint's (both are named in the message).
        FileNotFoundError, CheckpointError: For a missing or unreadable checkpoint.
    """

    def __init__(
        self,
        env: gym.Env[ObsType, ActType],
        ckpt: str | os.PathLike | Checkpoint,
        *,
        encoder: str = "online",
        device: str | torch.device = "auto",
        check_finite: bool = True,
    ) -> None:
        if not isinstance(env, gym.Env):
            raise TypeError(
                f"LatentObservationWrapper needs a gymnasium.Env, got {type(env).__name__}; use "
                "LatentObservationVectorWrapper for a gymnasium.vector env"
            )
        gym.utils.RecordConstructorArgs.__init__(
            self, ckpt=_ckpt_arg(ckpt), encoder=encoder, device=str(device),
            check_finite=check_finite,
        )
        gym.ObservationWrapper.__init__(self, env)
        self.encoder = LatentEncoder(ckpt, encoder=encoder, device=device,
                                     check_finite=check_finite)
        self.encoder.check_space(env.observation_space)
        self.observation_space = gym.spaces.Box(
            -np.inf, np.inf, (self.encoder.latent_dim,), np.float32
        )

    @property
    def checkpoint(self) -> Checkpoint:
        """The loaded checkpoint."""
        return self.encoder.checkpoint

    def observation(self, observation: ObsType) -> np.ndarray:
        """The latent of one raw observation."""
        return self.encoder(observation)


class LatentObservationVectorWrapper(
    VectorObservationWrapper[np.ndarray, ActType, ObsType, ArrayType]
):
    """The vector-env twin of :class:`LatentObservationWrapper`: one forward pass per batch.

    Args:
        env: A ``gymnasium.vector`` env (its default next-step autoreset mode).
        ckpt, encoder, device, check_finite: As for :class:`LatentObservationWrapper`.

    Example:
        >>> import tempfile, gymnasium as gym
        >>> from latentwrap import WorldModel, save_checkpoint
        >>> envs = gym.make_vec("Pendulum-v1", num_envs=3)
        >>> model = WorldModel((3,), 1, latent_dim=8, hidden_dims=(16,))
        >>> with tempfile.TemporaryDirectory() as d:
        ...     _ = save_checkpoint(d, model, observation_space=envs.single_observation_space,
        ...                         action_space=envs.single_action_space)
        ...     wrapped = LatentObservationVectorWrapper(envs, d)
        >>> obs, _ = wrapped.reset(seed=0)
        >>> obs.shape
        (3, 8)
    """

    def __init__(
        self,
        env: VectorEnv,
        ckpt: str | os.PathLike | Checkpoint,
        *,
        encoder: str = "online",
        device: str | torch.device = "auto",
        check_finite: bool = True,
    ) -> None:
        if not isinstance(env, VectorEnv):
            raise TypeError(
                f"LatentObservationVectorWrapper needs a gymnasium.vector.VectorEnv, got "
                f"{type(env).__name__}; use LatentObservationWrapper for a single env"
            )
        super().__init__(env)
        self.encoder = LatentEncoder(ckpt, encoder=encoder, device=device,
                                     check_finite=check_finite)
        self.encoder.check_space(env.single_observation_space)
        self.single_observation_space = gym.spaces.Box(
            -np.inf, np.inf, (self.encoder.latent_dim,), np.float32
        )
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)

    def observations(self, observations: ObsType) -> np.ndarray:
        """Latents ``(num_envs, latent_dim)`` of a batch of raw observations."""
        return self.encoder(observations, batched=True)
