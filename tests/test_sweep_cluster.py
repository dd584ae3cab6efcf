"""``python -m pretrain.sweep --address`` on a multi-node Ray cluster on this machine: runs that
land on several nodes, a node removed with a run on it, and a sweep directory the workers cannot
see.

:func:`pretrain.sweep.cluster.local_cluster` (Ray's ``Cluster`` harness) starts a head (no CPUs,
so that it trains nothing and is never the node removed) and two one-CPU nodes, each a raylet of
its own, all bound to 127.0.0.1: nothing here listens on or reaches another address. Where this
process may make mount namespaces (root, ``unshare``), a third node runs in one of its own with
an empty tmpfs over the sweep directory: a node whose disk is not the launching machine's.
"""

from __future__ import annotations

import csv
import io
import json
import os
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from pretrain.resume import load_state
from pretrain.sweep import MARKER_PREFIX, WORKERS_DIR, Run, main, parse_args, run_sweep
from pretrain.sweep import runner as sweep_runner
from pretrain.sweep.cluster import local_cluster
from pretrain.trainer import RESUME_FILE

TINY = ["--eval-every", "200", "--eval-episodes", "1", "--set", "hidden_dim=16",
        "--set", "batch_size=16", "--set", "latent_dim=8", "--set", "seed_episodes=1",
        "--poll", "0.2"]


@pytest.fixture(scope="module")
def cluster() -> Iterator[tuple[Any, list[Any]]]:
    """A head without CPUs and two one-CPU nodes; yields the cluster and the two nodes."""
    pytest.importorskip("ray")
    with local_cluster(nodes=2) as (cluster, nodes):
        yield cluster, nodes


def eval_rows(run_dir: Path) -> list[dict[str, str]]:
    with open(run_dir / "eval.csv", newline="") as f:
        return list(csv.DictReader(f))


def status(out: Path, run: str) -> dict[str, Any] | None:
    """The ``workers/<task>-seed-<S>.json`` record of ``run`` (``Pendulum-v1/seed-1``)."""
    path = out / WORKERS_DIR / f"{run.replace('/', '-')}.json"
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None  # not there yet, or caught mid-write


def alive(pid: int) -> bool:
    """Whether process ``pid`` exists and is not a zombie."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return False
    return fields[0] not in ("Z", "X")


def wait_for(condition: Any, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"{what} within {timeout:.0f} s"
        time.sleep(0.05)


def test_runs_land_on_both_nodes_and_a_removed_node_loses_no_run(
        cluster: tuple[Any, list[Any]], tmp_path: Path) -> None:
    cl, nodes = cluster
    steps, seeds = 1000, (1, 2, 3)
    names = [f"Pendulum-v1/seed-{s}" for s in seeds]
    result: dict[str, Any] = {}

    def drive() -> None:
        printed = io.StringIO()
        result["runs"] = run_sweep(parse_args([
            "--env", "Pendulum-v1", "--seed", *map(str, seeds), "--steps", str(steps),
            "--out", str(tmp_path), "--address", cl.address, *TINY]), stream=printed)
        result["printed"] = printed.getvalue()

    thread = threading.Thread(target=drive, daemon=True)
    thread.start()
    # Two one-CPU nodes: the first two runs start at once, one on each node.
    records: dict[str, dict[str, Any]] = {}

    def two_running() -> bool:
        records.update({n: r for n in names if (r := status(tmp_path, n))})
        return len({r["node"] for r in records.values()}) >= 2

    wait_for(two_running, 300, "two runs started on two nodes")
    node_ids = {node.node_id for node in nodes}
    assert {r["node"] for r in records.values()} <= node_ids  # never the CPU-less head
    victim_name, victim = next(iter(records.items()))
    run_dir = tmp_path / victim_name

    def two_evaluations() -> bool:  # the first one's row has its resume state by then
        return (run_dir / "eval.csv").is_file() and len(eval_rows(run_dir)) >= 2

    wait_for(two_evaluations, 300, f"{victim_name} wrote two evaluations")
    seen = eval_rows(run_dir)
    lost = next(node for node in nodes if node.node_id == victim["node"])
    cl.remove_node(lost)
    wait_for(lambda: not alive(victim["pid"]), 30, "the removed node's worker exited")
    thread.join(timeout=240)
    assert not thread.is_alive(), "the sweep did not finish within 240 s of the node's removal"

    runs: list[Run] = result["runs"]
    printed = result["printed"]
    assert int(seen[-1]["env_step"]) < steps  # the node went while the run was training
    assert [(r.name, r.state) for r in runs] == [(n, "done") for n in names], printed
    assert {r.name: r.attempts for r in runs} == {n: 1 + (n == victim_name) for n in names}
    assert printed.count(f"{victim_name}: ") == 1 and "retry 1/3 from its last checkpoint" in (
        printed)
    retried = status(tmp_path, victim_name)
    assert retried is not None and retried["attempt"] == 2
    assert retried["node"] in node_ids - {lost.node_id}  # started again on the live node
    for run in runs:
        rows = eval_rows(run.out)  # every evaluation once, in order: none lost or duplicated
        assert [int(r["env_step"]) for r in rows] == list(range(200, steps + 1, 200)), run.name
        assert load_state(run.out / RESUME_FILE)[1]["counters"]["env_step"] == steps
        with open(run.out / "episodes.csv", newline="") as f:
            episodes = [int(row["env_step"]) for row in csv.DictReader(f)]
        assert episodes == list(range(200, steps + 1, 200)), run.name
    # Resumed from its checkpoint, not started over: the rows before the loss are the same rows,
    # wall times included (the newest may have been written after its state).
    assert len(seen) >= 2 and eval_rows(run_dir)[:len(seen) - 1] == seen[:-1]
    with open(tmp_path / "summary" / "Pendulum-v1.csv", newline="") as f:
        summary = list(csv.DictReader(f))
    assert [(r["env_step"], r["n"]) for r in summary] == [
        (str(step), "3") for step in range(200, steps + 1, 200)]
    assert "## Pendulum-v1 (seeds 1, 2, 3)" in (tmp_path / "summary" / "summary.md").read_text()
    assert not list((tmp_path / WORKERS_DIR).glob(f"{MARKER_PREFIX}*"))  # the marker went


def test_a_sweep_directory_the_workers_cannot_see_stops_the_sweep_naming_it(
        cluster: tuple[Any, list[Any]], tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture) -> None:
    cl, _ = cluster
    out = tmp_path / "sweep"

    def marker_elsewhere(workers: Path, driver: str) -> Path:
        # As without shared storage: the marker is on the launching machine's disk alone, so
        # the workers, looking in the sweep directory they see, do not find it there.
        return workers / f"{MARKER_PREFIX}written-on-{driver}-only"

    monkeypatch.setattr(sweep_runner, "_write_marker", marker_elsewhere)
    start = time.monotonic()
    code = main(["--env", "Pendulum-v1", "--seed", "1", "2", "--steps", "200",
                 "--out", str(out), "--address", cl.address, *TINY])
    elapsed = time.monotonic() - start
    err = capsys.readouterr().err
    assert code == 2, err
    assert f"error: the sweep directory {out} is not visible from Ray node " in err
    assert "Put --out on storage that every node and the launching machine share" in err
    # stops at the first worker's report instead of waiting for files that never appear (a
    # hang guard, generous for a loaded machine: the two runs would take minutes here)
    assert elapsed < 300
    assert not (out / "Pendulum-v1").exists()  # no worker wrote a run, or a record of one
    assert not list((out / WORKERS_DIR).glob("*.json"))


# A node of the cluster in a mount namespace of its own, an empty tmpfs over HIDDEN: its workers
# see HIDDEN as a node without shared storage sees the sweep directory. It prints its node id,
# then runs until its stdin closes. Ray's settings come in the environment (local_cluster's).
BLIND_NODE = """
import sys
from ray._private.node import Node
from ray._private.parameter import RayParams

