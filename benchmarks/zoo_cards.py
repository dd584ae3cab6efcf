"""The zoo's files and cards: add a latent to the package, and write every card from results.

    python benchmarks/zoo_cards.py add cheetah-run results/zoo/cheetah-run/ddpg-seed1
    python benchmarks/zoo_cards.py cards

``add NAME RUN_DIR`` stores the run's checkpoint (``RUN_DIR/latentwrap.safetensors``, or
``--ckpt``) in bf16 as ``latentwrap/checkpoint/latents/NAME.safetensors`` and records it in
``latentwrap/checkpoint/latents/index.json`` (file, SHA-256, env, env steps, the run it came
from, the seeds run for it).

``cards`` reads only committed files and rewrites, for every zoo entry, ``docs/zoo/NAME.md`` and
``docs/zoo/NAME.png``, the figures in ``index.json`` (what ``python -m latentwrap zoo`` prints),
``docs/zoo.md``, the README's zoo table and SAC paragraph, the SAC block of ``docs/results.md``
and the performance profile ``docs/zoo/sac-profile.png``, so running it again reproduces them;
and, from ``results/mppi_pareto/NAME/mppi_pareto.csv`` (``benchmarks/planning_cards.py``), the
planning latents' cards, the same-starts table and the DDPG latents' plans of
``docs/planning.md``, the README's planning paragraph and every ``mppi_pareto_NAME.png`` there.
The SAC verdicts, aggregates and intervals come from ``benchmarks/zoo_stats.py`` (seeded
bootstraps). It reads:

- pretraining: ``<run>/eval.csv`` and ``<run>/provenance.json`` (``benchmarks/learning.py``),
  beside the authors' per-seed evaluations in ``results/authors/tcrl.csv``;
- the model: ``results/zoo/NAME/openloop.csv`` (``benchmarks/zoo_measure.py --what openloop``);
- for agents: ``results/zoo/NAME/sac/<variant>-seed<S>.csv`` / ``.json`` (``--what sac``: one
  pair per SAC run), or one ``sac.csv`` / ``sac.json`` pair (the entry's ``sac`` path), and
  ``results/random/<task>-repeat<R>.json`` (``--what random``);
- the cost: ``results/zoo/NAME/cost.json`` (``--what cost``).

A section whose file is missing says so and names the command that makes it.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import re
import sys
import textwrap
from pathlib import Path
from typing import Any

import numpy as np
import zoo_stats

ROOT = Path(__file__).resolve().parents[1]
LATENTS = ROOT / "latentwrap" / "checkpoint" / "latents"
INDEX = LATENTS / "index.json"
CARDS = ROOT / "docs" / "zoo"
PARETO = ROOT / "results" / "mppi_pareto"
"""The CSVs and plots of ``benchmarks/mppi_pareto.py``, one folder per latent."""
AUTHORS = ROOT / "results" / "authors" / "tcrl.csv"
STORAGE = """## Storage

Each latent is one model-only checkpoint (`latentwrap/checkpoint/latents/<name>.safetensors`): the
world model (encoder, momentum encoder, dynamics, reward) and, in a DDPG latent, the actor and
critic that policy guidance uses; no optimiser state and no replay buffer. Tensors are stored in
bf16, about 4 MB a DDPG latent instead of 8 MB, 2.4 MB a planning one; `load_checkpoint` gives them
back as float32 with exactly the stored values. `latentwrap/checkpoint/latents/index.json` records
each file's SHA-256: a missing or damaged file raises `CheckpointError` naming the file and how to
reinstall. The actors act the same from either storage: on the same 5 seeded starts, `python
experiments/checkpoint_precision.py FP32_DIR BF16_DIR --episodes 5 --threads 1` gave mean returns
767.1 (float32) and 767.0 (bf16) on a cartpole-swingup checkpoint at 65k env steps, and 800.2 and
798.0 on a reacher-easy one at 38k (`results/precision/checkpoint-bf16-*.txt`, with machine and
revision).

A run becomes a zoo latent with
`python benchmarks/zoo_cards.py add NAME results/zoo/NAME/ddpg-seed1`, its measurements with
`python benchmarks/zoo_measure.py NAME --what openloop cost sac random` (a planning latent:
`--what openloop`, and `python benchmarks/mppi_pareto.py NAME --out results/mppi_pareto/NAME`),
and every card with `python benchmarks/zoo_cards.py cards`.
"""
NEITHER = "neither learned in every seed"
"""The verdict's flag where neither input learned the task in every seed (:class:`TaskVerdict`)."""
SENTENCES = {"better": "does better than", "worse": "does worse than",
             "not separable": "cannot be told apart from"}
"""How a card's sentence says each verdict of :data:`zoo_stats.VERDICTS`."""
PROFILE = "sac-profile.png"
"""The performance-profile plot, in ``docs/zoo/``."""


def read_index() -> dict[str, Any]:
    return json.loads(INDEX.read_text()) if INDEX.exists() else {"format": 1, "latents": {}}


def write_index(index: dict[str, Any]) -> None:
    index["latents"] = dict(sorted(index["latents"].items()))
    INDEX.write_text(json.dumps(index, indent=2) + "\n")


def task_of(env_id: str) -> str:
    """``"dm_control/cheetah-run-v0"`` -> ``"cheetah-run"``."""
    return env_id.split("/")[-1].rsplit("-v", 1)[0]


