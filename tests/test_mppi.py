"""Tests for the MPPI controller: bounds, seeding, warm start, batching, SB3, refit, errors, NaN."""

from __future__ import annotations

import copy
import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from latentwrap.checkpoint.format import Checkpoint, load_checkpoint, save_checkpoint
from latentwrap.layers import elu_ as _elu_
from latentwrap.model import WorldModel
from latentwrap.planner.controller import MPPIController, _refit
from latentwrap.planner.rollout import BufferedRollout as _BufferedRollout

SMALL = {"horizon": 3, "population": 32, "elites": 4, "iterations": 2}
GOAL = 1.0


class PointMass(gym.Env):
    """1-D point mass: ``x' = x + 0.1 a`` with ``a`` in ``[-2, 2]``, reward ``-|x' - goal|``."""

    def __init__(self, length: int = 30) -> None:
        self.observation_space = gym.spaces.Box(-10.0, 10.0, (1,), np.float32)
        self.action_space = gym.spaces.Box(-2.0, 2.0, (1,), np.float32)
        self.length = length

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.x = float(self.np_random.uniform(-1.5, -0.5))
        self.t = 0
        return np.array([self.x], np.float32), {}

    def step(self, action):
        self.x += 0.1 * float(np.clip(action, -2.0, 2.0)[0])
        self.t += 1
        reward = -abs(self.x - GOAL)
        return np.array([self.x], np.float32), reward, False, self.t >= self.length, {}


def _set(linear: torch.nn.Linear, weight: list, bias: list) -> None:
    with torch.no_grad():
        linear.weight.copy_(torch.tensor(weight, dtype=torch.float32))
        linear.bias.copy_(torch.tensor(bias, dtype=torch.float32))


def point_mass_model() -> WorldModel:
    """The exact PointMass model, by hand: z = x, z' = z + 0.2 a, r = -|z + 0.2 a - goal|.

    ``a`` is the normalised action (the env's is ``2 a``). ELU is the identity on positive inputs,
    so offsets of 10 keep the linear parts exact; ``|u|`` is ``(elu(k u) + elu(-k u)) / k`` up to
    ``1 / k``.
    """
    model = WorldModel((1,), 1, latent_dim=1, hidden_dims=(2, 2))
    enc, dyn, rew = model.encoder, model.dynamics, model.reward_head
    eye = [[1.0, 0.0], [0.0, 1.0]]
    _set(enc[0], [[1.0], [0.0]], [10.0, 0.0])
    _set(enc[2], eye, [0.0, 0.0])
    _set(enc[4], [[1.0, 0.0]], [-10.0])
    _set(dyn[0], [[1.0, 0.2], [0.0, 0.0]], [10.0, 0.0])
    _set(dyn[2], eye, [0.0, 0.0])
    _set(dyn[4], [[1.0, 0.0]], [-10.0])
    k = 100.0
    _set(rew[0], [[k, 0.2 * k], [-k, -0.2 * k]], [-k * GOAL, k * GOAL])
    _set(rew[2], eye, [2.0, 2.0])
    _set(rew[4], [[-1.0 / k, -1.0 / k]], [4.0 / k])
    return model


def linear_reward_model(obs_dim: int, slope: float, action_dim: int = 1) -> WorldModel:
    """Random encoder/dynamics; reward ``slope * a_0`` whatever the latent."""
    torch.manual_seed(0)
    model = WorldModel((obs_dim,), action_dim, latent_dim=4, hidden_dims=(8, 8))
    rew = model.reward_head
    za = model.latent_dim + action_dim
    w0 = torch.zeros(8, za)
    w0[0, model.latent_dim] = 1.0
    b0 = torch.zeros(8)
    b0[0] = 2.0  # a + 2 > 0: ELU is the identity there
    w1 = torch.zeros(8, 8)
    w1[0, 0] = 1.0
    w2 = torch.zeros(1, 8)
    w2[0, 0] = slope
    _set(rew[0], w0.tolist(), b0.tolist())
    _set(rew[2], w1.tolist(), [0.0] * 8)
    _set(rew[4], w2.tolist(), [-2.0 * slope])
    return model


def save(tmp_path, model: WorldModel, env: gym.Env, **kwargs) -> Checkpoint:
    path = save_checkpoint(tmp_path / "ckpt", model, observation_space=env.observation_space,
                           action_space=env.action_space, **kwargs)
    return load_checkpoint(path)


@pytest.fixture
def pendulum():
    env = gym.make("Pendulum-v1")
    yield env
    env.close()


