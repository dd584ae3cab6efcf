"""Return against milliseconds per action of MPPI configurations, with each checkpoint's Pareto
front: what a cheaper planner keeps of the paper setting's return.

For every checkpoint, plays the paper setting and cheaper configurations (the presets of
``MPPIController.from_preset`` and combinations of population, iterations, noise exponent,
elite memory and policy samples) for ``--episodes`` episodes from seeded starts (episode ``i``
resets its env with seed ``i``, the same starts for every configuration), greedy, at
``--threads`` threads (1 by default) and batch 1, timing every action. Writes one CSV row per
checkpoint and configuration (its sizes, ms per action, return mean/std and per episode, the
fraction of the paper setting's return, machine, git revision, torch) and one PNG per
checkpoint: return against ms per action, guided and unguided configurations in two colours,
the non-dominated configurations joined and named as the front, ``--mark`` (the preset chosen
for speed) starred, 90% of the paper setting's return and the ``--budget-ms`` line drawn.

Rows of earlier runs in ``--out`` stay (``--fresh`` starts anew), and the CSV is rewritten after
each configuration, so the evidence can be gathered a few configurations at a time: a
configuration measured again replaces its row, and the plots show every row of the CSV.
``--replot`` (or :func:`replot`, which ``python benchmarks/zoo_cards.py cards`` calls for every
CSV of ``results/mppi_pareto/``) redraws the plots from the CSV alone.

Usage:
    python benchmarks/mppi_pareto.py CKPT [CKPT ...] [--episodes 10] [--max-steps N]
        [--configs paper,fast,realtime,...] [--out results/mppi_pareto] [--threads 1]
        [--mark CONFIG] [--replot]
"""

from __future__ import annotations

import argparse
import csv
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
import torch
from provenance import cpu_model, git_revision, load_average

from latentwrap.checkpoint.format import Checkpoint, load_checkpoint
from latentwrap.checkpoint.schema import check_action_bounds
from latentwrap.encoder import LatentEncoder
from latentwrap.envs.make import make_env_from_checkpoint
from latentwrap.planner.controller import MPPIController
from latentwrap.planner.guidance import PolicyGuidance
from latentwrap.planner.settings import DEFAULTS, PRESETS
from latentwrap.policy import load_policy

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt  # noqa: E402


def sized(**settings: Any) -> tuple[str, dict[str, Any]]:
    """A configuration of explicit sizes, independent of what the presets are: horizon 12,
    64 x 8 x 2, smooth noise (``noise_beta=2``), 30% of the elites kept and policy guidance
    where the checkpoint holds an actor and critic, each replaced by ``settings``."""
    base = {"horizon": 12, "population": 64, "elites": 8, "iterations": 2, "noise_beta": 2.0,
            "keep_elites": 0.3, "policy_guidance": "auto"}
    return "paper", {**base, **settings}


