"""Pixel observations: rendered RGB frames, channels first, stacked.

:func:`make_pixel_env` builds an env whose observations are uint8 stacks
``(3 * frame_stack, size, size)`` of its rendered frames, the newest frame LAST in the channel
order, padded at reset by repeating the reset frame. This is exactly how
:class:`pretrain.data.buffer.ReplayBuffer` with ``frame_stack=k`` rebuilds stacks from single frames
(frames ``t-k+1 .. t`` concatenated on axis 0, padded with the episode's first frame), so a
trainer pushes only the newest frame ``obs[-3:]`` of each observation into the buffer.
The GL set-up rendering needs lives in :mod:`latentwrap.envs.rendering`.

Example:
    >>> import gymnasium as gym
    >>> env = ConcatFrameStack(gym.make("Pendulum-v1"), 2)
    >>> obs, _ = env.reset(seed=0)
    >>> obs.shape
    (6,)
    >>> env = make_pixel_env("dm_control/cartpole-swingup-v0", size=32)  # doctest: +SKIP
    >>> env.observation_space.shape, env.observation_space.dtype  # doctest: +SKIP
    ((9, 32, 32), dtype('uint8'))
"""

from __future__ import annotations

import collections
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium.core import ActType, ObsType

from latentwrap.envs.action_repeat import CountedRepeatAction
from latentwrap.envs.dmc import DMC_PREFIX, require_dmc
from latentwrap.envs.rendering import (
    NO_RENDERER,
    gl_backend,
    prepare_rendering,
    register_dm_control,
)
from latentwrap.validation import check_int

__all__ = [
    "ConcatFrameStack",
    "ResizedRenderObservation",
    "make_pixel_env",
    "resize_frame",
]

_POSITIVE = "an int >= 1"


# --------------------------------------------------------------------------------------------
# Wrappers


_resize_weights: dict[tuple[int, int], np.ndarray] = {}


def _area_weights(src: int, dst: int) -> np.ndarray:
    """``(dst, src)`` matrix whose row ``i`` averages the source pixels under output pixel ``i``."""
    key = (src, dst)
    if key not in _resize_weights:
        edges = np.arange(dst + 1) * (src / dst)  # output pixel i covers [edges[i], edges[i+1])
        lo, hi = edges[:-1, None], edges[1:, None]
        pixel = np.arange(src)[None, :]
        overlap = np.clip(np.minimum(hi, pixel + 1) - np.maximum(lo, pixel), 0.0, None)
        _resize_weights[key] = (overlap / overlap.sum(1, keepdims=True)).astype(np.float32)
    return _resize_weights[key]


def resize_frame(frame: np.ndarray, height: int, width: int) -> np.ndarray:
    """Area resize of an ``(H, W, C)`` uint8 frame to ``(height, width, C)``, in numpy.

    Each output pixel is the mean of the source area it covers (exact box filter for any ratio;
    upscaling repeats pixels, blending at fractional edges). Returns ``frame`` itself when the
    size already matches.

    Example:
        >>> frame = np.arange(16, dtype=np.uint8).reshape(4, 4, 1) * 10
        >>> resize_frame(frame, 2, 2)[..., 0].tolist()
        [[25, 45], [105, 125]]
    """
    if frame.shape[:2] == (height, width):
        return frame
    rows = _area_weights(frame.shape[0], height)
    cols = _area_weights(frame.shape[1], width)
    out = np.einsum("ih,hwc,jw->ijc", rows, frame.astype(np.float32), cols, optimize=True)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def _render_size(env: gym.Env) -> tuple[int, int] | None:
    """The frame size an env renders at, if it says so without rendering."""
    unwrapped = env.unwrapped
    kwargs = getattr(unwrapped, "render_kwargs", None)  # shimmy's dm_control envs
    if isinstance(kwargs, dict) and "height" in kwargs and "width" in kwargs:
        return int(kwargs["height"]), int(kwargs["width"])
    height, width = getattr(unwrapped, "height", None), getattr(unwrapped, "width", None)
    if isinstance(height, int) and isinstance(width, int):  # gymnasium's MuJoCo envs
        return height, width
    return None


