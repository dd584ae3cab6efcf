"""Pixel pretraining end to end on a tiny budget: frames stored once, checkpoint records the
pixel settings, and the wrapper encodes the rebuilt pixel env."""

from __future__ import annotations

import numpy as np
import torch

from latentwrap import LatentObservationWrapper, load_checkpoint, make_env_from_checkpoint
from pretrain.config import Config
from pretrain.trainer import Trainer

torch.set_num_threads(1)


def test_pixel_ddpg_run_writes_a_pixel_checkpoint_the_wrapper_uses(tmp_path) -> None:
    cfg = Config(env="dm_control/cartpole-swingup-v0", pixels=True, image_size=32, steps=120,
                 eval_every=120, eval_episodes=1, seed_episodes=0, batch_size=4, hidden_dim=16,
                 inverse_dynamics=True, out=str(tmp_path))
    trainer = Trainer(cfg, progress=False)
    # the buffer keeps single frames (3 channels), not the 9-channel stacks
    assert trainer.buffer.obs_shape == (3, 32, 32)
    assert trainer.buffer.stacked_obs_shape == (9, 32, 32)
    result = trainer.run()
    assert result["env_step"] == 120

    ckpt = load_checkpoint(tmp_path)
    assert ckpt.config["pixels"] == {"size": 32, "frame_stack": 3, "camera_id": 0}
    assert ckpt.model.pixels and ckpt.model.inverse_dynamics is not None
    env = LatentObservationWrapper(make_env_from_checkpoint(ckpt), ckpt)
    z, _ = env.reset(seed=0)
    assert z.shape == (ckpt.model.latent_dim,) and np.isfinite(z).all()


def test_pixel_dynamics_run_plans_from_pixels(tmp_path) -> None:
    from latentwrap import MPPIController

    planner = {"population": 8, "elites": 2, "iterations": 1, "horizon": 2}
    cfg = Config(env="dm_control/cartpole-swingup-v0", mode="dynamics", pixels=True,
                 image_size=32, steps=160, eval_every=160, eval_episodes=1, seed_episodes=0,
                 batch_size=4, hidden_dim=16, planner=planner, out=str(tmp_path))
    trainer = Trainer(cfg, progress=False)
    assert cfg.resolved().planner["population"] == 8  # explicit settings beat the pixel preset
    assert Config(pixels=True).resolved().planner == {"population": 1000, "elites": 100,
                                                       "iterations": 10}
    trainer.run()
    ckpt = load_checkpoint(tmp_path)
    env = make_env_from_checkpoint(ckpt)
    assert env.observation_space.shape == (9, 32, 32)
    controller = MPPIController(ckpt, seed=0, **planner)
    obs, _ = env.reset(seed=0)
    action = controller.act(obs)
    assert action.shape == env.action_space.shape and np.all(np.abs(action) <= 1.0)
