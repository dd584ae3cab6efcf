"""Shared test fixtures: fake envs (no simulator) and tiny checkpoints saved in ``tmp_path``."""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from latentwrap import ObservationSpec, WorldModel, save_checkpoint

# Walker-like entries, listed in a custom (non-alphabetical) order, with a scalar () entry.
DICT_ENTRIES: tuple[tuple[str, tuple[int, ...]], ...] = (
    ("velocity", (3,)),
    ("height", ()),
    ("orientations", (2, 2)),
)


def dict_space(
    entries: Sequence[tuple[str, tuple[int, ...]]] = DICT_ENTRIES, dtype: Any = np.float64
) -> spaces.Dict:
    """A Dict space that iterates its keys in exactly the order given.

    ``spaces.Dict`` sorts the keys of a plain dict; an ``OrderedDict`` keeps its order.
    """
    return spaces.Dict(
        OrderedDict((k, spaces.Box(-np.inf, np.inf, shape, dtype)) for k, shape in entries)
    )


def dict_obs(space: spaces.Dict, t: int) -> dict[str, np.ndarray]:
    """A deterministic observation: a function of the key name and ``t`` only, not of the order.

    Different keys get different values, so a permuted flattening changes the result.
    """
    obs = {}
    for key, sub in space.spaces.items():
        base = sum(map(ord, key)) % 17 / 10.0
        values = base + 0.3 * np.arange(int(np.prod(sub.shape))) - 0.05 * t
        obs[key] = np.sin(values).reshape(sub.shape).astype(sub.dtype)
    return obs


class FakeEnv(gym.Env):
    """A tiny env with any observation space: counts its steps, reward = steps taken so far.

    Args:
        observation_space: Any space; observations come from ``obs_fn`` or the defaults below.
        action_space: Defaults to ``Box(-1, 1, (2,))``.
        episode_length: ``step`` number at which the episode ends.
        end: ``"terminated"`` or ``"truncated"``.
        obs_fn: ``obs_fn(t) -> observation``; default: :func:`dict_obs` for Dict spaces,
            a deterministic ramp for Box spaces.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        observation_space: spaces.Space | None = None,
        action_space: spaces.Space | None = None,
        *,
        episode_length: int = 1000,
        end: str = "terminated",
        obs_fn: Callable[[int], Any] | None = None,
    ) -> None:
        self.observation_space = observation_space if observation_space is not None else (
            dict_space()
        )
        self.action_space = action_space if action_space is not None else spaces.Box(
            -1.0, 1.0, (2,), np.float32
        )
        self.episode_length = episode_length
        self.end = end
        self.obs_fn = obs_fn
        self.t = 0
        self.total_steps = 0
        self.actions: list[Any] = []

    def _obs(self) -> Any:
        if self.obs_fn is not None:
            return self.obs_fn(self.t)
        space = self.observation_space
        if isinstance(space, spaces.Dict):
            return dict_obs(space, self.t)
        assert isinstance(space, spaces.Box)
        ramp = np.linspace(-1.0, 1.0, int(np.prod(space.shape))) + 0.01 * self.t
        if np.issubdtype(space.dtype, np.integer):
            ramp = (ramp + 1.0) * 100.0
        return ramp.reshape(space.shape).astype(space.dtype)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {}

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        self.t += 1
        self.total_steps += 1
        self.actions.append(action)
        done = self.t >= self.episode_length
        terminated = done and self.end == "terminated"
        truncated = done and self.end == "truncated"
        return self._obs(), float(self.t), terminated, truncated, {"t": self.t}


def tiny_model(spec: ObservationSpec, action_dim: int, **kwargs: Any) -> WorldModel:
    """A small world model (fast to build and run) for an observation spec."""
    kwargs.setdefault("latent_dim", 8)
    kwargs.setdefault("hidden_dims", (16, 16))
    return WorldModel(spec.shape, action_dim, **kwargs)


def save_for_env(
    path: Path, env: gym.Env, *, model: WorldModel | None = None, **kwargs: Any
) -> tuple[Path, WorldModel]:
    """Saves a (tiny, random) checkpoint fitting ``env``'s spaces; returns its file and model."""
    spec = ObservationSpec.from_space(env.observation_space)
    model = model if model is not None else tiny_model(spec, env.action_space.shape[0])
    file = save_checkpoint(
        path, model, observation_space=env.observation_space, action_space=env.action_space,
        **kwargs,
    )
    return file, model


@pytest.fixture
def fake_dict_env() -> FakeEnv:
    """A FakeEnv with a walker-like Dict observation (custom key order, a scalar entry)."""
    return FakeEnv(dict_space())


@pytest.fixture
def dict_checkpoint(tmp_path: Path, fake_dict_env: FakeEnv) -> tuple[Path, WorldModel]:
    """A tiny checkpoint saved in ``tmp_path`` for :func:`fake_dict_env`: (file, model)."""
    return save_for_env(tmp_path / "dict_ckpt", fake_dict_env, env_id=None)


class NaNRewardEnv(FakeEnv):
    """Box observations; the reward turns NaN after ``nan_after`` steps of this instance."""

    def __init__(self, nan_after: int = 150) -> None:
        super().__init__(spaces.Box(-1.0, 1.0, (3,), np.float32), episode_length=50,
                         end="truncated", obs_fn=lambda t: np.full(3, np.sin(t), np.float32))
        self.nan_after = nan_after

    def step(self, action: Any) -> Any:
        obs, reward, terminated, truncated, info = super().step(action)
        reward = float("nan") if self.total_steps > self.nan_after else reward / 50.0
        return obs, reward, terminated, truncated, info
