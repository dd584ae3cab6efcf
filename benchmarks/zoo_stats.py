"""Interval estimates for the zoo's SAC comparison (raw states against the latent), as Agarwal et
al. recommend ("Deep RL at the Edge of the Statistical Precipice", NeurIPS 2021).

- :func:`normalise`: a run's final return on a 0-1 scale per task, random actions at 0 and the
  DMC ceiling of 1000 at 1 ("random-to-1000"), so tasks can be pooled;
- :func:`task_verdict`: per task, the difference of mean final returns (latent minus raw) with a
  bootstrap 95% interval and an exact permutation test (:func:`permutation_p`), and the verdict
  "better", "worse" or "not separable";
- :func:`aggregate`: the interquartile mean (IQM) or the mean over every run of every task, with
  a stratified bootstrap 95% interval (runs resampled within each task and input);
- :func:`probability_of_improvement`: P(a latent run beats a raw run of the same task), averaged
  over tasks, with its stratified bootstrap interval;
- :func:`profile` and :func:`plot_profiles`: performance profiles (the fraction of runs above each
  normalised score) with their bands.

The resampling is :func:`scipy.stats.bootstrap` (percentile intervals, the method of the paper's
``rliable``), seeded with :data:`RANDOM_STATE` so the same results give the same intervals, and
the IQM is :func:`scipy.stats.trim_mean`; the per-task test is :func:`scipy.stats.permutation_test`
over every split of the runs. Every function works for any number of runs a side; with
one run a side there is no interval (``low`` and ``high`` are ``nan``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from math import comb, isnan, nan
from pathlib import Path

import numpy as np
from scipy import stats

CONFIDENCE = 0.95
"""The level of every interval."""
N_RESAMPLES = 10_000
"""Bootstrap resamples behind each interval."""
RANDOM_STATE = 0
"""The seed of every bootstrap, so rerunning reproduces the committed intervals exactly."""
CEILING = 1000.0
"""A DMC task's best possible return (1000 steps of reward at most 1): normalised score 1."""
MARGIN = 50.0
"""How far above random actions (5% of :data:`CEILING`) a run must end to count as learned."""
VERDICTS = ("better", "worse", "not separable")
"""The per-task verdicts of SAC on the latent against SAC on raw states."""


@dataclass(frozen=True)
class Interval:
    """A point estimate and its bootstrap interval at :data:`CONFIDENCE`."""

    value: float
    low: float
    high: float

    def text(self, spec: str = ".2f") -> str:
        """``"0.42 [0.31, 0.55]"``; ``"0.42 (no interval)"`` without one."""
        if isnan(self.low):
            return f"{self.value:{spec}} (no interval: one run)"
        return f"{self.value:{spec}} [{self.low:{spec}}, {self.high:{spec}}]"

    def rounded(self, digits: int = 1) -> list[float]:
        """``[value, low, high]`` rounded, for JSON (``None`` for a missing bound)."""
        return [None if isnan(v) else round(v, digits) for v in (self.value, self.low, self.high)]


@dataclass(frozen=True)
class TaskVerdict:
    """What one task's runs say about SAC on the latent against SAC on raw states.

    Attributes:
        word: One of :data:`VERDICTS`.
        difference: Mean final return on the latent minus on raw states, with its interval.
        runs: ``(raw runs, latent runs)``.
        separable: Whether this many runs could separate the two at :data:`CONFIDENCE` at all
            (:func:`separable`); if not, the word is "not separable" whatever the interval.
        p_value: The exact two-sided permutation test of the difference of means
            (:func:`permutation_p`); "better" or "worse" needs it at most ``1 - CONFIDENCE``.
        learned: ``{"raw": bool, "latent": bool}``: every run of that input ended more than
            :data:`MARGIN` above random actions (``True`` for both without a random baseline).
    """

    word: str
    difference: Interval
    runs: tuple[int, int]
    separable: bool
    learned: dict[str, bool]
    p_value: float = nan

    @property
    def neither_learned(self) -> bool:
        """Neither input learned the task in every seed: the comparison says little."""
        return not any(self.learned.values())


def normalise(returns: Sequence[float] | np.ndarray, random_return: float,
              ceiling: float = CEILING) -> np.ndarray:
    """Random-to-1000 normalisation: ``(return - random) / (ceiling - random)``.

    Example:
        >>> normalise([100.0, 1000.0], 0.0).tolist()
        [0.1, 1.0]
        >>> float(normalise([363.2], 363.2)[0])
        0.0
    """
    return (np.asarray(returns, dtype=float) - random_return) / (ceiling - random_return)