@pytest.fixture
def pendulum_ckpt(tmp_path, pendulum):
    torch.manual_seed(1)
    model = WorldModel((3,), 1, latent_dim=8, hidden_dims=(16, 16))
    return save(tmp_path, model, pendulum, env_id="Pendulum-v1")


def run_episode(env: gym.Env, policy, seed: int) -> float:
    obs, _ = env.reset(seed=seed)
    total, done = 0.0, False
    while not done:
        obs, reward, terminated, truncated, _ = env.step(policy(obs))
        total += float(reward)
        done = terminated or truncated
    return total


# Acting.


def test_acts_inside_env_bounds_and_rescales(tmp_path, pendulum):
    ckpt = save(tmp_path, linear_reward_model(3, slope=1.0), pendulum)
    planner = MPPIController(ckpt, **SMALL, seed=0)
    obs, _ = pendulum.reset(seed=0)
    actions = []
    for _ in range(5):
        action = planner.act(obs, deterministic=False)
        assert action.shape == (1,) and action.dtype == np.float32
        assert pendulum.action_space.contains(action)
        actions.append(action[0])
        obs, *_ = pendulum.step(action)
    # Reward favours +1 (normalised), i.e. +2 in Pendulum's own bounds.
    assert np.mean(actions) > 1.5


def test_random_model_actions_in_bounds(pendulum_ckpt, pendulum):
    planner = MPPIController(pendulum_ckpt, **SMALL, seed=0)
    obs, _ = pendulum.reset(seed=0)
    for deterministic in (True, False, True):
        action = planner.act(obs, deterministic=deterministic)
        assert np.all(action >= -2.0) and np.all(action <= 2.0)


def test_same_seed_same_actions(pendulum_ckpt, pendulum):
    def actions(seed: int) -> list[np.ndarray]:
        planner = MPPIController(pendulum_ckpt, **SMALL, seed=seed)
        obs, _ = pendulum.reset(seed=0)
        out = []
        for i in range(4):
            out.append(planner.act(obs, deterministic=i % 2 == 0))
            obs, *_ = pendulum.step(out[-1])
        return out

    first, again, other = actions(3), actions(3), actions(4)
    assert all(np.array_equal(a, b) for a, b in zip(first, again, strict=True))
    assert not all(np.array_equal(a, b) for a, b in zip(first, other, strict=True))


def test_fast_elu_matches_torch_elu() -> None:
    x = torch.cat([torch.linspace(-30, 30, 20_000), torch.randn(4_000) * 1e-3,
                   torch.tensor([0.0, -0.0, math.inf, -math.inf, math.nan])]).reshape(-1, 5)
    want = torch.nn.functional.elu(x)
    got = x.clone()
    _elu_(got, torch.empty_like(got))
    finite = torch.isfinite(want)
    assert torch.allclose(got[finite], want[finite], rtol=0, atol=1e-7)
    assert torch.equal(torch.isnan(got), torch.isnan(want))
    assert torch.equal(got[~finite & ~torch.isnan(want)], want[~finite & ~torch.isnan(want)])
    assert got.flatten()[-3:-1].tolist() == [math.inf, -1.0]


@pytest.mark.parametrize("last_latent", [False, True])
def test_buffered_rollout_matches_model_step(pendulum_ckpt, last_latent: bool) -> None:
    """The planner's in-place rollout computes what ``model.step`` computes, to float32
    rounding (its ELU is evaluated through ``exp``)."""
    model = pendulum_ckpt.model
    gen = torch.Generator().manual_seed(0)
    z0 = torch.randn(2, model.latent_dim, generator=gen)
    actions = torch.rand(2, 16, 4, model.action_dim, generator=gen) * 2 - 1
    discounts = [0.99 ** t for t in range(4)]
    with torch.no_grad():
        returns, z_last = _BufferedRollout(model)(z0, actions, discounts, last_latent)
        z = z0.repeat_interleave(16, dim=0)
        flat = actions.view(32, 4, -1)
        want = torch.zeros(32)
        for t in range(4):
            z, r = model.step(z, flat[:, t])
            want += discounts[t] * r
    assert torch.allclose(returns, want, rtol=1e-5, atol=1e-5)
    assert (z_last is not None) == last_latent
    if last_latent:
        assert torch.allclose(z_last, z, rtol=1e-5, atol=1e-5)


