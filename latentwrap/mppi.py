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
from collections.abc import Callable, Mapping
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
import torch

from latentwrap.checkpoint import Checkpoint, load_checkpoint
from latentwrap.envs import require_box_actions
from latentwrap.model import WorldModel
from latentwrap.wrappers import LatentEncoder

__all__ = ["MPPIController", "Actor", "Critic"]


class Actor(Protocol):
    """A deterministic policy on latents: ``(B, latent_dim) -> (B, action_dim)`` in ``[-1, 1]``."""

    def __call__(self, z: torch.Tensor) -> torch.Tensor: ...


class Critic(Protocol):
    """Twin Q-functions on latents: ``(z (B, latent_dim), a (B, action_dim)) -> (q1, q2)``.

    Each Q has ``B`` elements (shape ``(B,)`` or ``(B, 1)``).
    """

    def __call__(self, z: torch.Tensor, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]: ...


def _check_int(name: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an int, got {type(value).__name__} {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    return int(value)


def _check_float(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a number, got {type(value).__name__} {value!r}")
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    return float(value)


def _action_bounds(ckpt: Checkpoint) -> tuple[np.ndarray, np.ndarray]:
    """The env's action bounds from the checkpoint, checked: a finite Box of the model's size."""
    space = ckpt.config.get("action_space")
    if (
        not isinstance(space, Mapping)
        or space.get("type", "Box") != "Box"
        or "low" not in space
        or "high" not in space
    ):
        raise ValueError(
            f"MPPIController needs a continuous Box action space, but the checkpoint records "
            f"{space!r}; MPPI samples continuous actions, so retrain on an env with a Box action "
            "space"
        )
    low = np.asarray(space["low"], dtype=np.float64)
    high = np.asarray(space["high"], dtype=np.float64)
    expected = (ckpt.model.action_dim,)
    if low.shape != expected or high.shape != expected:
        raise ValueError(
            f"the checkpoint's action bounds have shapes {low.shape} and {high.shape}, but its "
            f"model acts in {expected}; the checkpoint is inconsistent, re-save it"
        )
    if np.any(low > high):
        raise ValueError(f"the checkpoint's action bounds have low > high: low={low} high={high}")
    require_box_actions(gym.spaces.Box(low, high, dtype=np.float64), "MPPIController")
    return low.astype(np.float32), high.astype(np.float32)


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


def _linear_layers(net: torch.nn.Module) -> list[tuple[torch.Tensor, torch.Tensor | None]] | None:
    """``(weight, bias)`` of an ``mlp``-built net (Linear, ELU(1), ..., Linear), else ``None``."""
    if not isinstance(net, torch.nn.Sequential) or len(net) % 2 == 0:
        return None
    layers = []
    for i, module in enumerate(net):
        if i % 2 == 0:
            if type(module) is not torch.nn.Linear:
                return None
            layers.append((module.weight, module.bias))
        elif type(module) is not torch.nn.ELU or module.alpha != 1.0:
            return None
    return layers


def _elu_(x: torch.Tensor, scratch: torch.Tensor) -> None:
    """ELU (alpha 1) in place, as ``relu(x) + min(exp(x) - 1, 0)`` through ``scratch``.

    ``F.elu`` evaluates ``expm1``, which torch does not vectorise on the CPU; ``exp`` is, and these
    four passes over a buffer that stays in cache cost about half of ``F.elu(x, inplace=True)`` at
    planning sizes. The result differs from ``F.elu`` by at most 6e-8 (the rounding of
    ``exp(x) - 1`` near 0); NaN stays NaN, ``+inf`` stays ``+inf``, ``-inf`` gives -1.
    """
    torch.exp(x, out=scratch)
    scratch.sub_(1.0).clamp_(max=0.0)
    x.clamp_(min=0.0).add_(scratch)


class _BufferedRollout:
    """``WorldModel.step`` rolled out over preallocated buffers, for the planner's hot loop.

    The same ops as ``model.step`` (one ``(z, a)`` concatenation feeding both heads, then
    ``addmm`` and ELU per layer, the ELU through :func:`_elu_`), so the same numbers to float32
    rounding, but written in place into buffers reused
    across steps, iterations and plans: at planning sizes, fresh multi-megabyte tensors per layer
    cost page faults and cache misses comparable to the matmuls themselves. Weights are read from
    the model at every call, never copied, so a model under training is always current.
    """

    def __init__(self, model: WorldModel) -> None:
        self.model = model
        self._rows = -1
        self._buffers: dict[str, Any] = {}

    @staticmethod
    def supports(model: WorldModel) -> bool:
        """Whether ``model`` is a plain WorldModel (no overridden verbs) built by ``mlp``."""
        cls = type(model)
        return (
            all(getattr(cls, v) is getattr(WorldModel, v) for v in ("step", "next", "reward"))
            and _linear_layers(model.dynamics) is not None
            and _linear_layers(model.reward_head) is not None
        )

    def _allocate(self, rows: int, like: torch.Tensor) -> None:
        model = self.model
        kw = {"device": like.device, "dtype": like.dtype}
        za = model.latent_dim + model.action_dim
        self._buffers = {
            "za": torch.empty(rows, za, **kw),
            "z": torch.empty(rows, model.latent_dim, **kw),
            "r": torch.empty(rows, 1, **kw),
            "returns": torch.empty(rows, **kw),
            "dynamics": [torch.empty(rows, w.shape[0], **kw)
                         for w, _ in _linear_layers(model.dynamics)[:-1]],
            "reward": [torch.empty(rows, w.shape[0], **kw)
                       for w, _ in _linear_layers(model.reward_head)[:-1]],
        }
        widest = max(b.shape[1] for b in (*self._buffers["dynamics"], *self._buffers["reward"]))
        self._buffers["scratch"] = torch.empty(rows, widest, **kw)
        self._rows = rows

    @staticmethod
    def _mlp(layers: list, x: torch.Tensor, hidden: list[torch.Tensor], out: torch.Tensor,
             scratch: torch.Tensor) -> None:
        for i, (weight, bias) in enumerate(layers):
            dst = out if i == len(layers) - 1 else hidden[i]
            if bias is None:
                torch.mm(x, weight.t(), out=dst)
            else:
                torch.addmm(bias, x, weight.t(), out=dst)
            if dst is not out:
                _elu_(dst, scratch[:, : dst.shape[1]])
            x = dst

    def __call__(
        self, z0: torch.Tensor, actions: torch.Tensor, discounts: list[float], last_latent: bool
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Rolls ``actions`` ``(N, P, H, A)`` out from ``z0`` ``(N, L)``.

        Returns:
            The discounted reward sums ``(N * P,)`` and, if ``last_latent``, the last latent
            ``(N * P, L)`` (else ``None``); both are buffers that the next call overwrites.
        """
        n, p, h, _ = actions.shape
        rows, latent = n * p, z0.shape[1]
        if rows != self._rows or self._buffers["za"].dtype != z0.dtype:
            self._allocate(rows, z0)
        buf = self._buffers
        za, z, r, returns = buf["za"], buf["z"], buf["r"], buf["returns"]
        dynamics = _linear_layers(self.model.dynamics)
        reward = _linear_layers(self.model.reward_head)
        za.view(n, p, -1)[:, :, :latent] = z0.unsqueeze(1)
        flat = actions.view(rows, h, -1)
        returns.zero_()
        for t in range(h):
            za[:, latent:] = flat[:, t]
            self._mlp(reward, za, buf["reward"], r, buf["scratch"])
            returns.add_(r.view(rows), alpha=discounts[t])
            if t < h - 1 or last_latent:
                self._mlp(dynamics, za, buf["dynamics"], z, buf["scratch"])
                za[:, :latent] = z  # the prediction is fed back, never re-encoded
        return returns, (z if last_latent else None)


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
        actor: An :class:`Actor`, ``z -> action`` in ``[-1, 1]`` (needs ``policy_guidance``).
        critic: A :class:`Critic`, ``(z, a) -> (q1, q2)`` (needs ``policy_guidance``).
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
        self.horizon = _check_int("horizon", horizon, 1)
        self.population = _check_int("population", population, 1)
        self.elites = _check_int("elites", elites, 1)
        if self.elites > self.population:
            raise ValueError(
                f"elites must be <= population, got elites={elites} > population={population}; "
                "lower elites or raise population"
            )
        self.iterations = _check_int("iterations", iterations, 1)
        self.temperature = _check_float("temperature", temperature)
        if self.temperature <= 0:
            raise ValueError(f"temperature must be > 0, got {temperature}")
        self.momentum = _check_float("momentum", momentum)
        if not 0.0 <= self.momentum < 1.0:
            raise ValueError(
                f"momentum must be in [0, 1), got {momentum}; 1 would never move the mean"
            )
        self.gamma = _check_float("gamma", gamma)
        if not 0.0 < self.gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], got {gamma}")
        self.min_std = _check_float("min_std", min_std)
        self.max_std = _check_float("max_std", max_std)
        if self.min_std < 0:
            raise ValueError(f"min_std must be >= 0, got {min_std}")
        if self.min_std > self.max_std:
            raise ValueError(
                f"min_std must be <= max_std, got min_std={min_std} > max_std={max_std}"
            )
        if exploration_noise is not None:
            exploration_noise = _check_float("exploration_noise", exploration_noise)
            if exploration_noise < 0:
                raise ValueError(f"exploration_noise must be >= 0 or None, got {exploration_noise}")
        self.exploration_noise = exploration_noise
        self.reuse = bool(reuse)
        if seed is not None:
            seed = _check_int("seed", seed, 0)

        # Checkpoint, encoder, action bounds.
        if not isinstance(ckpt, (str, os.PathLike, Checkpoint)):
            raise TypeError(
                f"ckpt must be a checkpoint path or a latentwrap Checkpoint, got "
                f"{type(ckpt).__name__}"
            )
        self.checkpoint = ckpt if isinstance(ckpt, Checkpoint) else load_checkpoint(ckpt)
        self.action_low, self.action_high = _action_bounds(self.checkpoint)
        self.encoder = LatentEncoder(self.checkpoint, device=device)
        self.device = self.encoder.device
        self.model = self.encoder.model
        self.spec = self.encoder.spec
        self.action_dim = self.model.action_dim

        # Optional policy guidance.
        self.policy_guidance = bool(policy_guidance)
        self.actor, self.critic = self._guidance(actor, critic)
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
        self._rollout = _BufferedRollout(self.model)
        self._allocate(1)

    # Construction helpers.

    def _guidance(
        self, actor: Callable | None, critic: Callable | None
    ) -> tuple[Callable | None, Callable | None]:
        if not self.policy_guidance:
            if actor is not None or critic is not None:
                raise ValueError(
                    "actor/critic were given but policy_guidance=False; pass "
                    "policy_guidance=True to guide the planner with them"
                )
            return None, None
        for name, fn in (("actor", actor), ("critic", critic)):
            if fn is not None and not callable(fn):
                raise TypeError(f"{name} must be callable, got {type(fn).__name__}")
        if actor is not None and critic is not None:
            return actor, critic
        tensors = self.checkpoint.tensors
        held = {p for p in ("actor", "critic") if any(k.startswith(p + ".") for k in tensors)}
        missing = [p for p in ("actor", "critic") if p not in held]
        if missing:
            raise ValueError(
                "policy_guidance=True needs a DDPG actor and critic, but the checkpoint holds no "
                + " and no ".join(f"'{p}.*' tensors" for p in missing)
                + "; pass actor= and critic= callables, use a checkpoint trained with the DDPG "
                "agent, or set policy_guidance=False (planning only)"
            )
        from latentwrap.policy import load_policy

        stored_actor, stored_critic = load_policy(self.checkpoint)
        return actor or stored_actor, critic or stored_critic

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
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """Stable-Baselines3-style :meth:`act`, so ``evaluate_policy(controller, env)`` works.

        Args:
            observation: As for :meth:`act` (a vector env gives a batch).
            state: Unused (the warm start is kept inside the controller); returned as is.
            episode_start: ``(N,)`` booleans; each True clears that env's warm start.
            deterministic: As for :meth:`act`.

        Returns:
            ``(action, state)``.
        """
        return self._act(observation, episode_start, deterministic), state

    def __call__(self, obs: Any, *, deterministic: bool = True) -> np.ndarray:
        """Same as :meth:`act`."""
        return self.act(obs, deterministic=deterministic)

    # Observation handling.

    def _batched(self, obs: Any) -> bool:
        """Whether ``obs`` is a batch, judged against the checkpoint's observation shapes."""
        spec = self.spec
        fix = (
            "pass one observation or a batch from an env built by "
            "latentwrap.make_env_from_checkpoint"
        )
        if spec.keys is None:
            shape = np.shape(obs)
            if shape == spec.shape:
                return False
            if len(shape) == len(spec.shape) + 1 and shape[1:] == spec.shape and shape[0] > 0:
                return True
            raise ValueError(
                f"observation has shape {shape}; the checkpoint expects {spec.shape} for one "
                f"observation or (N, {', '.join(map(str, spec.shape))}) for a batch; {fix}"
            )
        if not isinstance(obs, Mapping):
            raise TypeError(
                f"the checkpoint expects a dict observation with keys {list(spec.keys)}, got "
                f"{type(obs).__name__}"
            )
        missing = [k for k in spec.keys if k not in obs]
        if missing:
            raise ValueError(f"the observation lacks Dict key(s) {missing}; {fix}")
        shapes = {k: np.shape(obs[k]) for k in spec.keys}
        want = spec.key_shapes
        if all(shapes[k] == want[k] for k in spec.keys):
            return False
        leads = {s[0] for s in shapes.values() if len(s) > 0}
        if len(leads) == 1 and all(s[1:] == want[k] for k, s in shapes.items()):
            return True
        # Entries may come raveled or reshaped (ObservationSpec accepts equal sizes).
        if all(math.prod(shapes[k]) == math.prod(want[k]) for k in spec.keys):
            return False
        if len(leads) == 1 and all(
            len(s) > 0 and math.prod(s[1:]) == math.prod(want[k]) for k, s in shapes.items()
        ):
            return True
        raise ValueError(
            f"Dict observation entries have shapes {shapes}; the checkpoint expects "
            f"{dict(want)} for one observation, or each with a leading batch size N; {fix}"
        )

    def _act(self, obs: Any, episode_start: Any, deterministic: bool) -> np.ndarray:
        batched = self._batched(obs)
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
            actions[:, population:], policy_bad = self._policy_trajectories(z)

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
        last_latent = self.critic is not None
        if _BufferedRollout.supports(self.model):
            returns, z = self._rollout(z0, actions, self._discounts, last_latent)
        else:  # a model with its own verbs: the same computation through model.step
            z = z0.repeat_interleave(p, dim=0)
            flat = actions.view(n * p, h, -1)
            returns = torch.zeros(n * p, device=z.device, dtype=z.dtype)
            for t in range(h):
                if t < h - 1 or last_latent:
                    z, r = self.model.step(z, flat[:, t])
                else:
                    r = self.model.reward(z, flat[:, t])  # the last latent is not needed
                returns.add_(r, alpha=self._discounts[t])
        if last_latent:
            returns = returns + self._discounts[h] * self._terminal_value(z)
        returns = returns.view(n, p)
        return returns.masked_fill(~torch.isfinite(returns), -math.inf)

    def _call_actor(self, z: torch.Tensor) -> torch.Tensor:
        a = self.actor(z)
        if a.shape[0] != z.shape[0] or a.numel() != z.shape[0] * self.action_dim:
            raise ValueError(
                f"actor returned shape {tuple(a.shape)} for {z.shape[0]} latents; expected "
                f"({z.shape[0]}, {self.action_dim})"
            )
        return a.reshape(z.shape[0], self.action_dim)

    def _terminal_value(self, z: torch.Tensor) -> torch.Tensor:
        q1, q2 = self.critic(z, self._call_actor(z))
        return torch.minimum(q1.reshape(-1), q2.reshape(-1))

    def _policy_trajectories(self, z0: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Action sequences ``(N, Q, H, A)`` from the actor rolled through the latent model.

        Also returns an ``(N, Q)`` mask of the sequences where the actor gave a non-finite action;
        those actions are zeroed (so that weight 0 times NaN cannot poison the refit) and the
        caller scores the sequences ``-inf``.
        """
        n, q, h = z0.shape[0], self.num_policy_samples, self.horizon
        z = z0.repeat_interleave(q, dim=0)
        out = torch.empty(n * q, h, self.action_dim, device=self.device)
        for t in range(h):
            a = self._call_actor(z)
            noise = torch.randn(a.shape, generator=self.generator, device=self.device)
            out[:, t] = (a + self.min_std * noise).clamp_(-1.0, 1.0)
            if t < h - 1:
                z = self.model.next(z, out[:, t])
        out = out.view(n, q, h, self.action_dim)
        bad = ~torch.isfinite(out).flatten(2).all(dim=2)
        return out.nan_to_num_(nan=0.0, posinf=0.0, neginf=0.0), bad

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
