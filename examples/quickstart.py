"""Quickstart: latentwrap at work in about a minute on a CPU.

    python examples/quickstart.py                  # shipped checkpoint, then a 6,000-step pretrain
    python examples/quickstart.py --quick          # a tiny pretrain that only checks the plumbing

1. Loads the shipped cartpole-swingup checkpoint, wraps the env with ``LatentObservationWrapper``
   and prints the latent space; runs the checkpoint's DDPG actor on latents and random actions
   from the same starts, and prints both returns.
2. Pretrains a small TCRL model on ``Pendulum-v1`` (the same machinery as ``python -m pretrain``),
   prints its evaluation returns beside random actions', and wraps the env with the new
   checkpoint.

Where the checkpoint's env is a DeepMind Control Suite task and the ``dmc`` extra is not
installed, step 1 is left out with one line that gives the command installing the extra on this
Python; step 2 needs no DMC and runs all the same.
"""

from __future__ import annotations

import argparse
import shutil
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from latentwrap import LatentObservationWrapper, load_checkpoint, make_env_from_checkpoint
from latentwrap.envs.dmc import dmc_install_command, missing_dmc
from latentwrap.policy import load_policy
from pretrain.config import Config
from pretrain.trainer import Trainer

SHIPPED = "cartpole-swingup"
#: What a previous run of this script leaves in ``--out``; replaced on the next run.
RUN_FILES = ("config.json", "eval.csv", "losses.csv", "episodes.csv", "latentwrap.safetensors",
             "resume.safetensors", "provenance.json", "tb")


def episode_return(env: gym.Env, act: Callable[[np.ndarray], np.ndarray], seed: int) -> float:
    """The return of one episode from ``env.reset(seed=seed)``, acting with ``act(obs)``."""
    obs, _ = env.reset(seed=seed)
    total, done = 0.0, False
    while not done:
        obs, reward, terminated, truncated, _ = env.step(act(obs))
        total += float(reward)
        done = bool(terminated or truncated)
    return total


def use_shipped_checkpoint(path: str, episodes: int) -> bool:
    """Wraps the checkpoint's env and compares its DDPG actor with random actions.

    Args:
        path: A checkpoint's file or directory, or a zoo name.
        episodes: Episodes for the actor and for random actions, from the same starts.

    Returns:
        Whether it ran: False, after one line that says how to install what is missing, where
        the checkpoint's env is a DeepMind Control Suite task and the ``dmc`` extra is absent.
    """
    ckpt = load_checkpoint(path)
    env_id = ckpt.config["env"]["id"]
    missing = missing_dmc(env_id)
    if missing:
        print(f"checkpoint {path}: {env_id} needs the dmc extra ({' and '.join(missing)} not "
              f"installed), skipped; install it with: {dmc_install_command()}")
        return False
    env = LatentObservationWrapper(make_env_from_checkpoint(ckpt), ckpt)
    print(f"checkpoint {path}: {ckpt.config['env']['id']}, "
          f"{ckpt.config['training'].get('env_steps')} env steps, "
          f"action repeat {ckpt.action_repeat}")
    print(f"  raw observation space: {env.env.observation_space}")
    print(f"  latent observation space: {env.observation_space}")
    z, _ = env.reset(seed=0)
    print(f"  first latent[:5]: {np.round(z[:5], 3)}  |z| {np.linalg.norm(z):.2f}")

    actor, _ = load_policy(ckpt)
    low, high = ckpt.action_low, ckpt.action_high

    def ddpg(z: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            a = actor(torch.as_tensor(z).unsqueeze(0))[0].numpy()
        return low + (a + 1.0) * 0.5 * (high - low)  # the actor acts in [-1, 1]

    env.action_space.seed(0)
    seeds = range(episodes)
    actor_returns = [episode_return(env, ddpg, s) for s in seeds]
    random_returns = [episode_return(env, lambda _: env.action_space.sample(), s) for s in seeds]
    print(f"  DDPG actor on latents, {episodes} episode(s): return "
          f"{np.mean(actor_returns):.1f}   random actions: {np.mean(random_returns):.1f}")
    return True


def pretrain_small(out: Path, steps: int, threads: int, quick: bool) -> None:
    """A small TCRL run on Pendulum-v1, then the env wrapped with its checkpoint."""
    for name in RUN_FILES:  # a previous run of this script: start afresh
        target = out / name
        if target.is_dir():
            shutil.rmtree(target)
        elif target.exists():
            target.unlink()
    # Small model, fast exploration decay and a higher learning rate, so that Pendulum's
    # evaluation return rises within a few thousand env steps; every evaluation from the same
    # starts, so that the returns compare with each other and with random actions'.
    cfg = Config(env="Pendulum-v1", steps=steps, out=str(out), seed=1, threads=threads,
                 hidden_dim=64, batch_size=64, lr=1e-3, seed_episodes=2,
                 std_duration=max(steps // 3, 1), eval_every=max(steps // 6, 200),
                 eval_episodes=1 if quick else 3, eval_fixed_starts=True)
    print(f"\npretraining on {cfg.env}: {steps} env steps, hidden {cfg.hidden_dim}, "
          f"batch {cfg.batch_size} -> {out}")
    trainer = Trainer(cfg, progress=not quick)
    result = trainer.run()

    # Random actions from the evaluation's own starts: the bar the evaluations should clear.
    env = trainer.eval_env
    env.action_space.seed(0)
    random_return = np.mean([
        episode_return(env, lambda _: env.action_space.sample(), trainer.eval_seed(i))
        for i in range(cfg.eval_episodes)
    ])
    for row in trainer.eval_rows:
        print(f"  env step {row['env_step']:>6}: eval return {row['eval_return']:8.1f}")
    print(f"  random actions, same starts: {random_return:8.1f}")
    print(f"pretrained {result['env_step']} env steps, eval return {result['eval_return']:.1f}")

    # Use the new checkpoint: the env it was trained on, observed through its latent.
    ckpt = load_checkpoint(out)
    env = LatentObservationWrapper(make_env_from_checkpoint(ckpt), ckpt)
    env.action_space.seed(0)
    z, _ = env.reset(seed=0)
    for t in range(3):
        z, reward, *_ = env.step(env.action_space.sample())
        print(f"  step {t}: latent[:4] {np.round(z[:4], 3)}  |z| {np.linalg.norm(z):.2f}  "
              f"reward {reward:.3f}")
    print(f"observation space: {env.observation_space}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ckpt", default=SHIPPED, help=f"checkpoint to load first (default {SHIPPED})")
    p.add_argument("--steps", type=int, default=6_000, help="env steps to pretrain Pendulum-v1")
    p.add_argument("--out", default="runs/quickstart", help="directory of the new checkpoint")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    p.add_argument("--quick", action="store_true", help="1 episode and 600 env steps (CI)")
    args = p.parse_args()

    out = Path(args.out)
    if out.exists() and any(out.iterdir()) and not (out / "config.json").is_file():
        p.error(f"{out} exists and is not a pretraining run; pass another --out")
    torch.set_num_threads(args.threads)
    use_shipped_checkpoint(args.ckpt, episodes=1 if args.quick else 2)
    pretrain_small(out, 600 if args.quick else args.steps, args.threads, args.quick)


if __name__ == "__main__":
    main()