def test_a_model_with_its_own_step_is_planned_through_it(pendulum_ckpt, pendulum):
    """A model with its own ``step`` takes the model.step path, and plans what the fast path
    plans."""
    calls = []

    class OwnStep(WorldModel):
        def step(self, z, a):
            calls.append(z.shape[0])
            return super().step(z, a)

    model = OwnStep(**pendulum_ckpt.model.config())
    model.load_state_dict(pendulum_ckpt.model.state_dict())
    other = Checkpoint(model=model, config=pendulum_ckpt.config)
    obs, _ = pendulum.reset(seed=0)
    fast = MPPIController(pendulum_ckpt, **SMALL, seed=5)
    plain = MPPIController(other, **SMALL, seed=5)
    for _ in range(3):
        assert np.allclose(fast.act(obs), plain.act(obs), atol=1e-4)
    assert calls and set(calls) == {SMALL["population"]}
    assert np.allclose(fast.plan_mean, plain.plan_mean, atol=1e-4)


# Warm start.


def spy_start(planner: MPPIController) -> list[torch.Tensor]:
    """Records the mean every plan starts from."""
    seen: list[torch.Tensor] = []
    original = planner._start_plan

    def start() -> None:
        original()
        seen.append(planner._mean.clone())

    planner._start_plan = start
    return seen


def test_warm_start_is_shifted_and_cleared_by_reset(pendulum_ckpt, pendulum):
    planner = MPPIController(pendulum_ckpt, horizon=4, population=32, elites=4, iterations=2,
                             seed=0)
    seen = spy_start(planner)
    obs, _ = pendulum.reset(seed=0)
    planner.act(obs)
    assert torch.equal(seen[-1], torch.zeros(1, 4, 1))  # first step: mean 0
    previous = torch.as_tensor(planner.plan_mean)
    assert previous.abs().sum() > 0
    planner.act(obs)
    assert torch.equal(seen[-1][:, :-1], previous[:, 1:])
    assert torch.equal(seen[-1][:, -1], torch.zeros(1, 1))
    planner.reset()
    planner.act(obs)
    assert torch.equal(seen[-1], torch.zeros(1, 4, 1))


def test_no_reuse_starts_from_zero(pendulum_ckpt, pendulum):
    planner = MPPIController(pendulum_ckpt, **SMALL, reuse=False, seed=0)
    seen = spy_start(planner)
    obs, _ = pendulum.reset(seed=0)
    for _ in range(2):
        planner.act(obs)
    assert all(torch.equal(m, torch.zeros_like(m)) for m in seen)


def test_predict_clears_each_env_at_its_episode_start(pendulum_ckpt):
    planner = MPPIController(pendulum_ckpt, **SMALL, seed=0)
    seen = spy_start(planner)
    obs = np.random.default_rng(0).standard_normal((3, 3)).astype(np.float32)
    actions, state = planner.predict(obs, episode_start=np.ones(3, bool))
    assert actions.shape == (3, 1) and state is None
    assert torch.equal(seen[-1], torch.zeros(3, 3, 1))
    previous = torch.as_tensor(planner.plan_mean)
    assert previous.shape == (3, 3, 1)
    planner.predict(obs, episode_start=np.array([False, True, False]))
    start = seen[-1]
    for env in (0, 2):
        assert torch.equal(start[env, :-1], previous[env, 1:])
    assert torch.equal(start[1], torch.zeros(3, 1))
    planner.reset()  # the state of a new batch size can be reset outside a plan
    planner.predict(obs)
    assert torch.equal(seen[-1], torch.zeros(3, 3, 1))


# Batching.


def test_batched_planning_matches_per_env_shapes(tmp_path, pendulum):
    ckpt = save(tmp_path, linear_reward_model(3, slope=1.0), pendulum)
    obs = np.random.default_rng(0).standard_normal((4, 3)).astype(np.float32)
    batched = MPPIController(ckpt, **SMALL, seed=0)
    single = MPPIController(ckpt, **SMALL, seed=0)
    out = batched.act(obs)
    per_env = np.stack([single.act(o) for o in obs])
    assert out.shape == per_env.shape == (4, 1)
    assert batched.plan_mean.shape == (4, 3, 1) and single.plan_mean.shape == (1, 3, 1)
    # Both find the rewarded action for every env.
    assert np.all(out > 1.0) and np.all(per_env > 1.0)
    # A single observation after a batch re-plans from scratch for the one env.
    assert batched.act(obs[0]).shape == (1,)


