"""The update loop's GPU paths, run on the CPU: lazy metrics (no read-back per update, NaN found
later with its step), one pinned asynchronous copy per batch tensor, and the precision choice
(flags, native-bf16 detection, the warning, the benchmark's report)."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from torch.utils._python_dispatch import TorchDispatchMode

import latentwrap.device as device_module
from latentwrap import load_checkpoint
from pretrain.agent import Agent, NonFiniteLossError
from pretrain.cli import parse_args
from pretrain.config import Config
from pretrain.data.buffer import Batch
from pretrain.metrics import LOSSES, LazyMetrics, lazy_by_default, read_back
from pretrain.precision import bf16_warning, cpu_flags, native_bf16
from pretrain.trainer import LOSSES_FILE, RESUME_FILE, Trainer

torch.set_num_threads(1)

ROOT = Path(__file__).resolve().parents[1]
OBS_DIM, ACTION_DIM, H, B = 5, 2, 3, 16


def make_agent(**kwargs: Any) -> Agent:
    torch.manual_seed(0)
    return Agent((OBS_DIM,), ACTION_DIM, latent_dim=8, hidden_dim=32, horizon=H, **kwargs)


def make_batch(seed: int = 0) -> Batch:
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


def tiny(out: Path, **kwargs: Any) -> Config:
    """Pendulum (200-step episodes, action repeat 1), updates from the first step."""
    values: dict[str, Any] = dict(env="Pendulum-v1", steps=400, seed_episodes=0, batch_size=8,
                                  hidden_dim=16, latent_dim=8, eval_every=200, eval_episodes=1,
                                  out=str(out), device="cpu")
    values.update(kwargs)
    return Config(**values)


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


class ReadBacks(TorchDispatchMode):
    """Records every read of a tensor's value by the host (``.item()``, ``float()``, ``bool()``
    all end in ``aten._local_scalar_dense``), except of the tensors in ``allowed``."""

    def __init__(self, allowed: list[torch.Tensor]) -> None:
        super().__init__()
        self.allowed = {t.data_ptr() for t in allowed}
        self.reads: list[str] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):  # noqa: ANN001
        if func is torch.ops.aten._local_scalar_dense.default:
            if args[0].data_ptr() not in self.allowed:
                self.reads.append(f"{func} of a {args[0].dtype} tensor")
        return func(*args, **(kwargs or {}))


def adam_steps(agent: Agent) -> list[torch.Tensor]:
    """Adam's step counters: host tensors on a GPU too (not capturable), read as Python ints."""
    return [state["step"] for optim in agent.optimizers().values()
            for state in optim.state.values()]


# --------------------------------------------------------------------------- lazy updates
@pytest.mark.parametrize("policy", [True, False])
def test_a_lazy_update_reads_nothing_back(policy: bool) -> None:
    agent = make_agent(policy=policy)
    agent.update(make_batch(0), std=0.2)  # creates Adam's state
    eager = ReadBacks(adam_steps(agent))
    with eager:
        agent.update(make_batch(1), std=0.2)
    assert eager.reads  # the eager update reads its losses: the spy sees reads
    watch = LazyMetrics()
    lazy = ReadBacks(adam_steps(agent))
    with lazy:
        metrics = agent.update(make_batch(2), std=0.2, lazy=True)
        watch.record(metrics, env_step=10)
    assert lazy.reads == []
    assert all(isinstance(metrics[k], torch.Tensor) for k in LOSSES if k in metrics)


def test_lazy_metrics_read_back_equal_the_eager_ones_and_train_the_same() -> None:
    eager, lazy = make_agent(), make_agent()
    for seed in range(3):
        a = eager.update(make_batch(seed), std=0.2, generator=torch.Generator().manual_seed(seed))
        b = lazy.update(make_batch(seed), std=0.2, generator=torch.Generator().manual_seed(seed),
                        lazy=True)
        assert read_back(b) == a  # the same keys in the same order, the same floats
    for name, module in eager.modules().items():
        for key, value in module.state_dict().items():
            assert torch.equal(value, lazy.modules()[name].state_dict()[key]), f"{name}.{key}"


def test_a_lazy_update_with_a_nan_loss_does_not_raise() -> None:
    batch = make_batch()
    batch.rewards[0, 0] = float("nan")
    with pytest.raises(NonFiniteLossError, match="loss/consistency is nan"):
        make_agent().update(batch)
    metrics = make_agent().update(batch, lazy=True)
    assert torch.isnan(metrics["loss/consistency"])


