"""Does a checkpoint stored in bf16 act like its float32 original?

Runs the DDPG actor of two checkpoints (e.g. a float32 one and its ``Checkpoint.save(...,
storage_dtype="bfloat16")`` copy) on the same seeded episode starts, acting with the mean
action on latents, and prints each episode's return side by side.

    python experiments/checkpoint_precision.py FP32_CKPT BF16_CKPT --episodes 5 --threads 1
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from provenance import describe  # noqa: E402

from latentwrap import LatentObservationWrapper, load_checkpoint, make_env_from_checkpoint  # noqa: E402
from latentwrap.policy import load_policy  # noqa: E402


def episode_return(ckpt_path: str, seed: int) -> float:
    """The return of one greedy episode of the checkpoint's actor from ``reset(seed=seed)``."""
    ckpt = load_checkpoint(ckpt_path)
    actor, _ = load_policy(ckpt)
    env = LatentObservationWrapper(make_env_from_checkpoint(ckpt), ckpt, device="cpu")
    low, high = ckpt.action_low, ckpt.action_high
    z, _ = env.reset(seed=seed)
    total, done = 0.0, False
    while not done:
        with torch.no_grad():
            a = actor(torch.as_tensor(z).unsqueeze(0))[0].numpy()
        z, reward, terminated, truncated, _ = env.step(low + (a + 1.0) * 0.5 * (high - low))
        total += float(reward)
        done = terminated or truncated
    env.close()
    return total


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoints", nargs=2, help="two checkpoints of the same run")
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0, help="first episode's reset seed")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    print("command: python " + " ".join(sys.argv))
    print(describe())
    a, b = args.checkpoints
    print(f"{'seed':>6} {'A':>10} {'B':>10}   A: {a}   B: {b}")
    rows = []
    for seed in range(args.seed, args.seed + args.episodes):
        rows.append((episode_return(a, seed), episode_return(b, seed)))
        print(f"{seed:>6} {rows[-1][0]:>10.1f} {rows[-1][1]:>10.1f}")
    ra, rb = np.array(rows).T
    print(f"mean {ra.mean():.1f} {rb.mean():.1f}; largest gap {np.abs(ra - rb).max():.1f}")


if __name__ == "__main__":
    main()
