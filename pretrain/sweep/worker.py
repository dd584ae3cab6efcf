"""The worker side of ``python -m pretrain.sweep``: one attempt at a run, in a Ray worker.

:func:`_attempt` checks that the sweep directory is the one the launching machine wrote (its
marker is there), records the attempt in ``OUT/workers/<task>-seed-<S>.json`` (host, Ray node,
process id) and calls the trainer, :func:`_train` (the pipeline) unless the sweep was given
another. Ray ships both by reference: each worker imports them by name from
``pretrain.sweep.worker`` (after the package, :mod:`pretrain.sweep`). No Ray import of its own.
"""

from __future__ import annotations

import json
import os
import socket
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["MARKER_WAIT_S", "Train"]

#: Seconds a worker looks for the marker before it reports the directory unshared (a network
#: file system may show a new file to another node a moment late).
MARKER_WAIT_S = 3.0
#: What a worker runs: ``train(argv, threads)`` with a run's ``python -m pretrain`` arguments;
#: returns ``{"status": "done" | "interrupted" | "failed", ...}`` (see :func:`_train`).
Train = Callable[[list[str], int], dict[str, Any]]


def _node_id() -> str | None:
    """The Ray node this process runs on; None outside Ray."""
    ray = sys.modules.get("ray")
    if ray is None or not ray.is_initialized():
        return None
    return ray.get_runtime_context().get_node_id()


def _unshared(marker: Path, driver: str) -> str:
    """The error of a worker that cannot see ``marker``: the directory, the node, the fix."""
    node = _node_id()
    where = f"Ray node {node} on host {socket.gethostname()}" if node else socket.gethostname()
    return (f"the sweep directory {marker.parent.parent} is not visible from {where}: the marker "
            f"{marker.name} that the sweep wrote into {marker.parent} on {driver} is not there. "
            "Runs on that node would write to its own disk while the sweep waits for files that "
            "never appear. Put --out on storage that every node and the launching machine share "
            "at the same path (NFS or similar; see docs/sweeps.md)")


def _attempt(train: Train, argv: list[str], status_file: str, marker: str, driver: str,
             attempt: int, threads: int) -> dict[str, Any]:
    """One attempt at a run, in a Ray worker: checks that the sweep directory is the launching
    machine's, records the attempt in ``status_file``, then calls ``train(argv, threads)``.

    Returns ``train``'s outcome, or ``{"status": "unshared", "error": ...}`` (nothing written)
    when ``marker`` does not appear within :data:`MARKER_WAIT_S` seconds.
    """
    deadline = time.monotonic() + MARKER_WAIT_S
    while not Path(marker).is_file():
        if time.monotonic() > deadline:
            return {"status": "unshared", "error": _unshared(Path(marker), driver)}
        time.sleep(0.1)
    status = {"pid": os.getpid(), "host": socket.gethostname(), "node": _node_id(),
              "attempt": attempt, "started": time.time()}
    Path(status_file).parent.mkdir(parents=True, exist_ok=True)
    Path(status_file).write_text(json.dumps(status))
    return train(argv, threads)


def _train(argv: list[str], threads: int) -> dict[str, Any]:
    """One run of the pipeline, in a Ray worker; resumes when its directory has a resume state.

    Returns ``{"status": "done" | "interrupted" | "failed", ...}``; ``failed`` is for errors a
    retry cannot fix (it carries ``error``), anything else raises and is retried.
    """
    import gymnasium as gym
    import torch

    torch.set_num_threads(threads)
    # No shimmy import here: it would load dm_control's renderer before the pipeline picks the GL
    # backend; make_env registers the dm_control/ ids after that choice.
    from pretrain.agent import NonFiniteLossError
    from pretrain.cli import parse_args as pipeline_args
    from pretrain.trainer import EPISODES_FILE, EVAL_FILE, LOSSES_FILE, RESUME_FILE, Trainer

    out = Path(argv[argv.index("--out") + 1])
    resume = (out / RESUME_FILE).is_file()
    if not resume:
        # Logs without a resume state are an attempt's that died before its first save: like
        # the rows a resume drops past its state, they go, and the fresh start writes them again.
        for name in (EVAL_FILE, LOSSES_FILE, EPISODES_FILE):
            (out / name).unlink(missing_ok=True)
    try:
        cfg, _, _ = pipeline_args([*argv, "--resume"] if resume else argv)
        trainer = Trainer(cfg, resume=resume, progress=False)
        result = trainer.run()
    except (gym.error.Error, ValueError, TypeError, NonFiniteLossError) as exc:
        return {"status": "failed", "error": f"{type(exc).__name__}: {exc}"}
    except SystemExit as exc:  # the pipeline's parser rejected the arguments
        return {"status": "failed", "error": f"invalid arguments {argv} (exit {exc.code})"}
    return {"status": "interrupted" if result["interrupted"] else "done", **result}
