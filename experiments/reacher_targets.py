"""Which reacher targets a run's snapshot reaches: each evaluation start's return and target.

    python experiments/reacher_targets.py results/learning/reacher-easy/ddpg-seed2 --episodes 40

Loads the run's last resume state (nothing is written), evaluates it greedily on the first
``--episodes`` starts of its next evaluation (``Trainer.eval_seed``; with the fixed starts the
figures in ``results/`` were taken with, the first 10 are those of every evaluation in the
run), and prints one row per start: the target's distance from the arm's base and its angle,
the arm's initial joint angles, and the return. Then the returns grouped by target distance.
dm_control's reacher places the target at a uniform angle and at a distance uniform in
[0.05, 0.20]; the two links are 0.12 long each, so near targets need a sharply bent elbow; the
reward is 1 while the fingertip is within 0.06 of the target centre.
"""

from __future__ import annotations

import numpy as np
import run_snapshot

from latentwrap.envs import make_env


def target_of(env, seed: int) -> tuple[float, float, float, float]:
    """(distance, angle in degrees, shoulder, elbow in degrees) of a seeded reacher start."""
    env.reset(seed=seed)
    physics = env.unwrapped._env.physics
    x, y = physics.named.model.geom_pos["target"][:2]
    shoulder, elbow = np.degrees(physics.named.data.qpos[["shoulder", "wrist"]])
    return float(np.hypot(x, y)), float(np.degrees(np.arctan2(y, x))), shoulder, elbow


def main() -> None:
    p = run_snapshot.parser(__doc__)
    p.add_argument("--episodes", type=int, default=40)
    args = p.parse_args()
    t = run_snapshot.load(args)
    probe = make_env(t.cfg.env, action_repeat=t.cfg.action_repeat)
    seeds = run_snapshot.next_eval_seeds(t, args.episodes)
    returns = run_snapshot.returns(t, seeds)
    print(f"snapshot at env step {t.env_step}; greedy, {args.episodes} evaluation starts")
    print("start  distance  angle  shoulder  elbow  return")
    rows = []
    for i, ret in enumerate(returns):
        dist, angle, shoulder, elbow = target_of(probe, seeds[i])
        rows.append((dist, ret))
        print(f"{i:5d}  {dist:8.3f}  {angle:5.0f}  {shoulder:8.0f}  {elbow:5.0f}  {ret:6.0f}")
    print(f"mean return {np.mean(returns):.1f}; first 10 starts {np.mean(returns[:10]):.1f}; "
          f"returns under 100: {sum(r < 100 for r in returns)} of {len(returns)}")
    dist, ret = np.array(rows).T
    for lo, hi in ((0.05, 0.10), (0.10, 0.15), (0.15, 0.20)):
        sel = (dist >= lo) & (dist < hi)
        if sel.any():
            print(f"target distance {lo:.2f}-{hi:.2f}: {sel.sum():2d} starts, mean return "
                  f"{ret[sel].mean():6.1f}, under 100: {(ret[sel] < 100).sum()}")


if __name__ == "__main__":
    main()
