"""Pixel envs: rendered stacks, their order against the replay buffer, checkpoints, GL setup."""

from __future__ import annotations

import ctypes.util
import importlib.util
import os
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env

from conftest import FakeEnv
from latentwrap import LatentObservationWrapper, WorldModel, make_env_from_checkpoint
from latentwrap.checkpoint.format import save_checkpoint
from latentwrap.envs import rendering as pixels_module
from latentwrap.envs.dmc import dmc_install_command
from latentwrap.envs.make import make_env
from latentwrap.envs.pixels import (
    ConcatFrameStack,
    ResizedRenderObservation,
    make_pixel_env,
    resize_frame,
)
from latentwrap.envs.rendering import select_gl_backend
from pretrain.data.buffer import ReplayBuffer

torch.set_num_threads(1)

CARTPOLE = "dm_control/cartpole-swingup-v0"
SIZE = 32
PIXELS = {"size": SIZE, "frame_stack": 3, "camera_id": 0}


class FramesEnv(gym.Env):
    """Renders ``(8, 8, 3)`` frames whose channel ``c`` at step ``t`` holds ``10 * t + c``."""

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(self, render_mode: str | None = None, episode_length: int = 100) -> None:
        self.render_mode = render_mode
        self.episode_length = episode_length
        self.observation_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.t = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(2, np.float32), {}

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        self.t += 1
        return np.zeros(2, np.float32), 1.0, False, self.t >= self.episode_length, {}

    def render(self) -> np.ndarray:
        frame = np.empty((8, 8, 3), np.uint8)
        frame[...] = 10 * self.t + np.arange(3, dtype=np.uint8)
        return frame


FRAMES_ID = "LatentwrapTest/Frames-v0"
if FRAMES_ID not in gym.registry:
    gym.register(FRAMES_ID, entry_point=FramesEnv)


@pytest.fixture(scope="module")
def pixel_env() -> Iterator[gym.Env]:
    env = make_pixel_env(CARTPOLE, size=SIZE, frame_stack=3)
    yield env
    env.close()


# ---------------------------------------------------------------------------------------------
# Observations


def test_dmc_pixel_obs_shape_dtype_and_space(pixel_env: gym.Env) -> None:
    space = pixel_env.observation_space
    assert space == spaces.Box(0, 255, (9, SIZE, SIZE), np.uint8)
    obs, _ = pixel_env.reset(seed=0)
    assert obs.shape == (9, SIZE, SIZE) and obs.dtype == np.uint8 and space.contains(obs)
    assert obs.std() > 0  # a real image, not a blank buffer
    assert (obs[:3] == obs[3:6]).all() and (obs[3:6] == obs[6:]).all()  # reset padding
    for _ in range(3):
        newer, *_ = pixel_env.step(pixel_env.action_space.sample())
        assert space.contains(newer)
        np.testing.assert_array_equal(newer[:6], obs[3:])  # shifted forward, newest last
        obs = newer
    # The newest frame is what render() shows, channels first.
    np.testing.assert_array_equal(obs[-3:], pixel_env.render().transpose(2, 0, 1))


def test_stack_order_and_padding_on_distinct_frames() -> None:
    env = make_pixel_env(FRAMES_ID, size=4, frame_stack=3)  # 8x8 frames area-resized to 4x4
    assert env.observation_space.shape == (9, 4, 4)
    obs, _ = env.reset(seed=0)
    stacks = [obs]
    for _ in range(4):
        stacks.append(env.step(env.action_space.sample())[0])
    for t, stack in enumerate(stacks):
        for i in range(3):  # slot i holds frame t - 2 + i, clamped at the reset frame
            frame_t = max(t - 2 + i, 0)
            for c in range(3):
                assert (stack[3 * i + c] == 10 * frame_t + c).all(), (t, i, c)


