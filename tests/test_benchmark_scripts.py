"""The result-summarising scripts: from ``benchmarks/`` the learning table and the op-time
breakdown; from ``experiments/`` the latent probe's fit, the reacher targets' reader, the
fish starts' reader, the evaluation spread, the critic's bias, the snapshot and eval-gap
diagnostics, the loss-spike finder and the run summary; and the MPPI Pareto benchmark."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))  # the scripts import their provenance helper
sys.path.insert(0, str(ROOT / "experiments"))  # and the experiments their run_snapshot helper


def _load(name: str, folder: str = "experiments"):
    spec = importlib.util.spec_from_file_location(name, ROOT / folder / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


learning_table = _load("learning_table", "benchmarks")
op_profile = _load("op_profile", "benchmarks")
latent_probe = _load("latent_probe")
reacher_targets = _load("reacher_targets")
run_snapshot = _load("run_snapshot")


def test_learning_table_puts_each_evaluation_in_its_column(tmp_path: Path, capsys) -> None:
    for run, rows in {"ddpg-seed1": [(10_000, 49.1), (20_000, 217.9), (25_000, 300.0)],
                      "dynamics-seed1": [(10_000, 5.7), (20_006, 610.0)]}.items():
        d = tmp_path / "cartpole-swingup" / run
        d.mkdir(parents=True)
        (d / "eval.csv").write_text("env_step,eval_return,episodes\n"
                                    + "".join(f"{s},{r},1\n" for s, r in rows))
    assert learning_table.main([str(tmp_path)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0] == "| task | run | 10k | 20k | last (env step) |"
    assert lines[2] == "| cartpole-swingup | ddpg-seed1 | 49 | 218 | 300 (25000) |"
    # an evaluation a few env steps past a multiple (the agent step that crossed it) counts there
    assert lines[3] == "| cartpole-swingup | dynamics-seed1 | 6 | 610 | 610 (20006) |"


def test_learning_table_refuses_an_empty_folder(tmp_path: Path) -> None:
    with pytest.raises(SystemExit):
        learning_table.main([str(tmp_path)])


def test_probe_scores_a_linear_code_one_and_noise_zero() -> None:
    rng = np.random.default_rng(0)
    state = rng.standard_normal((2_000, 3))
    mixing = rng.standard_normal((3, 8))
    episodes = [(state[i::8], state[i::8] @ mixing) for i in range(8)]
    assert np.allclose(latent_probe.probe(episodes, 1e-6), 1.0, atol=1e-6)
    noise = [(s, rng.standard_normal((len(s), 8))) for s, _ in episodes]
    assert np.all(latent_probe.probe(noise, 1e-6) < 0.05)


def test_reacher_targets_reads_each_seeded_start_target() -> None:
    from latentwrap.envs.make import make_env

    env = make_env("dm_control/reacher-easy-v0", action_repeat=2)
    starts = [reacher_targets.target_of(env, seed) for seed in range(6)]
    assert all(0.05 <= dist <= 0.20 for dist, *_ in starts)  # dm_control's target radius range
    assert len({round(angle, 3) for _, angle, *_ in starts}) == 6  # each seed its own target
    assert reacher_targets.target_of(env, 3) == starts[3]  # a seed's start is reproducible


def test_op_profile_counts_matrix_products_apart_from_the_rest() -> None:
    import re

    import torch

    a, x = torch.randn(256, 256), torch.randn(512, 512)

    def share(report: str) -> float:
        return float(re.search(r"matrix products [0-9.]+ ms \((\d+)%\)", report).group(1))

    matmuls = op_profile.breakdown(lambda: [a @ a for _ in range(20)], 3)
    pointwise = op_profile.breakdown(lambda: [x.exp() for _ in range(20)], 3)
    assert share(matmuls) > 80 and share(pointwise) < 20
    assert "aten::mm" in matmuls and "aten::exp" in pointwise


def test_snapshot_stability_updates_between_evaluations(tmp_path: Path) -> None:
    import torch

    from pretrain.config import Config
    from pretrain.trainer import Trainer

    snapshot_stability = _load("snapshot_stability")
    cfg = Config(env="Pendulum-v1", steps=400, seed_episodes=1, batch_size=16, hidden_dim=16,
                 latent_dim=8, eval_every=400, eval_episodes=1, out=str(tmp_path))
    Trainer(cfg, progress=False).run()
    t = run_snapshot.restore(tmp_path)
    before = [p.detach().clone() for p in t.agent.modules()["actor"].parameters()]
    returns = snapshot_stability.snapshots(t, count=3, updates=2, episodes=1)
    assert len(returns) == 3 and returns[0] == run_snapshot.restore(tmp_path).evaluate(1)
    after = list(t.agent.modules()["actor"].parameters())
    assert any(not torch.equal(b, a) for b, a in zip(before, after, strict=True))


def test_fish_starts_reads_the_start_and_plays_the_evaluation_episode(tmp_path: Path) -> None:
    from pretrain.config import Config
    from pretrain.trainer import Trainer

    fish_starts = _load("fish_starts")
    cfg = Config(env="dm_control/fish-upright-v0", steps=1000, seed_episodes=1, batch_size=16,
                 hidden_dim=16, latent_dim=8, eval_every=1000, eval_episodes=1, out=str(tmp_path))
    Trainer(cfg, progress=False).run()
    t = run_snapshot.restore(tmp_path)
    seeds = run_snapshot.next_eval_seeds(t, 2)
    rows = [fish_starts.episode(t, seed) for seed in seeds]
    for seed, (start, end, ret) in zip(seeds, rows, strict=True):
        obs, _ = t.eval_env.reset(seed=int(seed))
        assert start == float(obs["upright"])  # the seeded start's own uprightness
        assert -1.0 <= end <= 1.0
        assert ret == pytest.approx(run_snapshot.returns(t, [seed])[0])  # the greedy episode
    assert rows[0][0] != rows[1][0]  # each seed its own start


def test_critic_bias_compares_q_with_the_discounted_return_of_the_same_episode(
        tmp_path: Path) -> None:
    from pretrain.config import Config
    from pretrain.trainer import Trainer

    critic_bias = _load("critic_bias")
    rewards = np.random.default_rng(0).uniform(-1, 1, size=7)
    direct = [sum(0.9 ** k * r for k, r in enumerate(rewards[t:])) for t in range(7)]
    assert np.allclose(critic_bias.discounted_returns(rewards, 0.9), direct)

    cfg = Config(env="Pendulum-v1", steps=400, seed_episodes=1, batch_size=16, hidden_dim=16,
                 latent_dim=8, eval_every=400, eval_episodes=1, out=str(tmp_path))
    Trainer(cfg, progress=False).run()
    t = run_snapshot.restore(tmp_path)
    seed = run_snapshot.next_eval_seeds(t, 1)[0]
    ep = critic_bias.episode(t, seed, explore=False)
    assert ep["q1"].shape == ep["q2"].shape == ep["rewards"].shape == (200,)  # Pendulum's limit
    assert ep["rewards"].sum() == pytest.approx(run_snapshot.returns(t, [seed])[0])
    assert not np.allclose(ep["q1"], ep["q1"][0])  # one Q per visited state, not one per episode


def test_loss_spikes_finds_the_jump_and_the_evaluation_after_it(tmp_path: Path, capsys) -> None:
    loss_spikes = _load("loss_spikes")
    losses = [0.10, 0.11, 0.09, 0.10, 0.10, 0.12, 0.40, 0.10]
    (tmp_path / "losses.csv").write_text(
        "env_step,loss/consistency,loss/model_grad_norm\n"
        + "".join(f"{800 * (i + 1)},{v},{1 + 10 * (v > 0.3)}\n" for i, v in enumerate(losses)))
    (tmp_path / "eval.csv").write_text("env_step,eval_return\n5000,850\n6000,420\n")
    assert loss_spikes.spikes(losses, ratio=2.5, window=5) == [6]
    assert loss_spikes.main([str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "1 spikes in 8 logged updates" in out
    assert "env step 5600: consistency 0.400" in out and "420 at 6000" in out
    assert "850 at 5000" not in out  # before the spike


def test_probe_state_of_a_dmc_env_is_its_state_observation() -> None:
    from latentwrap.envs.make import make_env

    env = make_env("dm_control/cartpole-balance-v0", action_repeat=8)
    obs, _ = env.reset(seed=0)
    obs, *_ = env.step(env.action_space.sample())
    values = np.concatenate([np.ravel(v) for v in obs.values()])  # a dict of arrays
    state = latent_probe.dmc_state(env)
    assert state.shape == values.shape and np.allclose(np.sort(state), np.sort(values))


def write_run(run: Path, losses: str, episodes: str, evals: str) -> None:
    """A run directory's logs: ``losses`` with its header, the other two without theirs."""
    (run / "losses.csv").write_text(losses)
    (run / "episodes.csv").write_text("env_step,episode,return,seeding\n" + episodes)
    (run / "eval.csv").write_text("env_step,eval_return\n" + evals)


