"""``python -m pretrain.sweep``: runs on local Ray (2 CPUs), retries after a killed worker, runs
that fail for good, re-runs that skip finished runs, the summary across seeds, Ray as an optional
import; and a SIGTERM in the middle of an evaluation, which the trainer acts on at once."""

from __future__ import annotations

import csv
import io
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from pretrain.config import Config
from pretrain.resume import load_state
from pretrain.sweep import (
    WORKERS_DIR,
    Run,
    is_finished,
    main,
    parse_args,
    run_sweep,
    seed_stats,
    summarize,
)
from pretrain.trainer import RESUME_FILE, Trainer

torch.set_num_threads(1)

TINY = ["--eval-every", "200", "--eval-episodes", "1", "--set", "hidden_dim=16",
        "--set", "batch_size=16", "--set", "latent_dim=8", "--set", "seed_episodes=1",
        "--poll", "0.2"]
TASKS = ("Pendulum-v1", "MountainCarContinuous-v0")  # run dirs Pendulum-v1/, MountainCarContinuous/


def child_env() -> dict[str, str]:
    return {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}


def eval_rows(run_dir: Path) -> list[dict[str, str]]:
    with open(run_dir / "eval.csv", newline="") as f:
        return list(csv.DictReader(f))


def sweep(*args: str) -> tuple[list[Run], str]:
    """Runs a sweep on the module's Ray instance; returns its runs and what it printed."""
    out = io.StringIO()
    runs = run_sweep(parse_args([*args, *TINY]), stream=out)
    return runs, out.getvalue()


@pytest.fixture(scope="module")
def local_ray() -> Any:
    ray = pytest.importorskip("ray")
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"OMP_NUM_THREADS": "1"}})
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def finished_sweep(local_ray: Any, tmp_path_factory: pytest.TempPathFactory
                   ) -> tuple[Path, list[Run], str]:
    out = tmp_path_factory.mktemp("sweep")
    runs, printed = sweep("--env", *TASKS, "--seed", "1", "2", "--steps", "400",
                          "--out", str(out))
    return out, runs, printed


# ---------------------------------------------------------------------------------- sweeps
def test_a_two_task_two_seed_sweep_writes_four_runs_and_the_summary(
        finished_sweep: tuple[Path, list[Run], str]) -> None:
    out, runs, printed = finished_sweep
    assert [(r.name, r.state, r.attempts) for r in runs] == [
        ("Pendulum-v1/seed-1", "done", 1), ("Pendulum-v1/seed-2", "done", 1),
        ("MountainCarContinuous/seed-1", "done", 1), ("MountainCarContinuous/seed-2", "done", 1)]
    for run in runs:
        assert run.out == out / run.name
        for name in ("latentwrap.safetensors", "resume.safetensors", "config.json", "tb"):
            assert (run.out / name).exists(), (run.name, name)
        assert [r["env_step"] for r in eval_rows(run.out)] == ["200", "400"]
        cfg = json.loads((run.out / "config.json").read_text())
        assert (cfg["env"], cfg["seed"], cfg["threads"], cfg["hidden_dim"]) == (
            run.env, run.seed, 1, 16)
        assert is_finished(run.out, 400) and not is_finished(run.out, 600)
    for task in ("Pendulum-v1", "MountainCarContinuous"):
        with open(out / "summary" / f"{task}.csv", newline="") as f:
            rows = list(csv.DictReader(f))
        seeds = [eval_rows(out / task / f"seed-{s}") for s in (1, 2)]
        assert [r["env_step"] for r in rows] == ["200", "400"]
        for i, row in enumerate(rows):
            values = [float(s[i]["eval_return"]) for s in seeds]
            assert float(row["mean"]) == pytest.approx(np.mean(values), abs=1e-3)
            assert float(row["min"]) == min(values) and row["n"] == "2"
        assert (out / "summary" / f"{task}.png").read_bytes()[:4] == b"\x89PNG"
    md = (out / "summary" / "summary.md").read_text()
    assert "## Pendulum-v1 (seeds 1, 2)" in md and "## MountainCarContinuous (seeds 1, 2)" in md
    assert "Ray logs" in printed and "done" in printed


