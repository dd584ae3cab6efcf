"""Cards of the zoo's planning latents, and the table of every controller on the same starts.

    python benchmarks/planning_cards.py table     # the same-starts table of docs/planning.md
    python benchmarks/planning_cards.py plans     # the table of the DDPG latents' plans

(the condensed table: each task's actor, presets and best cheap plan; a card shows every row;
the plans' table: every configuration measured on a DDPG latent, one column per latent).

A planning latent (``--mode dynamics``, a zoo name ending in ``-dynamics``) has no actor, so its
card is about plans: the planning return against env steps, the model's open-loop error over the
plan horizon, and what each controller scores on the same seeded starts, beside the task's DDPG
latent (its own actor alone, its guided plans, its unguided plans). Every figure comes from
committed files:

- training: ``<run>/eval.csv``, ``<run>/config.json`` (the planner that collected the data) and
  ``<run>/provenance.json`` (``benchmarks/learning.py``);
- the model: ``results/zoo/NAME/openloop.csv`` (``benchmarks/zoo_measure.py NAME --what
  openloop``: under the ``realtime`` plan and under random actions);
- the controllers: ``results/mppi_pareto/NAME/mppi_pareto.csv`` and
  ``results/mppi_pareto/TASK/mppi_pareto.csv`` (``benchmarks/mppi_pareto.py``: episode ``i``
  from ``env.reset(seed=i)`` for every row, so the rows of both latents share their starts);
- the other training seeds (the index's ``seeds_run`` beyond the shipped one): each seed's run
  beside the shipped one, ``results/zoo/NAME/dynamics-seed<S>/`` (its CSVs; its checkpoint is
  not shipped), with its plans on the same starts in ``plans/mppi_pareto.csv`` there
  (``benchmarks/mppi_pareto.py results/zoo/NAME/dynamics-seed<S> --out
  results/zoo/NAME/dynamics-seed<S>/plans``).

``python benchmarks/zoo_cards.py cards`` writes these cards with the others, both tables into
``docs/planning.md``, and redraws every plot of ``results/mppi_pareto/`` from its CSV.
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path
from typing import Any

import mppi_pareto
import mppi_pareto_table
from zoo_cards import openloop_rows, wrap

ROOT = Path(__file__).resolve().parents[1]
PARETO = ROOT / "results" / "mppi_pareto"
SUFFIX = "-dynamics"
#: The real-time budget a recommendation keeps to: 50 plans a second.
BUDGET_MS = 20.0
#: How close to the best return (a fraction of it) a cheaper controller may come and still be
#: the one recommended: returns within 2% are within the spread of 10 episodes on these tasks.
CLOSE = 0.02
#: The fraction of its checkpoint's paper-setting return that a bold cell of the DDPG latents'
#: table keeps (with at most :data:`BUDGET_MS` per action): the aim of a real-time planner.
KEEP = 0.9
#: Horizons the card's open-loop table shows (the plan horizon is 12).
HORIZONS = (1, 2, 4, 6, 8, 10, 12, 16, 20)


#: The columns that make two rows the same plan.
_SIZES = ("horizon", "population", "elites", "iterations", "noise_beta", "keep_elites",
          "policy_samples", "precision")


def _read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _load_json(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text()) if path.exists() else {}


def task_of(name: str) -> str:
    """``"cartpole-swingup-dynamics"`` -> ``"cartpole-swingup"`` (a DDPG latent's own name)."""
    return name[: -len(SUFFIX)] if name.endswith(SUFFIX) else name


def label(row: dict[str, str]) -> str:
    """What a controller row is, in words: the actor, a preset, or a plan of named sizes."""
    config = row["config"]
    if config == "actor":
        return "the DDPG latent's own actor alone"
    guided = int(row["policy_samples"]) > 0
    kind = "guided plan" if guided else "unguided plan"
    name = f"`{config}`" if config in ("paper", "fast", "realtime") else config
    bf16 = " (bf16 rollouts)" if row.get("precision") == "bfloat16" else ""
    return f"{kind} {name}{bf16}"


def controllers(task: str, pareto: Path = PARETO) -> list[dict[str, Any]]:
    """Every measured controller of ``task``: the DDPG latent's rows (``latent`` ``"ddpg"``) and
    the planning latent's (``"dynamics"``), each with its ms per action, return mean and std over
    the same seeded episodes, and what it needs (``guided``: the DDPG actor and critic)."""
    out = []
    for latent, folder in (("ddpg", task), ("dynamics", task + SUFFIX)):
        table = pareto / folder / "mppi_pareto.csv"
        for r in _read_csv(table) if table.exists() else []:
            out.append({"latent": latent, "name": folder, "config": r["config"],
                        "label": label(r), "ms": float(r["ms_per_action_mean"]),
                        "return": float(r["return_mean"]), "std": float(r["return_std"]),
                        "episodes": int(r["episodes"]),
                        "guided": r["config"] == "actor" or int(r["policy_samples"]) > 0,
                        "bf16": r.get("precision") == "bfloat16",
                        "revision": r["git_revision"], "load": r["load_average"],
                        "sizes": tuple(r.get(k) for k in _SIZES)})
    return out


def _pick(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The cheapest of ``rows`` whose return is within :data:`CLOSE` of the best one's."""
    best = max(r["return"] for r in rows)
    return min((r for r in rows if r["return"] >= best - CLOSE * abs(best)),
               key=lambda r: r["ms"])


def recommend(rows: list[dict[str, Any]], budget_ms: float = BUDGET_MS) -> str:
    """One sentence: which controller to pick within ``budget_ms`` (the cheapest one whose
    return is within :data:`CLOSE` of the best there), and, where that one needs the DDPG actor,
    the one to pick without an actor; each with its return and cost.

    Example:
        >>> rows = [
        ...     {"latent": "ddpg", "name": "t", "config": "actor", "label": "the actor",
        ...      "ms": 0.3, "return": 800.0, "guided": True},
        ...     {"latent": "ddpg", "name": "t", "config": "realtime", "label": "guided plan",
        ...      "ms": 15.0, "return": 805.0, "guided": True},
        ...     {"latent": "dynamics", "name": "t-dynamics", "config": "realtime",
        ...      "label": "plan", "ms": 12.0, "return": 780.0, "guided": False}]
        >>> recommend(rows)  # doctest: +NORMALIZE_WHITESPACE
        'Pick the actor of `t` (800.0 at 0.3 ms per action); without an actor, plan of
        `t-dynamics` (780.0 at 12.0 ms, 0.97 of the actor).'
    """
    fast = [r for r in rows if r["ms"] <= budget_ms]
    if not fast:
        return f"No controller measured for this task runs within {budget_ms:g} ms per action."
    best = _pick(fast)
    text = (f"Pick {best['label']} of `{best['name']}` ({best['return']:.1f} at "
            f"{best['ms']:.1f} ms per action)")
    free = [r for r in fast if not r["guided"]]
    actor = next((r for r in rows if r["config"] == "actor"), None)
    if best["guided"] and free:
        alt = _pick(free)
        versus = f", {alt['return'] / actor['return']:.2f} of the actor" if actor and actor[
            "return"] > 0 else ""
        text += (f"; without an actor, {alt['label']} of `{alt['name']}` ({alt['return']:.1f} "
                 f"at {alt['ms']:.1f} ms{versus})")
    return text + "."


#: The controllers of a task's condensed row set: the DDPG latent's actor, its guided
#: ``realtime`` (measured under its sizes' name in older rows) and unguided paper setting, and
#: the planning latent's presets.
SHOWN = {"ddpg": ("actor", "realtime", "h6-p16x4x1-beta2-policy100", "paper"),
         "dynamics": ("paper", "fast", "realtime")}


def same_starts_table(tasks: list[str], pareto: Path = PARETO, *, condensed: bool = False
                      ) -> str:
    """The Markdown table of every controller of ``tasks`` on the same seeded starts, with one
    recommendation line per task below it; ``condensed``: only the rows of :data:`SHOWN` and
    the planning latent's best other one within :data:`BUDGET_MS` (the recommendation still
    weighs every row)."""
    lines = ["| task | latent | controller | needs | ms per action | return (mean +/- std) | "
             "of the actor | of the planning latent's paper setting | revision |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    advice = []
    for task in tasks:
        rows = controllers(task, pareto)
        if not rows:
            continue
        actor = next((r["return"] for r in rows if r["config"] == "actor"), None)
        paper = next((r["return"] for r in rows if r["latent"] == "dynamics"
                      and r["config"] == "paper"), None)
        shown = rows
        if condensed:
            shown = [r for r in rows if r["config"] in SHOWN[r["latent"]]]
            same = {(r["latent"], r["sizes"]) for r in shown}
            others = [r for r in rows if r["latent"] == "dynamics" and r["ms"] <= BUDGET_MS
                      and ("dynamics", r["sizes"]) not in same]
            if others:
                shown.append(max(others, key=lambda r: r["return"]))
        order = {"actor": 0}
        for r in sorted(shown, key=lambda r: (r["latent"], order.get(r["config"], 1), -r["ms"])):
            needs = "actor and critic" if r["guided"] else "nothing"
            if r.get("bf16"):
                needs = "bf16 arithmetic" if needs == "nothing" else f"{needs}, bf16 arithmetic"
            frac_actor = f"{r['return'] / actor:.2f}" if actor else "-"
            frac_paper = f"{r['return'] / paper:.2f}" if paper and r["latent"] == "dynamics" \
                else "-"
            lines.append(f"| {task} | `{r['name']}` | {r['label']} | {needs} | {r['ms']:.1f} | "
                         f"{r['return']:.1f} +/- {r['std']:.1f} | {frac_actor} | {frac_paper} | "
                         f"{r['revision']} |")
        advice.append(f"- **{task}**: {recommend(rows)}")
    return "\n".join(lines + [""] + advice)


def summary(tasks: list[str], pareto: Path = PARETO) -> str:
    """The README's paragraph: per task, the planning latent's ``realtime`` and paper-setting
    returns beside the DDPG latent's own actor on the same starts, and which tasks plan well
    without an actor (``realtime`` at 90% of the actor or more)."""
    parts, good, short = [], [], []
    for task in tasks:
        rows = {(r["latent"], r["config"]): r for r in controllers(task, pareto)}
        realtime, actor = rows.get(("dynamics", "realtime")), rows.get(("ddpg", "actor"))
        if realtime is None or actor is None:
            continue
        paper = rows.get(("dynamics", "paper"))
        paper_text = "" if paper is None else f", the paper setting {paper['return']:.0f}"
        parts.append(f"{task} {realtime['return']:.0f} at {realtime['ms']:.1f} ms per action"
                     f"{paper_text}, against the actor's {actor['return']:.0f}")
        (good if realtime["return"] >= 0.9 * actor["return"] else short).append(f"`{task}`")
    if not parts:
        return "Not measured yet: `python benchmarks/mppi_pareto.py NAME-dynamics`."
    text = ("On the same 10 seeded starts, at one thread, `realtime` on the planning latents "
            "returned " + "; ".join(parts) + " (the DDPG latent's own actor alone, "
            "[docs/planning.md](docs/planning.md)).")
    if good:
        verb = "keeps" if len(good) == 1 else "keep"
        text += (f" Planned without an actor, {', '.join(good)} {verb} 90% or more of the "
                 "actor's return")
        text += "; " if short else "."
    else:
        text += " "
    if short:
        text += (f"{'o' if good else 'O'}n {', '.join(short)} a real-time plan keeps less, and "
                 "the DDPG latent's actor (or a plan it guides) is the better controller.")
    return text


def seed_runs(e: dict[str, Any]) -> dict[int, Path]:
    """Every training seed of a planning latent's index record ``e`` and its run folder: the
    shipped seed's is ``e["run"]``, each other seed of ``e["seeds_run"]`` sits beside it under
    the same name with its own seed. The shipped seed comes first.

    Example:
        >>> runs = seed_runs({"run": "results/zoo/a-dynamics/dynamics-seed1", "seed": 1,
        ...                   "seeds_run": [1, 2]})
        >>> {s: p.relative_to(ROOT).as_posix() for s, p in runs.items()}
        {1: 'results/zoo/a-dynamics/dynamics-seed1', 2: 'results/zoo/a-dynamics/dynamics-seed2'}
    """
    shipped = ROOT / e["run"]
    stem = shipped.name.rsplit("-seed", 1)[0]
    runs = {e.get("seed"): shipped}
    for seed in e.get("seeds_run") or []:
        runs.setdefault(seed, shipped.parent / f"{stem}-seed{seed}")
    return runs


def eval_curve(run: Path) -> dict[int, float]:
    """``{env_step: planning return}`` of a run's training evaluations (empty where none)."""
    table = run / "eval.csv"
    return {int(r["env_step"]): float(r["eval_return"])
            for r in (_read_csv(table) if table.exists() else [])}


def seed_plans(name: str, e: dict[str, Any], pareto: Path = PARETO
               ) -> dict[int, dict[str, dict[str, str]]]:
    """Each training seed's plans on the same starts, ``{seed: {config: CSV row}}``: the shipped
    seed's from ``pareto/NAME/mppi_pareto.csv``, another seed's from its run's
    ``plans/mppi_pareto.csv`` (empty where not measured)."""
    out = {}
    for seed, run in seed_runs(e).items():
        table = pareto / name / "mppi_pareto.csv" if seed == e.get("seed") \
            else run / "plans" / "mppi_pareto.csv"
        out[seed] = {r["config"]: r for r in (_read_csv(table) if table.exists() else [])}
    return out


def _revisions(prov: list[dict[str, Any]]) -> str:
    """The git revisions of a run's segments, each once, in order: ``"ae083ee"``."""
    return ", ".join(dict.fromkeys(seg["git_revision"] for seg in prov))


def _wall(prov: list[dict[str, Any]]) -> str:
    """A run's wall time over its segments, in words; where a segment was stopped before it
    could record its time (and was resumed), the sum of the others is a lower bound.

    Example:
        >>> _wall([{"wall_time_s": 600.0}])
        '10 minutes of wall time'
        >>> _wall([{}, {"wall_time_s": 929.4}])
        'at least 15 minutes of wall time over 2 segments, one stopped and resumed'
    """
    wall = sum(seg.get("wall_time_s", 0.0) for seg in prov)
    stopped = sum("wall_time_s" not in seg for seg in prov)
    if not stopped:
        return f"{wall / 60:.0f} minutes of wall time"
    what = "one stopped and resumed" if stopped == 1 else f"{stopped} stopped and resumed"
    return f"at least {wall / 60:.0f} minutes of wall time over {len(prov)} segments, {what}"


def _shown(path: Path) -> str:
    """``path`` as the docs name it: from the repository's root where it lies inside it."""
    return path.relative_to(ROOT).as_posix() if path.is_relative_to(ROOT) else path.as_posix()


def _mean_range(values: list[float]) -> str:
    """``"650.0 (600.0-700.0)"``: the mean over seeds and their range."""
    return f"{sum(values) / len(values):.1f} ({min(values):.1f}-{max(values):.1f})"


def seeds_section(name: str, e: dict[str, Any], pareto: Path = PARETO) -> list[str]:
    """The card's lines on the training seeds: each seed's planning return against env steps,
    and each controller measured on every seed on the same starts, with the mean over the seeds
    and their range; empty where one seed was run."""
    runs = seed_runs(e)
    if len(runs) < 2:
        return []
    shipped = e.get("seed")
    others = [s for s in runs if s != shipped]
    curves = {s: eval_curve(run) for s, run in runs.items()}
    heads = [f"seed {s}" + (" (shipped)" if s == shipped else "") for s in runs]
    trained = []
    for seed in others:
        prov = _load_json(runs[seed] / "provenance.json").get("segments", [])
        if prov:
            trained.append(f"seed {seed}: git revision {_revisions(prov)} on "
                           f"{', '.join(sorted({seg['machine'] for seg in prov}))}, "
                           f"{_wall(prov)}")
    lines = ["### Seeds", "",
             f"{len(runs)} seeds were trained, each by the same command with its own `--seed`"
             + (f" ({'; '.join(trained)})" if trained else "") + f"; seed {shipped} ships. "
             f"The files of seed{'s' if len(others) > 1 else ''} "
             f"{', '.join(map(str, others))}, but not the checkpoint"
             f"{'s' if len(others) > 1 else ''}, are in "
             + ", ".join(f"`{_shown(runs[s])}/`" for s in others) + ".", ""]
    missing = [s for s in others if not curves[s]]
    if missing:
        lines += [f"Seed {', '.join(map(str, missing))}: no results found.", ""]
    steps = sorted(set().union(*curves.values()))
    lines += ["| env step | " + " | ".join(heads) + " | mean (range) |",
              "| --- | " + " | ".join("---" for _ in heads) + " | --- |"]
    for step in steps:
        got = [curves[s].get(step) for s in runs]
        spread = _mean_range([v for v in got if v is not None]) if None not in got else "-"
        lines.append(f"| {step:,} | " + " | ".join("-" if v is None else f"{v:.1f}" for v in got)
                     + f" | {spread} |")
    plans = seed_plans(name, e, pareto)
    common = [c for c in plans[shipped] if all(c in plans[s] for s in others)]
    if common:
        episodes = sorted({plans[s][c]["episodes"] for s in runs for c in common})
        lines += ["", f"On the same starts ({', '.join(episodes)} greedy episodes, episode `i` "
                  "from `env.reset(seed=i)`, one thread, batch 1): each seed's mean return (the "
                  "shipped seed's milliseconds are in the table below).", "",
                  "| controller | " + " | ".join(heads) + " | mean (range) |",
                  "| --- | " + " | ".join("---" for _ in heads) + " | --- |"]
        for config in sorted(common, key=lambda c: -float(plans[shipped][c][
                "ms_per_action_mean"])):
            got = [float(plans[s][config]["return_mean"]) for s in runs]
            lines.append(f"| {label(plans[shipped][config])} | "
                         + " | ".join(f"{v:.1f}" for v in got) + f" | {_mean_range(got)} |")
    return lines + [""]


def seeds_table(names: list[str], index: dict[str, Any], pareto: Path = PARETO) -> str:
    """``docs/planning.md``'s table of the planning latents trained with several seeds: per
    latent and controller measured on every seed, each seed's mean return on the same starts,
    and the training's last evaluation of each seed."""
    lines = ["| latent | controller | each seed's return | mean (range) |",
             "| --- | --- | --- | --- |"]
    for name in names:
        e = index[name]
        runs = seed_runs(e)
        if len(runs) < 2:
            continue
        last = []
        for run in runs.values():
            curve = eval_curve(run)
            at = max((s for s in curve if s <= e["env_steps"]), default=None)
            last.append(None if at is None else curve[at])
        if None not in last:
            lines.append(f"| `{name}` | training's last evaluation (collection planner) | "
                         + ", ".join(f"{v:.1f}" for v in last) + f" | {_mean_range(last)} |")
        plans = seed_plans(name, e, pareto)
        shipped = e.get("seed")
        for config, r in sorted(plans[shipped].items(),
                                key=lambda kv: -float(kv[1]["ms_per_action_mean"])):
            if all(config in plans[s] for s in runs):
                got = [float(plans[s][config]["return_mean"]) for s in runs]
                lines.append(f"| `{name}` | {label(r)} | " + ", ".join(f"{v:.1f}" for v in got)
                             + f" | {_mean_range(got)} |")
    if len(lines) == 2:
        return "Not measured yet: one training seed per planning latent."
    return "\n".join(lines)


def card(name: str, e: dict[str, Any], cards_dir: Path, pareto: Path = PARETO
         ) -> dict[str, Any]:
    """Writes ``NAME.md`` and ``NAME.png`` of planning latent ``name`` into ``cards_dir``;
    returns the figures for the zoo's index."""
    task = task_of(name)
    run = ROOT / e["run"]
    results = ROOT / "results" / "zoo" / name
    curve = eval_curve(run)
    config = _load_json(run / "config.json")
    prov = _load_json(run / "provenance.json").get("segments", [])
    planner = config.get("planner") or {}
    at = max((s for s in curve if s <= e["env_steps"]), default=None)
    lines = [f"# {name}", "",
             f"A TCRL-dynamics latent for `{e['env_id']}` (action repeat {e['action_repeat']}), "
             f"{e['env_steps']:,} env steps of training on data that its own MPPI plans "
             "collected: no actor, no critic, for planning only. Plan with it by name:", "",
             "```python", "from latentwrap import MPPIController, make_env_from_checkpoint", "",
             f'env = make_env_from_checkpoint("{name}")',
             f'planner = MPPIController.from_preset("{name}", "realtime")',
             "obs, _ = env.reset(seed=0)", "action = planner.act(obs)", "```", "",
             f"![{name}]({name}.png)", "", "## Training", "",
             f"`--mode dynamics`, seed {e.get('seed')}, every action planned by MPPI with "
             f"{json.dumps(planner) if planner else 'the paper setting'} (collection and the "
             f"greedy evaluations alike): `{prov[0]['command'] if prov else '?'}` at git "
             f"revision {_revisions(prov) or '?'}, {_wall(prov)} on "
             f"{', '.join(sorted({s['machine'] for s in prov})) or '?'} at "
             f"{', '.join(sorted({str(s.get('cores', '?')) for s in prov}))} core(s), "
             f"{config.get('eval_episodes', '?')} greedy evaluation episodes every "
             f"{config.get('eval_every', 0):,} env steps.", "",
             "| env step | planning return |", "| --- | --- |"]
    lines += [f"| {s:,} | {curve[s]:.1f} |" for s in sorted(curve)]
    lines += [""] + seeds_section(name, e, pareto)
    lines += ["## The model: open-loop prediction over the plan horizon", ""]
    openloop = results / "openloop.csv"
    if openloop.exists():
        meta = _load_json(results / "openloop.json")
        lines += [f"From a start every {meta.get('stride')} agent steps of "
                  f"{meta.get('episodes')} fresh episodes per policy, the latent rolled through "
                  "the dynamics on the actions taken, against the momentum encoder's latent of "
                  "what was seen (cosine, 1 is perfect) and the reward received (absolute "
                  f"error): `{meta.get('command')}` at {meta.get('git_revision')} on "
                  f"{meta.get('machine')}.", "",
                  "| horizon (agent steps) | cosine, `realtime` plans | reward error, `realtime` "
                  "plans | cosine, random actions | reward error, random actions |",
                  "| --- | --- | --- | --- | --- |"]
        lines += openloop_rows(_read_csv(openloop), ("planner", "random"), HORIZONS)
    else:
        lines.append(f"Not measured yet: `python benchmarks/zoo_measure.py {name} --what "
                     "openloop --horizon 20`.")
    rows = controllers(task, pareto)
    lines += ["", "## Planning on the same starts", ""]
    if rows:
        episodes = sorted({r["episodes"] for r in rows})
        lines += [f"Each row: {', '.join(map(str, episodes))} greedy episodes, episode `i` from "
                  "`env.reset(seed=i)`, at one thread and batch 1, every action timed "
                  f"(`benchmarks/mppi_pareto.py`, revisions "
                  f"{', '.join(sorted({r['revision'] for r in rows}))}); `{task}` is the "
                  "task's DDPG latent. Its rows and more are in "
                  "[docs/planning.md](../planning.md).", "",
                  same_starts_table([task], pareto)]
    else:
        lines.append(f"Not measured yet: `python benchmarks/mppi_pareto.py {name} --episodes 10 "
                     f"--out results/mppi_pareto/{name}`.")
    lines += ["", "Written by `python benchmarks/zoo_cards.py cards` from the files named above."]
    cards_dir.mkdir(parents=True, exist_ok=True)
    (cards_dir / f"{name}.md").write_text("\n".join(lines) + "\n")
    others = {s: eval_curve(r) for s, r in seed_runs(e).items() if s != e.get("seed")}
    plot(cards_dir / f"{name}.png", curve, openloop, e["env_steps"],
         shipped_seed=e.get("seed"), others={s: c for s, c in others.items() if c})
    ours = [r for r in rows if r["latent"] == "dynamics"]
    realtime = next((r for r in ours if r["config"] == "realtime"), None)
    return {"eval_return": None if at is None else round(curve[at], 1),
            "authors_mean": None, "authors_step": None, "sac_raw": None, "sac_latent": None,
            "sac_verdict": None,
            "realtime_return": None if realtime is None else round(realtime["return"], 1),
            "realtime_ms": None if realtime is None else round(realtime["ms"], 1)}


def plot(out: Path, curve: dict[int, float], openloop: Path, shipped: int,
         shipped_seed: int | None = None, others: dict[int, dict[int, float]] | None = None
         ) -> None:
    """The card's figure: the planning return against env steps (the shipped seed's, and each
    of ``others``, the seeds not shipped), the open-loop cosine."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    xs = sorted(curve)
    seed = "" if not others else f", seed {shipped_seed} (shipped)"
    axes[0].plot(xs, [curve[s] for s in xs], marker="o", label=f"greedy plan{seed}")
    for other, points in sorted((others or {}).items()):
        steps = sorted(points)
        axes[0].plot(steps, [points[s] for s in steps], marker=".", ls="--",
                     label=f"seed {other} (not shipped)")
    axes[0].axvline(shipped, color="k", ls=":", lw=1, label="shipped checkpoint")
    axes[0].set(title="training (TCRL-dynamics)", xlabel="env steps", ylabel="eval return")
    axes[0].legend(fontsize=7)
    if openloop.exists():
        rows = _read_csv(openloop)
        for policy, name in (("planner", "realtime plans"), ("random", "random actions")):
            pts = [(int(r["horizon"]), float(r["cosine_mean"])) for r in rows
                   if r["policy"] == policy]
            if pts:
                axes[1].plot(*zip(*pts, strict=True), label=name)
        axes[1].axvline(12, color="gray", ls="--", lw=1, label="plan horizon")
        axes[1].legend(fontsize=7)
    else:
        axes[1].text(0.5, 0.5, "not measured yet", ha="center", transform=axes[1].transAxes)
    axes[1].set(title="open-loop latent cosine", xlabel="horizon (agent steps)", ylabel="cosine")
    fig.suptitle(out.stem)
    fig.tight_layout()
    fig.savefig(out, dpi=80)
    plt.close(fig)


def ddpg_measured(pareto: Path = PARETO) -> list[str]:
    """The DDPG latents (folders of ``pareto`` without :data:`SUFFIX`) whose CSV has a
    paper-setting row, which every fraction of :func:`ddpg_plans_table` needs."""
    return sorted(p.parent.name for p in pareto.glob("*/mppi_pareto.csv")
                  if not p.parent.name.endswith(SUFFIX)
                  and any(r["config"] == "paper" for r in _read_csv(p)))


def _span(values: set[str]) -> str:
    """``{"5000"}`` -> ``"5000"``; several values -> ``"1250-5000"``."""
    numbers = sorted(int(v) for v in values)
    return str(numbers[0]) if len(numbers) == 1 else f"{numbers[0]}-{numbers[-1]}"


def ddpg_plans_table(names: list[str], pareto: Path = PARETO) -> str:
    """``docs/planning.md``'s table of the DDPG latents' plans, and its caption: one row per
    configuration, one column per latent of ``names`` (their ``pareto/NAME/mppi_pareto.csv``),
    each cell ``ms per action, mean return (fraction of that latent's paper-setting return)``,
    bold at most :data:`BUDGET_MS` and at least :data:`KEEP`, empty where not measured
    (:func:`mppi_pareto_table.markdown`). Rows: the actor alone first, then slowest first by
    the mean ms per action over the latents, ties by name. The fractions are recomputed from
    the returns (:func:`mppi_pareto.with_fractions`), not read from the CSV."""
    table = {name: {r["config"]: r for r in mppi_pareto.with_fractions(
        mppi_pareto.read_rows(pareto / name / "mppi_pareto.csv"))} for name in names}
    if not table:
        return ("Not measured yet: `python benchmarks/mppi_pareto.py NAME --episodes 10 --out "
                "results/mppi_pareto/NAME`, `NAME` a DDPG latent, `paper` among its "
                "configurations.")
    rows = [r for by_config in table.values() for r in by_config.values()]
    caption = (
        "Rows: the checkpoint's own DDPG actor alone first (`actor`: it plans nothing, so it has "
        "no sizes), then every configuration slowest first, by its mean ms per action over the "
        "checkpoints that ran it (ties by name). Each cell: ms per action (mean over the "
        f"{_span({r['actions_timed'] for r in rows})} actions), mean return over the "
        f"{_span({r['episodes'] for r in rows})} episodes, and in brackets its fraction of the "
        "same checkpoint's paper-setting return; in bold, the cells at most "
        f"{BUDGET_MS:g} ms ({1000 / BUDGET_MS:g} Hz) with at least {KEEP:.2f} of the paper "
        "setting's return, the aim of a real-time planner; empty, a configuration not measured "
        "on that checkpoint. Written by `python benchmarks/zoo_cards.py cards` from "
        "`results/mppi_pareto/NAME/mppi_pareto.csv`, `NAME` each column.")
    return mppi_pareto_table.markdown(table, BUDGET_MS, KEEP) + "\n\n" + wrap(caption)


def tasks_measured(pareto: Path = PARETO) -> list[str]:
    """The tasks with a planning latent's rows in ``pareto``."""
    return sorted(task_of(p.parent.name) for p in pareto.glob(f"*{SUFFIX}/mppi_pareto.csv"))


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if args not in (["table"], ["plans"]):
        print(__doc__.split("\n\n")[1], file=sys.stderr)
        return 2
    if args == ["plans"]:
        print(ddpg_plans_table(ddpg_measured()))
    else:
        print(same_starts_table(tasks_measured(), condensed=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
