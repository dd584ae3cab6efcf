"""Shared by the experiments that study a run's last snapshot: arguments, loading, provenance.

    p = run_snapshot.parser(__doc__)
    p.add_argument("--episodes", type=int, default=3)
    args = p.parse_args()
    trainer = run_snapshot.load(args)  # prints the machine, revision and command

The trainer is rebuilt from public pieces: the run's ``config.json`` and its resume state
(``Trainer(cfg, resume=True)``), so nothing is written until a script trains or saves. Acting
(:func:`act`, :func:`returns`) is rebuilt from the trainer's agent or planner, exploration std
and action bounds, as its training loop and evaluation act.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))  # provenance
from provenance import describe

from pretrain.config import Config
from pretrain.trainer import Trainer


def parser(doc: str | None) -> argparse.ArgumentParser:
    """An argument parser with the run directory and ``--threads``."""
    p = argparse.ArgumentParser(description=doc,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", help="a run directory holding config.json and resume.safetensors")
    p.add_argument("--threads", type=int, default=1)
    return p


def restore(run: str | Path) -> Trainer:
    """The trainer of run directory ``run``, restored from its last resume state.

    Reads ``run/config.json`` (the run's own settings, as ``python -m pretrain`` wrote them) and
    resumes from ``run/resume.safetensors``.
    """
    saved = Path(run) / "config.json"
    if not saved.is_file():
        raise FileNotFoundError(f"no config.json in {run}: pass a run directory written by "
                                "python -m pretrain or benchmarks/learning.py")
    cfg = Config(**json.loads(saved.read_text()))
    cfg.out = str(run)
    return Trainer(cfg, resume=True, progress=False)


def load(args: argparse.Namespace) -> Trainer:
    """The run's trainer from its last resume state, after printing where the figures come from."""
    torch.set_num_threads(args.threads)
    trainer = restore(args.run)
    print(describe())
    print(f"command: python {' '.join(sys.argv)}")
    return trainer


def act(t: Trainer, obs: Any, *, explore: bool = False) -> np.ndarray:
    """The normalised action in ``[-1, 1]``: greedy as an evaluation acts, or (``explore``) with
    noise at the current std as training acts; the noise draws from the trainer's generator."""
    if t.planner is not None:
        action = t.planner.act(obs, deterministic=not explore)
        return 2.0 * (action - t.action_low) / (t.action_high - t.action_low) - 1.0
    x = torch.from_numpy(t.spec.flatten(obs)).to(t.device)
    std = t.std() if explore else 0.0
    return t.agent.act(x, std=std, generator=t.generator).cpu().numpy()


def to_env(t: Trainer, action: np.ndarray) -> np.ndarray:
    """``[-1, 1]`` to the env's own action bounds, as the trainer maps them."""
    return t.action_low + (action + 1.0) * 0.5 * (t.action_high - t.action_low)


def returns(t: Trainer, seeds: Sequence[int], *, explore: bool = False) -> list[float]:
    """The return of one evaluation-env episode from each seeded start, the snapshot frozen.

    Greedy, from the seeds of the trainer's next evaluation (``t.eval_seed(i)``), it is what
    ``t.evaluate_episodes`` returns; unlike that, it leaves the trainer's counters alone, so
    the same starts can be replayed.
    """
    out = []
    for seed in seeds:
        obs, _ = t.eval_env.reset(seed=int(seed))
        if t.planner is not None:
            t.planner.reset()
        total, done = 0.0, False
        while not done:
            action = act(t, obs, explore=explore).astype(np.float32)
            obs, reward, terminated, truncated, _ = t.eval_env.step(to_env(t, action))
            total += float(reward)
            done = bool(terminated or truncated)
        out.append(total)
    if t.planner is not None:
        t.planner.reset()
    return out


def next_eval_seeds(t: Trainer, episodes: int) -> list[int]:
    """The env seeds of the first ``episodes`` episodes of the trainer's next evaluation."""
    return [t.eval_seed(i) for i in range(episodes)]
