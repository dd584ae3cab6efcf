"""Checks of a pretraining run's settings that need neither an env nor a model, run before either
is built: the config's types and ranges, the device, the env id, the output directory, the resume
state and the planner's argument names. Each failure is one ``TypeError`` / ``ValueError`` /
``FileNotFoundError`` whose message names the setting and a fix; the CLI prints it as one
``error:`` line and exits 2.

Example:
    >>> from pretrain.config import Config
    >>> check_run(Config(env="Pendulum-v1", out="runs/p"), resume=False).action_repeat
    1
    >>> check_run(Config(env="Pendulm-v1"), resume=False)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    ValueError: unknown env id 'Pendulm-v1': ...
"""

from __future__ import annotations

import inspect
import os
from pathlib import Path

import gymnasium as gym

from latentwrap.device import resolve_device
from latentwrap.envs.rendering import register_dm_control
from latentwrap.planner import settings as planner_settings
from latentwrap.planner.controller import MPPIController
from pretrain.config import Config
from pretrain.resume import check_state
from pretrain.trainer import RESUME_FILE

__all__ = ["check_env_id", "check_out", "check_run"]

#: MPPIController arguments the run sets itself (or JSON cannot give), not through ``planner``.
_PLANNER_OWN = ("self", "ckpt", "device", "seed", "actor", "critic")


def check_run(cfg: Config, *, resume: bool) -> Config:
    """Every check of ``cfg`` that needs no env and no model; returns ``cfg.resolved()``.

    Raises:
        TypeError, ValueError: For a field of the wrong type or out of range, a device this
            machine lacks, an unknown env id, an ``out`` that is a file or cannot be created,
            an unreadable resume state, or a planner argument MPPIController does not take.
        FileNotFoundError: For ``resume`` without a resume state in ``out``.
    """
    cfg = cfg.resolved()
    resolve_device(cfg.device)
    check_env_id(cfg.env)
    out = Path(cfg.out)
    check_out(out)
    if resume:
        state = out / RESUME_FILE
        if not state.is_file():
            raise FileNotFoundError(f"cannot resume: no {RESUME_FILE} in {out}; start the run "
                                    "without --resume")
        check_state(state)
    known = set(inspect.signature(MPPIController.__init__).parameters) - set(_PLANNER_OWN)
    known.add("preset")  # MPPIController.from_preset's name for the settings to start from
    unknown = sorted(set(cfg.planner) - known)
    if unknown:
        raise ValueError(f"planner: MPPIController takes no argument(s) {unknown}; it takes "
                         f"{sorted(known)}")
    settings = dict(cfg.planner)
    preset = settings.pop("preset", "paper")
    presets = planner_settings.PRESETS
    if not isinstance(preset, str) or preset not in presets:
        raise ValueError(f"planner: preset must be one of {sorted(presets)}, got {preset!r}")
    settings = {**planner_settings.DEFAULTS, **presets[preset], **settings}
    if settings["policy_guidance"] == "auto":  # decided by the checkpoint: either is valid
        settings["policy_guidance"] = False
    # checked in every mode: a bad planner setting is refused even where no plan is made yet
    planner_settings.check_settings(**settings)
    return cfg


def check_env_id(env_id: str) -> None:
    """Raises ``ValueError`` if ``env_id`` is not registered (``dm_control/`` ids via shimmy).

    Example:
        >>> check_env_id("Pendulum-v1")
    """
    try:
        register_dm_control(env_id)
    except ImportError as exc:
        raise ValueError(f"env {env_id!r} needs a package that is not installed ({exc}); "
                         "pip install shimmy[dm-control] for dm_control/ ids") from None
    try:
        gym.spec(env_id)
    except gym.error.Error as exc:
        raise ValueError(f"unknown env id {env_id!r}: {exc}") from None


def check_out(out: Path) -> None:
    """Raises ``ValueError`` if ``out`` is not a directory that exists or can be created."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file, not a directory; pass a directory (created "
                         "if missing)")
    parent = out
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise ValueError(f"--out {out} cannot be created: {parent} is a file")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"--out {out} cannot be written: no write permission in {parent}")
