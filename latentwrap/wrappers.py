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
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium.core import ActType, ObsType
from gymnasium.vector import VectorEnv, VectorObservationWrapper
from gymnasium.vector.utils import batch_space
from gymnasium.vector.vector_env import ArrayType

from latentwrap.checkpoint.format import Checkpoint
from latentwrap.device import resolve_device
from latentwrap.encoder import LatentEncoder
from latentwrap.validation import check_bool

__all__ = ["LatentObservationWrapper", "LatentObservationVectorWrapper"]


def _ckpt_arg(ckpt: str | os.PathLike | Checkpoint) -> str | Checkpoint:
    # check_env rebuilds the env from its spec: record a path, not a model, when we have one,
    # and as a str so that the spec stays JSON-serialisable (EnvSpec.to_json).
    if isinstance(ckpt, Checkpoint):
        return str(ckpt.path) if ckpt.path is not None else ckpt
    return os.fspath(ckpt)


_ENCODERS_CHECKPOINT = "<the encoder's checkpoint>"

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

    Each observation is checked by :func:`latentwrap.observation.check_observation` (Dict keys
    by name, each entry's shape, real numeric dtypes) and a bad one raises ``ValueError`` or
    ``TypeError`` naming the entry. The latents are float32 whatever torch's default dtype. A
    pickled or deep-copied wrapped env carries only the encoder it uses (see
    :class:`~latentwrap.encoder.LatentEncoder`).

    Raises:
        TypeError: For a ``check_finite`` that is not a bool, or an env that is not a
            ``gymnasium.Env``.
        ValueError: If the env's observation shape, Dict keys or dtype kind differ from the
            checkpoint's (both are named in the message), or for a device this machine lacks.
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
        check_bool("check_finite", check_finite)
        resolve_device(device)  # a bad device fails before the checkpoint is read
        gym.utils.RecordConstructorArgs.__init__(
            self, ckpt=_ckpt_arg(ckpt), encoder=encoder, device=str(device),
            check_finite=check_finite, _disable_deepcopy=True,  # never copy a Checkpoint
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
        return self.encoder(observation, where="LatentObservationWrapper")

    def __getstate__(self) -> dict[str, Any]:
        # The encoder pickles only what it encodes with; a Checkpoint recorded for the env spec
        # would take the whole checkpoint along, so it travels as the encoder's.
        state = dict(self.__dict__)
        saved = state.get("_saved_kwargs", {})
        if saved.get("ckpt") is self.encoder.checkpoint:
            state["_saved_kwargs"] = {**saved, "ckpt": _ENCODERS_CHECKPOINT}
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        saved = state.get("_saved_kwargs", {})
        if saved.get("ckpt") == _ENCODERS_CHECKPOINT:
            self._saved_kwargs = {**saved, "ckpt": self.encoder.checkpoint}


class LatentObservationVectorWrapper(
    VectorObservationWrapper[np.ndarray, ActType, ObsType, ArrayType]
):
    """The vector-env twin of :class:`LatentObservationWrapper`: one forward pass per batch.

    Args:
        env: A ``gymnasium.vector`` env (its default next-step autoreset mode).
        ckpt, encoder, device, check_finite: As for :class:`LatentObservationWrapper`.

    Each batch must hold ``num_envs`` observations (every Dict entry too): a batch of another
    size raises ``ValueError`` rather than being reshaped.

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
        check_bool("check_finite", check_finite)
        resolve_device(device)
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
        return self.encoder(
            observations, batch_size=self.num_envs,
            where=f"LatentObservationVectorWrapper (num_envs={self.num_envs})",
        )
