"""The TCRL agent: the world model's consistency update and DDPG (n-step, twin Q) on its latents.

Per update, in this order: consistency update of encoder + dynamics + reward, critic update,
actor update, then the EMA updates of the momentum encoder and the target critics. Actor and
critic see latents of the ONLINE encoder, detached: their gradients never reach the encoder.

An update either returns its metrics as floats and raises at once on a NaN/inf loss (the
default), or, with ``lazy=True``, reads nothing back from the device: its metrics stay 0-dim
tensors and finding a non-finite loss is left to the caller (:class:`pretrain.metrics.LazyMetrics`
keeps the flags on the device). Each ``float()`` of a CUDA tensor waits for the GPU, so the
eager update stalls the kernel queue at each of its checks. (Capturing the update in a CUDA
graph would go further; it is not done.)

With ``compile=True`` each stage's loss (and the latents the policy stages see) runs through
``torch.compile``, backward included (:mod:`pretrain.compiled`); the random draws, the gradient
clip and the optimiser steps stay eager, so both ways give the same numbers up to float
rounding.

Example:
    >>> import torch
    >>> from pretrain.agent import Agent
    >>> agent = Agent(obs_shape=(4,), action_dim=2, latent_dim=8, hidden_dim=32)
    >>> agent.act(torch.zeros(4), std=0.5).shape
    torch.Size([2])
"""

from __future__ import annotations

import contextlib
from collections.abc import Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from latentwrap.errors import NonFiniteLossError
from latentwrap.model import WorldModel, consistency_loss
from latentwrap.policy import Actor, Critic
from pretrain.compiled import CompiledLosses

__all__ = ["Actor", "Critic", "Agent", "Metrics", "NonFiniteLossError", "linear_schedule",
           "model_optimizer", "straight_through_clamp"]

#: An update's metrics: floats, or 0-dim tensors still on the device (``lazy=True``).
Metrics = dict[str, Any]


def linear_schedule(init: float, final: float, duration: int, step: int) -> float:
    """``init`` to ``final`` linearly over ``duration`` steps, then ``final``.

    Example:
        >>> linear_schedule(1.0, 0.1, 100, 50)
        0.55
    """
    mix = min(max(step / max(duration, 1), 0.0), 1.0)
    return init + mix * (final - init)


def straight_through_clamp(x: torch.Tensor, low: float = -1.0, high: float = 1.0
                           ) -> torch.Tensor:
    """``x`` clamped to ``[low, high]`` in the forward pass, the identity in the backward pass.

    A hard clamp passes no gradient to an element past the bound; this one passes the gradient
    of the clamped value on unchanged (a straight-through estimator), as the authors' actor
    loss does.

    Example:
        >>> x = torch.tensor([0.5, 1.5], requires_grad=True)
        >>> y = straight_through_clamp(x)
        >>> y.sum().backward()
        >>> y.tolist(), x.grad.tolist()
        ([0.5, 1.0], [1.0, 1.0])
    """
    return x - x.detach() + x.detach().clamp(low, high)


def model_optimizer(model: WorldModel, *, lr: float, weight_decay: float) -> torch.optim.Adam:
    """Adam over the world model's trained parameters, in two parameter groups.

    - group 0, ``decayed`` (``weight_decay``): the encoder, the dynamics and the reward head,
      i.e. the encoder plus the whole latent model (the authors' "transition"), as the authors
      decay them;
    - group 1, ``not decayed`` (weight decay 0): the inverse-dynamics head when the model has
      one (the authors' code has none), else empty.

    The momentum encoder is not in either: no gradient trains it. The flat parameter order
    (encoder, dynamics, reward head, inverse dynamics) is the order of earlier versions, which
    put the reward head in group 1; :func:`pretrain.resume.optimizer_from_tensors` loads their
    states into these groups.

    Example:
        >>> model = WorldModel((4,), 2, latent_dim=8, hidden_dims=(16, 16))
        >>> [g["weight_decay"] for g in model_optimizer(model, lr=1e-3,
        ...                                              weight_decay=1e-6).param_groups]
        [1e-06, 0.0]
    """
    decayed = [*model.encoder.parameters(), *model.dynamics.parameters(),
               *model.reward_head.parameters()]
    plain = [] if model.inverse_dynamics is None else list(model.inverse_dynamics.parameters())
    return torch.optim.Adam([{"params": decayed, "weight_decay": weight_decay},
                             {"params": plain, "weight_decay": 0.0}], lr=lr)


