"""Figures as PNG files: learning curves from eval CSVs, and the open-loop prediction plot.

    python examples/plots.py curves results/learning/cartpole-swingup --out curves.png
    python examples/plots.py curves results/learning/*/ddpg-seed*/eval.csv --out curves.png
    python examples/plots.py curves results/sac_comparison/cartpole-swingup.csv --out sac.png
    python examples/plots.py openloop --ckpt runs/cartpole --steps 150 --out openloop.png

``curves`` reads the pipeline's ``eval.csv`` files (``env_step``, ``eval_return``; a directory is
searched for them) and ``benchmarks/sac_comparison.py`` CSVs (``variant``, ``seed``,
``env_step``, ``eval_return``). Runs are grouped by task and by mode (from the ``config.json``
beside each ``eval.csv``, else from a ``results/learning/<task>/<mode>-seed<S>/`` path) or by
variant; the seeds of a group are interpolated onto their common env steps and drawn as their
mean with a +/- 1 std band, one panel per task.

``openloop`` reproduces the TCRL paper's open-loop prediction figure: from the first observation
of an episode, acted in by a policy (``--policy random``, ``ddpg`` for the checkpoint's actor,
``mppi`` for planning with the checkpoint, or a saved SB3 SAC agent ``.zip``, on raw
observations or on latents), the latent model is rolled forward with ``WorldModel.rollout`` over
the executed actions, never re-encoding, and its predicted latents are drawn against the encoded
latents of the observed trajectory (the momentum encoder, the consistency loss's target, by
default), with predicted vs true reward and the cosine similarity of each predicted latent to
its target. The rollout stops where the episode ends (125 agent steps for a dynamics-mode
cartpole checkpoint: action repeat 8).
"""

from __future__ import annotations

import argparse
import csv
import json
import re
import sys
from collections import defaultdict
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only, no display

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

# ---------------------------------------------------------------------------- learning curves


def find_csvs(paths: Sequence[str | Path]) -> list[Path]:
    """The CSV files named, plus every ``eval.csv`` under the directories named (sorted)."""
    found: list[Path] = []
    for path in map(Path, paths):
        if path.is_dir():
            found += sorted(path.rglob("eval.csv"))
        elif path.is_file():
            found.append(path)
        else:
            raise FileNotFoundError(f"no such file or directory: {path}")
    if not found:
        raise FileNotFoundError(f"no eval.csv under {', '.join(map(str, paths))}")
    return found


def _run_label(csv_path: Path) -> tuple[str, str, str]:
    """``(task, label, seed)`` of a pipeline eval.csv.

    The label is the run directory's name without its ``-seed<S>`` suffix (``ddpg-bf16-seed2``
    is ``ddpg-bf16``), so the seeds of one variant are averaged together and two variants of a
    task never merge; task and seed come from the run's config.json when it has one.
    """
    run = csv_path.parent
    match = re.fullmatch(r"(.*?)-?seed(\d+)", run.name)
    label, seed = (match.group(1) or "run", match.group(2)) if match else (run.name, run.name)
    task = run.parent.name if match else run.name
    config = run / "config.json"
    if config.is_file():
        cfg = json.loads(config.read_text())
        task = str(cfg.get("env", task)).split("/")[-1].rsplit("-v", 1)[0]
        seed = str(cfg.get("seed", seed))
        if not match:
            label = str(cfg.get("mode", "ddpg")) + ("-pixels" if cfg.get("pixels") else "")
    return task, label, seed


def load_runs(paths: Sequence[str | Path]) -> dict[str, dict[str, dict[str, np.ndarray]]]:
    """``{task: {label: {seed: (n, 2) array of (env_step, eval_return)}}}`` from CSV files.

    Raises:
        ValueError: For a CSV without ``env_step`` and ``eval_return`` columns.
    """
    runs: dict[str, dict[str, dict[str, list]]] = defaultdict(lambda: defaultdict(dict))
    for path in find_csvs(paths):
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            rows = list(reader)
            fields = reader.fieldnames or []
        if not {"env_step", "eval_return"} <= set(fields):
            raise ValueError(f"{path} has columns {fields}; expected env_step and eval_return")
        if "variant" in fields:  # a sac_comparison CSV: one task, several variants and seeds
            task = path.stem
            for row in rows:
                series = runs[task][row["variant"]].setdefault(row.get("seed", "0"), [])
                series.append((float(row["env_step"]), float(row["eval_return"])))
        else:
            task, mode, seed = _run_label(path)
            runs[task][mode][seed] = [(float(r["env_step"]), float(r["eval_return"]))
                                      for r in rows]
    return {task: {label: {seed: np.array(sorted(pts)) for seed, pts in seeds.items() if pts}
                   for label, seeds in labels.items()} for task, labels in runs.items()}


