"""The compiled update (``Agent(compile=True)``, ``Config.compile``): the same numbers as the
eager update, and a fall back to eager, with one warning naming the cause, when compilation
fails at compile time, at the first call, or in the backward pass."""

from __future__ import annotations

import re
import runpy
import sys
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import torch

from pretrain.agent import Agent, NonFiniteLossError
from pretrain.cli import parse_args
from pretrain.compiled import COMPILE_WARNING, CompiledLosses
from pretrain.data.buffer import Batch

torch.set_num_threads(1)

OBS_DIM, ACTION_DIM, LATENT, HIDDEN, H, B = 5, 2, 8, 16, 2, 8


def make_agent(**kwargs: Any) -> Agent:
    torch.manual_seed(0)
    return Agent((OBS_DIM,), ACTION_DIM, latent_dim=LATENT, hidden_dim=HIDDEN, horizon=H,
                 **kwargs)


def make_batch(seed: int) -> Batch:
    g = torch.Generator().manual_seed(seed)
    return Batch(
        obs=torch.randn(H + 1, B, OBS_DIM, generator=g),
        actions=torch.rand(H, B, ACTION_DIM, generator=g) * 2 - 1,
        rewards=torch.randn(H, B, generator=g),
        mask=torch.ones(H, B),
        nstep_reward=torch.randn(B, generator=g),
        nstep_discount=torch.full((B,), 0.97),
        nstep_obs=torch.randn(B, OBS_DIM, generator=g),
    )


def run_updates(agent: Agent, n: int = 3) -> list[dict[str, float]]:
    gen = torch.Generator().manual_seed(7)
    return [agent.update(make_batch(i), std=0.3, generator=gen) for i in range(n)]


def weights(agent: Agent) -> dict[str, torch.Tensor]:
    return {f"{name}.{k}": v.detach().clone() for name, module in agent.modules().items()
            for k, v in module.state_dict().items()}


def assert_same_run(a: Agent, b: Agent, ma: list[dict[str, float]],
                    mb: list[dict[str, float]], *, rtol: float = 0.0, atol: float = 0.0) -> None:
    assert len(ma) == len(mb)
    for x, y in zip(ma, mb, strict=True):
        assert x.keys() == y.keys()
        for k in x:
            assert x[k] == pytest.approx(y[k], rel=rtol, abs=atol), k
    wa, wb = weights(a), weights(b)
    assert wa.keys() == wb.keys()
    for k in wa:
        torch.testing.assert_close(wa[k], wb[k], rtol=rtol, atol=atol, msg=k)


def fake_compile(make: Callable[[Callable[..., Any]], Callable[..., Any]]
                 ) -> Callable[..., Callable[..., Any]]:
    """A stand-in for ``torch.compile`` that wraps each function with ``make``."""
    def compile_(fn: Callable[..., Any], **kwargs: Any) -> Callable[..., Any]:
        return make(fn)
    return compile_


# --------------------------------------------------------------------------- the same numbers
@pytest.mark.slow  # tens of seconds of inductor compilation on a small CPU (a cold cache)
def test_compiled_update_gives_the_eager_numbers() -> None:
    eager, compiled = make_agent(), make_agent(compile=True)
    assert weights(eager).keys() == weights(compiled).keys()
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # no fall back to eager
        m_compiled = run_updates(compiled)
    assert compiled.losses.active and compiled.losses.failure is None
    m_eager = run_updates(eager)
    assert m_eager[0]["loss/consistency"] != m_eager[-1]["loss/consistency"]  # it learned
    assert_same_run(compiled, eager, m_compiled, m_eager, rtol=1e-4, atol=1e-6)


def test_passthrough_compile_is_exactly_the_eager_update(monkeypatch: pytest.MonkeyPatch
                                                         ) -> None:
    """The compiled path's plumbing alone (``torch.compile`` as the identity) changes nothing:
    same noise, same order of draws, same steps."""
    calls: list[str] = []

    def spy(fn: Callable[..., Any]) -> Callable[..., Any]:
        def wrapper(*args: Any) -> Any:
            calls.append(fn.__name__)
            return fn(*args)
        return wrapper

    monkeypatch.setattr(torch, "compile", fake_compile(spy))
    compiled, eager = make_agent(compile=True), make_agent()
    m_compiled, m_eager = run_updates(compiled), run_updates(eager)
    assert compiled.losses.active
    assert calls[:4] == ["_model_loss", "_policy_latents", "_critic_loss", "_actor_loss"]
    assert len(calls) == 12
    assert_same_run(compiled, eager, m_compiled, m_eager)


