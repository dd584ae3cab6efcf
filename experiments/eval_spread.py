"""How much a run's last evaluation figure depends on its starts: the same snapshot on more of them.

    python experiments/eval_spread.py results/learning/cartpole-swingup/ddpg-seed3 --episodes 40

Loads the run's last resume state (nothing is written) and plays it greedily, as an evaluation
does: first on the starts of the run's last evaluation (their mean is that evaluation's figure in
``eval.csv``), then on the first ``--episodes`` starts of its next one (``Trainer.eval_seed``).
Prints each start's return, then for both sets the mean, the standard deviation, the standard
error of the mean and the lowest returns, so a low figure can be told apart from a few unlucky
starts.
"""

from __future__ import annotations

import numpy as np
import run_snapshot

from pretrain.trainer import Trainer


def last_eval_seeds(t: Trainer) -> list[int]:
    """The env seeds of the trainer's last evaluation, in order (``cfg.eval_episodes`` of them).

    With new starts at each evaluation, that evaluation took the stream's draws just before the
    ones the next evaluation will take (with fixed starts, :meth:`Trainer.eval_seed` gives the
    same ones whatever the count).
    """
    episodes = t.cfg.eval_episodes
    if t.eval_starts < episodes:
        raise ValueError(f"the run at env step {t.env_step} has run {t.eval_starts} evaluation "
                         f"episodes, fewer than one evaluation's {episodes}")
    saved = t.eval_starts
    try:
        t.eval_starts = saved - episodes
        return run_snapshot.next_eval_seeds(t, episodes)
    finally:
        t.eval_starts = saved


def summary(returns: list[float]) -> str:
    """``mean +/- std (s.e.m.), lowest: a, b, c`` of a list of episode returns.

    Example:
        >>> summary([800.0, 850.0, 900.0, 300.0])
        'mean 712.5 +/- 240.8 (s.e.m. 120.4) over 4, lowest: 300, 800, 850'
    """
    r = np.asarray(returns, dtype=float)
    sem = r.std() / np.sqrt(len(r))
    low = ", ".join(f"{v:.0f}" for v in np.sort(r)[:3])
    return f"mean {r.mean():.1f} +/- {r.std():.1f} (s.e.m. {sem:.1f}) over {len(r)}, lowest: {low}"


def main() -> None:
    p = run_snapshot.parser(__doc__)
    p.add_argument("--episodes", type=int, default=40)
    args = p.parse_args()
    t = run_snapshot.load(args)
    print(f"snapshot at env step {t.env_step}; greedy")
    sets = {"last evaluation's starts": last_eval_seeds(t),
            f"{args.episodes} new starts": run_snapshot.next_eval_seeds(t, args.episodes)}
    for name, seeds in sets.items():
        returns = run_snapshot.returns(t, seeds)
        print(f"{name}: " + " ".join(f"{v:.0f}" for v in returns))
        print(f"  {summary(returns)}")


if __name__ == "__main__":
    main()