def test_dict_observations_single_and_batched(tmp_path):
    space = gym.spaces.Dict({"vel": gym.spaces.Box(-1, 1, ()), "pos": gym.spaces.Box(-1, 1, (2,))})
    env = gym.make("Pendulum-v1")
    model = linear_reward_model(3, slope=-1.0)
    path = save_checkpoint(tmp_path / "d", model, observation_space=space,
                           action_space=env.action_space)
    planner = MPPIController(path, **SMALL, seed=0)
    one = {"pos": np.zeros(2, np.float32), "vel": np.float32(0.5)}
    assert planner.act(one).shape == (1,)
    batch = {"pos": np.zeros((5, 2), np.float32), "vel": np.zeros(5, np.float32)}
    actions = planner.act(batch)
    assert actions.shape == (5, 1) and np.all(actions < -1.0)
    with pytest.raises(ValueError, match="lacks Dict key"):
        planner.act({"pos": np.zeros(2, np.float32)})
    with pytest.raises(ValueError, match="Dict observation entries have shapes"):
        planner.act({"pos": np.zeros(3, np.float32), "vel": np.float32(0.5)})


# Planning quality.


def test_beats_random_actions_on_point_mass(tmp_path):
    env = PointMass()
    ckpt = save(tmp_path, point_mass_model(), env)
    planner = MPPIController(ckpt, horizon=5, population=64, elites=8, iterations=3, seed=0)
    rng = np.random.default_rng(0)

    def plan(obs):
        return planner.act(obs)

    def random(obs):
        return rng.uniform(-2.0, 2.0, size=1).astype(np.float32)

    planned, randoms = [], []
    for seed in range(3):
        planner.reset()
        planned.append(run_episode(env, plan, seed))
        randoms.append(run_episode(env, random, seed))
    # From about -1 to the goal at +1 takes ~10 steps at full speed: about -11 per episode,
    # against about -50 for random actions.
    assert np.mean(planned) > np.mean(randoms) + 20.0
    assert np.mean(planned) > -16.0


@pytest.mark.parametrize("n_envs", [1, 3])
def test_evaluate_policy(tmp_path, n_envs):
    ckpt = save(tmp_path, point_mass_model(), PointMass())
    planner = MPPIController(ckpt, horizon=5, population=64, elites=8, iterations=3, seed=0)
    venv = DummyVecEnv([lambda: Monitor(PointMass()) for _ in range(n_envs)])
    venv.seed(0)
    mean, std = evaluate_policy(planner, venv, n_eval_episodes=n_envs + 1)
    assert np.isfinite(mean) and mean > -16.0
    assert planner.num_envs == n_envs


# The refit.


def test_refit_by_hand():
    """Elites a = 1 (G = 2) and a = 0 (G = 1), temperature ln 3: weights 3/4 and 1/4."""
    mean = torch.zeros(1, 1, 1)
    std = torch.full((1, 1, 1), 2.0)
    elite_actions = torch.tensor([1.0, 0.0]).view(1, 2, 1, 1)
    elite_returns = torch.tensor([[2.0, 1.0]])
    weights, ok = _refit(mean, std, elite_actions, elite_returns, temperature=math.log(3.0),
                         momentum=0.1, min_std=0.1, max_std=2.0)
    assert ok.tolist() == [True]
    assert torch.allclose(weights, torch.tensor([[0.75, 0.25]]))
    # New mean 0.75, blended with the old 0: 0.9 * 0.75.
    assert mean.item() == pytest.approx(0.675)
    assert std.item() == pytest.approx(math.sqrt(0.75 * 0.25**2 + 0.25 * 0.75**2))


def test_refit_clamps_std_and_keeps_non_finite_envs():
    mean = torch.tensor([0.3, -0.2]).view(2, 1, 1)
    std = torch.full((2, 1, 1), 2.0)
    elite_actions = torch.tensor([[0.5, 0.5], [1.0, -1.0]]).view(2, 2, 1, 1)
    elite_returns = torch.tensor([[1.0, 1.0], [-math.inf, -math.inf]])
    _, ok = _refit(mean, std, elite_actions, elite_returns, temperature=0.5, momentum=0.0,
                   min_std=0.1, max_std=2.0)
    assert ok.tolist() == [True, False]
    assert mean.flatten().tolist() == pytest.approx([0.5, -0.2])
    assert std.flatten().tolist() == pytest.approx([0.1, 2.0])  # std 0 clamped up; env 1 kept


