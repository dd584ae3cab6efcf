"""Stable-Baselines3 integration: the checkpoint's encoder inside an SB3 policy, or over a VecEnv.

Two ways to give an SB3 agent TCRL latents (this module is the ``sb3`` extra; nothing else in
latentwrap imports it):

- :class:`LatentFeaturesExtractor`: the encoder becomes the policy's features extractor, so the
  agent sees raw observations (its replay buffer stores them) and the encoder can be fine-tuned
  by the agent's losses (``fine_tune=True``) or kept frozen (the default);
- :class:`LatentVecEnvWrapper`: a ``VecEnv`` wrapper that encodes every batch of observations in
  one forward pass, the SB3 twin of :class:`latentwrap.LatentObservationVectorWrapper`; the
  agent only ever sees latents.

Example:
    >>> import tempfile, gymnasium as gym
    >>> from stable_baselines3 import SAC
    >>> from latentwrap import WorldModel, save_checkpoint
    >>> env = gym.make("Pendulum-v1")
    >>> model = WorldModel((3,), 1, latent_dim=8, hidden_dims=(16,))
    >>> with tempfile.TemporaryDirectory() as d:
    ...     _ = save_checkpoint(d, model, observation_space=env.observation_space,
    ...                         action_space=env.action_space)
    ...     agent = SAC("MlpPolicy", env, policy_kwargs=latent_policy_kwargs(d))
    >>> agent.actor.features_extractor.features_dim
    8
"""

from __future__ import annotations

import copy
import os
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn
from torch import nn

from latentwrap.checkpoint.format import Checkpoint, load_checkpoint
from latentwrap.device import resolve_device
from latentwrap.encoder import LatentEncoder
from latentwrap.observation.spec import (
    ObservationSpec,
    ScalarEntriesAsVectors,
    check_observation,
    check_observation_layout,
)
from latentwrap.validation import check_bool

__all__ = [
    "LatentFeaturesExtractor",
    "LatentVecEnvWrapper",
    "ScalarEntriesAsVectors",
    "latent_policy_kwargs",
]

_ENCODERS = ("online", "momentum")


def _load(ckpt: Any, who: str) -> Checkpoint:
    if isinstance(ckpt, Checkpoint):
        return ckpt
    if not isinstance(ckpt, (str, os.PathLike)):
        raise TypeError(
            f"{who} needs ckpt as a checkpoint path or a latentwrap Checkpoint, got "
            f"{type(ckpt).__name__}"
        )
    return load_checkpoint(ckpt)


def _check_encoder(encoder: Any) -> None:
    if encoder not in _ENCODERS:
        raise ValueError(f"encoder must be 'online' or 'momentum', got {encoder!r}")


def _freeze_(module: nn.Module) -> None:
    """Turns every parameter of ``module`` into a buffer of the same name, in place.

    A frozen parameter (``requires_grad=False``) is still in ``parameters()``, and SAC's Polyak
    update of its target critic (``target = (1 - tau) * target + tau * online``) rewrites every
    parameter at each update: between two equal copies it changes nothing in exact arithmetic,
    but float rounding moves about 5% of the weights by up to ~2e-6 within 200 updates. Buffers
    are outside ``parameters()`` (no optimizer, no Polyak update reaches them) yet still in the
    ``state_dict`` (saved and loaded with the policy) and moved by ``.to(device)``.
    """
    for sub in module.modules():
        for name, param in list(sub.named_parameters(recurse=False)):
            delattr(sub, name)
            sub.register_buffer(name, param.detach().clone())