@pytest.mark.parametrize("source", ["frames", "dmc"])
def test_stacks_equal_the_replay_buffers_stacks(source: str, pixel_env: gym.Env) -> None:
    steps = 6
    env = make_pixel_env(FRAMES_ID, size=4) if source == "frames" else pixel_env
    single = (3, *env.observation_space.shape[1:])
    # horizon = episode length: every window runs to the episode's end, and its start t is
    # recoverable from its mask, t = steps - sum(mask).
    buffer = ReplayBuffer(single, env.action_space.shape[0], obs_dtype=torch.uint8,
                          horizon=steps, n_step=2, frame_stack=3, capacity=16)
    obs, _ = env.reset(seed=1)
    stacks = [obs]
    buffer.start_episode(obs[-3:])  # only the newest frame goes to the buffer
    for step in range(steps):
        action = env.action_space.sample()
        obs, reward, *_ = env.step(action)
        stacks.append(obs)
        buffer.add(action, reward, obs[-3:], terminated=False, truncated=step == steps - 1)

    batch = buffer.sample(64, generator=torch.Generator().manual_seed(0))
    starts = steps - batch.mask.sum(0).long()
    assert set(starts.tolist()) == set(range(steps))  # every start was drawn
    for b, t in enumerate(starts.tolist()):
        for h in range(steps + 1):
            np.testing.assert_array_equal(batch.obs[h, b].numpy(), stacks[min(t + h, steps)])
        np.testing.assert_array_equal(batch.nstep_obs[b].numpy(), stacks[min(t + 2, steps)])


def test_check_env_passes_on_the_pixel_env() -> None:
    env = make_pixel_env(CARTPOLE, size=SIZE)
    try:
        # The render check would open each declared render mode, "human" (a window) included.
        check_env(env, skip_render_check=True)
    finally:
        env.close()
    # The spec records the pixel wrappers, so the env can be rebuilt from it.
    rebuilt = env.spec.make()
    assert rebuilt.observation_space == env.observation_space
    rebuilt.close()


def test_action_repeat_is_applied_under_the_pixel_wrappers() -> None:
    env = make_pixel_env(FRAMES_ID, size=4, action_repeat=3)
    obs, _ = env.reset(seed=0)
    obs, reward, *_ = env.step(env.action_space.sample())
    assert reward == 3.0
    # The stack holds frames one agent step (3 env steps) apart: t = 0, 0, 3.
    assert [int(obs[3 * i, 0, 0]) for i in range(3)] == [0, 0, 30]


def test_make_env_stacks_frames_one_agent_step_apart() -> None:
    env = make_env(FRAMES_ID, action_repeat=3, pixels={"size": 4, "frame_stack": 3})
    env.reset(seed=0)
    obs, *_ = env.step(env.action_space.sample())
    assert [int(obs[3 * i, 0, 0]) for i in range(3)] == [0, 0, 30]


def test_resize_frame_is_an_area_mean() -> None:
    frame = np.arange(6 * 6 * 3, dtype=np.uint8).reshape(6, 6, 3)
    out = resize_frame(frame, 3, 2)
    expected = frame.reshape(3, 2, 2, 3, 3).astype(float).mean(axis=(1, 3))
    np.testing.assert_array_equal(out, np.rint(expected).astype(np.uint8))
    assert resize_frame(frame, 6, 6) is frame
    up = resize_frame(np.array([[[0], [100]]], dtype=np.uint8), 1, 4)
    assert up[0, :, 0].tolist() == [0, 0, 100, 100]


# ---------------------------------------------------------------------------------------------
# Checkpoints


def _pixel_checkpoint(tmp_path: Path, env: gym.Env) -> tuple[Path, WorldModel]:
    model = WorldModel(env.observation_space.shape, 1, latent_dim=8, hidden_dims=(16,),
                       inverse_dynamics=True)
    file = save_checkpoint(tmp_path / "pix", model, observation_space=env.observation_space,
                           action_space=env.action_space, env_id=CARTPOLE, action_repeat=1,
                           pixels=PIXELS)
    return file, model


