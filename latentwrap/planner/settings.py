"""The MPPI planner's settings: their checks, the memory a plan needs, and the named presets.

:func:`check_settings` checks every number and flag :class:`~latentwrap.planner.MPPIController`
takes; :func:`check_memory` refuses sizes whose planner state cannot fit where it would be
allocated, before any of it is; :data:`PRESETS` names settings by what they cost.

Example:
    >>> check_settings(**{**DEFAULTS, "temperature": 1e39})
    Traceback (most recent call last):
    ...
    ValueError: temperature must be at most 3.4028234663852886e+38 (float32's largest), got 1e+39
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import torch

from latentwrap.validation import FLOAT32_MAX, check_bool, check_float, check_int

__all__ = ["DEFAULTS", "MAX_MODEL_STEPS", "PRESETS", "UNGUIDED_PRESETS", "check_compute",
           "check_memory", "check_settings",
           "memory_estimate", "memory_limit", "preset_settings"]

#: The paper's settings (TCRL-dynamics): what MPPIController uses for what it is not given.
DEFAULTS: dict[str, Any] = {
    "horizon": 12, "population": 512, "elites": 64, "iterations": 6, "temperature": 0.5,
    "momentum": 0.1, "reuse": True, "gamma": 0.99, "min_std": 0.1, "max_std": 2.0,
    "exploration_noise": None, "policy_guidance": False, "noise_beta": 0.0, "keep_elites": 0.0,
    "policy_fraction": 0.05,
}

#: Named settings, cheapest last, each what it changes from :data:`DEFAULTS`:
#:
#: ============  =======  ==========  ======  ==========  ==========  ===========  ============
#: preset        horizon  population  elites  iterations  noise_beta  keep_elites  guidance
#: ============  =======  ==========  ======  ==========  ==========  ===========  ============
#: ``paper``     12       512         64      6           0 (white)   0            off
#: ``fast``      12       128         16      3           2           0.3          if stored
#: ``realtime``  6        16          4       1           2           0            16 policy
#:                                                                                 samples
#: (no actor)    12       32          4       2           2           0.3          off
#: ============  =======  ==========  ======  ==========  ==========  ===========  ============
#:
#: ``"policy_guidance": "auto"`` guides the plan when the checkpoint holds a DDPG actor and
#: critic. ``realtime`` has two sizes, one per kind of checkpoint: with an actor and critic, a
#: short plan with as many actor-proposed sequences as sampled ones and the critic's value at
#: the horizon (the value stands in for the steps not planned); without them (a ``--mode
#: dynamics`` checkpoint, or ``policy_guidance=False``), the full horizon with a small smooth
#: population refitted twice, the best elite kept from one iteration and plan to the next,
#: :data:`UNGUIDED_PRESETS`. Their latency and return per checkpoint, beside the
#: checkpoint's own actor: ``docs/planning.md`` (``benchmarks/mppi_pareto.py``).
PRESETS: dict[str, dict[str, Any]] = {
    "paper": {},
    "fast": {"population": 128, "elites": 16, "iterations": 3, "noise_beta": 2.0,
             "keep_elites": 0.3, "policy_guidance": "auto"},
    "realtime": {"horizon": 6, "population": 16, "elites": 4, "iterations": 1,
                 "noise_beta": 2.0, "keep_elites": 0.0, "policy_fraction": 1.0,
                 "policy_guidance": "auto"},
}

#: The sizes a preset takes instead of its own where the plan is not guided: a guided preset's
#: few samples lean on the actor's proposals and the critic's value, which an unguided plan
#: has to make up with a longer horizon and more samples.
UNGUIDED_PRESETS: dict[str, dict[str, Any]] = {
    "realtime": {"horizon": 12, "population": 32, "elites": 4, "iterations": 2,
                 "noise_beta": 2.0, "keep_elites": 0.3, "policy_guidance": False},
}


def preset_settings(preset: str, overrides: dict[str, Any], *, policy_stored: bool
                    ) -> dict[str, Any]:
    """The constructor arguments of ``preset`` with ``overrides``, for a checkpoint that holds a
    DDPG actor and critic or not (``policy_stored``), which ``"auto"`` guidance follows.

    A preset of :data:`UNGUIDED_PRESETS` whose plan ends up unguided (nothing stored, or
    ``policy_guidance=False`` among ``overrides``) takes its unguided sizes; ``overrides`` still
    replace them.

    Example:
        >>> s = preset_settings("realtime", {"seed": 0}, policy_stored=True)
        >>> s["horizon"], s["population"], s["policy_guidance"], s["seed"]
        (6, 16, True, 0)
        >>> s = preset_settings("realtime", {}, policy_stored=False)
        >>> s["horizon"], s["population"], s["policy_guidance"]
        (12, 32, False)
    """
    if not isinstance(preset, str) or preset not in PRESETS:
        raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {preset!r}")
    settings = {**DEFAULTS, **PRESETS[preset], **overrides}
    if isinstance(settings["policy_guidance"], str) and settings["policy_guidance"] == "auto":
        settings["policy_guidance"] = policy_stored
    if preset in UNGUIDED_PRESETS and settings["policy_guidance"] is False:
        settings = {**DEFAULTS, **UNGUIDED_PRESETS[preset], **overrides}
    return settings


#: The largest noise exponent: beyond it a sampled sequence is close to a constant.
MAX_NOISE_BETA = 4.0


def _check_range(name: str, value: Any, low: float, high: float, *, low_open: bool = False,
                 high_open: bool = False, why: str = "") -> float:
    """``value`` as a finite float in the interval, whose float32 value is finite too."""
    value = check_float(name, value)
    if abs(value) > FLOAT32_MAX:
        raise ValueError(f"{name} must be at most {FLOAT32_MAX} (float32's largest), got {value}")
    below = value <= low if low_open else value < low
    above = value >= high if high_open else value > high
    if below or above:
        interval = f"in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
        if high == math.inf:
            interval = f"> {low:g}" if low_open else f">= {low:g}"
        raise ValueError(f"{name} must be {interval}, got {value}{why}")
    return value


def check_settings(**values: Any) -> dict[str, Any]:
    """Checks the planner's settings (the keys of :data:`DEFAULTS`, all given).

    Returns:
        The same keys, each converted to a plain ``int``/``float``/``bool`` (or ``None``).

    Raises:
        TypeError: For a setting of the wrong type (a float for an int, an int for a flag...).
        ValueError: For a setting out of its range, non-finite, or finite but overflowing
            float32 where the planner computes with it; for sizes whose plan would take more
            than :data:`MAX_MODEL_STEPS` model steps (:func:`check_compute`).
    """
    out: dict[str, Any] = {}
    for name in ("horizon", "population", "elites", "iterations"):
        out[name] = check_int(name, values[name], minimum=1)
    check_compute(out["population"], out["horizon"], out["iterations"])
    if out["elites"] > out["population"]:
        raise ValueError(
            f"elites must be <= population, got elites={out['elites']} > "
            f"population={out['population']}; lower elites or raise population"
        )
    inf = math.inf
    out["temperature"] = _check_range("temperature", values["temperature"], 0.0, inf,
                                      low_open=True)
    out["momentum"] = _check_range("momentum", values["momentum"], 0.0, 1.0, high_open=True,
                                   why="; 1 would never move the mean")
    out["gamma"] = _check_range("gamma", values["gamma"], 0.0, 1.0, low_open=True)
    out["min_std"] = _check_range("min_std", values["min_std"], 0.0, inf)
    out["max_std"] = _check_range("max_std", values["max_std"], 0.0, inf, low_open=True,
                                  why="; with 0 every sample would be the mean")
    if out["min_std"] > out["max_std"]:
        raise ValueError(f"min_std must be <= max_std, got min_std={out['min_std']} > "
                         f"max_std={out['max_std']}")
    noise = values["exploration_noise"]
    if noise is not None:
        noise = _check_range("exploration_noise", noise, 0.0, inf,
                             why="; pass None to use the plan's final std")
    out["exploration_noise"] = noise
    out["noise_beta"] = _check_range("noise_beta", values["noise_beta"], 0.0, MAX_NOISE_BETA,
                                     why=" (0 is white noise, 2 the usual coloured noise)")
    out["keep_elites"] = _check_range("keep_elites", values["keep_elites"], 0.0, 1.0,
                                      why=" (the fraction of the elites kept)")
    out["policy_fraction"] = _check_range("policy_fraction", values["policy_fraction"], 0.0, 1.0,
                                          low_open=True)
    for name in ("reuse", "policy_guidance"):
        out[name] = check_bool(name, values[name])
    kept = round(out["keep_elites"] * out["elites"])
    if kept >= out["population"]:
        raise ValueError(
            f"keep_elites={out['keep_elites']} keeps {kept} of {out['elites']} elites, which "
            f"leaves no fresh sample in a population of {out['population']}; lower keep_elites "
            "or raise population"
        )
    return out


def _widths(net: torch.nn.Module) -> list[int]:
    return [m.out_features for m in net.modules() if isinstance(m, torch.nn.Linear)]


def memory_estimate(n: int, rows: int, horizon: int, action_dim: int, model: Any, *,
                    population: int, coloured: bool, guided: bool) -> int:
    """Bytes the planner's state and one rollout need for ``n`` envs, float32.

    ``rows`` sequences per env are rolled out (``population`` of them sampled from noise); per
    row the rollout holds the ``(z, a)`` input, the latent, every hidden layer of the dynamics and
    reward heads and a scratch buffer as wide as the widest, per env and step the sequences
    themselves (sampled, noise, coloured noise's spectrum). A lower bound of what a plan needs.
    """
    latent = model.latent_dim
    hidden = _widths(model.dynamics)[:-1] + _widths(model.reward_head)[:-1]
    widest = max(hidden, default=latent)
    per_row = 2 * latent + action_dim + 2 + sum(hidden) + widest
    if guided:  # the critic's pass over the last latents, about two hidden layers wide
        per_row += latent + 2 * widest
    sequences = (rows + population * (4 if coloured else 1)) * horizon * action_dim
    return 4 * n * (rows * per_row + sequences)


def memory_limit(device: torch.device) -> tuple[int, str]:
    """Bytes free for the planner on ``device``, and what that figure is, for the message."""
    if device.type == "cuda":
        free, _ = torch.cuda.mem_get_info(device)
        return int(free), f"{device} has free"
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024, "this machine has available"
    except OSError:
        pass
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"), "this machine has"
    except (ValueError, OSError, AttributeError):
        return 2**63 - 1, "(unknown)"


def check_memory(n: int, rows: int, horizon: int, action_dim: int, model: Any, *,
                 population: int, coloured: bool, guided: bool, device: torch.device) -> None:
    """Raises ``ValueError`` when :func:`memory_estimate` exceeds :func:`memory_limit`."""
    need = memory_estimate(n, rows, horizon, action_dim, model, population=population,
                           coloured=coloured, guided=guided)
    limit, where = memory_limit(device)
    if need > limit:
        raise ValueError(
            f"planning {n} env(s) x {rows} sequences (population {population}) x horizon "
            f"{horizon} through a latent of {model.latent_dim} needs about {need / 2**30:.2f} GiB, "
            f"more than the {limit / 2**30:.2f} GiB {where}; lower population or horizon, or "
            "plan fewer envs at once"
        )


#: The most latent-model steps one plan may take per env: 2,700 times the paper setting's
#: 36,864 (512 sequences x 12 steps x 6 iterations), minutes per action on a CPU.
MAX_MODEL_STEPS = 10**8


def check_compute(rows: int, horizon: int, iterations: int) -> None:
    """Raises ``ValueError`` when one plan would take more than :data:`MAX_MODEL_STEPS` model
    steps (``rows`` sampled sequences x ``horizon`` x ``iterations``; policy samples add at most
    as many again), naming the largest factor: such a plan never returns in any useful time.

    Example:
        >>> check_compute(512, 12, 10**9)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: iterations=1000000000 makes every plan 6.1e+12 model steps ... lower iterations
    """
    steps = rows * horizon * iterations
    if steps > MAX_MODEL_STEPS:
        name, value = max((("population", rows), ("horizon", horizon),
                           ("iterations", iterations)), key=lambda kv: kv[1])
        raise ValueError(
            f"{name}={value} makes every plan {steps:.2g} model steps ({rows} sequences x "
            f"horizon {horizon} x {iterations} iterations; the paper setting takes 36,864), "
            f"more than the {MAX_MODEL_STEPS:.0e} allowed; lower {name}"
        )
