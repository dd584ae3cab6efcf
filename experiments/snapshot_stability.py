"""How much a run's evaluation depends on which snapshot it catches: consecutive snapshots.

    python experiments/snapshot_stability.py results/learning/cartpole-swingup/ddpg-hardclamp-seed2

Loads the run's last resume state (nothing is written), then alternates a greedy evaluation on
the first ``--episodes`` starts of the snapshot's next evaluation (the same starts each time)
with ``--updates`` updates drawn from the run's replay buffer (as the loop draws them, no new
data), ``--snapshots`` times. It prints each snapshot's
return and the spread across snapshots. Training acts with a model that changes every
``update_every`` agent steps, while an evaluation freezes one; if consecutive snapshots a few
updates apart differ widely, a single evaluation samples that spread.
"""

from __future__ import annotations

import numpy as np
import run_snapshot

from pretrain.trainer import Trainer


def snapshots(t: Trainer, count: int, updates: int, episodes: int) -> list[float]:
    """Greedy mean return of ``count`` snapshots, ``updates`` replay updates apart."""
    seeds = run_snapshot.next_eval_seeds(t, episodes)  # every snapshot on the same starts
    returns = []
    for k in range(count):
        if k:
            for _ in range(updates):
                t.update()
        returns.append(float(np.mean(run_snapshot.returns(t, seeds))))
        print(f"snapshot {k:3d} (+{k * updates:4d} updates): {returns[-1]:7.1f}", flush=True)
    return returns


def main() -> None:
    p = run_snapshot.parser(__doc__)
    p.add_argument("--snapshots", type=int, default=20)
    p.add_argument("--updates", type=int, default=10, help="replay updates between snapshots")
    p.add_argument("--episodes", type=int, default=2, help="evaluation starts per snapshot")
    args = p.parse_args()
    t = run_snapshot.load(args)
    print(f"snapshot at env step {t.env_step}; greedy on {args.episodes} evaluation starts")
    r = np.array(snapshots(t, args.snapshots, args.updates, args.episodes))
    print(f"{len(r)} snapshots: mean {r.mean():.1f}, std {r.std():.1f}, min {r.min():.1f}, "
          f"max {r.max():.1f}; below half the median: {(r < 0.5 * np.median(r)).sum()}")


if __name__ == "__main__":
    main()
