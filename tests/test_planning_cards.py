"""The planning latents' cards and same-starts table: every controller of a task is read from
both latents' CSVs, and the recommendation picks what the figures say, whichever they are; the
DDPG latents' table of plans puts each CSV's rows in its column, bold where they meet the aim."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
import mppi_pareto  # noqa: E402
import planning_cards  # noqa: E402


def write_rows(folder: Path, rows: list[dict[str, object]]) -> None:
    """A ``mppi_pareto.csv`` with ``rows`` (the fields the cards read; the rest empty)."""
    folder.mkdir(parents=True)
    with open(folder / "mppi_pareto.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=mppi_pareto.FIELDS)
        writer.writeheader()
        for r in rows:
            writer.writerow({"episodes": 10, "return_std": 5.0, "git_revision": "abc1234",
                             "load_average": "2.0", "policy_samples": 0, **r})


def row(config: str, ms: float, ret: float, samples: int = 0, sizes: str = "") -> dict[str, object]:
    """A CSV row; ``sizes`` stands for the plan's sizes (the config's name unless given)."""
    return {"config": config, "ms_per_action_mean": ms, "return_mean": ret,
            "policy_samples": samples, "population": sizes or config}


@pytest.fixture
def pareto(tmp_path: Path) -> Path:
    write_rows(tmp_path / "walk", [row("actor", 0.4, 800.0), row("realtime", 15.0, 820.0, 16),
                                   row("paper", 700.0, 600.0)])
    write_rows(tmp_path / "walk-dynamics", [row("paper", 600.0, 700.0),
                                            row("realtime", 12.0, 680.0),
                                            row("p64x8x2-beta2-keep", 40.0, 760.0)])
    return tmp_path


def test_controllers_of_a_task_come_from_both_latents(pareto: Path) -> None:
    rows = planning_cards.controllers("walk", pareto)
    assert {(r["name"], r["config"]) for r in rows} == {
        ("walk", "actor"), ("walk", "realtime"), ("walk", "paper"), ("walk-dynamics", "paper"),
        ("walk-dynamics", "realtime"), ("walk-dynamics", "p64x8x2-beta2-keep")}
    needs = {(r["name"], r["config"]): r["guided"] for r in rows}
    assert needs[("walk", "actor")] and needs[("walk", "realtime")]
    assert not needs[("walk-dynamics", "realtime")] and not needs[("walk", "paper")]
    assert planning_cards.controllers("run", pareto) == []


def test_the_recommendation_keeps_to_the_budget_and_names_the_actor_free_choice(
        pareto: Path) -> None:
    rows = planning_cards.controllers("walk", pareto)
    text = planning_cards.recommend(rows)
    # the best within 20 ms is the guided plan (820 > 800 > 680); the 760 plan is too slow
    assert text.startswith("Pick guided plan `realtime` of `walk` (820.0 at 15.0 ms")
    assert "without an actor, unguided plan `realtime` of `walk-dynamics` (680.0 at 12.0 ms, " \
           "0.85 of the actor)" in text
    # a wider budget picks the slower plan, which needs nothing, so no alternative is named
    wide = planning_cards.recommend(rows, budget_ms=50.0)
    assert wide == ("Pick guided plan `realtime` of `walk` (820.0 at 15.0 ms per action); "
                    "without an actor, unguided plan p64x8x2-beta2-keep of `walk-dynamics` "
                    "(760.0 at 40.0 ms, 0.95 of the actor).")
    only_free = [r for r in rows if not r["guided"]]
    assert planning_cards.recommend(only_free) == (
        "Pick unguided plan `realtime` of `walk-dynamics` (680.0 at 12.0 ms per action).")
    assert "No controller" in planning_cards.recommend(rows, budget_ms=0.1)


def test_the_table_gives_fractions_of_the_actor_and_of_the_paper_setting(pareto: Path) -> None:
    table = planning_cards.same_starts_table(["walk", "run"], pareto)
    lines = [line for line in table.splitlines() if line.startswith("| walk |")]
    assert len(lines) == 6 and lines[0].split(" | ")[2] == "the DDPG latent's own actor alone"
    realtime = next(line for line in lines if "`walk-dynamics` | unguided plan `realtime`" in line)
    assert realtime.endswith("| 12.0 | 680.0 +/- 5.0 | 0.85 | 0.97 | abc1234 |")
    guided = next(line for line in lines if "`walk` | guided plan `realtime`" in line)
    assert "| actor and critic |" in guided and guided.endswith("| 1.02 | - | abc1234 |")
    assert "- **walk**: Pick" in table and "**run**" not in table


def test_a_card_names_its_training_planner_and_every_section(pareto: Path,
                                                              tmp_path: Path) -> None:
    run = tmp_path / "run"
    run.mkdir()
    (run / "eval.csv").write_text("env_step,eval_return\n10000,100.0\n20000,650.5\n")
    (run / "config.json").write_text(json.dumps({"planner": {"population": 64},
                                                 "eval_episodes": 3, "eval_every": 10000}))
    (run / "provenance.json").write_text(json.dumps({"segments": [
        {"command": "python benchmarks/learning.py --mode dynamics", "git_revision": "f00",
         "machine": "AMD EPYC", "cores": 1, "wall_time_s": 600.0}]}))
    entry = {"env_id": "dm_control/walk-v0", "action_repeat": 4, "env_steps": 20000, "seed": 1,
             "run": str(run)}
    figures = planning_cards.card("walk-dynamics", entry, tmp_path / "cards", pareto)
    text = (tmp_path / "cards" / "walk-dynamics.md").read_text()
    assert figures["eval_return"] == 650.5 and figures["realtime_return"] == 680.0
    assert '{"population": 64}' in text and "10 minutes of wall time on AMD EPYC" in text
    assert "| 20,000 | 650.5 |" in text
    assert "Not measured yet: `python benchmarks/zoo_measure.py walk-dynamics" in text
    assert "## Planning on the same starts" in text and "- **walk**: Pick" in text
    assert (tmp_path / "cards" / "walk-dynamics.png").stat().st_size > 0


def write_run(run: Path, curve: dict[int, float]) -> None:
    """A training run's files as the card reads them (``benchmarks/learning.py``)."""
    run.mkdir(parents=True)
    (run / "eval.csv").write_text("env_step,eval_return\n" + "".join(
        f"{step},{ret}\n" for step, ret in curve.items()))
    (run / "config.json").write_text(json.dumps({"eval_episodes": 3, "eval_every": 10000}))
    (run / "provenance.json").write_text(json.dumps({"segments": []}))


