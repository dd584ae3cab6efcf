"""Pixel pipeline speed: rendering rate of make_pixel_env, and updates/s of the pixel update
(consistency + inverse dynamics + DDPG, random-shift augmented) on stacked 64x64 frames.

    python benchmarks/pixel_throughput.py                      # 64 and 84 px, batch 256
    MUJOCO_GL=osmesa python benchmarks/pixel_throughput.py --frames 50 --updates 3

Renders ``--frames`` env steps per size (each step renders one frame), then fills a
``ReplayBuffer(frame_stack=3, obs_dtype=uint8)`` with random 64x64 frames (their content does
not change the cost) and times ``Agent.update`` on its batches. The last line printed is
``updates/s X``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from provenance import describe

from latentwrap.envs.pixels import gl_backend, make_pixel_env
from pretrain.agent import Agent
from pretrain.data.augment import random_shift
from pretrain.data.buffer import ReplayBuffer


def render_rate(env_id: str, size: int, frames: int) -> float:
    """Env steps per second of a pixel env, one rendered frame each (after one warm-up)."""
    env = make_pixel_env(env_id, size=size, frame_stack=3)
    try:
        env.reset(seed=0)
        env.step(env.action_space.sample())  # first render compiles shaders, uploads textures
        start = time.perf_counter()
        for _ in range(frames):
            _, _, terminated, truncated, _ = env.step(env.action_space.sample())
            if terminated or truncated:
                env.reset()
        return frames / (time.perf_counter() - start)
    finally:
        env.close()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--env", default="dm_control/cartpole-swingup-v0")
    p.add_argument("--sizes", type=int, nargs="*", default=[64, 84],
                   help="render sizes to time (none: skip rendering)")
    p.add_argument("--frames", type=int, default=200, help="rendered steps per size")
    p.add_argument("--size", type=int, default=64, help="frame size of the update")
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--horizon", type=int, default=5)
    p.add_argument("--updates", type=int, default=10, help="timed updates (0: skip updates)")
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--bf16", action="store_true")
    args = p.parse_args()
    torch.set_num_threads(args.threads)

    print(describe())

    # Rendering.
    for size in args.sizes:
        rate = render_rate(args.env, size, args.frames)
        print(f"render {args.env} {size}x{size} backend {gl_backend()}: {rate:.1f} frames/s")

    # Updates.
    if args.updates < 1:
        return
    torch.manual_seed(0)
    frame_shape = (3, args.size, args.size)
    obs_shape = (9, args.size, args.size)
    agent = Agent(obs_shape=obs_shape, action_dim=1, horizon=args.horizon,
                  inverse_dynamics=True, augment=random_shift, policy=True, bf16=args.bf16)
    buffer = ReplayBuffer(frame_shape, 1, obs_dtype=torch.uint8, horizon=args.horizon,
                          frame_stack=3, capacity=2_000)
    rng = np.random.default_rng(0)
    for _ in range(4):  # 4 episodes of 250 steps
        buffer.start_episode(rng.integers(0, 256, frame_shape, dtype=np.uint8))
        for t in range(250):
            buffer.add(rng.uniform(-1, 1, 1), float(rng.random()),
                       rng.integers(0, 256, frame_shape, dtype=np.uint8), False, t == 249)
    gen = torch.Generator().manual_seed(0)
    for _ in range(args.warmup):
        agent.update(buffer.sample(args.batch, gen), std=0.5, generator=gen)
    sample_s, augment_s, update_s = [], [], []
    for _ in range(args.updates):
        start = time.perf_counter()
        batch = buffer.sample(args.batch, gen)
        sampled = time.perf_counter()
        random_shift(batch.obs, gen)  # timed alone; update() augments again
        augmented = time.perf_counter()
        agent.update(batch, std=0.5, generator=gen)
        sample_s.append(sampled - start)
        augment_s.append(augmented - sampled)
        update_s.append(time.perf_counter() - augmented + (sampled - start))
    print(f"update obs {obs_shape} uint8, batch {args.batch}, H {args.horizon}, inverse "
          f"dynamics, policy, random_shift(pad=4), bf16 {args.bf16}")
    print(f"median ms: sample {np.median(sample_s) * 1e3:.0f}, random_shift of the window "
          f"{np.median(augment_s) * 1e3:.0f}, sample + update {np.median(update_s) * 1e3:.0f}")
    print(f"updates/s {1 / float(np.median(update_s)):.3f}")


if __name__ == "__main__":
    main()