def smallest_p(n_raw: int, n_latent: int) -> float:
    """The smallest two-sided p-value an exact permutation test of two groups of runs can reach,
    ``2 / C(n_raw + n_latent, n_raw)``: even with every latent run above every raw run, no
    fewer runs can tell the two apart.

    Example:
        >>> round(smallest_p(2, 2), 3), round(smallest_p(5, 5), 4)
        (0.333, 0.0079)
    """
    return min(1.0, 2 / comb(n_raw + n_latent, n_raw))


def separable(n_raw: int, n_latent: int, confidence: float = CONFIDENCE) -> bool:
    """Whether ``n_raw`` and ``n_latent`` runs can separate two inputs at ``confidence``.

    With 2 runs a side the bootstrap resamples only three means per side, and its "95%" interval
    is the range from the worst latent run minus the best raw run to the best minus the worst:
    it excludes 0 whenever the runs do not overlap, which an exact permutation test reaches by
    chance with probability 1/3. A verdict needs :func:`smallest_p` at most ``1 - confidence``:
    4 runs a side at 95%.

    Example:
        >>> separable(2, 2), separable(3, 3), separable(4, 4), separable(5, 5)
        (False, False, True, True)
    """
    return smallest_p(n_raw, n_latent) <= 1 - confidence


def runs_needed(confidence: float = CONFIDENCE) -> int:
    """The fewest runs a side (the same on both) that :func:`separable` accepts."""
    n = 1
    while not separable(n, n, confidence):
        n += 1
    return n


def _bootstrap(data: tuple[np.ndarray, ...], statistic: Callable[..., np.ndarray]) -> Interval:
    """``statistic`` on ``data`` and its percentile interval, each sample resampled on its own
    (one sample a task and input: the stratified bootstrap)."""
    value = float(statistic(*data, axis=-1))
    if min(len(d) for d in data) < 2:
        return Interval(value, nan, nan)
    ci = stats.bootstrap(data, statistic, n_resamples=N_RESAMPLES, confidence_level=CONFIDENCE,
                         method="percentile", vectorized=True, random_state=RANDOM_STATE
                         ).confidence_interval
    return Interval(value, float(ci.low), float(ci.high))


def difference(raw: Sequence[float], latent: Sequence[float]) -> Interval:
    """Mean of ``latent`` minus mean of ``raw``, with its bootstrap interval (each side
    resampled on its own).

    Example:
        >>> difference([100.0, 200.0], [900.0, 880.0]).text(".0f")
        '740 [680, 800]'
    """
    def diff(r: np.ndarray, lat: np.ndarray, axis: int = -1) -> np.ndarray:
        return np.mean(lat, axis=axis) - np.mean(r, axis=axis)

    return _bootstrap((np.asarray(raw, float), np.asarray(latent, float)), diff)


def permutation_p(raw: Sequence[float], latent: Sequence[float]) -> float:
    """The two-sided p-value of an exact permutation test of the difference of means: the share
    of all ``C(n_raw + n_latent, n_raw)`` ways to split the runs into two groups of those sizes
    whose difference is at least as extreme as the observed one (twice the smaller tail, at most
    1). Above ~200,000 splits it samples :data:`N_RESAMPLES` of them, seeded. ``nan`` with one
    run a side or fewer.

    The bootstrap's percentile interval is too narrow at 4-5 runs a side (it treats each side's
    few runs as the whole population): its "95%" can exclude 0 for runs that overlap, which an
    exact test, using only the order of the split, does not confuse with a separation.

    Example:
        >>> round(permutation_p([100.0, 120, 90, 110, 105], [800.0, 820, 790, 810, 805]), 4)
        0.0079
        >>> round(permutation_p([343.6, 411.1, 167.8, 234.8, 202.1],
        ...                     [332.4, 404.2, 598.9, 263.9, 468.3]), 3)  # overlapping runs
        0.095
    """
    if min(len(raw), len(latent)) < 2:
        return nan

    def diff(r: np.ndarray, lat: np.ndarray, axis: int = -1) -> np.ndarray:
        return np.mean(lat, axis=axis) - np.mean(r, axis=axis)

    exact = comb(len(raw) + len(latent), len(raw)) <= 200_000
    result = stats.permutation_test(
        (np.asarray(raw, float), np.asarray(latent, float)), diff, vectorized=True,
        permutation_type="independent", alternative="two-sided",
        n_resamples=np.inf if exact else N_RESAMPLES, random_state=RANDOM_STATE)
    return float(result.pvalue)


def learned(returns: Sequence[float], random_return: float | None, margin: float = MARGIN) -> bool:
    """Every run ended more than ``margin`` above random actions (``True`` without a baseline).

    Example:
        >>> learned([3.4, 100.0], 0.4), learned([298.2, 972.6], 5.05)
        (False, True)
    """
    return random_return is None or all(r > random_return + margin for r in returns)


