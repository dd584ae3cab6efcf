"""Which fish-upright starts a run's snapshot rights: each start's uprightness and return.

    python experiments/fish_starts.py results/learning/fish-upright/ddpg-seed2 --episodes 40

Loads the run's last resume state (nothing is written), evaluates it greedily on the first
``--episodes`` starts of its next evaluation (``Trainer.eval_seed``), and prints one row per
start: the fish's uprightness at the start, its mean uprightness over the episode's last 100
agent steps, and the return. Then the returns grouped by the starting uprightness.
dm_control's fish starts at a uniformly random orientation; ``upright`` is the z component of
its torso's z axis (1 upright, -1 upside down), and the reward grows with it, reaching 1 per
physics step at 1.
"""

from __future__ import annotations

import numpy as np
import run_snapshot

from pretrain.trainer import Trainer


def episode(t: Trainer, seed: int) -> tuple[float, float, float]:
    """(upright at the start, mean upright over the last 100 agent steps, return), greedy."""
    obs, _ = t.eval_env.reset(seed=int(seed))
    start = float(np.asarray(obs["upright"]).ravel()[0])
    uprights, total, done = [], 0.0, False
    while not done:
        action = run_snapshot.act(t, obs).astype(np.float32)
        obs, reward, terminated, truncated, _ = t.eval_env.step(run_snapshot.to_env(t, action))
        uprights.append(float(np.asarray(obs["upright"]).ravel()[0]))
        total += float(reward)
        done = bool(terminated or truncated)
    return start, float(np.mean(uprights[-100:])), total


def main() -> None:
    p = run_snapshot.parser(__doc__)
    p.add_argument("--episodes", type=int, default=40)
    args = p.parse_args()
    t = run_snapshot.load(args)
    if not t.cfg.env.startswith("dm_control/fish-"):
        raise SystemExit(f"{args.run} is a {t.cfg.env} run; this script reads fish runs only")
    seeds = run_snapshot.next_eval_seeds(t, args.episodes)
    print(f"snapshot at env step {t.env_step}; greedy, {args.episodes} evaluation starts")
    print("start  upright at start  upright at end  return")
    rows = []
    for i, seed in enumerate(seeds):
        start, end, ret = episode(t, seed)
        rows.append((start, end, ret))
        print(f"{i:5d}  {start:16.2f}  {end:14.2f}  {ret:6.0f}")
    start, end, ret = np.array(rows).T
    print(f"mean return {ret.mean():.1f}; first 10 starts {ret[:10].mean():.1f}; "
          f"upright at end above 0.8: {(end > 0.8).sum()} of {len(ret)}")
    for lo, hi in ((-1.0, -0.5), (-0.5, 0.0), (0.0, 0.5), (0.5, 1.01)):
        sel = (start >= lo) & (start < hi)
        if sel.any():
            print(f"upright at start {lo:+.1f} to {min(hi, 1.0):+.1f}: {sel.sum():2d} starts, "
                  f"mean return {ret[sel].mean():6.1f}, upright at end above 0.8: "
                  f"{(end[sel] > 0.8).sum()}")


if __name__ == "__main__":
    main()
