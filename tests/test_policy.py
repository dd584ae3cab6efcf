"""The stored DDPG actor and critic load without side effects on the user's torch state."""

from __future__ import annotations

import torch

from latentwrap import load_checkpoint
from latentwrap.policy import load_policy


def test_loading_the_policy_leaves_the_global_rng_alone() -> None:
    ckpt = load_checkpoint("cartpole-swingup")
    torch.manual_seed(0)
    expected = torch.rand(4)
    torch.manual_seed(0)
    actor, critic = load_policy(ckpt)
    assert torch.equal(torch.rand(4), expected)
    # the stored values, not a fresh initialisation
    assert torch.equal(actor.trunk[0].weight, ckpt.tensors["actor.trunk.0.weight"])


def test_the_policy_is_float32_under_a_float64_default() -> None:
    ckpt = load_checkpoint("cartpole-swingup")
    before = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    try:
        actor, critic = load_policy(ckpt)
    finally:
        torch.set_default_dtype(before)
    z = torch.zeros(2, ckpt.model.latent_dim)
    a = actor(z)
    assert a.dtype == torch.float32 and a.shape == (2, ckpt.model.action_dim)
    assert all(p.dtype == torch.float32 for p in critic.parameters())
