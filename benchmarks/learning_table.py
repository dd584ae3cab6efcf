"""The README's learning table: evaluation returns of every run under ``results/learning``.

    python benchmarks/learning_table.py results/learning
    python benchmarks/learning_table.py results/learning --every 20000

Reads each ``<task>/<run>/eval.csv`` (as written by ``benchmarks/learning.py``) and prints a
Markdown table, one row per run, one column per multiple of ``--every`` env steps (the run's
evaluation at that step, or within ``every / 100`` steps after it, since a run evaluates at the
first agent step at or past each multiple; blank where it has none), and the run's last
evaluation.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path


def read_runs(root: Path) -> list[tuple[str, str, dict[int, float]]]:
    """``(task, run, {env_step: eval_return})`` for every ``eval.csv`` two levels below root."""
    runs = []
    for path in sorted(root.glob("*/*/eval.csv")):
        with open(path, newline="") as f:
            points = {int(r["env_step"]): float(r["eval_return"]) for r in csv.DictReader(f)}
        if points:
            runs.append((path.parent.parent.name, path.parent.name, points))
    return runs


def at(points: dict[int, float], step: int, slack: int) -> float | None:
    """The first evaluation in ``[step, step + slack)``, or ``None``.

    Example:
        >>> at({40_000: 936.0, 50_002: 899.0}, 50_000, 100), at({40_000: 936.0}, 50_000, 100)
        (899.0, None)
    """
    near = [s for s in points if step <= s < step + slack]
    return points[min(near)] if near else None


def table(runs: list[tuple[str, str, dict[int, float]]], every: int) -> str:
    """The Markdown table."""
    last = max(max(points) for _, _, points in runs)
    columns = list(range(every, last + 1, every))
    head = ["task", "run", *[f"{c // 1000}k" for c in columns], "last (env step)"]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for task, run, points in runs:
        values = [at(points, c, max(1, every // 100)) for c in columns]
        cells = ["" if v is None else f"{v:.0f}" for v in values]
        final = max(points)
        lines.append("| " + " | ".join([task, run, *cells, f"{points[final]:.0f} ({final})"])
                     + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("root", nargs="?", default="results/learning")
    p.add_argument("--every", type=int, default=10_000)
    args = p.parse_args(argv)
    if args.every <= 0:
        p.error("--every must be positive")
    runs = read_runs(Path(args.root))
    if not runs:
        p.error(f"no <task>/<run>/eval.csv under {args.root}")
    print(table(runs, args.every))
    return 0


if __name__ == "__main__":
    sys.exit(main())
