"""The twin critic's trunk: shared by both Q heads (the authors' TCRL) or one per head
(``separate_critic_trunks``), and checkpoints of either loading back."""

from __future__ import annotations

import torch

from latentwrap.checkpoint.format import load_checkpoint
from latentwrap.policy import Critic, load_policy
from pretrain.config import Config
from pretrain.trainer import Trainer


def _perturbed_outputs(critic: Critic, name: str) -> tuple[bool, bool]:
    """Whether q1 and q2 change when the parameters under ``name`` are perturbed."""
    z, a = torch.randn(4, 6), torch.randn(4, 2)
    q1, q2 = critic(z, a)
    with torch.no_grad():
        for p in getattr(critic, name).parameters():
            p.add_(0.5)
    p1, p2 = critic(z, a)
    return not torch.equal(q1, p1), not torch.equal(q2, p2)


def test_shared_trunk_feeds_both_heads_and_separate_trunks_one_each() -> None:
    torch.manual_seed(0)
    shared = Critic(6, 2, hidden_dim=16)
    assert shared.trunk2 is None
    assert not any(k.startswith("trunk2.") for k in shared.state_dict())
    assert _perturbed_outputs(shared, "trunk") == (True, True)

    separate = Critic(6, 2, hidden_dim=16, separate_trunks=True)
    assert _perturbed_outputs(separate, "trunk") == (True, False)
    assert _perturbed_outputs(separate, "trunk2") == (False, True)


def test_separate_trunks_ignore_fuse_heads() -> None:
    torch.manual_seed(0)
    critic = Critic(6, 2, hidden_dim=16, separate_trunks=True)
    z, a = torch.randn(5, 6), torch.randn(5, 2)
    plain = critic(z, a)
    critic.fuse_heads = True
    fused = critic(z, a)
    assert all(torch.equal(x, y) for x, y in zip(plain, fused, strict=True))


def test_a_run_with_separate_trunks_trains_them_and_its_checkpoint_loads_them(tmp_path) -> None:
    cfg = Config(env="Pendulum-v1", steps=120, eval_every=120, eval_episodes=1, seed_episodes=0,
                 batch_size=8, hidden_dim=16, separate_critic_trunks=True, out=str(tmp_path))
    trainer = Trainer(cfg, progress=False)
    for critic in (trainer.agent.critic, trainer.agent.critic_target):
        assert critic.trunk2 is not None
    start = {k: v.clone() for k, v in trainer.agent.critic.trunk2.state_dict().items()}
    trainer.run()
    trained = trainer.agent.critic.trunk2.state_dict()
    assert any(not torch.equal(start[k], trained[k]) for k in start)  # the optimiser steps it

    ckpt = load_checkpoint(tmp_path)
    _, critic = load_policy(ckpt)
    assert critic.trunk2 is not None
    z, a = torch.randn(3, ckpt.model.latent_dim), torch.rand(3, 1) * 2 - 1
    with torch.no_grad():
        ours = trainer.agent.critic.eval()(z, a)
    assert all(torch.allclose(x, y) for x, y in zip(critic(z, a), ours, strict=True))
