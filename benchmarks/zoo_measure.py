"""The measurements behind a zoo latent's card, written to ``results/zoo/<name>/``.

    python benchmarks/zoo_measure.py cartpole-swingup --what openloop cost
    python benchmarks/zoo_measure.py cartpole-swingup --what sac random   # hours: SAC runs

``NAME`` is a zoo name (or ``--ckpt PATH`` for a checkpoint not yet in the zoo). What each part
writes, with its provenance (command, git revision, CPU model, torch version, threads):

- ``openloop``: ``openloop.csv``, the model's open-loop prediction error by horizon on fresh
  episodes (reset seeds 10000 + i, never an evaluation start), under the checkpoint's own DDPG
  actor (or, for a checkpoint without one, under ``MPPIController.from_preset(ckpt,
  "realtime")``'s plans) and under uniform random actions: from a start every ``--stride``
  agent steps, the latent is rolled ``--horizon`` steps through the dynamics on the actions
  taken, and at each horizon ``h`` the prediction is compared with the momentum encoder's
  latent of the observation seen (cosine similarity, the training target) and the predicted
  reward with the reward received (absolute error); ``openloop.json`` holds the provenance;
- ``cost``: ``cost.json``, the time per env step of the raw env and of the same env wrapped in
  ``LatentObservationWrapper`` (random actions, one thread, ``--cost-steps`` steps, best of 3);
- ``sac``: ``sac/<variant>-seed<S>.csv`` / ``.json``, one ``benchmarks/sac_comparison.py`` run
  each (SB3 SAC defaults on raw states and on the latent, 50k env steps, seeds 1 to 5, evaluated
  every 5k); a run whose JSON records ``finished`` is kept, so the command resumes where a stopped
  one left off, and ``--sac-runs`` splits the ten runs between processes (two cores:
  ``--sac-runs raw:1 raw:2 ...`` in one, ``--sac-runs latent:1 latent:2 ...`` in the other);
  ``--sac-from FILE`` copies the raw-state runs from an earlier ``sac_comparison.py`` result
  (its JSON, the CSV beside it) instead of training them again, since they do not depend on the
  latent: the copy keeps the result's own command, revision and machine, and names its source;
- ``random``: ``results/random/<task>-repeat<R>.json`` from ``benchmarks/random_baseline.py``.

``python benchmarks/zoo_cards.py`` turns these files into the cards.
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from provenance import cpu_model, git_revision, load_average

from latentwrap import (
    Checkpoint,
    LatentObservationWrapper,
    load_checkpoint,
    make_env_from_checkpoint,
)
from latentwrap.encoder import LatentEncoder
from latentwrap.planner.controller import MPPIController
from latentwrap.policy import load_policy

ROOT = Path(__file__).resolve().parents[1]
PARTS = ("openloop", "cost", "sac", "random")
#: every SAC run a zoo latent's card stands on: five seeds a side
SAC_RUNS = tuple(f"{variant}:{seed}" for seed in range(1, 6) for variant in ("raw", "latent"))
#: The plan that acts in the open-loop episodes of a checkpoint without an actor.
PLANNER_PRESET = "realtime"


def provenance(threads: int) -> dict[str, Any]:
    """The facts every output of this script records."""
    return {"command": " ".join(["python", "benchmarks/zoo_measure.py", *sys.argv[1:]]),
            "git_revision": git_revision(), "machine": cpu_model(), "threads": threads,
            "torch": torch.__version__, "load_average_at_start": load_average(),
            "date": time.strftime("%Y-%m-%d %H:%M:%S")}


def episode(ckpt: Any, policy: str, seed: int) -> tuple[list[Any], np.ndarray, np.ndarray]:
    """One episode's observations ``o_0..o_T``, model actions in ``[-1, 1]`` and rewards."""
    env = make_env_from_checkpoint(ckpt)
    encode = LatentEncoder(ckpt, device="cpu")
    actor = load_policy(ckpt)[0] if policy == "actor" else None
    planner = (MPPIController.from_preset(ckpt, PLANNER_PRESET, device="cpu", seed=seed)
               if policy == "planner" else None)
    rng = np.random.default_rng(seed)
    low, high = ckpt.action_low, ckpt.action_high
    obs, _ = env.reset(seed=seed)
    observations, actions, rewards = [obs], [], []
    while True:
        if planner is not None:
            a = ((planner.act(obs) - low) / (high - low) * 2.0 - 1.0).astype(np.float32)
        elif actor is None:
            a = rng.uniform(-1.0, 1.0, size=low.shape).astype(np.float32)
        else:
            with torch.no_grad():
                a = actor(encode.encode_tensor(obs).unsqueeze(0))[0].numpy()
        obs, reward, terminated, truncated, _ = env.step(low + (a + 1.0) * 0.5 * (high - low))
        observations.append(obs)
        actions.append(a)
        rewards.append(float(reward))
        if terminated or truncated:
            break
    env.close()
    return observations, np.stack(actions), np.asarray(rewards, dtype=np.float32)


