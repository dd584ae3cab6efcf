"""``python -m pretrain``: argument parsing, exit codes, and runs interrupted by SIGTERM and
SIGKILL that continue with ``--resume``."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import pytest
import torch

from conftest import NaNRewardEnv
from latentwrap import load_checkpoint
from pretrain.__main__ import main
from pretrain.cli import field_docs, parse_args
from pretrain.config import Config
from pretrain.resume import load_state
from pretrain.trainer import RESUME_FILE, Trainer

torch.set_num_threads(1)

TINY = ["--set", "hidden_dim=16", "--set", "batch_size=16", "--set", "latent_dim=8",
        "--set", "seed_episodes=1", "--eval-episodes", "1", "--threads", "1", "--no-progress"]


def child_env() -> dict[str, str]:
    return {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
            "PYTHONUNBUFFERED": "1"}


def pretrain_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "pretrain", *args]


def eval_steps(out: Path) -> list[int]:
    path = out / "eval.csv"
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        return [int(row["env_step"]) for row in csv.DictReader(f)]


def wait_for_evals(proc: subprocess.Popen, out: Path, count: int, timeout: float = 90) -> None:
    deadline = time.time() + timeout
    while len(eval_steps(out)) < count:
        if proc.poll() is not None:
            raise AssertionError(f"run ended early ({proc.returncode}): "
                                 f"{proc.stderr.read() if proc.stderr else ''}")
        if time.time() > deadline:
            proc.kill()
            raise AssertionError(f"no {count} evaluations within {timeout} s")
        time.sleep(0.1)


# ---------------------------------------------------------------------------- parsing
def test_steps_in_float_notation() -> None:
    cfg, resume, progress = parse_args(["--steps", "1e4", "--eval-every", "2.5e3"])
    assert cfg.steps == 10_000 and type(cfg.steps) is int
    assert cfg.eval_every == 2_500 and type(cfg.eval_every) is int
    assert (resume, progress) == (False, True)


def test_fractional_steps_are_refused(capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit) as exc:
        parse_args(["--steps", "1.5"])
    assert exc.value.code == 2
    assert "expected a whole number, got '1.5'" in capsys.readouterr().err


def test_set_overrides_with_the_fields_types() -> None:
    cfg, _, _ = parse_args([
        "--set", "batch_size=64", "--set", "lr=1e-3", "--set", "bf16=true", "--set",
        "preset=hard", "--set", "latent_dim=none", "--set", "steps=2e4", "--set",
        'planner={"horizon": 4, "population": 64}', "--set", "tau=0.01",
    ])
    assert cfg.batch_size == 64 and type(cfg.batch_size) is int
    assert cfg.lr == 1e-3 and type(cfg.lr) is float
    assert cfg.bf16 is True and cfg.preset == "hard" and cfg.latent_dim is None
    assert cfg.steps == 20_000 and type(cfg.steps) is int
    assert cfg.planner == {"horizon": 4, "population": 64} and cfg.tau == 0.01
    cfg.resolved()  # valid as a whole


def test_direct_flags_win_over_set() -> None:
    cfg, _, _ = parse_args(["--set", "steps=5", "--steps", "7", "--env", "Pendulum-v1"])
    assert cfg.steps == 7 and cfg.env == "Pendulum-v1"


@pytest.mark.parametrize(("item", "message"), [
    ("bogus=1", r"--set bogus=1: 'bogus' is not a Config field; `python -m pretrain --help` "
                r"lists every field with its type and default"),
    ("batch_siz=3", r"'batch_siz' is not a Config field; did you mean 'batch_size'\?"),
    ("batch_size", r"--set batch_size: expected FIELD=VALUE, e.g. --set batch_size=512"),
    ("batch_size=abc", r"--set batch_size=abc: batch_size takes int \(a whole number, 1e4 "
                       r"notation too\), got 'abc'; e.g. --set batch_size=512"),
    ("batch_size=1.5", r"batch_size takes int \(a whole number"),
    ("latent_dim=big", r"latent_dim takes int \| None \(a whole number, 1e4 notation too, or "
                       r"none\), got 'big'; e.g. --set latent_dim=100 or --set latent_dim=none"),
    ("bf16=maybe", r"bf16 takes bool \(true or false\), got 'maybe'; e.g. --set bf16=true"),
    ("lr=fast", r"--set lr=fast: lr takes float \(a number\), got 'fast'; e.g. --set lr=0.0003"),
    ("planner=[1]", r"planner takes dict\[str, Any\] \(a JSON object\), got '\[1\]'"),
    ("planner={bad", r"planner takes dict\[str, Any\] \(a JSON object\)"),
])
def test_bad_set_is_a_usage_error(item: str, message: str,
                                  capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit) as exc:
        parse_args(["--set", item])
    assert exc.value.code == 2
    assert re.search(message, capsys.readouterr().err), item


def test_help_lists_every_config_field_with_its_type_default_and_docstring(
        capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit) as exc:
        parse_args(["--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    help_lines = text.splitlines()
    docs = field_docs()
    for f in dataclasses.fields(Config):
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING \
            else f.default
        line = f"  {f.name}: {f.type} = {default!r}"
        assert line in help_lines, line
        # the field's docstring follows its line (first words, as wrapped)
        following = help_lines[help_lines.index(line) + 1].split()
        assert following[:3] == docs[f.name].replace("``", "").split()[:3], f.name


def test_field_docs_reads_every_field_docstring_from_the_source() -> None:
    docs = field_docs()
    assert set(docs) == {f.name for f in dataclasses.fields(Config)}
    assert all(docs.values())
    assert docs["lr"] == "Adam learning rate (model, actor, critic)."


def test_help_needs_no_torch() -> None:
    """``--help`` answers before the trainer (and torch) is imported."""
    code = ("import sys; from pretrain.__main__ import main\n"
            "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
            "print('torch' in sys.modules)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60, env=child_env())
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == "False"


def test_resume_reads_the_saved_config(tmp_path: Path) -> None:
    (tmp_path / "config.json").write_text(json.dumps(
        Config(env="Pendulum-v1", hidden_dim=16, steps=300, out=str(tmp_path)).to_dict()))
    cfg, resume, _ = parse_args(["--resume", "--out", str(tmp_path), "--steps", "900"])
    assert resume and cfg.env == "Pendulum-v1" and cfg.hidden_dim == 16 and cfg.steps == 900


# ------------------------------------------------------------------------- exit codes
def test_main_trains_and_prints_the_result(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    code = main(["--env", "Pendulum-v1", "--steps", "200", "--eval-every", "200", "--out",
                 str(tmp_path), *TINY])
    assert code == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["env_step"] == 200 and result["interrupted"] is False
    assert result["out"] == str(tmp_path)
    assert load_checkpoint(tmp_path).config["training"]["env_steps"] == 200


def test_resume_without_a_resume_file_exits_2(tmp_path: Path,
                                             capsys: pytest.CaptureFixture) -> None:
    assert main(["--resume", "--out", str(tmp_path / "nothing"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "cannot resume: no resume.safetensors in" in err and "without --resume" in err


def test_bad_value_exits_2_naming_the_field(tmp_path: Path,
                                           capsys: pytest.CaptureFixture) -> None:
    assert main(["--env", "Pendulum-v1", "--out", str(tmp_path), "--set", "lr=-1",
                 "--no-progress"]) == 2
    assert "error: lr must be positive, got -1.0" in capsys.readouterr().err


def test_discrete_env_exits_2_with_the_space_on_stderr(tmp_path: Path) -> None:
    proc = subprocess.run(
        pretrain_cmd("--env", "CartPole-v1", "--steps", "100", "--out", str(tmp_path), *TINY),
        capture_output=True, text=True, timeout=120, env=child_env(),
    )
    assert proc.returncode == 2, proc.stderr
    assert "continuous Box action space, got Discrete(2)" in proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""


NAN_ID = "LatentwrapTestCLI/NaNReward-v0"
if NAN_ID not in gym.registry:
    gym.register(NAN_ID, entry_point=NaNRewardEnv)


def test_nan_loss_exits_3_and_keeps_the_checkpoint(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture) -> None:
    code = main(["--env", NAN_ID, "--steps", "1000", "--eval-every", "100", "--out",
                 str(tmp_path), *TINY, "--set", "seed_episodes=0"])
    err = capsys.readouterr().err
    assert code == 3, err
    assert re.search(r"error: loss/\w+ is nan at env step 1[5-9]\d; stopped "
                                   r"without overwriting the last good checkpoint", err), err
    assert load_checkpoint(tmp_path).config["training"]["env_steps"] == 100
    assert eval_steps(tmp_path) == [100]


# ------------------------------------------------------------------ interrupt and resume
def assert_resumes_to_saved_state(out: Path) -> dict[str, Any]:
    """A Trainer resumed from ``out`` holds exactly what the resume file holds."""
    tensors, meta = load_state(out / RESUME_FILE)
    cfg = Config(**json.loads((out / "config.json").read_text()))
    trainer = Trainer(cfg, resume=True, progress=False)
    counters = meta["counters"]
    assert (trainer.env_step, trainer.agent_step, trainer.episode) == (
        counters["env_step"], counters["agent_step"], counters["episode"])
    for name, module in trainer.agent.modules().items():
        for key, value in module.state_dict().items():
            assert torch.equal(value, tensors[f"{name}.{key}"]), f"{name}.{key}"
    for name, optim in trainer.agent.optimizers().items():
        state = optim.state_dict()["state"]
        assert state, name
        for pid, values in state.items():
            for key, value in values.items():  # Adam's step counts, exp_avg, exp_avg_sq
                assert torch.equal(value, tensors[f"optim.{name}.{pid}.{key}"]), (name, key)
    assert len(trainer.buffer) == tensors["buffer.actions"].shape[0] == counters["agent_step"]
    for key, value in trainer.buffer.state_dict().items():
        assert torch.equal(value, tensors[f"buffer.{key}"]), key
    assert torch.equal(trainer.generator.get_state(), tensors["rng.generator"])
    assert torch.equal(torch.get_rng_state(), tensors["rng.torch"])
    assert trainer.np_random.bit_generator.state == meta["np_random"]
    return counters


def continue_run(out: Path, steps: int) -> dict[str, Any]:
    proc = subprocess.run(
        pretrain_cmd("--resume", "--out", str(out), "--steps", str(steps), "--no-progress"),
        capture_output=True, text=True, timeout=120, env=child_env(),
    )
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["env_step"] == steps and not result["interrupted"]
    assert eval_steps(out)[-1] == steps
    return result


def start_long_run(out: Path) -> subprocess.Popen:
    return subprocess.Popen(
        pretrain_cmd("--env", "Pendulum-v1", "--steps", "100000", "--eval-every", "200",
                     "--out", str(out), *TINY),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=child_env(),
    )


def test_sigterm_saves_and_resume_continues(tmp_path: Path) -> None:
    proc = start_long_run(tmp_path)
    try:
        wait_for_evals(proc, tmp_path, 1)
        time.sleep(0.5)  # between evaluations
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr
    assert "stopping at env step" in stderr and "--resume" in stderr
    result = json.loads(stdout.strip().splitlines()[-1])
    assert result["interrupted"] is True and 200 <= result["env_step"] < 100_000
    counters = assert_resumes_to_saved_state(tmp_path)
    assert counters["env_step"] == result["env_step"]  # saved where it stopped
    assert load_checkpoint(tmp_path).config["training"]["env_steps"] == result["env_step"]
    continue_run(tmp_path, counters["env_step"] + 100)


def test_sigkill_keeps_the_last_checkpoint_and_resume_continues(tmp_path: Path) -> None:
    proc = start_long_run(tmp_path)
    try:
        wait_for_evals(proc, tmp_path, 2)
        time.sleep(0.3)
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    evaluated = eval_steps(tmp_path)
    ckpt = load_checkpoint(tmp_path)  # the previous checkpoint is intact
    assert ckpt.config["training"]["env_steps"] in evaluated
    counters = assert_resumes_to_saved_state(tmp_path)
    assert counters["env_step"] in evaluated and counters["env_step"] >= 200
    assert not [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
    continue_run(tmp_path, counters["env_step"] + 100)


def test_resuming_a_run_from_before_new_evaluation_starts_keeps_its_fixed_starts(tmp_path):
    old = Config(env="Pendulum-v1", out=str(tmp_path / "old")).to_dict()
    del old["eval_fixed_starts"]  # a config.json written before the option existed
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "config.json").write_text(json.dumps(old))
    cfg, resume, _ = parse_args(["--resume", "--out", str(tmp_path / "old")])
    assert resume and cfg.eval_fixed_starts is True
    new = Config(env="Pendulum-v1", out=str(tmp_path / "new")).to_dict()
    (tmp_path / "new").mkdir()
    (tmp_path / "new" / "config.json").write_text(json.dumps(new))
    cfg, _, _ = parse_args(["--resume", "--out", str(tmp_path / "new")])
    assert cfg.eval_fixed_starts is False


# ------------------------------------------------------------------ bad input: one error line
def assert_one_error_line(capsys: pytest.CaptureFixture, argv: list[str], pattern: str) -> None:
    """``argv`` is refused before anything is built: exit 2, one ``error:`` line naming it."""
    from pretrain.cli import checked_args

    with pytest.raises(SystemExit) as exc:
        checked_args(argv)
    err = capsys.readouterr().err
    assert exc.value.code == 2, err
    errors = [line for line in err.splitlines() if "error:" in line]
    assert len(errors) == 1 and "Traceback" not in err, err
    assert re.search(pattern, errors[0]), errors[0]


def test_bad_inputs_are_refused_before_the_env_is_built(tmp_path: Path,
                                                       capsys: pytest.CaptureFixture) -> None:
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    env = ["--env", "Pendulum-v1", "--out", str(tmp_path / "run")]
    for argv, pattern in [
        (["--env", "Nope-v0", "--out", str(tmp_path)], r"unknown env id 'Nope-v0'"),
        (["--env", "Pendulum-v1", "--out", str(a_file)], r"--out .*a_file is a file"),
        (["--env", "Pendulum-v1", "--out", str(a_file / "x")], r"a_file is a file"),
        ([*env, "--device", "tpu"], r"device 'tpu' is not a torch device"),
        ([*env, "--device", "cuda:7"], r"device 'cuda:7' is not available"),
        ([*env, "--set", "lr=inf"], r"error: lr must be a finite number, got inf"),
        ([*env, "--set", "grad_clip=nan"], r"error: grad_clip must be a finite number"),
        ([*env, "--set", "std_clip=-1"], r"std_clip must be >= 0"),
        ([*env, "--set", "seed=-3"], r"seed must be >= 0"),
        ([*env, "--mode", "dynamics", "--set", 'planner={"horizn": 3}'],
         r"MPPIController takes no argument\(s\) \['horizn'\]"),
        # planner settings are checked in DDPG mode too, where no plan is made during training
        ([*env, "--set", 'planner={"horizon": -1}'], r"error: horizon must be >= 1, got -1"),
        ([*env, "--mode", "dynamics", "--set", 'planner={"temperature": 1e39}'],
         r"temperature must be at most .*float32's largest"),
        ([*env, "--mode", "dynamics", "--set", 'planner={"preset": "turbo"}'],
         r"planner: preset must be one of \['fast', 'paper', 'realtime'\], got 'turbo'"),
        ([*env, "--set", 'planner={"preset": "fast", "elites": 999}'],
         r"error: elites .*population"),
    ]:
        assert_one_error_line(capsys, argv, pattern)
    assert not (tmp_path / "run").exists()  # nothing was written


@pytest.mark.parametrize(("content", "pattern"), [
    ("{not json", r"cannot resume: .*config.json is not a readable JSON file"),
    ("[1, 2]", r"config.json holds list, not the JSON object"),
    ('{"learning_rate": 0.1}', r"has field\(s\) \['learning_rate'\] that no pretraining config"),
    ('{"lr": "fast"}', r"lr must be float \(a number\), got str 'fast'"),
    ('{"bf16": "false"}', r"bf16 must be bool \(true or false\), got str 'false'"),
])
def test_resume_with_a_foreign_or_garbage_config_exits_2(tmp_path: Path, content: str,
                                                        pattern: str,
                                                        capsys: pytest.CaptureFixture) -> None:
    (tmp_path / "config.json").write_text(content)
    assert_one_error_line(capsys, ["--resume", "--out", str(tmp_path)], pattern)


def test_resume_with_a_corrupt_resume_state_exits_2(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture) -> None:
    from pretrain.resume import save_state

    cfg = Config(env="Pendulum-v1", out=str(tmp_path)).to_dict()
    (tmp_path / "config.json").write_text(json.dumps(cfg))
    state = tmp_path / RESUME_FILE
    argv = ["--resume", "--out", str(tmp_path)]
    state.write_bytes(b"\x00" * 5)
    assert_one_error_line(capsys, argv, r"is not a readable resume state: not a safetensors")
    save_state(state, {"w": torch.zeros(2)}, {"step": 1})
    assert_one_error_line(capsys, argv, r"its meta lacks \['config', 'optimizers'")
    good = {"config": cfg, "optimizers": {}, "np_random": {},
            "counters": {"env_step": 0, "agent_step": 0, "episode": 0}}
    save_state(state, {"w": torch.zeros(2)}, good)
    assert_one_error_line(capsys, argv, r"it lacks the tensors \['rng.generator', 'rng.torch'\]")
    data = state.read_bytes()
    state.write_bytes(data[: len(data) // 2])  # truncated
    assert_one_error_line(capsys, argv, r"not a readable resume state")


def test_resume_state_that_does_not_fit_the_model_exits_2(tmp_path: Path,
                                                          capsys: pytest.CaptureFixture) -> None:
    from pretrain.resume import save_state

    cfg = Config(env="Pendulum-v1", out=str(tmp_path), hidden_dim=16,
                 latent_dim=8).resolved().to_dict()
    meta = {"config": cfg, "optimizers": {}, "np_random": {},
            "counters": {"env_step": 0, "agent_step": 0, "episode": 0}}
    save_state(tmp_path / RESUME_FILE, {"rng.generator": torch.Generator().get_state(),
                                        "rng.torch": torch.get_rng_state(),
                                        "model.encoder.0.weight": torch.zeros(1)}, meta)
    (tmp_path / "config.json").write_text(json.dumps(cfg))
    code = main(["--resume", "--out", str(tmp_path), "--no-progress", "--threads", "1"])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err
    assert re.search(r"error: cannot resume .*: its resume state does not fit this run", err), err


def test_unknown_env_id_is_one_line_in_a_real_process(tmp_path: Path) -> None:
    proc = subprocess.run(pretrain_cmd("--env", "Nope-v0", "--out", str(tmp_path)),
                          capture_output=True, text=True, timeout=120, env=child_env())
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "error: unknown env id 'Nope-v0': Environment `Nope` doesn't exist. Did you mean: "
        "`Hopper`?"], proc.stderr
