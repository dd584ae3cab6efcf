"""The example scripts, each run in a subprocess in its --quick mode (tiny model and budget)."""

from __future__ import annotations

import os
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
    out = run_example("quickstart.py", "--out", str(tmp_path / "ckpt"))
    assert "pretrained 2000 env steps" in out
    assert "observation space: Box(-inf, inf, (50,), float32)" in out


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
