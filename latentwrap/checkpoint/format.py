"""The checkpoint format: one safetensors file holding the tensors and, in its header, a JSON
config. Loading reads JSON and raw tensors only; nothing is ever unpickled.

A checkpoint is a file ``*.safetensors``, or a directory holding ``latentwrap.safetensors`` (what
the pretraining pipeline writes). Keeping the config inside the file's header makes a save one
atomic rename: a checkpoint can never be half new, half old.

Tensors are named ``model.<parameter>`` for the world model; anything else (e.g. the DDPG actor
under ``actor.``) is kept in :attr:`Checkpoint.tensors`.

Config fields (``Checkpoint.config``):

- ``format`` (``"latentwrap"``), ``format_version`` (int), ``library_version``;
- ``storage_dtype``: ``"float32"``, or ``"bfloat16"`` when floating tensors were stored in bf16
  (half the size; loading gives them back as float32); absent means ``"float32"``;
- ``model``: :meth:`WorldModel.config` (obs shape, action dim, latent dim, layer sizes, heads);
- ``observation``: :meth:`ObservationSpec.to_dict` (shape, dtype, Dict key order);
- ``action_space``: ``shape``, ``low``, ``high`` of the env's own action bounds;
- ``env``: ``id``, ``action_repeat``, ``kwargs``;
- ``pixels``: ``frame_stack``, ``size``, ``camera_id`` (empty for state inputs);
- ``training``: ``env_steps``, ``eval_return`` (or null), plus what the pipeline records;
- ``extra``: free-form JSON;
- ``sha256``: digest of the config and tensors, checked on load (absent in checkpoints
  written before it was recorded).

Example:
    >>> import tempfile, gymnasium as gym
    >>> from latentwrap import WorldModel, save_checkpoint, load_checkpoint
    >>> model = WorldModel((3,), 1, latent_dim=8, hidden_dims=(16,))
    >>> env = gym.make("Pendulum-v1")
    >>> with tempfile.TemporaryDirectory() as d:
    ...     path = save_checkpoint(d, model, observation_space=env.observation_space,
    ...                            action_space=env.action_space, env_id="Pendulum-v1")
    ...     ckpt = load_checkpoint(d)
    >>> ckpt.model.latent_dim, ckpt.config["env"]["id"]
    (8, 'Pendulum-v1')
"""

from __future__ import annotations

import json
import os
import uuid
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import gymnasium as gym
import numpy as np
import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import save_file

from latentwrap._version import __version__
from latentwrap.checkpoint.schema import (
    FIX,
    FORMAT_VERSION,
    STORAGE_DTYPES,
    check_config,
    check_digest,
    check_header,
    check_values,
    digest,
)
from latentwrap.checkpoint.zoo import resolve_name
from latentwrap.device import resolve_device
from latentwrap.errors import CheckpointError
from latentwrap.model import WorldModel
from latentwrap.observation.spec import ObservationSpec
from latentwrap.validation import check_box_actions

__all__ = [
    "Checkpoint", "CheckpointError", "FORMAT_VERSION", "checkpoint_config", "load_checkpoint",
    "save_checkpoint",
]

FILENAME = "latentwrap.safetensors"
_T = TypeVar("_T")