#: Each configuration: the preset it starts from and what it changes. The presets' rows track
#: what the presets are; every other configuration names its sizes (``h`` horizon, ``p``
#: population x elites x iterations, ``beta`` noise exponent, ``keep`` elites kept, ``policy``
#: guided, ``policyNN`` NN% as many policy samples as sampled ones).
CONFIGS: dict[str, tuple[str, dict[str, Any]]] = {
    "paper": ("paper", {}),
    "fast": ("fast", {}),
    "realtime": ("realtime", {}),
    "p256x32x4": ("paper", {"population": 256, "elites": 32, "iterations": 4}),
    "p128x16x3": ("paper", {"population": 128, "elites": 16, "iterations": 3}),
    "p128x16x3-beta2": ("paper", {"population": 128, "elites": 16, "iterations": 3,
                                  "noise_beta": 2.0}),
    "p64x8x2": ("paper", {"population": 64, "elites": 8, "iterations": 2}),
    "p48x6x2": ("paper", {"population": 48, "elites": 6, "iterations": 2}),
    "p32x4x2": ("paper", {"population": 32, "elites": 4, "iterations": 2}),
    "p32x4x3": ("paper", {"population": 32, "elites": 4, "iterations": 3}),
    "p32x4x2-keep": ("paper", {"population": 32, "elites": 4, "iterations": 2,
                               "keep_elites": 0.3}),
    "p64x8x2-beta2-keep": sized(policy_guidance=False),
    "p64x8x2-beta2-keep-policy": sized(),
    "p64x8x2-beta1-keep-policy": sized(noise_beta=1.0),
    "p32x4x2-beta2-keep-policy": sized(population=32, elites=4),
    "p64x8x1-beta2-policy": sized(iterations=1, keep_elites=0.0),
    "h8-p64x8x2-beta2-keep-policy": sized(horizon=8),
    "h8-p32x4x1-beta2-policy": sized(horizon=8, population=32, elites=4, iterations=1,
                                     keep_elites=0.0),
    "h6-p64x8x1-beta2-policy": sized(horizon=6, iterations=1, keep_elites=0.0),
    "h6-p48x6x1-beta2-policy25": sized(horizon=6, population=48, elites=6, iterations=1,
                                       keep_elites=0.0, policy_fraction=0.25),
    "h4-p64x8x1-beta2-policy": sized(horizon=4, iterations=1, keep_elites=0.0),
    "h4-p32x4x1-beta2-policy": sized(horizon=4, population=32, elites=4, iterations=1,
                                     keep_elites=0.0),
    "h6-p32x4x1-beta2-policy50": sized(horizon=6, population=32, elites=4, iterations=1,
                                       keep_elites=0.0, policy_fraction=0.5),
    "h4-p48x6x1-beta2-policy25": sized(horizon=4, population=48, elites=6, iterations=1,
                                       keep_elites=0.0, policy_fraction=0.25),
}
for _name, _sizes in {"p32x4x2-beta2-keep": {"population": 32, "elites": 4},
                      "p32x4x1-beta2": {"population": 32, "elites": 4, "iterations": 1,
                                        "keep_elites": 0.0},
                      "h8-p64x8x1-beta2": {"horizon": 8, "iterations": 1, "keep_elites": 0.0},
                      "p64x8x1-beta2": {"iterations": 1, "keep_elites": 0.0},
                      "h8-p32x4x2-beta2-keep": {"horizon": 8, "population": 32, "elites": 4},
                      "p48x6x1-beta2": {"population": 48, "elites": 6, "iterations": 1,
                                        "keep_elites": 0.0},
                      "h8-p48x6x2-beta2-keep": {"horizon": 8, "population": 48, "elites": 6},
                      "p24x4x2-beta2-keep": {"population": 24, "elites": 4},
                      "p16x4x2-beta2-keep": {"population": 16, "elites": 4},
                      "h10-p24x4x2-beta2-keep": {"horizon": 10, "population": 24, "elites": 4},
                      "p16x4x3-beta2-keep": {"population": 16, "elites": 4, "iterations": 3},
                      }.items():  # unguided
    CONFIGS[_name] = sized(policy_guidance=False, **_sizes)
for _h, _p in ((6, 24), (5, 24), (6, 16), (4, 24)):
    CONFIGS[f"h{_h}-p{_p}x4x1-beta2-policy100"] = sized(
        horizon=_h, population=_p, elites=4, iterations=1, keep_elites=0.0, policy_fraction=1.0)

#: Unguided sizes with the rollouts in bf16 (``precision="bfloat16"``): the same plan where the
#: CPU or GPU has bf16 arithmetic and the products cost a fraction of float32's.
for _name, _sizes in {"p64x8x2-beta2-keep": {}, "p96x12x2-beta2-keep": {"population": 96,
                                                                       "elites": 12},
                      "p128x16x2-beta2-keep": {"population": 128, "elites": 16},
                      "p64x8x3-beta2-keep": {"iterations": 3},
                      "p128x16x3": {"population": 128, "elites": 16, "iterations": 3,
                                    "noise_beta": 0.0, "keep_elites": 0.0},
                      "p64x8x3": {"iterations": 3, "noise_beta": 0.0, "keep_elites": 0.0},
                      }.items():
    CONFIGS[f"{_name}-bf16"] = sized(policy_guidance=False, precision="bfloat16", **_sizes)