@pytest.mark.parametrize("slope", [1.0, -1.0])
def test_one_iteration_moves_mean_toward_better_action(tmp_path, pendulum, slope):
    ckpt = save(tmp_path, linear_reward_model(3, slope=slope), pendulum)
    planner = MPPIController(ckpt, horizon=1, population=64, elites=8, iterations=1,
                             momentum=0.0, seed=0)
    obs, _ = pendulum.reset(seed=0)
    action = planner.act(obs)
    mean = planner.plan_mean[0, 0, 0]
    assert np.sign(mean) == slope and abs(mean) > 0.5
    assert np.sign(action[0]) == slope


# Policy guidance.


def test_policy_guidance_critic_steers_the_plan(tmp_path):
    env = PointMass()
    model = point_mass_model()
    with torch.no_grad():  # no reward at all: only the critic knows where the goal is
        model.reward_head[4].weight.zero_()
        model.reward_head[4].bias.zero_()
    ckpt = save(tmp_path, model, env)
    calls = {"actor": 0}

    def actor(z):
        calls["actor"] += 1
        return torch.ones(z.shape[0], 1)

    def critic(z, a):
        q = -10.0 * (z[:, 0] - GOAL).abs()
        return q, q + 1.0

    planner = MPPIController(ckpt, horizon=3, population=40, elites=4, iterations=2,
                             policy_guidance=True, actor=actor, critic=critic, seed=0)
    assert planner.num_policy_samples == 2
    obs, _ = env.reset(seed=0)
    assert planner.act(obs)[0] > 0.5  # toward the goal at +1
    assert calls["actor"] > 0


def test_policy_guidance_survives_nan_actor(tmp_path):
    env = PointMass()
    ckpt = save(tmp_path, point_mass_model(), env)
    planner = MPPIController(
        ckpt, **SMALL, policy_guidance=True, seed=0,
        actor=lambda z: torch.full((z.shape[0], 1), math.nan),
        critic=lambda z, a: (torch.zeros(z.shape[0]), torch.zeros(z.shape[0])),
    )
    obs, _ = env.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        action = planner.act(obs)
    assert np.all(np.isfinite(action)) and np.all(np.isfinite(planner.plan_mean))


def test_policy_guidance_errors(pendulum_ckpt, tmp_path, pendulum):
    with pytest.raises(ValueError, match=r"no 'actor\.\*' tensors and no 'critic\.\*' tensors"):
        MPPIController(pendulum_ckpt, policy_guidance=True)
    with pytest.raises(ValueError, match=r"no 'critic\.\*' tensors"):
        MPPIController(pendulum_ckpt, policy_guidance=True, actor=lambda z: z)
    with pytest.raises(ValueError, match="policy_guidance=False"):
        MPPIController(pendulum_ckpt, actor=lambda z: z, critic=lambda z, a: (z, z))
    with pytest.raises(TypeError, match="critic must be callable"):
        MPPIController(pendulum_ckpt, policy_guidance=True, actor=lambda z: z, critic=3)
    held = save(tmp_path, pendulum_ckpt.model, pendulum,
                tensors={"actor.w": torch.zeros(2), "critic.w": torch.zeros(2)})
    with pytest.raises(ValueError, match="actor/critic tensors do not match"):
        MPPIController(held, policy_guidance=True)


# NaN safety.


def test_nan_reward_never_becomes_an_action(pendulum_ckpt, pendulum):
    with torch.no_grad():
        pendulum_ckpt.model.reward_head[4].bias.fill_(math.nan)
    planner = MPPIController(pendulum_ckpt, **SMALL, seed=0)
    obs, _ = pendulum.reset(seed=0)
    with pytest.warns(RuntimeWarning, match="non-finite returns"):
        action = planner.act(obs, deterministic=False)
    assert np.all(np.isfinite(action)) and pendulum.action_space.contains(action)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # warned once only
        actions = planner.act(np.stack([obs, obs]))
    # The fallback is the plan mean: 0 at the start, the middle of Pendulum's bounds.
    assert np.array_equal(actions, np.zeros((2, 1), np.float32))


def test_partly_nan_rewards_are_avoided(pendulum_ckpt, pendulum):
    """Reward NaN for a >= 0 (inf * a, then 0 * inf) and 0 for a < 0: plan only a < 0."""
    rew = pendulum_ckpt.model.reward_head
    with torch.no_grad():
        for layer in (rew[0], rew[2], rew[4]):
            layer.weight.zero_()
            layer.bias.zero_()
        rew[0].weight[0, pendulum_ckpt.model.latent_dim] = math.inf
    planner = MPPIController(pendulum_ckpt, horizon=2, population=64, elites=8, iterations=2,
                             seed=0)
    obs, _ = pendulum.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for _ in range(3):
            action = planner.act(obs)
            assert np.isfinite(action).all() and action[0] < 0.0
    assert np.all(planner.plan_mean < 0.0)


