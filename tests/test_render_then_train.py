"""Render first, then train: the order that crashed with a CUDA build of torch.

With the CUDA build of torch, rendering once (which loads Mesa's GL and its LLVM) and then
taking the first Adam step (which imports triton) segfaulted the process, under EGL and OSMesa
alike; importing torch and triton before the first render did not. ``make_pixel_env`` therefore
imports torch's compiler stack (``torch._dynamo``, and ``triton`` where installed) before any GL
library is loaded.

The CPU build of torch used here has no triton, so this test cannot reproduce the crash itself:
it guards the ORDER. It runs the user's sequence (build a pixel env, reset/step/render, build a
world model, consistency loss with inverse dynamics, backward, a first Adam step) in a
subprocess, so that a segfault shows up as a failed return code rather than a dead test runner,
and it checks in ``sys.modules`` (which keeps import order) that the compiler stack was imported
before dm_control's renderer and PyOpenGL.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

SENTINEL = "RENDER_THEN_TRAIN_OK"

SCRIPT = textwrap.dedent(
    f"""
    import sys

    import numpy as np
    import torch

    torch.set_num_threads(1)
    from latentwrap.envs.make import make_env
    from latentwrap.model import WorldModel, consistency_loss

    # 1. Render: build a pixel env, reset, step, render.
    env = make_env("dm_control/cartpole-swingup-v0", action_repeat=1,
                   pixels={{"size": 32, "frame_stack": 3, "camera_id": 0}})
    obs, _ = env.reset(seed=0)
    frames, actions, rewards = [obs], [], []
    for _ in range(3):
        action = env.action_space.sample()
        obs, reward, *_ = env.step(action)
        frames.append(obs)
        actions.append(action)
        rewards.append(reward)
    assert env.render().shape == (32, 32, 3)

    # 2. Train: world model on the rendered observations, backward, first Adam step.
    model = WorldModel(obs.shape, 1, latent_dim=8, hidden_dims=(16,), inverse_dynamics=True)
    window = torch.from_numpy(np.stack(frames)).unsqueeze(1).repeat(1, 2, 1, 1, 1)
    acts = torch.tensor(np.stack(actions), dtype=torch.float32).unsqueeze(1).repeat(1, 2, 1)
    rews = torch.tensor(rewards, dtype=torch.float32).unsqueeze(1).repeat(1, 2)
    loss, parts = consistency_loss(model, window, acts, rews)
    assert "inverse" in parts and torch.isfinite(loss)
    loss.backward()
    optim = torch.optim.Adam(model.parameters(), lr=1e-3)
    optim.step()
    env.close()

    # The guard: torch's compiler stack was imported before any GL module.
    order = list(sys.modules)
    gl = [order.index(m) for m in ("dm_control._render", "OpenGL") if m in order]
    assert gl, "no GL module was imported: did the env render?"
    compiler = [order.index(m) for m in ("torch._dynamo", "triton") if m in order]
    assert "torch._dynamo" in order and max(compiler) < min(gl), (
        [m for m in order if m in ("torch._dynamo", "triton", "dm_control._render", "OpenGL")])
    print("{SENTINEL}")
    """
)


def test_render_then_adam_step_in_a_subprocess() -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(
        [sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=240, env=env,
        check=False,
    )
    report = (f"return code {done.returncode}\nstdout:\n{done.stdout}\n"
              f"stderr:\n{done.stderr[-3000:]}")
    assert done.returncode == 0, report  # a segfault is -11
    assert SENTINEL in done.stdout, report
