"""The TCRL world model: encoders, latent dynamics, reward, inverse dynamics, and its loss.

The model maps an observation to a latent ``z`` with an online encoder, predicts the next latent
and the reward from ``(z, a)``, and is trained by :func:`consistency_loss` against a momentum
(EMA) copy of the encoder. Actions are always normalised to ``[-1, 1]``.

Example:
    >>> import torch
    >>> from latentwrap.model import WorldModel
    >>> model = WorldModel(obs_shape=(5,), action_dim=1, latent_dim=8, hidden_dims=(32, 32))
    >>> z = model.encode(torch.zeros(4, 5))
    >>> tuple(z.shape)
    (4, 8)
    >>> latents, rewards = model.rollout(z, torch.zeros(3, 4, 1))
    >>> tuple(latents.shape), tuple(rewards.shape)
    ((3, 4, 8), (3, 4))
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from latentwrap.layers import mlp, orthogonal_init_, shared_input_mlps

__all__ = ["PixelEncoder", "WorldModel", "consistency_loss"]


class PixelEncoder(nn.Module):
    """DrQ-style convolutions over stacked uint8 frames, then a linear map to the latent.

    The flattened convolution size is found by a dummy forward pass, so any image size works.

    Args:
        obs_shape: ``(channels, height, width)``, channels = 3 * frames stacked.
        latent_dim: Size of the latent.
        channels: Filters per convolution.

    Example:
        >>> enc = PixelEncoder((9, 64, 64), latent_dim=50)
        >>> tuple(enc(torch.zeros(2, 9, 64, 64, dtype=torch.uint8)).shape)
        (2, 50)
    """

    def __init__(self, obs_shape: Sequence[int], latent_dim: int, channels: int = 32) -> None:
        super().__init__()
        c = obs_shape[0]
        self.convs = nn.Sequential(
            nn.Conv2d(c, channels, 3, stride=2), nn.ReLU(),
            nn.Conv2d(channels, channels, 3, stride=1), nn.ReLU(),
            nn.Conv2d(channels, channels, 3, stride=1), nn.ReLU(),
            nn.Conv2d(channels, channels, 3, stride=1), nn.ReLU(),
            nn.Flatten(),
        )
        with torch.no_grad():
            n_flat = self.convs(torch.zeros(1, *obs_shape)).shape[1]
        self.head = nn.Linear(n_flat, latent_dim)
        self.apply(orthogonal_init_)

    #: Frames per convolution call: a large batch (the momentum encoder sees batch x horizon
    #: frames) is encoded in slices this size, which keeps each activation small enough for the
    #: allocator to reuse its memory instead of asking the system for more at every call.
    chunk: int = 128

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Encodes a batch ``(B, C, H, W)`` of uint8 (or 0-255 float) frames."""
        if obs.shape[0] > self.chunk:
            return torch.cat([self(part) for part in obs.split(self.chunk)])
        # Channels-last activations are the layout oneDNN's CPU convolutions run fastest in
        # (forward and backward, fp32 and bf16); the weights keep the default layout.
        x = (obs.float() / 255.0 - 0.5).contiguous(memory_format=torch.channels_last)
        return self.head(self.convs(x))


