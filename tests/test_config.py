"""The pretraining config: the paper's defaults, presets by task, action repeat, validation."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch

from pretrain.config import PRESETS, Config, default_preset, task_name

torch.set_num_threads(1)

PAPER_DEFAULTS = {
    "batch_size": 512, "lr": 3e-4, "horizon": 5, "rho": 0.9, "tau": 0.005, "gamma": 0.99,
    "n_step": 3, "seed_episodes": 10, "update_every": 2, "hidden_dim": 512, "std_clip": 0.3,
    "grad_clip": 10.0, "weight_decay": 1e-6, "eval_episodes": 10, "state_coef": 1.0,
    "reward_coef": 1.0, "loss": "cosine", "mode": "ddpg", "device": "auto", "bf16": False,
}


@pytest.mark.parametrize(("name", "value"), sorted(PAPER_DEFAULTS.items()))
def test_paper_default(name: str, value: object) -> None:
    got = getattr(Config(), name)
    assert got == value and type(got) is type(value)


def test_defaults_have_their_declared_type() -> None:
    hints = {f.name: f.type for f in dataclasses.fields(Config)}
    cfg = Config()
    for name in hints:
        value = getattr(cfg, name)
        declared = hints[name]
        if value is None:
            assert "None" in declared, name
        elif declared.startswith(("int", "float", "str", "bool")):
            assert type(value).__name__ == declared.split(" ")[0], (name, value, declared)


@pytest.mark.parametrize(("env", "preset", "duration", "final", "latent"), [
    ("dm_control/cartpole-swingup-v0", "easy", 50_000, 0.1, 50),
    ("dm_control/walker-walk-v0", "easy", 50_000, 0.1, 50),
    ("dm_control/walker-run-v0", "medium", 150_000, 0.1, 50),
    ("dm_control/cheetah-run-v0", "medium", 150_000, 0.1, 50),
    ("dm_control/cartpole-swingup_sparse-v0", "medium", 150_000, 0.1, 50),
    ("dm_control/dog-run-v0", "hard", 500_000, 0.2, 100),
    ("dm_control/humanoid-walk-v0", "hard", 500_000, 0.2, 100),
    ("Pendulum-v1", "easy", 50_000, 0.1, 50),
    ("HalfCheetah-v5", "easy", 50_000, 0.1, 50),
])
def test_preset_by_task(env: str, preset: str, duration: int, final: float, latent: int) -> None:
    cfg = Config(env=env).resolved()
    assert (cfg.preset, cfg.std_init, cfg.std_final, cfg.std_duration, cfg.latent_dim) == (
        preset, 1.0, final, duration, latent)


def test_the_pipelines_dmc_prefix_is_the_librarys() -> None:
    # spelled out in pretrain.config so that --help needs no torch; it must stay the same string
    from latentwrap.envs.dmc import DMC_PREFIX
    from pretrain import config

    assert config.DMC_PREFIX == DMC_PREFIX


def test_task_name_and_default_preset() -> None:
    assert task_name("dm_control/ball_in_cup-catch-v0") == "ball_in_cup-catch"
    assert task_name("Pendulum-v1") is None
    assert default_preset("dm_control/dog-trot-v0") == "hard"
    assert default_preset("MountainCarContinuous-v0") == "easy"
    assert set(PRESETS) == {"easy", "medium", "hard"}


@pytest.mark.parametrize(("env", "mode", "repeat"), [
    ("dm_control/cartpole-swingup-v0", "dynamics", 8),
    ("dm_control/cartpole-balance-v0", "dynamics", 8),
    ("dm_control/reacher-easy-v0", "dynamics", 4),
    ("dm_control/cheetah-run-v0", "dynamics", 4),
    ("dm_control/quadruped-walk-v0", "dynamics", 4),
    ("dm_control/ball_in_cup-catch-v0", "dynamics", 6),
    ("dm_control/walker-walk-v0", "dynamics", 2),
    ("dm_control/dog-run-v0", "dynamics", 2),
    ("dm_control/finger-spin-v0", "dynamics", 2),
    ("dm_control/cartpole-swingup-v0", "ddpg", 2),
    ("dm_control/reacher-easy-v0", "ddpg", 2),
    ("Pendulum-v1", "ddpg", 1),
    ("Pendulum-v1", "dynamics", 1),
])
def test_action_repeat_by_mode_and_domain(env: str, mode: str, repeat: int) -> None:
    assert Config(env=env, mode=mode).resolved().action_repeat == repeat


def test_overrides_win_over_presets() -> None:
    cfg = Config(env="dm_control/dog-run-v0", latent_dim=32, std_final=0.05,
                 std_duration=1234, action_repeat=3, mode="dynamics").resolved()
    assert (cfg.latent_dim, cfg.std_final, cfg.std_duration, cfg.action_repeat) == (
        32, 0.05, 1234, 3)
    assert cfg.std_init == 1.0  # what was not overridden still comes from the preset
    hard = Config(env="dm_control/cartpole-swingup-v0", preset="hard").resolved()
    assert (hard.preset, hard.std_final, hard.std_duration, hard.latent_dim) == (
        "hard", 0.2, 500_000, 100)


@pytest.mark.parametrize(("env", "steps"), [
    ("dm_control/cartpole-swingup-v0", 500_000),
    ("dm_control/walker-walk-v0", 500_000),
    ("dm_control/walker-run-v0", 1_000_000),
    ("dm_control/reacher-easy-v0", 1_000_000),
    ("dm_control/dog-run-v0", 5_000_000),
    ("dm_control/humanoid-walk-v0", 5_000_000),
    ("Pendulum-v1", 500_000),
])
def test_run_length_by_preset(env: str, steps: int) -> None:
    assert Config().steps is None
    cfg = Config(env=env).resolved()
    assert cfg.steps == steps and cfg.steps == PRESETS[cfg.preset]["steps"]
    assert cfg.steps == {"easy": 500, "medium": 1_000, "hard": 5_000}[cfg.preset] * 1000


def test_explicit_steps_win_over_the_preset() -> None:
    assert Config(env="dm_control/dog-run-v0", steps=30_000).resolved().steps == 30_000
    chosen = Config(env="dm_control/cartpole-swingup-v0", preset="hard").resolved()
    assert chosen.steps == 5_000_000  # a chosen preset brings its run length


@pytest.mark.parametrize(("argv", "steps"), [
    (["--env", "dm_control/walker-run-v0"], 1_000_000),
    (["--env", "dm_control/dog-run-v0"], 5_000_000),
    (["--env", "dm_control/cartpole-swingup-v0", "--set", "preset=medium"], 1_000_000),
    (["--env", "dm_control/dog-run-v0", "--steps", "2e4"], 20_000),
    (["--env", "dm_control/dog-run-v0", "--set", "steps=3000"], 3_000),
])
def test_command_line_steps_default_by_preset(argv: list[str], steps: int) -> None:
    from pretrain.cli import parse_args

    cfg, _, _ = parse_args(argv)
    assert cfg.resolved().steps == steps


def test_resolved_is_a_copy_and_idempotent() -> None:
    cfg = Config(env="dm_control/walker-run-v0")
    resolved = cfg.resolved()
    assert cfg.preset is None and cfg.latent_dim is None and cfg.steps is None
    assert resolved.resolved() == resolved


def test_to_dict_round_trips_through_json() -> None:
    cfg = Config(env="Pendulum-v1", planner={"horizon": 4}).resolved()
    assert Config(**json.loads(json.dumps(cfg.to_dict()))) == cfg


@pytest.mark.parametrize(("field", "value"), [
    ("steps", 0), ("batch_size", -1), ("horizon", 0), ("n_step", 0), ("update_every", 0),
    ("eval_every", 0), ("hidden_dim", 0), ("eval_episodes", 0), ("seed_episodes", -1),
    ("lr", 0.0), ("lr", -1e-3), ("tau", 0.0), ("tau", 1.5), ("gamma", 1.01), ("gamma", -0.1),
    ("rho", 0.0), ("rho", 1.5), ("grad_clip", 0.0), ("weight_decay", -1e-6),
    ("std_clip", -0.1), ("latent_dim", 0), ("action_repeat", 0), ("std_init", -1.0),
    ("std_final", -0.1), ("std_duration", -5), ("state_coef", -1.0), ("reward_coef", -1.0),
    ("threads", 0),
])
def test_bad_value_raises_naming_the_field(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=rf"^{field} "):
        Config(env="Pendulum-v1", **{field: value}).resolved()


@pytest.mark.parametrize(("field", "value", "pattern"), [
    ("loss", "l1", r"loss must be 'cosine' or 'mse'"),
    ("mode", "ppo", r"mode must be 'ddpg' or 'dynamics'"),
    ("preset", "extreme", r"preset must be one of \['easy', 'hard', 'medium'\]"),
])
def test_bad_choice_raises_naming_the_field(field: str, value: str, pattern: str) -> None:
    with pytest.raises(ValueError, match=pattern):
        Config(**{field: value}).resolved()


@pytest.mark.parametrize(("field", "value"), [
    ("steps", 1e4), ("batch_size", 64.0), ("seed_episodes", True), ("hidden_dim", "64"),
])
def test_wrong_type_raises_naming_the_field(field: str, value: object) -> None:
    with pytest.raises(TypeError, match=rf"^{field} must be an int"):
        Config(env="Pendulum-v1", **{field: value}).resolved()