for _preset in ("realtime", "fast"):
    CONFIGS[f"{_preset}-bf16"] = (_preset, {"precision": "bfloat16"})

#: The configuration the plots star by default: the preset chosen for speed.
MARK = "realtime"
#: The latency budget the plots draw by default, ms per action: 50 plans a second.
BUDGET_MS = 20.0

#: Not a plan: the checkpoint's own DDPG actor acting alone on the encoded observation, timed
#: like the plans: the strongest baseline a guided plan has to beat. Drawn as a line, not a
#: point of the front.
ACTOR = "actor"

FIELDS = [
    "checkpoint", "config", "preset", "horizon", "population", "elites", "iterations",
    "noise_beta", "keep_elites", "policy_samples", "model_rows_per_action", "episodes",
    "max_steps", "actions_timed", "ms_per_action_mean", "ms_per_action_median", "return_mean",
    "return_std", "fraction_of_paper", "returns", "threads", "cpu_model", "load_average",
    "git_revision", "torch_version", "precision",
]


def checkpoint_name(arg: str) -> str:
    """A short name for a checkpoint argument: its folder, file stem or zoo name."""
    path = Path(arg)
    if path.name == "latentwrap.safetensors":
        path = path.parent
    return path.stem if path.suffix == ".safetensors" else path.name


class ActorController:
    """The checkpoint's DDPG actor on the encoded observation, with the planner's ``act`` /
    ``reset`` and size attributes (all 0), so :func:`play` and :func:`measure` time it alike.

    Raises:
        ValueError: If the checkpoint holds no actor (a ``--mode dynamics`` one).
    """

    horizon = population = elites = iterations = num_policy_samples = 0
    noise_beta = keep_elites = 0.0

    def __init__(self, ckpt: Checkpoint) -> None:
        if "actor" not in PolicyGuidance.stored(ckpt):
            raise ValueError("configuration 'actor' needs a checkpoint with a DDPG actor (one "
                             "trained with --mode ddpg); this one holds none")
        self.encoder = LatentEncoder(ckpt, device="cpu")
        self.actor, _ = load_policy(ckpt)
        self.low, self.high = check_action_bounds(
            ckpt.config.get("action_space"), ckpt.model.action_dim, "ActorController")

    def reset(self) -> None:
        """Nothing to forget: the actor is memoryless."""

    def act(self, obs: Any) -> np.ndarray:
        """The actor's mean action for ``obs``, rescaled from ``[-1, 1]`` to the env's bounds."""
        with torch.no_grad():
            a = self.actor(torch.as_tensor(self.encoder(obs)).unsqueeze(0))[0].numpy()
        return (self.low + (a + 1.0) * 0.5 * (self.high - self.low)).astype(np.float32)


def build(ckpt: Checkpoint, config: str, seed: int = 0) -> MPPIController | ActorController:
    """The controller of ``config`` for ``ckpt``: an :class:`MPPIController`, or for
    :data:`ACTOR` the checkpoint's own actor."""
    if config == ACTOR:
        return ActorController(ckpt)
    preset, overrides = CONFIGS[config]
    return MPPIController.from_preset(ckpt, preset, device="cpu", seed=seed, **overrides)


def play(planner: MPPIController, env: Any, seed: int, max_steps: int | None
         ) -> tuple[float, list[float]]:
    """One greedy episode from ``env.reset(seed=seed)``: its return and each action's seconds."""
    obs, _ = env.reset(seed=seed)
    planner.reset()
    total, seconds, done = 0.0, [], False
    while not done and (max_steps is None or len(seconds) < max_steps):
        start = time.perf_counter()
        action = planner.act(obs)
        seconds.append(time.perf_counter() - start)
        obs, reward, terminated, truncated, _ = env.step(action)
        total += float(reward)
        done = terminated or truncated
    return total, seconds


