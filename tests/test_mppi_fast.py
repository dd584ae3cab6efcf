"""Tests for the planner's cheaper options (controller and sampling): coloured noise, the elite
memory, the policy-sample fraction, the presets, the settings' checks and the memory estimate."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch

from latentwrap.checkpoint.format import Checkpoint, load_checkpoint, save_checkpoint
from latentwrap.envs.make import make_env_from_checkpoint
from latentwrap.model import WorldModel
from latentwrap.planner import settings as planner_settings
from latentwrap.planner.controller import MPPIController
from latentwrap.planner.sampling import coloured_noise
from latentwrap.planner.settings import UNGUIDED_PRESETS
from latentwrap.policy import Actor, Critic

SMALL = {"horizon": 6, "population": 32, "elites": 8, "iterations": 3}


@pytest.fixture
def pendulum_ckpt(tmp_path) -> Checkpoint:
    env = gym.make("Pendulum-v1")
    torch.manual_seed(1)
    model = WorldModel((3,), 1, latent_dim=8, hidden_dims=(16, 16))
    path = save_checkpoint(tmp_path / "ckpt", model, observation_space=env.observation_space,
                           action_space=env.action_space)
    return load_checkpoint(path)


def lag1(x: torch.Tensor) -> float:
    """Lag-1 autocorrelation along the horizon of ``(..., H, A)`` zero-mean samples."""
    return float((x[..., 1:, :] * x[..., :-1, :]).mean() / x.square().mean())


def record_rollouts(planner: MPPIController) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Records ``(actions, returns)`` of every population the planner scores."""
    seen: list[tuple[torch.Tensor, torch.Tensor]] = []
    original = planner._returns

    def returns(z0, actions):
        out = original(z0, actions)
        seen.append((actions.clone(), out.clone()))
        return out

    planner._returns = returns
    return seen


# Coloured noise.


def test_coloured_noise_correlates_in_time_more_as_beta_rises_at_unit_variance() -> None:
    lags, low_over_high = [], []
    for beta in (0.0, 1.0, 2.0, 3.0):
        noise = coloured_noise((8192, 12, 2), beta, torch.Generator().manual_seed(0))
        assert noise.shape == (8192, 12, 2) and noise.dtype == torch.float32
        # every step keeps variance 1, so std keeps its meaning
        assert torch.allclose(noise.var(dim=(0, 2)), torch.ones(12), atol=0.06)
        lags.append(lag1(noise))
        power = torch.fft.rfft(noise, dim=1).abs().square().mean(dim=(0, 2))
        low_over_high.append(float(power[1] / power[-1]))
    assert abs(lags[0]) < 0.03  # white
    assert lags[0] + 0.3 < lags[1] < lags[2] - 0.15 < lags[3] - 0.2
    assert low_over_high[0] == pytest.approx(1.0, abs=0.15)  # a flat spectrum
    assert all(a * 3 < b for a, b in zip(low_over_high[:-1], low_over_high[1:], strict=True))


def test_white_noise_is_exactly_what_torch_randn_draws() -> None:
    got = coloured_noise((4, 12, 3), 0.0, torch.Generator().manual_seed(7))
    want = torch.randn((4, 12, 3), generator=torch.Generator().manual_seed(7))
    assert torch.equal(got, want)
    out = torch.empty(4, 12, 3)
    coloured_noise((4, 12, 3), 2.0, torch.Generator().manual_seed(7), out=out)
    assert not torch.equal(out, want) and torch.isfinite(out).all()


def test_default_noise_beta_plans_white_noise_and_beta_two_plans_smooth_sequences(
        pendulum_ckpt) -> None:
    obs = np.zeros(3, np.float32)
    default = MPPIController(pendulum_ckpt, **SMALL, seed=3)
    white = MPPIController(pendulum_ckpt, **SMALL, noise_beta=0.0, seed=3)
    assert all(np.array_equal(default.act(obs), white.act(obs)) for _ in range(3))

    def first_population(beta: float) -> torch.Tensor:
        planner = MPPIController(pendulum_ckpt, horizon=12, population=512, elites=8,
                                 iterations=1, max_std=0.2, noise_beta=beta, seed=0)
        seen = record_rollouts(planner)
        planner.act(obs)
        return seen[0][0]  # the first plan's mean is 0: these are std * noise, barely clamped

    assert lag1(first_population(0.0)) < 0.05 < 0.6 < lag1(first_population(2.0))


# Elite memory.


