"""How far a DDPG run's critic is from the returns it stands for: Q against the discounted return.

    python experiments/critic_bias.py results/learning/quadruped-walk/ddpg-seed1 --episodes 3

Loads the run's last resume state (nothing is written), plays ``--episodes`` evaluation-env
episodes from the starts of its next evaluation (greedy, or with ``--explore`` with noise at the
run's exploration std, as training acts), and compares, at every agent step ``t`` of the first
half of each episode, the critics' ``Q1``, ``Q2`` and ``min(Q1, Q2)`` at the action taken with
the discounted return that followed, ``G_t = sum_k gamma^k r_{t+k}`` up to the episode's end.
Only the first half is compared: ``G_t`` there misses at most ``gamma^(T/2)`` of a tail that
the critic's bootstrap counts (the time limit is not terminal), and that bound is printed.
A critic that overestimates shows ``Q`` well above ``G``; on DMC tasks, whose rewards are at
most 1 per env step, no policy's ``Q`` can exceed ``action_repeat / (1 - gamma)``.
"""

from __future__ import annotations

import numpy as np
import run_snapshot
import torch

from pretrain.trainer import Trainer


def discounted_returns(rewards: np.ndarray, gamma: float) -> np.ndarray:
    """``G_t = r_t + gamma G_{t+1}``, with ``G`` after the last reward 0.

    >>> discounted_returns(np.array([1.0, 1.0, 1.0]), 0.5).tolist()
    [1.75, 1.5, 1.0]
    """
    out = np.zeros(len(rewards))
    acc = 0.0
    for i in range(len(rewards) - 1, -1, -1):
        acc = rewards[i] + gamma * acc
        out[i] = acc
    return out


def episode(t: Trainer, seed: int, *, explore: bool) -> dict[str, np.ndarray]:
    """One episode's ``q1``, ``q2`` (the critics at the actions taken) and ``rewards``."""
    obs, _ = t.eval_env.reset(seed=int(seed))
    flats, actions, rewards, done = [], [], [], False
    while not done:
        action = run_snapshot.act(t, obs, explore=explore).astype(np.float32)
        flats.append(t.spec.flatten(obs))
        actions.append(action)
        obs, reward, terminated, truncated, _ = t.eval_env.step(run_snapshot.to_env(t, action))
        rewards.append(float(reward))
        done = bool(terminated or truncated)
    with torch.no_grad():
        z = t.agent.model.encode(torch.from_numpy(np.stack(flats)).to(t.device))
        q1, q2 = t.agent.critic(z, torch.from_numpy(np.stack(actions)).to(t.device))
    return {"q1": q1.cpu().numpy(), "q2": q2.cpu().numpy(), "rewards": np.array(rewards)}


def main() -> None:
    p = run_snapshot.parser(__doc__)
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--explore", action="store_true", help="act with exploration noise")
    args = p.parse_args()
    t = run_snapshot.load(args)
    if t.planner is not None or t.frame_channels:
        raise SystemExit(f"{args.run}: this script reads DDPG runs from states (no planner, no "
                         "pixels); pass a run trained with --mode ddpg on state observations")
    gamma = t.cfg.gamma
    acting = f"exploring at std {t.std():.3f}" if args.explore else "greedy"
    print(f"snapshot at env step {t.env_step}; {acting}; gamma {gamma}")
    print("start  steps  return  mean G (first half)  Q1  Q2  min Q  min Q / G  tail bound")
    all_g, all_q = [], []
    for i, seed in enumerate(run_snapshot.next_eval_seeds(t, args.episodes)):
        ep = episode(t, seed, explore=args.explore)
        rewards = ep["rewards"]
        half = len(rewards) // 2
        g = discounted_returns(rewards, gamma)[:half]
        q1, q2 = ep["q1"][:half], ep["q2"][:half]
        q = np.minimum(q1, q2)
        tail = gamma ** (len(rewards) - half) * rewards.max() / (1.0 - gamma)
        all_g.append(g)
        all_q.append(q)
        print(f"{i:5d}  {len(rewards):5d}  {rewards.sum():6.0f}  {g.mean():19.2f}  "
              f"{q1.mean():6.2f}  {q2.mean():6.2f}  {q.mean():6.2f}  {q.mean() / g.mean():9.2f}  "
              f"{tail:10.2f}")
    g, q = np.concatenate(all_g), np.concatenate(all_q)
    print(f"all: mean G {g.mean():.2f}, mean min Q {q.mean():.2f} ({q.mean() / g.mean():.2f}x), "
          f"mean |min Q - G| {np.abs(q - g).mean():.2f}, largest min Q {q.max():.2f}")
    if t.cfg.env.startswith("dm_control/"):  # DMC rewards lie in [0, 1] per env step
        bound = t.cfg.action_repeat / (1.0 - gamma)
        print(f"no policy's Q can exceed {bound:.1f} here (action repeat {t.cfg.action_repeat}, "
              "DMC rewards at most 1 per env step)")


if __name__ == "__main__":
    main()
