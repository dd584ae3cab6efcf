"""Observations as the model sees them: the spec a checkpoint records (shape, dtype, Dict key
order) and how a raw env observation is flattened to it.

Example:
    >>> import gymnasium as gym
    >>> from latentwrap.observation import ObservationSpec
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

__all__ = ["ObservationSpec", "ScalarEntriesAsVectors"]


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
                if math.prod(got) != math.prod(self.key_shapes[key]):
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

        Dict entries may come raveled or reshaped, as :meth:`flatten` accepts them.

        Raises:
            TypeError: For a non-dict observation where a Dict one is expected.
            ValueError: For shapes (or Dict keys) that fit neither one observation nor a batch.

        Example:
            >>> spec = ObservationSpec((3,), "float32")
            >>> spec.is_batched(np.zeros(3)), spec.is_batched(np.zeros((5, 3)))
            (False, True)
        """
        spec = self
        fix = (
            "pass one observation or a batch from an env built by "
            "latentwrap.make_env_from_checkpoint"
        )
        if spec.keys is None:
            shape = np.shape(obs)
            if shape == spec.shape:
                return False
            if len(shape) == len(spec.shape) + 1 and shape[1:] == spec.shape and shape[0] > 0:
                return True
            raise ValueError(
                f"observation has shape {shape}; the checkpoint expects {spec.shape} for one "
                f"observation or (N, {', '.join(map(str, spec.shape))}) for a batch; {fix}"
            )
        if not isinstance(obs, Mapping):
            raise TypeError(
                f"the checkpoint expects a dict observation with keys {list(spec.keys)}, got "
                f"{type(obs).__name__}"
            )
        missing = [k for k in spec.keys if k not in obs]
        if missing:
            raise ValueError(f"the observation lacks Dict key(s) {missing}; {fix}")
        shapes = {k: np.shape(obs[k]) for k in spec.keys}
        want = spec.key_shapes
        if all(shapes[k] == want[k] for k in spec.keys):
            return False
        leads = {s[0] for s in shapes.values() if len(s) > 0}
        if len(leads) == 1 and all(s[1:] == want[k] for k, s in shapes.items()):
            return True
        # Entries may come raveled or reshaped (ObservationSpec accepts equal sizes).
        if all(math.prod(shapes[k]) == math.prod(want[k]) for k in spec.keys):
            return False
        if len(leads) == 1 and all(
            len(s) > 0 and math.prod(s[1:]) == math.prod(want[k]) for k, s in shapes.items()
        ):
            return True
        raise ValueError(
            f"Dict observation entries have shapes {shapes}; the checkpoint expects "
            f"{dict(want)} for one observation, or each with a leading batch size N; {fix}"
        )

    def flatten(self, obs: Any, *, batched: bool = False) -> np.ndarray:
        """One model input from a raw observation (or a batch with ``batched=True``).

        Returns float32 for state inputs and uint8 for pixels, shape ``shape`` or
        ``(batch, *shape)``.
        """
        out_dtype = np.uint8 if self.pixels else np.float32
        if self.keys is None:
            arr = np.asarray(obs, dtype=out_dtype)
            expected = (arr.shape[0], *self.shape) if batched and arr.ndim else self.shape
            if arr.shape != expected:
                raise ValueError(f"observation has shape {arr.shape}, expected {expected}")
            return arr
        if not isinstance(obs, Mapping):
            raise TypeError(f"expected a dict observation with keys {list(self.keys)}, got "
                            f"{type(obs).__name__}")
        if batched:
            parts = [np.asarray(obs[k], dtype=out_dtype) for k in self.keys]
            n = parts[0].shape[0] if parts[0].ndim else 0
            flat = np.concatenate([p.reshape(n, -1) for p in parts], axis=1)
            expected = (n, *self.shape)
        else:
            flat = np.concatenate(
                [np.asarray(obs[k], dtype=out_dtype).ravel() for k in self.keys]
            )
            expected = self.shape
        # Entries of the wrong size would otherwise shift every later entry silently.
        if flat.shape != expected:
            sizes = {k: tuple(np.shape(obs[k])) for k in self.keys}
            raise ValueError(
                f"Dict observation flattens to shape {flat.shape}, expected {expected}; entry "
                f"shapes are {sizes}, the checkpoint expects {dict(self.key_shapes)}"
            )
        return flat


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
        >>> from latentwrap.observation import ScalarEntriesAsVectors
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