def test_a_second_seed_shows_its_curve_and_its_plans_beside_the_shipped_one(
        pareto: Path, tmp_path: Path) -> None:
    zoo = tmp_path / "zoo" / "walk-dynamics"
    write_run(zoo / "dynamics-seed1", {10000: 100.0, 20000: 650.5})
    write_run(zoo / "dynamics-seed2", {10000: 80.0, 20000: 550.5})
    write_rows(zoo / "dynamics-seed2" / "plans", [row("realtime", 14.0, 600.0),
                                                  row("paper", 610.0, 720.0)])
    entry = {"env_id": "dm_control/walk-v0", "action_repeat": 4, "env_steps": 20000, "seed": 1,
             "seeds_run": [1, 2], "run": str(zoo / "dynamics-seed1")}
    planning_cards.card("walk-dynamics", entry, tmp_path / "cards", pareto)
    text = (tmp_path / "cards" / "walk-dynamics.md").read_text()
    assert "### Seeds" in text and "seed 1 ships" in text
    assert "| 20,000 | 650.5 | 550.5 | 600.5 (550.5-650.5) |" in text
    # the plans measured on both seeds, each seed's return (the shipped one's from its CSV)
    assert "| unguided plan `paper` | 700.0 | 720.0 | 710.0 (700.0-720.0) |" in text
    assert "| unguided plan `realtime` | 680.0 | 600.0 | 640.0 (600.0-680.0) |" in text
    assert "p64x8x2-beta2-keep |" not in text.split("### Seeds")[1].split("## The model")[0]
    table = planning_cards.seeds_table(["walk-dynamics"], {"walk-dynamics": entry}, pareto)
    assert table.splitlines()[2:] == [
        "| `walk-dynamics` | training's last evaluation (collection planner) | 650.5, 550.5 | "
        "600.5 (550.5-650.5) |",
        "| `walk-dynamics` | unguided plan `paper` | 700.0, 720.0 | 710.0 (700.0-720.0) |",
        "| `walk-dynamics` | unguided plan `realtime` | 680.0, 600.0 | 640.0 (600.0-680.0) |"]