class WorldModel(nn.Module):
    """Encoder, momentum encoder, latent dynamics, reward and optional inverse dynamics.

    Args:
        obs_shape: Shape of one (flattened) observation: ``(obs_dim,)`` for state inputs,
            ``(channels, height, width)`` for stacked pixel frames.
        action_dim: Size of the (normalised, ``[-1, 1]``) action.
        latent_dim: Size of the latent ``z`` (50; 100 for Dog and Humanoid).
        hidden_dims: Hidden widths of every MLP.
        inverse_dynamics: Adds ``g(z_t, z_{t+1}) -> a_t``.

    Raises:
        ValueError: For a non-positive size, or an ``obs_shape`` that is neither 1-D nor 3-D.

    Example:
        >>> model = WorldModel(obs_shape=(3,), action_dim=2, latent_dim=4, hidden_dims=(8,))
        >>> z = model.encode(torch.ones(1, 3))
        >>> a = torch.zeros(1, 2)
        >>> tuple(model.next(z, a).shape), tuple(model.reward(z, a).shape)
        ((1, 4), (1,))
    """

    def __init__(
        self,
        obs_shape: Sequence[int],
        action_dim: int,
        *,
        latent_dim: int = 50,
        hidden_dims: Sequence[int] = (512, 512),
        inverse_dynamics: bool = False,
    ) -> None:
        super().__init__()
        obs_shape = tuple(int(s) for s in obs_shape)
        if len(obs_shape) not in (1, 3) or min(obs_shape) <= 0:
            raise ValueError(
                f"obs_shape must be (obs_dim,) or (channels, height, width) with positive sizes, "
                f"got {obs_shape}"
            )
        for name, value in (("action_dim", action_dim), ("latent_dim", latent_dim)):
            if int(value) <= 0:
                raise ValueError(f"{name} must be positive, got {value}")
        if any(int(h) <= 0 for h in hidden_dims):
            raise ValueError(f"hidden_dims must all be positive, got {tuple(hidden_dims)}")
        self.obs_shape = obs_shape
        self.action_dim = int(action_dim)
        self.latent_dim = int(latent_dim)
        self.hidden_dims = tuple(int(h) for h in hidden_dims)
        self.pixels = len(obs_shape) == 3

        if self.pixels:
            self.encoder: nn.Module = PixelEncoder(obs_shape, self.latent_dim)
        else:
            self.encoder = mlp(obs_shape[0], self.hidden_dims, self.latent_dim)
        self.momentum_encoder = copy.deepcopy(self.encoder).requires_grad_(False)
        za = self.latent_dim + self.action_dim
        self.dynamics = mlp(za, self.hidden_dims, self.latent_dim)
        self.reward_head = mlp(za, self.hidden_dims, 1)
        self.inverse_dynamics = (
            mlp(2 * self.latent_dim, self.hidden_dims, self.action_dim)
            if inverse_dynamics
            else None
        )

    def config(self) -> dict:
        """JSON-serialisable constructor arguments: ``WorldModel(**model.config())`` rebuilds it."""
        return {
            "obs_shape": list(self.obs_shape),
            "action_dim": self.action_dim,
            "latent_dim": self.latent_dim,
            "hidden_dims": list(self.hidden_dims),
            "inverse_dynamics": self.inverse_dynamics is not None,
        }

    def encode(self, obs: torch.Tensor, *, momentum: bool = False) -> torch.Tensor:
        """Latent of a batch of observations, ``(..., *obs_shape) -> (..., latent_dim)``.

        Args:
            obs: Observations; leading dimensions are kept.
            momentum: Use the momentum (EMA) encoder instead of the online one.
        """
        encoder = self.momentum_encoder if momentum else self.encoder
        lead = obs.shape[: obs.dim() - len(self.obs_shape)]
        z = encoder(obs.reshape(-1, *self.obs_shape))
        return z.reshape(*lead, self.latent_dim)

    def next(self, z: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """Predicted next latent ``d(z, a)``."""
        return self.dynamics(torch.cat([z, a], dim=-1))

    def reward(self, z: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """Predicted reward ``r(z, a)``, shape ``z.shape[:-1]``."""
        return self.reward_head(torch.cat([z, a], dim=-1)).squeeze(-1)

    #: Run the first layers of the dynamics and the reward head, which both read ``(z, a)``, as
    #: one product in :meth:`step` (:func:`shared_input_mlps`; the same numbers to float
    #: rounding). Off by default: on a 2-core AVX2 CPU it did not pay (docs/benchmarks.md).
    fuse_heads: bool = False

    def step(self, z: torch.Tensor, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Next latent and reward from one concatenation of ``(z, a)``."""
        za = torch.cat([z, a], dim=-1)
        if self.fuse_heads:
            z_next, r = shared_input_mlps(za, (self.dynamics, self.reward_head))
            return z_next, r.squeeze(-1)
        return self.dynamics(za), self.reward_head(za).squeeze(-1)

    def rollout(
        self, z: torch.Tensor, actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Rolls the latent model forward, feeding each prediction back (never re-encoding).

        Args:
            z: Start latents ``(B, latent_dim)``.
            actions: ``(H, B, action_dim)``.

        Returns:
            ``(latents, rewards)``: predicted ``z_{t+1..t+H}`` of shape ``(H, B, latent_dim)`` and
            rewards ``r_{t..t+H-1}`` of shape ``(H, B)``.
        """
        latents, rewards = [], []
        for a in actions.unbind(0):
            z, r = self.step(z, a)
            latents.append(z)
            rewards.append(r)
        return torch.stack(latents), torch.stack(rewards)

    def inverse(self, z: torch.Tensor, z_next: torch.Tensor) -> torch.Tensor:
        """Predicted action ``g(z_t, z_{t+1})`` in ``[-1, 1]``; needs ``inverse_dynamics=True``."""
        if self.inverse_dynamics is None:
            raise RuntimeError("this model has no inverse-dynamics head; build it with "
                               "inverse_dynamics=True")
        return torch.tanh(self.inverse_dynamics(torch.cat([z, z_next], dim=-1)))

    @torch.no_grad()
    def update_momentum(self, tau: float) -> None:
        """EMA step ``theta_tar <- lerp(theta_tar, theta, tau)`` of the momentum encoder."""
        pairs = zip(self.momentum_encoder.parameters(), self.encoder.parameters(), strict=True)
        for p_tar, p in pairs:
            p_tar.lerp_(p, tau)


def consistency_loss(
    model: WorldModel,
    obs: torch.Tensor,
    actions: torch.Tensor,
    rewards: torch.Tensor,
    *,
    mask: torch.Tensor | None = None,
    rho: float = 0.9,
    state_coef: float = 1.0,
    reward_coef: float = 1.0,
    inverse_coef: float = 1.0,
    kind: str = "cosine",
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The temporal-consistency objective (Eq. 1 of the TCRL paper) over an H-step rollout.

    ``z = e(o_t)``, then for ``h < H``: ``z, r_hat = d(z, a_{t+h}), r(z, a_{t+h})``; each step is
    scored against ``e_tar(o_{t+h+1})`` (no gradient) and the stored reward, weighted ``rho^h``,
    and averaged over the batch.

    Args:
        model: The world model.
        obs: ``(H + 1, B, *obs_shape)`` observations ``o_t .. o_{t+H}``.
        actions: ``(H, B, action_dim)``.
        rewards: ``(H, B)``.
        mask: Optional ``(H, B)`` weights, 0 for steps past the end of an episode.
        rho: Rollout discount.
        state_coef: Weight of the latent term.
        reward_coef: Weight of the reward term.
        inverse_coef: Weight of the inverse-dynamics term (when the model has the head).
        kind: ``"cosine"`` (``2 - 2 cos``, the paper's choice) or ``"mse"`` (ablation).

    Returns:
        ``(loss, parts)``: the weighted sum, and its detached ``state``, ``reward`` (and
        ``inverse``) parts.

    Raises:
        ValueError: For an unknown ``kind`` or mismatched shapes.
    """
    if kind not in ("cosine", "mse"):
        raise ValueError(f"kind must be 'cosine' or 'mse', got {kind!r}")
    if actions.dim() != 3 or actions.shape[0] < 1:
        raise ValueError(
            f"actions must be (H, B, action_dim) with H >= 1, got shape {tuple(actions.shape)}"
        )
    horizon, batch = actions.shape[:2]
    if obs.shape[0] != horizon + 1 or rewards.shape[:1] != (horizon,):
        raise ValueError(
            f"need H + 1 observations and H rewards for H = {horizon} actions, got "
            f"{obs.shape[0]} observations and {rewards.shape[0]} rewards"
        )
    # A (H, B, 1) reward or a (H, 1) mask would silently broadcast against (H, B).
    checks = [("obs.shape[:2]", tuple(obs.shape[:2]), (horizon + 1, batch)),
              ("rewards.shape", tuple(rewards.shape), (horizon, batch))]
    if mask is not None:
        checks.append(("mask.shape", tuple(mask.shape), (horizon, batch)))
    for what, got, want in checks:
        if got != want:
            raise ValueError(
                f"{what} is {got}, expected {want} for actions of shape {tuple(actions.shape)}"
            )
    z0 = model.encode(obs[0])
    with torch.no_grad():
        targets = model.encode(obs[1:], momentum=True)  # all H targets in one call
    latents, predicted = model.rollout(z0, actions)

    if kind == "cosine":
        state_err = 2.0 - 2.0 * F.cosine_similarity(latents, targets, dim=-1, eps=1e-8)
    else:
        state_err = (latents - targets).pow(2).mean(-1)
    reward_err = (predicted - rewards).pow(2)
    weights = rho ** torch.arange(horizon, dtype=latents.dtype, device=latents.device)
    weights = weights.unsqueeze(1) if mask is None else weights.unsqueeze(1) * mask
    state = (weights * state_err).sum() / batch
    reward = (weights * reward_err).sum() / batch
    loss = state_coef * state + reward_coef * reward
    parts = {"state": state.detach(), "reward": reward.detach()}
    if model.inverse_dynamics is not None:
        z_all = torch.cat([z0.unsqueeze(0), model.encode(obs[1:])], dim=0)
        a_hat = model.inverse(z_all[:-1], z_all[1:])
        inv_err = (a_hat - actions).pow(2).mean(-1)
        inv_weights = torch.ones_like(inv_err) if mask is None else mask
        inverse = (inv_weights * inv_err).sum() / batch
        loss = loss + inverse_coef * inverse
        parts["inverse"] = inverse.detach()
    return loss, parts