def add(name: str, run: Path, ckpt: Path | None, seeds_run: list[int] | None) -> None:
    """Stores the checkpoint in the package (bf16) and records it in the index."""
    from latentwrap import load_checkpoint

    checkpoint = load_checkpoint(ckpt or run)
    file = checkpoint.save(LATENTS / f"{name}.safetensors", storage_dtype="bfloat16")
    training = checkpoint.config["training"]
    index = read_index()
    record = index["latents"].get(name, {})
    if record.get("run") != run.resolve().relative_to(ROOT).as_posix():
        record.pop("sac", None)  # an older checkpoint's SAC comparison is not this one's
    record.update({
        "file": file.name, "sha256": hashlib.sha256(file.read_bytes()).hexdigest(),
        "bytes": file.stat().st_size, "env_id": checkpoint.config["env"]["id"],
        "action_repeat": checkpoint.action_repeat, "env_steps": int(training["env_steps"]),
        "eval_return": training.get("eval_return"), "seed": training.get("seed"),
        "mode": training.get("mode"), "run": run.resolve().relative_to(ROOT).as_posix(),
        "seeds_run": seeds_run or [training.get("seed")],
    })
    index["latents"][name] = record
    write_index(index)
    print(f"{file.relative_to(ROOT)}: {record['bytes'] / 1e6:.1f} MB, {record['env_steps']} env "
          f"steps, eval return {record['eval_return']}")


# ------------------------------------------------------------------------------------ reading


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def eval_curve(run: Path) -> dict[int, float]:
    return {int(r["env_step"]): float(r["eval_return"]) for r in read_csv(run / "eval.csv")}


def authors_curve(task: str) -> dict[int, list[float]]:
    """``{env_step: [return of each seed]}`` from the authors' results."""
    curve: dict[int, list[float]] = {}
    for r in read_csv(AUTHORS):
        if r["task"] == task:
            curve.setdefault(int(r["env_step"]), []).append(float(r["eval_return"]))
    return curve


def nearest(curve: dict[int, Any], step: int) -> int | None:
    return min(curve, key=lambda s: abs(s - step)) if curve else None


def load_json(path: Path) -> dict[str, Any] | None:
    return json.loads(path.read_text()) if path.exists() else None


def sac_curves(path: Path) -> dict[str, dict[int, list[float]]]:
    curves: dict[str, dict[int, list[float]]] = {}
    for r in read_csv(path):
        curves.setdefault(r["variant"], {}).setdefault(int(r["env_step"]), []).append(
            float(r["eval_return"]))
    return curves


def sac_results(name: str, e: dict[str, Any], zoo_results: Path = ROOT / "results" / "zoo",
                *, paired: bool = False
                ) -> tuple[dict[str, Any] | None, dict[str, dict[int, list[float]]]]:
    """The SAC comparison behind a card, as ``(facts, curves)``: one file pair (the entry's
    ``sac`` path, or ``results/zoo/NAME/sac.csv``), or one pair per variant and seed in
    ``results/zoo/NAME/sac/`` as ``zoo_measure.py --what sac`` writes them. A run without
    ``finished`` in its JSON (in flight, or stopped) is left out, and so is a latent run whose
    checkpoint (env steps, eval return) is not the entry's: rerun it after replacing a latent.
    ``facts["copied"]`` names the earlier results that raw-state runs were copied from.
    ``paired``: only the seeds finished on both inputs, so that each side has as many runs and
    the same seeds; ``facts["waiting"]`` lists the runs left out until their twin finishes."""
    results = zoo_results / name
    single = ROOT / e["sac"] if e.get("sac") else results / "sac.csv"
    if single.exists():
        return load_json(single.with_suffix(".json")), sac_curves(single)

    def current(m: dict[str, Any]) -> bool:  # a latent run on an earlier checkpoint is stale
        c = m.get("checkpoint") or {}
        return m["runs"][0]["variant"] != "latent" or "eval_return" not in e or (
            c.get("env_steps") == e["env_steps"]
            and round(c.get("eval_return") or 0.0, 1) == round(e["eval_return"], 1))

    metas = [m for path in sorted((results / "sac").glob("*.json"))
             if (m := load_json(path) or {}).get("finished") and current(m)]
    waiting = []
    if paired:
        done = {v: {r["seed"] for m in metas for r in m["runs"] if r["variant"] == v}
                for v in ("raw", "latent")}
        both = done["raw"] & done["latent"]
        waiting = sorted(((r["variant"], r["seed"]) for m in metas for r in m["runs"]
                          if r["seed"] not in both), key=lambda vs: (vs[1], vs[0]))
        metas = [m for m in metas if all(r["seed"] in both for r in m["runs"])]
    if not metas:
        return None, {}
    curves: dict[str, dict[int, list[float]]] = {}
    for m in metas:
        stem = f"{m['runs'][0]['variant']}-seed{m['runs'][0]['seed']}"
        for variant, curve in sac_curves(results / "sac" / f"{stem}.csv").items():
            for step, returns in curve.items():
                curves.setdefault(variant, {}).setdefault(step, []).extend(returns)
    runs = [r for m in metas for r in m["runs"]]
    summary = {}
    for variant in ("raw", "latent"):
        final = [r["final_eval_return"] for r in runs if r["variant"] == variant]
        auc = [r["mean_eval_return"] for r in runs if r["variant"] == variant]
        if final:
            summary[variant] = {"seeds": len(final), "final_mean": float(np.mean(final)),
                                "final_std": float(np.std(final)),
                                "curve_mean": float(np.mean(auc))}
    facts = {k: metas[0][k] for k in ("env_steps", "eval_every", "eval_episodes")}
    facts.update({
        "seeds": sorted({r["seed"] for r in runs}), "runs": runs, "summary": summary,
        "command": f"python benchmarks/zoo_measure.py {name} --what sac",
        "git_revision": ", ".join(dict.fromkeys(m["git_revision"] for m in metas)),
        "machine": ", ".join(dict.fromkeys(m["machine"] for m in metas)), "copied": {},
        "waiting": waiting})
    for m in metas:  # runs copied from an earlier result (zoo_measure.py --sac-from)
        if m.get("copied_from"):
            source = facts["copied"].setdefault(m["copied_from"], {
                "seeds": [], **{k: m[k] for k in ("command", "git_revision", "machine")}})
            source["seeds"] += [r["seed"] for r in m["runs"]]
    return facts, curves