def test_running_a_finished_sweep_again_trains_nothing(
        finished_sweep: tuple[Path, list[Run], str], capsys: pytest.CaptureFixture) -> None:
    out, runs, _ = finished_sweep
    files = [run.out / name for run in runs
             for name in ("eval.csv", "resume.safetensors", "latentwrap.safetensors")]
    before = {path: path.stat().st_mtime_ns for path in files}
    code = main(["--env", *TASKS, "--seed", "1", "2", "--steps", "400", "--out", str(out),
                 *TINY])
    printed = capsys.readouterr().out
    assert code == 0
    assert printed.count("done (already finished)") == 4
    assert "4 of 4 runs done (4 already finished, skipped); 0 failed" in printed
    assert {path: path.stat().st_mtime_ns for path in files} == before


def test_a_killed_worker_is_retried_and_never_rewrites_evaluation_rows(
        local_ray: Any, tmp_path: Path) -> None:
    steps = 1400
    result: dict[str, Any] = {}

    def drive() -> None:
        result["runs"], result["printed"] = sweep(
            "--env", "Pendulum-v1", "--seed", "3", "--steps", str(steps), "--out", str(tmp_path))

    thread = threading.Thread(target=drive)
    thread.start()
    run_dir = tmp_path / "Pendulum-v1" / "seed-3"
    status = tmp_path / WORKERS_DIR / "Pendulum-v1-seed-3.json"
    def resumable() -> bool:
        return (status.is_file() and (run_dir / RESUME_FILE).is_file()
                and (run_dir / "eval.csv").is_file() and bool(eval_rows(run_dir)))

    deadline = time.time() + 300  # Ray starts slowly on a loaded machine
    while time.time() < deadline and not resumable():
        time.sleep(0.05)  # killed once it has a state to resume from
    assert resumable(), "the run wrote no evaluation and resume state within 300 s"
    seen = eval_rows(run_dir)
    pid = json.loads(status.read_text())["pid"]
    os.kill(pid, signal.SIGKILL)
    thread.join(timeout=420)  # the retry starts a new Ray worker: slow on a loaded machine
    assert not thread.is_alive()
    (run,) = result["runs"]
    assert int(seen[-1]["env_step"]) < steps  # killed mid-run
    assert (run.state, run.attempts) == ("done", 2), result["printed"]
    assert "WorkerCrashedError" in result["printed"] and "retry 1/3" in result["printed"]
    assert json.loads(status.read_text())["pid"] != pid
    rows = eval_rows(run_dir)
    assert [int(r["env_step"]) for r in rows] == list(range(200, steps + 1, 200))
    # rows written before the kill stay as they were (the newest may have lacked its state)
    assert rows[:len(seen) - 1] == seen[:-1]
    assert load_state(run_dir / RESUME_FILE)[1]["counters"]["env_step"] == steps
    with open(run_dir / "episodes.csv", newline="") as f:
        episode_steps = [int(row["env_step"]) for row in csv.DictReader(f)]
    assert episode_steps == list(range(200, steps + 1, 200))  # 200-step episodes, each once


def test_runs_that_cannot_succeed_are_reported_once_and_not_retried(
        local_ray: Any, tmp_path: Path) -> None:
    runs, printed = sweep("--env", "Pendulum-v1", "LatentwrapNoSuchEnv-v0", "CartPole-v1",
                          "--steps", "200", "--out", str(tmp_path))
    good, unknown, discrete = runs
    assert good.state == "done" and is_finished(good.out, 200)
    assert (unknown.state, unknown.attempts) == ("failed", 1)
    assert (discrete.state, discrete.attempts) == ("failed", 1)
    assert "NameNotFound" in unknown.error and "LatentwrapNoSuchEnv" in unknown.error
    assert "continuous Box action space, got Discrete(2)" in discrete.error
    assert printed.count(f"LatentwrapNoSuchEnv/seed-1 failed, not retried: {unknown.error}") == 1
    assert printed.count(unknown.error) == 1 and printed.count(discrete.error) == 1
    assert "retry" not in printed


