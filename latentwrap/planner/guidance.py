"""Policy guidance of MPPI (the paper's TCRL-mppi ablation): a DDPG actor proposes part of the
sampled trajectories and a twin critic values where every trajectory ends.

:class:`ActorFn` and :class:`CriticFn` say what the planner calls; :class:`latentwrap.policy.Actor`
and :class:`latentwrap.policy.Critic` (the networks a DDPG run stores in its checkpoint) are one
implementation, any callables of the same shapes another.

Example:
    >>> import torch
    >>> guide = PolicyGuidance(lambda z: torch.zeros(len(z), 1),
    ...                        lambda z, a: (z.sum(1), z.sum(1) + 1), action_dim=1)
    >>> guide.terminal_value(torch.ones(2, 3)).tolist()
    [3.0, 3.0]
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import torch

from latentwrap.checkpoint.format import Checkpoint
from latentwrap.model import WorldModel
from latentwrap.policy import load_policy

__all__ = ["ActorFn", "CriticFn", "PolicyGuidance"]


class ActorFn(Protocol):
    """A deterministic policy on latents: ``(B, latent_dim) -> (B, action_dim)`` in ``[-1, 1]``."""

    def __call__(self, z: torch.Tensor) -> torch.Tensor: ...


class CriticFn(Protocol):
    """Twin Q-functions on latents: ``(z (B, latent_dim), a (B, action_dim)) -> (q1, q2)``.

    Each Q has ``B`` elements (shape ``(B,)`` or ``(B, 1)``).
    """

    def __call__(self, z: torch.Tensor, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]: ...


class PolicyGuidance:
    """An actor and a critic as the planner uses them, with their outputs' shapes checked.

    Args:
        actor: ``z -> a``.
        critic: ``(z, a) -> (q1, q2)``.
        action_dim: The model's action size, which the actor must return.
    """

    def __init__(self, actor: ActorFn, critic: CriticFn, action_dim: int) -> None:
        self.actor = actor
        self.critic = critic
        self.action_dim = action_dim

    @classmethod
    def from_arguments(
        cls,
        ckpt: Checkpoint,
        enabled: bool,
        actor: Callable | None,
        critic: Callable | None,
    ) -> PolicyGuidance | None:
        """The guidance the controller's arguments ask for, or ``None`` when it is off.

        An actor or critic not given is the one stored in the checkpoint (``actor.*``,
        ``critic.*`` tensors of a DDPG run).

        Raises:
            TypeError: For an actor or critic that is not callable.
            ValueError: For an actor or critic given while ``enabled`` is False, or guidance that
                needs stored networks the checkpoint does not hold.
        """
        if not enabled:
            if actor is not None or critic is not None:
                raise ValueError(
                    "actor/critic were given but policy_guidance=False; pass "
                    "policy_guidance=True to guide the planner with them"
                )
            return None
        for name, fn in (("actor", actor), ("critic", critic)):
            if fn is not None and not callable(fn):
                raise TypeError(f"{name} must be callable, got {type(fn).__name__}")
        action_dim = ckpt.model.action_dim
        if actor is not None and critic is not None:
            return cls(actor, critic, action_dim)
        missing = [p for p in ("actor", "critic") if p not in cls.stored(ckpt)]
        if missing:
            raise ValueError(
                "policy_guidance=True needs a DDPG actor and critic, but the checkpoint holds no "
                + " and no ".join(f"'{p}.*' tensors" for p in missing)
                + "; pass actor= and critic= callables, use a checkpoint trained with the DDPG "
                "agent, or set policy_guidance=False (planning only)"
            )
        stored_actor, stored_critic = load_policy(ckpt)
        return cls(actor or stored_actor, critic or stored_critic, action_dim)

    @staticmethod
    def stored(ckpt: Checkpoint) -> set[str]:
        """Which of ``"actor"`` and ``"critic"`` the checkpoint holds (a DDPG run holds both)."""
        return {p for p in ("actor", "critic") if any(k.startswith(p + ".") for k in ckpt.tensors)}

    def act(self, z: torch.Tensor) -> torch.Tensor:
        """The actor's actions ``(B, action_dim)`` for latents ``(B, latent_dim)``.

        Raises:
            ValueError: If the actor returns another number of actions or another size.
        """
        a = self.actor(z)
        if a.shape[0] != z.shape[0] or a.numel() != z.shape[0] * self.action_dim:
            raise ValueError(
                f"actor returned shape {tuple(a.shape)} for {z.shape[0]} latents; expected "
                f"({z.shape[0]}, {self.action_dim})"
            )
        return a.reshape(z.shape[0], self.action_dim)

    def terminal_value(self, z: torch.Tensor) -> torch.Tensor:
        """``min(q1, q2)(z, actor(z))``, shape ``(B,)``: the value of ending a plan at ``z``."""
        q1, q2 = self.critic(z, self.act(z))
        return torch.minimum(q1.reshape(-1), q2.reshape(-1))

    def trajectories(
        self,
        model: WorldModel,
        z0: torch.Tensor,
        samples: int,
        horizon: int,
        noise_std: float,
        generator: torch.Generator,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Action sequences ``(N, samples, horizon, A)`` from the actor rolled through ``model``.

        Each step adds Gaussian noise of std ``noise_std`` to the actor's action and clamps it to
        ``[-1, 1]``. Also returns an ``(N, samples)`` mask of the sequences where the actor gave a
        non-finite action; those actions are zeroed (so that weight 0 times NaN cannot poison a
        refit) and the caller scores the sequences ``-inf``.
        """
        n, device = z0.shape[0], z0.device
        z = z0.repeat_interleave(samples, dim=0)
        out = torch.empty(n * samples, horizon, self.action_dim, device=device)
        for t in range(horizon):
            a = self.act(z)
            noise = torch.randn(a.shape, generator=generator, device=device)
            out[:, t] = (a + noise_std * noise).clamp_(-1.0, 1.0)
            if t < horizon - 1:
                z = model.next(z, out[:, t])
        out = out.view(n, samples, horizon, self.action_dim)
        bad = ~torch.isfinite(out).flatten(2).all(dim=2)
        return out.nan_to_num_(nan=0.0, posinf=0.0, neginf=0.0), bad
