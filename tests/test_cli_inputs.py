"""Generated bad command lines for ``python -m pretrain``: each is refused before anything is
built, with exit code 2 and one ``error:`` line (no traceback), or it is accepted and then every
setting is one a run can start with (floats finite, sizes positive)."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import math
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pretrain.cli import checked_args
from pretrain.config import Config

FIELDS = [f.name for f in dataclasses.fields(Config) if f.name not in ("env", "out", "pixels")]
BAD_NUMBERS = ["inf", "-inf", "nan", "NaN", "1e400", "-1", "0", "-0.0", "1e-400", "2.5", "-7"]
JUNK = ["", "abc", "[1]", "{}", '{"horizon": "x"}', "true", "none", "1e4", "0x10", " 3"]
FLAGS = ["--steps", "--seed", "--threads", "--eval-every", "--eval-episodes", "--device"]
GEN = settings(max_examples=50, deadline=None,
               suppress_health_check=[HealthCheck.function_scoped_fixture])


def run_checks(argv: list[str]) -> tuple[int | None, str, Config | None]:
    """``checked_args(argv)`` in-process: (exit code or None, stderr, config when accepted)."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            cfg, _, _ = checked_args(argv)
        except SystemExit as exc:
            return int(exc.code or 0), err.getvalue(), None
    return None, err.getvalue(), cfg


def assert_refused_or_safe(argv: list[str]) -> None:
    code, err, cfg = run_checks(argv)
    if code is not None:
        errors = [line for line in err.splitlines() if "error:" in line]
        assert code == 2 and len(errors) == 1, (argv, err)
        assert "Traceback" not in err, (argv, err)
        return
    resolved = cfg.resolved()  # accepted: a run can start with every value
    for f in dataclasses.fields(resolved):
        value = getattr(resolved, f.name)
        if isinstance(value, float):
            assert math.isfinite(value), (argv, f.name, value)
    assert resolved.lr > 0 and resolved.grad_clip > 0 and resolved.seed >= 0, argv


@pytest.fixture(scope="module")
def base(tmp_path_factory: pytest.TempPathFactory) -> list[str]:
    return ["--env", "Pendulum-v1", "--out", str(tmp_path_factory.mktemp("cli") / "run")]


@GEN
@given(field=st.sampled_from(FIELDS), value=st.sampled_from(BAD_NUMBERS + JUNK) | st.text(
    max_size=8))
def test_generated_set_values_are_refused_with_one_line_or_safe(base, field, value) -> None:
    assert_refused_or_safe([*base, "--set", f"{field}={value}"])


@GEN
@given(flag=st.sampled_from(FLAGS),
       value=st.sampled_from(BAD_NUMBERS + JUNK + ["tpu", "cuda", "cuda:7", "cpu:0", "meta"])
       | st.text(max_size=8).filter(lambda v: not v.startswith("-")))
def test_generated_flag_values_are_refused_with_one_line_or_safe(base, flag, value) -> None:
    assert_refused_or_safe([*base, flag, value])


@GEN
@given(env=st.text(alphabet="abcdefxyzPNV-/_019", min_size=1, max_size=14).filter(
    lambda e: not e.startswith(("-", "dm_control/"))))
def test_generated_env_ids_are_refused_with_one_line_or_known(tmp_path: Path, env) -> None:
    code, err, cfg = run_checks(["--env", env, "--out", str(tmp_path / "run")])
    if code is None:
        import gymnasium as gym

        assert gym.spec(env) is not None  # accepted only when registered
    else:
        assert code == 2 and [line for line in err.splitlines() if "error:" in line] == [
            err.strip().splitlines()[-1]], err
