"""MPPI planning over a TCRL world model (TCRL-dynamics), optionally guided by a DDPG agent.

Each plan encodes the observation once, then refines a Gaussian over ``horizon``-step action
sequences for ``iterations`` rounds: sample, roll the latent model out, score, keep the elites,
softmax-weight them, refit mean and std. Every env of a batch is planned in the same tensors.

Example:
    >>> import tempfile, gymnasium as gym
    >>> from latentwrap import WorldModel, save_checkpoint
    >>> from latentwrap.planner.controller import MPPIController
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

from latentwrap.checkpoint.format import Checkpoint, load_checkpoint
from latentwrap.checkpoint.schema import check_action_bounds
from latentwrap.device import native_bf16
from latentwrap.encoder import LatentEncoder
from latentwrap.planner.guidance import PolicyGuidance
from latentwrap.planner.rollout import BufferedRollout, discounted_returns
from latentwrap.planner.sampling import ActionSampler, EliteMemory
from latentwrap.planner.sampling import refit as _refit
from latentwrap.planner.settings import check_memory, check_settings, preset_settings
from latentwrap.validation import check_bool, check_int

__all__ = ["MPPIController"]


PRECISIONS = ("float32", "bfloat16", "auto")


def _rollout_precision(precision: Any, device: torch.device) -> str:
    """``"float32"`` or ``"bfloat16"``: ``precision`` checked, ``"auto"`` resolved for
    ``device`` (bf16 where it runs bf16 natively)."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(map(repr, PRECISIONS))}, got "
                         f"{precision!r}")
    if precision == "auto":
        return "bfloat16" if native_bf16(device) else "float32"
    return precision


def _as_checkpoint(ckpt: Any) -> Checkpoint:
    if not isinstance(ckpt, (str, os.PathLike, Checkpoint)):
        raise TypeError(f"ckpt must be a checkpoint path or a latentwrap Checkpoint, got "
                        f"{type(ckpt).__name__}")
    return ckpt if isinstance(ckpt, Checkpoint) else load_checkpoint(ckpt)


