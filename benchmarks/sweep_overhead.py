"""The sweep's own cost (scheduling, progress, summary) for many tiny runs across several nodes.

    python benchmarks/sweep_overhead.py                       # 10, 100 and 400 runs, 4 nodes
    python benchmarks/sweep_overhead.py --runs 10 100 --nodes 4 --poll 10 0.001 --repeat 5

Starts a Ray cluster of ``--nodes`` one-CPU nodes on this machine
(:func:`pretrain.sweep.cluster.local_cluster`, all on 127.0.0.1), connects to it once, then for
each count of runs times :func:`pretrain.sweep.run_sweep` over two tasks with half the seeds each.
Each run's worker does what a real one does before and after training (it finds the sweep's
marker, writes its ``workers/*.json`` record, returns an outcome) but trains nothing: it writes
a one-row ``eval.csv`` and returns. So the time is the sweep's alone: submitting the runs, Ray
scheduling them onto the nodes and returning their results, the progress lines (every run's
files read at each refresh) and the summary (a CSV and a PNG per task, ``summary.md``).

One sweep of ``--nodes`` runs goes first, untimed apart from its total, to start each node's
worker process (a real sweep pays that once per node too: a few seconds). The sweep refreshes
its progress lines at most once per ``--poll`` seconds (and at the end); the last column is what
one refresh over all the runs costs, which a long sweep pays every ``--poll`` seconds while it
runs. ``--poll`` repeats the counts at other intervals.
"""

from __future__ import annotations

import argparse
import csv
import io
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from provenance import cpu_model, git_revision, load_average

TASKS = ("Pendulum-v1", "MountainCarContinuous-v0")


def stub_train(argv: list[str], threads: int) -> dict[str, Any]:
    """A run that trains nothing: one evaluation row at its last step, so the progress and the
    summary have a file to read, as after a real run."""
    out = Path(argv[argv.index("--out") + 1])
    steps = int(float(argv[argv.index("--steps") + 1]))
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "eval.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["env_step", "eval_return", "episodes", "wall_time_s"])
        writer.writerow([steps, 0.0, 1, 0.0])
    return {"status": "done", "env_step": steps, "interrupted": False}


def cpu_flags() -> str:
    """Which of avx2, avx512f and amx (amx_tile) /proc/cpuinfo lists."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return "?"
    flags = next((line.split(":", 1)[1].split() for line in text.splitlines()
                  if line.startswith("flags")), [])
    return ", ".join(f"{name} {'yes' if flag in flags else 'no'}"
                     for name, flag in (("avx2", "avx2"), ("avx512f", "avx512f"),
                                        ("amx", "amx_tile")))


def timed_sweep(runs: int, poll: float, root: Path) -> tuple[float, float, float, int]:
    """Wall time of one stub sweep of ``runs`` runs, the summary's share of it, the time of one
    progress refresh over its finished runs (all seconds), and the runs done."""
    from pretrain.sweep import runner as sweep  # the module run_sweep looks summarize up in

    summary_s = 0.0
    summarize = sweep.summarize

    def timed_summarize(*args: Any, **kwargs: Any) -> Any:
        nonlocal summary_s
        start = time.perf_counter()
        try:
            return summarize(*args, **kwargs)
        finally:
            summary_s += time.perf_counter() - start

    seeds = [str(s) for s in range(1, max(1, runs // 2) + 1)]
    opts = sweep.parse_args(["--env", *TASKS[:1 if runs == 1 else 2], "--seed", *seeds,
                             "--steps", "1000", "--out", str(root / f"{runs}-{poll}"),
                             "--poll", str(poll)])
    if len(opts.runs()) != runs:
        sys.exit(f"--runs takes 1 or even counts (two tasks, half the seeds each), got {runs}")
    sweep.summarize = timed_summarize
    try:
        start = time.perf_counter()
        done = sweep.run_sweep(opts, stream=io.StringIO(), train=stub_train)
        wall = time.perf_counter() - start
    finally:
        sweep.summarize = summarize
    start = time.perf_counter()  # what the sweep does every --poll seconds while it runs
    sweep._Printer(io.StringIO()).show([sweep._status_line(run, 3) for run in done])
    refresh_s = time.perf_counter() - start
    return wall, summary_s, refresh_s, sum(run.state == "done" for run in done)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", nargs="+", type=int, default=[10, 100, 400])
    p.add_argument("--nodes", type=int, default=4, help="one-CPU worker nodes (default 4)")
    p.add_argument("--poll", nargs="+", type=float, default=[10.0],
                   help="sweep --poll values to time each count at (default 10, the sweep's)")
    p.add_argument("--repeat", type=int, default=3,
                   help="sweeps per count; the table has the median (default 3)")
    args = p.parse_args()

    import ray

    from pretrain.sweep.cluster import local_cluster

    start = time.perf_counter()
    with local_cluster(nodes=args.nodes) as (cluster, _), \
            tempfile.TemporaryDirectory() as tmp:
        up = time.perf_counter() - start
        ray.init(address=cluster.address, log_to_driver=False)
        try:
            warm, *_ = timed_sweep(args.nodes, args.poll[0], Path(tmp) / "warm-up")
            rows = []
            for poll in args.poll:
                for runs in args.runs:
                    timings = []
                    for i in range(args.repeat):
                        *timing, done = timed_sweep(runs, poll, Path(tmp) / str(i))
                        if done != runs:
                            sys.exit(f"{runs - done} of {runs} stub runs did not finish")
                        timings.append(timing)
                    timings.sort()
                    rows.append((runs, poll, *timings[len(timings) // 2]))
                    print(f"  {runs} runs, --poll {poll:g}: "
                          f"{', '.join(f'{t[0]:.2f}' for t in timings)} s", flush=True)
        finally:
            ray.shutdown()

    print(f"cpu: {cpu_model()} ({os.cpu_count()} logical cores; {cpu_flags()}), load average "
          f"{load_average()} at the end; git revision {git_revision()}")
    print(f"cluster: a CPU-less head and {args.nodes} one-CPU nodes on 127.0.0.1, up in "
          f"{up:.1f} s; first sweep of {args.nodes} runs (starts each node's worker): "
          f"{warm:.2f} s")
    print(f"tasks {' '.join(TASKS)}, half the seeds each; each run's worker trains nothing; "
          f"median of {args.repeat} sweeps")
    print()
    print("| runs | --poll s | sweep wall s | of it: summary s | scheduling + progress s "
          "| the same per run ms | one progress refresh ms |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    for runs, poll, wall, summary_s, refresh_s in rows:
        rest = wall - summary_s
        print(f"| {runs} | {poll:g} | {wall:.2f} | {summary_s:.2f} | {rest:.2f} | "
              f"{1000 * rest / runs:.1f} | {1000 * refresh_s:.1f} |")


if __name__ == "__main__":
    main()
