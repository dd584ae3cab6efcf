"""The TCRL agent: update order, gradient isolation, optimiser groups, EMA, schedules, targets."""

from __future__ import annotations

import json
import math

import pytest
import torch
from torch import nn

from latentwrap.model import consistency_loss
from pretrain.agent import Agent, NonFiniteLossError, linear_schedule, straight_through_clamp
from pretrain.data.buffer import Batch
from pretrain.resume import optimizer_from_tensors, optimizer_to_tensors

torch.set_num_threads(1)

OBS_DIM, ACTION_DIM, LATENT, HIDDEN, H, B = 5, 2, 8, 32, 3, 16


def make_agent(**kwargs) -> Agent:
    torch.manual_seed(0)
    kwargs.setdefault("latent_dim", LATENT)
    kwargs.setdefault("hidden_dim", HIDDEN)
    kwargs.setdefault("horizon", H)
    return Agent((OBS_DIM,), ACTION_DIM, **kwargs)


def make_batch(seed: int = 0, *, discount: float = 0.97, reward_scale: float = 1.0) -> Batch:
    g = torch.Generator().manual_seed(seed)
    return Batch(
        obs=torch.randn(H + 1, B, OBS_DIM, generator=g),
        actions=torch.rand(H, B, ACTION_DIM, generator=g) * 2 - 1,
        rewards=torch.randn(H, B, generator=g) * reward_scale,
        mask=torch.ones(H, B),
        nstep_reward=torch.randn(B, generator=g) * reward_scale,
        nstep_discount=torch.full((B,), discount),
        nstep_obs=torch.randn(B, OBS_DIM, generator=g),
    )


def params(module: nn.Module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in module.parameters()]


