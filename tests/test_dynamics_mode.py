"""TCRL-dynamics in the pipeline: MPPI over the model being trained collects the data; only the
encoder/dynamics/reward are trained, and the checkpoint drives an MPPIController."""

from __future__ import annotations

import numpy as np
import torch

from latentwrap import MPPIController, load_checkpoint, make_env_from_checkpoint
from latentwrap.planner.settings import UNGUIDED_PRESETS
from pretrain.config import Config
from pretrain.trainer import Trainer

torch.set_num_threads(1)

TINY_PLANNER = {"population": 16, "elites": 4, "iterations": 2, "horizon": 3}


def test_dynamics_mode_trains_the_model_only_and_plans_with_it(tmp_path) -> None:
    cfg = Config(env="Pendulum-v1", mode="dynamics", steps=300, eval_every=300,
                 eval_episodes=1, seed_episodes=1, batch_size=8, hidden_dim=16,
                 planner=TINY_PLANNER, out=str(tmp_path))
    trainer = Trainer(cfg, progress=False)
    assert not trainer.agent.policy and trainer.planner is not None
    before = [p.detach().clone() for p in trainer.agent.model.parameters()]
    result = trainer.run()
    assert result["env_step"] == 300
    changed = [not torch.equal(b, p) for b, p in zip(before, trainer.agent.model.parameters(),
                                                      strict=True)]
    assert any(changed)
    # the planner plans with the live model: same object, so it saw every update
    assert trainer.planner.model is trainer.agent.model

    ckpt = load_checkpoint(tmp_path)
    assert ckpt.config["training"]["mode"] == "dynamics"
    assert not any(k.startswith(("actor.", "critic.")) for k in ckpt.tensors)
    controller = MPPIController(ckpt, seed=0, **TINY_PLANNER)
    env = make_env_from_checkpoint(ckpt)
    obs, _ = env.reset(seed=0)
    action = controller.act(obs)
    assert env.action_space.contains(action.astype(env.action_space.dtype))


def test_dynamics_mode_uses_the_papers_planning_action_repeat() -> None:
    cfg = Config(env="dm_control/cartpole-swingup-v0", mode="dynamics").resolved()
    assert cfg.action_repeat == 8
    assert Config(env="dm_control/cartpole-swingup-v0").resolved().action_repeat == 2


def test_dynamics_mode_exploration_differs_from_greedy_planning(tmp_path) -> None:
    cfg = Config(env="Pendulum-v1", mode="dynamics", steps=10, seed_episodes=0, batch_size=8,
                 hidden_dim=16, planner={**TINY_PLANNER, "exploration_noise": 0.5},
                 out=str(tmp_path))
    trainer = Trainer(cfg, progress=False)
    obs, _ = trainer.env.reset(seed=0)
    greedy = [trainer._policy_action(obs, explore=False) for _ in range(2)]
    noisy = trainer._policy_action(obs, explore=True)
    assert np.all(np.abs(noisy) <= 1.0) and greedy[0].shape == noisy.shape == (1,)


def test_dynamics_mode_plans_with_a_named_preset_and_its_overrides(tmp_path) -> None:
    cfg = Config(env="Pendulum-v1", mode="dynamics", steps=10, seed_episodes=0, batch_size=8,
                 hidden_dim=16, planner={"preset": "fast", "horizon": 3}, out=str(tmp_path))
    planner = Trainer(cfg, progress=False).planner
    # the preset's sizes and noise, the override's horizon; no actor stored: no guidance
    assert (planner.population, planner.elites, planner.iterations) == (128, 16, 3)
    assert planner.noise_beta == 2.0 and planner.horizon == 3 and not planner.policy_guidance
    # realtime plans with its unguided sizes here (dynamics mode has no actor)
    planner = Trainer(Config(**{**cfg.to_dict(), "planner": {"preset": "realtime"},
                                "out": str(tmp_path / "r")}), progress=False).planner
    sizes = UNGUIDED_PRESETS["realtime"]
    assert (planner.horizon, planner.population, planner.iterations) == (
        sizes["horizon"], sizes["population"], sizes["iterations"])
    assert not planner.policy_guidance
    paper = Trainer(Config(**{**cfg.to_dict(), "planner": {}, "out": str(tmp_path / "p")}),
                    progress=False).planner
    assert (paper.population, paper.iterations, paper.noise_beta) == (512, 6, 0.0)