def openloop_errors(ckpt: Any, policy: str, *, episodes: int, horizon: int,
                    stride: int) -> dict[str, np.ndarray]:
    """Per-horizon mean/std of the latent cosine and reward error, over all starts."""
    online = LatentEncoder(ckpt, device="cpu")
    target = LatentEncoder(ckpt, encoder="momentum", device="cpu")
    cosines, errors = [], []
    for i in range(episodes):
        observations, actions, rewards = episode(ckpt, policy, 10_000 + i)
        batch = observations
        if isinstance(batch[0], dict):
            batch = {k: np.stack([o[k] for o in observations]) for k in observations[0]}
        else:
            batch = np.stack(observations)
        z_online = online(batch, batched=True)
        z_target = torch.as_tensor(target(batch, batched=True))
        starts = np.arange(0, len(actions) - horizon + 1, stride)
        a = torch.as_tensor(np.stack([actions[s:s + horizon] for s in starts], axis=1))
        with torch.no_grad():
            latents, predicted = ckpt.model.rollout(torch.as_tensor(z_online[starts]), a)
        seen = torch.stack([z_target[starts + h + 1] for h in range(horizon)])
        cosines.append(torch.nn.functional.cosine_similarity(latents, seen, dim=-1).numpy())
        received = np.stack([rewards[starts + h] for h in range(horizon)])
        errors.append(np.abs(predicted.numpy() - received))
    cos, err = np.concatenate(cosines, axis=1), np.concatenate(errors, axis=1)
    return {"cosine_mean": cos.mean(1), "cosine_std": cos.std(1), "reward_error_mean": err.mean(1),
            "reward_error_std": err.std(1), "starts": np.full(horizon, cos.shape[1])}


def measure_openloop(ckpt: Any, out: Path, args: argparse.Namespace) -> None:
    has_actor = any(k.startswith("actor.") for k in ckpt.tensors)
    policies = ["actor", "random"] if has_actor else ["planner", "random"]
    rows = []
    for policy in policies:
        result = openloop_errors(ckpt, policy, episodes=args.episodes, horizon=args.horizon,
                                 stride=args.stride)
        for h in range(args.horizon):
            rows.append({"policy": policy, "horizon": h + 1,
                         **{k: round(float(v[h]), 5) for k, v in result.items()}})
        print(f"{policy}: cosine at h=1 {result['cosine_mean'][0]:.3f}, "
              f"at h={args.horizon} {result['cosine_mean'][-1]:.3f}; reward error at h=1 "
              f"{result['reward_error_mean'][0]:.3f}")
    with open(out / "openloop.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    facts = {**provenance(args.threads), "episodes": args.episodes, "horizon": args.horizon,
             "stride": args.stride, "reset_seeds": [10_000 + i for i in range(args.episodes)],
             "target": "momentum encoder"}
    (out / "openloop.json").write_text(json.dumps(facts, indent=2) + "\n")


def step_time(env: Any, steps: int, seed: int) -> float:
    """Seconds per ``env.step`` with random actions (resets excluded), best of 3."""
    best = float("inf")
    for r in range(3):
        env.action_space.seed(seed + r)
        env.reset(seed=seed + r)
        actions = [env.action_space.sample() for _ in range(steps)]
        spent = 0.0
        for a in actions:
            start = time.perf_counter()
            _, _, terminated, truncated, _ = env.step(a)
            spent += time.perf_counter() - start
            if terminated or truncated:
                env.reset()
        best = min(best, spent / steps)
    return best


def measure_cost(ckpt: Any, out: Path, args: argparse.Namespace) -> None:
    raw = step_time(make_env_from_checkpoint(ckpt), args.cost_steps, 0)
    wrapped = step_time(LatentObservationWrapper(make_env_from_checkpoint(ckpt), ckpt),
                        args.cost_steps, 0)
    facts = {**provenance(args.threads), "steps": args.cost_steps,
             "raw_ms_per_step": round(raw * 1e3, 4), "wrapped_ms_per_step": round(wrapped * 1e3, 4),
             "added_ms_per_step": round((wrapped - raw) * 1e3, 4),
             "note": "one env.step of the checkpoint's env (its action repeat included)"}
    (out / "cost.json").write_text(json.dumps(facts, indent=2) + "\n")
    print(f"env step {raw * 1e3:.3f} ms raw, {wrapped * 1e3:.3f} ms wrapped "
          f"(+{(wrapped - raw) * 1e3:.3f} ms)")


def finished_for(path: Path, variant: str, ckpt: Checkpoint) -> bool:
    """Whether ``path`` holds a finished SAC run that still stands for ``ckpt``: a run on raw
    states always does, a latent run only if it was made on this checkpoint (same env steps and
    eval return); a latent run on a replaced checkpoint is made again."""
    meta = json.loads(path.read_text()) if path.exists() else {}
    if "finished" not in meta:
        return False
    if variant != "latent":
        return True
    made_on, training = meta.get("checkpoint") or {}, ckpt.config["training"]
    return made_on.get("env_steps") == training.get("env_steps") and round(
        made_on.get("eval_return") or 0.0, 1) == round(training.get("eval_return") or 0.0, 1)


