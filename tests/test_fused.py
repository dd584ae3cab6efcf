"""Fused heads: the dynamics + reward and the twin-Q first layers as one product, same numbers."""

from __future__ import annotations

import copy
import re
import runpy
import sys
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from latentwrap.model import WorldModel, mlp, shared_input_mlps
from latentwrap.policy import Critic
from pretrain.agent import Agent
from pretrain.cli import parse_args
from pretrain.data.buffer import Batch, ReplayBuffer
from pretrain.trainer import Trainer

torch.set_num_threads(1)

OBS_DIM, ACTION_DIM, LATENT, HIDDEN, H, B = 6, 2, 8, 32, 3, 16


def make_batches(count: int) -> list[Batch]:
    """Replay batches sampled from a buffer of random episodes (fixed seeds)."""
    buffer = ReplayBuffer((OBS_DIM,), ACTION_DIM, horizon=H, capacity=1_000)
    g = torch.Generator().manual_seed(0)
    for _ in range(4):
        buffer.start_episode(torch.randn(OBS_DIM, generator=g))
        for t in range(40):
            buffer.add(torch.rand(ACTION_DIM, generator=g) * 2 - 1,
                       float(torch.randn((), generator=g)), torch.randn(OBS_DIM, generator=g),
                       False, t == 39)
    return [buffer.sample(B, g) for _ in range(count)]


@pytest.mark.parametrize("widths", [((16, 16), (16, 16)), ((16,), (24, 8)), ((), ())])
def test_shared_input_mlps_match_the_nets_in_value_and_gradient(widths) -> None:
    torch.manual_seed(0)
    nets = [mlp(5, widths[0], 3), mlp(5, widths[1], 1)]
    for net in nets:  # non-zero biases, so a misplaced bias shows
        for p in net.parameters():
            nn.init.normal_(p) if p.dim() == 1 else None
    x = torch.randn(7, 5)
    fused = shared_input_mlps(x, nets)
    sum(o.square().sum() for o in fused).backward()
    fused_grads = [p.grad.clone() for net in nets for p in net.parameters()]
    for net in nets:
        net.zero_grad()
    plain = [net(x) for net in nets]
    sum(o.square().sum() for o in plain).backward()
    for f, p in zip(fused, plain, strict=True):
        assert f.shape == p.shape
        torch.testing.assert_close(f, p, rtol=1e-5, atol=1e-6)
    for f, p in zip(fused_grads, (p.grad for net in nets for p in net.parameters()), strict=True):
        torch.testing.assert_close(f, p, rtol=1e-5, atol=1e-6)


def test_fused_step_and_critic_run_one_product_for_both_first_layers(monkeypatch) -> None:
    rows: list[int] = []
    linear = F.linear

    def counting(x, weight, bias=None):
        rows.append(weight.shape[0])
        return linear(x, weight, bias)

    monkeypatch.setattr(F, "linear", counting)
    model = WorldModel((OBS_DIM,), ACTION_DIM, latent_dim=LATENT, hidden_dims=(HIDDEN, HIDDEN))
    critic = Critic(LATENT, ACTION_DIM, HIDDEN)
    assert not model.fuse_heads and not critic.fuse_heads  # opt-in
    model.fuse_heads = critic.fuse_heads = True
    z, a = torch.randn(4, LATENT), torch.rand(4, ACTION_DIM)
    model.step(z, a)
    assert rows == [2 * HIDDEN, HIDDEN, LATENT, HIDDEN, 1]  # stacked first layers, then each net
    rows.clear()
    critic(z, a)
    assert rows == [HIDDEN, 2 * HIDDEN, 1, 1]  # trunk, the two heads' first layers, two outputs
    rows.clear()
    model.fuse_heads = critic.fuse_heads = False
    model.step(z, a)
    critic(z, a)
    assert rows == [HIDDEN, HIDDEN, LATENT, HIDDEN, HIDDEN, 1, HIDDEN, HIDDEN, 1, HIDDEN, 1]


