"""The Markdown table of ``benchmarks/mppi_pareto.py``'s CSVs: one row per configuration, one
column per checkpoint, each cell its ms per action, return and fraction of the paper setting's.

The checkpoint's own actor acting alone comes first (``actor``: the strongest baseline), then
the configurations slowest first (by their mean ms per action over the checkpoints, ties by
name), and a configuration a checkpoint has no row for gets an empty cell, so the table shows
what is still to measure. ``--budget-ms`` marks (in bold) the cells at or under that latency
that keep at least ``--keep`` of the paper setting's return.

Usage:
    python benchmarks/mppi_pareto_table.py results/mppi_pareto/*/mppi_pareto.csv
        [--budget-ms 20] [--keep 0.9]
"""

from __future__ import annotations

import argparse
import csv
import statistics
from pathlib import Path
from typing import Any


def read(paths: list[Path]) -> dict[str, dict[str, dict[str, Any]]]:
    """``{checkpoint: {config: row}}`` from the CSVs at ``paths``."""
    table: dict[str, dict[str, dict[str, Any]]] = {}
    for path in paths:
        with open(path, newline="") as f:
            for row in csv.DictReader(f):
                table.setdefault(row["checkpoint"], {})[row["config"]] = row
    return table


def sizes(row: dict[str, Any]) -> str:
    """A configuration's sizes: horizon, population x elites x iterations, noise, memory, policy;
    dashes for the checkpoint's actor acting alone (``actor``), which plans nothing."""
    if row["config"] == "actor":
        return "- | - | - | - | -"
    kept = float(row["keep_elites"])
    return (f"{row['horizon']} | {row['population']} x {row['elites']} x {row['iterations']} | "
            f"{float(row['noise_beta']):g} | {kept:g} | {row['policy_samples']}")


def cell(row: dict[str, Any] | None, budget_ms: float, keep: float) -> str:
    """``ms, return (fraction)`` of one checkpoint's row; bold where it meets the aim."""
    if row is None:
        return ""
    ms, ret = float(row["ms_per_action_mean"]), float(row["return_mean"])
    fraction = row.get("fraction_of_paper") or ""
    text = f"{ms:.1f} ms, {ret:.1f}" + (f" ({float(fraction):.2f})" if fraction else "")
    meets = fraction and ms <= budget_ms and float(fraction) >= keep
    return f"**{text}**" if meets else text


def markdown(table: dict[str, dict[str, dict[str, Any]]], budget_ms: float = 20.0,
             keep: float = 0.9) -> str:
    """The Markdown table of ``table`` (as :func:`read` returns it).

    Example:
        >>> row = {"config": "h6", "horizon": "6", "population": "48", "elites": "6",
        ...        "iterations": "1", "noise_beta": "2.0", "keep_elites": "0.0",
        ...        "policy_samples": "12", "ms_per_action_mean": "19.5", "return_mean": "800.0",
        ...        "fraction_of_paper": "0.95"}
        >>> print(markdown({"walker-walk": {"h6": row}}).splitlines()[-1])
        | h6 | 6 | 48 x 6 x 1 | 2 | 0 | 12 | **19.5 ms, 800.0 (0.95)** |
    """
    names = sorted(table)
    configs = {c for rows in table.values() for c in rows}
    first = {c: next(table[n][c] for n in names if c in table[n]) for c in configs}
    speed = {c: statistics.fmean(float(table[n][c]["ms_per_action_mean"])
                                 for n in names if c in table[n]) for c in configs}
    lines = ["| configuration | horizon | population x elites x iterations | noise exponent "
             "| elites kept | policy samples | " + " | ".join(names) + " |",
             "| --- " * (6 + len(names)) + "|"]
    for config in sorted(configs, key=lambda c: (c != "actor", -speed[c], c)):  # actor first
        cells = [cell(table[n].get(config), budget_ms, keep) for n in names]
        lines.append(f"| {config} | {sizes(first[config])} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("csvs", nargs="+", type=Path, help="mppi_pareto.csv files")
    parser.add_argument("--budget-ms", type=float, default=20.0)
    parser.add_argument("--keep", type=float, default=0.9,
                        help="fraction of the paper setting's return a bold cell keeps")
    args = parser.parse_args(argv)
    missing = [str(p) for p in args.csvs if not p.is_file()]
    if missing:
        parser.error(f"no such CSV: {', '.join(missing)}; run benchmarks/mppi_pareto.py first")
    print(markdown(read(args.csvs), args.budget_ms, args.keep))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