def measure(ckpt: Checkpoint, config: str, episodes: int, max_steps: int | None
            ) -> dict[str, Any]:
    """Plays ``config`` for ``episodes`` seeded episodes; returns its CSV row's measured part."""
    planner = build(ckpt, config)
    env = make_env_from_checkpoint(ckpt)
    try:
        obs, _ = env.reset(seed=0)
        planner.act(obs)  # warm-up: first-call allocations are not an action's latency
        returns, seconds = [], []
        for episode in range(episodes):
            ret, secs = play(planner, env, episode, max_steps)
            returns.append(ret)
            seconds += secs
    finally:
        env.close()
    rows = planner.population + planner.num_policy_samples
    return {
        "config": config, "preset": "" if config == ACTOR else CONFIGS[config][0],
        "horizon": planner.horizon,
        "population": planner.population, "elites": planner.elites,
        "iterations": planner.iterations, "noise_beta": planner.noise_beta,
        "keep_elites": planner.keep_elites, "policy_samples": planner.num_policy_samples,
        "model_rows_per_action": rows * planner.horizon * planner.iterations,
        "episodes": episodes, "max_steps": max_steps or "", "actions_timed": len(seconds),
        "ms_per_action_mean": round(1000 * statistics.fmean(seconds), 3),
        "ms_per_action_median": round(1000 * statistics.median(seconds), 3),
        "return_mean": round(statistics.fmean(returns), 3),
        "return_std": round(statistics.pstdev(returns), 3),
        "returns": ";".join(f"{r:.3f}" for r in returns),
        "precision": getattr(planner, "precision", "float32"),
    }


def with_fractions(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """``rows`` with ``fraction_of_paper`` set from each checkpoint's paper-setting row."""
    paper = {r["checkpoint"]: float(r["return_mean"]) for r in rows if r["config"] == "paper"}
    for row in rows:
        base = paper.get(row["checkpoint"])
        row["fraction_of_paper"] = f"{float(row['return_mean']) / base:.4f}" if base else ""
    return rows


def read_rows(table: Path) -> list[dict[str, Any]]:
    """The rows of an earlier run's CSV."""
    with open(table, newline="") as f:
        return list(csv.DictReader(f))


def write_rows(table: Path, rows: list[dict[str, Any]]) -> None:
    """Writes ``rows`` (fractions recomputed), checkpoint by checkpoint, via a temporary file."""
    rows = sorted(with_fractions(rows), key=lambda r: r["checkpoint"])  # stable: configs in order
    tmp = table.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=FIELDS)
        writer.writeheader()
        writer.writerows(rows)
    os.replace(tmp, table)


def pareto_front(points: list[tuple[float, float]]) -> list[int]:
    """Indices of the non-dominated ``(ms, return)`` points (no other is as fast and as good,
    and strictly better in one), fastest first."""
    order = sorted(range(len(points)), key=lambda i: (points[i][0], -points[i][1]))
    front, best = [], -np.inf
    for i in order:
        if points[i][1] > best:
            front.append(i)
            best = points[i][1]
    return front


def settings_of(config: str) -> dict[str, Any]:
    """The constructor settings ``config`` resolves to ("auto" guidance left as is)."""
    preset, overrides = CONFIGS[config]
    return {**DEFAULTS, **PRESETS[preset], **overrides}


def mark_label(mark: str) -> str:
    """The legend of the starred configuration, naming the preset whose settings it has."""
    if mark in PRESETS:
        return f"preset {mark}"
    same = [p for p in PRESETS if settings_of(mark) == settings_of(p)]
    return f"{mark} (preset {same[0]})" if same else mark


