"""The pretraining configuration: every hyperparameter of the TCRL paper's table, with its default,
and the per-task presets (run length, std schedule, latent dim, planning action repeat).

Example:
    >>> from pretrain.config import Config
    >>> cfg = Config(env="dm_control/walker-run-v0").resolved()
    >>> cfg.preset, cfg.steps, cfg.std_final, cfg.std_duration, cfg.latent_dim
    ('medium', 1000000, 0.1, 150000, 50)
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

#: ``latentwrap.envs.dmc.DMC_PREFIX``, spelled out: importing latentwrap imports torch, and
#: ``python -m pretrain --help`` answers without it.
DMC_PREFIX = "dm_control/"

__all__ = ["Config", "PRESETS", "task_name", "default_preset"]

#: Run length, policy std schedule ``(init, final, duration in env steps)`` and latent size by
#: task group; the authors count 500 / 1,000 / 5,000 training episodes and std schedules of
#: 50 / 150 / 500 episodes, of 1000 env steps each.
PRESETS: dict[str, dict[str, Any]] = {
    "easy": {"steps": 500_000, "std_init": 1.0, "std_final": 0.1, "std_duration": 50_000,
             "latent_dim": 50},
    "medium": {"steps": 1_000_000, "std_init": 1.0, "std_final": 0.1, "std_duration": 150_000,
               "latent_dim": 50},
    "hard": {"steps": 5_000_000, "std_init": 1.0, "std_final": 0.2, "std_duration": 500_000,
             "latent_dim": 100},
}

_EASY = {
    "cartpole-balance", "cartpole-balance_sparse", "cartpole-swingup", "ball_in_cup-catch",
    "finger-spin", "hopper-stand", "pendulum-swingup", "walker-stand", "walker-walk",
}
_MEDIUM = {
    "acrobot-swingup", "cartpole-swingup_sparse", "cheetah-run", "finger-turn_easy",
    "finger-turn_hard", "fish-swim", "fish-upright", "hopper-hop", "quadruped-walk",
    "quadruped-run", "reacher-easy", "reacher-hard", "walker-run",
}
#: MPPI settings for pixel inputs (the paper's Appendix A).
PIXEL_PLANNER = {"population": 1000, "elites": 100, "iterations": 10}
#: Planning (TCRL-dynamics) action repeat by DMC domain; the paper's table.
DYNAMICS_ACTION_REPEAT = {
    "dog": 2, "walker": 2, "finger": 2, "reacher": 4, "quadruped": 4, "cheetah": 4,
    "ball_in_cup": 6, "cartpole": 8,
}


def task_name(env_id: str) -> str | None:
    """``"dm_control/cartpole-swingup-v0"`` -> ``"cartpole-swingup"``; ``None`` for non-DMC ids."""
    if not env_id.startswith(DMC_PREFIX):
        return None
    return env_id.removeprefix(DMC_PREFIX).rsplit("-v", 1)[0]


def default_preset(env_id: str) -> str:
    """The authors' task group: ``hard`` for dog/humanoid, ``easy`` for their easy list and for
    non-DMC envs, ``medium`` otherwise."""
    task = task_name(env_id)
    if task is None or task in _EASY:
        return "easy"
    if task.split("-")[0] in ("dog", "humanoid"):
        return "hard"
    return "medium"

#: Fields that must be > 0 (sizes, counts, rates) and >= 0 (weights, stds, counts that may be 0).
_POSITIVE = ("steps", "batch_size", "horizon", "n_step", "update_every", "eval_every",
             "hidden_dim", "eval_episodes", "latent_dim", "action_repeat", "threads", "lr",
             "grad_clip", "image_size", "frame_stack")
_NON_NEGATIVE = ("seed", "seed_episodes", "weight_decay", "std_clip", "std_init", "std_final",
                 "std_duration", "state_coef", "reward_coef", "camera_id")


@dataclass
class Config:
    """Everything a pretraining run needs; ``None`` fields are filled by :meth:`resolved`."""

    env: str = "dm_control/cartpole-swingup-v0"
    """Gymnasium id with a Box action space (DMC ids via shimmy)."""
    steps: int | None = None
    """Environment steps to train for (counted after action repeat, as the paper's x-axes);
    ``None`` takes the preset's: 500k (easy), 1M (medium), 5M (hard)."""
    seed: int = 1
    """Seeds torch, the random actions, the replay sampling and the env resets."""
    out: str = "runs/default"
    """Output directory: checkpoint, eval.csv, losses.csv, episodes.csv, TensorBoard logs,
    resume state."""
    mode: str = "ddpg"
    """``"ddpg"`` (TCRL: DDPG on latents) or ``"dynamics"`` (TCRL-dynamics: MPPI data)."""
    device: str = "auto"
    """``"auto"`` picks CUDA when present."""
    threads: int | None = None
    """Torch CPU threads; ``None`` keeps torch's default. Use 1 per run when runs share cores:
    oversubscribed threads slow the updates by 10x or more."""
    preset: str | None = None
    """``easy`` / ``medium`` / ``hard``; ``None`` picks the authors' group for the task."""
    action_repeat: int | None = None
    """Env steps per agent step; ``None``: 2 for DMC (DDPG), the paper's per-domain repeat in
    dynamics mode, 1 for other envs."""
    latent_dim: int | None = None
    """Latent size; ``None`` takes the preset's (50, or 100 for hard tasks)."""
    hidden_dim: int = 512
    """Width of every MLP layer."""
    seed_episodes: int = 10
    """Episodes of uniform random actions before learning starts."""
    update_every: int = 2
    """Agent steps per update."""
    batch_size: int = 512
    """Sub-trajectories per update."""
    lr: float = 3e-4
    """Adam learning rate (model, actor, critic)."""
    weight_decay: float = 1e-6
    """Adam weight decay, on the encoder, dynamics and reward head (not the inverse dynamics, the
    actor or the critic)."""
    grad_clip: float = 10.0
    """Global grad-norm clip of the world model."""
    horizon: int = 5
    """Rollout horizon H of the consistency loss."""
    rho: float = 0.9
    """Rollout discount."""
    state_coef: float = 1.0
    """Weight of the latent-consistency term."""
    reward_coef: float = 1.0
    """Weight of the reward term."""
    loss: str = "cosine"
    """``"cosine"`` (the paper) or ``"mse"`` (ablation)."""
    inverse_dynamics: bool = False
    """Train an inverse-dynamics head jointly (pixels, distracting backgrounds)."""
    tau: float = 0.005
    """EMA rate of the momentum encoder and the target critics."""
    gamma: float = 0.99
    """Discount."""
    n_step: int = 3
    """n of the n-step TD target."""
    std_init: float | None = None
    """Exploration std at the start of the schedule (preset)."""
    std_final: float | None = None
    """Exploration std at the end of the schedule (preset)."""
    std_duration: int | None = None
    """Env steps over which the std decays linearly (preset)."""
    std_clip: float = 0.3
    """Clip of the target-policy smoothing noise."""
    eval_every: int = 10_000
    """Env steps between evaluations (and checkpoints)."""
    eval_episodes: int = 10
    """Episodes per evaluation, acting with the mean action (greedy plan in dynamics mode)."""
    eval_fixed_starts: bool = False
    """Start every evaluation from the same ``eval_episodes`` seeded starts; by default each
    evaluation takes the next starts of a stream seeded by ``seed`` (as the authors' evaluation
    env, whose episodes go on)."""
    bf16: bool = False
    """The updates' precision: ``True`` runs their matrix products in bfloat16 autocast
    (``--bf16``), ``False`` in float32 (the default, ``--fp32``). The run prints it at start, with
    a warning where the hardware has no native bf16."""
    compile: bool = False
    """Run the update's loss computations (the consistency loss over the H-step rollout, the
    critic loss, the actor loss), backward included, through ``torch.compile`` (inductor: fused
    vectorised C++ on the CPU, Triton on CUDA); the optimiser steps stay eager. Same numbers as
    the eager update up to float rounding. Compilation takes tens of seconds at the first
    update (less with inductor's on-disk cache warm); where it fails (no C++ compiler, an
    unsupported op) the run prints a warning naming the cause and goes on eagerly (``--compile``).
    """
    fuse_heads: bool = False
    """Run the first layers of networks that read the same input as one matrix product: the
    dynamics and the reward head, the two Q heads (``WorldModel.fuse_heads``,
    ``Critic.fuse_heads``). Same numbers to float rounding; off by default, as it did not pay on
    the CPUs measured (``python benchmarks/update_throughput.py --fuse-heads --plain``)."""
    separate_critic_trunks: bool = False
    """Give each of the twin Q heads its own ``Linear -> LayerNorm -> Tanh`` first layer, as
    TD3's independent critics; ``False`` (the authors' TCRL) shares one, and the two heads then
    agree closely, so ``min(Q1, Q2)`` corrects little overestimation
    (``python experiments/critic_bias.py RUN``)."""
    lazy_metrics: bool | None = None
    """Keep each update's metrics on the device and read them back only for the logged update
    (one per 100 agent steps), checking then for a NaN/inf loss in any update since (named with
    its env step); ``None``: on for CUDA, off on the CPU (which checks every update)."""
    pixels: bool = False
    """Learn from rendered frames (CNN over stacked RGB frames, random-shift augmentation)."""
    image_size: int = 64
    """Frame height and width in pixels (with ``pixels``)."""
    frame_stack: int = 3
    """Frames stacked per observation (with ``pixels``)."""
    camera_id: int = 0
    """DMC camera rendered (with ``pixels``)."""
    planner: dict[str, Any] = field(default_factory=dict)
    """MPPIController settings for dynamics mode (horizon, population, elites, iterations...);
    ``"preset"`` names :meth:`MPPIController.from_preset`'s settings to start from, e.g.
    ``{"preset": "fast"}`` (default: the paper's)."""

    def resolved(self) -> Config:
        """A copy with every ``None`` default filled from the task's preset.

        Raises:
            TypeError, ValueError: As :meth:`validate`, for this config or the resolved one.
        """
        self.check_types()
        preset = self.preset or default_preset(self.env)
        if preset not in PRESETS:
            raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {preset!r}")
        if self.mode not in ("ddpg", "dynamics"):
            raise ValueError(f"mode must be 'ddpg' or 'dynamics', got {self.mode!r}")
        values = dict(PRESETS[preset])
        filled = {k: v for k, v in values.items() if getattr(self, k) is None}
        repeat = self.action_repeat
        if repeat is None:
            task = task_name(self.env)
            if task is None:
                repeat = 1
            elif self.mode == "dynamics":
                repeat = DYNAMICS_ACTION_REPEAT.get(task.split("-")[0], 2)
            else:
                repeat = 2
        planner = dict(self.planner)
        if self.pixels:  # the paper's pixel planning settings (Appendix A)
            planner = {**PIXEL_PLANNER, **planner}
        cfg = dataclasses.replace(self, preset=preset, action_repeat=repeat, planner=planner,
                                  **filled)
        cfg.validate()
        return cfg

    def check_types(self) -> None:
        """Raises ``TypeError`` naming the first field whose value is not of its declared type
        (a bool is not an int, ``"false"`` is not a bool; an int is a float)."""
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            declared = str(f.type)
            if value is None and "None" in declared:
                continue
            kind = declared.split(" ")[0].split("[")[0]
            if kind == "int" and (isinstance(value, bool) or not isinstance(value, int)):
                raise TypeError(f"{f.name} must be an int, got {type(value).__name__} "
                                f"{value!r}; write e.g. {f.name}=10_000, not 1e4")
            ok = {"float": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
                  "bool": lambda v: isinstance(v, bool), "str": lambda v: isinstance(v, str),
                  "dict": lambda v: isinstance(v, dict)}.get(kind, lambda v: True)
            if not ok(value):
                words = {"float": "a number", "bool": "true or false", "str": "text",
                         "dict": "a JSON object"}[kind]
                raise TypeError(f"{f.name} must be {declared} ({words}), got "
                                f"{type(value).__name__} {value!r}")
        bad = [k for k in self.planner if not isinstance(k, str)]
        if bad:
            raise TypeError(f"planner keys must be MPPIController argument names, got {bad}")

    def validate(self) -> None:
        """Raises ``TypeError`` / ``ValueError`` naming the first field with a wrong type or an
        impossible value: every float finite, sizes and rates positive, weights and stds
        non-negative, discounts in range, so a run never starts with values that can only end
        in NaN losses or a crash.

        Example:
            >>> Config(lr=float("inf")).validate()
            Traceback (most recent call last):
            ...
            ValueError: lr must be a finite number, got inf
        """
        self.check_types()
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, float) and not math.isfinite(value):
                raise ValueError(f"{f.name} must be a finite number, got {value}")
        for name in _POSITIVE:
            value = getattr(self, name)
            if value is not None and value <= 0:
                raise ValueError(f"{name} must be positive, got {value}")
        for name in _NON_NEGATIVE:
            value = getattr(self, name)
            if value is not None and value < 0:
                raise ValueError(f"{name} must be >= 0, got {value}")
        for name, low_open in (("tau", True), ("rho", True), ("gamma", False)):
            value = getattr(self, name)
            if not (0 < value <= 1 if low_open else 0 <= value <= 1):
                interval = "(0, 1]" if low_open else "[0, 1]"
                raise ValueError(f"{name} must be in {interval}, got {value}")
        if self.loss not in ("cosine", "mse"):
            raise ValueError(f"loss must be 'cosine' or 'mse', got {self.loss!r}")
        if self.mode not in ("ddpg", "dynamics"):
            raise ValueError(f"mode must be 'ddpg' or 'dynamics', got {self.mode!r}")
        if not self.env:
            raise ValueError("env must be a Gymnasium id, got ''")
        if not self.out:
            raise ValueError("out must be a directory, got ''")

    @property
    def precision(self) -> str:
        """``"bf16"`` or ``"fp32"``, as :attr:`bf16` says.

        Example:
            >>> Config().precision, Config(bf16=True).precision
            ('fp32', 'bf16')
        """
        return "bf16" if self.bf16 else "fp32"

    def pixel_settings(self) -> dict[str, int]:
        """The pixel settings a checkpoint records (empty for state inputs)."""
        if not self.pixels:
            return {}
        return {"size": self.image_size, "frame_stack": self.frame_stack,
                "camera_id": self.camera_id}

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable copy."""
        return dataclasses.asdict(self)