def task_verdict(raw: Sequence[float], latent: Sequence[float],
                 random_return: float | None = None) -> TaskVerdict:
    """One task's verdict from the final returns of its runs on each input.

    "better" (or "worse") when the bootstrap interval of the difference of means lies above (or
    below) 0, the exact permutation test (:func:`permutation_p`) gives at most ``1 -
    CONFIDENCE``, and there are enough runs to separate the two at all (:func:`separable`);
    "not separable" otherwise.

    Example:
        >>> task_verdict([100.0, 120, 90, 110], [800.0, 820, 790, 810]).word
        'better'
        >>> task_verdict([100.0, 120], [800.0, 820]).word  # 2 runs a side cannot separate
        'not separable'
    """
    d = difference(raw, latent)
    can = separable(len(raw), len(latent))
    p = permutation_p(raw, latent)
    tested = can and p <= 1 - CONFIDENCE
    word = "not separable"
    if tested and d.low > 0:
        word = "better"
    elif tested and d.high < 0:
        word = "worse"
    return TaskVerdict(word, d, (len(raw), len(latent)), can, {
        "raw": learned(raw, random_return), "latent": learned(latent, random_return)}, p)


def iqm(scores: np.ndarray, axis: int = -1) -> np.ndarray:
    """The interquartile mean: the mean of the middle 50% of ``scores`` (25% cut off each end)."""
    return stats.trim_mean(scores, 0.25, axis=axis)


def mean(scores: np.ndarray, axis: int = -1) -> np.ndarray:
    """The plain mean of ``scores``."""
    return np.mean(scores, axis=axis)


def aggregate(scores: Mapping[str, Sequence[float]],
              statistic: Callable[..., np.ndarray] = iqm) -> Interval:
    """``statistic`` (:func:`iqm` or :func:`mean`) of every run of every task pooled, with a
    stratified bootstrap interval: each task's runs are resampled within that task.

    Args:
        scores: ``{task: normalised final score of each run}``.
        statistic: Reduces the pooled scores along ``axis``.
    """
    def pooled(*tasks: np.ndarray, axis: int = -1) -> np.ndarray:
        return statistic(np.concatenate(tasks, axis=-1), axis=-1)

    return _bootstrap(tuple(np.asarray(scores[t], float) for t in sorted(scores)), pooled)


def probability_of_improvement(raw: Mapping[str, Sequence[float]],
                               latent: Mapping[str, Sequence[float]]) -> Interval:
    """P(latent > raw): per task, the chance that a latent run ends above a raw run (ties count
    half; the Mann-Whitney U over the number of pairs), averaged over tasks, with a stratified
    bootstrap interval (runs resampled within each task and input).

    Example:
        >>> probability_of_improvement({"a": [1.0, 2.0]}, {"a": [3.0, 2.0]}).value
        0.875
    """
    tasks = sorted(raw)

    def chance(*samples: np.ndarray, axis: int = -1) -> np.ndarray:
        per_task = []
        for r, lat in zip(samples[::2], samples[1::2], strict=True):
            gt = (lat[..., :, None] > r[..., None, :]).mean(axis=(-2, -1))
            eq = (lat[..., :, None] == r[..., None, :]).mean(axis=(-2, -1))
            per_task.append(gt + eq / 2)
        return np.mean(per_task, axis=0)

    data = tuple(np.asarray(side[t], float) for t in tasks for side in (raw, latent))
    return _bootstrap(data, chance)


def profile(scores: Mapping[str, Sequence[float]], taus: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The performance profile: at each ``tau``, the fraction of runs (of every task, pooled) that
    end above ``tau``, with its stratified bootstrap band.

    Returns:
        ``(fraction, low, high)``, each of the shape of ``taus``.
    """
    fraction, low, high = [], [], []
    for tau in taus:
        def above(*tasks: np.ndarray, axis: int = -1, tau: float = float(tau)) -> np.ndarray:
            return np.mean(np.concatenate(tasks, axis=-1) > tau, axis=-1)

        band = _bootstrap(tuple(np.asarray(scores[t], float) for t in sorted(scores)), above)
        fraction.append(band.value)
        low.append(band.low)
        high.append(band.high)
    return np.array(fraction), np.array(low), np.array(high)


def plot_profiles(out: Path, profiles: Mapping[str, Mapping[str, Sequence[float]]],
                  title: str) -> None:
    """Writes the performance profiles of ``profiles`` (``{label: {task: scores}}``) as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    taus = np.linspace(0.0, 1.0, 51)
    fig, ax = plt.subplots(figsize=(6, 3.8))
    for label, scores in profiles.items():
        fraction, low, high = profile(scores, taus)
        line, = ax.plot(taus, fraction, label=label)
        ax.fill_between(taus, low, high, alpha=0.2, color=line.get_color())
    ax.set(title=title, xlabel="normalised final return tau (random actions 0, 1000 at 1)",
           ylabel="fraction of runs above tau", ylim=(-0.02, 1.02))
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=80)
    plt.close(fig)
