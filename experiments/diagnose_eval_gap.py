"""Diagnose a gap between a run's evaluation and its training returns, from its resume state.

    python experiments/diagnose_eval_gap.py results/learning/cartpole-swingup/ddpg-hardclamp-seed2

Loads the run's last resume state (nothing is written), then prints: the greedy evaluation of
that frozen snapshot, the same evaluation episodes acting with exploration noise (as training
acts), one exploring training-env episode of the frozen snapshot, one exploring
episode that keeps updating every ``update_every`` steps as training does, and the greedy
evaluation after that episode. Found at revision 49fa07a: cartpole-swingup DDPG seed 2 at 60k
env steps evaluated 212 while its training episodes returned about 850.

All three evaluations replay the same starts: those of the snapshot's next evaluation.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import run_snapshot

from pretrain.trainer import Trainer


def stored(t: Trainer, obs: Any) -> np.ndarray:
    """What the replay buffer keeps of an observation: the flat state, or the newest frame."""
    flat = t.spec.flatten(obs)
    return flat[-t.frame_channels:] if t.frame_channels else flat


def episode(t: Trainer, *, update: bool) -> float:
    """One exploring episode in the training env; with ``update``, learning as the loop does."""
    obs, _ = t.env.reset(seed=t.cfg.seed * 1_000_003 + t.episode)
    t.buffer.start_episode(stored(t, obs))
    if t.planner is not None:
        t.planner.reset()
    total, done, steps = 0.0, False, 0
    while not done:
        action = run_snapshot.act(t, obs, explore=True).astype(np.float32)
        obs, reward, terminated, truncated, _ = t.env.step(run_snapshot.to_env(t, action))
        total += float(reward)
        done = bool(terminated or truncated)
        steps += 1
        if update:
            t.buffer.add(action, float(reward), stored(t, obs), bool(terminated),
                         bool(truncated))
            if steps % t.cfg.update_every == 0:
                t.update()
    return total


def main() -> None:
    p = run_snapshot.parser(__doc__)
    p.add_argument("--episodes", type=int, default=3)
    args = p.parse_args()
    t = run_snapshot.load(args)
    print(f"snapshot at env step {t.env_step}, exploration std {t.std():.3f}")
    seeds = run_snapshot.next_eval_seeds(t, args.episodes)
    for label, explore in (("greedy eval", False), ("exploring eval, same starts", True)):
        returns = run_snapshot.returns(t, seeds, explore=explore)
        print(f"{label} of the snapshot ({args.episodes} episodes): {np.mean(returns):.1f}  "
              f"per start: {' '.join(f'{r:.0f}' for r in returns)}")
    print(f"exploring episode, snapshot frozen: {episode(t, update=False):.1f}")
    print(f"exploring episode, updating as in training: {episode(t, update=True):.1f}")
    print(f"greedy eval after that episode: {np.mean(run_snapshot.returns(t, seeds)):.1f}")


if __name__ == "__main__":
    main()
