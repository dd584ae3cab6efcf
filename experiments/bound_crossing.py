"""How often the actor loss's smoothed actions fall past the action bound.

    python experiments/bound_crossing.py cartpole-swingup --episodes 2 --threads 1

The actor update scores ``a = pi(z) + clip(N(0, std^2), -std_clip, std_clip)``, clamped to
``[-1, 1]``. With a hard clamp, a sample past the bound in a dimension passes no gradient to that
dimension of ``pi(z)``; the straight-through clamp (the authors') passes it on. This script runs
``--episodes`` episodes of a DDPG checkpoint's actor in its own env (acting as training does: the
mean action plus noise at the checkpoint's std; ``--greedy`` acts with the mean), and over the
states visited draws ``--samples`` smoothed actions per state as the actor update draws them, at
the checkpoint's final std (the std schedule at its env step) and ``std_clip``. It prints the
fraction of those samples past the bound in any action dimension, per dimension, and the fraction
of states whose mean action lies within ``std_clip`` of the bound. The last line is
``fraction past the bound X``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))  # provenance
from provenance import describe

from latentwrap import load_checkpoint, make_env_from_checkpoint
from latentwrap.policy import load_policy
from pretrain.agent import linear_schedule


def final_std(ckpt) -> tuple[float, float]:
    """``(std, std_clip)`` of the checkpoint's last actor update, from its training config."""
    training = ckpt.config.get("training") or {}
    cfg = training.get("config") or {}
    missing = [k for k in ("std_init", "std_final", "std_duration", "std_clip") if k not in cfg]
    if missing or "env_steps" not in training:
        raise ValueError(f"the checkpoint's training record lacks {missing or ['env_steps']}; "
                         "pass --std and --std-clip")
    std = linear_schedule(cfg["std_init"], cfg["std_final"], cfg["std_duration"],
                          int(training["env_steps"]))
    return float(std), float(cfg["std_clip"])


@torch.no_grad()
def visited_means(ckpt, actor: torch.nn.Module, episodes: int, seed: int, std: float,
                  greedy: bool) -> torch.Tensor:
    """The actor's mean action ``pi(z)`` at every state the episodes visit, ``(N, action_dim)``."""
    env = make_env_from_checkpoint(ckpt)
    spec = ckpt.observation_spec
    low, high = ckpt.action_low, ckpt.action_high
    generator = torch.Generator().manual_seed(seed)
    means = []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed * 1000 + episode)
        done = False
        while not done:
            z = ckpt.model.encode(torch.from_numpy(spec.flatten(obs)).unsqueeze(0))
            mean = actor(z)[0]
            means.append(mean)
            action = mean
            if not greedy:  # as training acts: Gaussian noise at the std, clamped
                noise = torch.randn(mean.shape, generator=generator)
                action = (mean + std * noise).clamp(-1.0, 1.0)
            a = action.numpy().astype(np.float32)
            obs, _, terminated, truncated, _ = env.step(low + (a + 1.0) * 0.5 * (high - low))
            done = bool(terminated or truncated)
    env.close()
    return torch.stack(means)


def past_the_bound(means: torch.Tensor, std: float, std_clip: float, samples: int,
                   seed: int) -> torch.Tensor:
    """Per state, sample and dimension: whether ``mean + clip(std * N, +-std_clip)`` is past
    ``[-1, 1]``; shape ``(samples, N, action_dim)``."""
    generator = torch.Generator().manual_seed(seed + 1)
    noise = torch.randn((samples, *means.shape), generator=generator) * std
    sample = means + noise.clamp(-std_clip, std_clip)
    return sample.abs() > 1.0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("ckpt", help="a checkpoint directory (or file) trained with --mode ddpg")
    p.add_argument("--episodes", type=int, default=2)
    p.add_argument("--samples", type=int, default=64, help="smoothed actions drawn per state")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--std", type=float, default=None,
                   help="smoothing std (default: the checkpoint's final std)")
    p.add_argument("--std-clip", type=float, default=None,
                   help="noise clip (default: the checkpoint's std_clip)")
    p.add_argument("--greedy", action="store_true", help="act with the mean action")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args()
    if args.episodes <= 0 or args.samples <= 0:
        p.error(f"--episodes and --samples must be positive, got {args.episodes}, {args.samples}")

    torch.set_num_threads(args.threads)
    print(describe())
    print(f"command: python {' '.join(sys.argv)}")
    ckpt = load_checkpoint(args.ckpt)
    actor, _ = load_policy(ckpt)
    std, std_clip = args.std, args.std_clip
    if std is None or std_clip is None:
        ckpt_std, ckpt_clip = final_std(ckpt)
        std = ckpt_std if std is None else std
        std_clip = ckpt_clip if std_clip is None else std_clip
    env_steps = (ckpt.config.get("training") or {}).get("env_steps")
    acting = "greedily" if args.greedy else "with noise at that std"
    print(f"checkpoint: {args.ckpt} ({ckpt.config['env']['id']}, {env_steps} env steps), "
          f"std {std:.4f}, std_clip {std_clip}, acting {acting}")

    means = visited_means(ckpt, actor, args.episodes, args.seed, std, args.greedy)
    past = past_the_bound(means, std, std_clip, args.samples, args.seed)
    near = ((1.0 - means.abs()) < std_clip).any(dim=-1)
    per_dim = past.float().mean(dim=(0, 1))
    print(f"states: {means.shape[0]} over {args.episodes} episodes, {args.samples} samples each")
    print(f"states with a mean action within std_clip of the bound: {near.float().mean():.4f}")
    print("fraction past the bound per dimension: "
          + ", ".join(f"{v:.4f}" for v in per_dim.tolist()))
    print(f"fraction past the bound {past.any(dim=-1).float().mean():.4f}")


if __name__ == "__main__":
    main()
