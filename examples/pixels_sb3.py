"""SB3 SAC on latents of pixels: pretrain a pixel checkpoint, then train SAC on its latents.

    python examples/pixels_sb3.py                        # cartpole-swingup from 64x64 frames:
                                                         # 100k pretraining + 50k SAC steps (a
                                                         # day on a CPU; use a GPU)
    python examples/pixels_sb3.py --ckpt runs/cartpole-pixels
    python examples/pixels_sb3.py --quick                # tiny run that checks the plumbing

The checkpoint's CNN encoder turns each observation (3 stacked RGB frames, channels first,
uint8) into a latent vector, so SAC trains an ``MlpPolicy`` on ``Box(-inf, inf, (latent_dim,))``
observations: its replay buffer holds latents, not images. The env is rebuilt from the
checkpoint (same task, frame size, frame stack, camera and action repeat) by
``make_env_from_checkpoint`` and wrapped with ``LatentObservationWrapper``.
"""

from __future__ import annotations

import argparse
import time

import torch
from stable_baselines3 import SAC
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

from latentwrap import LatentObservationWrapper, load_checkpoint, make_env_from_checkpoint
from pretrain.config import Config
from pretrain.trainer import Trainer


def pretrain(args: argparse.Namespace) -> str:
    """Trains a pixel checkpoint into ``args.out`` and returns its directory."""
    if args.quick:
        # Rendering dominates (~30 ms a frame on a busy CPU, even at 32x32): action repeat 8
        # (125 renders an episode), 50 agent steps of updates, then one evaluation episode.
        cfg = Config(env=args.env, pixels=True, image_size=32, action_repeat=8, steps=400,
                     out=args.out, seed=args.seed, eval_every=400, eval_episodes=1,
                     seed_episodes=0, hidden_dim=32, latent_dim=16, batch_size=16, threads=1)
    else:
        cfg = Config(env=args.env, pixels=True, image_size=args.image_size, steps=args.steps,
                     out=args.out, seed=args.seed, eval_every=max(1, args.steps // 10),
                     eval_episodes=5)
    start = time.time()
    result = Trainer(cfg, progress=not args.quick).run()
    print(f"pretrained from pixels {result['env_step']} env steps in "
          f"{time.time() - start:.0f} s, TCRL eval return {result['eval_return']:.1f}; "
          f"checkpoint in {args.out}")
    return args.out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="dm_control/cartpole-swingup-v0",
                   help="DMC task to pretrain on (ignored with --ckpt)")
    p.add_argument("--steps", type=int, default=100_000, help="pretraining env steps")
    p.add_argument("--image-size", type=int, default=64)
    p.add_argument("--ckpt", help="reuse this pixel checkpoint instead of pretraining")
    p.add_argument("--out", default="runs/pixels_sb3", help="where to pretrain")
    p.add_argument("--sac-steps", type=int, default=50_000, help="SAC agent steps")
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--quick", action="store_true", help="tiny model and budget (tests, CI)")
    args = p.parse_args()
    if args.quick:
        torch.set_num_threads(1)
        args.sac_steps, args.eval_episodes = 120, 1

    ckpt = args.ckpt or pretrain(args)
    checkpoint = load_checkpoint(ckpt)
    if not checkpoint.model.pixels:
        p.error(f"{ckpt} is a state checkpoint; use examples/sb3_on_latents.py for it")
    pixels = checkpoint.config["pixels"]
    print(f"pixel checkpoint: {checkpoint.config['env']['id']}, {pixels['frame_stack']} frames "
          f"of {pixels['size']}x{pixels['size']}, action repeat {checkpoint.action_repeat}, "
          f"latent dim {checkpoint.model.latent_dim}")

    env = LatentObservationWrapper(make_env_from_checkpoint(checkpoint), checkpoint)
    print(f"raw observations {env.env.observation_space.shape} uint8 -> latents "
          f"{env.observation_space.shape}")
    sac_kwargs: dict = {"seed": args.seed, "verbose": 0}
    if args.quick:
        sac_kwargs.update(learning_starts=60, batch_size=32, buffer_size=10_000,
                          policy_kwargs={"net_arch": [32, 32]})
    agent = SAC("MlpPolicy", env, **sac_kwargs)
    start = time.time()
    agent.learn(args.sac_steps, progress_bar=False)
    print(f"SAC: {args.sac_steps} agent steps in {time.time() - start:.0f} s")

    eval_env = LatentObservationWrapper(Monitor(make_env_from_checkpoint(checkpoint)), checkpoint)
    mean, std = evaluate_policy(agent, eval_env, n_eval_episodes=args.eval_episodes,
                                deterministic=True)
    print(f"SAC on pixel latents: mean return {mean:.1f} +/- {std:.1f} over "
          f"{args.eval_episodes} episodes")


if __name__ == "__main__":
    main()