class LatentFeaturesExtractor(BaseFeaturesExtractor):
    """An SB3 features extractor that is a TCRL checkpoint's (online or momentum) encoder.

    Use it through ``policy_kwargs`` (or :func:`latent_policy_kwargs`)::

        policy_kwargs = dict(features_extractor_class=LatentFeaturesExtractor,
                             features_extractor_kwargs=dict(ckpt="runs/x", fine_tune=False))
        SAC("MlpPolicy", env, policy_kwargs=policy_kwargs)

    ``env`` is the raw env the checkpoint was trained on (build it with
    :func:`latentwrap.make_env_from_checkpoint` for the same action repeat). SB3 refuses
    ``"MlpPolicy"`` for a ``Dict`` observation space (DMC envs): pass ``"MultiInputPolicy"`` there;
    with this extractor both policies are the same network. A Dict space with scalar entries
    (walker's ``height``) also needs :class:`ScalarEntriesAsVectors` for SB3's replay buffer. SB3
    hands a ``Dict`` observation over as a dict of ``(B, ...)`` tensors; they are flattened with
    torch in the key order recorded in the checkpoint (scalar entries become one feature), exactly
    as :class:`latentwrap.encoder.LatentEncoder` flattens them.

    Frozen (``fine_tune=False``, the default): the encoder's weights are buffers, not parameters
    (``requires_grad`` is False and ``parameters()`` holds none of them), and the encoder runs
    without autograd. No optimizer step and no Polyak update of a target network can change them:
    ``SAC.learn`` leaves them bit-identical (a frozen *parameter* would not be: SAC's target-critic
    Polyak update rewrites it and float rounding moves it).

    Fine-tuned (``fine_tune=True``): the encoder's weights are trainable parameters (also those of
    the momentum encoder, which the checkpoint stores frozen). What trains them depends on SB3:
    SAC/TD3 default to ``share_features_extractor=False``, so the actor, the critic and the target
    critic each build their own copy from the checkpoint: the actor loss trains the actor's, the
    critic loss the critic's, and the target's follows the critic's by Polyak averaging; the actor
    and critic encoders then drift apart. With ``share_features_extractor=True`` SAC keeps one
    copy and trains it with the actor loss only (the critic reads it without gradients).

    Pixel checkpoints take raw 0-255 frames: SB3 divides image observations by 255 unless the
    policy has ``normalize_images=False``, which :func:`latent_policy_kwargs` sets for them.

    Args:
        observation_space: The env's observation space (SB3 passes it).
        ckpt: Checkpoint path (directory or ``.safetensors`` file) or a loaded
            :class:`~latentwrap.checkpoint.Checkpoint`. Prefer a path: SB3 pickles the
            ``features_extractor_kwargs`` when it saves an agent, and rebuilds the extractor from
            them when it loads one (the weights then come from the saved agent).
        fine_tune: Train the encoder with the agent's losses.
        encoder: ``"online"`` (default) or ``"momentum"`` (the EMA encoder).

    Raises:
        TypeError: For a ``ckpt`` or ``fine_tune`` of the wrong type, or an observation space of
            the wrong kind (Box where the checkpoint expects a Dict, or the reverse).
        ValueError: For an unknown ``encoder``, or an observation space whose shape, Dict keys or
            dtype kind differ from the checkpoint's (both are named).
        FileNotFoundError, CheckpointError: For a missing or unreadable checkpoint.

    Example:
        >>> import tempfile, gymnasium as gym, torch
        >>> from latentwrap import WorldModel, save_checkpoint
        >>> env = gym.make("Pendulum-v1")
        >>> model = WorldModel((3,), 1, latent_dim=8, hidden_dims=(16,))
        >>> with tempfile.TemporaryDirectory() as d:
        ...     _ = save_checkpoint(d, model, observation_space=env.observation_space,
        ...                         action_space=env.action_space)
        ...     extractor = LatentFeaturesExtractor(env.observation_space, d)
        >>> tuple(extractor(torch.zeros(4, 3)).shape), len(list(extractor.parameters()))
        ((4, 8), 0)
    """

    def __init__(
        self,
        observation_space: gym.Space,
        ckpt: str | os.PathLike | Checkpoint,
        *,
        fine_tune: bool = False,
        encoder: str = "online",
    ) -> None:
        fine_tune = check_bool("fine_tune", fine_tune)
        _check_encoder(encoder)
        checkpoint = _load(ckpt, "LatentFeaturesExtractor")
        spec = checkpoint.observation_spec
        try:
            spec.check_space(observation_space)
        except (TypeError, ValueError) as exc:
            raise type(exc)(f"LatentFeaturesExtractor: {exc}") from None
        model = checkpoint.model
        super().__init__(observation_space, features_dim=model.latent_dim)
        self.spec: ObservationSpec = spec
        self.fine_tune = fine_tune
        self.encoder_name = encoder
        source = model.momentum_encoder if encoder == "momentum" else model.encoder
        # Every extractor owns its copy: SAC builds one each for actor, critic and target.
        self.encoder = copy.deepcopy(source).float().train(fine_tune)
        if fine_tune:
            self.encoder.requires_grad_(True)
        else:
            _freeze_(self.encoder)

    def flatten(self, observations: torch.Tensor | Mapping[str, torch.Tensor]) -> torch.Tensor:
        """The model input ``(B, *obs_shape)`` of a batch as SB3 preprocessed it.

        Dict entries are concatenated in the checkpoint's key order, each flattened to
        ``(B, -1)``; state inputs are cast to float32, pixel frames are kept as given. The batch
        is checked first by :func:`latentwrap.observation.check_observation_layout` (Dict keys,
        each entry's shape and batch size, real numeric dtypes).

        Raises:
            TypeError, ValueError: For a batch that does not fit the checkpoint, naming the entry.
        """
        batch = check_observation_layout(self.spec, observations, batch="any",
                                         where="LatentFeaturesExtractor")
        keys = self.spec.keys
        if keys is None:
            x = observations
            return x if self.spec.pixels else x.float()
        parts = [observations[k] for k in keys]
        return torch.cat([p.reshape(batch, -1).float() for p in parts], dim=1)

    def forward(self, observations: torch.Tensor | Mapping[str, torch.Tensor]) -> torch.Tensor:
        """Latents ``(B, latent_dim)`` of a batch of (SB3-preprocessed) observations."""
        x = self.flatten(observations)
        if self.fine_tune:
            return self.encoder(x)
        with torch.no_grad():
            return self.encoder(x)