# Bad input.


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"horizon": 0}, ValueError, "horizon must be >= 1"),
        ({"horizon": 2.5}, TypeError, "horizon must be an int"),
        ({"population": 0}, ValueError, "population must be >= 1"),
        ({"elites": 0}, ValueError, "elites must be >= 1"),
        ({"population": 8, "elites": 9}, ValueError, "elites must be <= population"),
        ({"iterations": 0}, ValueError, "iterations must be >= 1"),
        ({"temperature": 0.0}, ValueError, "temperature must be > 0"),
        ({"temperature": -1.0}, ValueError, "temperature must be > 0"),
        ({"momentum": 1.0}, ValueError, r"momentum must be in \[0, 1\)"),
        ({"momentum": -0.1}, ValueError, r"momentum must be in \[0, 1\)"),
        ({"min_std": 3.0, "max_std": 2.0}, ValueError, "min_std must be <= max_std"),
        ({"min_std": -0.1}, ValueError, "min_std must be >= 0"),
        ({"gamma": 0.0}, ValueError, r"gamma must be in \(0, 1\]"),
        ({"exploration_noise": -1.0}, ValueError, "exploration_noise must be >= 0"),
        ({"temperature": math.nan}, ValueError, "temperature must be finite"),
        ({"seed": "x"}, TypeError, "seed must be an int"),
    ],
)
def test_bad_settings(pendulum_ckpt, kwargs, error, match):
    with pytest.raises(error, match=match):
        MPPIController(pendulum_ckpt, **kwargs)


def test_bad_checkpoint_action_space(pendulum_ckpt):
    def with_space(space) -> Checkpoint:
        config = copy.deepcopy(pendulum_ckpt.config)
        config["action_space"] = space
        return Checkpoint(model=pendulum_ckpt.model, config=config)

    with pytest.raises(ValueError, match="needs a continuous Box action space"):
        MPPIController(with_space({"type": "Discrete", "n": 3}))
    with pytest.raises(ValueError, match="finite action bounds"):
        MPPIController(with_space({"shape": [1], "low": [-math.inf], "high": [1.0]}))
    with pytest.raises(ValueError, match="its model acts in"):
        MPPIController(with_space({"shape": [2], "low": [-1.0, -1.0], "high": [1.0, 1.0]}))
    with pytest.raises(TypeError, match="ckpt must be a checkpoint path"):
        MPPIController(3)


def test_wrong_observation_shape(pendulum_ckpt):
    planner = MPPIController(pendulum_ckpt, **SMALL, seed=0)
    with pytest.raises(ValueError, match=r"observation has shape \(4,\).*expects \(3,\)"):
        planner.act(np.zeros(4, np.float32))
    with pytest.raises(ValueError, match=r"observation has shape \(2, 2\)"):
        planner.act(np.zeros((2, 2), np.float32))
    with pytest.raises(ValueError, match="episode_start has 1 entries for 2"):
        planner.predict(np.zeros((2, 3), np.float32), episode_start=np.array([True]))


def test_policy_guidance_uses_the_actor_and_critic_a_ddpg_run_stored(tmp_path) -> None:
    from latentwrap.policy import load_policy
    from pretrain.config import Config
    from pretrain.trainer import Trainer

    cfg = Config(env="Pendulum-v1", steps=100, eval_every=100, eval_episodes=1, seed_episodes=0,
                 batch_size=8, hidden_dim=16, out=str(tmp_path))
    Trainer(cfg, progress=False).run()
    ckpt = load_checkpoint(tmp_path)
    actor, critic = load_policy(ckpt)
    z = ckpt.model.encode(torch.zeros(1, 3))
    trained = {k[len("actor."):]: v for k, v in ckpt.tensors.items() if k.startswith("actor.")}
    assert all(torch.equal(actor.state_dict()[k], v) for k, v in trained.items())
    assert critic(z, actor(z))[0].shape == (1,)
    guided = MPPIController(ckpt, policy_guidance=True, population=16, elites=4, iterations=2,
                            horizon=3, seed=0)
    action = guided.act(np.zeros(3, dtype=np.float32))
    assert action.shape == (1,) and np.all(np.abs(action) <= 2.0)
