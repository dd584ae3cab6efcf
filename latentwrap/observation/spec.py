"""Observations as the model sees them: the spec a checkpoint records (shape, dtype, Dict key
order) and how a raw env observation is flattened to it.

Example:
    >>> import gymnasium as gym
    >>> from latentwrap.observation.spec import ObservationSpec
    >>> space = gym.spaces.Dict({"b": gym.spaces.Box(-1, 1, (2,)), "a": gym.spaces.Box(-1, 1, ())})
    >>> spec = ObservationSpec.from_space(space)
    >>> spec.keys, spec.shape
    (('a', 'b'), (3,))
    >>> spec.flatten({"a": 1.0, "b": [2.0, 3.0]}).tolist()
    [1.0, 2.0, 3.0]
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.core import ActType

from latentwrap.observation.checks import batch_of, check_kind, entries, entry_array, fits

__all__ = ["ObservationSpec", "ScalarEntriesAsVectors", "check_observation",
           "check_observation_layout"]


def _dtype_family(dtype: np.dtype) -> str:
    return "float" if np.issubdtype(dtype, np.floating) else str(np.dtype(dtype))


@dataclass(frozen=True)
class ObservationSpec:
    """What the model expects as observation, and how a raw env observation is flattened.

    A ``Box`` observation is used as is (cast to float32 for state inputs, kept uint8 for pixels).
    A ``Dict`` observation is flattened by concatenating its entries, each raveled (scalars become
    one element), in the order ``keys`` recorded at training time: two Dict spaces can compare
    equal yet iterate their keys differently, so the order is never taken from the env at use time.

    Attributes:
        shape: Shape of one model input.
        dtype: dtype name of the env's observations at training time.
        keys: Dict key order (``None`` for a Box observation).
        key_shapes: Shape of each Dict entry.
    """

    shape: tuple[int, ...]
    dtype: str
    keys: tuple[str, ...] | None = None
    key_shapes: Mapping[str, tuple[int, ...]] = field(default_factory=dict)

    @classmethod
    def from_space(cls, space: gym.Space) -> ObservationSpec:
        """The spec of an env observation space (``Box``, or ``Dict`` of ``Box``)."""
        if isinstance(space, gym.spaces.Dict):
            shapes: dict[str, tuple[int, ...]] = {}
            dtypes = set()
            for key, sub in space.spaces.items():
                if not isinstance(sub, gym.spaces.Box):
                    raise TypeError(f"Dict observation entry {key!r} must be a Box, got {sub}")
                shapes[key] = tuple(int(s) for s in sub.shape)
                dtypes.add(np.dtype(sub.dtype))
            dtype = np.result_type(*dtypes) if dtypes else np.dtype(np.float32)
            size = sum(math.prod(s) for s in shapes.values())
            return cls((size,), str(dtype), tuple(shapes), shapes)
        if isinstance(space, gym.spaces.Box):
            return cls(tuple(int(s) for s in space.shape), str(np.dtype(space.dtype)))
        raise TypeError(
            f"observations must be a Box or a Dict of Boxes, got {space}; flatten other spaces "
            "with gymnasium.wrappers.FlattenObservation first"
        )

    @property
    def pixels(self) -> bool:
        """Whether the model input is an image stack ``(C, H, W)``."""
        return len(self.shape) == 3

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form, as stored in a checkpoint."""
        return {
            "type": "Dict" if self.keys is not None else "Box",
            "shape": list(self.shape),
            "dtype": self.dtype,
            "keys": list(self.keys) if self.keys is not None else None,
            "key_shapes": {k: list(v) for k, v in self.key_shapes.items()},
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ObservationSpec:
        """Inverse of :meth:`to_dict`."""
        keys = data.get("keys")
        return cls(
            tuple(int(s) for s in data["shape"]),
            str(data["dtype"]),
            tuple(keys) if keys is not None else None,
            {k: tuple(int(s) for s in v) for k, v in (data.get("key_shapes") or {}).items()},
        )

    def check_space(self, space: gym.Space) -> None:
        """Raises a ``ValueError``/``TypeError`` naming the difference if ``space`` won't fit.

        Safe casts (float64 to float32) are accepted; a change of kind (uint8 images where
        float state vectors were trained) is not.
        """
        fix = "build the env the checkpoint was trained on (latentwrap.make_env_from_checkpoint)"
        if self.keys is not None:
            if not isinstance(space, gym.spaces.Dict):
                raise TypeError(
                    f"the checkpoint expects a Dict observation with keys {list(self.keys)}, "
                    f"the env gives {space}; {fix}"
                )
            if set(space.spaces) != set(self.keys):
                raise ValueError(
                    f"Dict observation keys differ: the checkpoint expects {sorted(self.keys)}, "
                    f"the env gives {sorted(space.spaces)}; {fix}"
                )
            for key in self.keys:
                if not isinstance(space[key], gym.spaces.Box):
                    raise TypeError(
                        f"Dict observation entry {key!r} must be a Box, the env gives "
                        f"{space[key]}; {fix}"
                    )
                got = tuple(space[key].shape)
                if not fits(got, self.key_shapes[key]):
                    raise ValueError(
                        f"observation entry {key!r} has shape {got}, the checkpoint expects "
                        f"{self.key_shapes[key]}; {fix}"
                    )
                self._check_dtype(space[key].dtype, f"observation entry {key!r}")
            return
        if not isinstance(space, gym.spaces.Box):
            raise TypeError(
                f"the checkpoint expects a Box observation, the env gives {space}; {fix}"
            )
        if tuple(space.shape) != self.shape:
            raise ValueError(
                f"observation shape {tuple(space.shape)} differs from the checkpoint's "
                f"{self.shape}; {fix}"
            )
        self._check_dtype(space.dtype, "observation")

    def _check_dtype(self, dtype: Any, what: str) -> None:
        if _dtype_family(np.dtype(dtype)) != _dtype_family(np.dtype(self.dtype)):
            raise ValueError(
                f"{what} dtype {np.dtype(dtype)} cannot stand for the checkpoint's {self.dtype} "
                "(only float precisions convert into each other); is this a pixel env for a "
                "state checkpoint, or the reverse?"
            )

    def is_batched(self, obs: Any) -> bool:
        """Whether ``obs`` is a batch of observations rather than one, judged by its shapes.

        Dict entries may come in any of the shapes :func:`check_observation` accepts.

        Raises:
            TypeError: For a non-dict observation where a Dict one is expected.
            ValueError: For shapes (or Dict keys) that fit neither one observation nor a batch.

        Example:
            >>> spec = ObservationSpec((3,), "float32")
            >>> spec.is_batched(np.zeros(3)), spec.is_batched(np.zeros((5, 3)))
            (False, True)
        """
        shapes = {k: tuple(np.shape(v)) for k, v in entries(self, obs, "observation").items()}
        for batch in (None, "any"):
            try:
                return batch_of(self, shapes, batch, "observation") is not None
            except ValueError:
                pass
        if self.keys is None:
            got = (f"observation has shape {shapes[None]}; the checkpoint expects {self.shape} "
                   f"for one observation or (N, {', '.join(map(str, self.shape))}) for a batch")
        else:
            got = (f"Dict observation entries have shapes {shapes}; the checkpoint expects "
                   f"{dict(self.key_shapes)} for one observation, or each with a leading batch "
                   "size N")
        raise ValueError(f"{got}; pass one observation or a batch from an env built by "
                         "latentwrap.make_env_from_checkpoint")

    def flatten(self, obs: Any, *, batched: bool = False) -> np.ndarray:
        """One model input from a raw observation (or a batch with ``batched=True``).

        Checks the observation with :func:`check_observation` (shapes, Dict keys, dtypes).

        Returns:
            float32 for state inputs and uint8 for pixels, shape ``shape`` or
            ``(batch, *shape)``.
        """
        return check_observation(self, obs, batch="any" if batched else None,
                                 where="ObservationSpec.flatten")


def check_observation_layout(
    spec: ObservationSpec, obs: Any, *, batch: int | str | None = None, where: str
) -> int | None:
    """Checks an observation's Dict keys, dtypes and shapes without converting it.

    Works on anything with ``shape`` and ``dtype`` (numpy arrays, torch tensors on any device):
    the SB3 features extractor checks torch batches with it. :func:`check_observation` is the
    same check for numpy input, followed by the flattening.

    Args:
        spec: What the checkpoint expects.
        obs: An array (Box) or a mapping of arrays (Dict).
        batch: ``None`` for one observation, an int for exactly that many, ``"any"`` for a
            batch of any size ``N >= 1``.
        where: Who checks (e.g. ``"LatentObservationWrapper"``); every message starts with it.

    Returns:
        The batch size, or ``None`` for one observation.

    Raises:
        TypeError: For a Box where a Dict is expected or the reverse, or a dtype that is not a
            real number (bool, complex, object, string), naming the entry.
        ValueError: For a missing or unknown Dict key, an entry of the wrong shape or size, or a
            batch of the wrong size (also one entry's), naming the entry.

    Example:
        >>> import torch
        >>> spec = ObservationSpec((3,), "float32", ("a", "b"), {"a": (), "b": (2,)})
        >>> check_observation_layout(spec, {"a": torch.zeros(4), "b": torch.zeros(4, 2)},
        ...                          batch="any", where="example")
        4
    """
    parts = entries(spec, obs, where)
    for key, value in parts.items():
        check_kind(value.dtype, key, where)
    return batch_of(spec, {k: tuple(v.shape) for k, v in parts.items()}, batch, where)


def check_observation(
    spec: ObservationSpec, obs: Any, *, batch: int | str | None = None, where: str
) -> np.ndarray:
    """The flat model input of a raw observation (or a batch), after checking it completely.

    The one observation check of latentwrap: both wrappers, the SB3 ``VecEnv`` wrapper, the
    encoder and the MPPI controller run it. It refuses, naming the entry:

    - a Dict observation that lacks a key or has one the checkpoint does not know;
    - a dtype that is not a real number: bool, complex (never silently its real part), object,
      string; for pixel checkpoints also float frames and integers outside 0-255;
    - an entry whose shape is not the checkpoint's: each entry is checked, not only the total
      size, so entries with swapped sizes are refused. Accepted as the same entry: its shape up
      to axes of size 1 (``()`` for ``(1,)``, as :class:`ScalarEntriesAsVectors` makes them)
      and its raveled form; a Box observation must have its exact shape;
    - a batch of the wrong size (``batch=n``), on the whole observation or on any one entry.

    Args:
        spec: What the checkpoint expects (``Checkpoint.observation_spec``).
        obs: One observation as the env gives it (an array, or a dict of arrays), or a batch:
            ``(N, *shape)``, or a dict of ``(N, ...)`` arrays.
        batch: ``None`` for one observation, an int for exactly that many (a vector env's
            ``num_envs``), ``"any"`` for a batch of any size ``N >= 1``.
        where: Who checks (e.g. ``"LatentObservationVectorWrapper (num_envs=3)"``); every
            message starts with it.

    Returns:
        float32 for state inputs and uint8 for pixels, of shape ``spec.shape`` or
        ``(N, *spec.shape)``; Dict entries are concatenated in ``spec.keys`` order.

    Raises:
        TypeError: For a Box where a Dict is expected or the reverse, or a dtype that is not a
            real number.
        ValueError: For a missing or unknown Dict key, a shape or batch size that does not fit,
            or pixel values outside 0-255.

    Example:
        >>> spec = ObservationSpec((5,), "float32", ("pos", "vel"), {"pos": (3,), "vel": (2,)})
        >>> check_observation(spec, {"pos": [1, 2, 3], "vel": [4, 5]}, where="example").tolist()
        [1.0, 2.0, 3.0, 4.0, 5.0]
        >>> check_observation(spec, {"pos": [1, 2], "vel": [3, 4, 5]}, where="example")
        Traceback (most recent call last):
        ...
        ValueError: example: Dict observation entry 'pos' has shape (2,) where the checkpoint \
expects (3,): the observation flattens to shape (5,), expected (5,); entry shapes are \
{'pos': (2,), 'vel': (3,)}, the checkpoint expects {'pos': (3,), 'vel': (2,)}
    """
    out_dtype = np.uint8 if spec.pixels else np.float32
    parts = {k: entry_array(spec, v, k, where) for k, v in entries(spec, obs, where).items()}
    n = batch_of(spec, {k: v.shape for k, v in parts.items()}, batch, where)
    if spec.keys is None:
        return parts[None].astype(out_dtype, copy=False)
    if n is None:
        flat = [p.reshape(-1) for p in parts.values()]
        return np.concatenate(flat).astype(out_dtype, copy=False)
    return np.concatenate([p.reshape(n, -1) for p in parts.values()],
                          axis=1).astype(out_dtype, copy=False)


class ScalarEntriesAsVectors(
    gym.ObservationWrapper[dict[str, Any], ActType, dict[str, Any]],
    gym.utils.RecordConstructorArgs,
):
    """Reshapes every scalar (shape ``()``) entry of a Dict observation to shape ``(1,)``.

    SB3's ``DictReplayBuffer`` indexes each entry as ``obs[batch, env, :]``, which fails with an
    ``IndexError`` on a shape-``()`` entry (DMC walker's ``height``, checked with SB3 2.9). Wrap
    such an env before giving it to an SB3 agent with ``"MultiInputPolicy"``; checkpoints accept
    the reshaped entries (an entry's size is what they check), and the latents are unchanged.

    Args:
        env: An env with a ``Dict`` observation space of ``Box`` entries.

    Raises:
        TypeError: If the observation space is not a ``Dict``.

    Example:
        >>> from collections import OrderedDict
        >>> from gymnasium.spaces import Box, Dict
        >>> from latentwrap.observation.spec import ScalarEntriesAsVectors
        >>> space = Dict(OrderedDict(height=Box(-1, 1, ()), speed=Box(-1, 1, (2,))))
        >>> ScalarEntriesAsVectors.reshape_space(space)["height"].shape
        (1,)
    """

    def __init__(self, env: gym.Env[dict[str, Any], ActType]) -> None:
        if not isinstance(env.observation_space, gym.spaces.Dict):
            raise TypeError(
                f"ScalarEntriesAsVectors needs a Dict observation space, got "
                f"{env.observation_space}; Box observations need no reshaping"
            )
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.ObservationWrapper.__init__(self, env)
        self.observation_space = self.reshape_space(env.observation_space)
        self._scalars = tuple(k for k, sub in env.observation_space.spaces.items()
                              if sub.shape == ())

    @staticmethod
    def reshape_space(space: gym.spaces.Dict) -> gym.spaces.Dict:
        """``space`` with each shape-``()`` Box entry made ``(1,)``, keys in the same order."""
        entries: OrderedDict[str, gym.Space] = OrderedDict()  # a plain dict would get sorted
        for key, sub in space.spaces.items():
            if isinstance(sub, gym.spaces.Box) and sub.shape == ():
                sub = gym.spaces.Box(sub.low.reshape(1), sub.high.reshape(1), (1,), sub.dtype)
            entries[key] = sub
        return gym.spaces.Dict(entries)

    def observation(self, observation: Mapping[str, Any]) -> dict[str, Any]:
        """The observation with its scalar entries as one-element arrays."""
        out = dict(observation)
        for key in self._scalars:
            out[key] = np.asarray(out[key]).reshape(1)
        return out