def latent_policy_kwargs(
    ckpt: str | os.PathLike | Checkpoint, fine_tune: bool = False, *, encoder: str = "online"
) -> dict[str, Any]:
    """``policy_kwargs`` that put a checkpoint's encoder into an SB3 policy.

    Merge in other policy settings as usual, e.g.
    ``{**latent_policy_kwargs("runs/x"), "net_arch": [256, 256]}``. Use ``"MultiInputPolicy"``
    for a Dict observation space (SB3 refuses ``"MlpPolicy"`` there).

    Args:
        ckpt: Checkpoint path or loaded :class:`~latentwrap.checkpoint.Checkpoint` (a path is
            recorded as a ``str``, so a saved agent's kwargs stay small and portable).
        fine_tune: Train the encoder with the agent's losses (see
            :class:`LatentFeaturesExtractor` for what SAC then trains).
        encoder: ``"online"`` or ``"momentum"``.

    Returns:
        ``{"features_extractor_class": LatentFeaturesExtractor, "features_extractor_kwargs":
        {...}}``, plus ``"normalize_images": False`` for a pixel checkpoint (its encoder takes
        0-255 frames).

    Raises:
        TypeError, ValueError, FileNotFoundError, CheckpointError: As for the extractor.

    Example:
        >>> import tempfile, gymnasium as gym
        >>> from latentwrap import WorldModel, save_checkpoint
        >>> env = gym.make("Pendulum-v1")
        >>> with tempfile.TemporaryDirectory() as d:
        ...     _ = save_checkpoint(d, WorldModel((3,), 1, latent_dim=8, hidden_dims=(16,)),
        ...                         observation_space=env.observation_space,
        ...                         action_space=env.action_space)
        ...     kwargs = latent_policy_kwargs(d, fine_tune=True)
        >>> kwargs["features_extractor_kwargs"]["fine_tune"]
        True
    """
    fine_tune = check_bool("fine_tune", fine_tune)
    _check_encoder(encoder)
    checkpoint = _load(ckpt, "latent_policy_kwargs")  # fail here, not inside SB3
    recorded: str | Checkpoint = ckpt if isinstance(ckpt, Checkpoint) else os.fspath(ckpt)
    kwargs: dict[str, Any] = {
        "features_extractor_class": LatentFeaturesExtractor,
        "features_extractor_kwargs": {"ckpt": recorded, "fine_tune": fine_tune,
                                      "encoder": encoder},
    }
    if checkpoint.observation_spec.pixels:
        kwargs["normalize_images"] = False
    return kwargs


