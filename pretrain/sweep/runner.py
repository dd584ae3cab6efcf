"""``python -m pretrain.sweep``: many runs of the pipeline (tasks x seeds) on Ray, with retries
from the last checkpoint and a summary across seeds.

Example:
    python -m pretrain.sweep --env dm_control/cartpole-swingup-v0 dm_control/walker-walk-v0 \\
        --seed 1 2 3 --steps 100000 --out runs/sweep
    python -m pretrain.sweep ... --address auto          # the same sweep on a running cluster
    python -m pretrain.sweep --summarize runs/sweep      # the summary files, at any time

Each ``(env, seed)`` is one run of ``python -m pretrain`` in its own Ray worker process, writing
``OUT/<task>/seed-<S>/`` exactly as ``python -m pretrain --out`` does (``<task>`` is the env id
without ``dm_control/`` and ``-v0``). Every option this module does not define is the
pipeline's (``--steps``, ``--mode``, ``--pixels``, ``--eval-every``, ``--eval-episodes``,
``--set FIELD=VALUE``, ...) and applies to every run.

A run that crashes, is killed or is stopped by SIGTERM (preemption) is started again with the
pipeline's ``--resume``, up to ``--max-retries`` times, while the others go on; one that fails
for a reason a retry cannot fix (an unknown env id, a discrete action space, a bad setting, a
NaN loss) is reported once and not retried. Running the same command again skips the finished
runs and resumes the others. ``OUT/workers/<task>-seed-<S>.json`` names the host, Ray node and
process id of each run's latest attempt. Before it trains, each worker reads a marker the sweep
wrote into ``OUT/workers/``: a worker that cannot see it (``OUT`` not on storage shared with the
launching machine) stops the sweep with :class:`SharedStorageError`. At the end, and with
``--summarize``, ``OUT/summary/`` gets one CSV per task (mean, std, min, max and n of the
evaluation return across seeds at each evaluation step), ``summary.md`` with the same tables,
and one learning-curve PNG per task (with matplotlib; :mod:`pretrain.sweep.summary`). Ray is
imported only here, and only to run a sweep; see ``docs/sweeps.md``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import socket
import struct
import sys
import time
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from latentwrap.errors import SharedStorageError
from pretrain.config import task_name
from pretrain.sweep.summary import eval_rows as _rows
from pretrain.sweep.summary import seed_stats, summarize
from pretrain.sweep.worker import Train, _attempt, _train

__all__ = ["Run", "SharedStorageError", "SweepOptions", "is_finished", "main", "parse_args",
           "run_sweep", "seed_stats", "summarize", "task_dir_name"]

WORKERS_DIR = "workers"
#: The marker a sweep writes into ``OUT/workers/`` and each worker reads before it trains.
MARKER_PREFIX = ".sweep-"
#: How a run stands, as the progress lines show it.
STATES = ("pending", "running", "retrying", "done", "failed")
_NEEDS_RAY = 'python -m pretrain.sweep needs Ray: pip install -e ".[sweep]" (or pip install ray)'
#: Options of ``python -m pretrain`` the sweep sets itself, per run.
_OWN = {"--resume": "runs resume by themselves", "--threads": "use --cpus-per-run",
        "--out": "", "--env": "", "--seed": ""}


# ------------------------------------------------------------------------------------ runs
def task_dir_name(env_id: str) -> str:
    """The directory of a task's runs: a DMC id's task name (:func:`pretrain.config.task_name`),
    any other id without ``-v0`` and with ``/`` made ``-``.

    Example:
        >>> task_dir_name("dm_control/cartpole-swingup-v0"), task_dir_name("Pendulum-v1")
        ('cartpole-swingup', 'Pendulum-v1')
    """
    return task_name(env_id) or env_id.removesuffix("-v0").replace("/", "-")


@dataclass
class Run:
    """One ``(env, seed)`` of a sweep and how it stands."""

    env: str
    seed: int
    out: Path
    steps: int
    """The env steps it trains to (``--steps``, else its task preset's)."""
    state: str = "pending"
    """One of :data:`STATES`."""
    attempts: int = 0
    """Worker processes started for it by this sweep."""
    skipped: bool = False
    """Already finished when the sweep started: nothing was trained."""
    error: str | None = None
    """The last failure (the one that ended it when ``state`` is ``failed``)."""

    @property
    def name(self) -> str:
        return f"{task_dir_name(self.env)}/seed-{self.seed}"


@dataclass
class SweepOptions:
    """A parsed sweep command line; :func:`parse_args` makes one."""

    envs: list[str]
    seeds: list[int]
    out: Path
    steps: dict[str, int]
    """Env steps per env id (``--steps``, else the task preset's)."""
    pipeline_args: list[str]
    """The ``python -m pretrain`` options every run gets (without env, seed, out, threads)."""
    cpus_per_run: float = 1.0
    gpus_per_run: float = 0.0
    max_retries: int = 3
    address: str | None = None
    poll_s: float = 10.0

    @property
    def threads(self) -> int:
        """Torch threads of each run: its CPUs, at least 1."""
        return max(1, int(self.cpus_per_run))

    def runs(self) -> list[Run]:
        """The sweep's runs, task by task, in the order given."""
        return [Run(env, seed, self.out / task_dir_name(env) / f"seed-{seed}", self.steps[env])
                for env in self.envs for seed in self.seeds]

    def run_argv(self, run: Run) -> list[str]:
        """The ``python -m pretrain`` arguments of ``run`` (``--resume`` is the worker's call)."""
        return [*self.pipeline_args, "--env", run.env, "--seed", str(run.seed),
                "--out", str(run.out), "--threads", str(self.threads), "--no-progress"]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m pretrain.sweep", allow_abbrev=False,
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Every other option is passed to each run's `python -m pretrain` (see its --help).")
    p.add_argument("--env", nargs="+", metavar="ID", help="Gymnasium env ids, one task each")
    p.add_argument("--seed", nargs="+", type=int, default=[1], metavar="S",
                   help="seeds, one run per task each (default 1)")
    p.add_argument("--out", help="sweep directory: OUT/<task>/seed-<S>/ per run")
    p.add_argument("--cpus-per-run", type=float, default=1.0,
                   help="Ray CPUs per run; its torch threads match (default 1)")
    p.add_argument("--gpus-per-run", type=float, default=0.0,
                   help="Ray GPUs per run, fractions allowed, e.g. 0.25 (default 0)")
    p.add_argument("--max-retries", type=int, default=3,
                   help="restarts from the last checkpoint of a run that crashed or was killed")
    p.add_argument("--address", default=None,
                   help="Ray cluster to join: auto, HOST:PORT or ray://HOST:10001 "
                        "(default: start Ray on this machine with all its cores)")
    p.add_argument("--poll", type=float, default=10.0, metavar="SECONDS",
                   help="seconds between progress refreshes (default 10)")
    p.add_argument("--summarize", metavar="DIR",
                   help="only write DIR/summary/ from the runs there, then exit")
    return p


def parse_args(argv: Sequence[str] | None = None) -> SweepOptions | Path:
    """Parses a sweep command line; a ``--summarize DIR`` line gives ``Path(DIR)``.

    The options the sweep does not know are checked by the pipeline's own parser.

    Example:
        >>> opts = parse_args(["--env", "Pendulum-v1", "MountainCarContinuous-v0",
        ...                    "--seed", "1", "2", "--steps", "1e3", "--out", "sw",
        ...                    "--set", "batch_size=32"])
        >>> opts.steps["Pendulum-v1"], [run.name for run in opts.runs()][1:3]
        (1000, ['Pendulum-v1/seed-2', 'MountainCarContinuous/seed-1'])
        >>> opts.run_argv(opts.runs()[0])[:4]
        ['--steps', '1e3', '--set', 'batch_size=32']
    """
    from pretrain.cli import parse_args as pipeline_args

    p = _parser()
    args, rest = p.parse_known_args(argv)
    if args.summarize:
        return Path(args.summarize)
    if not args.env or not args.out:
        p.error("--env and --out are required (or --summarize DIR)")
    for item in rest:
        flag = item.partition("=")[0]
        if flag in _OWN:
            p.error(f"{flag} is set per run by the sweep" + (f"; {_OWN[flag]}" if _OWN[flag]
                                                             else ""))
    if not (0 < args.cpus_per_run < math.inf and 0 <= args.gpus_per_run < math.inf
            and args.max_retries >= 0 and 0 < args.poll < math.inf):
        p.error("--cpus-per-run and --poll must be finite and > 0, --gpus-per-run finite and "
                f">= 0, --max-retries >= 0; got {args.cpus_per_run}, {args.poll}, "
                f"{args.gpus_per_run}, {args.max_retries}")
    if len(set(args.seed)) != len(args.seed):
        p.error(f"--seed lists a seed twice: {args.seed}")
    names = [task_dir_name(env) for env in args.env]
    if len(set(names)) != len(names):
        p.error(f"--env names one task directory twice: {names}")
    rest = [item for item in rest if item != "--no-progress"]
    steps = {}
    from pretrain.preflight import check_out

    # Env ids and devices are the workers' to check: a cluster's workers may have packages
    # and GPUs this machine lacks.
    for env in args.env:  # the settings' errors now, not once per run in the workers
        cfg, _, _ = pipeline_args([*rest, "--env", env])
        try:
            steps[env] = cfg.resolved().steps
            check_out(Path(args.out))
        except (TypeError, ValueError) as exc:
            p.error(str(exc))
    return SweepOptions(envs=list(args.env), seeds=list(args.seed), out=Path(args.out),
                        steps=steps, pipeline_args=rest, cpus_per_run=args.cpus_per_run,
                        gpus_per_run=args.gpus_per_run, max_retries=args.max_retries,
                        address=args.address, poll_s=args.poll)


# ------------------------------------------------------------------------ run directories
def _safetensors_meta(path: Path) -> dict[str, Any]:
    """The JSON ``meta`` of a resume state, read from the file's header alone."""
    with open(path, "rb") as f:
        (size,) = struct.unpack("<Q", f.read(8))
        header = json.loads(f.read(size))
    return json.loads(header.get("__metadata__", {}).get("meta", "{}"))


def is_finished(run_dir: str | Path, steps: int) -> bool:
    """Whether a run directory holds a run trained to ``steps``: its last evaluation, its resume
    state and its checkpoint all at ``steps`` or beyond.

    Example:
        >>> is_finished("no/such/run", 1000)
        False
    """
    run_dir = Path(run_dir)
    rows = _rows(run_dir / "eval.csv")
    if not rows or int(rows[-1]["env_step"]) < steps:
        return False
    if not (run_dir / "latentwrap.safetensors").is_file():
        return False
    try:
        counters = _safetensors_meta(run_dir / "resume.safetensors")["counters"]
    except (OSError, ValueError, KeyError, struct.error):
        return False
    return counters["env_step"] >= steps and not counters.get("eval_pending", False)


def _progress(run: Run) -> tuple[int, float | None]:
    """``(env step, last eval return)`` of a run, from its CSV logs."""
    evals = _rows(run.out / "eval.csv")
    episodes = _rows(run.out / "episodes.csv")
    last = float(evals[-1]["eval_return"]) if evals else None
    step = max([int(rows[-1]["env_step"]) for rows in (evals, episodes) if rows], default=0)
    return step, last


# -------------------------------------------------------------------------------- driver
def _write_marker(workers: Path, driver: str) -> Path:
    """Writes this sweep's marker into ``workers`` (a new name each sweep, so that neither a copy
    left on a node's own disk nor a second sweep into the same directory passes for it)."""
    marker = workers / f"{MARKER_PREFIX}{uuid.uuid4().hex}"
    marker.write_text(json.dumps({"host": driver, "pid": os.getpid(), "started": time.time()}))
    return marker


def _import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise SystemExit(f"error: {_NEEDS_RAY}") from None
    return ray


def _logs_dir(context: Any, address: str | None) -> str:
    ray_dir = (getattr(context, "address_info", {}).get("session_dir") if context is not None
               else None)
    if ray_dir and not (address or "").startswith("ray://"):
        return str(Path(ray_dir) / "logs")
    return "/tmp/ray/session_latest/logs on each node of the cluster"


def _status_line(run: Run, max_retries: int) -> str:
    step, last = _progress(run)
    ret = f"{last:9.1f}" if last is not None else " " * 9
    state = run.state
    if run.skipped:
        state += " (already finished)"
    elif run.attempts > 1:
        state += f" (retry {run.attempts - 1}/{max_retries})"
    return (f"{task_dir_name(run.env):<28} seed {run.seed:<4} step {step:>9,}/{run.steps:,} "
            f"eval {ret}  {state}")


class _Printer:
    """One progress line per run: redrawn in place on a terminal, else printed on change."""

    def __init__(self, stream: Any = None) -> None:
        self.stream = stream or sys.stdout
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.previous: list[str] = []

    def show(self, lines: list[str]) -> None:
        if lines == self.previous:
            return
        if self.tty and self.previous:
            self.stream.write(f"\x1b[{len(self.previous)}F")
        for line in lines:
            self.stream.write(("\x1b[2K" if self.tty else "") + line + "\n")
        if not self.tty:
            self.stream.write("\n")
        self.stream.flush()
        self.previous = lines

    def note(self, text: str) -> None:
        """A line of its own (a failure, a retry); the progress lines follow below it."""
        self.stream.write(text + "\n")
        self.stream.flush()
        self.previous = []


def run_sweep(opts: SweepOptions, *, stream: Any = None, train: Train | None = None
              ) -> list[Run]:
    """Runs (or resumes) every run of a sweep to its end on Ray, then writes the summary.

    Joins the cluster at ``opts.address``, else uses the running Ray instance of this process,
    else starts one with all the machine's cores; a Ray instance it started is shut down at the
    end. The workers get ``opts.out`` as an absolute path.

    Args:
        opts: The sweep (:func:`parse_args`).
        stream: Where the progress lines go (default stdout).
        train: What each worker runs instead of the pipeline, ``train(argv, threads)`` returning
            an outcome like :func:`_train`'s: for tests and for timing the sweep's own overhead
            (``benchmarks/sweep_overhead.py``). It must be importable or picklable by Ray.

    Returns:
        The runs, each ``done`` or ``failed``.

    Raises:
        SharedStorageError: When a worker cannot see the sweep directory; the runs still going
            are stopped (they save first) before it is raised.
    """
    ray = _import_ray()
    stream = stream or sys.stdout
    opts = replace(opts, out=opts.out.absolute())  # a worker's working directory is its own
    runs = opts.runs()
    for run in runs:
        if is_finished(run.out, run.steps):
            run.state, run.skipped = "done", True

    started = not ray.is_initialized()
    context = None
    if started and opts.address is None:
        # "local": a new instance on this machine, even where a stale
        # /tmp/ray/ray_current_cluster names one that is gone
        context = ray.init(address="local", num_cpus=os.cpu_count(), include_dashboard=False,
                           log_to_driver=False)
    elif started:
        context = ray.init(address=opts.address, log_to_driver=False)
    print(f"Ray logs (each run's worker output in worker-*.out/.err): "
          f"{_logs_dir(context, opts.address)}", file=stream, flush=True)

    task = ray.remote(_attempt)
    train = train or _train
    workers = opts.out / WORKERS_DIR
    workers.mkdir(parents=True, exist_ok=True)
    driver = socket.gethostname()
    marker = _write_marker(workers, driver)
    pending: dict[Any, Run] = {}

    def status_path(run: Run) -> Path:
        return workers / f"{task_dir_name(run.env)}-seed-{run.seed}.json"

    def submit(run: Run) -> None:
        run.attempts += 1
        ref = task.options(num_cpus=opts.cpus_per_run, num_gpus=opts.gpus_per_run,
                           max_retries=0, name=f"pretrain {run.name}").remote(
            train, opts.run_argv(run), str(status_path(run)), str(marker), driver,
            run.attempts, opts.threads)
        pending[ref] = run

    def started_attempt(run: Run) -> int:
        try:
            return int(json.loads(status_path(run).read_text())["attempt"])
        except (OSError, ValueError, KeyError):
            return 0

    def failure(run: Run, error: str) -> None:
        run.error = error
        if run.attempts <= opts.max_retries:
            run.state = "retrying"
            printer.note(f"{run.name}: {error}; retry {run.attempts}/{opts.max_retries} "
                         "from its last checkpoint")
            submit(run)
        else:
            run.state = "failed"
            printer.note(f"{run.name} failed after {run.attempts} attempts: {error}")

    def stop(reason: str) -> None:
        for ref in pending:
            ray.cancel(ref)  # runs the SIGINT handler in the worker: the run saves, then ends
        ray.wait(list(pending), num_returns=len(pending), timeout=60)
        printer.note(reason)

    printer = _Printer(stream)
    for run in runs:
        if not run.skipped:
            status_path(run).unlink(missing_ok=True)
            submit(run)
    unshared: str | None = None
    shown = -math.inf
    try:
        while pending and unshared is None:
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=opts.poll_s)
            if ready and len(ready) < len(pending):  # and all the others finished by now
                rest = [ref for ref in pending if ref != ready[0]]
                ready += ray.wait(rest, num_returns=len(rest), timeout=0)[0]
            for ref in ready:
                run = pending.pop(ref)
                try:
                    outcome = ray.get(ref)
                except ray.exceptions.RayError as exc:  # crash, killed worker, lost node
                    failure(run, _short(exc))
                    continue
                if outcome["status"] == "done":
                    run.state, run.error = "done", None
                elif outcome["status"] == "interrupted":  # SIGTERM: preempted
                    failure(run, f"stopped by a signal at env step {outcome['env_step']}")
                elif outcome["status"] == "unshared":
                    run.state, run.error = "failed", outcome["error"]
                    unshared = unshared or outcome["error"]
                else:
                    run.state, run.error = "failed", outcome["error"]
                    printer.note(f"{run.name} failed, not retried: {run.error}")
            # the progress lines read every run's files: once per poll, not once per result
            if time.monotonic() - shown >= opts.poll_s or not pending:
                for run in pending.values():
                    if run.state != "running" and started_attempt(run) == run.attempts:
                        run.state = "running"
                printer.show([_status_line(run, opts.max_retries) for run in runs])
                shown = time.monotonic()
        if unshared is not None:
            stop("stopping the sweep: a worker cannot see the sweep directory")
            for run in pending.values():
                run.state = "failed"
            raise SharedStorageError(unshared)
    except KeyboardInterrupt:
        stop("interrupted: the same command resumes the unfinished runs")
        raise
    finally:
        marker.unlink(missing_ok=True)
        if started:
            ray.shutdown()
    printer.show([_status_line(run, opts.max_retries) for run in runs])
    try:
        summarize(opts.out, stream=stream)
    except FileNotFoundError as exc:
        printer.note(f"no summary: {exc}")
    return runs


def _short(exc: BaseException) -> str:
    """The gist of a Ray error: its class and the last line of its message."""
    lines = [line for line in str(exc).strip().splitlines() if line.strip()]
    return f"{type(exc).__name__}: {lines[-1].strip() if lines else ''}"


# ------------------------------------------------------------------------------------ CLI
def main(argv: Sequence[str] | None = None) -> int:
    """Runs the sweep CLI; returns the exit code (1 when a run failed, 2 when a worker cannot
    see the sweep directory, 130 on Ctrl-C)."""
    opts = parse_args(argv)
    if isinstance(opts, Path):
        try:
            summarize(opts)
        except FileNotFoundError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        return 0
    try:
        runs = run_sweep(opts)
    except KeyboardInterrupt:
        return 130
    except SharedStorageError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    failed = [run for run in runs if run.state == "failed"]
    done = sum(run.state == "done" for run in runs)
    skipped = sum(run.skipped for run in runs)
    print(f"{done} of {len(runs)} runs done ({skipped} already finished, skipped); "
          f"{len(failed)} failed" + "".join(f"\n  failed: {run.name} ({run.env}), see above"
                                            for run in failed))
    return 1 if failed else 0
