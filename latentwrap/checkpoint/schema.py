"""What a checkpoint must hold before anything is built from it: the config's fields, the stored
tensors' names, shapes and dtypes, their values, and the optional digest over all of them.

:func:`latentwrap.load_checkpoint` runs these checks in order: :func:`check_config` on the
JSON config, :func:`check_header` on the tensor shapes and dtypes read from the safetensors
header (nothing is allocated until both pass; the expected shapes come from a world model built
on the ``meta`` device, which holds no memory), then :func:`check_values` and
:func:`check_digest` on the tensors read. Every failure is a
:class:`~latentwrap.CheckpointError` naming the field or tensor, what it holds and what was
expected. ``docs/validation.md`` lists what is checked and what is accepted as written.

Example:
    >>> import tempfile, gymnasium as gym
    >>> from latentwrap import WorldModel
    >>> from latentwrap.checkpoint.format import checkpoint_config
    >>> model = WorldModel((3,), 1, latent_dim=8, hidden_dims=(16,))
    >>> env = gym.make("Pendulum-v1")
    >>> config = checkpoint_config(model, observation_space=env.observation_space,
    ...                            action_space=env.action_space)
    >>> check_config(config, "demo.safetensors")
    >>> config["model"]["hidden_dims"] = 16
    >>> try:
    ...     check_config(config, "demo.safetensors")
    ... except CheckpointError as exc:
    ...     print(str(exc).split("invalid: ")[1].split(";")[0])
    model.hidden_dims must be a list of ints from 1 to 2147483647, got int 16
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from latentwrap._version import __version__
from latentwrap.errors import CheckpointError
from latentwrap.model import WorldModel
from latentwrap.validation import FLOAT32_MAX, check_box_actions

__all__ = ["FORMAT_VERSION", "STORAGE_DTYPES", "check_digest", "check_header", "check_values",
           "digest", "policy_shapes", "check_config"]

FORMAT_VERSION = 1
STORAGE_DTYPES = ("float32", "bfloat16")
"""How floating tensors can be stored."""
REQUIRED = ("format", "format_version", "library_version", "model", "observation",
            "action_space", "env", "pixels", "training", "extra")
"""Top-level fields every checkpoint has (``storage_dtype`` and ``sha256`` are optional)."""
MAX_SIZE = 2**31 - 1
"""The largest size (width, dimension, count) a config may give."""
_STORED = {"float32": "F32", "bfloat16": "BF16"}
_FLOAT_CODES = ("F64", "F32", "F16", "BF16", "F8_E4M3", "F8_E5M2")
_FIELDS = {
    "model": ("obs_shape", "action_dim", "latent_dim", "hidden_dims", "inverse_dynamics"),
    "observation": ("type", "shape", "dtype", "keys", "key_shapes"),
    "action_space": ("shape", "low", "high"),
    "env": ("id", "action_repeat", "kwargs"),
}
_PIXEL_DEFAULTS = {"size": 64, "frame_stack": 3, "camera_id": 0}  # make_pixel_env's
FIX = ("the file is damaged or was not written by latentwrap.save_checkpoint; use an undamaged "
       "copy, or save the model again")
Header = Mapping[str, tuple[str, tuple[int, ...]]]
"""Tensor name -> (safetensors dtype code such as ``"BF16"``, shape), as the header states."""


def _shown(value: Any) -> str:
    names = {type(None): "null", dict: "object"}
    try:
        text = json.dumps(value)
    except (TypeError, ValueError):
        text = repr(value)
    text = text if len(text) <= 60 else text[:57] + "..."
    return f"{names.get(type(value), type(value).__name__)} {text}"


class _Config:
    """Checks of one config, each raising a CheckpointError that names the field."""

    def __init__(self, file: str | os.PathLike) -> None:
        self.file = file

    def fail(self, field: str, expected: str, value: Any) -> CheckpointError:
        return CheckpointError(f"the config in {self.file} is invalid: {field} must be "
                               f"{expected}, got {_shown(value)}; {FIX}")

    def mapping(self, field: str, value: Any, known: tuple[str, ...] | None = None,
                required: tuple[str, ...] = ()) -> Mapping[str, Any]:
        if not isinstance(value, dict):
            raise self.fail(field, "an object", value)
        missing = [k for k in required if k not in value]
        if missing:
            raise CheckpointError(f"the config in {self.file} is invalid: {field} lacks "
                                  f"field(s) {missing}; {FIX}")
        unknown = [k for k in value if known is not None and k not in known]
        if unknown:
            raise CheckpointError(f"the config in {self.file} is invalid: {field} has unknown "
                                  f"field(s) {unknown} (expected only {list(known or ())}); {FIX}")
        return value

    def integer(self, field: str, value: Any, minimum: int = 1, maximum: int = MAX_SIZE) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or not (
                minimum <= value <= maximum):
            raise self.fail(field, f"an int from {minimum} to {maximum}", value)
        return value

    def sizes(self, field: str, value: Any, lengths: tuple[int, ...] | None = None,
              minimum: int = 1) -> tuple[int, ...]:
        ok = isinstance(value, list) and all(
            isinstance(v, int) and not isinstance(v, bool) and minimum <= v <= MAX_SIZE
            for v in value)
        if not ok or (lengths is not None and len(value) not in lengths):
            count = "" if lengths is None else " or ".join(map(str, lengths)) + " "
            raise self.fail(field, f"a list of {count}ints from {minimum} to {MAX_SIZE}", value)
        return tuple(value)

    def string(self, field: str, value: Any, *, null: bool = False) -> None:
        if not ((null and value is None) or (isinstance(value, str) and value)):
            raise self.fail(field, "a non-empty string" + (" or null" if null else ""), value)


def check_config(config: Any, file: str | os.PathLike) -> None:
    """Checks every field of a checkpoint config: type, range and consistency between fields.

    Args:
        config: The parsed JSON config.
        file: The checkpoint, for the messages.

    Raises:
        CheckpointError: Naming the first field that is missing, of the wrong type, out of
            range or inconsistent with another, what it holds and what was expected.
    """
    if not isinstance(config, dict):
        raise CheckpointError(f"the config in {file} is not a JSON object: {config!r:.80}")
    missing = [k for k in REQUIRED if k not in config]
    if missing:
        raise CheckpointError(f"the config in {file} is missing field(s) {missing}")
    version = config["format_version"]
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise CheckpointError(f"{file} has format version {version!r}; expected an integer "
                              f"from 1 to {FORMAT_VERSION}")
    if version > FORMAT_VERSION:
        raise CheckpointError(
            f"{file} has format version {version!r}, newer than this latentwrap ({__version__}) "
            f"reads (<= {FORMAT_VERSION}); upgrade latentwrap")
    storage = config.get("storage_dtype", "float32")
    if not isinstance(storage, str) or storage not in STORAGE_DTYPES:
        raise CheckpointError(f"{file} stores its tensors as {storage!r}; this latentwrap reads "
                              f"{list(STORAGE_DTYPES)}")
    c = _Config(file)
    if config["format"] != "latentwrap":
        raise c.fail("format", "'latentwrap'", config["format"])
    c.string("library_version", config["library_version"])
    if "sha256" in config and not (isinstance(config["sha256"], str) and len(
            config["sha256"]) == 64 and all(ch in "0123456789abcdef" for ch in config["sha256"])):
        raise c.fail("sha256", "64 lowercase hex digits", config["sha256"])
    c.mapping("extra", config["extra"])
    model = _model(c, config["model"])
    _observation(c, config["observation"], model["obs_shape"])
    _action_space(c, config["action_space"], model["action_dim"])
    env = c.mapping("env", config["env"], _FIELDS["env"], _FIELDS["env"])
    c.string("env.id", env["id"], null=True)
    c.integer("env.action_repeat", env["action_repeat"])
    c.mapping("env.kwargs", env["kwargs"])
    _pixels(c, config["pixels"], model["obs_shape"])
    training = c.mapping("training", config["training"], required=("env_steps", "eval_return"))
    c.integer("training.env_steps", training["env_steps"], minimum=0, maximum=2**63 - 1)
    ret = training["eval_return"]  # a record, not used in any computation: NaN is kept as saved
    if ret is not None and (isinstance(ret, bool) or not isinstance(ret, (int, float))):
        raise c.fail("training.eval_return", "a number or null", ret)


def _model(c: _Config, model: Any) -> Mapping[str, Any]:
    model = c.mapping("model", model, _FIELDS["model"], _FIELDS["model"])
    c.sizes("model.obs_shape", model["obs_shape"], lengths=(1, 3))
    c.integer("model.action_dim", model["action_dim"])
    c.integer("model.latent_dim", model["latent_dim"])
    c.sizes("model.hidden_dims", model["hidden_dims"])
    if not isinstance(model["inverse_dynamics"], bool):
        raise c.fail("model.inverse_dynamics", "true or false", model["inverse_dynamics"])
    return model


def _observation(c: _Config, obs: Any, obs_shape: list[int]) -> None:
    obs = c.mapping("observation", obs, _FIELDS["observation"], _FIELDS["observation"])
    shape = c.sizes("observation.shape", obs["shape"], lengths=(1, 3))
    if list(shape) != obs_shape:
        raise CheckpointError(f"the model in {c.file} does not match its config: "
                              f"observation.shape {shape} differs from model.obs_shape "
                              f"{tuple(obs_shape)}; {FIX}")
    dtype = obs["dtype"]
    try:
        kind = np.dtype(dtype).kind if isinstance(dtype, str) else ""
    except (TypeError, ValueError, SyntaxError):
        kind = ""
    if kind not in ("f", "i", "u", "b"):
        raise c.fail("observation.dtype", "a real numeric numpy dtype name such as 'float32' or "
                     "'uint8'", dtype)
    kind_of = obs["type"]
    if kind_of not in ("Box", "Dict"):
        raise c.fail("observation.type", "'Box' or 'Dict'", kind_of)
    keys, key_shapes = obs["keys"], obs["key_shapes"]
    if kind_of == "Box":
        if keys is not None:
            raise c.fail("observation.keys", "null for a Box observation", keys)
        if key_shapes != {}:
            raise c.fail("observation.key_shapes", "{} for a Box observation", key_shapes)
        return
    if not (isinstance(keys, list) and keys and all(isinstance(k, str) and k for k in keys)
            and len(set(keys)) == len(keys)):
        raise c.fail("observation.keys", "a list of distinct non-empty strings (the Dict key "
                     "order)", keys)
    if len(shape) != 1:
        raise c.fail("observation.shape", "1-D for a Dict observation (entries are flattened)",
                     obs["shape"])
    c.mapping("observation.key_shapes", key_shapes)
    if set(key_shapes) != set(keys):
        raise CheckpointError(
            f"the config in {c.file} is invalid: observation.key_shapes has keys "
            f"{sorted(key_shapes)}, observation.keys lists {sorted(keys)}; they must be the same "
            f"entries; {FIX}")
    sizes = {k: math.prod(c.sizes(f"observation.key_shapes.{k}", key_shapes[k], minimum=0))
             for k in keys}
    if sum(sizes.values()) != shape[0]:
        raise CheckpointError(
            f"the config in {c.file} is invalid: observation.key_shapes {key_shapes} hold "
            f"{sum(sizes.values())} values in all, observation.shape is {obs['shape']}; {FIX}")


def _action_space(c: _Config, space: Any, action_dim: int) -> None:
    space = c.mapping("action_space", space, (*_FIELDS["action_space"], "type"),
                      _FIELDS["action_space"])
    if space.get("type", "Box") != "Box":
        raise c.fail("action_space.type", "'Box' (the model acts in a continuous space)",
                     space["type"])
    if space["shape"] != [action_dim]:
        raise c.fail("action_space.shape", f"[{action_dim}] (model.action_dim)", space["shape"])
    bounds = {}
    for name in ("low", "high"):
        value = space[name]
        if not (isinstance(value, list) and len(value) == action_dim and all(
                # abs() first: math.isfinite overflows on a huge JSON int; NaN and inf fail it
                isinstance(v, (int, float)) and not isinstance(v, bool)
                and abs(v) <= FLOAT32_MAX for v in value)):
            raise c.fail(f"action_space.{name}", f"a list of {action_dim} finite numbers within "
                         "float32's range", value)
        bounds[name] = value
    if any(lo > hi for lo, hi in zip(bounds["low"], bounds["high"], strict=True)):
        raise CheckpointError(
            f"the config in {c.file} is invalid: action_space.low {bounds['low']} exceeds "
            f"action_space.high {bounds['high']}; {FIX}")


def check_action_bounds(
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
    check_box_actions(gym.spaces.Box(low, high, dtype=np.float64), what)
    return low.astype(np.float32), high.astype(np.float32)


def _pixels(c: _Config, pixels: Any, obs_shape: list[int]) -> None:
    pixels = c.mapping("pixels", pixels, tuple(_PIXEL_DEFAULTS))
    if not pixels:
        return  # state inputs, or a pixel model used with the user's own env
    settings = {**_PIXEL_DEFAULTS, **pixels}
    size = c.integer("pixels.size", settings["size"])
    stack = c.integer("pixels.frame_stack", settings["frame_stack"])
    camera = settings["camera_id"]
    if isinstance(camera, bool) or not (isinstance(camera, int) or (isinstance(
            camera, str) and camera)):
        raise c.fail("pixels.camera_id", "an int or a camera name", camera)
    if obs_shape != [3 * stack, size, size]:
        raise CheckpointError(
            f"the config in {c.file} is invalid: pixels {pixels} give observations "
            f"{(3 * stack, size, size)} (3 * frame_stack, size, size), model.obs_shape is "
            f"{tuple(obs_shape)}; {FIX}")


def check_header(header: Header, config: Mapping[str, Any],
                 file: str | os.PathLike) -> WorldModel:
    """Checks the stored tensors' names, shapes and dtypes against a validated config.

    Only the header is read: the expected shapes come from a world model built on the ``meta``
    device, so a config asking for terabytes allocates nothing. Model tensors (``model.*``) and
    the DDPG actor and critic (``actor.*``, ``critic.*`` in :mod:`latentwrap.policy`'s layout,
    recognised by their ``trunk.0.weight``) must be stored in the declared storage dtype; under
    bf16 storage every other floating tensor must be bf16 too, as the writer stores them.

    Args:
        header: Each tensor's dtype code and shape.
        config: A config that passed :func:`check_config`.
        file: The checkpoint, for the messages.

    Returns:
        The world model on the ``meta`` device (no memory), its parameters float32.

    Raises:
        CheckpointError: Naming the tensor and what it should be.
    """
    cfg = config["model"]
    wanted = _STORED[config.get("storage_dtype", "float32")]
    prefix = f"the model in {file} does not match its config"
    n_model = sum(name.startswith("model.") for name in header)
    if 4 * (len(cfg["hidden_dims"]) + 1) > n_model:  # dynamics and reward alone need this many
        raise CheckpointError(f"{prefix}: model.hidden_dims lists {len(cfg['hidden_dims'])} "
                              f"layers, more than the file's {n_model} model tensors hold; {FIX}")
    try:
        with torch.device("meta"):
            meta = WorldModel(**cfg).to(torch.float32)
    except RuntimeError as exc:  # the pixel encoder's dummy pass: too small or too large an image
        raise CheckpointError(f"{prefix}: the pixel encoder's convolutions cannot take images of "
                              f"model.obs_shape {tuple(cfg['obs_shape'])} ({exc}); {FIX}") from exc
    expected = {f"model.{k}": tuple(v.shape) for k, v in meta.state_dict().items()}
    _compare(header, expected, "model.", wanted, prefix)
    latent, action = cfg["latent_dim"], cfg["action_dim"]
    for group in ("actor", "critic"):
        first = header.get(f"{group}.trunk.0.weight")
        if first is None:
            continue  # another layout: kept as extra tensors, load_policy refuses it
        if len(first[1]) != 2 or not 1 <= first[1][0] <= MAX_SIZE:
            raise CheckpointError(f"the {group} tensors in {file} do not match latentwrap's "
                                  f"{group}: {group}.trunk.0.weight has shape {list(first[1])}; "
                                  f"{FIX}")
        separate = any(k.startswith("critic.trunk2.") for k in header)
        _compare(header, policy_shapes(group, latent, action, first[1][0],
                                       separate_trunks=separate),
                 f"{group}.", wanted, f"the {group} tensors in {file} do not match its model")
    for name, (code, _) in header.items():
        if wanted == "BF16" and code in _FLOAT_CODES and code != "BF16":
            raise CheckpointError(
                f"tensor {name!r} in {file} is stored as {code}, but the checkpoint declares "
                f"storage_dtype 'bfloat16', which stores every floating tensor as BF16 "
                f"(relabelled or damaged header?); {FIX}")
    return meta


def policy_shapes(group: str, latent: int, action: int, hidden: int, *,
                  separate_trunks: bool = False) -> dict[str, tuple[int, ...]]:
    """The tensor shapes of :class:`latentwrap.policy.Actor` (``group="actor"``) or ``Critic``.

    Written out here because the policy module imports this one; a test compares them with the
    modules' own state dicts.

    Example:
        >>> policy_shapes("actor", 50, 2, 512)["actor.head.2.weight"]
        (2, 512)
    """
    def trunk(name: str, width: int) -> dict[str, tuple[int, ...]]:
        return {f"{name}.0.weight": (hidden, width), f"{name}.0.bias": (hidden,),
                f"{name}.1.weight": (hidden,), f"{name}.1.bias": (hidden,)}

    def head(name: str, out: int) -> dict[str, tuple[int, ...]]:
        return {f"{name}.0.weight": (hidden, hidden), f"{name}.0.bias": (hidden,),
                f"{name}.2.weight": (out, hidden), f"{name}.2.bias": (out,)}

    if group == "actor":
        shapes = {**trunk("trunk", latent), **head("head", action)}
    else:
        shapes = {**trunk("trunk", latent + action), **head("q1", 1), **head("q2", 1)}
        if separate_trunks:
            shapes.update(trunk("trunk2", latent + action))
    return {f"{group}.{k}": v for k, v in shapes.items()}


def _compare(header: Header, expected: Mapping[str, tuple[int, ...]], prefix: str, wanted: str,
             problem: str) -> None:
    stored = {k for k in header if k.startswith(prefix)}
    missing = sorted(set(expected) - stored)
    if missing:
        raise CheckpointError(f"{problem}: tensor(s) missing from the file: {missing[:8]}"
                              f"{' ...' if len(missing) > 8 else ''}; {FIX}")
    unexpected = sorted(stored - set(expected))
    if unexpected:
        raise CheckpointError(f"{problem}: unexpected tensor(s) {unexpected[:8]}"
                              f"{' ...' if len(unexpected) > 8 else ''}; {FIX}")
    for name, shape in expected.items():
        code, got = header[name]
        if tuple(got) != shape:
            raise CheckpointError(f"{problem}: tensor {name!r} has shape {list(got)}, the config "
                                  f"needs {list(shape)}; {FIX}")
        if code != wanted:
            raise CheckpointError(
                f"{problem}: tensor {name!r} is stored as {code}, the declared storage dtype "
                f"needs {wanted} (relabelled or damaged header?); {FIX}")


def check_values(tensors: Mapping[str, torch.Tensor], file: str | os.PathLike) -> None:
    """Refuses NaN or infinite values in the model's, the actor's and the critic's tensors.

    Other extra tensors are the writer's own business and are kept as stored.

    Raises:
        CheckpointError: Naming the tensor, how many values are non-finite and the first.
    """
    for name, value in tensors.items():
        if not name.startswith(("model.", "actor.", "critic.")) or not value.is_floating_point():
            continue
        bad = ~torch.isfinite(value)
        if bool(bad.any()):
            index = tuple(int(i) for i in bad.nonzero()[0])
            raise CheckpointError(
                f"tensor {name!r} in {file} holds {int(bad.sum())} non-finite value(s) (NaN or "
                f"inf; the first at index {index}), which would make every output NaN or inf; "
                f"{FIX}")


def digest(config: Mapping[str, Any], tensors: Mapping[str, torch.Tensor]) -> str:
    """SHA-256 over the config (without ``sha256``) and every tensor's name, dtype, shape and
    bytes as stored: a change to any of them changes it.

    Example:
        >>> digest({"a": 1}, {"x": torch.zeros(2)}) == digest({"a": 1}, {"x": torch.ones(2)})
        False
    """
    canonical = {k: v for k, v in json.loads(json.dumps(config)).items() if k != "sha256"}
    h = hashlib.sha256(json.dumps(canonical, sort_keys=True, separators=(",", ":")).encode())
    for name in sorted(tensors):
        value = tensors[name].detach().cpu().contiguous()
        h.update(f"\0{name}\0{str(value.dtype)}\0{list(value.shape)}\0".encode())
        h.update(value.reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def check_digest(config: Mapping[str, Any], tensors: Mapping[str, torch.Tensor],
                 file: str | os.PathLike) -> None:
    """Compares a checkpoint's recorded ``sha256`` (if any) with what was read.

    Raises:
        CheckpointError: If they differ: a byte of the config or of a tensor has changed.
    """
    if "sha256" in config and digest(config, tensors) != config["sha256"]:
        raise CheckpointError(
            f"{file} is damaged: its config or tensors differ from what was saved (their SHA-256 "
            f"is not the one recorded in its config); use an undamaged copy")
