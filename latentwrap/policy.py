"""The DDPG actor and twin critic that act on latents, and loading them from a checkpoint.

The pretraining pipeline trains them (``pretrain/agent.py``); the library keeps their definition
so a checkpoint's ``actor.*`` / ``critic.*`` tensors can be used without ``pretrain`` (policy
guidance of :class:`latentwrap.planner.controller.MPPIController`).

Example:
    >>> import torch
    >>> actor, critic = Actor(8, 2, hidden_dim=16), Critic(8, 2, hidden_dim=16)
    >>> z = torch.zeros(3, 8)
    >>> tuple(actor(z).shape), tuple(critic(z, actor(z))[0].shape)
    ((3, 2), (3,))
"""

from __future__ import annotations

import os

import torch
from torch import nn

from latentwrap.checkpoint.format import Checkpoint, load_checkpoint
from latentwrap.layers import mlp, orthogonal_init_, shared_input_mlps

__all__ = ["Actor", "Critic", "load_policy"]


def _trunk(in_dim: int, width: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(in_dim, width), nn.LayerNorm(width), nn.Tanh())


class Actor(nn.Module):
    """``z -> tanh(mean action)``: ``Linear -> LayerNorm -> Tanh``, then an ELU MLP."""

    def __init__(self, latent_dim: int, action_dim: int, hidden_dim: int = 512) -> None:
        super().__init__()
        self.trunk = _trunk(latent_dim, hidden_dim)
        self.head = mlp(hidden_dim, (hidden_dim,), action_dim)
        self.apply(orthogonal_init_)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """Mean action in ``[-1, 1]``."""
        return torch.tanh(self.head(self.trunk(z)))


class Critic(nn.Module):
    """Twin Q heads over a shared ``Linear -> LayerNorm -> Tanh`` layer of ``concat(z, a)``.

    With ``separate_trunks``, each head reads its own such layer (``trunk`` for Q1, ``trunk2``
    for Q2), as TD3's two independent critics do; the authors' TCRL shares one.
    """

    def __init__(self, latent_dim: int, action_dim: int, hidden_dim: int = 512, *,
                 separate_trunks: bool = False) -> None:
        super().__init__()
        self.trunk = _trunk(latent_dim + action_dim, hidden_dim)
        self.trunk2 = _trunk(latent_dim + action_dim, hidden_dim) if separate_trunks else None
        self.q1 = mlp(hidden_dim, (hidden_dim,), 1)
        self.q2 = mlp(hidden_dim, (hidden_dim,), 1)
        self.apply(orthogonal_init_)

    #: Run the first layers of the two Q heads, which read the same trunk output, as one
    #: product (:func:`latentwrap.model.shared_input_mlps`; the same numbers to float rounding).
    #: Off by default, like :attr:`latentwrap.model.WorldModel.fuse_heads`; no effect with
    #: separate trunks, whose heads read different inputs.
    fuse_heads: bool = False

    def forward(self, z: torch.Tensor, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(q1, q2)``, each of shape ``z.shape[:-1]``."""
        x = torch.cat([z, a], dim=-1)
        h = self.trunk(x)
        if self.trunk2 is not None:
            q1, q2 = self.q1(h), self.q2(self.trunk2(x))
        elif self.fuse_heads:
            q1, q2 = shared_input_mlps(h, (self.q1, self.q2))
        else:
            q1, q2 = self.q1(h), self.q2(h)
        return q1.squeeze(-1), q2.squeeze(-1)


def load_policy(ckpt: str | os.PathLike | Checkpoint) -> tuple[Actor, Critic]:
    """The actor and critic stored in a checkpoint, in eval mode, on the checkpoint's device.

    Args:
        ckpt: A loaded :class:`latentwrap.checkpoint.Checkpoint` (or a path).

    Raises:
        ValueError: If the checkpoint holds no ``actor.*`` or ``critic.*`` tensors.
    """
    ckpt = ckpt if isinstance(ckpt, Checkpoint) else load_checkpoint(ckpt)
    parts = {}
    for name in ("actor", "critic"):
        prefix = name + "."
        state = {k[len(prefix):]: v for k, v in ckpt.tensors.items() if k.startswith(prefix)}
        if not state:
            raise ValueError(f"the checkpoint holds no '{prefix}*' tensors; it was not trained "
                             "with the DDPG agent (python -m pretrain --mode ddpg)")
        parts[name] = state
    latent, action = ckpt.model.latent_dim, ckpt.model.action_dim
    try:
        hidden = int(parts["actor"]["trunk.0.weight"].shape[0])
        separate = any(k.startswith("trunk2.") for k in parts["critic"])
        device = next(ckpt.model.parameters()).device
        # Built on the meta device, then given memory: no random initialisation (torch's global
        # RNG is left as it was), and float32 whatever torch's default dtype is.
        with torch.device("meta"):
            actor = Actor(latent, action, hidden).float()
            critic = Critic(latent, action, hidden, separate_trunks=separate).float()
        actor, critic = actor.to_empty(device=device), critic.to_empty(device=device)
        actor.load_state_dict(parts["actor"])
        critic.load_state_dict(parts["critic"])
    except (KeyError, RuntimeError) as exc:
        raise ValueError(f"the checkpoint's actor/critic tensors do not match latentwrap's "
                         f"Actor/Critic ({exc}); was it written by another tool?") from exc
    return actor.eval(), critic.eval()
