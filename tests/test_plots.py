"""examples/plots.py: learning curves from eval CSVs and the open-loop prediction figure."""

from __future__ import annotations

import csv
import importlib.util
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from conftest import save_for_env
from latentwrap import make_env

torch.set_num_threads(1)

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("plots", ROOT / "examples" / "plots.py")
plots = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(plots)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def assert_png(path: Path) -> None:
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC and len(data) > 10_000


def write_csv(path: Path, rows: list[dict]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return path


def fake_learning_runs(root: Path) -> Path:
    """Two ddpg seeds of one task (one with a config.json, one labelled by its path only) and a
    dynamics seed evaluated at other steps, as benchmarks/learning.py lays them out."""
    for seed, offset in ((1, 0.0), (2, 50.0)):
        rows = [{"env_step": s, "eval_return": 10.0 * s / 1000 + offset, "episodes": 1,
                 "wall_time_s": 1.0} for s in (1000, 2000, 3000, 4000)]
        write_csv(root / "cartpole-swingup" / f"ddpg-seed{seed}" / "eval.csv", rows)
    (root / "cartpole-swingup" / "ddpg-seed1" / "config.json").write_text(json.dumps(
        {"env": "dm_control/cartpole-swingup-v0", "mode": "ddpg", "seed": 1, "pixels": False}))
    write_csv(root / "cartpole-swingup" / "dynamics-seed1" / "eval.csv",
              [{"env_step": s, "eval_return": s / 100} for s in (1500, 3500)])
    return root


def test_curves_average_seeds_by_task_and_mode(tmp_path) -> None:
    runs = plots.load_runs([fake_learning_runs(tmp_path / "learning")])
    assert set(runs) == {"cartpole-swingup"}
    assert set(runs["cartpole-swingup"]) == {"ddpg", "dynamics"}
    steps, mean, std = plots.mean_band(runs["cartpole-swingup"]["ddpg"])
    np.testing.assert_array_equal(steps, [1000, 2000, 3000, 4000])
    np.testing.assert_allclose(mean, steps / 100 + 25.0)
    np.testing.assert_allclose(std, 25.0)


def test_variants_of_a_task_are_drawn_apart_not_merged_by_seed(tmp_path) -> None:
    root = fake_learning_runs(tmp_path / "learning")
    rows = [{"env_step": s, "eval_return": 999.0} for s in (1000, 2000)]
    write_csv(root / "cartpole-swingup" / "ddpg-bf16-seed1" / "eval.csv", rows)
    (root / "cartpole-swingup" / "ddpg-bf16-seed1" / "config.json").write_text(json.dumps(
        {"env": "dm_control/cartpole-swingup-v0", "mode": "ddpg", "seed": 1, "bf16": True}))
    runs = plots.load_runs([root])["cartpole-swingup"]
    assert set(runs) == {"ddpg", "ddpg-bf16", "dynamics"}
    assert set(runs["ddpg"]) == {"1", "2"} and runs["ddpg"]["1"][0, 1] == 10.0  # not the 999
    np.testing.assert_array_equal(runs["ddpg-bf16"]["1"][:, 1], [999.0, 999.0])


def test_mean_band_interpolates_onto_the_common_range() -> None:
    seeds = {"1": np.array([[0.0, 0.0], [10.0, 10.0]]), "2": np.array([[5.0, 0.0], [15.0, 0.0]])}
    steps, mean, _ = plots.mean_band(seeds)
    np.testing.assert_array_equal(steps, [5.0, 10.0])
    np.testing.assert_allclose(mean, [2.5, 5.0])


def test_curves_png_from_eval_csvs_and_a_comparison_csv(tmp_path) -> None:
    root = fake_learning_runs(tmp_path / "learning")
    comparison = write_csv(tmp_path / "sac_comparison" / "walker-run.csv", [
        {"variant": v, "seed": s, "env_step": t, "eval_return": t / 10 + s}
        for v in ("raw", "latent") for s in (1, 2) for t in (500, 1000)])
    out = tmp_path / "fig" / "curves.png"
    assert plots.main(["curves", str(root), str(comparison), "--out", str(out)]) == 0
    assert_png(out)
    assert set(plots.load_runs([comparison])["walker-run"]) == {"raw", "latent"}


def test_curves_errors(tmp_path) -> None:
    bad = write_csv(tmp_path / "bad.csv", [{"step": 1, "return": 2}])
    with pytest.raises(ValueError, match="expected env_step and eval_return"):
        plots.load_runs([bad])
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="no eval.csv under"):
        plots.find_csvs([tmp_path / "empty"])
    with pytest.raises(FileNotFoundError, match="no such file or directory"):
        plots.find_csvs([tmp_path / "missing.csv"])
    with pytest.raises(ValueError, match="policy must be random, ddpg, mppi"):
        plots.make_policy("greedy", None, gym.make("Pendulum-v1"), 0)


def test_openloop_png_on_a_box_env(tmp_path) -> None:
    ckpt, _ = save_for_env(tmp_path / "ckpt", gym.make("Pendulum-v1"), env_id="Pendulum-v1")
    result = plots.open_loop(ckpt.parent, steps=150, seed=0)
    assert result["predicted"].shape == result["target"].shape == (150, 8)
    assert result["reward"].shape == result["predicted_reward"].shape == (150,)
    assert np.all(np.abs(result["cosine"]) <= 1 + 1e-5)
    out = tmp_path / "openloop.png"
    assert plots.main(["openloop", "--ckpt", str(ckpt.parent), "--steps", "150",
                       "--out", str(out)]) == 0
    assert_png(out)


def test_openloop_on_a_dm_control_dict_env_stops_at_the_episode_end(tmp_path, capsys) -> None:
    env = make_env("dm_control/cartpole-swingup-v0", action_repeat=8)  # 125-step episodes
    ckpt, model = save_for_env(tmp_path / "dmc", env, env_id="dm_control/cartpole-swingup-v0",
                               action_repeat=8)
    result = plots.open_loop(ckpt, steps=150, encoder="online")
    assert result["predicted"].shape == (125, 8)
    assert "ended after 125 agent steps" in capsys.readouterr().err
    out = plots.plot_open_loop(ckpt, tmp_path / "dmc.png", steps=20, dims=3)
    assert_png(out)
