"""Wall time of a sweep on Ray against the same runs one after another.

    python benchmarks/sweep_speedup.py
    python benchmarks/sweep_speedup.py --env dm_control/cartpole-swingup-v0 \\
        dm_control/reacher-easy-v0 --steps 10000

Times ``python -m pretrain.sweep`` over 2 tasks x 2 seeds (one Ray worker per run, one CPU and
one torch thread each, as many at once as the machine has cores), then the same four runs as
``python -m pretrain`` one after another, each with ``--threads`` (default: every core), back to
back in fresh directories. Both figures are whole commands, so the sweep's includes starting
Ray (a few seconds), and each sequential run its own interpreter start. The ratio is
sequential / sweep: above 1 the sweep is faster. A small model by default (``--set`` adds to or
overrides it); on a loaded machine the figures mean little, so the load average is printed.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from provenance import cpu_model, git_revision, load_average

SMALL = ["hidden_dim=128", "batch_size=128", "seed_episodes=1"]


def timed(cmd: list[str]) -> float:
    start = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        sys.exit(f"failed ({proc.returncode}): {' '.join(cmd)}\n{proc.stdout[-2000:]}"
                 f"{proc.stderr[-2000:]}")
    return wall


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", nargs=2, default=["Pendulum-v1", "MountainCarContinuous-v0"])
    p.add_argument("--seed", nargs=2, type=int, default=[1, 2])
    p.add_argument("--steps", type=int, default=4000, help="env steps per run")
    p.add_argument("--eval-every", type=int, default=2000)
    p.add_argument("--eval-episodes", type=int, default=1)
    p.add_argument("--threads", type=int, default=os.cpu_count() or 1,
                   help="torch threads of each sequential run (default: every core)")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help=f"extra Config overrides for every run (default {' '.join(SMALL)})")
    args = p.parse_args()

    common = ["--steps", str(args.steps), "--eval-every", str(args.eval_every),
              "--eval-episodes", str(args.eval_episodes)]
    for item in [*SMALL, *args.set]:
        common += ["--set", item]
    runs = [(env, seed) for env in args.env for seed in args.seed]
    with tempfile.TemporaryDirectory() as tmp:
        sweep = timed([sys.executable, "-m", "pretrain.sweep", "--env", *args.env, "--seed",
                       *map(str, args.seed), "--out", str(Path(tmp) / "sweep"),
                       "--cpus-per-run", "1", *common])
        sequential = sum(
            timed([sys.executable, "-m", "pretrain", "--env", env, "--seed", str(seed),
                   "--out", str(Path(tmp) / "seq" / f"{i}"), "--threads", str(args.threads),
                   "--no-progress", *common])
            for i, (env, seed) in enumerate(runs))

    print(f"cpu: {cpu_model()} ({os.cpu_count()} logical cores), load average "
          f"{load_average()} at the end; git revision {git_revision()}")
    print(f"runs: {' '.join(args.env)} x seeds {args.seed}, {args.steps} env steps each, "
          f"{' '.join(common)}")
    print(f"sweep on Ray ({os.cpu_count()} CPUs, 1 per run, 1 thread each): {sweep:.1f} s")
    print(f"one after another (--threads {args.threads} each): {sequential:.1f} s")
    print(f"ratio sequential / sweep: {sequential / sweep:.2f}")


if __name__ == "__main__":
    main()
