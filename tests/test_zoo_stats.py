"""The SAC comparison's statistics give the known answer on runs made up to have one, through the
same code that writes the cards (``benchmarks/zoo_cards.py`` on ``benchmarks/zoo_stats.py``),
and the committed statements agree with the committed runs, checked here without that code."""

from __future__ import annotations

import doctest
import importlib.util
import itertools
import json
import math
import re
import sys
from pathlib import Path

import numpy as np
import pytest

from latentwrap.checkpoint import zoo

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT / "benchmarks") not in sys.path:  # the scripts import each other by name
    sys.path.insert(0, str(ROOT / "benchmarks"))

import zoo_stats  # noqa: E402


def _cards():
    spec = importlib.util.spec_from_file_location("zoo_cards", ROOT / "benchmarks" / "zoo_cards.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


CARDS = _cards()


def _exact_p(raw: list[float], latent: list[float]) -> float:
    """The exact two-sided permutation p-value of the difference of means, by listing every
    split of the runs (independent of scipy): twice the smaller tail, at most 1."""
    runs, n = raw + latent, len(raw)
    observed = np.mean(latent) - np.mean(raw)
    diffs = []
    for chosen in itertools.combinations(range(len(runs)), n):
        rest = [runs[i] for i in range(len(runs)) if i not in chosen]
        diffs.append(np.mean(rest) - np.mean([runs[i] for i in chosen]))
    diffs = np.array(diffs)
    tol = 1e-9 * max(1.0, abs(observed))
    tails = (np.mean(diffs >= observed - tol), np.mean(diffs <= observed + tol))
    return min(1.0, 2 * min(tails))
RANDOM = {"mean": 20.0}  # a random-action baseline


def _runs(directory: Path, variant: str, finals: list[float]) -> None:
    """One finished ``sac_comparison.py`` run per final return (seeds 1, 2, ...), as
    ``zoo_measure.py --what sac`` lays them out."""
    directory.mkdir(parents=True, exist_ok=True)
    for seed, final in enumerate(finals, 1):
        stem = directory / f"{variant}-seed{seed}"
        stem.with_suffix(".csv").write_text(
            f"variant,seed,env_step,eval_return\n{variant},{seed},5000,{final / 2}\n"
            f"{variant},{seed},10000,{final}\n")
        stem.with_suffix(".json").write_text(json.dumps({
            "env_steps": 10000, "eval_every": 5000, "eval_episodes": 10, "git_revision": "r",
            "machine": "cpu", "finished": "now", "checkpoint": {},
            "runs": [{"variant": variant, "seed": seed, "final_eval_return": final,
                      "mean_eval_return": 0.75 * final}]}))


def _verdict(tmp_path: Path, raw: list[float], latent: list[float],
             random: dict | None = RANDOM) -> zoo_stats.TaskVerdict:
    """The verdict the cards would give these runs: files, :func:`sac_results`, verdict."""
    _runs(tmp_path / "task" / "sac", "raw", raw)
    _runs(tmp_path / "task" / "sac", "latent", latent)
    facts, _ = CARDS.sac_results("task", {}, tmp_path)
    return CARDS.verdict(facts, random)


def test_clearly_better_runs_are_better(tmp_path: Path) -> None:
    v = _verdict(tmp_path, [100.0, 120, 90, 110, 105], [800.0, 820, 790, 810, 805])
    assert v.word == "better" and v.separable and v.runs == (5, 5)
    assert v.difference.value == pytest.approx(700.0)
    assert 600 < v.difference.low < 700 < v.difference.high < 800
    assert v.learned == {"raw": True, "latent": True} and not v.neither_learned
    assert CARDS.verdict_label(v) == "better"
    sentence = CARDS.meaning(v, 50_000, RANDOM)
    assert "SAC on this latent does better than SAC on raw states" in sentence
    assert "+700.0 [" in sentence and "cannot separate" not in sentence


def test_clearly_worse_runs_are_worse(tmp_path: Path) -> None:
    v = _verdict(tmp_path, [800.0, 820, 790, 810], [100.0, 120, 90, 110])
    assert v.word == "worse" and v.difference.high < 0
    assert "SAC on this latent does worse than SAC on raw states" in CARDS.meaning(
        v, 50_000, RANDOM)


def test_overlapping_runs_are_not_separable(tmp_path: Path) -> None:
    v = _verdict(tmp_path, [300.0, 700, 400, 650, 500], [350.0, 720, 420, 600, 560])
    assert v.separable  # enough runs: it is the interval that holds 0
    assert v.difference.low < 0 < v.difference.high
    assert v.word == "not separable"
    sentence = CARDS.meaning(v, 50_000, RANDOM)
    assert "cannot be told apart from" in sentence and "The interval holds 0 (" in sentence


def test_an_interval_clear_of_0_does_not_decide_for_overlapping_runs(tmp_path: Path) -> None:
    # fish-upright's shape at 5 runs a side: the percentile interval excludes 0, the runs overlap
    raw, latent = [343.6, 411.1, 167.8, 234.8, 202.1], [332.4, 404.2, 598.9, 263.9, 468.3]
    v = _verdict(tmp_path, raw, latent)
    assert v.separable and v.difference.low > 0  # the bootstrap alone would say "better"
    assert 0.05 < v.p_value == pytest.approx(_exact_p(raw, latent))
    assert v.word == "not separable"
    sentence = CARDS.meaning(v, 50_000, RANDOM)
    assert "overlap too much" in sentence and f"p = {v.p_value:.3f}" in sentence


def test_a_separation_passes_the_permutation_test(tmp_path: Path) -> None:
    # one latent run below one raw run: the test still separates them at 5 runs a side
    raw, latent = [100.0, 420, 90, 110, 105], [400.0, 820, 790, 810, 805]
    v = _verdict(tmp_path, raw, latent)
    assert v.p_value == pytest.approx(_exact_p(raw, latent)) and v.p_value <= 0.05
    assert v.word == "better" and "permutation test" in CARDS.meaning(v, 50_000, RANDOM)


def test_two_runs_a_side_never_separate_however_far_apart(tmp_path: Path) -> None:
    v = _verdict(tmp_path, [100.0, 120], [900.0, 950])
    assert v.difference.low > 0  # the bootstrap interval alone would call it
    assert not v.separable and v.word == "not separable"
    sentence = CARDS.meaning(v, 50_000, RANDOM)
    assert "cannot separate" in sentence and "0.33" in sentence and "4 runs a side" in sentence


def test_one_run_a_side_has_no_interval(tmp_path: Path) -> None:
    v = _verdict(tmp_path, [100.0], [900.0])
    assert v.word == "not separable" and np.isnan(v.difference.low)
    assert "no interval" in v.difference.text()


def test_nobody_learned_is_flagged_over_every_seed(tmp_path: Path) -> None:
    v = _verdict(tmp_path, [25.0, 10, 30, 0], [40.0, 15, 5, 60])
    assert v.learned == {"raw": False, "latent": False} and v.neither_learned
    assert CARDS.verdict_label(v) == f"not separable; {CARDS.NEITHER}"
    assert "Neither input ended more than 50 above random actions (20.0)" in CARDS.meaning(
        v, 50_000, RANDOM)


def test_one_good_seed_is_not_learning(tmp_path: Path) -> None:
    # pendulum-swingup's shape: the latent's mean is past random + 50 on one seed's account
    v = _verdict(tmp_path, [0.0, 3.3], [3.4, 100.0], {"mean": 0.4})
    assert np.mean([3.4, 100.0]) > 0.4 + 50
    assert v.neither_learned


def test_one_input_learning_in_every_seed_is_not_flagged(tmp_path: Path) -> None:
    v = _verdict(tmp_path, [25.0, 30], [400.0, 500])
    assert v.learned == {"raw": False, "latent": True} and not v.neither_learned
    assert "Neither" not in CARDS.meaning(v, 50_000, RANDOM)


def test_without_a_random_baseline_nothing_is_flagged(tmp_path: Path) -> None:
    v = _verdict(tmp_path, [1.0, 2], [3.0, 4], random=None)
    assert not v.neither_learned and "Neither" not in CARDS.meaning(v, 50_000, None)


def test_enough_runs_to_separate() -> None:
    assert [zoo_stats.separable(n, n) for n in (1, 2, 3, 4, 5)] == [False] * 3 + [True] * 2
    assert zoo_stats.separable(3, 5)  # 2 / C(8, 3) = 0.036
    assert not zoo_stats.separable(2, 5)  # 2 / C(7, 2) = 0.095
    assert zoo_stats.runs_needed() == 4


def test_normalisation_puts_random_at_0_and_1000_at_1() -> None:
    np.testing.assert_allclose(zoo_stats.normalise([363.2, 1000.0, 681.6], 363.2), [0, 1, 0.5])


def test_the_interquartile_mean_drops_a_quarter_at_each_end() -> None:
    scores = {"a": [0.0, 10.0], "b": [1.0, 2.0], "c": [3.0, 4.0], "d": [-5.0, 5.0]}
    pooled = sorted(sum(scores.values(), []))  # 8 runs: the middle 4 are 1, 2, 3, 4
    assert zoo_stats.aggregate(scores, zoo_stats.iqm).value == pytest.approx(2.5)
    assert zoo_stats.aggregate(scores, zoo_stats.mean).value == pytest.approx(np.mean(pooled))


def test_the_bootstrap_is_stratified_by_task() -> None:
    # each task's runs agree: resampling within tasks cannot move the mean, pooling would
    iv = zoo_stats.aggregate({"a": [0.0, 0.0, 0.0], "b": [1.0, 1.0, 1.0]}, zoo_stats.mean)
    assert (iv.value, iv.low, iv.high) == (0.5, 0.5, 0.5)
    p = zoo_stats.probability_of_improvement({"a": [0.0, 0.0], "b": [5.0, 5.0]},
                                             {"a": [1.0, 1.0], "b": [4.0, 4.0]})
    assert (p.value, p.low, p.high) == (0.5, 0.5, 0.5)  # a: latent always, b: never


def test_probability_of_improvement_counts_pairs_and_ties() -> None:
    p = zoo_stats.probability_of_improvement({"a": [1.0, 2.0], "b": [0.0, 0.0]},
                                             {"a": [3.0, 2.0], "b": [1.0, 1.0]})
    assert p.value == pytest.approx((3.5 / 4 + 1.0) / 2)  # a: 3>1, 3>2, 2>1, 2=2 (half)
    assert 0.5 < p.low <= p.value <= p.high <= 1.0


def test_the_intervals_are_reproducible() -> None:
    raw, latent = [10.0, 300, 50, 120], [200.0, 600, 90, 400]
    assert zoo_stats.difference(raw, latent) == zoo_stats.difference(raw, latent)
    a = zoo_stats.aggregate({"x": raw, "y": latent})
    assert a == zoo_stats.aggregate({"x": raw, "y": latent})


def test_the_profile_falls_from_every_run_to_none() -> None:
    taus = np.linspace(-0.1, 1.1, 13)
    fraction, low, high = zoo_stats.profile({"a": [0.2, 0.4], "b": [0.6, 0.9]}, taus)
    assert fraction[0] == 1.0 and fraction[-1] == 0.0
    assert np.all(np.diff(fraction) <= 0) and np.all(low <= fraction) and np.all(fraction <= high)


def test_the_module_examples_hold() -> None:
    assert doctest.testmod(zoo_stats).failed == 0


# ------------------------------------------------------------------ the committed statements

DDPG = [n for n in zoo.names() if zoo.kind(n) == "ddpg"]


def _committed(name: str) -> tuple[list[float], list[float], float]:
    """The final return of each committed SAC run (raw, latent) of the seeds finished on both
    inputs, and the random baseline, read from the result files directly."""
    e = zoo.entry(name)
    by_seed: dict[str, dict[int, float]] = {"raw": {}, "latent": {}}
    for path in sorted((ROOT / "results" / "zoo" / name / "sac").glob("*.json")):
        meta = json.loads(path.read_text())
        run = meta["runs"][0]
        if meta.get("finished"):
            by_seed[run["variant"]][run["seed"]] = run["final_eval_return"]
    both = sorted(by_seed["raw"].keys() & by_seed["latent"].keys())  # a seed counts on both
    finals = {v: [by_seed[v][seed] for seed in both] for v in by_seed}
    task = e["env_id"].split("/")[-1].rsplit("-v", 1)[0]
    random = json.loads((ROOT / "results" / "random" / f"{task}-repeat{e['action_repeat']}.json")
                        .read_text())["mean"]
    return finals["raw"], finals["latent"], random


@pytest.mark.parametrize("name", DDPG)
def test_the_committed_verdict_follows_from_the_runs(name: str) -> None:
    raw, latent, random = _committed(name)
    word, *flag = zoo.entry(name)["sac_verdict"].split("; ")
    few = 2 / math.comb(len(raw) + len(latent), len(raw)) > 0.05  # no test could tell
    p = _exact_p(raw, latent)
    # better needs the latent's mean above, an exact test that separates them, and enough runs
    if word == "better":
        assert np.mean(latent) > np.mean(raw) and p <= 0.05 and not few
    if word == "worse":
        assert np.mean(latent) < np.mean(raw) and p <= 0.05 and not few
    if len(raw) == len(latent) == 2 or p > 0.05:
        assert word == "not separable"
    if min(latent) > max(raw) and not few:  # no overlap, enough runs: the test separates
        assert word == "better"
    learned = [all(r > random + 50 for r in side) for side in (raw, latent)]
    assert (flag == [CARDS.NEITHER]) == (not any(learned))
    card = (ROOT / "docs" / "zoo" / f"{name}.md").read_text()
    for r in raw + latent:  # every run's final return is on the card
        assert f"{r:.1f}" in card


def test_the_statements_that_were_wrong_are_corrected() -> None:
    assert zoo.entry("ball_in_cup-catch")["sac_verdict"] == "not separable"  # seeds overlap
    assert zoo.entry("pendulum-swingup")["sac_verdict"].endswith(CARDS.NEITHER)
    row = next(r for r in zoo.table().splitlines() if r.startswith("| finger-spin |"))
    assert "772.1" in row and re.search(r"\| 2, best ships / \d\+\d \|$", row)
    # a planning latent ships its named seed, not the best one
    row = next(r for r in zoo.table().splitlines() if r.startswith("| cartpole-swingup-dynamics |"))
    assert row.endswith("| 2, seed 1 ships / - |")


def test_planning_latents_are_left_out_of_the_comparison() -> None:
    index = {"latents": {"x-dynamics": {"mode": "dynamics", "env_id": "dm_control/x-v0",
                                        "action_repeat": 8}}}
    judged = CARDS.judged(index)
    assert judged["tasks"] == {}
    assert CARDS.aggregate_statement(judged) == "No SAC comparison has finished yet."
