"""``python -m pretrain`` (or ``latentwrap-pretrain``): the entry point, :func:`main`.

The command line it reads (its options, ``--help`` and the checks of its inputs) is
:mod:`pretrain.cli`'s; the training is :class:`pretrain.trainer.Trainer`'s.

Example:
    python -m pretrain --env Pendulum-v1 --steps 20000 --out runs/pendulum
    python -m pretrain --help          # every option and Config field; needs no torch
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence

from pretrain.cli import _error, checked_args

__all__ = ["main"]


def main(argv: Sequence[str] | None = None) -> int:
    """Runs the CLI; returns the process exit code (the ``latentwrap-pretrain`` entry point).

    Exit codes: 0 done, 2 bad input (one ``error:`` line), 3 a NaN/inf loss, 130 interrupted.
    """
    try:
        cfg, resume, progress = checked_args(argv)
    except SystemExit as exc:
        if exc.code != 2:  # --help
            raise
        return 2
    import gymnasium as gym

    from pretrain.agent import NonFiniteLossError
    from pretrain.trainer import Trainer

    try:
        trainer = Trainer(cfg, resume=resume, progress=progress)
    except (RuntimeError, KeyError) as exc:
        if not resume:
            raise
        # a resume state whose tensors do not fit this run's model, optimisers or buffer
        print(_error(f"cannot resume {cfg.out}: its resume state does not fit this run "
                     f"({type(exc).__name__}: {exc}); start again without --resume"),
              file=sys.stderr)
        return 2
    except (FileNotFoundError, ValueError, TypeError, gym.error.Error) as exc:
        print(_error(exc), file=sys.stderr)
        return 2
    try:
        result = trainer.run()
    except NonFiniteLossError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 3
    except (FileNotFoundError, ValueError, TypeError) as exc:
        print(_error(exc), file=sys.stderr)
        return 2
    print(json.dumps({**result, "out": str(trainer.out)}))
    return 130 if result["interrupted"] else 0


if __name__ == "__main__":
    sys.exit(main())
