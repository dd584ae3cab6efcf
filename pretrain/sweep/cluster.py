"""A multi-node Ray cluster on this machine, bound to loopback: to try, test and time
``python -m pretrain.sweep --address`` across nodes without a second host.

Each node is a raylet of its own (``ray.cluster_utils.Cluster``, Ray's test harness), so runs are
scheduled across nodes, and a node can be removed with its runs on it, as on a real cluster; the
nodes share this machine's disk, which a real cluster's need not (see ``docs/sweeps.md``).
Nothing listens on or connects to any address but 127.0.0.1.

Example:
    >>> from pretrain.sweep.cluster import local_cluster
    >>> with local_cluster(nodes=2) as (cluster, nodes):  # doctest: +SKIP
    ...     run_sweep(parse_args([..., "--address", cluster.address]))
"""

from __future__ import annotations

import contextlib
import inspect
import os
from collections.abc import Iterator
from typing import Any

__all__ = ["LOOPBACK", "local_cluster"]

LOOPBACK = "127.0.0.1"


@contextlib.contextmanager
def local_cluster(nodes: int = 2, cpus_per_node: int = 1
                  ) -> Iterator[tuple[Any, list[Any]]]:
    """Starts a head without CPUs and ``nodes`` worker nodes; shuts them all down at the end.

    The head trains nothing, so the runs are all on the worker nodes and removing one of those
    (``cluster.remove_node(node)``) never takes the driver's node with it. While the cluster is
    up, this process and the nodes' processes keep Ray from swapping 127.0.0.1 for the
    machine's outward address (which the loopback-bound nodes would not answer on), and the
    nodes run with ``OMP_NUM_THREADS=1`` unless it is set. Token authentication is off: the
    ports are loopback's alone.

    Args:
        nodes: Worker nodes, at least 1.
        cpus_per_node: Ray CPUs of each worker node.

    Yields:
        ``(cluster, worker_nodes)``: ``cluster.address`` is the ``--address`` of a sweep;
        each node's ``node_id`` is what the sweep's ``workers/*.json`` records name.
    """
    if nodes < 1 or cpus_per_node < 1:
        raise ValueError(f"nodes and cpus_per_node must be >= 1, got {nodes}, {cpus_per_node}")
    import ray
    import ray._private.ray_constants as ray_constants
    from ray.cluster_utils import Cluster

    flag_var = getattr(ray_constants, "ENABLE_RAY_CLUSTERS_ENV_VAR",
                       "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER")
    env = {flag_var: "0",
           "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}
    saved_env = {key: os.environ.get(key) for key in env}
    saved_flag = getattr(ray_constants, "ENABLE_RAY_CLUSTER", True)
    os.environ.update(env)
    ray_constants.ENABLE_RAY_CLUSTER = False
    cluster = None
    try:
        # only newer Ray has enable_token_auth; older ones start without token authentication
        auth = ({"enable_token_auth": False}
                if "enable_token_auth" in inspect.signature(Cluster).parameters else {})
        cluster = Cluster(initialize_head=True, **auth, head_node_args={
            "num_cpus": 0, "node_ip_address": LOOPBACK, "include_dashboard": False})
        workers = [cluster.add_node(num_cpus=cpus_per_node, node_ip_address=LOOPBACK)
                   for _ in range(nodes)]
        cluster.wait_for_nodes()
        yield cluster, workers
    finally:
        if cluster is not None:
            ray.shutdown()  # a driver still connected (a failed sweep's) would block the removal
            cluster.shutdown()
        ray_constants.ENABLE_RAY_CLUSTER = saved_flag
        for key, value in saved_env.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