@dataclass
class Checkpoint:
    """A loaded checkpoint.

    Attributes:
        model: The world model, in eval mode.
        config: The JSON config (see the module docstring for its fields).
        tensors: Tensors that are not the world model's (e.g. ``actor.*``, ``critic.*``).
        path: The file it was loaded from, if any.
    """

    model: WorldModel
    config: dict[str, Any]
    tensors: dict[str, torch.Tensor] = field(default_factory=dict)
    path: Path | None = None

    @property
    def observation_spec(self) -> ObservationSpec:
        """How raw observations become model inputs."""
        return ObservationSpec.from_dict(self.config["observation"])

    @property
    def action_low(self) -> np.ndarray:
        """The env's lower action bound (the model itself acts in ``[-1, 1]``)."""
        return np.asarray(self.config["action_space"]["low"], dtype=np.float32)

    @property
    def action_high(self) -> np.ndarray:
        """The env's upper action bound."""
        return np.asarray(self.config["action_space"]["high"], dtype=np.float32)

    @property
    def action_repeat(self) -> int:
        """Env steps per model step at training time."""
        return int(self.config["env"].get("action_repeat", 1))

    def save(self, path: str | os.PathLike, *, storage_dtype: str = "float32") -> Path:
        """Writes this checkpoint (model, config, extra tensors) again, e.g. in bf16.

        Args:
            path: A ``.safetensors`` file, or a directory (created) for ``latentwrap.safetensors``.
            storage_dtype: As in :func:`save_checkpoint`.

        Returns:
            The file written.

        Example:
            >>> import tempfile, gymnasium as gym
            >>> from latentwrap import WorldModel, save_checkpoint, load_checkpoint
            >>> env = gym.make("Pendulum-v1")
            >>> with tempfile.TemporaryDirectory() as d:
            ...     model = WorldModel((3,), 1, latent_dim=8, hidden_dims=(16,))
            ...     _ = save_checkpoint(f"{d}/a", model, observation_space=env.observation_space,
            ...                         action_space=env.action_space)
            ...     _ = load_checkpoint(f"{d}/a").save(f"{d}/b", storage_dtype="bfloat16")
            ...     load_checkpoint(f"{d}/b").config["storage_dtype"]
            'bfloat16'
        """
        tensors = {f"model.{k}": v for k, v in self.model.state_dict().items()}
        tensors.update(self.tensors)
        return _write(path, tensors, dict(self.config), storage_dtype)


def _resolve_file(path: str | os.PathLike) -> Path:
    path = Path(path)
    if path.is_file() or (path.suffix == ".safetensors" and not path.is_dir()):
        return path
    return path / FILENAME


