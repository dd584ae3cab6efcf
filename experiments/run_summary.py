"""A run's learning, bin by bin: logged losses falling, returns against random actions.

    python experiments/run_summary.py results/learning/cartpole-balance/ddpg-pixels-seed1 \
        --random results/random/cartpole-balance-repeat8.json

For each run directory (as written by ``benchmarks/learning.py``), splits the env steps into
bins of ``--every`` and prints, per bin: the median of each logged loss in ``losses.csv`` (one
row per 100 agent steps), the mean return of the training episodes that ended in it
(``episodes.csv``, random seed episodes left out) and the evaluations in it (``eval.csv``).
With ``--random`` (a ``benchmarks/random_baseline.py`` JSON), the last line counts the
evaluations above the random policy's mean and above its best episode.

With ``--critic`` (DDPG runs), three more columns: the median critic loss, the mean Q of the
replay batches (``train/q``), and the episode return that Q stands for, ``Q (1 - gamma) T``
with ``T`` agent steps per episode (episode env steps over the run's action repeat; ``gamma``
from its ``config.json``): what a policy earning the same reward at every step would have to
return for Q to be right. Far above the evaluation returns, it shows an overestimating critic.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))  # provenance
from provenance import git_revision


def read_rows(path: Path) -> list[dict[str, str]]:
    """The rows of a CSV file, empty if it does not exist."""
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def binned(rows: list[dict[str, str]], key: str, every: int,
           reduce: str = "median") -> dict[int, float]:
    """``{bin start: median (or mean) of key}`` over rows, binned by ``env_step // every``.

    A row logged exactly at a multiple closes the bin before it (an evaluation at 5000 belongs
    with the steps that led to it).

    Example:
        >>> rows = [{"env_step": s, "v": v} for s, v in [(100, 4), (900, 2), (1000, 3), (1500, 1)]]
        >>> binned(rows, "v", 1000)
        {0: 3.0, 1000: 1.0}
    """
    groups: dict[int, list[float]] = defaultdict(list)
    for row in rows:
        if row.get(key, "") in ("", None):
            continue
        step = int(float(row["env_step"]))
        groups[(step - 1) // every * every].append(float(row[key]))
    fn = np.median if reduce == "median" else np.mean
    return {start: float(fn(values)) for start, values in sorted(groups.items())}


def q_return_scale(run: Path, episodes: list[dict[str, str]]) -> float:
    """``(1 - gamma) * T``: turns a Q value into the per-episode return it stands for.

    Example:
        >>> import json, tempfile
        >>> run = Path(tempfile.mkdtemp())
        >>> _ = (run / "config.json").write_text(json.dumps({"gamma": 0.99, "action_repeat": 2}))
        >>> rows = [{"env_step": str(1000 * i)} for i in (1, 2, 3)]
        >>> round(q_return_scale(run, rows), 6)  # 1000 env steps per episode, 500 agent steps
        5.0
    """
    config = json.loads((run / "config.json").read_text())
    steps = sorted(int(float(r["env_step"])) for r in episodes)
    if len(steps) < 2:
        raise ValueError(f"{run}: --critic needs at least two episodes in episodes.csv")
    env_steps = float(np.median(np.diff(steps)))
    return (1.0 - float(config["gamma"])) * env_steps / int(config["action_repeat"])


def summarize(run: Path, every: int, random_returns: list[float] | None = None,
              critic: bool = False) -> list[str]:
    """The printed lines for one run directory."""
    losses = read_rows(run / "losses.csv")
    episodes = [r for r in read_rows(run / "episodes.csv") if r.get("seeding", "0") == "0"]
    evals = read_rows(run / "eval.csv")
    if not losses and not evals:
        raise FileNotFoundError(f"{run} has neither losses.csv nor eval.csv; pass a run directory "
                                "written by benchmarks/learning.py or python -m pretrain")
    keys = [k for k in (losses[0] if losses else {}) if k.startswith("loss/")
            and k != "loss/model_grad_norm" and not k.startswith("loss/critic")
            and not k.startswith("loss/actor")]
    if critic:
        keys += ["loss/critic", "train/q"]
    columns = {k: binned(losses, k, every, reduce="mean" if k == "train/q" else "median")
               for k in keys}
    if critic:
        scale = q_return_scale(run, read_rows(run / "episodes.csv"))
        keys.append("Q return")
        columns["Q return"] = {k: v * scale for k, v in columns["train/q"].items()}
    train = binned(episodes, "return", every, reduce="mean")
    evaluations: dict[int, list[str]] = defaultdict(list)
    for row in evals:
        step = int(float(row["env_step"]))
        evaluations[(step - 1) // every * every].append(f"{float(row['eval_return']):.0f}")
    starts = sorted(set().union(*columns.values(), train, evaluations))
    names = [k.removeprefix("loss/").removeprefix("train/") for k in keys]
    lines = [f"{run}", "env steps     " + "".join(f"{n:>13}" for n in names)
             + "   train return   eval"]
    for start in starts:
        cells = "".join(f"{columns[k][start]:13.3f}" if start in columns[k] else " " * 13
                        for k in keys)
        ret = f"{train[start]:15.0f}" if start in train else " " * 15
        lines.append(f"{start:>6}-{start + every:<6} {cells}{ret}   "
                     f"{' '.join(evaluations.get(start, []))}")
    if random_returns:
        mean, best = float(np.mean(random_returns)), float(np.max(random_returns))
        scores = [float(r["eval_return"]) for r in evals]
        lines.append(f"random actions: mean {mean:.0f}, best {best:.0f} of {len(random_returns)} "
                     f"episodes; evaluations above the mean {sum(s > mean for s in scores)} / "
                     f"{len(scores)}, above the best {sum(s > best for s in scores)} / "
                     f"{len(scores)}")
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="run directories holding losses.csv and eval.csv")
    p.add_argument("--every", type=int, default=5000, help="env steps per bin")
    p.add_argument("--random", type=Path, help="random_baseline.py JSON of the same task")
    p.add_argument("--critic", action="store_true",
                   help="add the critic loss, the mean Q and the episode return Q stands for")
    args = p.parse_args(argv)
    random_returns = None
    if args.random is not None:
        random_returns = [float(r) for r in json.loads(args.random.read_text())["returns"]]
    print(f"command: python experiments/run_summary.py {' '.join(argv or sys.argv[1:])}\n"
          f"git revision: {git_revision()} (each run's own commands, revisions and machine: "
          "its provenance.json)")
    for run in map(Path, args.runs):
        print("\n".join(summarize(run, args.every, random_returns, critic=args.critic)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
