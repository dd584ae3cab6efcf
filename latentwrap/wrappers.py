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
from gymnasium.vector import VectorEnv, VectorObservationWrapper
from gymnasium.vector.utils import batch_space
from torch import nn

from latentwrap.checkpoint import Checkpoint, load_checkpoint
from latentwrap.envs import resolve_device

__all__ = ["LatentObservationWrapper", "LatentObservationVectorWrapper", "LatentEncoder"]


class LatentEncoder:
    """Turns raw observations into latents with a checkpoint's encoder: checks, flattens, encodes.

    Shared by the wrappers and the MPPI controller, so all encode the same way.

    Calling it on ONE observation with a state (MLP) encoder on the CPU runs the same float32
    math in numpy (``x @ W.T + b`` and ``ELU``; tested to match torch within 1e-5): a torch call
    costs tens of microseconds of dispatch for a single row, and its thread pool can stall for
    milliseconds when the CPU is busy. Batches and :meth:`encode_tensor` always use torch
    (forward hooks on the encoder fire only there).

    Args:
        ckpt: Checkpoint path or loaded :class:`Checkpoint`.
        encoder: ``"online"`` or ``"momentum"`` (the EMA encoder).
        device: ``"auto"`` (CUDA when present), ``"cpu"``, ``"cuda"``...
        check_finite: Raise on NaN/inf observations (the default) instead of encoding them.

    Raises:
        ValueError: For an unknown ``encoder``.
        FileNotFoundError, CheckpointError: For a missing or unreadable checkpoint.

    Example:
        >>> import tempfile, gymnasium as gym
        >>> from latentwrap import WorldModel, save_checkpoint
        >>> env = gym.make("Pendulum-v1")
        >>> model = WorldModel((3,), 1, latent_dim=8, hidden_dims=(16,))
        >>> with tempfile.TemporaryDirectory() as d:
        ...     _ = save_checkpoint(d, model, observation_space=env.observation_space,
        ...                         action_space=env.action_space)
        ...     encode = LatentEncoder(d, device="cpu")
        >>> obs, _ = env.reset(seed=0)
        >>> encode(obs).shape, encode([obs, obs], batched=True).shape
        ((8,), (2, 8))
    """

    def __init__(
        self,
        ckpt: str | os.PathLike | Checkpoint,
        *,
        encoder: str = "online",
        device: str | torch.device = "auto",
        check_finite: bool = True,
    ) -> None:
        if encoder not in ("online", "momentum"):
            raise ValueError(f"encoder must be 'online' or 'momentum', got {encoder!r}")
        self.checkpoint = ckpt if isinstance(ckpt, Checkpoint) else load_checkpoint(ckpt)
        self.device = resolve_device(device)
        self.model = self.checkpoint.model.to(self.device).eval()
        self.spec = self.checkpoint.observation_spec
        self.momentum = encoder == "momentum"
        self.check_finite = check_finite
        self.latent_dim = self.model.latent_dim
        self._numpy_module: nn.Module | None = None
        self._numpy_layers: list[nn.Module] | None = None

    def check_space(self, space: gym.Space) -> None:
        """Raises if an env observation space does not fit the checkpoint."""
        self.spec.check_space(space)

    def __call__(self, obs: Any, *, batched: bool = False) -> np.ndarray:
        """Latent (float32) of one observation, or of a batch with ``batched=True``."""
        flat = self._flatten(obs, batched)
        if not batched:
            z = self._encode_numpy(flat)
            if z is not None:
                return z
        return self._encode_torch(flat, batched).cpu().numpy()

    def encode_tensor(self, obs: Any, *, batched: bool = False) -> torch.Tensor:
        """Like calling the encoder, but returns a tensor on :attr:`device`."""
        return self._encode_torch(self._flatten(obs, batched), batched)

    def _flatten(self, obs: Any, batched: bool) -> np.ndarray:
        flat = self.spec.flatten(obs, batched=batched)
        if self.check_finite and not self.spec.pixels and not np.isfinite(flat).all():
            raise ValueError(
                "observation contains NaN or inf, which would give a meaningless latent; fix the "
                "env, or pass check_finite=False to encode it anyway"
            )
        return flat

    def _encode_torch(self, flat: np.ndarray, batched: bool) -> torch.Tensor:
        if not (flat.flags.writeable and flat.flags.c_contiguous):
            # torch.from_numpy warns on read-only arrays and refuses negative strides.
            flat = np.array(flat, order="C")
        x = torch.from_numpy(flat).to(self.device)
        with torch.inference_mode():
            z = self.model.encode(x if batched else x.unsqueeze(0), momentum=self.momentum)
        return z if batched else z[0]

    def _encode_numpy(self, flat: np.ndarray) -> np.ndarray | None:
        """One observation through a CPU ``Linear``/``ELU`` encoder, in numpy; else ``None``.

        The same float32 math as the torch module (``x @ W.T + b``, ``ELU``), minus torch's
        per-call dispatch and its intra-op thread pool, whose threads wait on each other for a
        tiny product and cost milliseconds on a busy CPU. The weights are read from the module
        at every call (``Tensor.numpy()`` shares memory), so updates and EMA steps are seen.
        """
        module = self.model.momentum_encoder if self.momentum else self.model.encoder
        if module is not self._numpy_module:
            self._numpy_module = module
            layers = list(module.children()) if isinstance(module, nn.Sequential) else []
            ok = bool(layers) and all(isinstance(m, (nn.Linear, nn.ELU)) for m in layers)
            self._numpy_layers = layers if ok else None
        if self._numpy_layers is None or flat.dtype != np.float32:
            return None
        h = flat
        with np.errstate(all="ignore"):  # inf/NaN propagate silently, as in torch
            for layer in self._numpy_layers:
                if isinstance(layer, nn.ELU):
                    # max(h, 0) + alpha * expm1(min(h, 0)), in place: ELU, bit for bit.
                    h = h.copy() if h is flat else h  # never write into the caller's array
                    neg = np.minimum(h, 0)
                    np.expm1(neg, out=neg)
                    if layer.alpha != 1.0:
                        neg *= layer.alpha
                    np.maximum(h, 0, out=h)
                    h += neg
                    continue
                weight = layer.weight
                if weight.device.type != "cpu" or weight.dtype != torch.float32:
                    return None
                h = h @ weight.detach().numpy().T
                if layer.bias is not None:
                    h += layer.bias.detach().numpy()
        return h


def _ckpt_arg(ckpt: str | os.PathLike | Checkpoint) -> str | Checkpoint:
    # check_env rebuilds the env from its spec: record a path, not a model, when we have one,
    # and as a str so that the spec stays JSON-serialisable (EnvSpec.to_json).
    if isinstance(ckpt, Checkpoint):
        return str(ckpt.path) if ckpt.path is not None else ckpt
    return os.fspath(ckpt)


class LatentObservationWrapper(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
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
        env: gym.Env,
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

    def observation(self, observation: Any) -> np.ndarray:
        """The latent of one raw observation."""
        return self.encoder(observation)


class LatentObservationVectorWrapper(VectorObservationWrapper):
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

    def observations(self, observations: Any) -> np.ndarray:
        """Latents ``(num_envs, latent_dim)`` of a batch of raw observations."""
        return self.encoder(observations, batched=True)