def checkpoint_config(
    model: WorldModel,
    *,
    observation_space: gym.Space | ObservationSpec,
    action_space: gym.spaces.Box,
    env_id: str | None = None,
    action_repeat: int = 1,
    env_kwargs: Mapping[str, Any] | None = None,
    pixels: Mapping[str, Any] | None = None,
    env_steps: int = 0,
    eval_return: float | None = None,
    training: Mapping[str, Any] | None = None,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The JSON config :func:`save_checkpoint` writes (arguments as there).

    ``Checkpoint(model, checkpoint_config(model, ...))`` is an in-memory checkpoint around a live
    model, e.g. for planning with the model being trained.

    Raises:
        TypeError: For a non-Box action space.
    """
    check_box_actions(action_space, "checkpoint_config")
    spec = (
        observation_space
        if isinstance(observation_space, ObservationSpec)
        else ObservationSpec.from_space(observation_space)
    )
    return {
        "format": "latentwrap",
        "format_version": FORMAT_VERSION,
        "library_version": __version__,
        "model": model.config(),
        "observation": spec.to_dict(),
        "action_space": {
            "shape": list(action_space.shape),
            "low": np.asarray(action_space.low, dtype=np.float64).tolist(),
            "high": np.asarray(action_space.high, dtype=np.float64).tolist(),
        },
        "env": {
            "id": env_id,
            "action_repeat": int(action_repeat),
            "kwargs": dict(env_kwargs or {}),
        },
        "pixels": dict(pixels or {}),
        "training": {
            "env_steps": int(env_steps),
            # float(): a numpy float32 return is not JSON-serialisable.
            "eval_return": None if eval_return is None else float(eval_return),
            **(training or {}),
        },
        "extra": dict(extra or {}),
    }


def save_checkpoint(
    path: str | os.PathLike,
    model: WorldModel,
    *,
    observation_space: gym.Space | ObservationSpec,
    action_space: gym.spaces.Box,
    env_id: str | None = None,
    action_repeat: int = 1,
    env_kwargs: Mapping[str, Any] | None = None,
    pixels: Mapping[str, Any] | None = None,
    env_steps: int = 0,
    eval_return: float | None = None,
    training: Mapping[str, Any] | None = None,
    tensors: Mapping[str, torch.Tensor] | None = None,
    extra: Mapping[str, Any] | None = None,
    storage_dtype: str = "float32",
) -> Path:
    """Writes a checkpoint atomically (temp file, then rename) and returns its file path.

    Args:
        path: A ``.safetensors`` file, or a directory (created) to hold ``latentwrap.safetensors``.
        model: The world model.
        observation_space: The env's observation space (its Dict key order is recorded) or a
            ready :class:`ObservationSpec`.
        action_space: The env's Box action space (bounds are recorded).
        env_id: Gymnasium id the model was trained on.
        action_repeat: Env steps per model step.
        env_kwargs: ``gymnasium.make`` kwargs needed to rebuild the env (JSON-serialisable).
        pixels: Pixel settings, or ``None``/empty for state inputs.
        env_steps: Environment steps trained for.
        eval_return: Last evaluation return.
        training: More JSON-serialisable training facts (seed, mode, config).
        tensors: Extra tensors to store beside the model (names must not start with ``model.``).
        extra: Free-form JSON.
        storage_dtype: ``"float32"`` stores every floating tensor in float32 (the model's are);
            ``"bfloat16"`` stores every floating tensor in bf16
            (about half the file; :func:`load_checkpoint` returns them as float32, with exactly
            the bf16 values).

    Raises:
        TypeError: For a non-Box action space or a non-string ``storage_dtype``.
        ValueError: For another ``storage_dtype``, or a checkpoint that would not load (a
            config field out of range, extra tensors of the wrong shape); nothing is written.
    """
    check_box_actions(action_space, "save_checkpoint")
    config = checkpoint_config(
        model, observation_space=observation_space, action_space=action_space, env_id=env_id,
        action_repeat=action_repeat, env_kwargs=env_kwargs, pixels=pixels, env_steps=env_steps,
        eval_return=eval_return, training=training, extra=extra,
    )
    all_tensors = {f"model.{k}": v for k, v in model.state_dict().items()}
    for name, value in (tensors or {}).items():
        if name.startswith("model."):
            raise ValueError(f"extra tensor names must not start with 'model.', got {name!r}")
        all_tensors[name] = value
    return _write(path, all_tensors, config, storage_dtype)


#: safetensors' dtype codes, as a file's header states them
_DTYPE_CODES = {torch.float64: "F64", torch.float32: "F32", torch.float16: "F16",
                torch.bfloat16: "BF16", torch.int64: "I64", torch.int32: "I32",
                torch.int16: "I16", torch.int8: "I8", torch.uint8: "U8", torch.bool: "BOOL"}


def _write(
    path: str | os.PathLike, tensors: Mapping[str, torch.Tensor], config: dict[str, Any],
    storage_dtype: str,
) -> Path:
    """Stores ``tensors`` (in ``storage_dtype``) and ``config`` by temp file + rename."""
    if not isinstance(storage_dtype, str):
        raise TypeError(f"storage_dtype must be a str, got {type(storage_dtype).__name__}")
    if storage_dtype not in STORAGE_DTYPES:
        raise ValueError(
            f"storage_dtype must be one of {list(STORAGE_DTYPES)}, got {storage_dtype!r}"
        )
    config["storage_dtype"] = storage_dtype
    all_tensors = {k: v.detach().to("cpu").contiguous() for k, v in tensors.items()}
    # e.g. a model built under torch.set_default_dtype(torch.float64) is stored as declared
    stored = torch.bfloat16 if storage_dtype == "bfloat16" else torch.float32
    all_tensors = {k: v.to(stored) if v.is_floating_point() else v
                   for k, v in all_tensors.items()}
    config["sha256"] = digest(config, all_tensors)

    file = _resolve_file(path)
    # what load_checkpoint checks before reading a tensor, checked before anything is written
    header = {k: (_DTYPE_CODES.get(v.dtype, str(v.dtype)), tuple(v.shape))
              for k, v in all_tensors.items()}
    try:
        check_config(config, file)
        check_header(header, config, file)
    except CheckpointError as exc:
        problem = str(exc).replace(f"; {FIX}", "")  # the load-time advice does not apply here
        raise ValueError(f"save_checkpoint wrote nothing: the checkpoint would not load, as "
                         f"{problem}; fix the argument that sets it") from None
    file.parent.mkdir(parents=True, exist_ok=True)
    # A unique temp name beside the target. safetensors writes its files 0600; give the
    # checkpoint the permissions a plain new file gets under the user's umask instead.
    tmp = str(file.parent / f".{file.name}.{os.getpid()}.{uuid.uuid4().hex}.tmp")
    try:
        with open(tmp, "xb"):
            mode = os.stat(tmp).st_mode & 0o777
        save_file(all_tensors, tmp, metadata={"latentwrap": json.dumps(config)})
        os.chmod(tmp, mode)
        os.replace(tmp, file)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return file


def _sniff(file: Path) -> str:
    with open(file, "rb") as f:
        head = f.read(8)
    if not head:
        return "the file is empty"
    if head[:2] == b"PK":
        return "it looks like a torch.save/.pt zip archive (pickle), which is refused unread"
    if head[:1] == b"\x80":
        return "it looks like a pickle, which is refused unread"
    return "it is not a valid safetensors file (truncated or corrupt?)"


def _read(file: Path, what: Callable[[Any], _T]) -> _T:
    """``what(f)`` on the opened safetensors file, its failures as CheckpointError."""
    try:
        with safe_open(str(file), framework="pt", device="cpu") as f:
            return what(f)
    except (SafetensorError, OSError, ValueError, RuntimeError) as exc:
        raise CheckpointError(f"cannot read checkpoint {file}: {_sniff(file)} ({exc})") from exc


def load_checkpoint(
    path: str | os.PathLike, *, map_location: str | torch.device = "cpu"
) -> Checkpoint:
    """Loads a checkpoint written by :func:`save_checkpoint`, without unpickling anything.

    Args:
        path: The ``.safetensors`` file or the directory holding ``latentwrap.safetensors``.
        map_location: Device for the tensors (``"auto"``: CUDA when present, else CPU).

    Returns:
        The model (in eval mode), the config and any extra tensors.

    Nothing is allocated, and no module built, until the config and the tensors' shapes and
    dtypes in the file's header have passed :mod:`latentwrap.checkpoint.schema` (listed in
    ``docs/validation.md``). Loading leaves torch's global RNG as it was and gives a float32
    model whatever torch's default dtype is.

    Raises:
        FileNotFoundError: If there is no checkpoint at ``path``.
        TypeError, ValueError: For a ``map_location`` that is no device of this machine.
        CheckpointError: If the file is not a readable latentwrap checkpoint (empty, truncated,
            pickle, newer format, a config field missing, of the wrong type or out of range,
            tensors of other shapes or dtypes than the config declares, NaN or inf weights,
            or bytes that differ from the recorded digest), with the file and the problem named.
    """
    path = resolve_name(path)
    file = _resolve_file(path)
    if not file.is_file():
        looked = "" if Path(path) == file else f" (looked for {file})"
        raise FileNotFoundError(
            f"no checkpoint at {path}{looked}; pass a directory written by `python -m pretrain "
            "--out DIR` or a .safetensors file written by latentwrap.save_checkpoint"
        )
    map_location = resolve_device(map_location)
    metadata, header = _read(file, lambda f: (f.metadata() or {}, {
        k: (f.get_slice(k).get_dtype(), tuple(f.get_slice(k).get_shape())) for k in f.keys()}))
    if "latentwrap" not in metadata:
        raise CheckpointError(f"{file} is a safetensors file but not a latentwrap checkpoint "
                              "(its header has no 'latentwrap' config)")
    try:
        config = json.loads(metadata["latentwrap"])
    except (json.JSONDecodeError, RecursionError) as exc:  # RecursionError: nested too deep
        raise CheckpointError(f"the config in {file} is not valid JSON: {exc}") from exc
    # Everything is checked against the header before a tensor is read or a module allocated.
    check_config(config, file)
    meta_model = check_header(header, config, file)
    tensors = _read(file, lambda f: {k: f.get_tensor(k) for k in f.keys()})
    check_values(tensors, file)
    check_digest(config, tensors, file)
    if config.get("storage_dtype") == "bfloat16":
        # bf16 -> float32 is exact: each value is the stored one
        tensors = {k: v.float() if v.dtype == torch.bfloat16 else v for k, v in tensors.items()}
    # Built on the meta device and then given memory: no random initialisation, so torch's
    # global RNG is left as it was, and float32 whatever torch's default dtype is.
    model = meta_model.to_empty(device=map_location)
    model.load_state_dict({k[len("model."):]: v for k, v in tensors.items()
                           if k.startswith("model.")})
    model.eval()
    extra = {k: v.to(map_location) for k, v in tensors.items() if not k.startswith("model.")}
    return Checkpoint(model=model, config=config, tensors=extra, path=file)