def starred_config(configs: list[str], mark: str) -> str | None:
    """The configuration of ``configs`` to star: ``mark`` itself, else the first one with its
    settings (a preset's sizes measured under their own name).

    Example:
        >>> starred_config(["paper", "h6-p16x4x1-beta2-policy100"], "realtime")
        'h6-p16x4x1-beta2-policy100'
        >>> starred_config(["paper"], "realtime") is None
        True
    """
    if mark in configs:
        return mark
    if mark not in CONFIGS:
        return None
    return next((c for c in configs if c in CONFIGS and settings_of(c) == settings_of(mark)), None)


def plot(rows: list[dict[str, Any]], name: str, path: Path, mark: str, budget_ms: float) -> None:
    """Return against ms per action for one checkpoint's rows, the front drawn, ``mark`` starred,
    the actor's row (if measured) a horizontal line."""
    actor = [r for r in rows if r["config"] == ACTOR]
    rows = [r for r in rows if r["config"] != ACTOR]
    ms = [float(r["ms_per_action_mean"]) for r in rows]
    ret = [float(r["return_mean"]) for r in rows]
    std = [float(r["return_std"]) for r in rows]
    fig, ax = plt.subplots(figsize=(7, 4.5))
    guided = [int(r["policy_samples"]) > 0 for r in rows]
    for kind, color, label in ((True, "tab:green", "guided by the actor and critic"),
                               (False, "tab:blue", "unguided")):
        idx = [i for i, g in enumerate(guided) if g == kind]
        if idx:
            ax.errorbar([ms[i] for i in idx], [ret[i] for i in idx],
                        yerr=[std[i] for i in idx], fmt="o", color=color, alpha=0.7, capsize=3,
                        label=f"{label} (mean ± std over episodes)")
    front = pareto_front(list(zip(ms, ret, strict=True)))
    ax.step([ms[i] for i in front], [ret[i] for i in front], where="post", color="tab:orange",
            label="Pareto front")
    # Names only where they matter (the front, the star, the paper setting): the rest are
    # in the CSV and docs/planning.md's table, and a cluster of names is unreadable.
    star = starred_config([r["config"] for r in rows], mark)
    for i, (r, x, y) in enumerate(zip(rows, ms, ret, strict=True)):
        if i in front or r["config"] in (star, "paper"):
            ax.annotate(r["config"], (x, y), textcoords="offset points", xytext=(4, 4),
                        fontsize=7)
        if r["config"] == star:
            ax.plot(x, y, marker="*", markersize=16, color="tab:red", linestyle="none",
                    label=mark_label(star))
    paper = [r for r in rows if r["config"] == "paper"]
    if paper:
        ax.axhline(0.9 * float(paper[0]["return_mean"]), color="grey", linestyle="--",
                   linewidth=1, label="90% of the paper setting's return")
    if actor:
        ms_actor = float(actor[0]["ms_per_action_mean"])
        ax.axhline(float(actor[0]["return_mean"]), color="black", linewidth=1,
                   label=f"the checkpoint's actor alone ({ms_actor:.1f} ms per action)")
    ax.axvline(budget_ms, color="grey", linestyle=":", linewidth=1,
               label=f"{budget_ms:g} ms ({1000 / budget_ms:g} Hz)")
    ax.set_xscale("log")
    ax.set_xlabel("ms per action (1 thread, batch 1)")
    ax.set_ylabel("episode return")
    episodes = rows[0]["episodes"]
    ax.set_title(f"{name}: MPPI return against latency ({episodes} seeded "
                 f"episode{'s' if int(episodes) != 1 else ''} each)")
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_each(rows: list[dict[str, Any]], names: list[str], out: Path, mark: str = MARK,
              budget_ms: float = BUDGET_MS) -> list[Path]:
    """Draws :func:`plot` of each checkpoint of ``names`` from its ``rows`` as
    ``out/mppi_pareto_NAME.png``; returns the plots' paths."""
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in names:
        paths.append(out / f"mppi_pareto_{name}.png")
        plot([r for r in rows if r["checkpoint"] == name], name, paths[-1], mark, budget_ms)
    return paths