def test_run_summary_bins_losses_and_counts_evaluations_above_random(tmp_path: Path,
                                                                      capsys) -> None:
    import json

    run_summary = _load("run_summary")
    write_run(tmp_path,
              "env_step,loss/consistency,loss/model_grad_norm,loss/state,loss/reward\n"
              "800,9.0,1.0,1.0,8.0\n1600,7.0,1.0,1.0,6.0\n2400,3.0,1.0,0.5,2.5\n"
              "3200,1.0,1.0,0.5,0.5\n",
              "1000,1,900,1\n2000,2,100,0\n3000,3,300,0\n4000,4,500,0\n",
              "2000,150\n4000,420\n")
    baseline = tmp_path / "random.json"
    baseline.write_text(json.dumps({"returns": [200.0, 300.0, 250.0]}))
    assert run_summary.main([str(tmp_path), "--every", "2000", "--random", str(baseline)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("command: python experiments/run_summary.py")
    first, second = lines[4].split(), lines[5].split()
    # consistency medians 8.0 then 2.0; the seed episode's 900 is not a training return
    assert first[:2] == ["0-2000", "8.000"] and first[-2:] == ["100", "150"]
    assert second[:2] == ["2000-4000", "2.000"] and second[-2:] == ["400", "420"]
    assert lines[-1].endswith("above the mean 1 / 2, above the best 1 / 2")


def test_run_summary_refuses_a_folder_that_is_not_a_run(tmp_path: Path) -> None:
    run_summary = _load("run_summary")
    with pytest.raises(FileNotFoundError, match="run directory"):
        run_summary.main([str(tmp_path)])


def _tiny_run(out: Path, **overrides):
    from pretrain.config import Config
    from pretrain.trainer import Trainer

    values = dict(env="Pendulum-v1", steps=200, seed_episodes=1, batch_size=16, hidden_dim=16,
                  latent_dim=8, eval_every=200, eval_episodes=1, out=str(out))
    trainer = Trainer(Config(**{**values, **overrides}), progress=False)
    trainer.run()
    return trainer


def test_run_snapshot_restores_a_run_from_its_directory(tmp_path: Path) -> None:
    import torch

    trained = _tiny_run(tmp_path)
    restored = run_snapshot.restore(tmp_path)
    assert restored.env_step == trained.env_step == 200
    assert restored.cfg.to_dict() == trained.cfg.to_dict()
    for name, module in trained.agent.modules().items():
        mine = restored.agent.modules()[name].state_dict()
        assert all(torch.equal(mine[k], v) for k, v in module.state_dict().items()), name
    assert restored.evaluate_episodes(1) == trained.evaluate_episodes(1)


def test_eval_spread_replays_the_last_evaluation_and_new_starts_after_it(tmp_path: Path) -> None:
    import csv

    eval_spread = _load("eval_spread")
    _tiny_run(tmp_path, steps=400, eval_episodes=2)
    t = run_snapshot.restore(tmp_path)
    last = eval_spread.last_eval_seeds(t)
    with open(tmp_path / "eval.csv", newline="") as f:
        logged = float(list(csv.DictReader(f))[-1]["eval_return"])
    assert np.mean(run_snapshot.returns(t, last)) == pytest.approx(logged, abs=1e-3)
    assert not set(last) & set(run_snapshot.next_eval_seeds(t, 2))  # new starts come after


def test_eval_spread_refuses_a_run_before_its_first_evaluation(tmp_path: Path) -> None:
    eval_spread = _load("eval_spread")
    _tiny_run(tmp_path, eval_episodes=2)
    t = run_snapshot.restore(tmp_path)
    t.eval_starts = 1
    with pytest.raises(ValueError, match="fewer than one evaluation's 2"):
        eval_spread.last_eval_seeds(t)
    assert t.eval_starts == 1  # left as it was


def test_run_snapshot_refuses_a_directory_without_a_run(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="no config.json in .*: pass a run directory"):
        run_snapshot.restore(tmp_path)


def test_snapshot_returns_replay_the_next_evaluation_and_explore_from_the_same_starts(
        tmp_path: Path) -> None:
    _tiny_run(tmp_path, std_init=1.0, std_final=1.0)
    t = run_snapshot.restore(tmp_path)
    seeds = run_snapshot.next_eval_seeds(t, 2)
    greedy = run_snapshot.returns(t, seeds)
    assert run_snapshot.returns(t, seeds) == greedy  # replayable: no counter moved
    assert t.evaluate_episodes(2) == greedy  # what the trainer's evaluation returns
    assert run_snapshot.returns(t, seeds, explore=True) != greedy


def test_eval_gap_episode_learns_only_when_asked(tmp_path: Path) -> None:
    import torch

    diagnose_eval_gap = _load("diagnose_eval_gap")
    _tiny_run(tmp_path)
    t = run_snapshot.restore(tmp_path)

    def actor_unchanged() -> bool:
        now = t.agent.modules()["actor"].parameters()
        return all(torch.equal(a, b) for a, b in zip(frozen, now, strict=True))

    frozen = [p.detach().clone() for p in t.agent.modules()["actor"].parameters()]
    diagnose_eval_gap.episode(t, update=False)
    assert actor_unchanged()  # the frozen snapshot acts without learning
    diagnose_eval_gap.episode(t, update=True)
    assert not actor_unchanged()  # updating as the training loop does


def test_run_summary_critic_columns_turn_q_into_an_episode_return(tmp_path: Path,
                                                                   capsys) -> None:
    import json

    run_summary = _load("run_summary")
    (tmp_path / "config.json").write_text(json.dumps({"gamma": 0.98, "action_repeat": 4}))
    write_run(tmp_path,
              "env_step,loss/consistency,loss/critic,train/q\n"
              "800,1.0,2.0,10.0\n1600,1.0,4.0,30.0\n2400,1.0,9.0,50.0\n",
              "1000,1,5,1\n2000,2,7,0\n3000,3,9,0\n", "2000,6\n")
    assert run_summary.main([str(tmp_path), "--every", "2000", "--critic"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[3].split()[2:6] == ["consistency", "critic", "q", "Q"]
    first, second = lines[4].split(), lines[5].split()
    # mean Q 20 then 50; 1000 env steps / repeat 4 = 250 agent steps, (1 - 0.98) * 250 = 5
    assert first[:5] == ["0-2000", "1.000", "3.000", "20.000", "100.000"]
    assert second[:5] == ["2000-4000", "1.000", "9.000", "50.000", "250.000"]
    (tmp_path / "episodes.csv").write_text("env_step,episode,return,seeding\n1000,1,5,1\n")
    with pytest.raises(ValueError, match="at least two episodes"):
        run_summary.main([str(tmp_path), "--critic"])


def test_mppi_pareto_front_keeps_only_the_configurations_nothing_beats() -> None:
    mppi_pareto = _load("mppi_pareto", "benchmarks")
    # (ms, return): index 1 is slower and worse than 0; 3 is as fast as 2 but worse
    points = [(5.0, 100.0), (8.0, 90.0), (20.0, 300.0), (20.0, 250.0), (250.0, 310.0)]
    assert mppi_pareto.pareto_front(points) == [0, 2, 4]
    assert mppi_pareto.checkpoint_name("runs/cs/latentwrap.safetensors") == "cs"
    assert mppi_pareto.checkpoint_name("zoo/cartpole-swingup.safetensors") == "cartpole-swingup"
    assert mppi_pareto.checkpoint_name("cartpole-swingup") == "cartpole-swingup"
    # the starred configuration's legend names the preset whose settings it has, if any
    same = [c for c in mppi_pareto.CONFIGS
            if c != "realtime" and mppi_pareto.settings_of(c) == mppi_pareto.settings_of(
                "realtime")]
    assert same and [mppi_pareto.mark_label(c) for c in same] == [
        f"{c} (preset realtime)" for c in same]
    assert mppi_pareto.mark_label("p64x8x2") == "p64x8x2"
    # the default mark, a preset, stars the row measured under its sizes' name
    assert mppi_pareto.starred_config(["paper", *same], "realtime") == same[0]
    assert mppi_pareto.starred_config(["paper", "realtime", *same], "realtime") == "realtime"
    assert mppi_pareto.starred_config(["paper", "p64x8x2"], "realtime") is None


def test_mppi_pareto_plays_every_configuration_from_the_same_seeded_starts(
        tmp_path: Path, capsys, monkeypatch) -> None:
    import csv

    import gymnasium as gym
    import torch

    from latentwrap import WorldModel, save_checkpoint

    mppi_pareto = _load("mppi_pareto", "benchmarks")
    env = gym.make("Pendulum-v1")
    torch.manual_seed(0)
    model = WorldModel((3,), 1, latent_dim=8, hidden_dims=(16, 16))
    save_checkpoint(tmp_path / "pend", model, observation_space=env.observation_space,
                    action_space=env.action_space, env_id="Pendulum-v1")
    configs = "paper,realtime,p64x8x2"
    seeds: list[int | None] = []
    built = mppi_pareto.make_env_from_checkpoint

    class SeedRecorder(gym.Wrapper):
        def reset(self, *, seed=None, options=None):
            seeds.append(seed)
            return super().reset(seed=seed, options=options)

    monkeypatch.setattr(mppi_pareto, "make_env_from_checkpoint",
                        lambda ckpt: SeedRecorder(built(ckpt)))

    def run(out: Path) -> list[dict[str, str]]:
        assert mppi_pareto.main([str(tmp_path / "pend"), "--episodes", "2", "--max-steps", "3",
                                 "--configs", configs, "--out", str(out)]) == 0
        with open(out / "mppi_pareto.csv", newline="") as f:
            return list(csv.DictReader(f))

    rows = run(tmp_path / "a")
    assert seeds == [0, 0, 1] * 3  # per configuration: the warm-up's start, then seeds 0 and 1
    assert [r["config"] for r in rows] == configs.split(",")
    assert all(r["checkpoint"] == "pend" and r["actions_timed"] == "6" for r in rows)
    assert all(float(r["ms_per_action_mean"]) > 0 for r in rows)
    from latentwrap.planner.settings import UNGUIDED_PRESETS

    unguided = UNGUIDED_PRESETS["realtime"]  # no actor stored: realtime's actor-free sizes
    assert [(r["population"], r["iterations"], r["noise_beta"]) for r in rows] == [
        ("512", "6", "0.0"),
        (str(unguided["population"]), str(unguided["iterations"]), str(unguided["noise_beta"])),
        ("64", "2", "0.0")]
    assert rows[0]["fraction_of_paper"] == "1.0000" and rows[0]["torch_version"]
    returns = [[float(x) for x in r["returns"].split(";")] for r in rows]
    assert all(len(r) == 2 for r in returns)
    assert float(rows[0]["return_mean"]) == pytest.approx(np.mean(returns[0]), abs=2e-3)
    assert returns[0][0] != returns[0][1]  # two starts, two returns; a rerun repeats them
    assert [r["returns"] for r in run(tmp_path / "b")] == [r["returns"] for r in rows]
    png = (tmp_path / "a" / "mppi_pareto_pend.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert "pend realtime:" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        mppi_pareto.main([str(tmp_path / "pend"), "--configs", "nope"])

    # a later run adds its configurations to the CSV and replaces the ones it measures again
    configs = "paper,fast"
    merged = run(tmp_path / "a")
    assert sorted(r["config"] for r in merged) == ["fast", "p64x8x2", "paper", "realtime"]
    kept = {r["config"]: r for r in merged}
    assert kept["realtime"]["returns"] == rows[1]["returns"]
    assert kept["realtime"]["fraction_of_paper"] == (
        f"{float(rows[1]['return_mean']) / float(kept['paper']['return_mean']):.4f}")
    assert mppi_pareto.main([str(tmp_path / "pend"), "--episodes", "1", "--max-steps", "2",
                             "--configs", "fast", "--out", str(tmp_path / "a"), "--fresh"]) == 0
    with open(tmp_path / "a" / "mppi_pareto.csv", newline="") as f:
        assert [r["config"] for r in csv.DictReader(f)] == ["fast"]

    # --replot measures nothing and redraws the plot of the CSV's rows
    png_path = tmp_path / "a" / "mppi_pareto_pend.png"
    png_path.unlink()
    seeds.clear()
    assert mppi_pareto.main([str(tmp_path / "pend"), "--out", str(tmp_path / "a"), "--replot",
                             "--mark", "fast"]) == 0
    assert seeds == [] and png_path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(SystemExit):  # no rows of that checkpoint to draw
        mppi_pareto.main(["other", "--out", str(tmp_path / "a"), "--replot"])


def test_mppi_pareto_table_puts_each_checkpoint_in_its_column(tmp_path: Path, capsys) -> None:
    mppi_pareto = _load("mppi_pareto", "benchmarks")
    table = _load("mppi_pareto_table", "benchmarks")

    def row(name: str, config: str, ms: float, ret: float) -> dict[str, object]:
        return {"checkpoint": name, "config": config, "horizon": 12, "population": 64,
                "elites": 8, "iterations": 2, "noise_beta": 2.0, "keep_elites": 0.3,
                "policy_samples": 3, "ms_per_action_mean": ms, "return_mean": ret}

    paths = []
    for name, rows in {"a": [row("a", "paper", 900.0, 800.0), row("a", "cheap", 15.0, 760.0)],
                       "b": [row("b", "paper", 950.0, 500.0), row("b", "cheap", 17.0, 400.0),
                             row("b", "mid", 40.0, 480.0)]}.items():
        (tmp_path / name).mkdir()
        paths.append(tmp_path / name / "mppi_pareto.csv")
        mppi_pareto.write_rows(paths[-1], rows)
    assert table.main([str(p) for p in paths]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].endswith("| a | b |")
    assert [line.split(" | ")[0] for line in lines[2:]] == ["| paper", "| mid", "| cheap"]
    # a keeps 0.95 at 15 ms (bold); b keeps 0.80 (not); a has no "mid" row (empty cell)
    assert lines[4].endswith("| **15.0 ms, 760.0 (0.95)** | 17.0 ms, 400.0 (0.80) |")
    assert lines[3].endswith("|  | 40.0 ms, 480.0 (0.96) |")
    with pytest.raises(SystemExit):
        table.main([str(tmp_path / "none.csv")])


def test_mppi_pareto_times_the_checkpoints_own_actor_on_the_same_starts(tmp_path: Path) -> None:
    import csv

    import gymnasium as gym
    import torch

    from latentwrap import WorldModel, load_checkpoint, save_checkpoint
    from latentwrap.policy import Actor, Critic

    mppi_pareto = _load("mppi_pareto", "benchmarks")
    table = _load("mppi_pareto_table", "benchmarks")
    env = gym.make("Pendulum-v1")
    torch.manual_seed(0)
    model = WorldModel((3,), 1, latent_dim=8, hidden_dims=(16,))
    actor = Actor(8, 1, 16)
    tensors = {f"actor.{k}": v for k, v in actor.state_dict().items()}
    tensors |= {f"critic.{k}": v for k, v in Critic(8, 1, 16).state_dict().items()}
    for name, extra in (("ddpg", tensors), ("plain", {})):
        save_checkpoint(tmp_path / name, model, observation_space=env.observation_space,
                        action_space=env.action_space, env_id="Pendulum-v1", tensors=extra)
    # the actor's action is its tanh output rescaled to the env's bounds
    controller = mppi_pareto.build(load_checkpoint(tmp_path / "ddpg"), "actor")
    obs, _ = env.reset(seed=3)
    with torch.no_grad():
        z = torch.as_tensor(controller.encoder(obs)).unsqueeze(0)
        expected = 2.0 * actor(z)[0].numpy()  # Pendulum's bounds are [-2, 2]
    np.testing.assert_allclose(controller.act(obs), expected, atol=1e-5)
    out = tmp_path / "out"
    assert mppi_pareto.main([str(tmp_path / "ddpg"), "--episodes", "2", "--max-steps", "4",
                             "--configs", "actor,paper", "--out", str(out)]) == 0
    with open(out / "mppi_pareto.csv", newline="") as f:
        rows = {r["config"]: r for r in csv.DictReader(f)}
    assert rows["actor"]["actions_timed"] == "8" and rows["actor"]["preset"] == ""
    assert rows["actor"]["fraction_of_paper"] == (
        f"{float(rows['actor']['return_mean']) / float(rows['paper']['return_mean']):.4f}")
    # the table puts the actor first, with no sizes: it plans nothing
    lines = table.markdown(table.read([out / "mppi_pareto.csv"])).splitlines()
    assert lines[2].startswith("| actor | - | - | - | - | - | ")
    # a checkpoint without an actor says so, rather than timing something else
    with pytest.raises(ValueError, match="'actor' needs a checkpoint with a DDPG actor"):
        mppi_pareto.build(load_checkpoint(tmp_path / "plain"), "actor")