def test_latent_wrapper_on_a_pixel_checkpoint(tmp_path: Path, pixel_env: gym.Env) -> None:
    file, model = _pixel_checkpoint(tmp_path, pixel_env)
    env = make_env_from_checkpoint(file)
    try:
        assert env.observation_space == pixel_env.observation_space
        wrapped = LatentObservationWrapper(env, file, device="cpu")
        z, _ = wrapped.reset(seed=0)
        raw, _ = env.reset(seed=0)  # same seed, same frames
        assert z.shape == (8,) and z.dtype == np.float32
        with torch.no_grad():
            expected = model.encode(torch.from_numpy(raw).unsqueeze(0))[0].numpy()
        np.testing.assert_allclose(z, expected, rtol=1e-5, atol=1e-5)
        z, *_ = wrapped.step(wrapped.action_space.sample())
        assert wrapped.observation_space.contains(z)
    finally:
        env.close()


def test_pixel_checkpoint_refuses_a_state_env_and_vice_versa(
    tmp_path: Path, pixel_env: gym.Env
) -> None:
    file, _ = _pixel_checkpoint(tmp_path, pixel_env)
    # Same shape, float dtype: the dtype-kind check.
    float_env = FakeEnv(spaces.Box(-np.inf, np.inf, (9, SIZE, SIZE), np.float32),
                        spaces.Box(-1.0, 1.0, (1,), np.float32))
    with pytest.raises(ValueError, match="dtype float32 cannot stand for the checkpoint's uint8"):
        LatentObservationWrapper(float_env, file, device="cpu")
    # dm_control's state observation (a Dict) for a pixel checkpoint.
    state_env = make_env(CARTPOLE)
    try:
        with pytest.raises(TypeError, match="expects a Box observation"):
            LatentObservationWrapper(state_env, file, device="cpu")
        # ... and a state checkpoint refuses the pixel env.
        state_file = save_checkpoint(
            tmp_path / "state", WorldModel((5,), 1, latent_dim=8, hidden_dims=(16,)),
            observation_space=state_env.observation_space, action_space=state_env.action_space,
            env_id=CARTPOLE,
        )
        with pytest.raises(TypeError, match="expects a Dict observation"):
            LatentObservationWrapper(pixel_env, state_file, device="cpu")
    finally:
        state_env.close()
    # A float checkpoint of the same 3-D shape refuses uint8 frames.
    float_file = save_checkpoint(
        tmp_path / "float", WorldModel((9, SIZE, SIZE), 1, latent_dim=8, hidden_dims=(16,)),
        observation_space=float_env.observation_space, action_space=float_env.action_space,
    )
    with pytest.raises(ValueError, match="dtype uint8 cannot stand for the checkpoint's float32"):
        LatentObservationWrapper(pixel_env, float_file, device="cpu")


# ---------------------------------------------------------------------------------------------
# Argument checks


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"size": 0}, ValueError, "size must be an int >= 1"),
        ({"size": 32.0}, TypeError, "size must be an int"),
        ({"frame_stack": 0}, ValueError, "frame_stack must be an int >= 1"),
        ({"action_repeat": True}, TypeError, "action_repeat must be an int"),
        ({"camera_id": 1.5}, TypeError, "camera_id must be an int or a camera name"),
        ({"render_mode": "human"}, ValueError, "render_mode='rgb_array'"),
    ],
)
def test_make_pixel_env_refuses_bad_arguments(kwargs: dict, error: type, match: str) -> None:
    with pytest.raises(error, match=match):
        make_pixel_env(FRAMES_ID, **kwargs)


def test_camera_id_is_for_dm_control_only() -> None:
    with pytest.raises(ValueError, match="applies to dm_control envs only"):
        make_pixel_env(FRAMES_ID, camera_id=1)


def test_render_kwargs_may_not_contradict_size() -> None:
    with pytest.raises(ValueError, match="contradict size=32"):
        make_pixel_env(CARTPOLE, size=32, render_kwargs={"height": 64})


