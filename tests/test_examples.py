"""The example scripts, each run in a subprocess in its --quick mode (tiny model and budget)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run_example(script: str, *args: str, timeout: int = 180) -> str:
    """Runs ``examples/<script> --quick ARGS`` and returns its stdout; fails on a non-zero exit."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(
        [sys.executable, str(ROOT / "examples" / script), "--quick", *args], cwd=ROOT,
        capture_output=True, text=True, timeout=timeout, env=env, check=False,
    )
    assert done.returncode == 0, (f"{script} exited {done.returncode}\nstdout:\n{done.stdout}\n"
                                  f"stderr:\n{done.stderr[-3000:]}")
    return done.stdout


def test_quickstart(tmp_path) -> None:
    # the shipped checkpoint first, then a tiny Pendulum pretrain into --out
    out = run_example("quickstart.py", "--out", str(tmp_path / "ckpt"))
    assert "checkpoint cartpole-swingup: dm_control/cartpole-swingup-v0" in out
    assert "latent observation space: Box(-inf, inf, (50,), float32)" in out
    returns = re.search(r"DDPG actor on latents, 1 episode\(s\): return (-?[\d.]+)\s+"
                        r"random actions: (-?[\d.]+)", out)
    assert returns is not None, out
    assert float(returns[1]) > float(returns[2]) + 300  # the shipped actor swings the pole up
    assert "pretrained 600 env steps" in out
    assert "random actions, same starts:" in out
    assert (tmp_path / "ckpt" / "latentwrap.safetensors").is_file()
    assert out.rstrip().endswith("observation space: Box(-inf, inf, (50,), float32)")


def test_quickstart_reruns_into_its_own_output_and_refuses_another_directory(tmp_path) -> None:
    run_example("quickstart.py", "--out", str(tmp_path / "ckpt"))
    out = run_example("quickstart.py", "--out", str(tmp_path / "ckpt"))  # replaces its own run
    assert "pretrained 600 env steps" in out
    eval_rows = (tmp_path / "ckpt" / "eval.csv").read_text().splitlines()[1:]
    assert [row.split(",")[0] for row in eval_rows] == ["200", "400", "600"]
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "quickstart.py"), "--quick", "--out",
         str(tmp_path / "other")], cwd=ROOT, capture_output=True, text=True, timeout=180,
        env=env, check=False,
    )
    assert done.returncode != 0
    assert "is not a pretraining run; pass another --out" in done.stderr
    assert (tmp_path / "other" / "notes.txt").read_text() == "mine"


def test_quickstart_without_the_dmc_extra_says_how_to_install_it_and_still_pretrains(
        tmp_path) -> None:
    # dm_control, shimmy and MuJoCo cannot import (as where the dmc extra is absent): the
    # shipped DMC checkpoint is left out with one line naming this Python's install command,
    # and the Pendulum pretraining, which needs no DMC, runs to the end
    from latentwrap.envs.dmc import dmc_install_command

    script, out = ROOT / "examples" / "quickstart.py", tmp_path / "ckpt"
    code = "\n".join([
        "import runpy, sys",
        *(f"sys.modules[{m!r}] = None" for m in ("dm_control", "shimmy", "mujoco")),
        f"sys.argv = [{str(script)!r}, '--quick', '--out', {str(out)!r}]",
        f"runpy.run_path({str(script)!r}, run_name='__main__')",
    ])
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"} | {"OMP_NUM_THREADS": "1"}
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, timeout=180, env=env, check=False)
    assert done.returncode == 0 and "Traceback" not in done.stderr, done.stderr[-3000:]
    notes = [line for line in done.stdout.splitlines() if "dmc extra" in line]
    assert notes == [f"checkpoint cartpole-swingup: dm_control/cartpole-swingup-v0 needs the dmc "
                     f"extra (dm-control and shimmy not installed), skipped; install it with: "
                     f"{dmc_install_command()}"], done.stdout
    assert "DDPG actor" not in done.stdout
    assert "pretrained 600 env steps" in done.stdout
    assert (out / "latentwrap.safetensors").is_file()
    assert done.stdout.rstrip().endswith("observation space: Box(-inf, inf, (50,), float32)")


def test_sb3_on_latents(tmp_path) -> None:
    out = run_example("sb3_on_latents.py", "--out", str(tmp_path / "ckpt"))
    assert "pretrained 2000 env steps" in out
    assert "SAC (wrapper): 300 agent steps" in out
    assert "SAC on latents: mean return" in out
    assert (tmp_path / "ckpt" / "latentwrap.safetensors").is_file()


def test_mppi_control(tmp_path) -> None:
    out = run_example("mppi_control.py", "--out", str(tmp_path / "ckpt"))
    assert "pretrained (dynamics mode) 2000 env steps" in out
    assert "planner: horizon 5, population 64, elites 8, iterations 2" in out
    assert "MPPI by hand: return" in out
    assert "MPPI via evaluate_policy: mean return" in out


def test_pixels_sb3(tmp_path) -> None:
    out = run_example("pixels_sb3.py", "--out", str(tmp_path / "ckpt"))
    assert "3 frames of 32x32" in out
    assert "raw observations (9, 32, 32) uint8 -> latents (16,)" in out
    assert "SAC on pixel latents: mean return" in out