@pytest.mark.parametrize("kwargs", [{}, {"policy": False}, {"inverse_dynamics": True}])
def test_full_updates_match_the_plain_form(kwargs) -> None:
    def run(fuse: bool) -> tuple[Agent, list[dict[str, float]]]:
        torch.manual_seed(0)
        agent = Agent((OBS_DIM,), ACTION_DIM, latent_dim=LATENT, hidden_dim=HIDDEN, horizon=H,
                      fuse_heads=fuse, **kwargs)
        g = torch.Generator().manual_seed(1)
        return agent, [agent.update(batch, std=0.3, generator=g) for batch in make_batches(3)]

    fused, fused_metrics = run(True)
    plain, plain_metrics = run(False)
    assert all(m.fuse_heads for m in fused.modules().values())
    assert not any(m.fuse_heads for m in plain.modules().values())
    for f, p in zip(fused_metrics, plain_metrics, strict=True):
        assert f.keys() == p.keys()
        for key in f:
            assert f[key] == pytest.approx(p[key], rel=1e-4, abs=1e-6), key
    for name, module in fused.modules().items():
        other = plain.modules()[name]
        for (key, x), (key2, y) in zip(module.state_dict().items(), other.state_dict().items(),
                                       strict=True):
            assert key == key2
            torch.testing.assert_close(x, y, rtol=1e-4, atol=1e-6, msg=f"{name}.{key}")
    # the update moved the weights, so matching them is not trivially true
    torch.manual_seed(0)
    start = Agent((OBS_DIM,), ACTION_DIM, latent_dim=LATENT, hidden_dim=HIDDEN, horizon=H,
                  **kwargs)
    moved = fused.model.dynamics[0].weight - start.model.dynamics[0].weight
    assert moved.abs().max() > 1e-4


def test_fused_heads_keep_the_parameter_names_checkpoints_store() -> None:
    model = WorldModel((OBS_DIM,), ACTION_DIM, latent_dim=LATENT, hidden_dims=(HIDDEN, HIDDEN))
    plain = copy.deepcopy(model)
    model.fuse_heads = True
    assert list(model.state_dict()) == list(plain.state_dict())
    assert {"dynamics.0.weight", "reward_head.0.weight"} <= set(model.state_dict())
    z, a = torch.randn(3, LATENT), torch.rand(3, ACTION_DIM)
    for f, p in zip(model.step(z, a), plain.step(z, a), strict=True):
        torch.testing.assert_close(f, p, rtol=1e-5, atol=1e-6)


def test_update_throughput_times_the_plain_form_beside_the_default(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    root = Path(__file__).resolve().parents[1]
    monkeypatch.syspath_prepend(str(root / "benchmarks"))
    monkeypatch.setattr(sys, "argv", [
        "update_throughput.py", "--obs-dim", "4", "--act-dim", "2", "--latent-dim", "4",
        "--hidden", "8", "--batch", "4", "--updates", "3", "--matmul-size", "64", "--plain",
        "--fuse-heads"])
    made: list[Agent] = []
    real_init = Agent.__init__

    def recording_init(self, *args, **kwargs):
        real_init(self, *args, **kwargs)
        made.append(self)

    monkeypatch.setattr(Agent, "__init__", recording_init)
    runpy.run_path(str(root / "benchmarks" / "update_throughput.py"), run_name="__main__")
    lines = capsys.readouterr().out.strip().splitlines()
    line = next(line for line in lines if line.startswith("plain form "))
    assert re.fullmatch(r"plain form updates/s \d+\.\d\d \(ms median \d+\.\d\); "
                        r"this path \d+\.\d\dx", line)
    assert lines[-1].startswith("updates/s ")
    fused, plain = made
    assert fused.model.fuse_heads and fused.critic.fuse_heads
    assert not plain.model.fuse_heads and not plain.critic.fuse_heads
    assert not plain.critic_target.fuse_heads and not plain.losses.active


def test_the_config_switch_reaches_every_module(tmp_path) -> None:
    cfg = parse_args(["--env", "Pendulum-v1", "--steps", "10", "--out", str(tmp_path),
                      "--set", "fuse_heads=true", "--set", "hidden_dim=16",
                      "--set", "batch_size=8"])[0]
    assert cfg.fuse_heads is True
    agent = Trainer(cfg, progress=False).agent
    assert all(m.fuse_heads for m in (agent.model, agent.critic, agent.critic_target))
    assert parse_args([])[0].fuse_heads is False