class ResizedRenderObservation(
    gym.ObservationWrapper[np.ndarray, ActType, ObsType], gym.utils.RecordConstructorArgs
):
    """Replaces the observation by the rendered RGB frame, channels first: ``Box(0, 255,
    (3, H, W), uint8)``.

    The env must have been made with ``render_mode="rgb_array"``. Frames that are not
    ``(height, width)`` are area-resized (:func:`resize_frame`). Where
    ``gymnasium.wrappers.AddRenderObservation(env, render_only=True)`` passes the frame on as
    rendered, ``(H, W, 3)``, this wrapper resizes it and puts the channels first, as the
    model's CNN takes it.

    Args:
        env: An env with ``render_mode == "rgb_array"``.
        size: Output ``size`` or ``(height, width)``; ``None`` takes the env's own render size
            (shimmy's ``render_kwargs``, or ``height``/``width`` attributes of MuJoCo envs).

    Raises:
        ValueError: If the env does not render ``rgb_array`` frames, or ``size`` is ``None`` and
            the env does not say its render size.
        TypeError: If ``size`` is not an int or a pair of ints.

    Example:
        >>> import gymnasium as gym
        >>> raw = gym.make("InvertedPendulum-v5", render_mode="rgb_array")  # doctest: +SKIP
        >>> env = ResizedRenderObservation(raw, size=16)  # doctest: +SKIP
        >>> obs, _ = env.reset(seed=0)  # doctest: +SKIP
        >>> obs.shape, obs.dtype  # doctest: +SKIP
        ((3, 16, 16), dtype('uint8'))
    """

    def __init__(
        self, env: gym.Env[ObsType, ActType], size: int | tuple[int, int] | None = None
    ) -> None:
        if env.render_mode != "rgb_array":
            raise ValueError(
                f"ResizedRenderObservation needs an env made with render_mode='rgb_array', got "
                f"render_mode={env.render_mode!r}; use gymnasium.make(id, render_mode='rgb_array')"
                " or latentwrap.envs.pixels.make_pixel_env"
            )
        if size is None:
            shape = _render_size(env)
            if shape is None:
                raise ValueError(
                    f"cannot tell the render size of {env.unwrapped}; pass size=(height, width)"
                )
        elif isinstance(size, (tuple, list)) and len(size) == 2:
            shape = (check_int("size[0]", size[0], minimum=1, expected=_POSITIVE),
                     check_int("size[1]", size[1], minimum=1, expected=_POSITIVE))
        else:
            side = check_int("size", size, minimum=1, expected=_POSITIVE)
            shape = (side, side)
        gym.utils.RecordConstructorArgs.__init__(self, size=list(shape))
        gym.ObservationWrapper.__init__(self, env)
        self.height, self.width = shape
        self.observation_space = gym.spaces.Box(0, 255, (3, *shape), np.uint8)

    def observation(self, observation: ObsType) -> np.ndarray:
        """The current rendered frame ``(3, H, W)`` (``observation`` itself is ignored)."""
        frame = np.asarray(self.env.render())
        if frame.ndim != 3 or frame.shape[2] not in (3, 4):
            raise ValueError(f"render() returned shape {frame.shape}, expected (H, W, 3) RGB")
        if frame.dtype != np.uint8:
            frame = np.clip(frame, 0, 255).astype(np.uint8)
        frame = resize_frame(frame[..., :3], self.height, self.width)
        return np.ascontiguousarray(frame.transpose(2, 0, 1))


class ConcatFrameStack(
    gym.Wrapper[np.ndarray, ActType, np.ndarray, ActType], gym.utils.RecordConstructorArgs
):
    """Concatenates the last ``k`` observations on axis 0, the newest LAST; reset pads by
    repeating the reset observation.

    Matches :class:`pretrain.data.buffer.ReplayBuffer` with ``frame_stack=k`` (not
    ``gymnasium.wrappers.FrameStackObservation``, which adds a new leading axis instead).

    Args:
        env: An env with a ``Box`` observation space of at least one dimension.
        k: Observations stacked (>= 1).

    Raises:
        TypeError: For a non-Box observation space or a non-integer ``k``.
        ValueError: For ``k < 1`` or a 0-d observation space.

    Example:
        >>> import gymnasium as gym
        >>> env = ConcatFrameStack(gym.make("Pendulum-v1"), 3)
        >>> obs, _ = env.reset(seed=0)
        >>> bool((obs[:3] == obs[6:]).all())  # padded with the reset observation
        True
        >>> newer, *_ = env.step(env.action_space.sample())
        >>> bool((newer[3:6] == obs[6:]).all())  # shifted towards the front, newest last
        True
    """

    def __init__(self, env: gym.Env[np.ndarray, ActType], k: int) -> None:
        k = check_int("k", k, minimum=1, expected=_POSITIVE)
        space = env.observation_space
        if not isinstance(space, gym.spaces.Box):
            raise TypeError(f"ConcatFrameStack needs a Box observation space, got {space}")
        if len(space.shape) == 0:
            raise ValueError(
                "ConcatFrameStack concatenates on axis 0; the observation space is 0-d")
        gym.utils.RecordConstructorArgs.__init__(self, k=k)
        gym.Wrapper.__init__(self, env)
        self.k = k
        self.observation_space = gym.spaces.Box(
            np.concatenate([space.low] * k), np.concatenate([space.high] * k), dtype=space.dtype
        )
        self._frames: collections.deque[np.ndarray] = collections.deque(maxlen=k)

    def _stacked(self) -> np.ndarray:
        return np.concatenate(self._frames, axis=0)

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        self._frames.extend([np.asarray(obs)] * self.k)
        return self._stacked(), info

    def step(self, action: ActType) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._frames.append(np.asarray(obs))
        return self._stacked(), reward, terminated, truncated, info


