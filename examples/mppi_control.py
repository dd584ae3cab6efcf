"""Planning-only control (TCRL-dynamics): MPPI over a learned latent model, no policy, no value.

    python examples/mppi_control.py                        # cartpole-swingup, 100k env steps of
                                                           # dynamics pretraining (hours on a CPU)
    python examples/mppi_control.py --ckpt runs/cartpole-dyn
    python examples/mppi_control.py --quick                # tiny run that checks the plumbing

It pretrains in dynamics mode (the planner itself collects the data) or takes ``--ckpt``, then
controls the env the checkpoint was trained on with ``MPPIController``: once by hand
(``reset``/``act`` in a loop), then through SB3's ``evaluate_policy`` on a ``DummyVecEnv``, which
calls the controller's SB3-style ``predict``. Returns are the env's own (rewards summed over the
action repeat).
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from latentwrap import load_checkpoint, make_env_from_checkpoint
from latentwrap.planner.controller import MPPIController
from pretrain.config import Config
from pretrain.trainer import Trainer

#: A tiny planner for --quick (the defaults are the paper's: 512 samples, 64 elites, 6 rounds).
QUICK_PLANNER = {"population": 64, "elites": 8, "iterations": 2, "horizon": 5}


def pretrain(args: argparse.Namespace) -> str:
    """Trains a dynamics-mode checkpoint into ``args.out`` and returns its directory."""
    if args.quick:
        cfg = Config(env=args.env, mode="dynamics", steps=2_000, out=args.out, seed=args.seed,
                     eval_every=2_000, eval_episodes=1, seed_episodes=1, hidden_dim=32,
                     batch_size=32, threads=1, planner=dict(QUICK_PLANNER))
    else:
        cfg = Config(env=args.env, mode="dynamics", steps=args.steps, out=args.out,
                     seed=args.seed, eval_every=max(1, args.steps // 10), eval_episodes=5)
    start = time.time()
    result = Trainer(cfg, progress=not args.quick).run()
    print(f"pretrained (dynamics mode) {result['env_step']} env steps in "
          f"{time.time() - start:.0f} s, planner eval return {result['eval_return']:.1f}; "
          f"checkpoint in {args.out}")
    return args.out


def planner_settings(ckpt: Any, quick: bool) -> dict[str, Any]:
    """The planner the checkpoint was trained with (its recorded ``Config.planner``)."""
    if quick:
        return dict(QUICK_PLANNER)
    training = load_checkpoint(ckpt).config.get("training", {})
    return dict((training.get("config") or {}).get("planner") or {})


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="dm_control/cartpole-swingup-v0",
                   help="task to pretrain on (ignored with --ckpt)")
    p.add_argument("--steps", type=int, default=100_000, help="pretraining env steps")
    p.add_argument("--ckpt", help="plan with this checkpoint instead of pretraining")
    p.add_argument("--out", default="runs/mppi_control", help="where to pretrain")
    p.add_argument("--episodes", type=int, default=5, help="evaluate_policy episodes")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--quick", action="store_true", help="tiny model and budget (tests, CI)")
    p.add_argument("--threads", type=int, default=None,
                   help="torch CPU threads (1 when other jobs share the cores)")
    args = p.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.quick:
        torch.set_num_threads(1)
        args.episodes = 1

    ckpt = args.ckpt or pretrain(args)
    settings = planner_settings(ckpt, args.quick)
    controller = MPPIController(ckpt, seed=args.seed, **settings)
    print(f"planner: horizon {controller.horizon}, population {controller.population}, elites "
          f"{controller.elites}, iterations {controller.iterations}")

    # By hand: one act per model step, in the env built as the model was trained.
    env = make_env_from_checkpoint(ckpt)
    obs, _ = env.reset(seed=args.seed)
    controller.reset()
    total, steps, done, start = 0.0, 0, False, time.time()
    while not done:
        obs, reward, terminated, truncated, _ = env.step(controller.act(obs))
        total += float(reward)
        steps += 1
        done = terminated or truncated
    per_step = (time.time() - start) / steps * 1000
    print(f"MPPI by hand: return {total:.1f} in {steps} agent steps ({per_step:.1f} ms/step)")

    # Through SB3: evaluate_policy calls controller.predict(obs, state, episode_start, ...).
    venv = DummyVecEnv([lambda: Monitor(make_env_from_checkpoint(ckpt))])
    venv.seed(args.seed)
    returns, lengths = evaluate_policy(controller, venv, n_eval_episodes=args.episodes,
                                       deterministic=True, return_episode_rewards=True)
    print(f"MPPI via evaluate_policy: mean return {np.mean(returns):.1f} +/- "
          f"{np.std(returns):.1f} over {args.episodes} episodes ({int(np.mean(lengths))} "
          f"agent steps each)")


if __name__ == "__main__":
    main()