def replot(table: Path, out: Path | None = None, mark: str = MARK,
           budget_ms: float = BUDGET_MS) -> list[Path]:
    """Redraws, measuring nothing, the plot of every checkpoint in ``table`` (an earlier run's
    CSV) into ``out`` (the CSV's own folder when ``None``), as ``--replot`` does; returns the
    plots' paths."""
    rows = read_rows(table)
    names = sorted({r["checkpoint"] for r in rows})
    return plot_each(rows, names, table.parent if out is None else out, mark, budget_ms)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoints", nargs="+", help="checkpoint paths or zoo names")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--max-steps", type=int, default=None,
                        help="cap each episode at this many actions (a quick smoke run)")
    parser.add_argument("--configs", default=",".join(CONFIGS),
                        help=f"comma-separated subset of: {', '.join(CONFIGS)}; and {ACTOR!r}, "
                             "the checkpoint's own DDPG actor alone")
    parser.add_argument("--out", default="results/mppi_pareto", help="folder for CSV and PNGs")
    parser.add_argument("--threads", type=int, default=1, help="torch.set_num_threads")
    parser.add_argument("--mark", default=MARK, help="configuration starred in the plots")
    parser.add_argument("--budget-ms", type=float, default=BUDGET_MS,
                        help="latency budget drawn in the plots")
    parser.add_argument("--fresh", action="store_true",
                        help="start the CSV anew (default: keep the rows of earlier runs)")
    parser.add_argument("--replot", action="store_true",
                        help="measure nothing: redraw the plots of the CSV in --out")
    args = parser.parse_args(argv)
    configs = [c for c in args.configs.split(",") if c]
    unknown = [c for c in configs if c not in CONFIGS and c != ACTOR]
    if unknown or not configs:
        parser.error(f"unknown or no configuration(s) {unknown}; choose from "
                     f"{[*CONFIGS, ACTOR]}")
    if args.episodes < 1 or (args.max_steps is not None and args.max_steps < 1):
        parser.error("--episodes and --max-steps must be >= 1")
    torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    machine = {"threads": torch.get_num_threads(), "cpu_model": cpu_model(),
               "git_revision": git_revision(), "torch_version": torch.__version__}
    given = sys.argv[1:] if argv is None else argv
    print(f"command: python benchmarks/mppi_pareto.py {' '.join(given)}")
    print(f"machine: {machine['cpu_model']} ({os.cpu_count()} logical cores), torch "
          f"{machine['torch_version']}, {machine['threads']} threads, git revision "
          f"{machine['git_revision']}")
    table = out / "mppi_pareto.csv"
    # rows of earlier runs stay, so the evidence can be measured a few configurations at a time;
    # a configuration measured again replaces its row
    all_rows = [] if args.fresh or not table.is_file() else read_rows(table)
    names = []
    if args.replot:
        names = sorted({r["checkpoint"] for r in all_rows}
                       & {checkpoint_name(a) for a in args.checkpoints})
        if not names:
            parser.error(f"--replot: {table} has no rows of {args.checkpoints}")
    for arg in [] if args.replot else args.checkpoints:
        ckpt, name = load_checkpoint(arg), checkpoint_name(arg)
        names.append(name)
        for config in configs:
            row = {"checkpoint": name, **machine, **measure(ckpt, config, args.episodes,
                                                             args.max_steps)}
            row["load_average"] = load_average()
            all_rows = [r for r in all_rows if (r["checkpoint"], r["config"]) != (name, config)]
            all_rows.append(row)
            print(f"{name} {config}: {row['ms_per_action_mean']:.2f} ms/action, return "
                  f"{row['return_mean']:.1f} ± {row['return_std']:.1f} ({row['returns']})",
                  flush=True)
            write_rows(table, all_rows)  # an interrupted run keeps what it finished
    plot_each(all_rows, names, out, args.mark, args.budget_ms)
    print(f"{'read' if args.replot else 'wrote'} {table}; drew {len(names)} plot(s) in {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
