"""End-to-end training speed: environment steps per second of the whole pretraining loop.

    python benchmarks/env_throughput.py --env dm_control/cartpole-swingup-v0
    python benchmarks/env_throughput.py --env dm_control/cartpole-swingup-v0 --bf16
    python benchmarks/env_throughput.py --device cuda      # or --device auto (the default)

Runs the pipeline's :class:`~pretrain.trainer.Trainer` (the paper's settings, one seed episode)
twice in this process, to ``--short`` and to ``--long`` env steps, each with a single evaluation
episode at its end, and divides the extra env steps by the extra wall time. What the two runs
share (building envs and model, the seed episode, the evaluation) cancels, so the figure is the
steady rate of the loop: env stepping, acting, replay sampling and one update every 2 agent
steps. ``--mode dynamics`` measures TCRL-dynamics (an MPPI plan per agent step). The last line is
``env steps/s X``, on the device the pipeline picks (``--device auto``: CUDA when present), in
the pipeline's default precision (fp32) unless ``--bf16`` or ``--fp32`` forces one.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import torch
from provenance import describe

from latentwrap.device import CPU_FLAGS_OF_INTEREST, cpu_flags, native_bf16, resolve_device
from pretrain.config import Config
from pretrain.metrics import lazy_by_default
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
    p.add_argument("--device", default="auto", help="auto (CUDA when present), cpu, cuda, ...")
    precision = p.add_mutually_exclusive_group()
    precision.add_argument("--bf16", action="store_true", help="force bf16 autocast")
    precision.add_argument("--fp32", action="store_true", help="force float32")
    args = p.parse_args()
    if not 0 < args.short < args.long:
        p.error("need 0 < --short < --long")
    if args.threads:
        torch.set_num_threads(args.threads)

    bf16 = True if args.bf16 else False if args.fp32 else Config().bf16
    device = resolve_device(args.device)
    walls = []
    with tempfile.TemporaryDirectory() as tmp:
        for steps in (args.short, args.long):
            cfg = Config(env=args.env, mode=args.mode, steps=steps, seed_episodes=1,
                         eval_every=steps, eval_episodes=1, bf16=bf16, out=f"{tmp}/{steps}",
                         threads=args.threads, device=str(device))
            walls.append(timed_run(cfg))
    resolved = cfg.resolved()
    rate = (args.long - args.short) / (walls[1] - walls[0])
    flags = cpu_flags()
    print(describe())
    print("cpu flags: " + ", ".join(f"{f} {'yes' if f in flags else 'no'}"
                                    for f in CPU_FLAGS_OF_INTEREST))
    forced = " (forced)" if args.bf16 or args.fp32 else " (the pipeline's default)"
    print(f"device {device}, precision {resolved.precision}{forced}, native bf16 "
          f"{'yes' if native_bf16(device) else 'no'}, metrics read back "
          f"{'once per 100 agent steps' if lazy_by_default(device) else 'every update'}")
    print(f"{args.env}, mode {args.mode}, action repeat {resolved.action_repeat}, batch "
          f"{resolved.batch_size}, update every {resolved.update_every} agent steps")
    print(f"runs to {args.short} and {args.long} env steps: {walls[0]:.1f} s and "
          f"{walls[1]:.1f} s")
    print(f"env steps/s {rate:.1f}")


if __name__ == "__main__":
    main()