class MPPIController:
    """Model predictive path integral (MPPI) control in a TCRL checkpoint's latent space.

    Each :meth:`act` encodes the observation, samples ``population`` action sequences around the
    previous plan, rolls them out through the latent model, scores them by their discounted
    predicted rewards and refits the plan to the ``elites`` best, ``iterations`` times; the
    action is the first step of one elite, drawn by its softmax weight. One act is one model
    step, so act in ``latentwrap.make_env_from_checkpoint(ckpt)``, which applies the
    checkpoint's action repeat. A batch of observations (a vector env) is planned in one pass;
    non-finite predicted returns never become actions. The full procedure, policy guidance
    (the paper's TCRL-mppi) and the iCEM options are described in ``docs/planning.md``;
    :meth:`from_preset` picks sizes for a budget.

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
        noise_beta: Exponent of the sampling noise's spectrum along the horizon, in ``[0, 4]``:
            0 is white noise (the paper's), 2 the smooth noise iCEM uses.
        keep_elites: Fraction of the elites (``round(keep_elites * elites)`` sequences) carried
            into the next iteration and plan, in ``[0, 1]``; 0 keeps none.
        policy_fraction: Policy samples per ``population`` sample with ``policy_guidance``, in
            ``(0, 1]``.
        actor: An :class:`~latentwrap.planner.guidance.ActorFn`, ``z -> action`` in ``[-1, 1]``
            (needs ``policy_guidance``); ``None`` uses the checkpoint's DDPG actor.
        critic: A :class:`~latentwrap.planner.guidance.CriticFn`, ``(z, a) -> (q1, q2)`` (needs
            ``policy_guidance``); ``None`` uses the checkpoint's DDPG critic.
        device: ``"auto"`` picks CUDA when present, else CPU.
        precision: The rollouts' arithmetic: ``"float32"``, ``"bfloat16"`` (the model's products
            and activations in bf16, the returns summed in float32; several times faster where
            the hardware runs bf16 natively, emulated and slower elsewhere), or ``"auto"``
            (bf16 where :func:`latentwrap.device.native_bf16` says so). Encoding, sampling,
            the refit and guidance stay float32.
        seed: Seed of the sampling generator; ``None`` draws a random one.

    Raises:
        TypeError: For an argument of the wrong type.
        ValueError: For an out-of-range setting (or one overflowing float32), sizes whose planner
            state would not fit in the device's free memory, a checkpoint whose action space is
            not a finite Box, or policy guidance without an actor and a critic.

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
        noise_beta: float = 0.0,
        keep_elites: float = 0.0,
        policy_fraction: float = 0.05,
        actor: Callable[[torch.Tensor], torch.Tensor] | None = None,
        critic: Callable[[torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor]]
        | None = None,
        device: str | torch.device = "auto",
        precision: str = "float32",
        seed: int | None = None,
    ) -> None:
        # Settings.
        settings = check_settings(
            horizon=horizon, population=population, elites=elites, iterations=iterations,
            temperature=temperature, momentum=momentum, reuse=reuse, gamma=gamma,
            min_std=min_std, max_std=max_std, exploration_noise=exploration_noise,
            policy_guidance=policy_guidance, noise_beta=noise_beta, keep_elites=keep_elites,
            policy_fraction=policy_fraction,
        )
        self.horizon: int = settings["horizon"]
        self.population: int = settings["population"]
        self.elites: int = settings["elites"]
        self.iterations: int = settings["iterations"]
        self.temperature: float = settings["temperature"]
        self.momentum: float = settings["momentum"]
        self.reuse: bool = settings["reuse"]
        self.gamma: float = settings["gamma"]
        self.min_std, self.max_std = settings["min_std"], settings["max_std"]
        self.exploration_noise: float | None = settings["exploration_noise"]
        self.noise_beta, self.keep_elites = settings["noise_beta"], settings["keep_elites"]
        if seed is not None:
            seed = check_int("seed", seed, minimum=0)

        # Checkpoint, encoder, action bounds.
        self.checkpoint = _as_checkpoint(ckpt)
        self.action_low, self.action_high = check_action_bounds(
            self.checkpoint.config.get("action_space"), self.checkpoint.model.action_dim,
            "MPPIController",
        )
        self.encoder = LatentEncoder(self.checkpoint, device=device)
        self.device = self.encoder.device
        self.model = self.encoder.model
        self.spec = self.encoder.spec
        self.action_dim = self.model.action_dim

        # Optional policy guidance.
        self.policy_guidance: bool = settings["policy_guidance"]
        self.guidance = PolicyGuidance.from_arguments(
            self.checkpoint, self.policy_guidance, actor, critic
        )
        self.actor = self.guidance.actor if self.guidance else None
        self.critic = self.guidance.critic if self.guidance else None
        self.num_policy_samples = (
            max(1, round(settings["policy_fraction"] * self.population))
            if self.policy_guidance else 0
        )

        self.generator = torch.Generator(device=self.device)
        _ = self.generator.seed() if seed is None else self.generator.manual_seed(seed)
        self._low = torch.as_tensor(self.action_low, device=self.device)
        self._scale = torch.as_tensor((self.action_high - self.action_low) / 2, device=self.device)
        self._warned = False
        self.precision = _rollout_precision(precision, self.device)
        self._rollout = BufferedRollout(
            self.model, torch.bfloat16 if self.precision == "bfloat16" else None)
        self._sampler = ActionSampler(self.noise_beta, self.generator)
        self._memory = EliteMemory(round(self.keep_elites * self.elites))
        self._allocate(1)  # refuses sizes that cannot fit before anything of their size exists
        self._discounts = [self.gamma**t for t in range(self.horizon + 1)]

    @classmethod
    def from_preset(
        cls, ckpt: str | os.PathLike | Checkpoint, preset: str = "paper", **overrides: Any
    ) -> MPPIController:
        """A controller with named settings: ask for speed without setting six numbers.

        ``"paper"`` is the constructor's defaults (horizon 12, 512 x 64 x 6, white noise, no
        guidance). ``"fast"`` (128 x 16 x 3, ``noise_beta=2``, ``keep_elites=0.3``) evaluates 8x
        fewer model steps per action, guided where the checkpoint holds an actor and critic.
        ``"realtime"`` aims at 20 ms or less per action at one CPU thread, and is sized for the
        checkpoint in hand: with a DDPG actor and critic, 6 steps of 16 sampled and 16
        actor-proposed sequences in one iteration, valued at the horizon by the critic; without
        them (a ``--mode dynamics`` checkpoint, or ``policy_guidance=False``), 12 steps of 32
        smooth sequences refitted twice, keeping the best elites. The sizes are
        :data:`latentwrap.planner.settings.PRESETS` and ``UNGUIDED_PRESETS``; their latency and
        return per checkpoint, beside the checkpoint's own actor: ``docs/planning.md``.

        Args:
            ckpt: As for :class:`MPPIController`.
            preset: ``"paper"``, ``"fast"`` or ``"realtime"``.
            **overrides: Constructor arguments replacing the preset's (``seed``, ``device``...);
                ``policy_guidance="auto"`` guides where the checkpoint holds actor and critic.

        Raises:
            ValueError: For an unknown preset, or as the constructor does.

        Example:
            >>> import tempfile, gymnasium as gym
            >>> from latentwrap import WorldModel, save_checkpoint
            >>> env = gym.make("Pendulum-v1")
            >>> model = WorldModel((3,), 1, latent_dim=8, hidden_dims=(16,))
            >>> with tempfile.TemporaryDirectory() as d:
            ...     path = save_checkpoint(d, model, observation_space=env.observation_space,
            ...                            action_space=env.action_space)
            ...     planner = MPPIController.from_preset(path, "fast", seed=0)
            >>> planner.population, planner.iterations, planner.noise_beta, planner.policy_guidance
            (128, 3, 2.0, False)
        """
        checkpoint = _as_checkpoint(ckpt)
        stored = PolicyGuidance.stored(checkpoint) == {"actor", "critic"}
        return cls(checkpoint, **preset_settings(preset, overrides, policy_stored=stored))

    # Construction helpers.

    def _allocate(self, n: int) -> None:
        """(Re)allocates the planner state for ``n`` envs, none of which has a plan yet."""
        h, a = self.horizon, self.action_dim
        p = self.population + self.num_policy_samples
        check_memory(n, p, h, a, self.model, population=self.population,
                     coloured=self.noise_beta > 0, guided=self.guidance is not None,
                     device=self.device)
        kw = {"device": self.device, "dtype": torch.float32}
        self.num_envs = n
        self._mean = torch.zeros(n, h, a, **kw)
        self._std = torch.full((n, h, a), self.max_std, **kw)
        self._has_plan = torch.zeros(n, dtype=torch.bool, device=self.device)
        self._actions = torch.empty(n, p, h, a, **kw)
        self._memory.allocate(n, h, a, self.device)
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
        deterministic = check_bool("deterministic", deterministic)
        batched = self.spec.is_batched(obs)
        z = self.encoder.encode_tensor(obs, batched=batched, where="MPPIController")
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
            # Sample around the current mean; the kept elites replace the last samples.
            sampled = actions[:, :population]
            self._sampler.sample(self._mean, self._std, sampled)
            self._memory.insert(sampled)
            # Roll out and score.
            returns = self._returns(z, actions)
            if policy_bad is not None:
                returns[:, population:].masked_fill_(policy_bad, -math.inf)
            # Elites, softmax weights, new mean/std.
            elite_returns, elite_idx = returns.topk(self.elites, dim=1)
            elite_actions = actions[self._rows, elite_idx]
            self._memory.store(elite_actions)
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
        self._memory.shift(self._has_plan if self.reuse else None)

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
                RuntimeWarning, stacklevel=4,
            )