def test_a_seed_without_results_is_named_and_one_seed_has_no_seeds_section(
        pareto: Path, tmp_path: Path) -> None:
    zoo = tmp_path / "zoo" / "walk-dynamics"
    write_run(zoo / "dynamics-seed1", {10000: 100.0})
    entry = {"env_id": "dm_control/walk-v0", "action_repeat": 4, "env_steps": 10000, "seed": 1,
             "seeds_run": [1, 3], "run": str(zoo / "dynamics-seed1")}
    planning_cards.card("walk-dynamics", entry, tmp_path / "cards", pareto)
    text = (tmp_path / "cards" / "walk-dynamics.md").read_text()
    assert "Seed 3: no results found." in text and "| 10,000 | 100.0 | - | - |" in text
    single = {**entry, "seeds_run": [1]}
    planning_cards.card("walk-dynamics", single, tmp_path / "one", pareto)
    assert "### Seeds" not in (tmp_path / "one" / "walk-dynamics.md").read_text()
    assert planning_cards.seeds_table(["walk-dynamics"], {"walk-dynamics": single}, pareto
                                      ).startswith("Not measured yet")


def test_a_controller_within_two_percent_of_the_best_wins_by_its_cost(tmp_path: Path) -> None:
    # a plan 0.5% above the actor at 40x its cost is within the spread: the actor is the pick
    write_rows(tmp_path / "spin", [row("actor", 0.3, 800.0), row("realtime", 12.0, 804.0, 16)])
    write_rows(tmp_path / "spin-dynamics", [row("realtime", 15.0, 700.0),
                                            row("p16x4x2-beta2-keep", 9.0, 690.0)])
    text = planning_cards.recommend(planning_cards.controllers("spin", tmp_path))
    assert text.startswith("Pick the DDPG latent's own actor alone of `spin` (800.0 at 0.3 ms")
    # and without an actor the cheaper plan within 2% of the best one (690 >= 700 - 14)
    assert "without an actor, unguided plan p16x4x2-beta2-keep of `spin-dynamics`" in text


def test_the_condensed_table_keeps_the_presets_the_actor_and_the_best_cheap_plan(
        pareto: Path) -> None:
    write_rows(pareto / "run", [row("actor", 0.4, 500.0), row("p32x4x1-beta2", 12.0, 200.0)])
    write_rows(pareto / "run-dynamics", [row("paper", 600.0, 450.0), row("realtime", 15.0, 400.0),
                                         row("p16x4x2-beta2-keep", 9.0, 420.0),
                                         row("p24x4x2-beta2-keep", 12.0, 410.0),
                                         row("p64x8x2-beta2-keep", 40.0, 440.0)])
    table = planning_cards.same_starts_table(["run"], pareto, condensed=True)
    shown = [line.split(" | ")[2] for line in table.splitlines() if line.startswith("| run |")]
    assert shown == ["the DDPG latent's own actor alone", "unguided plan `paper`",
                     "unguided plan `realtime`", "unguided plan p16x4x2-beta2-keep"]


def test_the_readme_summary_says_which_tasks_plan_well_without_an_actor(tmp_path: Path) -> None:
    write_rows(tmp_path / "cup", [row("actor", 0.1, 960.0)])
    write_rows(tmp_path / "cup-dynamics", [row("realtime", 16.0, 950.0)])
    write_rows(tmp_path / "pole", [row("actor", 0.3, 840.0)])
    write_rows(tmp_path / "pole-dynamics", [row("realtime", 17.0, 530.0),
                                            row("paper", 600.0, 858.0)])
    text = planning_cards.summary(["cup", "pole"], tmp_path)
    assert "cup 950 at 16.0 ms per action, against the actor's 960" in text
    assert "pole 530 at 17.0 ms per action, the paper setting 858, against the actor's 840" in text
    assert "`cup` keeps 90% or more of the actor's return; on `pole` a real-time plan keeps less" \
        in text
    assert planning_cards.summary(["walk"], tmp_path).startswith("Not measured yet")