def finals(sac: dict[str, Any], variant: str) -> list[float]:
    """The final evaluation return of each of ``sac``'s runs on ``variant``, in seed order."""
    return [r["final_eval_return"] for r in sorted(sac["runs"], key=lambda r: r["seed"])
            if r["variant"] == variant]


def verdict(sac: dict[str, Any], random: dict[str, Any] | None) -> zoo_stats.TaskVerdict:
    """The task's verdict (:func:`zoo_stats.task_verdict`) from the final returns of every run in
    ``sac`` (:func:`sac_results`'s facts) and the random-action baseline (``None``: not
    measured)."""
    return zoo_stats.task_verdict(finals(sac, "raw"), finals(sac, "latent"),
                                  None if random is None else random["mean"])


def verdict_label(v: zoo_stats.TaskVerdict) -> str:
    """The index's ``sac_verdict``: the word, and :data:`NEITHER` where it applies."""
    return v.word + (f"; {NEITHER}" if v.neither_learned else "")


def meaning(v: zoo_stats.TaskVerdict, env_steps: int, random: dict[str, Any] | None) -> str:
    """The card's sentence on what the SAC comparison says."""
    d, (n_raw, n_latent) = v.difference, v.runs
    text = (f"At {env_steps // 1000}k env steps, SAC on this latent {SENTENCES[v.word]} SAC on "
            f"raw states: the mean final return on the latent minus on raw states is "
            f"{d.text('+.1f')} ({zoo_stats.CONFIDENCE:.0%} bootstrap interval over {n_raw} raw "
            f"and {n_latent} latent runs).")
    if not v.separable:
        text += (f" {n_raw} and {n_latent} runs cannot separate the two at this level whatever "
                 "they score (the smallest p-value an exact permutation test of them can reach "
                 f"is {zoo_stats.smallest_p(n_raw, n_latent):.2f}); that takes "
                 f"{zoo_stats.runs_needed()} runs a side.")
    elif v.word == "not separable" and v.difference.low <= 0 <= v.difference.high:
        text += (" The interval holds 0 (exact permutation test of the difference of means: p = "
                 f"{p_text(v)}).")
    elif v.word == "not separable":
        text += (" The interval excludes 0, but the runs overlap too much to separate them: an "
                 f"exact permutation test of the difference of means gives p = {p_text(v)}, "
                 f"above {1 - zoo_stats.CONFIDENCE:.2f}.")
    else:
        text += f" An exact permutation test of the difference of means gives p = {p_text(v)}."
    if v.neither_learned and random is not None:
        text += (f" Neither input ended more than {zoo_stats.MARGIN:.0f} above random actions "
                 f"({random['mean']:.1f}) in every seed: at this budget SAC has not reliably "
                 "learned the task on either input, so the comparison says little.")
    return text


# ------------------------------------------------------------------------------------ writing


