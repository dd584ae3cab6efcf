"""Building envs as a checkpoint was trained on them: observation specs, Dict flattening,
action repeat, and the rebuild-from-checkpoint path that users and the pipeline share.

Example:
    >>> import gymnasium as gym
    >>> from latentwrap.envs import ObservationSpec
    >>> space = gym.spaces.Dict({"b": gym.spaces.Box(-1, 1, (2,)), "a": gym.spaces.Box(-1, 1, ())})
    >>> spec = ObservationSpec.from_space(space)
    >>> spec.keys, spec.shape
    (('a', 'b'), (3,))
    >>> spec.flatten({"a": 1.0, "b": [2.0, 3.0]}).tolist()
    [1.0, 2.0, 3.0]
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import torch

__all__ = [
    "ObservationSpec",
    "ActionRepeat",
    "make_env",
    "make_env_from_checkpoint",
    "require_box_actions",
    "resolve_device",
]


def resolve_device(device: str | torch.device = "auto") -> torch.device:
    """``"auto"`` is CUDA when available, else CPU; anything else is passed to ``torch.device``.

    Example:
        >>> resolve_device("cpu")
        device(type='cpu')
    """
    if isinstance(device, str) and device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


def require_box_actions(space: gym.Space, what: str) -> gym.spaces.Box:
    """Returns ``space`` if it is a bounded ``Box``, else raises ``TypeError``/``ValueError``.

    Args:
        space: An action space.
        what: Who needs it, for the message (e.g. ``"ActionRepeat"``).
    """
    if not isinstance(space, gym.spaces.Box):
        raise TypeError(
            f"{what} needs a continuous Box action space, got {space}; TCRL models continuous "
            "control, so discrete action spaces are not supported"
        )
    if not (np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))):
        raise ValueError(
            f"{what} needs finite action bounds, got low={space.low} high={space.high}; wrap the "
            "env with gymnasium.wrappers.ClipAction/RescaleAction to give it finite bounds"
        )
    return space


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


class ActionRepeat(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Repeats each action ``repeat`` times, summing rewards; stops early when the episode ends.

    Args:
        env: Env with a ``Box`` action space.
        repeat: Env steps per agent step (>= 1).

    Raises:
        TypeError: If the action space is not a ``Box``, or ``repeat`` is not an integer.
        ValueError: If ``repeat < 1``.

    Example:
        >>> env = ActionRepeat(gym.make("Pendulum-v1"), repeat=2)
        >>> _ = env.reset(seed=0)
        >>> _, reward, *_ = env.step(env.action_space.sample())
    """

    def __init__(self, env: gym.Env, repeat: int) -> None:
        require_box_actions(env.action_space, "ActionRepeat")
        if not isinstance(repeat, (int, np.integer)) or isinstance(repeat, bool):
            raise TypeError(f"repeat must be an integer >= 1, got {type(repeat).__name__} "
                            f"{repeat!r}")
        if repeat < 1:
            raise ValueError(f"repeat must be an integer >= 1, got {repeat!r}")
        gym.utils.RecordConstructorArgs.__init__(self, repeat=int(repeat))
        gym.Wrapper.__init__(self, env)
        self.repeat = int(repeat)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        """Steps ``repeat`` times (fewer if the episode ends); ``info["env_steps"]`` says how
        many were taken."""
        total, taken = 0.0, 0
        while taken < self.repeat:
            obs, reward, terminated, truncated, info = self.env.step(action)
            total += float(reward)
            taken += 1
            if terminated or truncated:
                break
        info = {**info, "env_steps": taken}
        return obs, total, terminated, truncated, info


def _register_dm_control(env_id: str) -> None:
    if env_id.startswith("dm_control/"):
        # `import shimmy` imports dm_control, which fixes its GL backend from MUJOCO_GL and, with
        # EGL, loads Mesa right away: choose the backend (egl, else osmesa) and import torch's
        # compiler stack (triton) before that; see latentwrap.pixels for why.
        from latentwrap.pixels import prepare_rendering

        prepare_rendering()
        import shimmy  # noqa: F401  (registers the dm_control/ namespace)


def make_env(
    env_id: str,
    *,
    action_repeat: int = 1,
    pixels: Mapping[str, Any] | None = None,
    **kwargs: Any,
) -> gym.Env:
    """Builds ``env_id`` with the observation handling and action repeat latentwrap trains with.

    ``dm_control/<domain>-<task>-v0`` ids are registered through shimmy on demand.

    Args:
        env_id: Any registered Gymnasium id with a Box action space.
        action_repeat: Env steps per agent step.
        pixels: Pixel settings (``frame_stack``, ``size``, ``camera_id``), or ``None`` for states.
        **kwargs: Passed to ``gymnasium.make``.

    Raises:
        TypeError: For a non-Box action space.
        NotImplementedError: For pixel settings while ``latentwrap.pixels`` is missing.

    Example:
        >>> env = make_env("Pendulum-v1", action_repeat=2)
        >>> env.observation_space.shape
        (3,)
    """
    _register_dm_control(env_id)
    if pixels:
        try:
            from latentwrap.pixels import make_pixel_env
        except ModuleNotFoundError as exc:
            if exc.name != "latentwrap.pixels":
                raise
            raise NotImplementedError(
                f"pixel settings {dict(pixels)} need latentwrap.pixels, which this version of "
                "latentwrap does not include; use a state checkpoint (no pixel settings)"
            ) from exc

        # the repeat goes under the pixel wrappers: one render per agent step, and stacked
        # frames one agent step apart, as the replay buffer stacks them
        return make_pixel_env(env_id, action_repeat=action_repeat, **pixels, **kwargs)
    env = gym.make(env_id, **kwargs)
    try:
        require_box_actions(env.action_space, f"env {env_id!r}")
    except (TypeError, ValueError):
        env.close()
        raise
    if action_repeat != 1:
        env = ActionRepeat(env, action_repeat)
    return env


def make_env_from_checkpoint(ckpt: Any, **kwargs: Any) -> gym.Env:
    """Rebuilds the env a checkpoint was trained on: id, action repeat, observation handling.

    Args:
        ckpt: A checkpoint path or a loaded :class:`latentwrap.checkpoint.Checkpoint`.
        **kwargs: Extra ``gymnasium.make`` arguments (e.g. ``render_mode``).

    Raises:
        ValueError: If the checkpoint records no env id.
    """
    from latentwrap.checkpoint import Checkpoint, load_checkpoint

    ckpt = ckpt if isinstance(ckpt, Checkpoint) else load_checkpoint(ckpt)
    env_cfg = ckpt.config["env"]
    if not env_cfg.get("id"):
        raise ValueError("this checkpoint records no env id; build the env yourself")
    merged = {**env_cfg.get("kwargs", {}), **kwargs}
    return make_env(
        env_cfg["id"], action_repeat=int(env_cfg.get("action_repeat", 1)),
        pixels=ckpt.config.get("pixels") or None, **merged,
    )

