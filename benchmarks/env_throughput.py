"""End-to-end training speed: environment steps per second of the whole pretraining loop.

    python benchmarks/env_throughput.py --env dm_control/cartpole-swingup-v0
    python benchmarks/env_throughput.py --env dm_control/cartpole-swingup-v0 --bf16

Runs the pipeline's :class:`~pretrain.trainer.Trainer` (the paper's settings, one seed episode)
twice in this process, to ``--short`` and to ``--long`` env steps, each with a single evaluation
episode at its end, and divides the extra env steps by the extra wall time. What the two runs
share (building envs and model, the seed episode, the evaluation) cancels, so the figure is the
steady rate of the loop: env stepping, acting, replay sampling and one update every 2 agent
steps. ``--mode dynamics`` measures TCRL-dynamics (an MPPI plan per agent step). The last line is
``env steps/s X``.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import torch
from provenance import describe

from pretrain.config import Config
from pretrain.trainer import Trainer


def timed_run(cfg: Config) -> float:
    start = time.perf_counter()
    Trainer(cfg, progress=False).run()
    return time.perf_counter() - start


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="dm_control/cartpole-swingup-v0")
    p.add_argument("--mode", default="ddpg", choices=["ddpg", "dynamics"])
    p.add_argument("--short", type=int, default=2_000, help="env steps of the first run")
    p.add_argument("--long", type=int, default=6_000, help="env steps of the second run")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--bf16", action="store_true")
    args = p.parse_args()
    if not 0 < args.short < args.long:
        p.error("need 0 < --short < --long")
    if args.threads:
        torch.set_num_threads(args.threads)

    walls = []
    with tempfile.TemporaryDirectory() as tmp:
        for steps in (args.short, args.long):
            cfg = Config(env=args.env, mode=args.mode, steps=steps, seed_episodes=1,
                         eval_every=steps, eval_episodes=1, bf16=args.bf16, out=f"{tmp}/{steps}",
                         threads=args.threads)
            walls.append(timed_run(cfg))
    resolved = cfg.resolved()
    rate = (args.long - args.short) / (walls[1] - walls[0])
    print(describe())
    print(f"{args.env}, mode {args.mode}, action repeat {resolved.action_repeat}, batch "
          f"{resolved.batch_size}, update every {resolved.update_every} agent steps, bf16 "
          f"{args.bf16}")
    print(f"runs to {args.short} and {args.long} env steps: {walls[0]:.1f} s and "
          f"{walls[1]:.1f} s")
    print(f"env steps/s {rate:.1f}")


if __name__ == "__main__":
    main()