def test_kept_elites_return_in_the_next_iteration_and_shifted_in_the_next_plan(
        pendulum_ckpt) -> None:
    planner = MPPIController(pendulum_ckpt, **SMALL, keep_elites=0.5, seed=0)
    kept, pop, h = 4, SMALL["population"], SMALL["horizon"]
    seen = record_rollouts(planner)
    obs = np.zeros(3, np.float32)
    planner.act(obs)
    assert len(seen) == SMALL["iterations"]
    for (actions, returns), (after, _) in zip(seen[:-1], seen[1:], strict=True):
        best = actions[0, returns[0].topk(kept).indices]
        assert torch.equal(after[0, pop - kept:pop], best)  # best first, over the last samples
    best_per_iteration = [float(r.max()) for _, r in seen]
    assert best_per_iteration == sorted(best_per_iteration)  # a kept elite is never lost
    last_actions, last_returns = seen[-1]
    elites = last_actions[0, last_returns[0].topk(kept).indices]
    planner.act(obs)
    first = seen[SMALL["iterations"]][0][0, pop - kept:pop]
    assert torch.equal(first[:, : h - 1], elites[:, 1:])  # shifted one step ahead
    assert not torch.equal(first[:, h - 1], elites[:, h - 1])  # the last step freshly drawn
    planner.reset()
    planner.act(obs)
    fresh = seen[2 * SMALL["iterations"]][0][0, pop - kept:pop, : h - 1]
    newest = seen[2 * SMALL["iterations"] - 1]
    assert not torch.equal(fresh, newest[0][0, newest[1][0].topk(kept).indices][:, 1:])


def test_no_reuse_keeps_elites_within_a_plan_only(pendulum_ckpt) -> None:
    planner = MPPIController(pendulum_ckpt, **SMALL, keep_elites=0.5, reuse=False, seed=0)
    seen = record_rollouts(planner)
    obs = np.zeros(3, np.float32)
    planner.act(obs)
    planner.act(obs)
    actions, returns = seen[SMALL["iterations"] - 1]
    pop = SMALL["population"]
    elites = actions[0, returns[0].topk(4).indices]
    assert not torch.equal(seen[SMALL["iterations"]][0][0, pop - 4:pop, :-1], elites[:, 1:])
    second = seen[SMALL["iterations"] + 1][0][0, pop - 4:pop]
    first_of_plan = seen[SMALL["iterations"]]
    assert torch.equal(second, first_of_plan[0][0, first_of_plan[1][0].topk(4).indices])


def test_zero_keep_elites_plans_exactly_as_before(pendulum_ckpt) -> None:
    obs = np.random.default_rng(0).standard_normal((2, 3)).astype(np.float32)
    a = MPPIController(pendulum_ckpt, **SMALL, seed=5)
    b = MPPIController(pendulum_ckpt, **SMALL, keep_elites=0.0, seed=5)
    for _ in range(3):
        assert np.array_equal(a.act(obs), b.act(obs))
    assert np.array_equal(a.plan_mean, b.plan_mean)


# Policy samples and presets.


def with_policy(ckpt: Checkpoint, tmp_path) -> Checkpoint:
    latent, action = ckpt.model.latent_dim, ckpt.model.action_dim
    tensors = {f"actor.{k}": v for k, v in Actor(latent, action, 16).state_dict().items()}
    tensors |= {f"critic.{k}": v for k, v in Critic(latent, action, 16).state_dict().items()}
    env = gym.make("Pendulum-v1")
    path = save_checkpoint(tmp_path / "ddpg", ckpt.model, observation_space=env.observation_space,
                           action_space=env.action_space, tensors=tensors)
    return load_checkpoint(path)


def test_policy_fraction_sets_how_many_sequences_the_actor_proposes(pendulum_ckpt,
                                                                     tmp_path) -> None:
    ddpg = with_policy(pendulum_ckpt, tmp_path)
    sizes = {"horizon": 3, "population": 40, "elites": 4, "iterations": 1}
    assert MPPIController(ddpg, **sizes, policy_guidance=True).num_policy_samples == 2  # 5%
    quarter = MPPIController(ddpg, **sizes, policy_guidance=True, policy_fraction=0.25, seed=0)
    assert quarter.num_policy_samples == 10
    seen = record_rollouts(quarter)
    quarter.act(np.zeros(3, np.float32))
    assert seen[0][0].shape == (1, 50, 3, 1)
    assert MPPIController(ddpg, **sizes, policy_fraction=0.25).num_policy_samples == 0