params = RayParams(gcs_address=sys.argv[1], node_ip_address="127.0.0.1", num_cpus=1,
                   object_store_memory=150 * 1024 * 1024, min_worker_port=0, max_worker_port=0,
                   include_log_monitor=False, node_manager_port=0)
params.dashboard_agent_listen_port = None
node = Node(params, head=False, shutdown_at_exit=False, spawn_reaper=False)
print(node.node_id, flush=True)
sys.stdin.read()
node.kill_all_processes(check_alive=False, allow_graceful=True, wait=True)
"""


def can_unshare_mounts() -> bool:
    if sys.platform != "linux" or os.geteuid() != 0 or shutil.which("unshare") is None:
        return False
    return subprocess.run(["unshare", "-m", "true"], capture_output=True).returncode == 0


@pytest.mark.skipif(not can_unshare_mounts(), reason="needs root and unshare -m (Linux)")
def test_a_node_whose_disk_is_not_the_launching_machines_stops_the_sweep(
        cluster: tuple[Any, list[Any]], tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    # The module's last test: it removes the cluster's other nodes.
    cl, nodes = cluster
    out = tmp_path / "sweep"
    # sh -c SCRIPT HIDDEN CODE ADDRESS: $0 is HIDDEN, $1 the node's code, $2 the address
    script = 'mount -t tmpfs latentwrap-test "$0" && exec "$PYTHON" -c "$1" "$2"'
    blind = subprocess.Popen(
        ["unshare", "-m", "--propagation", "private", "sh", "-c", script, str(tmp_path),
         BLIND_NODE, cl.address], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHON": sys.executable, "PYTHONPATH": os.pathsep.join(sys.path)})
    try:
        blind_id = blind.stdout.readline().strip()
        assert blind_id, "the node in its own mount namespace did not start"
        for node in [n for n in nodes if n in cl.worker_nodes]:
            cl.remove_node(node)  # the blind node alone has CPUs: the runs go there
        code = main(["--env", "Pendulum-v1", "--seed", "1", "--steps", "200",
                     "--out", str(out), "--address", cl.address, *TINY])
    finally:
        blind.stdin.close()
        try:
            blind.wait(timeout=60)
        except subprocess.TimeoutExpired:
            blind.kill()
            raise
    err = capsys.readouterr().err
    assert code == 2, err
    assert (f"error: the sweep directory {out} is not visible from Ray node {blind_id} "
            in err), err
    assert "Put --out on storage that every node and the launching machine share" in err
    assert not (out / "Pendulum-v1").exists() and not list((out / WORKERS_DIR).glob("*"))
