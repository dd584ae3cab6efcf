"""Random-policy returns: the floor a learning figure has to beat.

    python benchmarks/random_baseline.py --env dm_control/reacher-easy-v0 --episodes 20
    python benchmarks/random_baseline.py --env dm_control/cartpole-swingup-v0 --action-repeat 8

Acts with uniform random actions in the env's bounds (``latentwrap.make_env``, at the given
action repeat, which changes what "random" means: one random action held for R env steps), from
seeded resets, and prints the mean and std of the episode returns; the last line is
``random return MEAN +/- STD``. ``--out FILE`` also writes the figures with their provenance as
JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from provenance import cpu_model, git_revision

from latentwrap import make_env


def random_returns(env_id: str, *, episodes: int, action_repeat: int, seed: int) -> list[float]:
    """Episode returns of uniform random actions, episode ``i`` reset with ``seed + i``."""
    env = make_env(env_id, action_repeat=action_repeat)
    env.action_space.seed(seed)
    returns = []
    for i in range(episodes):
        env.reset(seed=seed + i)
        total, done = 0.0, False
        while not done:
            _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
            total += float(reward)
            done = bool(terminated or truncated)
        returns.append(total)
    env.close()
    return returns


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="dm_control/cartpole-swingup-v0")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--action-repeat", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", help="also write the figures as JSON here")
    args = p.parse_args(argv)
    if args.episodes <= 0 or args.action_repeat <= 0:
        p.error("--episodes and --action-repeat must be positive")
    returns = random_returns(args.env, episodes=args.episodes,
                             action_repeat=args.action_repeat, seed=args.seed)
    mean, std = float(np.mean(returns)), float(np.std(returns))
    if args.out:
        record = {"command": " ".join(["python", "benchmarks/random_baseline.py", *sys.argv[1:]]),
                  "git_revision": git_revision(), "machine": cpu_model(),
                  "date": time.strftime("%Y-%m-%d %H:%M:%S"), "env": args.env,
                  "action_repeat": args.action_repeat, "episodes": args.episodes,
                  "seed": args.seed, "returns": [round(r, 3) for r in returns],
                  "mean": round(mean, 3), "std": round(std, 3)}
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(record, indent=2) + "\n")
    print(f"{args.env}, action repeat {args.action_repeat}, {args.episodes} episodes")
    print(f"random return {mean:.1f} +/- {std:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