def assert_same(a: list[torch.Tensor], b: list[torch.Tensor]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert torch.equal(x, y)


def latents(agent: Agent, batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
    with torch.no_grad():
        return agent.model.encode(batch.obs[0]), agent.model.encode(batch.nstep_obs)


# ------------------------------------------------------------------------------ update()
def test_update_runs_stages_in_order(monkeypatch: pytest.MonkeyPatch) -> None:
    agent = make_agent()
    calls: list[str] = []

    def spy(obj, name: str) -> None:
        original = getattr(obj, name)

        def wrapper(*args, **kwargs):
            calls.append(name)
            return original(*args, **kwargs)

        monkeypatch.setattr(obj, name, wrapper)

    for name in ("update_model", "update_critic", "update_actor", "soft_update_critic"):
        spy(agent, name)
    spy(agent.model, "update_momentum")
    agent.update(make_batch(), std=0.2)
    assert calls == ["update_model", "update_critic", "update_actor", "soft_update_critic",
                     "update_momentum"]


def test_update_returns_flat_float_dict() -> None:
    agent = make_agent()
    metrics = agent.update(make_batch(), std=0.2)
    for key in ("loss/consistency", "loss/critic", "loss/actor"):
        assert key in metrics
    assert all(isinstance(k, str) and "/" in k for k in metrics)
    assert all(type(v) is float for v in metrics.values()), metrics
    assert all(torch.isfinite(torch.tensor(v)) for v in metrics.values())


def test_dynamics_mode_agent_updates_only_the_model() -> None:
    agent = make_agent(policy=False)
    assert set(agent.modules()) == {"model"} and set(agent.optimizers()) == {"model"}
    metrics = agent.update(make_batch())
    assert "loss/consistency" in metrics and "loss/critic" not in metrics


def test_update_model_changes_encoder_and_critic_not() -> None:
    agent = make_agent()
    enc, critic, actor = params(agent.model.encoder), params(agent.critic), params(agent.actor)
    agent.update_model(make_batch().obs, make_batch())
    assert any(not torch.equal(a, b) for a, b in zip(enc, params(agent.model.encoder),
                                                      strict=True))
    assert_same(critic, params(agent.critic))
    assert_same(actor, params(agent.actor))


# --------------------------------------------------------------------- gradient isolation
def test_policy_losses_never_reach_the_encoder(monkeypatch: pytest.MonkeyPatch) -> None:
    """With the consistency step disabled, a full update leaves the encoder untouched."""
    agent = make_agent()
    monkeypatch.setattr(agent, "update_model", lambda obs, batch, **kwargs: {})
    before = params(agent.model.encoder)
    critic_before, actor_before = params(agent.critic), params(agent.actor)
    agent.update(make_batch(), std=0.3)
    assert_same(before, params(agent.model.encoder))
    assert all(p.grad is None for p in agent.model.encoder.parameters())
    # ... while actor and critic did learn.
    assert any(not torch.equal(a, b) for a, b in zip(critic_before, params(agent.critic),
                                                      strict=True))
    assert any(not torch.equal(a, b) for a, b in zip(actor_before, params(agent.actor),
                                                      strict=True))


@pytest.mark.parametrize("stage", ["critic", "actor"])
def test_stage_alone_detaches_latents_from_the_encoder(stage: str) -> None:
    """Even fed latents that still carry the encoder's graph, the policy stages never put a
    gradient on the encoder (nor step it)."""
    agent = make_agent()
    batch = make_batch()
    z = agent.model.encode(batch.obs[0])  # with grad
    z_next = agent.model.encode(batch.nstep_obs)
    assert z.requires_grad
    before = params(agent.model.encoder)
    if stage == "critic":
        agent.update_critic(z, z_next, batch, 0.2, None)
    else:
        agent.update_actor(z, 0.2, None)
    assert all(p.grad is None for p in agent.model.encoder.parameters())
    assert_same(before, params(agent.model.encoder))


def test_actor_update_does_not_step_or_grad_the_critic() -> None:
    agent = make_agent()
    z, _ = latents(agent, make_batch())
    before = params(agent.critic)
    agent.update_actor(z, 0.2, None)
    assert_same(before, params(agent.critic))
    assert all(p.grad is None for p in agent.critic.parameters())
    assert all(p.requires_grad for p in agent.critic.parameters())  # restored afterwards


# ------------------------------------------------------------------------- optimisers
@pytest.mark.parametrize("inverse", [True, False])
def test_weight_decay_on_encoder_dynamics_and_reward_head(inverse: bool) -> None:
    agent = make_agent(weight_decay=1e-6, inverse_dynamics=inverse)
    groups = agent.model_optim.param_groups
    ids = [{id(p) for p in g["params"]} for g in groups]
    wd_expected = {id(p) for m in (agent.model.encoder, agent.model.dynamics,
                                   agent.model.reward_head) for p in m.parameters()}
    other_expected = set()
    if inverse:
        other_expected = {id(p) for p in agent.model.inverse_dynamics.parameters()}
    decayed = set().union(*(i for i, g in zip(ids, groups, strict=True) if g["weight_decay"]))
    plain = set().union(*(i for i, g in zip(ids, groups, strict=True) if not g["weight_decay"]))
    assert {id(p) for p in agent.model.reward_head.parameters()} <= decayed
    assert decayed == wd_expected
    assert plain == other_expected
    assert {g["weight_decay"] for g in groups if g["weight_decay"]} == {1e-6}
    momentum = {id(p) for p in agent.model.momentum_encoder.parameters()}
    assert not momentum & (decayed | plain)  # never trained by a gradient
    for optim in (agent.actor_optim, agent.critic_optim):
        assert all(g["weight_decay"] == 0 for g in optim.param_groups)
    for optim in agent.optimizers().values():
        assert all(g["lr"] == 3e-4 for g in optim.param_groups)


def old_grouped_model_optimizer(agent: Agent) -> torch.optim.Adam:
    """The model optimiser as earlier versions built it: no weight decay on the reward head."""
    m = agent.model
    plain = [*m.reward_head.parameters()]
    if m.inverse_dynamics is not None:
        plain += list(m.inverse_dynamics.parameters())
    return torch.optim.Adam(
        [{"params": [*m.encoder.parameters(), *m.dynamics.parameters()], "weight_decay": 1e-6},
         {"params": plain, "weight_decay": 0.0}], lr=3e-4)


@pytest.mark.parametrize("inverse", [True, False])
def test_a_state_saved_in_the_old_grouping_loads_into_the_new_groups(inverse: bool) -> None:
    agent = make_agent(weight_decay=1e-6, inverse_dynamics=inverse)
    old = old_grouped_model_optimizer(agent)
    for seed in range(2):  # moments and step counts to carry over
        batch = make_batch(seed)
        loss, _ = consistency_loss(agent.model, batch.obs, batch.actions, batch.rewards,
                                   mask=batch.mask)
        old.zero_grad()
        loss.backward()
        old.step()
    tensors, meta = optimizer_to_tensors("optim.model", old)
    meta = json.loads(json.dumps(meta))  # as the resume file keeps it
    optimizer_from_tensors("optim.model", agent.model_optim, tensors, meta)

    new = agent.model_optim
    assert [len(g["params"]) for g in new.param_groups] != [
        len(g["params"]) for g in old.param_groups]
    for group in old.param_groups:
        for p in group["params"]:  # each parameter keeps its own moments and step count
            assert set(new.state[p]) == set(old.state[p]) == {"step", "exp_avg", "exp_avg_sq"}
            for key, value in old.state[p].items():
                assert torch.equal(new.state[p][key], value), key
    reward = {id(p) for p in agent.model.reward_head.parameters()}
    decayed = [g for g in new.param_groups if reward & {id(p) for p in g["params"]}]
    assert len(decayed) == 1 and decayed[0]["weight_decay"] == 1e-6
    assert {id(p) for p in decayed[0]["params"]} >= reward
    agent.update_model(make_batch(3).obs, make_batch(3))  # and training goes on from it
    assert all(float(new.state[p]["step"]) == 3 for g in new.param_groups for p in g["params"])


def test_an_optimizer_state_of_another_model_is_refused() -> None:
    donor = make_agent(inverse_dynamics=True)
    batch = make_batch()
    donor.update_model(batch.obs, batch)
    tensors, meta = optimizer_to_tensors("optim.model", donor.model_optim)
    agent = make_agent(inverse_dynamics=False)
    with pytest.raises(ValueError, match=r"holds \d+ parameters, the optimiser \d+"):
        optimizer_from_tensors("optim.model", agent.model_optim, tensors,
                               json.loads(json.dumps(meta)))


def test_model_gradient_is_clipped_at_grad_clip(monkeypatch: pytest.MonkeyPatch) -> None:
    agent = make_agent()
    norms: list[float] = []
    step = agent.model_optim.step

    def spy_step(*args, **kwargs):
        grads = [p.grad for p in agent.model.parameters() if p.grad is not None]
        norms.append(float(torch.linalg.vector_norm(torch.stack(
            [torch.linalg.vector_norm(g) for g in grads]))))
        return step(*args, **kwargs)

    monkeypatch.setattr(agent.model_optim, "step", spy_step)
    batch = make_batch(reward_scale=1e4)  # huge reward errors -> huge gradients
    metrics = agent.update_model(batch.obs, batch)
    assert metrics["loss/model_grad_norm"] > 100  # the norm before clipping
    assert norms[0] == pytest.approx(10.0, rel=1e-4)


def test_grad_clip_is_configurable(monkeypatch: pytest.MonkeyPatch) -> None:
    agent = make_agent(grad_clip=0.5)
    seen: list[float] = []
    original = nn.utils.clip_grad_norm_

    def spy(parameters, max_norm, *args, **kwargs):
        seen.append(max_norm)
        return original(parameters, max_norm, *args, **kwargs)

    monkeypatch.setattr(nn.utils, "clip_grad_norm_", spy)
    agent.update_model(make_batch().obs, make_batch())
    assert seen == [0.5]


# ------------------------------------------------------------------------------ EMA
def test_momentum_encoder_and_target_critic_follow_lerp_exactly() -> None:
    tau = 0.05
    agent = make_agent(tau=tau)
    # Make the targets differ from the online networks so the lerp is visible.
    with torch.no_grad():
        for p in [*agent.model.momentum_encoder.parameters(), *agent.critic_target.parameters()]:
            p.add_(0.1 * torch.randn_like(p))
    mom_old = params(agent.model.momentum_encoder)
    tar_old = params(agent.critic_target)
    agent.update(make_batch(), std=0.2)
    enc_new, critic_new = params(agent.model.encoder), params(agent.critic)
    for old, new, got in zip(mom_old, enc_new, params(agent.model.momentum_encoder),
                             strict=True):
        torch.testing.assert_close(got, old + tau * (new - old), rtol=1e-6, atol=1e-7)
        assert torch.equal(got, torch.lerp(old, new, tau))
        assert not torch.equal(got, old)
    for old, new, got in zip(tar_old, critic_new, params(agent.critic_target), strict=True):
        torch.testing.assert_close(got, old + tau * (new - old), rtol=1e-6, atol=1e-7)
        assert torch.equal(got, torch.lerp(old, new, tau))


def test_target_networks_get_no_gradient() -> None:
    agent = make_agent()
    agent.update(make_batch(), std=0.2)
    assert all(p.grad is None for p in agent.model.momentum_encoder.parameters())
    assert all(p.grad is None for p in agent.critic_target.parameters())
    assert not any(p.requires_grad for p in agent.critic_target.parameters())


# -------------------------------------------------------------------- std and noise
@pytest.mark.parametrize(("step", "expected"), [
    (-5, 1.0), (0, 1.0), (25, 0.55), (50, 0.1), (10_000, 0.1),
])
def test_linear_schedule(step: int, expected: float) -> None:
    assert linear_schedule(1.0, 0.1, 50, step) == pytest.approx(expected)


def test_linear_schedule_hard_preset() -> None:
    assert linear_schedule(1.0, 0.2, 500_000, 250_000) == pytest.approx(0.6)
    assert linear_schedule(1.0, 0.2, 500_000, 500_000) == pytest.approx(0.2)
    assert linear_schedule(1.0, 0.2, 0, 1) == pytest.approx(0.2)  # no division by zero


def smoothed_action(agent: Agent, z: torch.Tensor, std: float, seed: int) -> torch.Tensor:
    """The critic target's action: ``pi(z)`` plus clipped noise of ``std``, hard-clamped."""
    noise = agent._noise(z, std, torch.Generator().manual_seed(seed))
    return agent._smooth(agent.actor(z), noise)


def test_target_policy_noise_is_clipped_at_std_clip() -> None:
    agent = make_agent(std_clip=0.3)
    z = torch.randn(4096, LATENT) * 0.01
    with torch.no_grad():
        mean = agent.actor(z)
        smoothed = smoothed_action(agent, z, 100.0, 0)
    diff = (smoothed - mean).abs()
    assert diff.max() <= 0.3 + 1e-6
    # Where mean +- 0.3 stays inside [-1, 1] nothing else clamps: noise of std 100 reaches
    # the clip (unless |N(0, 1)| < 0.003, about 0.2% of the draws).
    inside = mean.abs() < 0.69
    assert inside.sum() > 1000
    at_clip = (diff[inside] - 0.3).abs() < 1e-6
    assert at_clip.float().mean() > 0.99
    # Small std: Gaussian noise of that std, not clipped.
    with torch.no_grad():
        small = smoothed_action(agent, z, 0.01, 1) - mean
    assert small.std().item() == pytest.approx(0.01, rel=0.1)
    assert small.abs().max() < 0.3


def test_straight_through_clamp_clamps_forward_and_passes_gradient_back() -> None:
    x = torch.tensor([-1.7, -0.2, 0.9, 1.3], requires_grad=True)
    y = straight_through_clamp(x)
    assert y.tolist() == pytest.approx([-1.0, -0.2, 0.9, 1.0])
    (y * torch.tensor([1.0, 2.0, 3.0, 4.0])).sum().backward()
    assert x.grad.tolist() == [1.0, 2.0, 3.0, 4.0]  # a hard clamp: [0, 2, 3, 0]


def noise_past_the_bound(margin: float, std: float) -> int:
    """A generator seed whose first draw puts ``mean = 1 - margin`` past 1 in every dimension."""
    for seed in range(1000):
        noise = torch.randn((1, ACTION_DIM), generator=torch.Generator().manual_seed(seed))
        if (noise * std).min() > margin:
            return seed
    raise AssertionError("no such seed")


def test_actor_gradient_flows_through_samples_pushed_past_the_bound() -> None:
    agent = make_agent(std_clip=0.3)
    mean = 0.95
    with torch.no_grad():  # the actor's mean action is 0.95 in every dimension, for any z
        agent.actor.head[-1].weight.zero_()
        agent.actor.head[-1].bias.fill_(math.atanh(mean))
    z = torch.randn(1, LATENT)
    std = 1.0
    seed = noise_past_the_bound(1.0 - mean, std)
    bias = agent.actor.head[-1].bias

    # The hard clamp (still the critic target's): every sample is past the bound, no gradient.
    hard = smoothed_action(agent, z, std, seed)
    assert torch.equal(hard, torch.ones_like(hard))
    (-torch.min(*agent.critic(z, hard)).mean()).backward()
    assert torch.count_nonzero(bias.grad) == 0
    agent.actor.zero_grad(set_to_none=True)
    agent.critic.zero_grad(set_to_none=True)

    # What the straight-through actor loss must give: dQ/da at the clamped action, times tanh'.
    a = torch.ones(1, ACTION_DIM, requires_grad=True)
    dq_da, = torch.autograd.grad(-torch.min(*agent.critic(z, a)).mean(), a)
    seen: list[torch.Tensor] = []
    hook = agent.critic.register_forward_hook(lambda m, inp, out: seen.append(inp[1].detach()))
    agent.update_actor(z, std, torch.Generator().manual_seed(seed))
    hook.remove()
    assert torch.equal(seen[0], torch.ones(1, ACTION_DIM))  # clamped value forward
    assert torch.count_nonzero(bias.grad) == ACTION_DIM
    torch.testing.assert_close(bias.grad, dq_da[0] * (1 - mean ** 2), rtol=1e-4, atol=1e-7)


def test_critic_target_actions_use_clipped_noise() -> None:
    agent = make_agent(std_clip=0.2)
    batch = make_batch()
    z, z_next = latents(agent, batch)
    seen: list[torch.Tensor] = []
    hook = agent.critic_target.register_forward_hook(lambda m, inp, out: seen.append(inp[1]))
    agent.update_critic(z, z_next, batch, 50.0, torch.Generator().manual_seed(0))
    hook.remove()
    with torch.no_grad():
        mean = agent.actor(z_next)
    assert len(seen) == 1
    assert (seen[0] - mean).abs().max() <= 0.2 + 1e-6
    assert seen[0].abs().max() <= 1.0


# ---------------------------------------------------------------------- n-step target
def expected_critic_loss(agent: Agent, batch: Batch, z: torch.Tensor,
                         z_next: torch.Tensor) -> float:
    with torch.no_grad():
        q1, q2 = agent.critic(z, batch.actions[0])
        t1, t2 = agent.critic_target(z_next, agent.actor(z_next))  # std 0: no noise
        target = batch.nstep_reward + batch.nstep_discount * torch.min(t1, t2)
        return float(((q1 - target) ** 2).mean() + ((q2 - target) ** 2).mean())


@pytest.mark.parametrize("discount", [0.0, 0.99 ** 3])
def test_critic_regresses_on_nstep_target(discount: float) -> None:
    agent = make_agent()
    with torch.no_grad():  # give the target critic large values, so bootstrapping shows
        agent.critic_target.q1[-1].bias.fill_(50.0)
        agent.critic_target.q2[-1].bias.fill_(40.0)
    batch = make_batch(discount=discount)
    z, z_next = latents(agent, batch)
    expected = expected_critic_loss(agent, batch, z, z_next)
    with torch.no_grad():
        q1, q2 = agent.critic(z, batch.actions[0])
    reward_only = float(((q1 - batch.nstep_reward) ** 2).mean()
                        + ((q2 - batch.nstep_reward) ** 2).mean())
    metrics = agent.update_critic(z, z_next, batch, 0.0, None)
    assert metrics["loss/critic"] == pytest.approx(expected, rel=1e-5)
    if discount == 0.0:
        # Terminal: the target is the n-step reward alone, whatever the target critic says.
        assert metrics["loss/critic"] == pytest.approx(reward_only, rel=1e-5)
    else:
        assert metrics["loss/critic"] > 1000  # bootstrapped on about 0.97 * 40


# ------------------------------------------------------------------------- acting / NaN
def test_act_is_bounded_and_deterministic_without_std() -> None:
    agent = make_agent()
    obs = torch.randn(OBS_DIM) * 10
    a = agent.act(obs)
    assert a.shape == (ACTION_DIM,) and torch.equal(a, agent.act(obs))
    noisy = agent.act(obs, std=5.0, generator=torch.Generator().manual_seed(0))
    assert noisy.abs().max() <= 1.0 and not torch.equal(noisy, a)


def test_nan_loss_raises_naming_the_loss_and_steps_nothing() -> None:
    agent = make_agent()
    batch = make_batch()
    batch.rewards[0, 0] = float("nan")
    before = params(agent.model)
    with pytest.raises(NonFiniteLossError, match=r"loss/consistency is nan"):
        agent.update(batch)
    assert_same(before, params(agent.model))


def test_inf_critic_loss_names_the_critic() -> None:
    agent = make_agent()
    batch = make_batch()
    batch.nstep_reward[0] = float("inf")
    z, z_next = latents(agent, batch)
    before = params(agent.critic)
    with pytest.raises(NonFiniteLossError, match=r"loss/critic is inf"):
        agent.update_critic(z, z_next, batch, 0.0, None)
    assert_same(before, params(agent.critic))
