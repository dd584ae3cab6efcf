"""The planner's bf16 rollouts: close to float32, refreshed when the model changes, chosen by
``precision`` ("auto" by the device's bf16 support), and refused when misspelled."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from latentwrap.checkpoint.format import Checkpoint, load_checkpoint, save_checkpoint
from latentwrap.model import WorldModel
from latentwrap.planner import controller as controller_module
from latentwrap.planner.controller import MPPIController
from latentwrap.planner.rollout import BufferedRollout


@pytest.fixture
def model() -> WorldModel:
    torch.manual_seed(0)
    return WorldModel((3,), 2, latent_dim=16, hidden_dims=(64, 64))


@pytest.fixture
def ckpt(tmp_path, model: WorldModel) -> Checkpoint:
    env = gym.make("Pendulum-v1")
    box = gym.spaces.Box(-2.0, 2.0, (2,), np.float32)
    return load_checkpoint(save_checkpoint(tmp_path, model, observation_space=env.observation_space,
                                           action_space=box))


def _inputs(seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, list[float]]:
    g = torch.Generator().manual_seed(seed)
    z0 = torch.randn(3, 16, generator=g)
    actions = torch.rand(3, 32, 5, 2, generator=g) * 2 - 1
    return z0, actions, [0.99**t for t in range(6)]


@torch.no_grad()
def test_bf16_rollouts_are_close_to_float32_and_return_float32(model: WorldModel) -> None:
    z0, actions, discounts = _inputs()
    exact, z_exact = BufferedRollout(model)(z0, actions, discounts, last_latent=True)
    exact, z_exact = exact.clone(), z_exact.clone()
    fast, z_fast = BufferedRollout(model, torch.bfloat16)(z0, actions, discounts, last_latent=True)
    assert fast.dtype == z_fast.dtype == torch.float32
    scale = exact.abs().max()
    assert (fast - exact).abs().max() <= 0.05 * scale  # bf16's 8-bit mantissa, five steps deep
    assert not torch.equal(fast, exact)  # it did compute in bf16
    # the ranking the planner refits to is kept almost everywhere
    top = exact.view(3, 32).topk(4, dim=1).indices
    assert (fast.view(3, 32).gather(1, top) >= fast.view(3, 32).median(1, keepdim=True).values
            ).float().mean() >= 0.9


@torch.no_grad()
def test_bf16_weights_are_cast_again_after_an_in_place_update(model: WorldModel) -> None:
    z0, actions, discounts = _inputs()
    rollout = BufferedRollout(model, torch.bfloat16)
    before = rollout(z0, actions, discounts, last_latent=False)[0].clone()
    model.reward_head[-1].bias.add_(1.0)  # as an optimiser step does: the version counter moves
    after = rollout(z0, actions, discounts, last_latent=False)[0].clone()
    fresh = BufferedRollout(model, torch.bfloat16)(z0, actions, discounts, last_latent=False)[0]
    assert torch.equal(after, fresh)
    assert torch.allclose(after - before, torch.full_like(before, sum(discounts[:5])), atol=0.1)


def test_the_planner_acts_in_bf16_within_its_bounds_and_reproducibly(ckpt: Checkpoint) -> None:
    obs = np.zeros(3, np.float32)
    runs = []
    for _ in range(2):
        planner = MPPIController(ckpt, horizon=4, population=32, elites=4, iterations=2, seed=3,
                                 precision="bfloat16", device="cpu")
        assert planner.precision == "bfloat16" and planner._rollout.dtype == torch.bfloat16
        runs.append(np.stack([planner.act(obs) for _ in range(3)]))
    assert runs[0].shape == (3, 2) and np.all(np.abs(runs[0]) <= 2.0)
    np.testing.assert_array_equal(runs[0], runs[1])


@pytest.mark.parametrize("native", [True, False])
def test_auto_precision_follows_the_devices_bf16_support(ckpt: Checkpoint, monkeypatch,
                                                         native: bool) -> None:
    monkeypatch.setattr(controller_module, "native_bf16", lambda device: native)
    planner = MPPIController(ckpt, horizon=3, population=8, elites=2, precision="auto",
                             device="cpu")
    assert planner.precision == ("bfloat16" if native else "float32")


def test_a_misspelled_precision_names_the_choices(ckpt: Checkpoint) -> None:
    with pytest.raises(ValueError, match="precision must be one of 'float32', 'bfloat16', 'auto'"
                                         ", got 'bf16'"):
        MPPIController(ckpt, horizon=3, population=8, elites=2, precision="bf16")
    with pytest.raises(ValueError, match="dtype must be None or torch.bfloat16"):
        BufferedRollout(ckpt.model, torch.float16)


def test_the_pareto_benchmark_runs_bf16_configurations_and_records_their_precision(
        ckpt: Checkpoint) -> None:
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "mppi_pareto.py"
    spec = importlib.util.spec_from_file_location("mppi_pareto", path)
    mppi_pareto = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mppi_pareto)
    fast, exact = mppi_pareto.build(ckpt, "realtime-bf16"), mppi_pareto.build(ckpt, "realtime")
    assert (fast.precision, exact.precision) == ("bfloat16", "float32")
    assert (fast.horizon, fast.population, fast.iterations) == (
        exact.horizon, exact.population, exact.iterations)
    assert "precision" in mppi_pareto.FIELDS
    assert all(mppi_pareto.settings_of(name)["precision"] == "bfloat16"
               for name in mppi_pareto.CONFIGS if name.endswith("-bf16"))