def test_wrappers_refuse_bad_envs() -> None:
    with pytest.raises(ValueError, match="render_mode='rgb_array'"):
        ResizedRenderObservation(FramesEnv(render_mode=None), size=4)
    with pytest.raises(ValueError, match="cannot tell the render size"):
        ResizedRenderObservation(FramesEnv(render_mode="rgb_array"))
    with pytest.raises(TypeError, match="needs a Box observation space"):
        ConcatFrameStack(FakeEnv(), 3)
    with pytest.raises(ValueError, match="k must be an int >= 1"):
        ConcatFrameStack(FramesEnv(), 0)


# ---------------------------------------------------------------------------------------------
# GL backend selection


@pytest.fixture
def fresh_gl(monkeypatch: pytest.MonkeyPatch) -> Callable[[Callable[[str], bool]], list[str]]:
    """Makes select_gl_backend act as before dm_control's import, with a fake probe."""
    monkeypatch.delitem(sys.modules, "dm_control._render", raising=False)
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.setattr(pixels_module, "_has_dm_control", lambda: True)

    def install(works: Callable[[str], bool]) -> list[str]:
        tried: list[str] = []

        def probe(backend: str) -> bool:
            tried.append(backend)
            return works(backend)

        monkeypatch.setattr(pixels_module, "_probe", probe)
        return tried

    return install


def test_without_dm_control_nothing_is_probed_and_mujoco_gl_stays_unset(
        fresh_gl: Callable, monkeypatch: pytest.MonkeyPatch) -> None:
    # MuJoCo's own renderer (Gymnasium's MuJoCo envs) then chooses; no "disable" is forced on it
    tried = fresh_gl(lambda backend: True)
    monkeypatch.setattr(pixels_module, "_has_dm_control", lambda: False)
    assert select_gl_backend() == "unset" and tried == []
    assert "MUJOCO_GL" not in os.environ


def test_select_gl_backend_prefers_egl_then_osmesa(fresh_gl: Callable) -> None:
    tried = fresh_gl(lambda backend: True)
    assert select_gl_backend() == "egl" and tried == ["egl"]
    assert os.environ["MUJOCO_GL"] == "egl"


def test_select_gl_backend_falls_back_to_osmesa(fresh_gl: Callable) -> None:
    tried = fresh_gl(lambda backend: backend == "osmesa")
    assert select_gl_backend() == "osmesa" and tried == ["egl", "osmesa"]
    assert os.environ["MUJOCO_GL"] == "osmesa"


def test_select_gl_backend_disables_rendering_when_nothing_works(fresh_gl: Callable) -> None:
    fresh_gl(lambda backend: False)
    with pytest.warns(RuntimeWarning, match="apt-get install libosmesa6"):
        assert select_gl_backend() == "disable"
    assert os.environ["MUJOCO_GL"] == "disable"


def test_select_gl_backend_keeps_the_users_choice(
    fresh_gl: Callable, monkeypatch: pytest.MonkeyPatch
) -> None:
    tried = fresh_gl(lambda backend: True)
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    assert select_gl_backend() == "osmesa" and tried == []


@pytest.mark.skipif(ctypes.util.find_library("OSMesa") is None, reason="needs libosmesa6")
@pytest.mark.skipif(importlib.util.find_spec("dm_control") is None,
                    reason=f"needs the dmc extra ({dmc_install_command()}): dm_control probes")
def test_real_fallback_to_osmesa_when_egl_is_broken() -> None:
    # Without a vendor library, libglvnd's EGL cannot initialise; OSMesa still renders.
    # (dm_control's EGL renderer, imported by this process, set PYOPENGL_PLATFORM=egl.)
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    env["__EGL_VENDOR_LIBRARY_FILENAMES"] = "/nonexistent/egl_vendor.json"
    code = ("from latentwrap.envs.rendering import select_gl_backend, _probe\n"
            "print(_probe('egl'), select_gl_backend())\n")
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          timeout=120, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.split()[-2:] == ["False", "osmesa"], done.stdout
