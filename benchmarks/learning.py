"""Learning benchmark: pretrain a task for a budget and keep its eval CSV with provenance.

    python benchmarks/learning.py --env dm_control/cartpole-swingup-v0 --steps 100000 --seed 1

The run writes into ``results/learning/<task>/<mode>-seed<S>/`` (or ``--name``): ``eval.csv``
(``env_step``, ``eval_return``, ...; appended at every evaluation), ``losses.csv``,
``episodes.csv``, ``config.json`` and ``provenance.json`` (the
command, git revision, machine, torch version; wall time once finished; one segment per start
or ``--resume``). Its checkpoint, resume
state and TensorBoard logs land there too and are git-ignored. Extra arguments after ``--`` go
to ``python -m pretrain``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import torch
from provenance import cpu_model, git_revision


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="dm_control/cartpole-swingup-v0")
    p.add_argument("--steps", type=int, default=100_000)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--mode", default="ddpg", choices=["ddpg", "dynamics"])
    p.add_argument("--eval-every", type=int, default=10_000)
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--results", default="results/learning")
    p.add_argument("--resume", action="store_true")
    p.add_argument("--name", help="run directory name (default <mode>-seed<S>), e.g. for a "
                                  "variant run with extra pretrain arguments after --")
    args, extra = p.parse_known_args()
    extra = [a for a in extra if a != "--"]

    task = args.env.split("/")[-1].rsplit("-v", 1)[0]
    name = args.name or f"{args.mode}-seed{args.seed}"
    dest = Path(args.results) / task / name
    cmd = [sys.executable, "-m", "pretrain", "--env", args.env, "--steps", str(args.steps),
           "--seed", str(args.seed), "--mode", args.mode, "--out", str(dest),
           "--eval-every", str(args.eval_every), "--eval-episodes", str(args.eval_episodes),
           "--threads", str(args.threads), "--no-progress", *extra]
    if args.resume:
        cmd.append("--resume")
    segment = {
        "command": " ".join(["python", "benchmarks/learning.py", *sys.argv[1:]]),
        "pretrain_command": " ".join(["python", *cmd[1:]]),
        "git_revision": git_revision(), "machine": cpu_model(), "cores": torch.get_num_threads(),
        "torch": torch.__version__, "started": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    # a resumed run keeps the provenance of every earlier segment
    path = dest / "provenance.json"
    segments = []
    if args.resume and path.is_file():
        old = json.loads(path.read_text())
        segments = old.get("segments", [old])
    segments.append(segment)
    dest.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"segments": segments}, indent=2) + "\n")
    start = time.time()
    rc = subprocess.call(cmd)
    segment.update(wall_time_s=round(time.time() - start, 1), exit_code=rc,
                   finished=time.strftime("%Y-%m-%d %H:%M:%S"))
    path.write_text(json.dumps({"segments": segments}, indent=2) + "\n")
    print(json.dumps(segment))
    return rc

if __name__ == "__main__":
    sys.exit(main())