# ------------------------------------------------------------------------------ fall back
def test_compile_raising_falls_back_to_eager_with_one_warning(monkeypatch: pytest.MonkeyPatch
                                                              ) -> None:
    def broken(fn: Callable[..., Any], **kwargs: Any) -> Callable[..., Any]:
        raise RuntimeError("no C++ compiler found")

    monkeypatch.setattr(torch, "compile", broken)
    with pytest.warns(RuntimeWarning, match=rf"{COMPILE_WARNING} \(RuntimeError: no C\+\+ "
                                            r"compiler found\)") as record:
        compiled = make_agent(compile=True)
        m_compiled = run_updates(compiled)
    assert len(record) == 1
    assert not compiled.losses.active and "no C++ compiler" in compiled.losses.failure
    eager = make_agent()
    assert_same_run(compiled, eager, m_compiled, run_updates(eager))


def test_a_compiled_function_failing_at_its_first_call_falls_back_once(
        monkeypatch: pytest.MonkeyPatch) -> None:
    def fails(fn: Callable[..., Any]) -> Callable[..., Any]:
        def call(*args: Any) -> Any:
            raise NotImplementedError("aten::foo has no lowering\nlong compiler log ...")
        return call

    monkeypatch.setattr(torch, "compile", fake_compile(fails))
    compiled = make_agent(compile=True)
    assert compiled.losses.active  # nothing has failed yet
    with pytest.warns(RuntimeWarning, match=r"NotImplementedError: aten::foo has no "
                                            r"lowering\)$") as record:
        m_compiled = run_updates(compiled)
    assert len(record) == 1  # one warning for all stages and updates
    assert not compiled.losses.active
    eager = make_agent()
    assert_same_run(compiled, eager, m_compiled, run_updates(eager))


class _FailingBackward(torch.autograd.Function):
    """The identity, whose backward raises (as a compiled backward that fails to build)."""

    @staticmethod
    def forward(ctx: Any, x: torch.Tensor) -> torch.Tensor:
        return x.view_as(x)

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> torch.Tensor:
        raise RuntimeError("C++ compile error in the backward kernel")


def test_a_failing_compiled_backward_is_redone_eagerly(monkeypatch: pytest.MonkeyPatch) -> None:
    """A backward that fails after part of the gradients exist: the stage is redone eagerly
    from zeroed gradients, so nothing is counted twice."""
    def backward_fails(fn: Callable[..., Any]) -> Callable[..., Any]:
        if fn.__name__ != "_critic_loss":
            return fn

        def call(*args: Any) -> Any:
            loss, q = fn(*args)
            return loss + _FailingBackward.apply(loss) - loss.detach(), q
        return call

    monkeypatch.setattr(torch, "compile", fake_compile(backward_fails))
    compiled = make_agent(compile=True)
    with pytest.warns(RuntimeWarning, match=r"C\+\+ compile error in the backward") as record:
        m_compiled = run_updates(compiled)
    assert len(record) == 1
    eager = make_agent()
    assert_same_run(compiled, eager, m_compiled, run_updates(eager))


def test_a_non_finite_loss_is_not_a_compile_failure(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(torch, "compile", fake_compile(lambda fn: fn))
    agent = make_agent(compile=True)
    batch = make_batch(0)
    batch.rewards[0, 0] = float("nan")
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        with pytest.raises(NonFiniteLossError, match=r"loss/consistency is nan"):
            agent.update(batch)
    assert agent.losses.active


def test_compiled_losses_run_eagerly_when_disabled() -> None:
    losses = CompiledLosses({"double": lambda x: 2 * x}, enabled=False)
    assert not losses.active and losses.failure is None
    assert losses.run("double", (torch.tensor(3.0),), lambda out: out + 1).item() == 7.0


# ------------------------------------------------------------------------------- the switch
def test_compile_is_off_by_default_and_on_with_the_flag() -> None:
    assert parse_args([])[0].compile is False
    assert parse_args(["--compile"])[0].compile is True
    assert parse_args(["--set", "compile=true"])[0].compile is True
    assert not make_agent().losses.active


# ------------------------------------------------------------------------------ benchmark
def test_update_throughput_times_the_compiling_update_apart(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    root = Path(__file__).resolve().parents[1]
    monkeypatch.setattr(torch, "compile", fake_compile(lambda fn: fn))
    monkeypatch.syspath_prepend(str(root / "benchmarks"))
    monkeypatch.setattr(sys, "argv", [
        "update_throughput.py", "--obs-dim", "4", "--act-dim", "2", "--latent-dim", "4",
        "--hidden", "8", "--batch", "4", "--updates", "2", "--matmul-size", "64", "--compile"])
    runpy.run_path(str(root / "benchmarks" / "update_throughput.py"), run_name="__main__")
    lines = capsys.readouterr().out.strip().splitlines()
    assert any(" compile True " in line for line in lines if line.startswith("shape "))
    line = next(line for line in lines if line.startswith("compile "))
    assert re.fullmatch(r"compile compiled; first update s \d+\.\d, compile s -?\d+\.\d", line)
    assert lines[-1].startswith("updates/s ") and float(lines[-1].split()[1]) > 0
