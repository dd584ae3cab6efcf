"""The pretraining loop: env handling, seed episodes, update cadence, eval.csv, checkpoints,
TensorBoard, resume (in-process), atomic writes, NaN stops, and the CI learning test."""

from __future__ import annotations

import csv
import hashlib
import json
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from gymnasium.envs.classic_control.pendulum import PendulumEnv

from conftest import FakeEnv, NaNRewardEnv
from latentwrap import LatentObservationWrapper, load_checkpoint, make_env_from_checkpoint
from pretrain.agent import NonFiniteLossError
from pretrain.config import Config
from pretrain.resume import load_state
from pretrain.trainer import EPISODES_FILE, LOSSES_FILE, RESUME_FILE, Trainer

torch.set_num_threads(1)

CKPT_FILE = "latentwrap.safetensors"


class SpyPendulum(PendulumEnv):
    """Pendulum that records every action it receives (before its own clipping)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.received: list[np.ndarray] = []

    def step(self, u: Any) -> Any:
        self.received.append(np.array(u, dtype=np.float64, copy=True))
        return super().step(u)


def _asymmetric_box_env() -> FakeEnv:
    return FakeEnv(spaces.Box(-1.0, 1.0, (3,), np.float32),
                   spaces.Box(np.array([0.0, -3.0], np.float32), np.array([1.0, 5.0], np.float32)),
                   episode_length=20, end="truncated")


SPY_ID = "LatentwrapTestTrainer/SpyPendulum-v1"
ASYM_ID = "LatentwrapTestTrainer/AsymmetricBox-v0"
for _id, _entry, _steps in ((SPY_ID, SpyPendulum, 200), (ASYM_ID, _asymmetric_box_env, 20)):
    if _id not in gym.registry:
        gym.register(_id, entry_point=_entry, max_episode_steps=_steps)


def tiny(out: Path, **kwargs: Any) -> Config:
    """A small, fast run on Pendulum (200-step episodes, action repeat 1)."""
    values: dict[str, Any] = dict(env="Pendulum-v1", steps=600, seed_episodes=1, batch_size=16,
                                  hidden_dim=16, latent_dim=8, eval_every=200, eval_episodes=1,
                                  out=str(out))
    values.update(kwargs)
    return Config(**values)


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def read_eval_csv(out: Path) -> list[dict[str, str]]:
    with open(out / "eval.csv", newline="") as f:
        return list(csv.DictReader(f))


def assert_state_dicts_equal(a: dict, b: dict, what: str) -> None:
    assert set(a) == set(b), what
    for key in a:
        x, y = a[key], b[key]
        if torch.is_tensor(x):
            assert torch.equal(x.cpu(), y.cpu()), f"{what}.{key}"
        elif isinstance(x, dict):
            assert_state_dicts_equal(x, y, f"{what}.{key}")
        else:
            assert x == y, f"{what}.{key}"


def assert_optimizers_equal(a: torch.optim.Optimizer, b: torch.optim.Optimizer) -> None:
    sa, sb = a.state_dict(), b.state_dict()
    assert sa["param_groups"] == sb["param_groups"]
    assert set(sa["state"]) == set(sb["state"]) and sa["state"]
    for pid in sa["state"]:
        assert_state_dicts_equal(sa["state"][pid], sb["state"][pid], f"optim state {pid}")


# ------------------------------------------------------------------------------ env handling
def test_discrete_action_space_is_refused(tmp_path: Path) -> None:
    with pytest.raises(TypeError, match=r"CartPole-v1.*continuous Box action space.*Discrete\(2\)"):
        Trainer(tiny(tmp_path, env="CartPole-v1"), progress=False)


def test_to_env_maps_unit_box_onto_the_env_bounds(tmp_path: Path) -> None:
    trainer = Trainer(tiny(tmp_path, env=ASYM_ID), progress=False)
    np.testing.assert_allclose(trainer._to_env(np.array([-1.0, -1.0])), [0.0, -3.0])
    np.testing.assert_allclose(trainer._to_env(np.array([1.0, 1.0])), [1.0, 5.0])
    np.testing.assert_allclose(trainer._to_env(np.array([0.0, 0.5])), [0.5, 3.0])


def test_pendulum_receives_actions_scaled_to_its_bounds(tmp_path: Path) -> None:
    trainer = Trainer(tiny(tmp_path, env=SPY_ID, steps=400, eval_every=400), progress=False)
    trainer.run()
    received = np.stack(trainer.env.unwrapped.received)  # (400, 1)
    stored = trainer.buffer.state_dict()["actions"].numpy()  # normalised, [-1, 1]
    assert received.shape == stored.shape == (400, 1)
    np.testing.assert_allclose(received, 2.0 * stored, rtol=1e-6, atol=1e-6)
    assert np.abs(received).max() <= 2.0 + 1e-6
    assert np.abs(received[:200]).max() > 1.8  # uniform random seed actions span [-2, 2]
    evaluated = np.stack(trainer.eval_env.unwrapped.received)
    assert np.abs(evaluated).max() <= 2.0 + 1e-6


# --------------------------------------------------------------------------------- the loop
@pytest.fixture(scope="module")
def pendulum_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """One 600-step run: 2 seed episodes (400 steps), then 200 policy steps; evals every 200."""
    out = tmp_path_factory.mktemp("loop")
    trainer = Trainer(tiny(out, seed_episodes=2), progress=False)
    record: dict[str, Any] = {"policy": [], "updates": []}
    policy_action, update = trainer._policy_action, trainer.agent.update

    def spy_policy(obs: Any, *, explore: bool) -> np.ndarray:
        record["policy"].append((trainer.env_step, explore))
        return policy_action(obs, explore=explore)

    def spy_update(batch: Any, **kwargs: Any) -> dict[str, float]:
        record["updates"].append(trainer.agent_step)
        return update(batch, **kwargs)

    trainer._policy_action = spy_policy
    trainer.agent.update = spy_update
    record["result"] = trainer.run()
    record["trainer"], record["out"] = trainer, out
    return record


def test_seed_episodes_act_randomly_then_the_policy_explores(pendulum_run: dict) -> None:
    explore_steps = [step for step, explore in pendulum_run["policy"] if explore]
    assert len(explore_steps) == 200  # one per agent step after the 2 seed episodes
    assert min(explore_steps) == 400  # env_step before the step's increment
    actions = pendulum_run["trainer"].buffer.state_dict()["actions"][:400]
    assert actions.min() < -0.95 and actions.max() > 0.95 and abs(float(actions.mean())) < 0.15


def test_one_update_every_update_every_agent_steps(pendulum_run: dict) -> None:
    updates = pendulum_run["updates"]
    assert updates == list(range(402, 601, 2))  # none while seeding, then every 2nd step


def test_update_every_three_and_history_once_per_hundred(tmp_path: Path) -> None:
    trainer = Trainer(tiny(tmp_path, steps=400, update_every=3, eval_every=400), progress=False)
    calls: list[int] = []
    update = trainer.agent.update
    trainer.agent.update = lambda batch, **kw: calls.append(trainer.agent_step) or update(
        batch, **kw)
    trainer.run()
    assert calls == list(range(201, 401, 3))
    assert [step for step, _ in trainer.history] == [201, 300]
    assert all("loss/consistency" in m for _, m in trainer.history)


def test_eval_csv_has_a_row_per_evaluation(pendulum_run: dict) -> None:
    rows = read_eval_csv(pendulum_run["out"])
    assert [int(r["env_step"]) for r in rows] == [200, 400, 600]
    assert {"env_step", "eval_return"} <= set(rows[0])
    returns = [float(r["eval_return"]) for r in rows]
    assert all(-2000 < r <= 0 for r in returns)  # Pendulum returns
    assert returns[-1] == pytest.approx(pendulum_run["result"]["eval_return"], abs=1e-3)
    evals = [step for step, explore in pendulum_run["policy"] if not explore]
    assert len(evals) == 3 * 200  # one greedy episode per evaluation


def test_checkpoint_loads_and_wraps_its_env(pendulum_run: dict) -> None:
    out, trainer = pendulum_run["out"], pendulum_run["trainer"]
    ckpt = load_checkpoint(out)
    assert ckpt.config["env"]["id"] == "Pendulum-v1"
    assert ckpt.config["training"]["env_steps"] == 600
    for key, value in trainer.agent.model.state_dict().items():
        assert torch.equal(ckpt.model.state_dict()[key], value), key
    assert any(k.startswith("actor.") for k in ckpt.tensors)
    env = LatentObservationWrapper(make_env_from_checkpoint(out), out, device="cpu")
    z, _ = env.reset(seed=3)
    raw, _ = make_env_from_checkpoint(out).reset(seed=3)
    assert z.shape == (8,) and env.observation_space.shape == (8,)
    with torch.no_grad():
        expected = ckpt.model.encode(torch.as_tensor(raw, dtype=torch.float32)[None])[0]
    np.testing.assert_allclose(z, expected.numpy(), rtol=1e-5, atol=1e-6)
    z2, reward, *_ = env.step(env.action_space.sample())
    assert z2.shape == (8,) and np.isfinite(reward)


def test_tensorboard_events_are_written(pendulum_run: dict) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = list((pendulum_run["out"] / "tb").glob("events.out.tfevents.*"))
    assert events
    acc = EventAccumulator(str(pendulum_run["out"] / "tb"))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {"eval/return", "loss/consistency", "loss/critic", "loss/actor"} <= tags
    assert [e.step for e in acc.Scalars("eval/return")] == [200, 400, 600]


def test_history_records_metrics_every_hundred_agent_steps(pendulum_run: dict) -> None:
    history = pendulum_run["trainer"].history
    assert [step for step, _ in history] == [500, 600]
    assert all(isinstance(v, float) for _, m in history for v in m.values())


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_losses_and_episodes_csv_log_the_run(pendulum_run: dict) -> None:
    losses = read_csv(pendulum_run["out"] / LOSSES_FILE)
    history = pendulum_run["trainer"].history
    assert [int(r["env_step"]) for r in losses] == [step for step, _ in history]
    for row, (_, metrics) in zip(losses, history, strict=True):
        assert set(row) == {"env_step", *metrics}
        assert float(row["loss/consistency"]) == pytest.approx(metrics["loss/consistency"],
                                                               abs=1e-5)
    episodes = read_csv(pendulum_run["out"] / EPISODES_FILE)
    assert [(int(r["env_step"]), int(r["episode"]), int(r["seeding"])) for r in episodes] == [
        (200, 1, 1), (400, 2, 1), (600, 3, 0)]
    assert all(-2000 < float(r["return"]) <= 0 for r in episodes)


def test_resume_trims_losses_and_episodes_to_its_state(tmp_path: Path) -> None:
    Trainer(tiny(tmp_path, steps=400, seed_episodes=1), progress=False).run()
    # rows a killed run appended after its last saved state
    with open(tmp_path / LOSSES_FILE, "a") as f:
        f.write("500" + ",0.5" * (len(read_csv(tmp_path / LOSSES_FILE)[0]) - 1) + "\n")
    with open(tmp_path / EPISODES_FILE, "a") as f:
        f.write("600,3,-999.0,0\n")
    Trainer(tiny(tmp_path, steps=600, seed_episodes=1), resume=True, progress=False).run()
    steps = [int(r["env_step"]) for r in read_csv(tmp_path / LOSSES_FILE)]
    assert steps == [300, 400, 500, 600]
    assert all(float(r["loss/consistency"]) != 0.5 for r in read_csv(tmp_path / LOSSES_FILE))
    episodes = read_csv(tmp_path / EPISODES_FILE)
    assert [int(r["episode"]) for r in episodes] == [1, 2, 3]
    assert float(episodes[-1]["return"]) != -999.0


def test_steps_count_env_steps_after_action_repeat(tmp_path: Path) -> None:
    cfg = tiny(tmp_path, env="dm_control/cartpole-swingup-v0", steps=200, seed_episodes=0,
               eval_every=200)
    trainer = Trainer(cfg, progress=False)
    assert trainer.cfg.action_repeat == 2
    counted = {"steps": 0}

    class Count(gym.Wrapper):
        def step(self, action: Any) -> Any:
            counted["steps"] += 1
            return self.env.step(action)

    trainer.env.env = Count(trainer.env.env)  # under the CountedRepeatAction wrapper
    result = trainer.run()
    assert result["env_step"] == 200 and result["agent_step"] == 100
    assert counted["steps"] == 200
    assert [int(r["env_step"]) for r in read_eval_csv(tmp_path)] == [200]
    ckpt = load_checkpoint(tmp_path)
    assert ckpt.action_repeat == 2 and ckpt.config["training"]["env_steps"] == 200


# ------------------------------------------------------------------------------ resume
def test_resume_restores_the_saved_state_exactly(tmp_path: Path) -> None:
    first = Trainer(tiny(tmp_path / "a", steps=400, eval_every=200), progress=False)
    first.run()
    rng_after = torch.get_rng_state()
    resumed = Trainer(tiny(tmp_path / "a", steps=800, eval_every=200), resume=True,
                      progress=False)
    # Counters, weights, optimisers (Adam step counts included), buffer, RNG states.
    assert (resumed.env_step, resumed.agent_step, resumed.episode) == (400, 400, 2)
    assert resumed.last_eval == first.last_eval
    for name, module in first.agent.modules().items():
        assert_state_dicts_equal(module.state_dict(), resumed.agent.modules()[name].state_dict(),
                                 name)
    for name, optim in first.agent.optimizers().items():
        assert_optimizers_equal(optim, resumed.agent.optimizers()[name])
        steps = {float(s["step"]) for s in resumed.agent.optimizers()[name].state.values()}
        assert steps == {100.0}  # 200 policy steps, one update every 2
    assert_state_dicts_equal(first.buffer.state_dict(), resumed.buffer.state_dict(), "buffer")
    assert len(resumed.buffer) == 400
    assert torch.equal(first.generator.get_state(), resumed.generator.get_state())
    assert first.np_random.bit_generator.state == resumed.np_random.bit_generator.state
    assert torch.equal(torch.get_rng_state(), rng_after)

    # Continuing reproduces an uninterrupted run bit for bit.
    resumed.run()
    straight = Trainer(tiny(tmp_path / "b", steps=800, eval_every=200), progress=False)
    straight.run()
    assert resumed.env_step == straight.env_step == 800
    for name, module in straight.agent.modules().items():
        assert_state_dicts_equal(module.state_dict(), resumed.agent.modules()[name].state_dict(),
                                 name)
    rows_a, rows_b = read_eval_csv(tmp_path / "a"), read_eval_csv(tmp_path / "b")
    assert [r["env_step"] for r in rows_a] == ["200", "400", "600", "800"]
    assert [r["eval_return"] for r in rows_a] == [r["eval_return"] for r in rows_b]


def test_resume_without_state_or_with_another_model_is_refused(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match=r"cannot resume: no resume\.safetensors in"):
        Trainer(tiny(tmp_path), resume=True, progress=False)
    Trainer(tiny(tmp_path, steps=200), progress=False).run()
    with pytest.raises(ValueError, match=r"trained with hidden_dim=16, this run asks for 32"):
        Trainer(tiny(tmp_path, hidden_dim=32), resume=True, progress=False)
    with pytest.raises(ValueError, match=r"trained with inverse_dynamics=False, this run asks "
                                         r"for True"):
        Trainer(tiny(tmp_path, inverse_dynamics=True), resume=True, progress=False)


def test_resume_drops_eval_rows_newer_than_its_state(tmp_path: Path) -> None:
    """A kill after appending a row to eval.csv but before saving the state would leave a row
    that the resumed run writes again."""
    Trainer(tiny(tmp_path, steps=200), progress=False).run()
    with open(tmp_path / "eval.csv", "a") as f:
        f.write("300,-1234.0,1,9.9\n")  # appended, then killed before the state was saved
    resumed = Trainer(tiny(tmp_path, steps=400), resume=True, progress=False)
    assert resumed.env_step == 200
    assert [int(r["env_step"]) for r in read_eval_csv(tmp_path)] == [200]
    resumed.run()
    assert [int(r["env_step"]) for r in read_eval_csv(tmp_path)] == [200, 400]
    assert not list(tmp_path.glob(".*.tmp"))


def test_resume_at_its_budget_writes_a_missing_checkpoint(tmp_path: Path) -> None:
    """Checkpoints are git-ignored while resume states are committed: resuming a finished run
    rebuilds the checkpoint from the resume state, without training or touching eval.csv."""
    first = Trainer(tiny(tmp_path, steps=200), progress=False)
    first.run()
    (tmp_path / CKPT_FILE).unlink()
    state_before = digest(tmp_path / RESUME_FILE)
    again = Trainer(tiny(tmp_path, steps=200), resume=True, progress=False)
    result = again.run()
    assert result["env_step"] == 200 and again.agent_step == first.agent_step
    ckpt = load_checkpoint(tmp_path)
    assert ckpt.config["training"]["env_steps"] == 200
    assert_state_dicts_equal(first.agent.model.state_dict(), ckpt.model.state_dict(), "model")
    assert digest(tmp_path / RESUME_FILE) == state_before
    assert [int(r["env_step"]) for r in read_eval_csv(tmp_path)] == [200]


# ------------------------------------------------------------------------ atomic writes
@pytest.mark.parametrize(("module", "victim"), [
    ("latentwrap.checkpoint.format", CKPT_FILE), ("pretrain.resume", RESUME_FILE),
])
def test_crash_during_a_write_keeps_the_previous_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, module: str, victim: str
) -> None:
    trainer = Trainer(tiny(tmp_path), progress=False)
    trainer._save()
    before = {name: digest(tmp_path / name) for name in (CKPT_FILE, RESUME_FILE)}
    with torch.no_grad():
        for p in trainer.agent.model.parameters():
            p.add_(1.0)
    trainer.env_step = 12345

    def crashing_save_file(tensors: dict, filename: str, metadata: Any = None) -> None:
        with open(filename, "wb") as f:  # half a file, then the "crash"
            f.write(b"\x00" * 100)
        raise OSError("No space left on device (simulated)")

    monkeypatch.setattr(f"{module}.save_file", crashing_save_file)
    with pytest.raises(OSError, match="simulated"):
        trainer._save()
    assert digest(tmp_path / victim) == before[victim]
    assert sorted(p.name for p in tmp_path.iterdir() if p.is_file()) == [
        CKPT_FILE, RESUME_FILE]  # no temp file left behind
    assert load_checkpoint(tmp_path).config["training"]["env_steps"] == 0
    _, meta = load_state(tmp_path / RESUME_FILE)
    if victim == RESUME_FILE:
        assert meta["counters"]["env_step"] == 0
        assert digest(tmp_path / CKPT_FILE) == before[CKPT_FILE]  # resume state goes first


# ---------------------------------------------------------------------------------- NaN
def test_nan_loss_stops_and_keeps_the_last_good_checkpoint(tmp_path: Path) -> None:
    trainer = Trainer(tiny(tmp_path, seed_episodes=0), progress=False)
    saved: dict[str, str] = {}
    evaluate_and_save = trainer._evaluate_and_save

    def poison_after_first_eval(*args: Any) -> None:
        evaluate_and_save(*args)
        if not saved:
            saved.update({name: digest(tmp_path / name) for name in (CKPT_FILE, RESUME_FILE)})
            trainer.agent.model.reward_head.register_forward_hook(
                lambda module, inputs, output: output * float("nan"))

    trainer._evaluate_and_save = poison_after_first_eval
    with pytest.raises(NonFiniteLossError,
                       match=r"loss/consistency is nan at env step (\d+); stopped without "
                             r"overwriting the last good checkpoint") as info:
        trainer.run()
    step = int(info.value.args[0].split("env step ")[1].split(";")[0])
    assert 200 < step <= 202  # the first update after the evaluation at 200
    assert {name: digest(tmp_path / name) for name in saved} == saved
    assert [int(r["env_step"]) for r in read_eval_csv(tmp_path)] == [200]
    assert load_checkpoint(tmp_path).config["training"]["env_steps"] == 200


NAN_ID = "LatentwrapTestTrainer/NaNReward-v0"
if NAN_ID not in gym.registry:
    gym.register(NAN_ID, entry_point=NaNRewardEnv)


def test_nan_reward_from_the_env_stops_the_run(tmp_path: Path) -> None:
    trainer = Trainer(tiny(tmp_path, env=NAN_ID, seed_episodes=0, eval_every=100, steps=1000),
                      progress=False)
    with pytest.raises(NonFiniteLossError, match=r"loss/\w+ is nan at env step 1[5-9]\d;"):
        trainer.run()
    assert load_checkpoint(tmp_path).config["training"]["env_steps"] == 100


# ----------------------------------------------------------------------------- learning
def random_policy_return(env_id: str, episodes: int, seed: int = 0) -> float:
    env = gym.make(env_id)
    env.action_space.seed(seed)
    returns = []
    for i in range(episodes):
        env.reset(seed=seed + i)
        total, done = 0.0, False
        while not done:
            _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    return float(np.mean(returns))


def test_learns_pendulum(tmp_path: Path) -> None:
    """The CI learning test: TCRL swings Pendulum up within 8k env steps on one thread."""
    random_return = random_policy_return("Pendulum-v1", episodes=10)
    cfg = Config(env="Pendulum-v1", steps=8000, hidden_dim=128, batch_size=128, latent_dim=20,
                 seed_episodes=2, eval_every=2000, eval_episodes=3, out=str(tmp_path))
    start = time.time()
    trainer = Trainer(cfg, progress=False)
    result = trainer.run()
    wall = time.time() - start
    returns = [row["eval_return"] for row in trainer.eval_rows]
    assert [row["env_step"] for row in trainer.eval_rows] == [2000, 4000, 6000, 8000]
    # Random actions score about -1200; a swung-up pendulum about -150.
    assert random_return < -900
    assert result["eval_return"] > random_return + 0.6 * abs(random_return), (returns, wall)
    # The consistency loss falls: early updates (env steps 500-2000) vs the last 1500 steps.
    early = [m["loss/consistency"] for s, m in trainer.history if s <= 2000]
    late = [m["loss/consistency"] for s, m in trainer.history if s > 6500]
    assert len(early) >= 10 and len(late) >= 10
    assert np.mean(late) < 0.5 * np.mean(early), (np.mean(early), np.mean(late))
    state_early = [m["loss/state"] for s, m in trainer.history if s <= 2000]
    state_late = [m["loss/state"] for s, m in trainer.history if s > 6500]
    assert np.mean(state_late) < 0.5 * np.mean(state_early)


def test_resume_accepts_a_state_written_before_a_config_field_existed(tmp_path) -> None:
    """Resume states written by an older version lack newer Config fields (e.g. ``pixels``):
    those take their defaults instead of failing."""

    from pretrain.resume import load_state, save_state

    cfg = tiny(tmp_path, steps=200, eval_every=200)
    Trainer(cfg, progress=False).run()
    tensors, meta = load_state(tmp_path / "resume.safetensors")
    del meta["config"]["pixels"], meta["config"]["inverse_dynamics"]
    save_state(tmp_path / "resume.safetensors", tensors, meta)
    resumed = Trainer(cfg, resume=True, progress=False)
    assert resumed.env_step == 200 and resumed.cfg.pixels is False


def test_greedy_evaluation_repeats_on_fixed_starts(tmp_path: Path) -> None:
    """Greedy evaluation draws no noise, even at an exploration std of 1."""
    trainer = Trainer(tiny(tmp_path, std_init=1.0, std_final=1.0, eval_fixed_starts=True),
                      progress=False)
    greedy = trainer.evaluate(1)
    assert trainer.evaluate(1) == greedy  # same starts, no noise: the same episode


def test_evaluate_is_the_mean_of_evaluate_episodes(tmp_path: Path) -> None:
    trainer = Trainer(tiny(tmp_path, eval_episodes=2, eval_fixed_starts=True), progress=False)
    returns = trainer.evaluate_episodes()
    assert len(returns) == 2 and returns[0] != returns[1]  # two different seeded starts
    assert trainer.evaluate() == pytest.approx(float(np.mean(returns)))


def test_resume_restores_a_finished_run_from_its_directory(tmp_path: Path) -> None:
    cfg = tiny(tmp_path, steps=200, eval_every=200, eval_episodes=1)
    trained = Trainer(cfg, progress=False)
    trained.run()
    restored = Trainer(Config(**json.loads((tmp_path / "config.json").read_text())),
                       resume=True, progress=False)
    assert restored.env_step == trained.env_step == 200
    assert restored.cfg.to_dict() == trained.cfg.to_dict()
    for name, module in trained.agent.modules().items():
        assert_state_dicts_equal(restored.agent.modules()[name].state_dict(), module.state_dict(),
                                 name)
    assert restored.evaluate_episodes(1) == trained.evaluate_episodes(1)


# ------------------------------------------------------------------------- evaluation starts
def record_eval_starts(trainer: Trainer) -> list[tuple[int, np.ndarray]]:
    """Records ``(seed, first observation)`` of every evaluation episode ``trainer`` runs."""
    starts: list[tuple[int, np.ndarray]] = []
    reset = trainer.eval_env.reset

    def spy(*args: Any, **kwargs: Any) -> Any:
        obs, info = reset(*args, **kwargs)
        starts.append((kwargs["seed"], np.array(obs)))
        return obs, info

    trainer.eval_env.reset = spy
    return starts


def test_each_evaluation_starts_new_episodes_by_default(tmp_path: Path) -> None:
    trainer = Trainer(tiny(tmp_path, eval_episodes=2), progress=False)
    assert trainer.cfg.eval_fixed_starts is False
    starts = record_eval_starts(trainer)
    trainer.evaluate()
    trainer.evaluate()
    seeds = [seed for seed, _ in starts]
    assert len(set(seeds)) == 4 and trainer.eval_starts == 4
    first, second = [obs for _, obs in starts[:2]], [obs for _, obs in starts[2:]]
    assert not any(np.allclose(a, b) for a in first for b in second)


def test_the_run_seed_reproduces_the_evaluation_starts(tmp_path: Path) -> None:
    def starts_of(seed: int, out: str) -> list[tuple[int, np.ndarray]]:
        trainer = Trainer(tiny(tmp_path / out, seed=seed, eval_episodes=2), progress=False)
        starts = record_eval_starts(trainer)
        trainer.evaluate_episodes()
        trainer.evaluate_episodes()
        return starts

    a, b, other = starts_of(3, "a"), starts_of(3, "b"), starts_of(4, "c")
    assert [s for s, _ in a] == [s for s, _ in b]
    assert all(np.array_equal(x, y) for (_, x), (_, y) in zip(a, b, strict=True))
    assert not {s for s, _ in a} & {s for s, _ in other}


def test_eval_fixed_starts_reuses_the_same_starts(tmp_path: Path) -> None:
    trainer = Trainer(tiny(tmp_path, eval_episodes=2, eval_fixed_starts=True), progress=False)
    starts = record_eval_starts(trainer)
    first = trainer.evaluate_episodes()
    assert trainer.evaluate_episodes() == first
    assert [s for s, _ in starts[:2]] == [s for s, _ in starts[2:]]
    assert starts[0][0] != starts[1][0]  # two episodes, two starts
    assert all(np.array_equal(x, y) for (_, x), (_, y) in zip(starts[:2], starts[2:],
                                                                strict=True))


def test_a_resumed_run_continues_the_stream_of_evaluation_starts(tmp_path: Path) -> None:
    first = Trainer(tiny(tmp_path / "a", steps=200, eval_every=200), progress=False)
    seen_first = record_eval_starts(first)
    first.run()
    resumed = Trainer(tiny(tmp_path / "a", steps=400, eval_every=200), resume=True,
                      progress=False)
    assert resumed.eval_starts == first.eval_starts == 1
    seen_resumed = record_eval_starts(resumed)
    resumed.run()
    straight = Trainer(tiny(tmp_path / "b", steps=400, eval_every=200), progress=False)
    seen_straight = record_eval_starts(straight)
    straight.run()
    seeds = [s for s, _ in seen_first + seen_resumed]
    assert seeds == [s for s, _ in seen_straight] and len(set(seeds)) == 2


def test_resume_loads_a_model_optimizer_state_saved_in_the_old_groups(tmp_path: Path) -> None:
    """States written before the reward head was weight-decayed held it in the second group."""
    from pretrain.resume import save_state

    cfg = tiny(tmp_path, steps=300, eval_every=300)  # 100 steps after the seed episode
    trained = Trainer(cfg, progress=False)
    trained.run()
    tensors, meta = load_state(tmp_path / RESUME_FILE)
    groups = meta["optimizers"]["model"]["param_groups"]
    n_reward = len(list(trained.agent.model.reward_head.parameters()))
    decayed = groups[0]["params"]
    groups[0]["params"], moved = decayed[:-n_reward], decayed[-n_reward:]
    groups[1]["params"] = moved + groups[1]["params"]
    groups[1]["weight_decay"] = 0.0
    save_state(tmp_path / RESUME_FILE, tensors, meta)
    resumed = Trainer(cfg, resume=True, progress=False)
    assert_optimizers_equal(trained.agent.model_optim, resumed.agent.model_optim)
    reward = {id(p) for p in resumed.agent.model.reward_head.parameters()}
    group = resumed.agent.model_optim.param_groups[0]
    assert reward <= {id(p) for p in group["params"]} and group["weight_decay"] == 1e-6
