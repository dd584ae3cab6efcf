"""MPPI planning over a TCRL world model (TCRL-dynamics), optionally guided by a DDPG agent.

Each plan encodes the observation once, then refines a Gaussian over ``horizon``-step action
sequences for ``iterations`` rounds: sample, roll the latent model out, score, keep the elites,
softmax-weight them, refit mean and std. Every env of a batch is planned in the same tensors.

Example:
    >>> import tempfile, gymnasium as gym
    >>> from latentwrap import WorldModel, save_checkpoint
    >>> from latentwrap.mppi import MPPIController
    >>> env = gym.make("Pendulum-v1")
    >>> model = WorldModel((3,), 1, latent_dim=8, hidden_dims=(16,))
    >>> with tempfile.TemporaryDirectory() as d:
    ...     path = save_checkpoint(d, model, observation_space=env.observation_space,
    ...                            action_space=env.action_space, env_id="Pendulum-v1")
    ...     planner = MPPIController(path, horizon=3, population=16, elites=4, seed=0)
    >>> obs, _ = env.reset(seed=0)
    >>> action = planner.act(obs)
    >>> action.shape, bool(env.action_space.contains(action))
    ((1,), True)
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from latentwrap.actions import recorded_action_bounds
from latentwrap.checkpoint import Checkpoint, load_checkpoint
from latentwrap.encoder import LatentEncoder
from latentwrap.guidance import PolicyGuidance
from latentwrap.rollout import BufferedRollout, discounted_returns
from latentwrap.validation import check_float, check_int

__all__ = ["MPPIController"]


def _refit(
    mean: torch.Tensor,
    std: torch.Tensor,
    elite_actions: torch.Tensor,
    elite_returns: torch.Tensor,
    *,
    temperature: float,
    momentum: float,
    min_std: float,
    max_std: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """One MPPI refit, in place: softmax weights over the elites, then their weighted mean/std.

    Args:
        mean: ``(N, H, A)`` current mean, updated in place (``momentum`` blends old and new).
        std: ``(N, H, A)`` current std, replaced in place by the weighted std, clamped.
        elite_actions: ``(N, K, H, A)``.
        elite_returns: ``(N, K)``; non-finite entries must already be ``-inf``.
        temperature, momentum, min_std, max_std: As for :class:`MPPIController`.

    Returns:
        ``(weights, ok)``: the normalised ``(N, K)`` weights and an ``(N,)`` mask of the envs that
        had at least one finite elite; the others keep their mean and std unchanged.
    """
    best = elite_returns.amax(dim=1, keepdim=True)
    ok = torch.isfinite(best).squeeze(1)
    # exp(T * (G - max G)); rows without a finite return give NaN here and are zeroed.
    weights = torch.exp(temperature * (elite_returns - best)).nan_to_num_(nan=0.0)
    weights /= weights.sum(dim=1, keepdim=True).clamp_min(torch.finfo(weights.dtype).tiny)
    new_mean = torch.einsum("nk,nkha->nha", weights, elite_actions)
    deviation = (elite_actions - new_mean.unsqueeze(1)).square_()
    new_std = torch.einsum("nk,nkha->nha", weights, deviation).sqrt_().clamp_(min_std, max_std)
    keep = ok.view(-1, 1, 1)
    mean.copy_(torch.where(keep, momentum * mean + (1.0 - momentum) * new_mean, mean))
    std.copy_(torch.where(keep, new_std, std))
    return weights, ok


class MPPIController:
    """Model predictive path integral (MPPI) control in a TCRL checkpoint's latent space.

    The world model predicts steps at the checkpoint's action repeat, so act in an env built by
    ``latentwrap.make_env_from_checkpoint(ckpt)``, which applies that repeat: one :meth:`act` is
    one model step.

    Per plan, for every env of the batch at once: encode the observation, start from the previous
    plan's mean shifted by one step (``reuse``; zeros at an episode's first step) and
    ``std = max_std``, then ``iterations`` times: sample ``population`` sequences
    ``clamp(mean + std * noise, -1, 1)``, roll the latent model out, score each by its
    ``gamma``-discounted predicted rewards, keep the ``elites`` best, weight them by
    ``softmax(temperature * (G - max G))``, and refit ``mean``/``std`` to the weighted elites
    (``std`` clamped to ``[min_std, max_std]``, ``mean`` blended with ``momentum``). The action is
    the first step of one elite drawn by weight, rescaled from ``[-1, 1]`` to the env's bounds.

    A non-finite predicted return scores ``-inf``, so a NaN from the model never becomes an action;
    if every elite of an env is non-finite, that env gets its (finite) plan mean and a
    ``RuntimeWarning`` is issued once.

    Policy guidance (the paper's TCRL-mppi ablation): with ``policy_guidance=True``, about 5% more
    trajectories (at least 1) are drawn from ``actor`` rolled through the latent model with noise
    of std ``min_std``, and every score adds ``gamma**horizon * min(q1, q2)(z_H, actor(z_H))``.

    A batch of observations (from a vector env) is planned in one pass, with one warm start per
    env; :meth:`predict` clears each env's at its ``episode_start``, and a change in the number of
    observations between calls restarts every env's. The model is read at each plan, never
    copied, so a model still being trained can be planned with. All sampling uses one
    ``torch.Generator`` seeded by ``seed``: the same seed gives the same actions.

    Args:
        ckpt: Checkpoint path or loaded :class:`~latentwrap.checkpoint.Checkpoint`.
        horizon: Planned steps (model steps, i.e. after action repeat).
        population: Sequences sampled per iteration (per env).
        elites: Best sequences the refit uses (``1 <= elites <= population``).
        iterations: Refits per plan.
        temperature: Softmax temperature on the returns (> 0; larger is greedier).
        momentum: Weight of the old mean in each refit, in ``[0, 1)``.
        reuse: Warm-start each plan from the previous one, shifted by one step.
        gamma: Discount of the predicted rewards, in ``(0, 1]``.
        min_std: Lower clamp of the std (>= 0).
        max_std: Upper clamp of the std and the std every plan starts from.
        exploration_noise: Std of the Gaussian added when ``deterministic=False``; ``None`` uses
            the plan's final std.
        policy_guidance: Guide the plan with ``actor`` and ``critic``.
        actor: An :class:`~latentwrap.guidance.ActorFn`, ``z -> action`` in ``[-1, 1]``
            (needs ``policy_guidance``); ``None`` uses the checkpoint's DDPG actor.
        critic: A :class:`~latentwrap.guidance.CriticFn`, ``(z, a) -> (q1, q2)`` (needs
            ``policy_guidance``); ``None`` uses the checkpoint's DDPG critic.
        device: ``"auto"`` picks CUDA when present, else CPU.
        seed: Seed of the sampling generator; ``None`` draws a random one.

    Raises:
        TypeError: For an argument of the wrong type.
        ValueError: For an out-of-range setting, a checkpoint whose action space is not a finite
            Box, or policy guidance without an actor and a critic.

    Example:
        >>> import tempfile, gymnasium as gym, numpy as np
        >>> from latentwrap import WorldModel, save_checkpoint
        >>> envs = gym.make_vec("Pendulum-v1", num_envs=2)
        >>> model = WorldModel((3,), 1, latent_dim=8, hidden_dims=(16,))
        >>> with tempfile.TemporaryDirectory() as d:
        ...     path = save_checkpoint(d, model, observation_space=envs.single_observation_space,
        ...                            action_space=envs.single_action_space)
        ...     planner = MPPIController(path, horizon=3, population=16, elites=4, seed=0)
        >>> obs, _ = envs.reset(seed=0)
        >>> actions, _ = planner.predict(obs, episode_start=np.ones(2, bool))
        >>> actions.shape, bool(np.all(np.abs(actions) <= 2.0))
        ((2, 1), True)
    """

    def __init__(
        self,
        ckpt: str | os.PathLike | Checkpoint,
        *,
        horizon: int = 12,
        population: int = 512,
        elites: int = 64,
        iterations: int = 6,
        temperature: float = 0.5,
        momentum: float = 0.1,
        reuse: bool = True,
        gamma: float = 0.99,
        min_std: float = 0.1,
        max_std: float = 2.0,
        exploration_noise: float | None = None,
        policy_guidance: bool = False,
        actor: Callable[[torch.Tensor], torch.Tensor] | None = None,
        critic: Callable[[torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor]]
        | None = None,
        device: str | torch.device = "auto",
        seed: int | None = None,
    ) -> None:
        # Settings.
        self.horizon = check_int("horizon", horizon, minimum=1)
        self.population = check_int("population", population, minimum=1)
        self.elites = check_int("elites", elites, minimum=1)
        if self.elites > self.population:
            raise ValueError(
                f"elites must be <= population, got elites={elites} > population={population}; "
                "lower elites or raise population"
            )
        self.iterations = check_int("iterations", iterations, minimum=1)
        self.temperature = check_float("temperature", temperature)
        if self.temperature <= 0:
            raise ValueError(f"temperature must be > 0, got {temperature}")
        self.momentum = check_float("momentum", momentum)
        if not 0.0 <= self.momentum < 1.0:
            raise ValueError(
                f"momentum must be in [0, 1), got {momentum}; 1 would never move the mean"
            )
        self.gamma = check_float("gamma", gamma)
        if not 0.0 < self.gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], got {gamma}")
        self.min_std = check_float("min_std", min_std)
        self.max_std = check_float("max_std", max_std)
        if self.min_std < 0:
            raise ValueError(f"min_std must be >= 0, got {min_std}")
        if self.min_std > self.max_std:
            raise ValueError(
                f"min_std must be <= max_std, got min_std={min_std} > max_std={max_std}"
            )
        if exploration_noise is not None:
            exploration_noise = check_float("exploration_noise", exploration_noise)
            if exploration_noise < 0:
                raise ValueError(f"exploration_noise must be >= 0 or None, got {exploration_noise}")
        self.exploration_noise = exploration_noise
        self.reuse = bool(reuse)
        if seed is not None:
            seed = check_int("seed", seed, minimum=0)

        # Checkpoint, encoder, action bounds.
        if not isinstance(ckpt, (str, os.PathLike, Checkpoint)):
            raise TypeError(
                f"ckpt must be a checkpoint path or a latentwrap Checkpoint, got "
                f"{type(ckpt).__name__}"
            )
        self.checkpoint = ckpt if isinstance(ckpt, Checkpoint) else load_checkpoint(ckpt)
        self.action_low, self.action_high = recorded_action_bounds(
            self.checkpoint.config.get("action_space"), self.checkpoint.model.action_dim,
            "MPPIController",
        )
        self.encoder = LatentEncoder(self.checkpoint, device=device)
        self.device = self.encoder.device
        self.model = self.encoder.model
        self.spec = self.encoder.spec
        self.action_dim = self.model.action_dim

        # Optional policy guidance.
        self.policy_guidance = bool(policy_guidance)
        self.guidance = PolicyGuidance.from_arguments(
            self.checkpoint, self.policy_guidance, actor, critic
        )
        self.actor = self.guidance.actor if self.guidance else None
        self.critic = self.guidance.critic if self.guidance else None
        self.num_policy_samples = (
            max(1, round(0.05 * self.population)) if self.policy_guidance else 0
        )

        self.generator = torch.Generator(device=self.device)
        if seed is None:
            self.generator.seed()
        else:
            self.generator.manual_seed(seed)
        self._discounts = [self.gamma**t for t in range(self.horizon + 1)]
        self._low = torch.as_tensor(self.action_low, device=self.device)
        self._scale = torch.as_tensor((self.action_high - self.action_low) / 2, device=self.device)
        self._warned = False
        self._rollout = BufferedRollout(self.model)
        self._allocate(1)

    # Construction helpers.

    def _allocate(self, n: int) -> None:
        """(Re)allocates the planner state for ``n`` envs, none of which has a plan yet."""
        h, a = self.horizon, self.action_dim
        p = self.population + self.num_policy_samples
        kw = {"device": self.device, "dtype": torch.float32}
        self.num_envs = n
        self._mean = torch.zeros(n, h, a, **kw)
        self._std = torch.full((n, h, a), self.max_std, **kw)
        self._has_plan = torch.zeros(n, dtype=torch.bool, device=self.device)
        self._noise = torch.empty(n, self.population, h, a, **kw)
        self._actions = torch.empty(n, p, h, a, **kw)
        self._rows = torch.arange(n, device=self.device).unsqueeze(1)

    # Public API.

    def reset(self) -> None:
        """Forgets the warm start of every env: call it at an episode's start."""
        self._has_plan.fill_(False)

    @property
    def plan_mean(self) -> np.ndarray:
        """Mean action sequence (normalised to ``[-1, 1]``) of the last plan, ``(N, H, A)``."""
        return self._mean.cpu().numpy().copy()

    def act(self, obs: Any, *, deterministic: bool = True) -> np.ndarray:
        """Plans from a raw observation (or a batch) and returns the action in the env's bounds.

        Args:
            obs: One observation as the env gives it (array, or dict for Dict spaces), or a batch
                of them: a ``(N, *obs_shape)`` array or a dict of ``(N, ...)`` arrays.
            deterministic: ``False`` adds Gaussian exploration noise (the plan's final std, or
                ``exploration_noise``).

        Returns:
            ``(action_dim,)`` for one observation, ``(N, action_dim)`` for a batch (float32).

        Raises:
            ValueError: For an observation whose shape (or Dict keys) fit neither one observation
                nor a batch of the checkpoint's.
        """
        return self._act(obs, None, deterministic)

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, Any]:
        """Stable-Baselines3-style :meth:`act`, so ``evaluate_policy(controller, env)`` works.

        Args:
            observation: As for :meth:`act` (a vector env gives a batch).
            state: Unused (the warm start is kept inside the controller); returned as is.
            episode_start: ``(N,)`` booleans; each True clears that env's warm start.
            deterministic: As for :meth:`act`; ``False`` by default, as in SB3's ``predict``
                (``evaluate_policy`` passes ``True``).

        Returns:
            ``(action, state)``.
        """
        return self._act(observation, episode_start, deterministic), state

    def __call__(self, obs: Any, *, deterministic: bool = True) -> np.ndarray:
        """Same as :meth:`act`."""
        return self.act(obs, deterministic=deterministic)

    def _act(self, obs: Any, episode_start: Any, deterministic: bool) -> np.ndarray:
        batched = self.spec.is_batched(obs)
        z = self.encoder.encode_tensor(obs, batched=batched)
        if not batched:
            z = z.unsqueeze(0)
        n = z.shape[0]
        starts = None
        if episode_start is not None:
            starts = np.asarray(episode_start, dtype=bool).reshape(-1)
            if starts.shape != (n,):
                raise ValueError(
                    f"episode_start has {starts.size} entries for {n} observation(s); pass one "
                    "boolean per env"
                )
        if n != self.num_envs:
            self._allocate(n)  # outside inference mode: reset() may update the state later
        action = self._plan(z, starts, deterministic)
        env_action = (self._low + (action + 1.0) * self._scale).cpu().numpy()
        return env_action if batched else env_action[0]

    # Planning.

    @torch.inference_mode()
    def _plan(
        self, z: torch.Tensor, episode_start: np.ndarray | None, deterministic: bool
    ) -> torch.Tensor:
        """Plans for latents ``z`` ``(N, latent_dim)``; returns ``(N, A)`` actions in [-1, 1]."""
        if episode_start is not None and episode_start.any():
            self._has_plan[torch.as_tensor(episode_start, device=self.device)] = False
        self._start_plan()
        population = self.population
        actions = self._actions
        policy_bad = None
        if self.num_policy_samples:
            actions[:, population:], policy_bad = self.guidance.trajectories(
                self.model, z, self.num_policy_samples, self.horizon, self.min_std, self.generator
            )

        for _ in range(self.iterations):
            # Sample around the current mean.
            torch.randn(self._noise.shape, generator=self.generator, out=self._noise)
            sampled = actions[:, :population]
            torch.addcmul(self._mean.unsqueeze(1), self._std.unsqueeze(1), self._noise, out=sampled)
            sampled.clamp_(-1.0, 1.0)
            # Roll out and score.
            returns = self._returns(z, actions)
            if policy_bad is not None:
                returns[:, population:].masked_fill_(policy_bad, -math.inf)
            # Elites, softmax weights, new mean/std.
            elite_returns, elite_idx = returns.topk(self.elites, dim=1)
            elite_actions = actions[self._rows, elite_idx]
            weights, ok = _refit(
                self._mean, self._std, elite_actions, elite_returns,
                temperature=self.temperature, momentum=self.momentum,
                min_std=self.min_std, max_std=self.max_std,
            )

        # Act: the first step of one elite, drawn by weight.
        draw = torch.where(ok.unsqueeze(1), weights, torch.ones_like(weights))
        choice = torch.multinomial(draw, 1, generator=self.generator).squeeze(1)
        action = elite_actions[self._rows.squeeze(1), choice, 0]
        action = torch.where(ok.unsqueeze(1), action, self._mean[:, 0])
        if not deterministic:
            std = self._std[:, 0] if self.exploration_noise is None else self.exploration_noise
            noise = torch.randn(action.shape, generator=self.generator, device=self.device)
            action = (action + std * noise).clamp_(-1.0, 1.0)
        finite = torch.isfinite(action)
        if not bool(ok.all()) or not bool(finite.all()):
            action = torch.where(finite, action, torch.zeros_like(action))
            self._mean.nan_to_num_(nan=0.0, posinf=0.0, neginf=0.0)
            self._warn_nonfinite()
        self._has_plan.fill_(True)
        return action

    def _start_plan(self) -> None:
        """Initial mean/std, in place: the previous mean shifted one step, or zeros; std max."""
        if self.reuse:
            self._mean[:, :-1] = self._mean[:, 1:].clone()
            self._mean[:, -1] = 0.0
            self._mean[~self._has_plan] = 0.0
        else:
            self._mean.zero_()
        self._std.fill_(self.max_std)

    def _returns(self, z0: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Discounted predicted returns ``(N, P)`` of action sequences ``(N, P, H, A)``.

        Non-finite returns become ``-inf``.
        """
        n, p, h, _ = actions.shape
        last_latent = self.guidance is not None
        if BufferedRollout.supports(self.model):
            returns, z = self._rollout(z0, actions, self._discounts, last_latent)
        else:  # a model with its own verbs: the same computation through model.step
            returns, z = discounted_returns(self.model, z0, actions, self._discounts, last_latent)
        if last_latent:
            returns = returns + self._discounts[h] * self.guidance.terminal_value(z)
        returns = returns.view(n, p)
        return returns.masked_fill(~torch.isfinite(returns), -math.inf)

    def _warn_nonfinite(self) -> None:
        if not self._warned:
            self._warned = True
            warnings.warn(
                "MPPIController: the world model predicted only non-finite returns (NaN/inf) for "
                "at least one env; acting with the plan mean instead (warned once). The "
                "checkpoint's reward or dynamics head is likely broken.",
                RuntimeWarning,
                stacklevel=4,
            )