def test_lazy_metrics_name_the_first_non_finite_loss_and_its_step() -> None:
    watch = LazyMetrics()
    fine = {"loss/consistency": torch.tensor(1.0), "loss/critic": torch.tensor(2.0),
            "loss/actor": torch.tensor(-1.0)}
    watch.record(fine, env_step=2)
    watch.check()  # nothing non-finite: no error, a new window
    watch.record(fine, env_step=4)
    watch.record({**fine, "loss/actor": torch.tensor(float("-inf")),
                  "loss/critic": torch.tensor(float("nan"))}, env_step=6)
    watch.record({**fine, "loss/consistency": torch.tensor(float("nan"))}, env_step=8)
    assert watch.pending == 3
    # the earliest update wins; within it, the loss computed first (critic before actor)
    with pytest.raises(NonFiniteLossError, match=r"^loss/critic is nan$") as info:
        watch.check()
    assert info.value.env_step == 6
    assert watch.pending == 0
    watch.record(fine, env_step=10)
    watch.check()  # the flags were cleared with the window


def test_lazy_metrics_report_inf_with_its_sign() -> None:
    watch = LazyMetrics()
    watch.record({"loss/consistency": torch.tensor(float("-inf"))}, env_step=3)
    with pytest.raises(NonFiniteLossError, match=r"^loss/consistency is -inf$"):
        watch.check()


def test_lazy_metrics_are_the_default_on_cuda_only() -> None:
    assert lazy_by_default("cuda") and lazy_by_default(torch.device("cuda", 1))
    assert not lazy_by_default("cpu")

def test_the_trainer_resolves_lazy_metrics_for_its_device(tmp_path: Path) -> None:
    assert Trainer(tiny(tmp_path), progress=False).lazy_metrics is False
    assert Trainer(tiny(tmp_path, lazy_metrics=True), progress=False).lazy_metrics is True


# ------------------------------------------------------------------------- batch transfer
def test_a_batch_already_on_the_device_is_not_copied() -> None:
    batch = make_batch()
    assert batch.to("cpu") is batch