# ------------------------------------------------------------------------ the command line
def test_the_pipeline_options_are_checked_and_per_run_ones_refused(tmp_path: Path,
                                                                   capsys: Any) -> None:
    opts = parse_args(["--env", "dm_control/cartpole-swingup-v0", "Pendulum-v1", "--out",
                       str(tmp_path), "--cpus-per-run", "2", "--gpus-per-run", "0.5",
                       "--mode", "dynamics", "--set", "batch_size=64"])
    assert opts.steps == {"dm_control/cartpole-swingup-v0": 500_000, "Pendulum-v1": 500_000}
    run = opts.runs()[0]
    assert run.out == tmp_path / "cartpole-swingup" / "seed-1"
    cfg = parse_args_pipeline(opts.run_argv(run))
    assert (cfg.mode, cfg.batch_size, cfg.threads, cfg.out) == ("dynamics", 64, 2, str(run.out))
    assert opts.gpus_per_run == 0.5
    for bad, message in ((["--resume"], "--resume is set per run by the sweep"),
                         (["--threads", "2"], "--threads is set per run by the sweep; use "
                                              "--cpus-per-run"),
                         (["--set", "lr=-1"], "lr must be positive"),
                         (["--seed", "1", "1"], "--seed lists a seed twice")):
        with pytest.raises(SystemExit):
            parse_args(["--env", "Pendulum-v1", "--out", str(tmp_path), *bad])
        assert message in capsys.readouterr().err


def parse_args_pipeline(argv: list[str]) -> Config:
    from pretrain.cli import parse_args as pipeline_args

    return pipeline_args(argv)[0]


def test_ray_is_never_imported_by_the_library_or_the_pipeline() -> None:
    code = ("import sys, latentwrap, pretrain.trainer, pretrain.__main__, pretrain.sweep; "
            "print('ray' in sys.modules)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, env=child_env())
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "False"


def test_a_sweep_without_ray_names_the_extra_to_install(tmp_path: Path) -> None:
    code = ("import sys; sys.modules['ray'] = None; from pretrain.sweep import main; "
            f"main(['--env', 'Pendulum-v1', '--steps', '200', '--out', {str(tmp_path)!r}])")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, env=child_env())
    assert proc.returncode != 0
    assert 'needs Ray: pip install -e ".[sweep]"' in proc.stderr
    assert "Traceback" not in proc.stderr and not (tmp_path / "Pendulum-v1").exists()


