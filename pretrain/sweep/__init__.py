"""``python -m pretrain.sweep``: many runs of the pipeline (tasks x seeds) on Ray, with retries
and a summary across seeds (``docs/sweeps.md``).

The modules: :mod:`pretrain.sweep.runner` parses a sweep's command line and drives its runs,
:mod:`pretrain.sweep.worker` is one attempt at a run inside a Ray worker,
:mod:`pretrain.sweep.summary` writes the statistics across seeds, and
:mod:`pretrain.sweep.cluster` starts a multi-node Ray cluster on this machine (tests,
benchmarks). Importing the package imports no Ray.

Example:
    >>> from pretrain.sweep import task_dir_name
    >>> task_dir_name("dm_control/walker-walk-v0")
    'walker-walk'
"""

from pretrain.sweep.runner import (
    MARKER_PREFIX,
    WORKERS_DIR,
    Run,
    SharedStorageError,
    SweepOptions,
    is_finished,
    main,
    parse_args,
    run_sweep,
    task_dir_name,
)
from pretrain.sweep.summary import seed_stats, summarize

__all__ = ["MARKER_PREFIX", "WORKERS_DIR", "Run", "SharedStorageError", "SweepOptions",
           "is_finished", "main", "parse_args", "run_sweep", "seed_stats", "summarize",
           "task_dir_name"]