def test_presets_set_their_sizes_and_guide_only_where_the_checkpoint_has_a_policy(
        pendulum_ckpt, tmp_path) -> None:
    paper = MPPIController.from_preset(pendulum_ckpt, "paper", seed=0)
    assert (paper.population, paper.elites, paper.iterations, paper.horizon) == (512, 64, 6, 12)
    assert paper.noise_beta == 0.0 and paper.keep_elites == 0.0 and not paper.policy_guidance
    fast = MPPIController.from_preset(pendulum_ckpt, "fast")
    assert (fast.population, fast.iterations, fast.noise_beta) == (128, 3, 2.0)
    assert not fast.policy_guidance  # no actor stored
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # guided as it is sized: no warning
        realtime = MPPIController.from_preset(with_policy(pendulum_ckpt, tmp_path), "realtime",
                                              seed=0)
    assert (realtime.horizon, realtime.population, realtime.elites, realtime.iterations) == (
        6, 16, 4, 1)
    assert realtime.policy_guidance and realtime.num_policy_samples == 16
    assert realtime._memory.count == 0
    assert realtime.act(np.zeros(3, np.float32)).shape == (1,)
    # without an actor and critic, realtime takes its unguided sizes, without a warning
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        unguided = MPPIController.from_preset(pendulum_ckpt, "realtime", seed=0)
    sizes = UNGUIDED_PRESETS["realtime"]
    assert (unguided.horizon, unguided.population, unguided.elites, unguided.iterations) == (
        sizes["horizon"], sizes["population"], sizes["elites"], sizes["iterations"])
    assert not unguided.policy_guidance and unguided.num_policy_samples == 0
    assert unguided.noise_beta == sizes["noise_beta"]
    assert unguided.act(np.zeros(3, np.float32)).shape == (1,)
    # so does a checkpoint with a policy when guidance is turned off; overrides still win
    off = MPPIController.from_preset(with_policy(pendulum_ckpt, tmp_path / "off"), "realtime",
                                     policy_guidance=False, population=48)
    assert (off.horizon, off.population, off.policy_guidance) == (sizes["horizon"], 48, False)
    with pytest.raises(ValueError, match=r"preset must be one of \['fast', 'paper', 'realtime'\]"):
        MPPIController.from_preset(pendulum_ckpt, "turbo")
    with pytest.raises(TypeError, match="ckpt must be a checkpoint path"):
        MPPIController.from_preset(3, "fast")


# Bad settings.


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"temperature": 1e39}, ValueError, r"temperature must be at most 3\.4\d*e\+38"),
        ({"temperature": math.inf}, ValueError, "temperature must be finite"),
        ({"max_std": 0.0, "min_std": 0.0}, ValueError, r"max_std must be > 0.*mean"),
        ({"max_std": 1e39}, ValueError, "max_std must be at most"),
        ({"min_std": math.nan}, ValueError, "min_std must be finite"),
        ({"momentum": math.inf}, ValueError, "momentum must be finite"),
        ({"exploration_noise": 1e39}, ValueError, "exploration_noise must be at most"),
        ({"noise_beta": -1.0}, ValueError, r"noise_beta must be in \[0, 4\]"),
        ({"noise_beta": 4.5}, ValueError, r"noise_beta must be in \[0, 4\].*white"),
        ({"noise_beta": math.nan}, ValueError, "noise_beta must be finite"),
        ({"noise_beta": "2"}, TypeError, "noise_beta must be a number"),
        ({"keep_elites": 1.5}, ValueError, r"keep_elites must be in \[0, 1\]"),
        ({"keep_elites": -0.1}, ValueError, r"keep_elites must be in \[0, 1\]"),
        ({"population": 4, "elites": 4, "keep_elites": 1.0}, ValueError,
         "leaves no fresh sample in a population of 4; lower keep_elites"),
        ({"policy_fraction": 0.0}, ValueError, r"policy_fraction must be in \(0, 1\]"),
        ({"reuse": "yes"}, TypeError, r"reuse must be .*True or False.*got str 'yes'"),
        ({"reuse": 1}, TypeError, r"reuse must be .*True or False.*got int"),
        ({"policy_guidance": None}, TypeError, r"policy_guidance must be .*True or False"),
    ],
)
def test_bad_settings_are_refused_at_construction(pendulum_ckpt, kwargs, error, match) -> None:
    with pytest.raises(error, match=match):
        MPPIController(pendulum_ckpt, **kwargs)


