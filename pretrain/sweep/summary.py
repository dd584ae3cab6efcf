"""The summary of a sweep across seeds: per-task CSVs, ``summary.md`` and learning curves.

``python -m pretrain.sweep --summarize OUT`` (and every sweep, at its end) writes
``OUT/summary/``: for each ``OUT/<task>/seed-<S>/eval.csv``, the mean, std, min, max and n of the
evaluation return across seeds at each evaluation step.

Example:
    >>> seed_stats({1: {100: 1.0}, 2: {100: 3.0}})[0]["mean"]
    2.0
"""

from __future__ import annotations

import csv
import math
import sys
from pathlib import Path
from typing import Any

__all__ = ["SUMMARY_DIR", "eval_rows", "seed_stats", "summarize"]

SUMMARY_DIR = "summary"


def eval_rows(path: Path) -> list[dict[str, str]]:
    """The rows of a run's CSV (``eval.csv``, ``episodes.csv``) that name an env step; none for
    a missing file."""
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        return [row for row in csv.DictReader(f) if row.get("env_step")]



def seed_stats(curves: dict[int, dict[int, float]]) -> list[dict[str, float]]:
    """Mean, std (population, ddof 0), min, max and n across seeds at each evaluation step.

    Args:
        curves: ``{seed: {env_step: eval_return}}``.

    Returns:
        One row per env step any seed reached, ascending; ``n`` counts the seeds there.

    Example:
        >>> seed_stats({1: {100: 1.0, 200: 3.0}, 2: {100: 3.0}})
        [{'env_step': 100, 'mean': 2.0, 'std': 1.0, 'min': 1.0, 'max': 3.0, 'n': 2}, \
{'env_step': 200, 'mean': 3.0, 'std': 0.0, 'min': 3.0, 'max': 3.0, 'n': 1}]
    """
    steps = sorted({step for curve in curves.values() for step in curve})
    rows = []
    for step in steps:
        values = [curve[step] for curve in curves.values() if step in curve]
        mean = math.fsum(values) / len(values)
        std = math.sqrt(math.fsum((v - mean) ** 2 for v in values) / len(values))
        rows.append({"env_step": step, "mean": round(mean, 4), "std": round(std, 4),
                     "min": min(values), "max": max(values), "n": len(values)})
    return rows


def _load_curves(sweep_dir: Path) -> dict[str, dict[int, dict[int, float]]]:
    """``{task: {seed: {env_step: eval_return}}}`` of every ``<task>/seed-<S>/eval.csv``."""
    tasks: dict[str, dict[int, dict[int, float]]] = {}
    for task_dir in sorted(p for p in sweep_dir.iterdir() if p.is_dir()):
        for run_dir in sorted(task_dir.glob("seed-*")):
            seed = run_dir.name.removeprefix("seed-")
            rows = eval_rows(run_dir / "eval.csv")
            if rows and seed.lstrip("-").isdigit():
                tasks.setdefault(task_dir.name, {})[int(seed)] = {
                    int(r["env_step"]): float(r["eval_return"]) for r in rows}
    return tasks


def summarize(sweep_dir: str | Path, *, stream: Any = None) -> dict[str, list[dict[str, float]]]:
    """Writes ``sweep_dir/summary/``: ``<task>.csv`` and ``<task>.png`` per task, ``summary.md``.

    PNGs need matplotlib; without it they are skipped with a note. Returns the rows per task.

    Raises:
        FileNotFoundError: When ``sweep_dir`` holds no ``<task>/seed-<S>/eval.csv``.
    """
    stream = stream or sys.stdout
    sweep_dir = Path(sweep_dir)
    curves = _load_curves(sweep_dir) if sweep_dir.is_dir() else {}
    if not curves:
        raise FileNotFoundError(f"no <task>/seed-<S>/eval.csv under {sweep_dir}")
    out = sweep_dir / SUMMARY_DIR
    out.mkdir(parents=True, exist_ok=True)
    fields = ["env_step", "mean", "std", "min", "max", "n"]
    stats = {task: seed_stats(seeds) for task, seeds in curves.items()}
    for task, rows in stats.items():
        with open(out / f"{task}.csv", "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=fields)
            writer.writeheader()
            writer.writerows(rows)
    plotted = _plot(stats, out, stream)
    lines = [f"# Sweep summary: {sweep_dir}", "",
             "Evaluation return across seeds at each evaluation step (std: population, ddof 0; "
             "n: seeds evaluated there).", ""]
    for task, rows in stats.items():
        seeds = ", ".join(str(s) for s in sorted(curves[task]))
        lines += [f"## {task} (seeds {seeds})", ""]
        if task in plotted:
            lines += [f"![{task}]({task}.png)", ""]
        lines += ["| env step | mean | std | min | max | n |",
                  "|---:|---:|---:|---:|---:|---:|"]
        lines += [f"| {r['env_step']} | {r['mean']:.1f} | {r['std']:.1f} | {r['min']:.1f} | "
                  f"{r['max']:.1f} | {r['n']} |" for r in rows]
        lines.append("")
    (out / "summary.md").write_text("\n".join(lines))
    print(f"summary: {out / 'summary.md'} and {len(stats)} task CSV(s) in {out}", file=stream)
    return stats


def _plot(stats: dict[str, list[dict[str, float]]], out: Path, stream: Any) -> set[str]:
    """One learning-curve PNG per task: the mean across seeds with a min-max band."""
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        print("note: matplotlib is not installed, so no PNG curves "
              "(pip install matplotlib, or the dev extra)", file=stream)
        return set()
    for task, rows in stats.items():
        steps = [r["env_step"] for r in rows]
        fig = Figure(figsize=(5.2, 3.8))
        FigureCanvasAgg(fig)
        ax = fig.add_subplot()
        n = max(r["n"] for r in rows)
        line, = ax.plot(steps, [r["mean"] for r in rows], marker="o" if len(rows) < 15 else None,
                        ms=3, label=f"mean of {n} seed{'s' * (n > 1)}")
        ax.fill_between(steps, [r["min"] for r in rows], [r["max"] for r in rows],
                        color=line.get_color(), alpha=0.2, linewidth=0, label="min-max")
        ax.set_title(task)
        ax.set_xlabel("environment steps")
        ax.set_ylabel("evaluation return")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / f"{task}.png", dpi=120)
    return set(stats)
