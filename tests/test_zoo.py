"""The latent zoo: names load from anywhere and from an installed wheel, paths win over names,
unknown names and damaged files say what to do, and the cards follow from the committed files."""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest

from latentwrap import (
    CheckpointError,
    LatentObservationVectorWrapper,
    LatentObservationWrapper,
    MPPIController,
    WorldModel,
    load_checkpoint,
    make_env_from_checkpoint,
    save_checkpoint,
)
from latentwrap.checkpoint import zoo

ROOT = Path(__file__).resolve().parents[1]
NAMES = zoo.names()


@pytest.fixture
def copied_zoo(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A copy of the installed zoo that a test may damage."""
    copy = tmp_path / "latents"
    shutil.copytree(zoo.ZOO_DIR, copy)
    monkeypatch.setattr(zoo, "ZOO_DIR", copy)
    zoo._index.cache_clear()
    zoo._sha256.cache_clear()
    yield copy
    zoo._index.cache_clear()
    zoo._sha256.cache_clear()


def test_the_zoo_is_not_empty_and_its_files_are_small() -> None:
    assert {"cartpole-swingup", "reacher-easy"} <= set(NAMES)
    sizes = [(zoo.ZOO_DIR / zoo.entry(n)["file"]).stat().st_size for n in NAMES]
    assert max(sizes) <= 5_000_000
    # every install carries the zoo: about 4 MB a DDPG latent, 2.5 MB a planning one
    assert sum(sizes) <= 80_000_000


@pytest.mark.parametrize("name", NAMES)
def test_every_name_loads_from_any_directory(name: str, tmp_path: Path,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    ckpt = load_checkpoint(name)
    record = zoo.entry(name)
    assert ckpt.path == zoo.ZOO_DIR / record["file"]
    assert ckpt.config["env"]["id"] == record["env_id"]
    assert ckpt.config["training"]["env_steps"] == record["env_steps"]
    assert hashlib.sha256(ckpt.path.read_bytes()).hexdigest() == record["sha256"]


def test_a_name_works_wherever_a_checkpoint_is_accepted(tmp_path: Path,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    name = "cartpole-swingup"
    env = make_env_from_checkpoint(name)
    z, _ = LatentObservationWrapper(env, name).reset(seed=0)
    assert z.shape == (50,) and np.isfinite(z).all()
    vec = gym.vector.SyncVectorEnv([lambda: make_env_from_checkpoint(name)] * 2)
    zs, _ = LatentObservationVectorWrapper(vec, name).reset(seed=0)
    assert zs.shape == (2, 50)
    np.testing.assert_allclose(zs[0], z, atol=1e-5)
    obs, _ = make_env_from_checkpoint(name).reset(seed=0)
    planner = MPPIController(name, horizon=2, population=8, elites=2, iterations=1, seed=0)
    assert planner.act(obs).shape == env.action_space.shape
    if importlib.util.find_spec("stable_baselines3") is not None:
        from latentwrap import latent_policy_kwargs

        assert latent_policy_kwargs(name)["features_extractor_kwargs"]


def test_an_existing_path_wins_over_a_name(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    env = gym.make("Pendulum-v1")
    model = WorldModel((3,), 1, latent_dim=8, hidden_dims=(16,))
    save_checkpoint(tmp_path / "cartpole-swingup", model, observation_space=env.observation_space,
                    action_space=env.action_space, env_id="Pendulum-v1")
    monkeypatch.chdir(tmp_path)
    assert load_checkpoint("cartpole-swingup").config["env"]["id"] == "Pendulum-v1"


def test_an_unknown_name_lists_the_names_and_the_closest() -> None:
    with pytest.raises(zoo.UnknownLatentError) as info:
        load_checkpoint("cartpole-swingpu")
    message = str(info.value)
    assert "did you mean 'cartpole-swingup'" in message
    assert all(n in message for n in NAMES)
    assert isinstance(info.value, FileNotFoundError)  # what a missing path raised before


def test_a_missing_path_is_still_a_missing_path(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="no checkpoint at"):
        load_checkpoint(tmp_path / "nothing-here")


def test_a_damaged_zoo_file_names_the_file_and_the_fix(copied_zoo: Path) -> None:
    file = copied_zoo / zoo.entry("reacher-easy")["file"]
    data = bytearray(file.read_bytes())
    data[-100] ^= 0xFF  # one flipped byte inside a tensor: loads fine, but wrong
    file.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match=r"damaged.*reinstall") as info:
        load_checkpoint("reacher-easy")
    assert str(file) in str(info.value)


def test_a_missing_zoo_file_or_index_names_the_file_and_the_fix(copied_zoo: Path) -> None:
    file = copied_zoo / zoo.entry("reacher-easy")["file"]
    file.unlink()
    with pytest.raises(CheckpointError, match=r"missing.*reinstall") as info:
        load_checkpoint("reacher-easy")
    assert str(file) in str(info.value)
    (copied_zoo / "index.json").write_text("{not json")
    zoo._index.cache_clear()
    with pytest.raises(CheckpointError, match=r"index.*damaged.*reinstall"):
        zoo.names()


def test_the_command_prints_one_row_per_name() -> None:
    out = subprocess.run([sys.executable, "-m", "latentwrap", "zoo"], capture_output=True,
                         text=True, check=True, cwd=ROOT).stdout
    rows = [line for line in out.splitlines() if line.startswith("| ") and "`" in line]
    assert [r.split(" | ")[0][2:] for r in rows] == NAMES
    for row, name in zip(rows, NAMES, strict=True):
        assert f"{zoo.entry(name)['env_steps']:,}" in row
        # the kind column says what the latent is for, as the index records how it was trained
        assert row.split(" | ")[1] == zoo.KINDS[zoo.kind(name)]
        cells = row.rstrip(" |").split(" | ")
        if zoo.kind(name) == "dynamics":  # no actor: no SAC comparison, a planning card
            assert cells[-2] == "-" and cells[-1].endswith(" / -")
            card = (ROOT / "docs" / "zoo" / f"{name}.md").read_text()
            assert "## Planning on the same starts" in card
            continue
        # the seeds column counts the pretraining seeds run and the SAC runs a side
        record = zoo.entry(name)
        assert cells[-1].startswith(f"{len(record['seeds_run'])}")
        assert cells[-1].endswith(f" / {record['sac_runs'][0]}+{record['sac_runs'][1]}")
        # the verdict column says what the card's own sentence says (the verdict itself is
        # checked against the runs in tests/test_zoo_stats.py)
        word = cells[-2].split(",")[0].split(";")[0]
        card = (ROOT / "docs" / "zoo" / f"{name}.md").read_text()
        assert f"SAC on this latent {SENTENCES[word]} SAC on raw states" in card


SENTENCES = {"better": "does better than", "worse": "does worse than",
             "not separable": "cannot be told apart from"}


def test_the_wheel_ships_the_zoo_and_every_name_loads_outside_the_checkout(
        tmp_path: Path) -> None:
    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                    "-q", "-w", str(wheels), str(ROOT)], check=True, capture_output=True)
    wheel = next(wheels.glob("latentwrap-*.whl"))
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target",
                    str(site), str(wheel)], check=True, capture_output=True)
    assert not (site / "checkpoints").exists()
    script = (
        "import latentwrap, sys\n"
        "from latentwrap import load_checkpoint, zoo\n"
        f"assert latentwrap.__file__.startswith({str(site)!r}), latentwrap.__file__\n"
        "for name in zoo.names():\n"
        "    ckpt = load_checkpoint(name)\n"
        "    assert str(ckpt.path).startswith(sys.argv[1])\n"
        "    print(name, ckpt.config['env']['id'])\n"
    )
    work = tmp_path / "elsewhere"
    work.mkdir()
    out = subprocess.run([sys.executable, "-c", script, str(site)], capture_output=True,
                         text=True, cwd=work, env={**_env(), "PYTHONPATH": str(site)})
    assert out.returncode == 0, out.stderr
    assert [line.split()[0] for line in out.stdout.splitlines()] == NAMES


def _env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}


def _cards_module():
    if str(ROOT / "benchmarks") not in sys.path:  # the scripts import each other by name
        sys.path.insert(0, str(ROOT / "benchmarks"))
    spec = importlib.util.spec_from_file_location("zoo_cards", ROOT / "benchmarks" / "zoo_cards.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_cards_follow_from_the_committed_files(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    cards = _cards_module()
    committed_plots = sorted(cards.PARETO.glob("*/mppi_pareto_*.png"))
    before = [p.stat().st_mtime_ns for p in committed_plots]
    index = cards.cards(docs=tmp_path, readme=None, plots=tmp_path / "mppi_pareto")
    recorded = json.loads((zoo.ZOO_DIR / "index.json").read_text())["latents"]
    for name in NAMES:
        assert (tmp_path / "zoo" / f"{name}.md").read_text() == (
            ROOT / "docs" / "zoo" / f"{name}.md").read_text()
        assert (tmp_path / "zoo" / f"{name}.png").stat().st_size > 10_000
        assert index["latents"][name] == recorded[name]
    assert (tmp_path / "zoo" / cards.PROFILE).stat().st_size > 10_000
    docs = (ROOT / "docs" / "zoo.md").read_text() + (ROOT / "README.md").read_text()
    for name in NAMES:
        assert f"[{name}](" in docs
    # the statements over every task, with their intervals, are the committed ones
    judged = cards.judged(index)
    zoo_md = (ROOT / "docs" / "zoo.md").read_text()
    assert cards.judged_section(judged, index) in zoo_md
    assert cards.wrap(cards.aggregate_line(judged)) in zoo_md
    readme = (ROOT / "README.md").read_text()
    assert cards.wrap(cards.aggregate_line(judged)) in readme
    assert cards.wrap(cards.judged_readme(judged)) in readme
    assert cards.judged_results(judged) in (ROOT / "docs" / "results.md").read_text()
    # every Pareto plot is redrawn from its CSV, into the folder given, not the repository's
    tables = sorted(cards.PARETO.glob("*/mppi_pareto.csv"))
    assert len(tables) == len(committed_plots) > 0
    for table in tables:
        name = table.parent.name
        assert (tmp_path / "mppi_pareto" / name / f"mppi_pareto_{name}.png").stat().st_size > 10_000
    assert [p.stat().st_mtime_ns for p in committed_plots] == before
    # the DDPG latents' plans in docs/planning.md are the table their CSVs make
    import planning_cards

    planning = (ROOT / "docs" / "planning.md").read_text()
    block = planning.split("<!-- ddpg-plans -->\n", 1)[1].split("\n<!-- /ddpg-plans -->", 1)[0]
    names = planning_cards.ddpg_measured()
    assert names == ["cartpole-swingup", "cheetah-run", "quadruped-walk", "reacher-easy",
                     "walker-walk"]
    assert block == planning_cards.ddpg_plans_table(names)
    seeds = planning.split("<!-- planning-seeds -->\n", 1)[1].split("\n<!-- /planning-seeds -->")[0]
    assert seeds == planning_cards.seeds_table(
        [n for n, e in recorded.items() if e.get("mode") == "dynamics"], recorded)


def _sac_run(directory: Path, variant: str, seed: int, returns: list[float],
             finished: bool = True) -> None:
    """One ``sac_comparison.py`` run's file pair, as ``zoo_measure.py --what sac`` lays it out."""
    directory.mkdir(parents=True, exist_ok=True)
    stem = directory / f"{variant}-seed{seed}"
    steps = [5000 * (i + 1) for i in range(len(returns))]
    stem.with_suffix(".csv").write_text("variant,seed,env_step,eval_return\n" + "".join(
        f"{variant},{seed},{s},{r}\n" for s, r in zip(steps, returns, strict=True)))
    meta = {"env_steps": steps[-1], "eval_every": 5000, "eval_episodes": 10,
            "git_revision": f"rev{seed}", "machine": "cpu",
            "checkpoint": {"env_steps": 100_000, "eval_return": 500.04},
            "runs": [{"variant": variant, "seed": seed, "final_eval_return": returns[-1],
                      "mean_eval_return": sum(returns) / len(returns)}]}
    if finished:
        meta["finished"] = "now"
    stem.with_suffix(".json").write_text(json.dumps(meta))


def test_the_sac_comparison_is_put_together_from_one_file_pair_per_run(tmp_path: Path) -> None:
    sac_results = _cards_module().sac_results
    runs = tmp_path / "task" / "sac"
    assert sac_results("task", {}, tmp_path) == (None, {})
    _sac_run(runs, "raw", 1, [100.0, 300.0])
    _sac_run(runs, "raw", 2, [200.0, 500.0])
    _sac_run(runs, "latent", 1, [600.0, 900.0], finished=False)  # in flight: left out
    facts, curves = sac_results("task", {}, tmp_path)
    assert set(facts["summary"]) == {"raw"} and facts["seeds"] == [1, 2]
    assert facts["summary"]["raw"]["final_mean"] == 400.0
    assert facts["summary"]["raw"]["curve_mean"] == 275.0
    assert curves == {"raw": {5000: [100.0, 200.0], 10000: [300.0, 500.0]}}
    _sac_run(runs, "latent", 1, [600.0, 900.0])
    _sac_run(runs, "latent", 2, [700.0, 700.0])
    facts, curves = sac_results("task", {}, tmp_path)
    assert facts["summary"]["latent"]["final_mean"] == 800.0
    assert facts["summary"]["latent"]["seeds"] == facts["summary"]["raw"]["seeds"] == 2
    assert facts["git_revision"] == "rev1, rev2"
    assert curves["latent"][10000] == [900.0, 700.0]
    # the same runs beside an entry whose checkpoint is another one: its latent runs are stale
    replaced = {"env_steps": 100_000, "eval_return": 612.3}
    facts, curves = sac_results("task", replaced, tmp_path)
    assert set(facts["summary"]) == set(curves) == {"raw"}
    facts, _ = sac_results("task", {"env_steps": 100_000, "eval_return": 500.0}, tmp_path)
    assert set(facts["summary"]) == {"raw", "latent"}


def test_a_paired_comparison_keeps_the_seeds_finished_on_both_inputs(tmp_path: Path) -> None:
    sac_results = _cards_module().sac_results
    runs = tmp_path / "task" / "sac"
    for seed, (raw, latent) in enumerate([(100.0, 600.0), (200.0, 700.0)], start=1):
        _sac_run(runs, "raw", seed, [raw])
        _sac_run(runs, "latent", seed, [latent])
    _sac_run(runs, "raw", 3, [900.0])  # its latent twin has not finished
    _sac_run(runs, "latent", 4, [0.0])
    _sac_run(runs, "raw", 4, [50.0], finished=False)
    facts, curves = sac_results("task", {}, tmp_path, paired=True)
    assert facts["seeds"] == [1, 2] and facts["waiting"] == [("raw", 3), ("latent", 4)]
    assert facts["summary"]["raw"]["final_mean"] == 150.0
    assert facts["summary"]["latent"]["final_mean"] == 650.0
    assert curves == {"raw": {5000: [100.0, 200.0]}, "latent": {5000: [600.0, 700.0]}}
    # unpaired, every finished run counts
    facts, _ = sac_results("task", {}, tmp_path)
    assert facts["seeds"] == [1, 2, 3, 4] and facts["summary"]["raw"]["seeds"] == 3
    # with no seed finished on both inputs there is no comparison yet
    for stem in ("raw-seed1", "raw-seed2"):
        (runs / f"{stem}.json").unlink()
    assert sac_results("task", {}, tmp_path, paired=True) == (None, {})


def _measure_module(monkeypatch: pytest.MonkeyPatch):
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    spec = importlib.util.spec_from_file_location("zoo_measure",
                                                  ROOT / "benchmarks" / "zoo_measure.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_latent_run_on_a_replaced_checkpoint_is_made_again(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    finished_for = _measure_module(monkeypatch).finished_for
    _sac_run(tmp_path, "raw", 1, [100.0, 300.0])
    _sac_run(tmp_path, "latent", 1, [600.0, 900.0])  # made on eval return 500.04
    _sac_run(tmp_path, "latent", 2, [600.0, 900.0], finished=False)
    made_on = SimpleNamespace(config={"training": {"env_steps": 100_000, "eval_return": 500.0}})
    replaced = SimpleNamespace(config={"training": {"env_steps": 100_000, "eval_return": 612.3}})
    assert finished_for(tmp_path / "latent-seed1.json", "latent", made_on)
    assert not finished_for(tmp_path / "latent-seed1.json", "latent", replaced)
    assert finished_for(tmp_path / "raw-seed1.json", "raw", replaced)  # raw runs stand
    assert not finished_for(tmp_path / "latent-seed2.json", "latent", made_on)  # unfinished
    assert not finished_for(tmp_path / "raw-seed2.json", "raw", made_on)  # never made


def test_raw_runs_are_copied_from_an_earlier_result_with_its_provenance(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    measure = _measure_module(monkeypatch)
    earlier = tmp_path / "earlier.json"  # one sac_comparison.py result holding four runs
    runs = [{"variant": v, "seed": s, "wall_time_s": 1.0, "final_eval_return": 100.0 * s + f,
             "mean_eval_return": 50.0 * s + f}
            for s in (1, 2) for v, f in (("raw", 0), ("latent", 7))]
    earlier.write_text(json.dumps({
        "command": "python benchmarks/sac_comparison.py --seeds 1 2", "git_revision": "old",
        "machine": "other cpu", "env_steps": 10000, "eval_every": 5000, "eval_episodes": 10,
        "checkpoint": {"env_steps": 38472, "eval_return": 203.1}, "runs": runs,
        "finished": "then"}))
    earlier.with_suffix(".csv").write_text("variant,seed,env_step,eval_return\n" + "".join(
        f"{r['variant']},{r['seed']},{step},{r['final_eval_return'] - 10_000 // step}\n"
        for r in runs for step in (5000, 10000)))
    out = tmp_path / "task" / "sac"
    for seed in (1, 2):
        assert measure.copy_sac_run(earlier, "raw", seed, out / f"raw-seed{seed}")
    assert not measure.copy_sac_run(earlier, "raw", 3, out / "raw-seed3")  # not in the result
    assert not (out / "raw-seed3.json").exists()
    with pytest.raises(ValueError, match="a latent run belongs to its checkpoint"):
        measure.copy_sac_run(earlier, "latent", 1, out / "latent-seed1")
    assert (out / "raw-seed2.csv").read_text().splitlines()[1:] == ["raw,2,5000,198.0",
                                                                    "raw,2,10000,199.0"]
    facts, curves = _cards_module().sac_results(
        "task", {"env_steps": 100_000, "eval_return": 500.0}, tmp_path)
    assert facts["summary"]["raw"]["final_mean"] == 150.0 and set(curves) == {"raw"}
    assert facts["machine"] == "other cpu"
    [(source, copied)] = facts["copied"].items()
    assert source.endswith("earlier.json") and copied["seeds"] == [1, 2]
    assert copied["git_revision"] == "old" and "--seeds 1 2" in copied["command"]


def test_kinds_split_the_names_and_an_unknown_kind_is_refused() -> None:
    by_kind = {k: zoo.names(k) for k in zoo.KINDS}
    assert sorted(sum(by_kind.values(), [])) == NAMES
    assert all(zoo.entry(n).get("mode", "ddpg") == k for k, ns in by_kind.items() for n in ns)
    with pytest.raises(ValueError, match=r"kind must be one of \['ddpg', 'dynamics'\]"):
        zoo.names("ppo")