def copy_sac_run(source: Path, variant: str, seed: int, stem: Path) -> bool:
    """Copies the finished ``variant`` run of ``seed`` out of an earlier ``sac_comparison.py``
    result (``source``, its JSON) into ``stem.csv`` / ``stem.json``; returns ``False`` where
    ``source`` holds no such run. Only raw-state runs: a latent run belongs to its checkpoint.

    Example:
        >>> copy_sac_run(Path("earlier.json"), "latent", 1, Path("sac/latent-seed1"))
        Traceback (most recent call last):
        ...
        ValueError: only raw-state SAC runs can be copied: a latent run belongs to its checkpoint
    """
    if variant != "raw":
        raise ValueError("only raw-state SAC runs can be copied: a latent run belongs to its "
                         "checkpoint")
    meta = json.loads(source.read_text())
    runs = [r for r in meta["runs"] if (r["variant"], r["seed"]) == (variant, seed)]
    if not runs or not meta.get("finished"):
        return False
    with source.with_suffix(".csv").open() as f:
        rows = [r for r in csv.DictReader(f) if (r["variant"], int(r["seed"])) == (variant, seed)]
    stem.parent.mkdir(parents=True, exist_ok=True)
    with stem.with_suffix(".csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    run = runs[0]
    meta.update(seeds=[seed], variants=[variant], runs=runs, wall_time_s=run["wall_time_s"],
                summary={variant: {"seeds": 1, "final_mean": run["final_eval_return"],
                                   "final_std": 0.0, "curve_mean": run["mean_eval_return"],
                                   "curve_std": 0.0}},
                copied_from=str(source.resolve().relative_to(ROOT)) if source.resolve()
                .is_relative_to(ROOT) else str(source), copied_by=provenance(1)["command"])
    stem.with_suffix(".json").write_text(json.dumps(meta, indent=2) + "\n")
    return True


def run_script(cmd: list[str]) -> None:
    print("$", " ".join(["python", *cmd[1:]]), flush=True)
    subprocess.run(cmd, check=True, cwd=ROOT)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("name", help="zoo name; its files go to results/zoo/NAME/")
    p.add_argument("--ckpt", help="checkpoint to measure (default: the zoo latent NAME)")
    p.add_argument("--what", nargs="+", choices=PARTS, default=["openloop", "cost"])
    p.add_argument("--episodes", type=int, default=5, help="open-loop: fresh episodes per policy")
    p.add_argument("--horizon", type=int, default=50, help="open-loop: longest horizon")
    p.add_argument("--stride", type=int, default=10, help="open-loop: agent steps between starts")
    p.add_argument("--cost-steps", type=int, default=1000)
    p.add_argument("--sac-steps", type=int, default=50_000)
    p.add_argument("--sac-runs", nargs="+", default=list(SAC_RUNS), choices=SAC_RUNS,
                   metavar="VARIANT:SEED", help="sac: the runs to make (default: all ten)")
    p.add_argument("--sac-from", type=Path, metavar="FILE",
                   help="sac: copy the raw-state runs from this sac_comparison.py JSON")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--results", default=str(ROOT / "results" / "zoo"))
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    ckpt = load_checkpoint(args.ckpt or args.name)
    out = Path(args.results) / args.name
    out.mkdir(parents=True, exist_ok=True)
    if "openloop" in args.what:
        measure_openloop(ckpt, out, args)
    if "cost" in args.what:
        measure_cost(ckpt, out, args)
    script = [sys.executable]
    if "sac" in args.what:
        for variant, seed in (run.split(":") for run in args.sac_runs):
            stem = out / "sac" / f"{variant}-seed{seed}"
            if finished_for(stem.with_suffix(".json"), variant, ckpt):
                print(f"{stem.relative_to(ROOT)}.json: finished already, kept", flush=True)
                continue
            if args.sac_from and variant == "raw" and copy_sac_run(args.sac_from, variant,
                                                                   int(seed), stem):
                print(f"{stem.relative_to(ROOT)}.json: copied from {args.sac_from}", flush=True)
                continue
            run_script([*script, "benchmarks/sac_comparison.py", "--ckpt", args.ckpt or args.name,
                        "--steps", str(args.sac_steps), "--seeds", seed, "--variants", variant,
                        "--eval-every", "5000", "--threads", str(args.threads), "--results",
                        str(stem.parent), "--name", stem.name, "--overwrite"])
    if "random" in args.what:
        env, repeat = ckpt.config["env"]["id"], ckpt.action_repeat
        task = env.split("/")[-1].rsplit("-v", 1)[0]
        run_script([*script, "benchmarks/random_baseline.py", "--env", env, "--action-repeat",
                    str(repeat), "--episodes", "20", "--out",
                    str(ROOT / "results" / "random" / f"{task}-repeat{repeat}.json")])
    return 0


if __name__ == "__main__":
    sys.exit(main())
