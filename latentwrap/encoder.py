"""Raw observations to latents with a checkpoint's encoder: checked, flattened, encoded.

One encoder object serves the observation wrappers, the MPPI controller and the SB3 integration,
so all of them encode the same way.

Example:
    >>> import tempfile, gymnasium as gym
    >>> from latentwrap import WorldModel, save_checkpoint
    >>> env = gym.make("Pendulum-v1")
    >>> with tempfile.TemporaryDirectory() as d:
    ...     _ = save_checkpoint(d, WorldModel((3,), 1, latent_dim=4, hidden_dims=(8,)),
    ...                         observation_space=env.observation_space,
    ...                         action_space=env.action_space)
    ...     encode = LatentEncoder(d, device="cpu")
    >>> encode(env.reset(seed=0)[0]).dtype
    dtype('float32')
"""

from __future__ import annotations

import os
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from latentwrap.checkpoint.format import Checkpoint, load_checkpoint
from latentwrap.device import resolve_device
from latentwrap.layers import NumpyMLP
from latentwrap.model import WorldModel
from latentwrap.observation.spec import check_observation
from latentwrap.validation import check_bool

__all__ = ["LatentEncoder"]


class LatentEncoder:
    """Turns raw observations into latents with a checkpoint's encoder: checks, flattens, encodes.

    Shared by the wrappers and the MPPI controller, so all encode the same way.

    Calling it on ONE observation with a state (MLP) encoder on the CPU runs the same float32
    math in numpy (``x @ W.T + b`` and ``ELU``; tested to match torch within 1e-5): a torch call
    costs tens of microseconds of dispatch for a single row, and its thread pool can stall for
    milliseconds when the CPU is busy. Batches and :meth:`encode_tensor` always use torch
    (forward hooks on the encoder fire only there).

    Every observation is checked by :func:`latentwrap.observation.check_observation` (Dict keys,
    each entry's shape, real numeric dtypes, the batch size) before it is encoded. The latents
    are float32 whatever torch's default dtype.

    A pickled or deep-copied encoder (and so a wrapped env) carries only the config and the
    weights of the encoder it uses, not the rest of the checkpoint (dynamics, reward head, actor,
    critic): once unpickled it encodes as before, and its ``checkpoint.model`` keeps the other
    modules on torch's ``meta`` device (using them raises); load the checkpoint again for them.

    Args:
        ckpt: Checkpoint path or loaded :class:`Checkpoint`.
        encoder: ``"online"`` or ``"momentum"`` (the EMA encoder).
        device: ``"auto"`` (CUDA when present), ``"cpu"``, ``"cuda"``... (checked first, by
            :func:`latentwrap.device.resolve_device`).
        check_finite: Raise on NaN/inf observations (the default) instead of encoding them.

    Raises:
        TypeError: For a ``check_finite`` that is not a bool, or a ``device`` of the wrong type.
        ValueError: For an unknown ``encoder``, or a device this machine lacks.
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
        self.check_finite = check_bool("check_finite", check_finite)
        self.device = resolve_device(device)  # before the load: a bad device fails at once
        self.checkpoint = ckpt if isinstance(ckpt, Checkpoint) else load_checkpoint(ckpt)
        self.model = self.checkpoint.model.to(self.device).eval()
        self.spec = self.checkpoint.observation_spec
        self.momentum = encoder == "momentum"
        self.latent_dim = self.model.latent_dim
        self._reset_numpy_plan()

    def _reset_numpy_plan(self) -> None:
        self._numpy_mlp: NumpyMLP | None = None

    def check_space(self, space: gym.Space) -> None:
        """Raises if an env observation space does not fit the checkpoint."""
        self.spec.check_space(space)

    def __call__(self, obs: Any, *, batched: bool = False, batch_size: int | None = None,
                 where: str = "LatentEncoder") -> np.ndarray:
        """Latent (float32) of one observation, or of a batch with ``batched=True``.

        Args:
            obs: One raw observation, or a batch of them.
            batched: ``obs`` is a batch (of any size unless ``batch_size`` is given).
            batch_size: The number of observations the batch must hold (implies ``batched``).
            where: Who encodes, named first in every error message.

        Raises:
            TypeError, ValueError: As :func:`~latentwrap.observation.check_observation`, and a
                ``ValueError`` naming the entry for a NaN/inf value (with ``check_finite``).
        """
        batched = batched or batch_size is not None
        flat = self._flatten(obs, batched, batch_size, where)
        if not batched:
            z = self._encode_numpy(flat)
            if z is not None:
                return z
        return self._encode_torch(flat, batched).cpu().numpy()

    def encode_tensor(self, obs: Any, *, batched: bool = False, batch_size: int | None = None,
                      where: str = "LatentEncoder") -> torch.Tensor:
        """Like calling the encoder, but returns a tensor on :attr:`device`."""
        batched = batched or batch_size is not None
        return self._encode_torch(self._flatten(obs, batched, batch_size, where), batched)

    def _flatten(self, obs: Any, batched: bool, batch_size: int | None, where: str
                 ) -> np.ndarray:
        batch = batch_size if batch_size is not None else ("any" if batched else None)
        flat = check_observation(self.spec, obs, batch=batch, where=where)
        if self.check_finite and not self.spec.pixels and not np.isfinite(flat).all():
            column = int(np.flatnonzero(~np.isfinite(flat)).min() % self.spec.shape[-1])
            entry = _entry_of(self.spec.key_shapes, self.spec.keys, column)
            what = "observation" if entry is None else f"observation entry {entry!r}"
            # the planner has no check_finite switch: a NaN state cannot be planned from
            hint = "" if where == "MPPIController" else (
                ", or pass check_finite=False to encode it anyway")
            raise ValueError(
                f"{where}: {what} contains NaN or inf (or a value beyond float32's range), "
                f"which would give a meaningless latent; fix the env{hint}"
            )
        return flat

    def _encode_torch(self, flat: np.ndarray, batched: bool) -> torch.Tensor:
        if not (flat.flags.writeable and flat.flags.c_contiguous):
            # torch.from_numpy warns on read-only arrays and refuses negative strides.
            flat = np.array(flat, order="C")
        x = torch.from_numpy(flat).to(self.device)
        module = self.model.momentum_encoder if self.momentum else self.model.encoder
        weight = next(module.parameters(), None)
        if weight is not None and not self.spec.pixels and x.dtype != weight.dtype:
            x = x.to(weight.dtype)  # a model built under another default dtype
        with torch.inference_mode():
            z = self.model.encode(x if batched else x.unsqueeze(0), momentum=self.momentum)
        z = z.float()  # the declared space is float32, whatever torch's default dtype
        return z if batched else z[0]

    # Pickling: only the encoder in use travels.

    def __getstate__(self) -> dict[str, Any]:
        state = {k: v for k, v in self.__dict__.items()
                 if k not in ("checkpoint", "model") and not k.startswith("_numpy")}
        module = self.model.momentum_encoder if self.momentum else self.model.encoder
        state["_encoder_state"] = {k: v.detach().cpu() for k, v in module.state_dict().items()}
        state["_config"] = self.checkpoint.config
        state["_path"] = self.checkpoint.path
        state["device"] = str(self.device)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        weights, config, path = (state.pop(k) for k in ("_encoder_state", "_config", "_path"))
        self.__dict__.update(state)
        self.device = resolve_device(state["device"])
        with torch.device("meta"):  # no memory, no draw from torch's global RNG
            model = WorldModel(**config["model"])
        name = "momentum_encoder" if self.momentum else "encoder"
        module = getattr(model, name).to_empty(device="cpu")
        module.load_state_dict(weights)
        setattr(model, name, module.to(self.device))
        self.model = model.eval()
        self.checkpoint = Checkpoint(model=model, config=config, tensors={}, path=path)
        self._reset_numpy_plan()

    def _encode_numpy(self, flat: np.ndarray) -> np.ndarray | None:
        """One observation through a CPU ``Linear``/``ELU`` encoder, in numpy; else ``None``.

        The same float32 math as the torch module (:class:`latentwrap.layers.NumpyMLP`), minus
        torch's per-call dispatch and its intra-op thread pool, whose threads wait on each other
        for a tiny product. The views are taken again whenever the encoder's layers or their
        memory change.
        """
        module = self.model.momentum_encoder if self.momentum else self.model.encoder
        net = self._numpy_mlp
        if net is None or net.net is not module or not net.current():
            net = self._numpy_mlp = NumpyMLP.of(module)
        if net is None or flat.dtype != np.float32:
            return None
        return net(flat)


def _entry_of(key_shapes: Any, keys: tuple[str, ...] | None, column: int) -> str | None:
    """The Dict entry holding ``column`` of a flat input (``None`` for a Box)."""
    end = 0
    for key in keys or ():
        end += int(np.prod(key_shapes[key]))
        if column < end:
            return key
    return None
