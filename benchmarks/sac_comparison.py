"""SB3 SAC on raw states vs on TCRL latents: same task, env steps, seeds and SAC defaults.

    python benchmarks/sac_comparison.py --ckpt runs/cartpole --steps 100000 --seeds 1 2 3
    python benchmarks/sac_comparison.py --ckpt runs/walker-walk --env dm_control/walker-run-v0

Both variants train SB3's ``SAC("MlpPolicy", env)`` with its default hyperparameters on the same
env (``latentwrap.make_env`` with the checkpoint's action repeat), for the same number of env
steps and with the same seeds; only the observations differ:

- ``raw``: the env's state (a DMC ``Dict`` flattened by ``gymnasium.wrappers.FlattenObservation``);
- ``latent``: ``LatentObservationWrapper(env, ckpt)``, the checkpoint's (frozen) latent.

``--env`` defaults to the checkpoint's task. A different task of the same domain is the
*transfer* mode (a walker-walk checkpoint on walker-run: the observation spaces of a domain
match): the latent then comes from a model never trained on that task. Every ``--eval-every``
env steps (and at the end) each agent is evaluated with ``evaluate_policy`` (deterministic
actions, ``--eval-episodes`` episodes from the same seeded starts for every variant).

Outputs, in ``--results`` (``results/sac_comparison``), named by task (``<ckpt task>-to-<task>``
in transfer mode) or ``--name``:

- ``<name>.csv``: ``variant``, ``seed``, ``env_step``, ``eval_return``, appended as it runs
  (``python examples/plots.py curves <name>.csv --out fig.png`` draws it);
- ``<name>.json``: provenance (command, git revision, CPU model, torch/SB3 versions, the
  checkpoint's facts), the wall time of every run and the summary, rewritten after every run.

A full run takes hours on a CPU (SAC does one update of batch 256 per agent step).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import stable_baselines3
import torch
from provenance import cpu_model, describe, git_revision, load_average
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from latentwrap import LatentObservationWrapper, load_checkpoint, make_env

VARIANTS = ("raw", "latent")
FIELDS = ("variant", "seed", "env_step", "eval_return")


def _task(env_id: str) -> str:
    return env_id.split("/")[-1].rsplit("-v", 1)[0]


def build_env(variant: str, env_id: str, repeat: int, ckpt: Any, *,
              monitor: bool = False) -> gym.Env:
    """The env of one variant; ``monitor`` records true episode returns under the wrappers."""
    env = make_env(env_id, action_repeat=repeat)
    if monitor:
        env = Monitor(env)
    if variant == "latent":
        return LatentObservationWrapper(env, ckpt)
    if isinstance(env.observation_space, gym.spaces.Dict):
        env = gym.wrappers.FlattenObservation(env)
    return env


class EvalEvery(BaseCallback):
    """Calls ``evaluate(env_step)`` on crossing each multiple of ``every`` env steps.

    Env steps are counted from ``info["env_steps"]`` (what ``CountedRepeatAction`` really took,
    fewer at an episode's end), else ``repeat`` per agent step.
    """

    def __init__(self, evaluate: Callable[[int], None], every: int, repeat: int) -> None:
        super().__init__()
        self.evaluate, self.every, self.repeat = evaluate, every, repeat
        self.env_steps = 0
        self.next_eval = every

    def _on_step(self) -> bool:
        self.env_steps += sum(int(info.get("env_steps", self.repeat))
                              for info in self.locals["infos"])
        if self.env_steps >= self.next_eval:
            self.evaluate(self.env_steps)
            self.next_eval = (self.env_steps // self.every + 1) * self.every
        return True


def run_one(variant: str, seed: int, args: argparse.Namespace, ckpt: Any, repeat: int,
            rows: Callable[[dict[str, Any]], None]) -> dict[str, Any]:
    """Trains and evaluates one (variant, seed); returns its timings and last evaluation."""
    env = build_env(variant, args.env, repeat, ckpt)
    eval_env = DummyVecEnv([lambda: build_env(variant, args.env, repeat, ckpt, monitor=True)])
    agent = SAC("MlpPolicy", env, seed=seed, verbose=0)
    evals: list[tuple[int, float]] = []
    eval_time = 0.0

    def evaluate(env_step: int) -> None:
        nonlocal eval_time
        start = time.time()
        eval_env.seed(10_000 + seed)  # the same starts for every variant
        mean, _ = evaluate_policy(agent, eval_env, n_eval_episodes=args.eval_episodes,
                                  deterministic=True)
        eval_time += time.time() - start
        evals.append((env_step, float(mean)))
        rows({"variant": variant, "seed": seed, "env_step": env_step,
              "eval_return": round(float(mean), 3)})
        print(f"  {variant:6s} seed {seed}  env step {env_step:>8d}  eval return {mean:8.1f}",
              flush=True)

    callback = EvalEvery(evaluate, args.eval_every, repeat)
    start = time.time()
    agent.learn(math.ceil(args.steps / repeat), callback=callback, progress_bar=False)
    if not evals or evals[-1][0] < callback.env_steps:
        evaluate(callback.env_steps)
    wall = time.time() - start
    env.close()
    eval_env.close()
    return {"variant": variant, "seed": seed, "env_steps": callback.env_steps,
            "agent_steps": agent.num_timesteps, "wall_time_s": round(wall, 1),
            "eval_time_s": round(eval_time, 1), "final_eval_return": evals[-1][1],
            "mean_eval_return": float(np.mean([r for _, r in evals]))}


def summarise(runs: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Per variant: final and mean-over-evaluations return, mean and std over seeds."""
    out = {}
    for variant in dict.fromkeys(r["variant"] for r in runs):
        final = [r["final_eval_return"] for r in runs if r["variant"] == variant]
        auc = [r["mean_eval_return"] for r in runs if r["variant"] == variant]
        out[variant] = {"seeds": len(final), "final_mean": float(np.mean(final)),
                        "final_std": float(np.std(final)), "curve_mean": float(np.mean(auc)),
                        "curve_std": float(np.std(auc))}
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ckpt", required=True, help="pretrained checkpoint for the latent variant")
    p.add_argument("--env", help="task to train SAC on (default: the checkpoint's)")
    p.add_argument("--steps", type=int, default=100_000, help="env steps per run")
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    p.add_argument("--variants", nargs="+", choices=VARIANTS, default=list(VARIANTS))
    p.add_argument("--eval-every", type=int, default=10_000, help="env steps between evals")
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    p.add_argument("--results", default="results/sac_comparison")
    p.add_argument("--name", help="output name (default: the task, or <ckpt task>-to-<task>)")
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    args = p.parse_args(argv)
    for name in ("steps", "eval_every", "eval_episodes", "threads"):
        if getattr(args, name) <= 0:
            p.error(f"--{name.replace('_', '-')} must be positive")
    torch.set_num_threads(args.threads)

    ckpt = load_checkpoint(args.ckpt)
    ckpt_env = ckpt.config["env"].get("id")
    if args.env is None:
        if not ckpt_env:
            p.error("the checkpoint records no env id; pass --env")
        args.env = ckpt_env
    transfer = ckpt_env is not None and args.env != ckpt_env
    repeat = ckpt.action_repeat
    name = args.name or (f"{_task(ckpt_env)}-to-{_task(args.env)}" if transfer
                         else _task(args.env))
    out_dir = Path(args.results)
    csv_path, json_path = out_dir / f"{name}.csv", out_dir / f"{name}.json"
    if csv_path.exists() and not args.overwrite:
        p.error(f"{csv_path} exists; pass --overwrite or another --name")
    # fail now, not after an hour of the raw variant, if the checkpoint doesn't fit the env
    try:
        build_env("latent", args.env, repeat, ckpt).close()
    except (TypeError, ValueError) as exc:
        p.error(f"the checkpoint (trained on {ckpt_env}) does not fit {args.env}: {exc}; a "
                "transfer needs a sibling task of the same domain (same observation space)")

    provenance: dict[str, Any] = {
        "command": " ".join(["python", "benchmarks/sac_comparison.py", *sys.argv[1:]]),
        "git_revision": git_revision(), "machine": cpu_model(), "threads": args.threads,
        "load_average_at_start": load_average(),
        "torch": torch.__version__, "stable_baselines3": stable_baselines3.__version__,
        "gymnasium": gym.__version__, "python": platform.python_version(),
        "started": time.strftime("%Y-%m-%d %H:%M:%S"),
        "env": args.env, "action_repeat": repeat, "env_steps": args.steps,
        "seeds": args.seeds, "variants": args.variants, "eval_every": args.eval_every,
        "eval_episodes": args.eval_episodes, "sac": "stable_baselines3 SAC defaults, MlpPolicy",
        "transfer": transfer,
        "checkpoint": {"path": str(args.ckpt), "env": ckpt_env,
                       "env_steps": ckpt.config["training"].get("env_steps"),
                       "eval_return": ckpt.config["training"].get("eval_return"),
                       "mode": ckpt.config["training"].get("mode"),
                       "latent_dim": ckpt.model.latent_dim},
        "runs": [],
    }
    print(describe())
    print(f"SAC comparison on {args.env} (action repeat {repeat}), {args.steps} env steps, "
          f"seeds {args.seeds}; latents from {args.ckpt} ({ckpt_env}"
          f"{', transfer' if transfer else ''})", flush=True)
    out_dir.mkdir(parents=True, exist_ok=True)
    with open(csv_path, "w", newline="") as f:
        csv.DictWriter(f, fieldnames=FIELDS).writeheader()

    def append(row: dict[str, Any]) -> None:
        with open(csv_path, "a", newline="") as f:
            csv.DictWriter(f, fieldnames=FIELDS).writerow(row)

    start = time.time()
    for seed in args.seeds:
        for variant in args.variants:
            provenance["runs"].append(run_one(variant, seed, args, ckpt, repeat, append))
            provenance["summary"] = summarise(provenance["runs"])
            provenance["wall_time_s"] = round(time.time() - start, 1)
            json_path.write_text(json.dumps(provenance, indent=2) + "\n")
    provenance["finished"] = time.strftime("%Y-%m-%d %H:%M:%S")
    json_path.write_text(json.dumps(provenance, indent=2) + "\n")

    print(f"\nsummary ({len(args.seeds)} seeds, {args.steps} env steps; mean +/- std over seeds)")
    for variant, s in provenance["summary"].items():
        runs = [r for r in provenance["runs"] if r["variant"] == variant]
        wall = np.mean([r["wall_time_s"] for r in runs])
        print(f"  {variant:6s}  final return {s['final_mean']:8.1f} +/- {s['final_std']:6.1f}   "
              f"mean over evals {s['curve_mean']:8.1f} +/- {s['curve_std']:6.1f}   "
              f"{wall:.0f} s/run")
    print(f"wrote {csv_path} and {json_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