class TensorSpy:
    """Counts ``Tensor.to`` and ``Tensor.pin_memory`` calls (without moving anything)."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch, *, move: bool) -> None:
        self.to_calls: list[tuple[torch.device, bool]] = []
        self.pinned = 0
        original_to = torch.Tensor.to

        def to(tensor: torch.Tensor, device: Any, *args: Any, non_blocking: bool = False,
               **kwargs: Any) -> torch.Tensor:
            self.to_calls.append((torch.device(device), non_blocking))
            return original_to(tensor, device, *args, **kwargs) if move else tensor

        def pin_memory(tensor: torch.Tensor) -> torch.Tensor:
            self.pinned += 1
            return tensor.clone()

        monkeypatch.setattr(torch.Tensor, "to", to)
        monkeypatch.setattr(torch.Tensor, "pin_memory", pin_memory)


def test_a_batch_goes_to_another_device_in_one_async_copy_per_tensor(monkeypatch) -> None:
    batch = make_batch()
    spy = TensorSpy(monkeypatch, move=True)
    moved = batch.to("meta")
    monkeypatch.undo()
    assert spy.to_calls == [(torch.device("meta"), True)] * 7
    assert spy.pinned == 0  # pinning needs CUDA
    for name, tensor in moved.tensors().items():
        original = batch.tensors()[name]
        assert tensor.device.type == "meta" and tensor.shape == original.shape, name


def test_a_batch_for_cuda_is_pinned_first_where_cuda_is_available(monkeypatch) -> None:
    batch = make_batch()
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    spy = TensorSpy(monkeypatch, move=False)
    batch.to("cuda")
    monkeypatch.undo()
    assert spy.pinned == 7
    assert spy.to_calls == [(torch.device("cuda"), True)] * 7


def test_the_trainer_moves_each_batch_to_its_device_once(tmp_path: Path, monkeypatch) -> None:
    trainer = Trainer(tiny(tmp_path, steps=40, eval_every=40), progress=False)
    devices: list[torch.device] = []
    original = Batch.to

    def spy(self: Batch, device: Any) -> Batch:
        devices.append(torch.device(device))
        return original(self, device)

    monkeypatch.setattr(Batch, "to", spy)
    trainer.run()
    assert devices == [trainer.device] * 20  # one update every 2 agent steps


# ------------------------------------------------------------------- the loop, lazily
def test_a_lazy_run_logs_exactly_what_an_eager_run_logs(tmp_path: Path) -> None:
    eager = Trainer(tiny(tmp_path / "eager"), progress=False)
    eager.run()
    lazy = Trainer(tiny(tmp_path / "lazy", lazy_metrics=True), progress=False)
    assert lazy.lazy_metrics
    lazy.run()
    rows = read_csv(tmp_path / "lazy" / LOSSES_FILE)
    assert [int(r["env_step"]) for r in rows] == [100, 200, 300, 400]
    assert rows == read_csv(tmp_path / "eager" / LOSSES_FILE)
    assert lazy.history == eager.history
    assert read_csv(tmp_path / "lazy" / "eval.csv")[-1]["eval_return"] == read_csv(
        tmp_path / "eager" / "eval.csv")[-1]["eval_return"]
    assert json.loads((tmp_path / "lazy" / "config.json").read_text())["lazy_metrics"] is True


def poison_critic_at(trainer: Trainer, env_step: int) -> list[int]:
    """Makes the critic NaN just before the update at ``env_step``; returns the env steps at
    which the checkpoint was then written."""
    update = trainer._update
    saved_at: list[int] = []
    save = trainer._save_checkpoint

    def poisoned(*, read: bool) -> Any:
        if trainer.env_step == env_step:
            with torch.no_grad():
                trainer.agent.critic.parameters().__next__().fill_(float("nan"))
        return update(read=read)

    def recorded_save() -> None:
        save()
        saved_at.append(trainer.env_step)

    trainer._update = poisoned
    trainer._save_checkpoint = recorded_save
    return saved_at


@pytest.mark.parametrize(("lazy", "finite_actions"), [(False, False), (True, False),
                                                      (True, True)])
def test_a_nan_on_an_unlogged_update_stops_the_run_naming_its_step(
        tmp_path: Path, lazy: bool, finite_actions: bool) -> None:
    trainer = Trainer(tiny(tmp_path, lazy_metrics=lazy), progress=False)
    if finite_actions:  # the NaN actor would give the NaN away at the next agent step
        trainer._policy_action = lambda obs, *, explore: np.zeros(1, np.float32)
    saved_at = poison_critic_at(trainer, 250)  # logged updates are at 100, 200, 300
    with pytest.raises(NonFiniteLossError,
                       match=r"^loss/critic is nan at env step 250; stopped without overwriting "
                             r"the last good checkpoint") as info:
        trainer.run()
    # eagerly at once; lazily at the next read-back: the next agent step's NaN action, or else
    # the next logged update
    stopped = 300 if finite_actions else 250
    assert trainer.env_step == stopped and info.value.env_step == 250
    found = f" (found when the updates' metrics were read back at env step {stopped})"
    assert str(info.value).endswith(found) == (stopped != 250)
    assert saved_at == [200]
    assert load_checkpoint(tmp_path).config["training"]["env_steps"] == 200
    assert [int(r["env_step"]) for r in read_csv(tmp_path / LOSSES_FILE)] == [100, 200]


def test_a_lazy_run_checks_before_it_saves(tmp_path: Path) -> None:
    """An update between the last logged one and an evaluation is checked before saving."""
    trainer = Trainer(tiny(tmp_path, lazy_metrics=True, update_every=3, eval_every=150,
                           steps=150), progress=False)
    # updates at agent steps 3, 6, ...; logged ones at 102 (102 % 100 < 3); 150 is unlogged
    trainer._policy_action = lambda obs, *, explore: np.zeros(1, np.float32)  # finite actions
    poison_critic_at(trainer, 150)
    with pytest.raises(NonFiniteLossError, match=r"^loss/critic is nan at env step 150;"):
        trainer.run()
    assert not (tmp_path / RESUME_FILE).exists()


# ------------------------------------------------------------------------------ precision
def test_precision_is_fp32_unless_bf16_is_forced(tmp_path: Path) -> None:
    assert parse_args([])[0].precision == "fp32"
    assert parse_args(["--bf16"])[0].bf16 is True
    assert parse_args(["--fp32"])[0].bf16 is False
    assert parse_args(["--set", "bf16=true"])[0].precision == "bf16"
    assert parse_args(["--set", "bf16=true", "--fp32"])[0].precision == "fp32"
    (tmp_path / "config.json").write_text(json.dumps({**Config().to_dict(), "bf16": True}))
    assert parse_args(["--resume", "--out", str(tmp_path)])[0].bf16 is True
    assert parse_args(["--resume", "--out", str(tmp_path), "--fp32"])[0].bf16 is False


def test_bf16_and_fp32_together_are_a_usage_error(capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit):
        parse_args(["--bf16", "--fp32"])
    assert "not allowed with argument" in capsys.readouterr().err


def fake_cpu(monkeypatch: pytest.MonkeyPatch, flags: str) -> None:
    text = (f"processor\t: 0\nmodel name\t: Test CPU\nflags\t\t: {flags}\n\n"
            f"processor\t: 1\nflags\t\t: {flags}\n")
    monkeypatch.setattr(device_module, "read_cpuinfo", lambda: text)


@pytest.mark.parametrize(("flags", "native"), [
    ("fpu sse2 avx2 avx512f amx_bf16 amx_tile", True),
    ("fpu sse2 avx2 avx512f avx512_bf16", True),
    ("fpu sse2 avx2 avx512f avx512_vnni", False),
    ("fpu sse2 avx2", False),
])
def test_native_bf16_on_the_cpu_reads_the_cpuinfo_flags(monkeypatch, flags: str,
                                                        native: bool) -> None:
    fake_cpu(monkeypatch, flags)
    assert cpu_flags() == frozenset(flags.split())
    assert native_bf16("cpu") is native


def test_no_cpuinfo_means_no_native_bf16(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(device_module, "read_cpuinfo", lambda: "")
    assert cpu_flags() == frozenset() and native_bf16("cpu") is False
    assert native_bf16("meta") is False


def test_native_bf16_on_cuda_asks_torch_without_emulation(monkeypatch) -> None:
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert native_bf16("cuda") is False
    asked: list[bool] = []

    def supported(including_emulation: bool = True) -> bool:
        asked.append(including_emulation)
        return False

    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device", lambda device: _Null())
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", supported)
    assert native_bf16("cuda:0") is False and asked == [False]


class _Null:
    def __enter__(self) -> None: ...
    def __exit__(self, *args: Any) -> None: ...


def test_bf16_warning_only_when_bf16_is_forced_without_native_support(monkeypatch) -> None:
    fake_cpu(monkeypatch, "fpu avx2 avx512f")
    assert bf16_warning(False, "cpu") is None
    message = bf16_warning(True, "cpu")
    assert message is not None
    assert "no amx_bf16 or avx512_bf16" in message and "it has avx2, avx512f" in message
    assert "--fp32" in message
    fake_cpu(monkeypatch, "fpu avx2 avx512f avx512_bf16")
    assert bf16_warning(True, "cpu") is None


@pytest.mark.parametrize("bf16", [False, True])
def test_the_run_prints_its_precision_and_warns_for_emulated_bf16(
        tmp_path: Path, monkeypatch, capsys: pytest.CaptureFixture, bf16: bool) -> None:
    fake_cpu(monkeypatch, "fpu avx2")
    trainer = Trainer(tiny(tmp_path, steps=10, eval_every=10, bf16=bf16), progress=False)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        trainer.run()
    assert f"precision {'bf16' if bf16 else 'fp32'} on cpu" in capsys.readouterr().err
    found = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
    assert bool(found) is bf16 and all("several times slower than fp32" in m for m in found)
    assert json.loads((tmp_path / "config.json").read_text())["bf16"] is bf16


# ----------------------------------------------------------------------------- benchmark
@pytest.mark.parametrize("flag", ["", "--bf16", "--fp32"])
def test_update_throughput_reports_the_precision_and_the_cpu_flags(flag: str) -> None:
    cmd = [sys.executable, "benchmarks/update_throughput.py", "--obs-dim", "4", "--act-dim", "2",
           "--latent-dim", "4", "--hidden", "8", "--batch", "4", "--updates", "2",
           "--matmul-size", "64", "--threads", "1", *([flag] if flag else [])]
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=True,
                         env={**os.environ, "OMP_NUM_THREADS": "1"}).stdout
    lines = out.strip().splitlines()
    assert lines[-1].startswith("updates/s ") and float(lines[-1].split()[1]) > 0
    expected = "bf16" if flag == "--bf16" else "fp32"
    default = " (the pipeline's default)" if not flag else ""
    assert f"precision {expected}{default}" in out
    flags_line = next(line for line in lines if line.startswith("cpu flags"))
    for name in ("avx2", "avx512f", "avx512_bf16", "amx_bf16"):
        assert name in flags_line


def test_env_throughput_runs_on_the_device_it_finds() -> None:
    cmd = [sys.executable, "benchmarks/env_throughput.py", "--env", "Pendulum-v1", "--short",
           "10", "--long", "20", "--threads", "1"]
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=True,
                         env={**os.environ, "OMP_NUM_THREADS": "1"}).stdout
    lines = out.strip().splitlines()
    device = "cuda" if torch.cuda.is_available() else "cpu"
    assert any(line.startswith(f"device {device}, precision fp32 (the pipeline's default)")
               for line in lines), out
    assert lines[-1].startswith("env steps/s ")
    float(lines[-1].split()[-1])