def test_the_condensed_table_shows_a_plan_once_whatever_its_name(tmp_path: Path) -> None:
    # a preset measured again under its sizes' name is the same plan: one row, the preset's
    write_rows(tmp_path / "cup", [row("actor", 0.1, 960.0)])
    write_rows(tmp_path / "cup-dynamics", [row("realtime", 13.0, 950.0, sizes="32x4x2"),
                                           row("p32x4x2-beta2-keep", 16.0, 950.0,
                                               sizes="32x4x2"),
                                           row("p16x4x2-beta2-keep", 8.0, 920.0)])
    table = planning_cards.same_starts_table(["cup"], tmp_path, condensed=True)
    shown = [line.split(" | ")[2] for line in table.splitlines() if line.startswith("| cup |")]
    assert shown == ["the DDPG latent's own actor alone", "unguided plan `realtime`",
                     "unguided plan p16x4x2-beta2-keep"]


def plan_row(config: str, ms: float, ret: float, **sizes: object) -> dict[str, object]:
    """A CSV row of a plan with every size the DDPG latents' table shows (64 x 8 x 2 unless
    ``sizes`` says otherwise)."""
    return {"config": config, "ms_per_action_mean": ms, "return_mean": ret, "horizon": 12,
            "population": 64, "elites": 8, "iterations": 2, "noise_beta": 2.0,
            "keep_elites": 0.3, "actions_timed": 5000, **sizes}


def test_the_ddpg_plans_table_puts_each_latent_in_its_column_and_bolds_the_aim(
        tmp_path: Path) -> None:
    write_rows(tmp_path / "walk", [
        plan_row("actor", 0.2, 520.0, horizon=0, population=0, elites=0, iterations=0),
        plan_row("paper", 600.0, 500.0, population=512, elites=64, iterations=6),
        plan_row("cheap", 15.0, 475.0, policy_samples=3),  # 0.95 at 15 ms: bold
        plan_row("slow", 25.0, 490.0)])  # 0.98, but over 20 ms: not bold
    write_rows(tmp_path / "run", [
        plan_row("paper", 700.0, 400.0, population=512, elites=64, iterations=6),
        # 0.85 at 18 ms: not bold; its CSV's stale fraction is not the one shown
        plan_row("cheap", 18.0, 340.0, policy_samples=3, fraction_of_paper="0.99"),
        plan_row("also", 16.5, 380.0)])  # as fast as "cheap" on average: ordered by name
    write_rows(tmp_path / "run-dynamics", [plan_row("paper", 500.0, 450.0)])  # not a DDPG latent
    write_rows(tmp_path / "cup", [plan_row("actor", 0.1, 900.0)])  # no paper setting to divide by
    names = planning_cards.ddpg_measured(tmp_path)
    assert names == ["run", "walk"]
    table, caption = planning_cards.ddpg_plans_table(names, tmp_path).split("\n\n")
    lines = table.splitlines()
    assert lines[0].endswith("| policy samples | run | walk |")
    assert lines[2:] == [
        "| actor | - | - | - | - | - |  | **0.2 ms, 520.0 (1.04)** |",
        "| paper | 12 | 512 x 64 x 6 | 2 | 0.3 | 0 | 700.0 ms, 400.0 (1.00) | "
        "600.0 ms, 500.0 (1.00) |",
        "| slow | 12 | 64 x 8 x 2 | 2 | 0.3 | 0 |  | 25.0 ms, 490.0 (0.98) |",
        "| also | 12 | 64 x 8 x 2 | 2 | 0.3 | 0 | **16.5 ms, 380.0 (0.95)** |  |",
        "| cheap | 12 | 64 x 8 x 2 | 2 | 0.3 | 3 | 18.0 ms, 340.0 (0.85) | "
        "**15.0 ms, 475.0 (0.95)** |",
    ]
    words = " ".join(caption.split())
    assert "slowest first" in words and "(ties by name)" in words
    assert "mean over the 5000 actions), mean return over the 10 episodes" in words
    assert planning_cards.ddpg_plans_table([], tmp_path).startswith("Not measured yet")
