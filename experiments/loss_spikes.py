"""Spikes in runs' logged consistency loss: updates far above the ones logged just before.

    python experiments/loss_spikes.py results/learning/cartpole-swingup/dynamics-seed1 [RUN ...]

For each run directory, reads ``losses.csv`` (one row per 100 agent steps) and prints the env
steps whose ``loss/consistency`` exceeds ``--ratio`` times the median of the ``--window`` rows
before it, with that loss and the gradient norm, beside the run's evaluations that follow within
``--near`` env steps (an evaluation that freezes the model inside such an excursion can score
far below its neighbours).
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np


def spikes(losses: list[float], ratio: float, window: int) -> list[int]:
    """Indices ``i`` with ``losses[i] > ratio * median(losses[i - window : i])``.

    Example:
        >>> spikes([1.0, 1.1, 0.9, 1.0, 5.0, 1.0], ratio=2.5, window=3)
        [4]
    """
    return [i for i in range(window, len(losses))
            if losses[i] > ratio * float(np.median(losses[i - window:i]))]


def read_rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="run directories holding losses.csv and eval.csv")
    p.add_argument("--ratio", type=float, default=2.5)
    p.add_argument("--window", type=int, default=5)
    p.add_argument("--near", type=int, default=2000, help="env steps after a spike")
    args = p.parse_args(argv)
    for run in map(Path, args.runs):
        rows = read_rows(run / "losses.csv")
        evals = read_rows(run / "eval.csv")
        loss = [float(r["loss/consistency"]) for r in rows]
        found = spikes(loss, args.ratio, args.window)
        print(f"{run}: {len(found)} spikes in {len(rows)} logged updates "
              f"(env steps {rows[0]['env_step']}-{rows[-1]['env_step']})")
        for i in found:
            step = int(float(rows[i]["env_step"]))
            before = np.median(loss[i - args.window:i])
            after = [f"{e['eval_return']} at {e['env_step']}" for e in evals
                     if step <= int(float(e["env_step"])) <= step + args.near]
            print(f"  env step {step}: consistency {loss[i]:.3f} (median before {before:.3f}), "
                  f"grad norm {float(rows[i]['loss/model_grad_norm']):.2f}; "
                  f"evaluations within {args.near}: {', '.join(after) or 'none'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
