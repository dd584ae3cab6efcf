"""SB3 SAC on TCRL latents: pretrain a checkpoint (or reuse one), then train SAC on its latents.

    python examples/sb3_on_latents.py                       # cartpole-swingup: 100k pretraining
                                                            # + 50k SAC steps (hours on a CPU)
    python examples/sb3_on_latents.py --ckpt runs/cartpole  # reuse a checkpoint
    python examples/sb3_on_latents.py --via extractor --fine-tune   # encoder inside the policy
    python examples/sb3_on_latents.py --quick               # tiny run that checks the plumbing

``--via wrapper`` (the default) wraps the env the checkpoint was trained on with
``LatentObservationWrapper``: SAC's replay buffer and networks only ever see latents.
``--via extractor`` gives SAC the raw env and puts the encoder inside its policy as
``latentwrap.sb3.LatentFeaturesExtractor`` (frozen, or trained by SAC's losses with
``--fine-tune``). Either way the agent is evaluated with SB3's ``evaluate_policy``; returns are
the env's own (rewards summed over the action repeat).
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

from latentwrap import LatentObservationWrapper, load_checkpoint, make_env_from_checkpoint
from pretrain.config import Config
from pretrain.trainer import Trainer


def pretrain(args: argparse.Namespace) -> str:
    """Trains a checkpoint into ``args.out`` and returns its directory."""
    if args.quick:
        cfg = Config(env=args.env, steps=2_000, out=args.out, seed=args.seed, eval_every=2_000,
                     eval_episodes=1, seed_episodes=1, hidden_dim=32, batch_size=32, threads=1)
    else:
        cfg = Config(env=args.env, steps=args.steps, out=args.out, seed=args.seed,
                     eval_every=max(1, args.steps // 10), eval_episodes=5)
    start = time.time()
    result = Trainer(cfg, progress=not args.quick).run()
    print(f"pretrained {result['env_step']} env steps in {time.time() - start:.0f} s, TCRL eval "
          f"return {result['eval_return']:.1f}; checkpoint in {args.out}")
    return args.out


def build_env(ckpt: str, via: str, *, monitor: bool = False) -> gym.Env:
    """The checkpoint's env (same id and action repeat), wrapped to give latents for ``wrapper``.

    With ``monitor``, a ``Monitor`` records the true episode returns under the other wrappers.
    """
    env = make_env_from_checkpoint(ckpt)
    if monitor:
        env = Monitor(env)
    if via == "wrapper":
        env = LatentObservationWrapper(env, ckpt)
    elif isinstance(env.observation_space, gym.spaces.Dict):
        # SB3's Dict replay buffer cannot index shape-() entries (walker's height)
        from latentwrap.sb3 import ScalarEntriesAsVectors

        env = ScalarEntriesAsVectors(env)
    return env


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="dm_control/cartpole-swingup-v0",
                   help="task to pretrain on (ignored with --ckpt)")
    p.add_argument("--steps", type=int, default=100_000, help="pretraining env steps")
    p.add_argument("--ckpt", help="reuse this checkpoint instead of pretraining")
    p.add_argument("--out", default="runs/sb3_on_latents", help="where to pretrain")
    p.add_argument("--sac-steps", type=int, default=50_000, help="SAC agent steps")
    p.add_argument("--via", choices=["wrapper", "extractor"], default="wrapper")
    p.add_argument("--fine-tune", action="store_true", help="train the encoder (extractor only)")
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--quick", action="store_true", help="tiny model and budget (tests, CI)")
    args = p.parse_args()
    if args.fine_tune and args.via != "extractor":
        p.error("--fine-tune needs --via extractor (the wrapper's encoder is never trained)")
    if args.quick:
        torch.set_num_threads(1)
        args.sac_steps, args.eval_episodes = 300, 1

    ckpt = args.ckpt or pretrain(args)
    checkpoint = load_checkpoint(ckpt)
    env_id = checkpoint.config["env"]["id"]
    print(f"checkpoint: {env_id}, action repeat {checkpoint.action_repeat}, latent dim "
          f"{checkpoint.model.latent_dim}")

    env = build_env(ckpt, args.via)
    sac_kwargs: dict = {"seed": args.seed, "verbose": 0}
    policy_kwargs: dict = {}
    if args.via == "extractor":
        from latentwrap.sb3 import latent_policy_kwargs

        policy_kwargs = latent_policy_kwargs(ckpt, fine_tune=args.fine_tune)
    if args.quick:
        policy_kwargs["net_arch"] = [32, 32]
        sac_kwargs.update(learning_starts=100, batch_size=32, buffer_size=10_000)
    # A Dict observation needs MultiInputPolicy; the latent wrapper gives a Box
    policy = "MultiInputPolicy" if isinstance(env.observation_space, gym.spaces.Dict) else (
        "MlpPolicy")
    agent = SAC(policy, env, policy_kwargs=policy_kwargs or None, **sac_kwargs)
    start = time.time()
    agent.learn(args.sac_steps, progress_bar=False)
    print(f"SAC ({args.via}{', fine-tuned' if args.fine_tune else ''}): {args.sac_steps} agent "
          f"steps ({args.sac_steps * checkpoint.action_repeat} env steps) in "
          f"{time.time() - start:.0f} s")

    eval_env = build_env(ckpt, args.via, monitor=True)
    mean, std = evaluate_policy(agent, eval_env, n_eval_episodes=args.eval_episodes,
                                deterministic=True)
    print(f"SAC on latents: mean return {mean:.1f} +/- {std:.1f} over {args.eval_episodes} "
          f"episodes")


if __name__ == "__main__":
    main()