class Agent:
    """World model plus DDPG actor/critic, with their optimisers and update rule.

    Args:
        obs_shape: Model input shape (flattened state, or stacked frames).
        action_dim: Action size (actions are normalised to ``[-1, 1]``).
        latent_dim: Latent size.
        hidden_dim: Width of all MLPs.
        lr: Adam learning rate.
        weight_decay: Adam weight decay of the world model's encoder, dynamics and reward head
            (see :func:`model_optimizer`).
        grad_clip: Global grad-norm clip of the world model.
        horizon, rho, state_coef, reward_coef, loss: The consistency objective.
        tau: EMA rate of momentum encoder and target critic.
        gamma: Discount (the buffer applies it to the n-step returns).
        std_clip: Clip of the target-policy smoothing noise.
        inverse_dynamics: Adds the inverse-dynamics head to the model.
        policy: Train actor and critic (``False`` in TCRL-dynamics mode).
        augment: Optional function applied to observation batches (pixels: random shift).
        bf16: bfloat16 autocast for the forward passes.
        compile: Run the stages' losses through ``torch.compile`` (see :mod:`pretrain.compiled`;
            eager, with a warning, where compilation fails).
        fuse_heads: Sets ``fuse_heads`` of the world model and the critics (one product for the
            first layers of nets that read the same input).
        separate_critic_trunks: Each Q head its own first layer (``Critic(separate_trunks=)``).
        device: Torch device.
    """

    def __init__(
        self,
        obs_shape: Sequence[int],
        action_dim: int,
        *,
        latent_dim: int = 50,
        hidden_dim: int = 512,
        lr: float = 3e-4,
        weight_decay: float = 1e-6,
        grad_clip: float = 10.0,
        horizon: int = 5,
        rho: float = 0.9,
        state_coef: float = 1.0,
        reward_coef: float = 1.0,
        loss: str = "cosine",
        tau: float = 0.005,
        gamma: float = 0.99,
        std_clip: float = 0.3,
        inverse_dynamics: bool = False,
        policy: bool = True,
        augment: Any = None,
        bf16: bool = False,
        compile: bool = False,
        fuse_heads: bool = False,
        separate_critic_trunks: bool = False,
        device: str | torch.device = "cpu",
    ) -> None:
        self.device = torch.device(device)
        self.action_dim = action_dim
        self.model = WorldModel(
            obs_shape, action_dim, latent_dim=latent_dim, hidden_dims=(hidden_dim, hidden_dim),
            inverse_dynamics=inverse_dynamics,
        ).to(self.device)
        self.model_optim = model_optimizer(self.model, lr=lr, weight_decay=weight_decay)
        self.policy = policy
        if policy:
            self.actor = Actor(latent_dim, action_dim, hidden_dim).to(self.device)
            critic = dict(separate_trunks=separate_critic_trunks)
            self.critic = Critic(latent_dim, action_dim, hidden_dim, **critic).to(self.device)
            self.critic_target = Critic(latent_dim, action_dim, hidden_dim, **critic
                                        ).to(self.device)
            self.critic_target.load_state_dict(self.critic.state_dict())
            self.critic_target.requires_grad_(False)
            self.actor_optim = torch.optim.Adam(self.actor.parameters(), lr=lr)
            self.critic_optim = torch.optim.Adam(self.critic.parameters(), lr=lr)
        for module in self.modules().values():
            module.fuse_heads = fuse_heads
        self.grad_clip = grad_clip
        self.horizon = horizon
        self.rho = rho
        self.state_coef = state_coef
        self.reward_coef = reward_coef
        self.loss_kind = loss
        self.tau = tau
        self.gamma = gamma
        self.std_clip = std_clip
        self.augment = augment
        self.bf16 = bf16
        losses = {"model": self._model_loss}
        if policy:
            losses.update(latents=self._policy_latents, critic=self._critic_loss,
                          actor=self._actor_loss)
        #: the stages' loss functions, compiled with ``compile`` (until compilation fails)
        self.losses = CompiledLosses(losses, enabled=compile, passthrough=(NonFiniteLossError,))

    def _autocast(self) -> contextlib.AbstractContextManager:
        if self.bf16:
            return torch.autocast(self.device.type, dtype=torch.bfloat16)
        return contextlib.nullcontext()

    # ----------------------------------------------------------------------------------- acting
    @torch.no_grad()
    def act(self, obs: torch.Tensor, *, std: float = 0.0,
            generator: torch.Generator | None = None) -> torch.Tensor:
        """Action in ``[-1, 1]`` for one observation: the mean, plus Gaussian noise if ``std``."""
        z = self.model.encode(obs.to(self.device).unsqueeze(0))
        mean = self.actor(z)[0]
        if std > 0:
            noise = torch.randn(mean.shape, generator=generator, device=mean.device)
            mean = (mean + std * noise).clamp(-1.0, 1.0)
        return mean

    def modules(self) -> dict[str, nn.Module]:
        """The trained modules by name (as stored in checkpoints)."""
        mods: dict[str, nn.Module] = {"model": self.model}
        if self.policy:
            mods.update(actor=self.actor, critic=self.critic, critic_target=self.critic_target)
        return mods

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        """The optimisers by name (for resuming)."""
        opts: dict[str, torch.optim.Optimizer] = {"model": self.model_optim}
        if self.policy:
            opts.update(actor=self.actor_optim, critic=self.critic_optim)
        return opts

    # --------------------------------------------------------------------------------- updates
    def update(self, batch: Any, *, std: float = 0.0, generator: torch.Generator | None = None,
               lazy: bool = False) -> Metrics:
        """One full update from a replay batch (on the agent's device).

        Args:
            batch: A :class:`~pretrain.data.batch.Batch`.
            std: Exploration std (the target-policy smoothing noise scale).
            generator: Source of the noise (and of the augmentation).
            lazy: Read nothing back from the device: the metrics stay 0-dim tensors (except
                ``train/std``) and no loss is checked; a non-finite loss then steps the
                optimisers, and the caller must look for it before keeping the weights.

        Returns:
            A flat dict of floats, or of tensors with ``lazy``.

        Raises:
            NonFiniteLossError: If a loss is NaN or inf (nothing is stepped with it); never with
                ``lazy``.
        """
        obs = batch.obs if self.augment is None else self.augment(batch.obs, generator)
        metrics = self.update_model(obs, batch, lazy=lazy)
        if self.policy:
            nstep_obs = batch.nstep_obs
            if self.augment is not None:
                nstep_obs = self.augment(nstep_obs.unsqueeze(0), generator)[0]
            z, z_next = self.losses.run("latents", (obs[0], nstep_obs), lambda out: out)
            metrics.update(self.update_critic(z, z_next, batch, std, generator, lazy=lazy))
            metrics.update(self.update_actor(z, std, generator, lazy=lazy))
            self.soft_update_critic()
        self.model.update_momentum(self.tau)
        return metrics

    # ------------------------------------------------------------- the stages' loss functions
    # Functions of the modules and of tensors only (the noise is drawn outside), which
    # ``torch.compile`` can take whole.
    def _model_loss(self, obs: torch.Tensor, actions: torch.Tensor, rewards: torch.Tensor,
                    mask: torch.Tensor | None) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        with self._autocast():
            return consistency_loss(
                self.model, obs, actions, rewards, mask=mask, rho=self.rho,
                state_coef=self.state_coef, reward_coef=self.reward_coef, kind=self.loss_kind,
            )

    def _policy_latents(self, obs: torch.Tensor, nstep_obs: torch.Tensor
                        ) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.no_grad(), self._autocast():
            z_both = self.model.encode(torch.cat([obs, nstep_obs])).float()
        return z_both.chunk(2)

    def _critic_loss(self, z: torch.Tensor, z_next: torch.Tensor, action: torch.Tensor,
                     nstep_reward: torch.Tensor, nstep_discount: torch.Tensor,
                     noise: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.no_grad(), self._autocast():
            a_next = self._smooth(self.actor(z_next), noise)
            q1_t, q2_t = self.critic_target(z_next, a_next)
            target = nstep_reward + nstep_discount * torch.min(q1_t, q2_t).float()
        with self._autocast():
            q1, q2 = self.critic(z, action)
            loss = F.mse_loss(q1.float(), target) + F.mse_loss(q2.float(), target)
        return loss, q1.detach().float().mean()

    def _actor_loss(self, z: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        with self._autocast():
            q1, q2 = self.critic(z, self._smooth(self.actor(z), noise, straight_through=True))
            return -torch.min(q1, q2).float().mean()

    # ----------------------------------------------------------------------------- the stages
    def update_model(self, obs: torch.Tensor, batch: Any, *, lazy: bool = False) -> Metrics:
        """The consistency update of encoder, dynamics and reward (and inverse dynamics)."""
        def backward(out: tuple[torch.Tensor, dict[str, torch.Tensor]]
                     ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
            if not lazy:
                _check_finite(out[0], "loss/consistency")
            self.model_optim.zero_grad(set_to_none=True)
            (out[0] / self.horizon).backward()  # the authors scale the gradient by 1/H
            return out

        loss, parts = self.losses.run(
            "model", (obs, batch.actions, batch.rewards, batch.mask), backward)
        grad_norm = nn.utils.clip_grad_norm_(self.model.parameters(), self.grad_clip)
        self.model_optim.step()
        out = {"loss/consistency": loss, "loss/model_grad_norm": grad_norm}
        out.update({f"loss/{k}": v for k, v in parts.items()})
        return _metrics(out, lazy)

    def _noise(self, z: torch.Tensor, std: float, generator: torch.Generator | None
               ) -> torch.Tensor:
        """Gaussian noise of ``std``, one draw per action of a latent batch ``z``."""
        shape = (*z.shape[:-1], self.action_dim)
        return torch.randn(shape, generator=generator, device=z.device) * std

    def _smooth(self, mean: torch.Tensor, noise: torch.Tensor, *,
                straight_through: bool = False) -> torch.Tensor:
        sample = mean + noise.clamp(-self.std_clip, self.std_clip)
        return straight_through_clamp(sample) if straight_through else sample.clamp(-1.0, 1.0)

    def update_critic(self, z: torch.Tensor, z_next: torch.Tensor, batch: Any, std: float,
                      generator: torch.Generator | None, *, lazy: bool = False) -> Metrics:
        """Twin-Q regression on the n-step target ``R + gamma^k min Q_tar(z', pi(z') + eps)``."""
        z, z_next = z.detach(), z_next.detach()  # the critic never trains the encoder
        noise = self._noise(z_next, std, generator)

        def backward(out: tuple[torch.Tensor, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
            if not lazy:
                _check_finite(out[0], "loss/critic")
            self.critic_optim.zero_grad(set_to_none=True)
            out[0].backward()
            return out

        loss, q = self.losses.run("critic", (z, z_next, batch.actions[0], batch.nstep_reward,
                                             batch.nstep_discount, noise), backward)
        self.critic_optim.step()
        return _metrics({"loss/critic": loss, "train/q": q}, lazy)

    def update_actor(self, z: torch.Tensor, std: float, generator: torch.Generator | None, *,
                     lazy: bool = False) -> Metrics:
        """Deterministic policy gradient through ``min(Q1, Q2)``; the critic is not stepped.

        The smoothed action is clamped to ``[-1, 1]`` straight-through: a sample past the bound
        still passes the critic's gradient to the actor."""
        z = z.detach()  # the actor never trains the encoder
        noise = self._noise(z, std, generator)

        def backward(loss: torch.Tensor) -> torch.Tensor:
            if not lazy:
                _check_finite(loss, "loss/actor")
            self.actor_optim.zero_grad(set_to_none=True)
            loss.backward()
            return loss

        self.critic.requires_grad_(False)
        try:
            loss = self.losses.run("actor", (z, noise), backward)
            self.actor_optim.step()
        finally:
            self.critic.requires_grad_(True)
        return {**_metrics({"loss/actor": loss}, lazy), "train/std": float(std)}

    @torch.no_grad()
    def soft_update_critic(self) -> None:
        """EMA of the target critics towards the critics."""
        for p_tar, p in zip(self.critic_target.parameters(), self.critic.parameters(),
                            strict=True):
            p_tar.lerp_(p, self.tau)


def _metrics(values: dict[str, torch.Tensor], lazy: bool) -> Metrics:
    """Detached 0-dim tensors (``lazy``), or their floats."""
    if lazy:
        return {k: v.detach() for k, v in values.items()}
    return {k: float(v.detach()) for k, v in values.items()}


def _check_finite(loss: torch.Tensor, name: str) -> None:
    if not torch.isfinite(loss):
        raise NonFiniteLossError(f"{name} is {float(loss.detach())}")
