"""Quickstart: pretrain a TCRL checkpoint on a DMC task, then wrap the env with it.

    python examples/quickstart.py                  # cartpole-swingup, 20k env steps
    python examples/quickstart.py --quick          # a tiny run that only checks the plumbing

It trains with ``python -m pretrain``'s machinery, wraps the rebuilt env with
``LatentObservationWrapper`` and prints the latent observations of a few steps.
"""

from __future__ import annotations

import argparse

import numpy as np

from latentwrap import LatentObservationWrapper, load_checkpoint, make_env_from_checkpoint
from pretrain.config import Config
from pretrain.trainer import Trainer


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="dm_control/cartpole-swingup-v0")
    p.add_argument("--steps", type=int, default=20_000)
    p.add_argument("--out", default="runs/quickstart")
    p.add_argument("--quick", action="store_true", help="tiny model and budget (CI)")
    args = p.parse_args()

    cfg = Config(env=args.env, steps=args.steps, out=args.out, eval_every=args.steps,
                 eval_episodes=3)
    if args.quick:
        cfg = Config(env=args.env, steps=2_000, out=args.out, eval_every=2_000, eval_episodes=1,
                     seed_episodes=1, hidden_dim=32, batch_size=32)
    result = Trainer(cfg, progress=not args.quick).run()
    print(f"pretrained {result['env_step']} env steps, eval return {result['eval_return']:.1f}")

    # Use 1: wrap the env the checkpoint was trained on, and read latents instead of states.
    ckpt = load_checkpoint(args.out)
    env = LatentObservationWrapper(make_env_from_checkpoint(ckpt), ckpt)
    z, _ = env.reset(seed=0)
    for t in range(3):
        z, reward, *_ = env.step(env.action_space.sample())
        print(f"step {t}: latent[:4] {np.round(z[:4], 3)}  |z| {np.linalg.norm(z):.2f}  "
              f"reward {reward:.3f}")
    print(f"observation space: {env.observation_space}")


if __name__ == "__main__":
    main()