# ---------------------------------------------------------------------------- the summary
def write_eval(path: Path, points: list[tuple[int, float]]) -> None:
    path.mkdir(parents=True)
    with open(path / "eval.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["env_step", "eval_return", "episodes", "wall_time_s"])
        writer.writerows([(step, ret, 1, 0.5) for step, ret in points])


def test_summary_statistics_across_seeds(tmp_path: Path, capsys: Any) -> None:
    curves = {1: [(100, 1.0), (200, 4.0)], 2: [(100, 3.5), (200, 8.0)], 3: [(100, 5.0)]}
    for seed, points in curves.items():
        write_eval(tmp_path / "walker-walk" / f"seed-{seed}", points)
    write_eval(tmp_path / "cheetah-run" / "seed-7", [(100, -2.0)])
    assert main(["--summarize", str(tmp_path)]) == 0
    with open(tmp_path / "summary" / "walker-walk.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["env_step"] for r in rows] == ["100", "200"]
    for row, values in zip(rows, ([1.0, 3.5, 5.0], [4.0, 8.0]), strict=True):
        assert float(row["mean"]) == pytest.approx(np.mean(values), abs=1e-4)
        assert float(row["std"]) == pytest.approx(np.std(values), abs=1e-4)
        assert (float(row["min"]), float(row["max"])) == (min(values), max(values))
        assert int(row["n"]) == len(values)
    md = (tmp_path / "summary" / "summary.md").read_text()
    assert "## walker-walk (seeds 1, 2, 3)" in md and "## cheetah-run (seeds 7)" in md
    assert "| 100 | 3.2 | 1.6 | 1.0 | 5.0 | 3 |" in md
    assert "![walker-walk](walker-walk.png)" in md
    assert (tmp_path / "summary" / "cheetah-run.png").is_file()
    assert "summary.md" in capsys.readouterr().out


def test_summary_without_matplotlib_skips_the_curves_with_a_note(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    write_eval(tmp_path / "walker-walk" / "seed-1", [(100, 1.0)])
    for name in [m for m in sys.modules if m.startswith("matplotlib")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    out = io.StringIO()
    stats = summarize(tmp_path, stream=out)
    assert stats["walker-walk"][0]["n"] == 1
    assert "matplotlib is not installed" in out.getvalue()
    assert (tmp_path / "summary" / "walker-walk.csv").is_file()
    assert not list((tmp_path / "summary").glob("*.png"))
    assert "png" not in (tmp_path / "summary" / "summary.md").read_text()


def test_seed_stats_counts_the_seeds_at_each_step() -> None:
    rows = seed_stats({1: {100: 2.0, 300: 6.0}, 2: {100: 4.0, 200: 1.0}})
    assert [(r["env_step"], r["n"], r["mean"]) for r in rows] == [
        (100, 2, 3.0), (200, 1, 1.0), (300, 1, 6.0)]


def test_summarize_an_empty_directory_exits_2(tmp_path: Path, capsys: Any) -> None:
    assert main(["--summarize", str(tmp_path)]) == 2
    assert "no <task>/seed-<S>/eval.csv under" in capsys.readouterr().err


# -------------------------------------------------------------- SIGTERM during evaluation
def tiny_config(out: Path, **kwargs: Any) -> Config:
    values: dict[str, Any] = dict(env="Pendulum-v1", steps=600, seed_episodes=1, batch_size=16,
                                  hidden_dim=16, latent_dim=8, eval_every=200, eval_episodes=2,
                                  out=str(out))
    return Config(**{**values, **kwargs})


def test_sigterm_during_an_evaluation_stops_at_the_next_step_and_resume_redoes_it(
        tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    handler = signal.getsignal(signal.SIGTERM)
    trainer = Trainer(tiny_config(tmp_path / "a"), progress=False)
    env_step = trainer.eval_env.step
    eval_steps = 0

    def step(action: Any) -> Any:  # the second episode of the first evaluation is preempted
        nonlocal eval_steps
        eval_steps += 1
        if eval_steps == 250:
            signal.raise_signal(signal.SIGTERM)
        return env_step(action)

    trainer.eval_env.step = step
    result = trainer.run()
    assert result["interrupted"] and result["env_step"] == 200
    assert eval_steps == 250  # not one evaluation step after the signal's
    assert "stopping at env step 200 (the evaluation there is redone on resume)" in (
        capsys.readouterr().err)
    assert not (tmp_path / "a" / "eval.csv").exists()
    counters = load_state(tmp_path / "a" / RESUME_FILE)[1]["counters"]
    assert (counters["env_step"], counters["eval_pending"]) == (200, True)
    assert signal.getsignal(signal.SIGTERM) is handler

    resumed = Trainer(tiny_config(tmp_path / "a"), resume=True, progress=False)
    resumed.run()
    straight = Trainer(tiny_config(tmp_path / "b"), progress=False)
    straight.run()
    assert eval_rows(tmp_path / "a") and [
        (r["env_step"], r["eval_return"]) for r in eval_rows(tmp_path / "a")] == [
        (r["env_step"], r["eval_return"]) for r in eval_rows(tmp_path / "b")]
    for name, module in straight.agent.modules().items():
        for key, value in module.state_dict().items():
            assert torch.equal(value, resumed.agent.modules()[name].state_dict()[key]), key
    assert not load_state(tmp_path / "a" / RESUME_FILE)[1]["counters"]["eval_pending"]