def card(name: str, e: dict[str, Any], cards_dir: Path = CARDS) -> dict[str, Any]:
    """Writes ``NAME.md`` and ``NAME.png`` into ``cards_dir``; returns the figures for the
    index."""
    task, figures = task_of(e["env_id"]), {}
    results = ROOT / "results" / "zoo" / name
    run = ROOT / e["run"]
    ours, authors = eval_curve(run), authors_curve(task)
    steps = e["env_steps"]
    at = max((s for s in ours if s <= steps + steps // 100), default=None)
    lines = [f"# {name}", "",
             f"A TCRL latent for `{e['env_id']}` (action repeat {e['action_repeat']}), "
             f"{e['env_steps']:,} env steps of pretraining. Load it by name:", "",
             "```python", "from latentwrap import LatentObservationWrapper, "
             "make_env_from_checkpoint", "",
             f'env = LatentObservationWrapper(make_env_from_checkpoint("{name}"), "{name}")',
             "```", "", f"![{name}]({name}.png)", "", "## Pretraining", ""]
    others: dict[int, dict[int, float]] = {}
    prov = (load_json(run / "provenance.json") or {}).get("segments", [])
    wall = sum(s.get("wall_time_s", 0.0) for s in prov)
    machines = sorted({s["machine"] for s in prov})
    revisions = ", ".join(s["git_revision"] for s in prov)
    lines += [f"TCRL with its own DDPG agent (`--mode {e.get('mode') or 'ddpg'}`), seed "
              f"{e.get('seed')}: `{prov[0]['command'] if prov else '?'}` at git revision "
              f"{revisions}, {wall / 3600:.1f} h of wall time on {', '.join(machines)} "
              f"({len(prov)} segment{'s' * (len(prov) != 1)}). Evaluation: the greedy actor, 10 "
              "episodes. The authors' code: the per-seed evaluations in `results/authors/tcrl.csv` "
              "(5 seeds).", ""]
    if steps < max(ours):
        lines += [f"The shipped checkpoint was taken at {steps:,} env steps; its last evaluation "
                  f"before that was {e.get('eval_return'):.1f}.", ""]
    if len(e.get("seeds_run", [])) > 1:
        scored = []
        for seed in e["seeds_run"]:
            other = run.parent / f"{run.name.rsplit('-seed', 1)[0]}-seed{seed}"
            curve = eval_curve(other) if (other / "eval.csv").exists() else {}
            if curve and seed != e.get("seed"):
                others[seed] = curve
            scored.append(f"seed {seed} ended at {curve[max(curve)]:.1f} "
                          f"(`{other.relative_to(ROOT).as_posix()}`)" if curve else
                          f"seed {seed} (no results found)")
        lines += [f"Seed 1 ended below the authors' worst seed, so {len(scored)} seeds were run: "
                  f"{'; '.join(scored)}. The better one, seed {e.get('seed')}, ships.", ""]
    elif (steps >= 100_000 and at is not None and (a := nearest(authors, at)) is not None
          and ours[at] < min(authors[a])):  # the rule is for the zoo's 100k runs
        lines += [f"Seed {e.get('seed')} ended at {ours[at]:.1f}, below the authors' worst seed "
                  f"({min(authors[a]):.1f} at {a // 1000}k). The zoo's rule is then to run seed 2 "
                  "as well and ship the better of the two; seed 2 has not run yet.", ""]
    lines += ["| env step | this run | authors' mean (min-max) at env step |",
              "| --- | --- | --- |"]
    for s in sorted(ours):
        a = nearest(authors, s)
        ref = "" if a is None or abs(a - s) > 5000 else (
            f"{sum(authors[a]) / len(authors[a]):.1f} ({min(authors[a]):.0f}-"
            f"{max(authors[a]):.0f}) at {a // 1000}k")
        lines.append(f"| {s:,} | {ours[s]:.1f} | {ref} |")
    figures["eval_return"] = None if at is None else round(ours[at], 1)
    a = nearest(authors, at or steps)
    figures["authors_mean"] = None if a is None else round(sum(authors[a]) / len(authors[a]), 1)
    figures["authors_step"] = a
    lines += [""]

    lines += ["## The model: open-loop prediction", ""]
    openloop = results / "openloop.csv"
    if openloop.exists():
        rows, meta = read_csv(openloop), load_json(results / "openloop.json") or {}
        lines += [f"From a start every {meta.get('stride')} agent steps of {meta.get('episodes')} "
                  "fresh episodes per policy, the latent rolled through the dynamics on the "
                  "actions taken, against the momentum encoder's latent of what was seen (cosine, "
                  "1 is perfect) and the reward received (absolute error). "
                  f"`{meta.get('command')}` at {meta.get('git_revision')} on "
                  f"{meta.get('machine')}.", "",
                  "| horizon | cosine, own actor | reward error, own actor | cosine, random "
                  "actions | reward error, random actions |", "| --- | --- | --- | --- | --- |"]
        lines += openloop_rows(rows, ("actor", "random"), (1, 2, 5, 10, 20, 30, 50))
    else:
        lines.append(f"Not measured yet: `python benchmarks/zoo_measure.py {name} --what "
                     "openloop`.")
    lines += [""]

    lines += ["## For agents: SB3 SAC on raw states and on this latent", ""]
    sac, curves = sac_results(name, e, paired=True)
    random = load_json(ROOT / "results" / "random" / f"{task}-repeat{e['action_repeat']}.json")
    random_text = "not measured yet" if random is None else f"{random['mean']:.1f}"
    complete = sac is not None and all(
        sac["summary"].get(v, {}).get("seeds") == len(sac["seeds"]) for v in ("raw", "latent"))
    if complete:
        raw, lat = sac["summary"]["raw"], sac["summary"]["latent"]
        figures["sac_raw"], figures["sac_latent"] = round(raw["final_mean"], 1), round(
            lat["final_mean"], 1)
        lines += [f"SB3 `SAC(\"MlpPolicy\", env)` with its defaults, {sac['env_steps']:,} env "
                  f"steps, seeds {sac['seeds']}, evaluated every {sac['eval_every']:,} on the same "
                  f"{sac['eval_episodes']} seeded starts: `{sac['command']}` at "
                  f"{sac['git_revision']} on {sac['machine']}." + "".join(
                      f" The raw-state runs of seeds {c['seeds']} are copied from `{source}` "
                      f"(`{c['command']}` at {c['git_revision']} on {c['machine']}): runs on raw "
                      "states do not depend on the latent."
                      for source, c in sac.get("copied", {}).items())
                  + ("" if not sac["waiting"] else " Left out until the run of the same seed "
                     "on the other input finishes: " + ", ".join(
                         f"{v} seed {seed}" for v, seed in sac["waiting"]) + "."),
                  "",
                  "| observations | final return (mean +/- std over seeds) | mean over "
                  "evaluations | each seed's final return |", "| --- | --- | --- | --- |",
                  f"| raw states | {raw['final_mean']:.1f} +/- {raw['final_std']:.1f} | "
                  f"{raw['curve_mean']:.1f} | {each(finals(sac, 'raw'))} |",
                  f"| this latent | {lat['final_mean']:.1f} +/- {lat['final_std']:.1f} | "
                  f"{lat['curve_mean']:.1f} | {each(finals(sac, 'latent'))} |",
                  f"| random actions | {random_text} | | |", ""]
        v = verdict(sac, random)
        figures["sac_verdict"] = verdict_label(v)
        figures["sac_difference"] = v.difference.rounded(1)
        figures["sac_p"] = None if v.p_value != v.p_value else round(v.p_value, 4)
        figures["sac_runs"] = list(v.runs)
        lines += ["## What it means", "", meaning(v, sac["env_steps"], random), "",
                  "How the verdict is reached, and the zoo's figures over every task: "
                  "[the SAC comparison, judged](../zoo.md#the-sac-comparison-judged).", ""]
    else:
        figures["sac_raw"] = figures["sac_latent"] = figures["sac_verdict"] = None
        figures["sac_difference"] = figures["sac_runs"] = figures["sac_p"] = None
        done = "" if sac is None else " Runs done so far: " + ", ".join(
            f"{r['variant']} seed {r['seed']} (final {r['final_eval_return']:.1f})"
            for r in sac["runs"]) + "."
        lines += [f"Not measured yet: `python benchmarks/zoo_measure.py {name} --what sac "
                  f"random`.{done} Random actions: {random_text}.", "", "## What it means", "",
                  "Not known yet: the SAC comparison above has not finished.", ""]

    lines += ["## The cost", ""]
    cost = load_json(results / "cost.json")
    if cost:
        lines += [f"The wrapper adds {cost['added_ms_per_step']:.3f} ms to each env step "
                  f"({cost['raw_ms_per_step']:.3f} ms raw, {cost['wrapped_ms_per_step']:.3f} ms "
                  f"wrapped; best of 3 runs of {cost['steps']} random steps, {cost['threads']} "
                  f"thread, load average {cost.get('load_average_at_start', '?')} at the start): "
                  f"`{cost['command']}` at {cost['git_revision']} on {cost['machine']}.", ""]
    else:
        lines += [f"Not measured yet: `python benchmarks/zoo_measure.py {name} --what cost`.", ""]
    lines += ["Written by `python benchmarks/zoo_cards.py cards` from the files named above."]
    cards_dir.mkdir(parents=True, exist_ok=True)
    (cards_dir / f"{name}.md").write_text("\n".join(lines) + "\n")
    plot(cards_dir / f"{name}.png", ours, authors, curves, random, openloop, steps, others)
    return figures


def each(returns: list[float]) -> str:
    """``"100.0, 886.0"``: each run's return, in seed order."""
    return ", ".join(f"{r:.1f}" for r in returns)


def openloop_rows(rows: list[dict[str, str]], policies: tuple[str, ...],
                  horizons: tuple[int, ...]) -> list[str]:
    """Table rows of ``openloop.csv``: per horizon, the cosine and reward error under each of
    ``policies``; a horizon measured under none of them is left out."""
    by = {(r["policy"], int(r["horizon"])): r for r in rows}
    lines = []
    for h in horizons:
        cells = []
        for policy in policies:
            r = by.get((policy, h))
            cells += ["-", "-"] if r is None else [
                f"{float(r['cosine_mean']):.3f}", f"{float(r['reward_error_mean']):.3f}"]
        if any(c != "-" for c in cells):
            lines.append(f"| {h} | " + " | ".join(cells) + " |")
    return lines


def plot(out: Path, ours: dict[int, float], authors: dict[int, list[float]],
         sac: dict[str, dict[int, list[float]]], random: dict[str, Any] | None, openloop: Path,
         shipped: int, others: dict[int, dict[int, float]] | None = None) -> None:
    """The card's figure: pretraining beside the authors, SAC raw and latent, open-loop cosine."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    ax = axes[0]
    if authors:
        xs = sorted(authors)
        ax.fill_between(xs, [min(authors[s]) for s in xs], [max(authors[s]) for s in xs],
                        alpha=0.2, color="gray", label="authors' min-max")
        ax.plot(xs, [sum(authors[s]) / len(authors[s]) for s in xs], color="gray",
                label="authors' mean")
    ax.plot(sorted(ours), [ours[s] for s in sorted(ours)], marker="o", label="this latent's run")
    for seed, curve in sorted((others or {}).items()):  # seeds run but not shipped
        ax.plot(sorted(curve), [curve[s] for s in sorted(curve)], marker=".", alpha=0.6,
                label=f"seed {seed} (not shipped)")
    ax.axvline(shipped, color="k", ls=":", lw=1, label="shipped checkpoint")
    ax.set(title="pretraining (TCRL, DDPG)", xlabel="env steps", ylabel="eval return")
    ax.legend(fontsize=7)
    ax = axes[1]
    if sac:
        for variant, curve in sorted(sac.items(), reverse=True):  # raw first, in every card
            xs = sorted(curve)
            ax.plot(xs, [sum(curve[s]) / len(curve[s]) for s in xs], marker=".",
                    label=f"SAC on {'raw states' if variant == 'raw' else 'the latent'}")
        if random:
            ax.axhline(random["mean"], color="gray", ls="--", label="random actions")
        ax.legend(fontsize=7)
    else:
        ax.text(0.5, 0.5, "not measured yet", ha="center", transform=ax.transAxes)
    ax.set(title="SB3 SAC, mean of seeds", xlabel="env steps", ylabel="eval return")
    ax = axes[2]
    if openloop.exists():
        rows = read_csv(openloop)
        for policy in ("actor", "random"):
            pts = [(int(r["horizon"]), float(r["cosine_mean"])) for r in rows
                   if r["policy"] == policy]
            if pts:
                label = "own actor" if policy == "actor" else "random"
                ax.plot(*zip(*pts, strict=True), label=label)
        ax.legend(fontsize=7)
    else:
        ax.text(0.5, 0.5, "not measured yet", ha="center", transform=ax.transAxes)
    ax.set(title="open-loop latent cosine", xlabel="horizon (agent steps)", ylabel="cosine")
    fig.suptitle(out.stem)
    fig.tight_layout()
    fig.savefig(out, dpi=80)
    plt.close(fig)


def cards(docs: Path = ROOT / "docs", readme: Path | None = ROOT / "README.md",
          plots: Path | None = PARETO) -> dict[str, Any]:
    """Writes every card and the performance profile into ``docs/zoo/``, redraws the plot of
    every ``results/mppi_pareto/NAME/mppi_pareto.csv`` as ``plots/NAME/mppi_pareto_NAME.png``
    (``plots`` ``None``: none), and writes ``docs/zoo.md``, the SAC block of
    ``docs/results.md``, the two tables of ``docs/planning.md`` and the README's table, SAC and
    planning paragraphs (``readme`` ``None``: only the cards, the profile and the plots, and not
    ``index.json`` either); returns the updated index."""
    import mppi_pareto
    import planning_cards

    if plots is not None:
        for csv_path in sorted(PARETO.glob("*/mppi_pareto.csv")):
            name = csv_path.parent.name
            mppi_pareto.replot(csv_path, plots / name)
            print(f"{plots.name}/{name}/mppi_pareto_{name}.png")
    index = read_index()
    for name, e in index["latents"].items():
        write = planning_cards.card if e.get("mode") == "dynamics" else card
        e.update(write(name, e, docs / "zoo"))
        print(f"{docs.name}/zoo/{name}.md")
    j = judged(index)
    if j["tasks"]:
        zoo_stats.plot_profiles(docs / "zoo" / PROFILE, {
            "SAC on raw states": j["scores"]["raw"], "SAC on the latent": j["scores"]["latent"]},
            f"SB3 SAC at {j['env_steps'] // 1000}k env steps, {len(j['tasks'])} DMC tasks")
    if readme is None:
        return index
    write_index(index)
    table = zoo_table() + "\n\n" + wrap(aggregate_line(j))
    (docs / "zoo.md").write_text(
        "# The latent zoo\n\nPretrained TCRL latents shipped inside the package: pass the name "
        "wherever a checkpoint path is accepted, e.g. `LatentObservationWrapper(env, "
        "\"cheetah-run\")`. `python -m latentwrap zoo` prints this table. TCRL return: the "
        "pretraining run's evaluation at the shipped checkpoint (the seeds column counts the "
        "pretraining seeds run: a DDPG latent ships the best of them, a planning latent its "
        "first, and each card shows the others); the authors' mean: their 5 seeds at the "
        "nearest evaluation step; SAC: SB3 SAC defaults at 50k env steps, mean final return on "
        "raw states / on the latent; latent vs raw: the verdict, and the mean final return on the "
        "latent minus on raw states with its 95% bootstrap interval, and the p-value of an exact "
        "permutation test of that difference "
        "([the SAC comparison, judged](#the-sac-comparison-judged)). Each name links its card."
        "\n\nThe kind column says what a latent is "
        "for. A `features + actor (DDPG)` latent was trained with its own DDPG agent: wrap an "
        "env with it for any agent, or plan guided by its stored actor and critic. A `planning "
        "only (MPPI)` latent (a name ending in `-dynamics`) was trained by TCRL-dynamics on data "
        "its own MPPI plans collected, at the paper's per-task action repeat, and holds no actor: "
        "its TCRL return is the greedy plan's, and its card compares every controller of the task "
        "on the same seeded starts ([docs/planning.md](planning.md)).\n\n"
        + table + "\n\nWritten by `python benchmarks/zoo_cards.py cards`.\n\n"
        + judged_section(j, index) + "\n" + STORAGE)
    replace_block(docs / "results.md", "zoo-sac", judged_results(j))  # wrapped there
    text = readme.read_text()
    block = f"<!-- zoo-table -->\n{table}\n<!-- /zoo-table -->"
    new = re.sub(r"<!-- zoo-table -->.*?<!-- /zoo-table -->", lambda _: block, text, flags=re.S)
    readme.write_text(new.replace("](zoo/", "](docs/zoo/"))
    replace_block(readme, "zoo-sac", wrap(judged_readme(j)))
    measured = planning_cards.tasks_measured()
    replace_block(docs / "planning.md", "same-starts",
                  planning_cards.same_starts_table(measured, condensed=True))
    replace_block(docs / "planning.md", "ddpg-plans",
                  planning_cards.ddpg_plans_table(planning_cards.ddpg_measured()))
    replace_block(docs / "planning.md", "planning-seeds", planning_cards.seeds_table(
        [n for n, e in index["latents"].items() if e.get("mode") == "dynamics"],
        index["latents"]))
    replace_block(readme, "planning-summary", wrap(planning_cards.summary(measured)))
    print("docs/zoo.md, docs/results.md, docs/planning.md, README.md")
    return index


def replace_block(file: Path, marker: str, body: str) -> None:
    """Rewrites what lies between ``<!-- marker -->`` and ``<!-- /marker -->`` in ``file``.

    Raises:
        ValueError: If ``file`` has no such block.
    """
    text = file.read_text()
    pattern = rf"<!-- {marker} -->.*?<!-- /{marker} -->"
    if not re.search(pattern, text, flags=re.S):
        raise ValueError(f"{file} has no <!-- {marker} --> block")
    block = f"<!-- {marker} -->\n{body}\n<!-- /{marker} -->"
    file.write_text(re.sub(pattern, lambda _: block, text, flags=re.S))


# ------------------------------------------------------------------------ the comparison, judged


def wrap(text: str) -> str:
    """A paragraph wrapped at 100 columns, as the README and docs are."""
    return textwrap.fill(text, 100, break_long_words=False, break_on_hyphens=False)


def judged(index: dict[str, Any]) -> dict[str, Any]:
    """Every DDPG latent's SAC comparison together: each task's runs, random baseline and
    verdict, the normalised scores, and the aggregates with their intervals. A latent without
    a finished comparison on both inputs, or without a random baseline, is left out (its card
    says so); planning latents (``mode`` ``dynamics``) have no SAC runs."""
    tasks: dict[str, dict[str, Any]] = {}
    env_steps = set()
    for name, e in index["latents"].items():
        if e.get("mode") == "dynamics":
            continue
        sac, _ = sac_results(name, e, paired=True)
        random = load_json(ROOT / "results" / "random"
                           / f"{task_of(e['env_id'])}-repeat{e['action_repeat']}.json")
        if sac is None or random is None or not (finals(sac, "raw") and finals(sac, "latent")):
            continue
        env_steps.add(sac["env_steps"])
        tasks[name] = {"raw": finals(sac, "raw"), "latent": finals(sac, "latent"),
                       "random": random["mean"], "verdict": verdict(sac, random),
                       "seeds_run": len(e.get("seeds_run") or [e.get("seed")])}
    scores = {side: {n: zoo_stats.normalise(t[side], t["random"]) for n, t in tasks.items()}
              for side in ("raw", "latent")}
    out: dict[str, Any] = {"tasks": tasks, "scores": scores,
                           "env_steps": max(env_steps, default=0)}
    if tasks:
        out["iqm"] = {s: zoo_stats.aggregate(scores[s], zoo_stats.iqm) for s in scores}
        out["mean"] = {s: zoo_stats.aggregate(scores[s], zoo_stats.mean) for s in scores}
        out["improvement"] = zoo_stats.probability_of_improvement(scores["raw"],
                                                                  scores["latent"])
    return out


def _counts(j: dict[str, Any]) -> str:
    """``"2 runs a side on each"``, or the range where tasks differ."""
    runs = sorted({n for t in j["tasks"].values() for n in t["verdict"].runs})
    return (f"{runs[0]} runs a side on each" if len(runs) == 1 else
            f"{runs[0]} to {runs[-1]} runs a side")


def aggregate_statement(j: dict[str, Any]) -> str:
    """The zoo's SAC comparison in one statement, with its intervals."""
    if not j["tasks"]:
        return "No SAC comparison has finished yet."
    iqm, avg, p = j["iqm"], j["mean"], j["improvement"]
    words = [t["verdict"].word for t in j["tasks"].values()]
    tally = ", ".join(f'"{w}" on {words.count(w)}' for w in zoo_stats.VERDICTS if w in words)
    return (f"Over the {len(j['tasks'])} tasks ({_counts(j)}, SB3 SAC at "
            f"{j['env_steps'] // 1000}k env steps, final returns normalised random-to-1000), "
            f"SAC on the latent scores an interquartile mean of {iqm['latent'].text()} against "
            f"{iqm['raw'].text()} on raw states (mean {avg['latent'].text()} against "
            f"{avg['raw'].text()}), and a latent run ends above a raw run of the same task with "
            f"probability {p.text()} ({zoo_stats.CONFIDENCE:.0%} stratified bootstrap "
            f"intervals). Per task the verdict is {tally} of {len(words)}.")


def aggregate_line(j: dict[str, Any]) -> str:
    """The short form of :func:`aggregate_statement` that stands under the zoo table."""
    if not j["tasks"]:
        return "SAC on the latent against raw states: no comparison has finished yet."
    iqm, p = j["iqm"], j["improvement"]
    return (f"SAC on the latent against raw states over the {len(j['tasks'])} tasks "
            f"({_counts(j)}, final returns normalised random-to-1000): interquartile mean "
            f"{iqm['latent'].text()} against {iqm['raw'].text()}, probability that a latent run "
            f"ends above a raw run {p.text()}, {zoo_stats.CONFIDENCE:.0%} stratified bootstrap "
            f"intervals. Per task, a verdict needs {zoo_stats.runs_needed()} runs a side and an "
            "exact permutation test at p <= 0.05.")


def p_text(v: zoo_stats.TaskVerdict) -> str:
    """The verdict's permutation p-value, ``"0.008"``; ``"-"`` without one (one run a side)."""
    return "-" if v.p_value != v.p_value else f"{v.p_value:.3f}"


def judged_table(j: dict[str, Any]) -> list[str]:
    """Each task's runs, difference with its interval, and verdict, as table lines."""
    lines = ["| task | raw: each seed's final return | latent: each seed's final return | random "
             "actions | latent - raw [95% CI] | permutation p | verdict | learned in every seed "
             "(raw / latent) |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for name, t in j["tasks"].items():
        v = t["verdict"]
        lines.append(f"| [{name}](zoo/{name}.md) | {each(t['raw'])} | {each(t['latent'])} | "
                     f"{t['random']:.1f} | {v.difference.text('+.1f')} | {p_text(v)} | {v.word} | "
                     f"{'yes' if v.learned['raw'] else 'no'} / "
                     f"{'yes' if v.learned['latent'] else 'no'} |")
    return lines


def judged_section(j: dict[str, Any], index: dict[str, Any]) -> str:
    """``docs/zoo.md``'s section on the SAC comparison: the statement, the profile, each task's
    verdict, and how they are reached."""
    if not j["tasks"]:
        return "## The SAC comparison, judged\n\nNo SAC comparison has finished yet.\n"
    need = zoo_stats.runs_needed()
    ddpg = {n: e for n, e in index["latents"].items() if e.get("mode") != "dynamics"}
    several = {n: len(e["seeds_run"]) for n, e in ddpg.items() if len(e.get("seeds_run", [])) > 1}
    lines = ["## The SAC comparison, judged", "", aggregate_statement(j), "",
             f"![performance profiles of SAC on raw states and on the latent](zoo/{PROFILE})", "",
             "The performance profiles: the fraction of all runs (every task, every seed) whose "
             "normalised final return is above each score, with 95% stratified bootstrap bands. "
             "A curve above the other everywhere is better over the whole distribution of runs, "
             "not only on average.", "", *judged_table(j), "",
             "How these figures are made (`benchmarks/zoo_stats.py`, called by `python "
             "benchmarks/zoo_cards.py cards` from the committed results), following Agarwal et "
             "al., \"Deep RL at the Edge of the Statistical Precipice\" (NeurIPS 2021):", "",
             "- **Scores.** A run's score is its final evaluation return (10 seeded episodes at "
             f"{j['env_steps'] // 1000}k env steps). Pooled over tasks it is normalised "
             "random-to-1000: (return - random) / (1000 - random), with random the mean return "
             "of uniformly random actions at the same action repeat (`results/random/`), so 0 is "
             "random actions and 1 the most a DMC task pays. Not random-to-best: the best "
             "measured return moves whenever a run is added.",
             "- **Aggregates.** The interquartile mean (the mean of the middle half of every "
             "run of every task; robust to one task's outliers, less noisy than the median) and "
             "the mean. Their intervals come from a stratified bootstrap: each task's runs are "
             "resampled within that task and input, "
             f"{zoo_stats.N_RESAMPLES:,} times, percentile intervals, seed "
             f"{zoo_stats.RANDOM_STATE} (rerunning reproduces them exactly).",
             "- **Probability of improvement.** Per task, the fraction of (latent run, raw run) "
             "pairs where the latent run ends higher (ties count half), averaged over tasks, "
             "with its stratified bootstrap interval. Above 0.5 the latent tends to do better; "
             "an interval holding 0.5 cannot tell.",
             "- **Per task.** The mean final return on the latent minus on raw states, with a "
             "95% bootstrap interval (each input's runs resampled on their own). \"better\" or "
             "\"worse\" needs the interval wholly above or below 0 *and* an exact two-sided "
             "permutation test of the difference of means (`scipy.stats.permutation_test` over "
             "every split of the n + m runs into groups of n and m) at p <= 0.05. The test "
             "guards the interval: at 4-5 runs a side the percentile bootstrap is too narrow, "
             "and its \"95%\" interval can exclude 0 for runs that overlap. The smallest p the "
             "test can reach is 2 / C(n + m, n), 0.33 for 2 runs a side, so at least "
             f"{need} runs a side are needed. With fewer, the bootstrap's \"95%\" interval is "
             "only the span from the worst latent run minus the best raw run to the best minus "
             "the worst, and it excludes 0 whenever the runs do not overlap: the verdict is "
             "\"not separable\" at this number of runs, whatever the interval.",
             f"- **Learned.** An input learned the task when every one of its runs ended more "
             f"than {zoo_stats.MARGIN:.0f} (5% of 1000) above random actions; \"{NEITHER}\" "
             "flags a task where neither input did, so the comparison says little there.",
             "- **Library.** `scipy.stats.bootstrap` (resamples each sample on its own, which "
             "with one sample per task and input is the stratified bootstrap) and "
             "`scipy.stats.trim_mean` (the IQM), from scipy, which latentwrap already depends "
             "on. Not `rliable` 1.2.0, the paper's own library: its repository was archived in "
             "2025, it would add arch, seaborn and pandas for what is here a few lines over "
             "scipy, and its intervals are the same percentile bootstrap.",
             f"- **Seeds.** SAC: {_counts(j)} (seeds "
             f"{sorted({s for n in j['tasks'] for s in sac_seeds(n, index)})}). Pretraining: "
             "one seed a latent"
             + ("" if not several else ", except " + ", ".join(
                 f"{n} ({k} seeds run, the best one ships, and its TCRL return is that seed's)"
                 for n, k in several.items()))
             + "; the SAC runs use the shipped latent only, so they say nothing about the "
             "spread between pretraining seeds.", ""]
    return "\n".join(lines)


def sac_seeds(name: str, index: dict[str, Any]) -> list[int]:
    """The SAC seeds behind ``name``'s comparison."""
    sac, _ = sac_results(name, index["latents"][name], paired=True)
    return [] if sac is None else sac["seeds"]


def judged_results(j: dict[str, Any]) -> str:
    """``docs/results.md``'s block on the zoo's latents."""
    if not j["tasks"]:
        return "No SAC comparison has finished yet."
    return "\n".join([wrap(aggregate_statement(j)), "",
                      *judged_table(j), "",
                      f"![performance profiles](zoo/{PROFILE})", "",
                      "How the verdicts and intervals are reached, with which library and why: "
                      "[the SAC comparison, judged](zoo.md#the-sac-comparison-judged)."])


def judged_readme(j: dict[str, Any]) -> str:
    """The README's paragraph on the SAC comparison."""
    if not j["tasks"]:
        return "No SAC comparison has finished yet."
    return (f"SAC (SB3 defaults, {j['env_steps'] // 1000}k env steps, evaluated every 5k on the "
            "same seeded starts) on the raw state against the same SAC on "
            "`LatentObservationWrapper(env, ckpt)`, for every zoo latent: the zoo table above, "
            "and in full on each card. " + aggregate_statement(j)
            + ("" if any(t["verdict"].separable for t in j["tasks"].values()) else
               f" With {_counts(j).replace(' on each', '')} no single task can be separated at "
               f"95%, whatever its runs score: that takes {zoo_stats.runs_needed()} a side.")
            + " Neither input learned in every seed on "
            + (", ".join(n for n, t in j["tasks"].items() if t["verdict"].neither_learned)
               or "no task")
            + ". The 100k env steps of pretraining are not counted in those "
            f"{j['env_steps'] // 1000}k. How it is judged: "
            "[docs/zoo.md](docs/zoo.md#the-sac-comparison-judged).")


def zoo_table() -> str:
    """The table of :mod:`latentwrap.checkpoint.zoo` with each name linked to its card."""
    from latentwrap.checkpoint import zoo

    zoo._index.cache_clear()
    head, rule, *rows = zoo.table().splitlines()
    rows = [re.sub(r"^\| ([\w-]+) \|", lambda m: f"| [{m[1]}](zoo/{m[1]}.md) |", r) for r in rows]
    return "\n".join([head, rule, *rows])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    a = sub.add_parser("add", help="store a run's checkpoint in the package")
    a.add_argument("name")
    a.add_argument("run", type=Path, help="the run directory (benchmarks/learning.py)")
    a.add_argument("--ckpt", type=Path, help="checkpoint, if not the run's own")
    a.add_argument("--seeds-run", type=int, nargs="+", help="every seed run for this latent")
    sub.add_parser("cards", help="write every card, docs/zoo.md and the README table")
    args = p.parse_args(argv)
    if args.command == "add":
        add(args.name, args.run, args.ckpt, args.seeds_run)
    else:
        cards()
    return 0


if __name__ == "__main__":
    sys.exit(main())