# --------------------------------------------------------------------------------------------
# Building pixel envs


def make_pixel_env(
    env_id: str,
    *,
    size: int = 64,
    frame_stack: int = 3,
    camera_id: int | str = 0,
    action_repeat: int = 1,
    **kwargs: Any,
) -> gym.Env:
    """Builds ``env_id`` with observations ``(3 * frame_stack, size, size)`` uint8, newest frame
    last.

    ``dm_control/...`` ids render through shimmy at ``size`` from camera ``camera_id``. Any other
    Gymnasium env with an ``rgb_array`` render mode works too; its frames are area-resized to
    ``size`` (pass its own camera arguments in ``kwargs``).

    Before the first env exists this imports torch's compiler stack and picks the GL backend
    (:func:`latentwrap.envs.rendering.prepare_rendering`).

    The wrappers, inside out: ``CountedRepeatAction`` (when ``action_repeat > 1``), then
    :class:`ResizedRenderObservation`, then :class:`ConcatFrameStack`: only the last frame of each
    repeated action is rendered, and the stack holds frames one AGENT step apart, as the replay
    buffer's stacks do. Do not wrap the result in another ``CountedRepeatAction``.

    Args:
        env_id: A Gymnasium id; ``dm_control/<domain>-<task>-v0`` for DMC.
        size: Frame height and width.
        frame_stack: Frames stacked.
        camera_id: DMC camera (index or name); other envs take it only as 0 (their default).
        action_repeat: Env steps per agent step, applied under the pixel wrappers.
        **kwargs: Passed to ``gymnasium.make`` (``render_mode`` may only be ``"rgb_array"``).

    Raises:
        TypeError: For a non-integer size, frame stack or action repeat.
        ValueError: For non-positive sizes, another render mode, a camera for a non-DMC env.
        RuntimeError: For a dm_control id when no OpenGL backend works on this machine.

    Example:
        >>> env = make_pixel_env("dm_control/cartpole-swingup-v0", size=32)  # doctest: +SKIP
        >>> obs, _ = env.reset(seed=0)  # doctest: +SKIP
        >>> obs.shape, obs.dtype  # doctest: +SKIP
        ((9, 32, 32), dtype('uint8'))
    """
    size = check_int("size", size, minimum=1, expected=_POSITIVE)
    frame_stack = check_int("frame_stack", frame_stack, minimum=1, expected=_POSITIVE)
    action_repeat = check_int("action_repeat", action_repeat, minimum=1, expected=_POSITIVE)
    if isinstance(camera_id, bool) or not isinstance(camera_id, (int, np.integer, str)):
        raise TypeError(f"camera_id must be an int or a camera name, got {camera_id!r}")
    render_mode = kwargs.pop("render_mode", "rgb_array")
    if render_mode != "rgb_array":
        raise ValueError(
            f"pixel envs render with render_mode='rgb_array', got {render_mode!r}; call "
            "env.render() on the pixel env to get its latest frame"
        )

    require_dmc(env_id)  # names the dmc extra before the GL probe (which needs dm_control)
    prepare_rendering()
    if env_id.startswith(DMC_PREFIX):
        register_dm_control(env_id)
        backend = gl_backend()
        if backend is None or backend.lower() in NO_RENDERER:
            raise RuntimeError(
                f"dm_control rendering is disabled (MUJOCO_GL={backend!r}), so pixel "
                "observations are unavailable; install EGL (apt-get install libegl1 "
                "libgl1-mesa-dri) or OSMesa (apt-get install libosmesa6) and unset MUJOCO_GL, "
                "or set it to 'egl' or 'osmesa'"
            )
        render_kwargs = {"height": size, "width": size, "camera_id": camera_id}
        extra = kwargs.pop("render_kwargs", None) or {}
        clash = {k: v for k, v in extra.items() if k in render_kwargs and render_kwargs[k] != v}
        if clash:
            raise ValueError(
                f"render_kwargs {clash} contradict size={size}, camera_id={camera_id!r}; pass "
                "those as make_pixel_env arguments instead"
            )
        env = gym.make(env_id, render_mode="rgb_array",
                       render_kwargs={**extra, **render_kwargs}, **kwargs)
    else:
        if camera_id != 0:
            raise ValueError(
                f"camera_id={camera_id!r} applies to dm_control envs only; pass {env_id!r}'s own "
                "camera argument through the keyword arguments (e.g. camera_name=...)"
            )
        env = gym.make(env_id, render_mode="rgb_array", **kwargs)
    try:
        if action_repeat > 1:
            env = CountedRepeatAction(env, action_repeat)
        env = ResizedRenderObservation(env, size=size)
        return ConcatFrameStack(env, frame_stack)
    except (TypeError, ValueError):
        env.close()
        raise