class LatentVecEnvWrapper(VecEnvWrapper):
    """An SB3 ``VecEnv`` wrapper whose observations are the checkpoint's latents.

    Each ``reset()`` and ``step_wait()`` encodes the whole batch in ONE forward pass, together
    with the ``infos[i]["terminal_observation"]`` of the envs whose episode just ended (SB3 VecEnvs
    reset a finished env at once and keep the last observation there; the wrapper replaces it by
    its latent, as ``VecNormalize`` normalises it), so an off-policy agent bootstraps truncated
    episodes from the right latent. Dict observations are flattened in the checkpoint's key order.
    Encoding runs without gradients, in eval mode.

    Args:
        venv: The SB3 VecEnv to wrap (e.g. a ``DummyVecEnv`` of
            :func:`latentwrap.make_env_from_checkpoint`).
        ckpt: Checkpoint path or loaded :class:`~latentwrap.checkpoint.Checkpoint`.
        encoder: ``"online"`` (default) or ``"momentum"``.
        device: ``"auto"`` picks CUDA when present.
        check_finite: By default a NaN/inf observation raises ``ValueError``; ``False`` encodes it.

    Raises:
        TypeError: If ``venv`` is not an SB3 ``VecEnv`` (a ``gymnasium.vector`` env takes
            :class:`latentwrap.LatentObservationVectorWrapper`), or for an observation space of
            the wrong kind.
        ValueError: For an unknown ``encoder``, or an observation space whose shape, Dict keys or
            dtype kind differ from the checkpoint's.
        FileNotFoundError, CheckpointError: For a missing or unreadable checkpoint.

    Example:
        >>> import tempfile, gymnasium as gym
        >>> from stable_baselines3.common.vec_env import DummyVecEnv
        >>> from latentwrap import WorldModel, save_checkpoint
        >>> venv = DummyVecEnv([lambda: gym.make("Pendulum-v1")] * 2)
        >>> model = WorldModel((3,), 1, latent_dim=8, hidden_dims=(16,))
        >>> with tempfile.TemporaryDirectory() as d:
        ...     _ = save_checkpoint(d, model, observation_space=venv.observation_space,
        ...                         action_space=venv.action_space)
        ...     wrapped = LatentVecEnvWrapper(venv, d)
        >>> wrapped.reset().shape, wrapped.observation_space.shape
        ((2, 8), (8,))
    """

    def __init__(
        self,
        venv: VecEnv,
        ckpt: str | os.PathLike | Checkpoint,
        *,
        encoder: str = "online",
        device: str | torch.device = "auto",
        check_finite: bool = True,
    ) -> None:
        if not isinstance(venv, VecEnv):
            hint = ("use latentwrap.LatentObservationVectorWrapper for a gymnasium.vector env"
                    if isinstance(venv, gym.vector.VectorEnv) else
                    "wrap a single env in stable_baselines3.common.vec_env.DummyVecEnv first")
            raise TypeError(
                f"LatentVecEnvWrapper needs a stable_baselines3 VecEnv, got "
                f"{type(venv).__name__}; {hint}"
            )
        _check_encoder(encoder)
        check_bool("check_finite", check_finite)
        resolve_device(device)  # a bad device fails before the checkpoint is read
        self.encoder = LatentEncoder(_load(ckpt, "LatentVecEnvWrapper"), encoder=encoder,
                                     device=device, check_finite=check_finite)
        try:
            self.encoder.check_space(venv.observation_space)
        except (TypeError, ValueError) as exc:
            raise type(exc)(f"LatentVecEnvWrapper: {exc}") from None
        space = gym.spaces.Box(-np.inf, np.inf, (self.encoder.latent_dim,), np.float32)
        super().__init__(venv, observation_space=space)

    @property
    def checkpoint(self) -> Checkpoint:
        """The loaded checkpoint."""
        return self.encoder.checkpoint

    def reset(self) -> np.ndarray:
        """Resets every env; returns the latents ``(num_envs, latent_dim)``."""
        return self.encoder(self.venv.reset(), batch_size=self.num_envs,
                            where=self._where)

    def step_wait(self) -> VecEnvStepReturn:
        """Steps every env; latents for the observations and every ``terminal_observation``."""
        obs, rewards, dones, infos = self.venv.step_wait()
        ended = [i for i, info in enumerate(infos) if "terminal_observation" in info]
        latents = self.encoder(self._batch(obs, [infos[i]["terminal_observation"]
                                                 for i in ended]),
                               batch_size=self.num_envs + len(ended), where=self._where)
        n = self.num_envs
        for row, i in enumerate(ended, start=n):
            infos[i]["terminal_observation"] = latents[row]
        return latents[:n], rewards, dones, infos

    @property
    def _where(self) -> str:
        return f"LatentVecEnvWrapper (num_envs={self.num_envs})"

    def _batch(self, obs: VecEnvObs, extra: list[Any]) -> Any:
        """The batch observations followed by ``extra`` single observations, as one batch."""
        if not extra:
            return obs
        for e in extra:  # each one named, before numpy stacks them
            check_observation(self.encoder.spec, e, where=f"{self._where} terminal_observation")
        if isinstance(obs, Mapping):
            keys = self.encoder.spec.keys or tuple(obs)
            return {k: np.concatenate([np.asarray(obs[k]),
                                       np.stack([np.asarray(e[k]) for e in extra])])
                    for k in keys}
        return np.concatenate([np.asarray(obs), np.stack([np.asarray(e) for e in extra])])