def mean_band(seeds: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(steps, mean, std)`` of several seeds over the env steps they all cover.

    Seeds evaluated at different steps are linearly interpolated onto the union of their steps
    inside the common range.
    """
    curves = list(seeds.values())
    lo = max(c[0, 0] for c in curves)
    hi = min(c[-1, 0] for c in curves)
    steps = np.unique(np.concatenate([c[:, 0] for c in curves]))
    steps = steps[(steps >= lo) & (steps <= hi)]
    values = np.stack([np.interp(steps, c[:, 0], c[:, 1]) for c in curves])
    return steps, values.mean(0), values.std(0)


def plot_curves(paths: Sequence[str | Path], out: str | Path, *, title: str | None = None) -> Path:
    """Draws learning curves (mean of the seeds, +/- 1 std band) into a PNG; returns its path."""
    runs = load_runs(paths)
    tasks = sorted(runs)
    cols = min(3, len(tasks))
    rows = -(-len(tasks) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 3.8 * rows), squeeze=False)
    for ax, task in zip(axes.flat, tasks, strict=False):
        for label in sorted(runs[task]):
            seeds = runs[task][label]
            steps, mean, std = mean_band(seeds)
            n = len(seeds)
            name = f"{label} ({n} seeds, mean +/- std)" if n > 1 else f"{label} (1 seed)"
            line, = ax.plot(steps, mean, marker="o" if len(steps) < 15 else None, ms=3,
                            label=name)
            if n > 1:
                ax.fill_between(steps, mean - std, mean + std, color=line.get_color(),
                                alpha=0.2, linewidth=0)
        ax.set_title(task)
        ax.set_xlabel("environment steps")
        ax.set_ylabel("evaluation return")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    for ax in list(axes.flat)[len(tasks):]:
        ax.set_visible(False)
    if title:
        fig.suptitle(title)
    return _save(fig, out)


def _save(fig: Any, out: str | Path) -> Path:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


# -------------------------------------------------------------------------- open-loop prediction


def make_policy(kind: str, ckpt: Any, env: Any, seed: int) -> Callable[[Any], np.ndarray]:
    """``obs -> env action`` for ``random``, ``ddpg``, ``mppi`` or an SB3 agent ``.zip``."""
    if kind not in ("random", "ddpg", "mppi") and not kind.endswith(".zip"):
        raise ValueError(f"policy must be random, ddpg, mppi or an SB3 agent .zip, got {kind!r}")
    space = env.action_space
    if kind == "random":
        space.seed(seed)
        return lambda obs: space.sample()
    from latentwrap.encoder import LatentEncoder

    encode = LatentEncoder(ckpt, device="cpu")
    low, high = ckpt.action_low, ckpt.action_high
    if kind == "ddpg":
        from latentwrap.policy import load_policy

        actor, _ = load_policy(ckpt)

        def ddpg(obs: Any) -> np.ndarray:
            with torch.no_grad():
                a = actor(encode.encode_tensor(obs).unsqueeze(0))[0].cpu().numpy()
            return low + (a + 1.0) * 0.5 * (high - low)

        return ddpg
    if kind == "mppi":
        from latentwrap.planner.controller import MPPIController

        planner_cfg = (ckpt.config.get("training", {}).get("config") or {}).get("planner") or {}
        return MPPIController(ckpt, seed=seed, device="cpu", **planner_cfg).act
    from stable_baselines3 import SAC

    agent = SAC.load(kind, device="cpu")
    on_latents = agent.observation_space.shape == (ckpt.model.latent_dim,)
    return lambda obs: agent.predict(encode(obs) if on_latents else obs, deterministic=True)[0]


def open_loop(
    ckpt: Any, *, steps: int = 150, policy: str = "random", seed: int = 0,
    encoder: str = "momentum",
) -> dict[str, Any]:
    """Acts ``steps`` agent steps in one episode and rolls the model out open loop over them.

    Returns:
        ``predicted`` / ``target`` latents ``(T, latent_dim)`` (``target`` encoded from the
        observed ``o_1..o_T``), ``predicted_reward`` / ``reward`` ``(T,)`` and ``cosine``
        ``(T,)``; ``T`` is ``steps``, or fewer if the episode ends first.
    """
    from latentwrap import load_checkpoint, make_env_from_checkpoint
    from latentwrap.encoder import LatentEncoder

    ckpt = load_checkpoint(ckpt) if not hasattr(ckpt, "model") else ckpt
    env = make_env_from_checkpoint(ckpt)
    act = make_policy(policy, ckpt, env, seed)
    obs, _ = env.reset(seed=seed)
    observations, actions, rewards = [obs], [], []
    for _ in range(steps):
        action = np.asarray(act(obs), dtype=np.float32)
        obs, reward, terminated, truncated, _ = env.step(action)
        observations.append(obs)
        actions.append(action)
        rewards.append(float(reward))
        if terminated or truncated:
            break
    env.close()
    if len(actions) < steps:
        print(f"the episode ended after {len(actions)} agent steps (asked for {steps})",
              file=sys.stderr)

    online = LatentEncoder(ckpt, device="cpu")
    target = LatentEncoder(ckpt, encoder=encoder, device="cpu")
    low, high = ckpt.action_low, ckpt.action_high
    normalised = 2.0 * (np.stack(actions) - low) / (high - low) - 1.0  # the model's [-1, 1]
    model = online.model
    with torch.no_grad():
        z0 = online.encode_tensor(observations[0]).unsqueeze(0)
        a = torch.as_tensor(normalised, dtype=torch.float32).unsqueeze(1)
        latents, predicted_reward = model.rollout(z0, a)
    predicted = latents[:, 0].numpy()
    batch = observations[1:]
    if isinstance(batch[0], dict):
        batch = {k: np.stack([o[k] for o in batch]) for k in batch[0]}
    else:
        batch = np.stack(batch)
    targets = target(batch, batched=True)
    cosine = (predicted * targets).sum(-1) / (
        np.linalg.norm(predicted, axis=-1) * np.linalg.norm(targets, axis=-1) + 1e-8)
    return {"predicted": predicted, "target": targets, "reward": np.array(rewards),
            "predicted_reward": predicted_reward[:, 0].numpy(), "cosine": cosine,
            "env_id": ckpt.config["env"].get("id"),
            "env_steps": ckpt.config["training"].get("env_steps"),
            "action_repeat": ckpt.action_repeat}


def plot_open_loop(ckpt: Any, out: str | Path, *, steps: int = 150, policy: str = "random",
                   seed: int = 0, dims: int = 4, encoder: str = "momentum") -> Path:
    """Draws the open-loop prediction figure into a PNG; returns its path.

    The latent panels show the ``dims`` dimensions that vary most along the observed trajectory.
    """
    result = open_loop(ckpt, steps=steps, policy=policy, seed=seed, encoder=encoder)
    target, predicted = result["target"], result["predicted"]
    t = np.arange(1, len(target) + 1)
    chosen = np.argsort(target.std(0))[::-1][:dims]
    panels = len(chosen) + 2
    cols = 2
    rows = -(-panels // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(11, 2.6 * rows), squeeze=False, sharex=True)
    flat = list(axes.flat)
    target_name = "momentum" if encoder == "momentum" else "online"
    for ax, d in zip(flat, chosen, strict=False):
        ax.plot(t, target[:, d], color="k", lw=1.4, label=f"encoded ({target_name} encoder)")
        ax.plot(t, predicted[:, d], color="tab:red", lw=1.2, ls="--", label="predicted (open loop)")
        ax.set_ylabel(f"latent dim {d}")
    ax = flat[len(chosen)]
    ax.plot(t, result["reward"], color="k", lw=1.4, label="true reward")
    ax.plot(t, result["predicted_reward"], color="tab:red", lw=1.2, ls="--",
            label="predicted reward")
    ax.set_ylabel("reward per agent step")
    ax.legend(fontsize=8)
    ax = flat[len(chosen) + 1]
    ax.plot(t, result["cosine"], color="tab:blue", lw=1.2)
    ax.set_ylim(min(-0.05, float(result["cosine"].min()) - 0.05), 1.05)
    ax.set_ylabel("cos(predicted, encoded)")
    flat[0].legend(fontsize=8)
    for ax in flat[:panels]:
        ax.grid(alpha=0.3)
    for ax in flat[panels:]:
        ax.set_visible(False)
    for ax in flat[max(0, panels - cols):panels]:
        ax.set_xlabel(f"agent steps predicted from one observation (x{result['action_repeat']} "
                      "env steps)")
        ax.xaxis.set_tick_params(labelbottom=True)
    trained = result["env_steps"]
    fig.suptitle(f"Open-loop prediction: {result['env_id']} (model trained {trained} env steps), "
                 f"{policy} actions")
    return _save(fig, out)


# ----------------------------------------------------------------------------------------- CLI


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    c = sub.add_parser("curves", help="learning curves from eval CSVs")
    c.add_argument("paths", nargs="+", help="eval.csv files, sac_comparison CSVs or directories")
    c.add_argument("--out", required=True, help="PNG to write")
    c.add_argument("--title")
    o = sub.add_parser("openloop", help="open-loop latent and reward predictions")
    o.add_argument("--ckpt", required=True)
    o.add_argument("--steps", type=int, default=150, help="agent steps to predict")
    o.add_argument("--policy", default="random", help="random, ddpg, mppi or a saved SB3 SAC .zip")
    o.add_argument("--encoder", choices=["momentum", "online"], default="momentum",
                   help="encoder of the observed trajectory's latents")
    o.add_argument("--dims", type=int, default=4, help="latent dimensions to draw")
    o.add_argument("--seed", type=int, default=0)
    o.add_argument("--out", required=True, help="PNG to write")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    if args.command == "curves":
        out = plot_curves(args.paths, args.out, title=args.title)
    else:
        out = plot_open_loop(args.ckpt, args.out, steps=args.steps, policy=args.policy,
                             seed=args.seed, dims=args.dims, encoder=args.encoder)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