def test_the_largest_float32_temperature_plans_without_an_invalid_distribution(
        pendulum_ckpt) -> None:
    planner = MPPIController(pendulum_ckpt, **SMALL, temperature=3e38, seed=0)
    action = planner.act(np.zeros(3, np.float32))
    assert np.isfinite(action).all()


def test_deterministic_must_be_a_bool(pendulum_ckpt) -> None:
    planner = MPPIController(pendulum_ckpt, **SMALL, seed=0)
    with pytest.raises(TypeError, match=r"deterministic must be .*True or False.*got str"):
        planner.act(np.zeros(3, np.float32), deterministic="no")
    assert planner.act(np.zeros(3, np.float32), deterministic=np.bool_(True)).shape == (1,)


# Memory.


def test_sizes_that_cannot_fit_are_refused_with_the_estimate_and_the_limit(
        pendulum_ckpt, monkeypatch) -> None:
    # sizes within the compute limit whose state exceeds the memory there is (1 MiB here)
    monkeypatch.setattr(planner_settings, "memory_limit",
                        lambda device: (2**20, "this machine has"))
    with pytest.raises(ValueError, match=(r"planning 1 env\(s\) x 100000 sequences "
                                          r"\(population 100000\) x horizon 12 through a "
                                          r"latent of 8 needs about [0-9.]+ GiB, more than the "
                                          r"[0-9.]+ GiB this machine has.*lower population")):
        MPPIController(pendulum_ckpt, population=10**5, elites=4, iterations=1)


def test_a_batch_too_large_for_the_limit_is_refused_before_planning(pendulum_ckpt,
                                                                    monkeypatch) -> None:
    planner = MPPIController(pendulum_ckpt, **SMALL, seed=0)
    one = planner_settings.memory_estimate(1, 32, 6, 1, planner.model, population=32,
                                           coloured=False, guided=False)
    assert planner_settings.memory_estimate(
        10, 32, 6, 1, planner.model, population=32, coloured=False, guided=False) == 10 * one
    monkeypatch.setattr(planner_settings, "memory_limit", lambda device: (50 * one, "test has"))
    assert planner.act(np.zeros((50, 3), np.float32)).shape == (50, 1)
    with pytest.raises(ValueError, match=r"planning 51 env\(s\) x 32 .* the 0.00 GiB test has"):
        planner.act(np.zeros((51, 3), np.float32))


def test_observation_errors_name_the_controller(pendulum_ckpt) -> None:
    planner = MPPIController(pendulum_ckpt, **SMALL, seed=0)
    with pytest.raises(TypeError, match="MPPIController: observation has dtype complex128"):
        planner.act(np.zeros(3, complex))
    with pytest.raises(ValueError, match="MPPIController: observation contains NaN"):
        planner.act(np.array([0.0, math.nan, 0.0], np.float32))


def test_a_nan_observation_is_refused_with_a_fix_the_planner_has() -> None:
    planner = MPPIController.from_preset("cartpole-swingup", "realtime", seed=0)
    obs, _ = make_env_from_checkpoint("cartpole-swingup").reset(seed=0)
    obs = {k: np.array(v, dtype=np.float64) for k, v in obs.items()}
    obs["position"][0] = np.nan
    with pytest.raises(ValueError, match="MPPIController: observation entry 'position'") as info:
        planner.act(obs)
    assert "check_finite" not in str(info.value)  # the planner has no such switch


def test_sizes_whose_plan_never_returns_are_refused_up_front(pendulum_ckpt) -> None:
    # before anything of their size is allocated (a horizon of 10**12 was a bare MemoryError,
    # 10**9 iterations an act that never returned), by their cost, naming the largest factor
    for sizes, named in (({"horizon": 10**12}, "horizon=1000000000000"),
                         ({"iterations": 10**9}, "iterations=1000000000"),
                         ({"horizon": 5000, "population": 10, "elites": 4, "iterations": 3000},
                          "horizon=5000")):
        with pytest.raises(ValueError, match=rf"{named} makes every plan .* model steps .* "
                                             rf"lower {named.split('=')[0]}"):
            MPPIController(pendulum_ckpt, **sizes)
    # the limit is the product, not any one factor: a long horizon of few samples plans
    planner = MPPIController(pendulum_ckpt, horizon=2000, population=8, elites=2, iterations=1,
                             seed=0)
    assert planner.act(np.zeros(3, np.float32)).shape == (1,)
