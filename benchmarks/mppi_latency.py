"""Latency of one MPPI action at the paper's settings, against the fp32 matmul floor, and of
each named preset at one thread.

Builds a TCRL world model at paper sizes (latent 50, hidden 512x512), with a DDPG actor and
critic of the same width (``--no-policy``: without them), saves and reloads it as a checkpoint,
and prints: the fp32 matmul rate of a big ``torch.mm``, the FLOP count of one plan (dynamics +
reward MLPs over population x horizon x iterations rows), the floor = FLOP / rate, and the
measured seconds per action for one observation and for a batch of observations planned
together. Then, at one thread and batch 1, the milliseconds per action of every preset of
``MPPIController.from_preset`` (``paper`` first, so the cheaper ones stand next to it in the
same run; a preset guides the plan where the checkpoint holds an actor and critic). The last
line is ``seconds/action X`` (one observation, the settings above).

Usage:
    python benchmarks/mppi_latency.py [--obs-dim 5] [--act-dim 1] [--latent-dim 50] [--batch 8]
        [--presets paper,fast,realtime] [--preset-actions 20] [--no-policy]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np
import torch
from op_profile import breakdown
from provenance import describe

from latentwrap.checkpoint.format import Checkpoint, load_checkpoint, save_checkpoint
from latentwrap.model import WorldModel
from latentwrap.planner.controller import MPPIController
from latentwrap.planner.settings import PRESETS
from latentwrap.policy import Actor, Critic


def matmul_rate(m: int, k: int, n: int, repeats: int, device: torch.device) -> float:
    """Best fp32 ``torch.mm`` rate of ``(m, k) @ (k, n)`` over ``repeats`` timings, in GFLOP/s."""
    a = torch.randn(m, k, device=device)
    b = torch.randn(k, n, device=device)
    calls = max(1, int(2e9 // (2 * m * k * n)))  # time at least ~2 GFLOP per repeat

    def run() -> None:
        for _ in range(calls):
            torch.mm(a, b)

    run()
    best = 0.0
    for _ in range(repeats):
        best = max(best, 2 * m * k * n * calls / timed(run, device) / 1e9)
    return best


def timed(fn: Callable[[], object], device: torch.device) -> float:
    """Wall seconds of one call, synchronising CUDA when used."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    start = time.perf_counter()
    fn()
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    return time.perf_counter() - start


def linear_flops(dims: list[int]) -> int:
    """FLOP per row of an MLP with these layer widths: ``2 * in * out`` per Linear."""
    return sum(2 * d_in * d_out for d_in, d_out in zip(dims[:-1], dims[1:], strict=True))


def preset_latencies(ckpt: Checkpoint, names: list[str], obs: np.ndarray, actions: int,
                     device: str, precision: str = "float32"
                     ) -> list[tuple[str, float, MPPIController]]:
    """``(name, median seconds per action, planner)`` of each preset, at one thread, batch 1."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        out = []
        for name in names:
            planner = MPPIController.from_preset(ckpt, name, device=device, seed=0,
                                                 precision=precision)
            for _ in range(2):  # warm-up
                planner.act(obs)
            seconds = statistics.median(timed(lambda p=planner: p.act(obs), planner.device)
                                        for _ in range(actions))
            out.append((name, seconds, planner))
        return out
    finally:
        torch.set_num_threads(threads)


def describe_planner(planner: MPPIController) -> str:
    return (f"horizon {planner.horizon}, population {planner.population}, elites "
            f"{planner.elites}, iterations {planner.iterations}, noise_beta {planner.noise_beta:g}"
            f", keep_elites {planner.keep_elites:g}, policy samples {planner.num_policy_samples}"
            f", rollouts in {planner.precision}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--obs-dim", type=int, default=5)
    parser.add_argument("--act-dim", type=int, default=1)
    parser.add_argument("--latent-dim", type=int, default=50)
    parser.add_argument("--hidden", type=int, default=512)
    parser.add_argument("--horizon", type=int, default=12)
    parser.add_argument("--population", type=int, default=512)
    parser.add_argument("--elites", type=int, default=64)
    parser.add_argument("--iterations", type=int, default=6)
    parser.add_argument("--batch", type=int, default=8, help="observations planned together")
    parser.add_argument("--actions", type=int, default=10, help="timed actions (after warm-up)")
    parser.add_argument("--mm-size", type=int, default=2048)
    parser.add_argument("--threads", type=int, default=None, help="torch.set_num_threads")
    parser.add_argument("--device", default="auto")
    parser.add_argument("--profile", action="store_true",
                        help="also print where one action's time goes (torch profiler)")
    parser.add_argument("--presets", default=",".join(PRESETS),
                        help="comma-separated presets timed at one thread, batch 1 ('' skips)")
    parser.add_argument("--preset-actions", type=int, default=20,
                        help="timed actions per preset (after warm-up)")
    parser.add_argument("--precision", default="float32", choices=("float32", "bfloat16", "auto"),
                        help="MPPIController's precision: the rollouts' arithmetic")
    parser.add_argument("--no-policy", action="store_true",
                        help="store no actor/critic, so no preset guides the plan")
    args = parser.parse_args()
    presets = [p for p in args.presets.split(",") if p]
    unknown = [p for p in presets if p not in PRESETS]
    if unknown:
        parser.error(f"unknown preset(s) {unknown}; choose from {sorted(PRESETS)}")

    if args.threads is not None:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = WorldModel(
        (args.obs_dim,), args.act_dim, latent_dim=args.latent_dim,
        hidden_dims=(args.hidden, args.hidden),
    )
    obs_space = gym.spaces.Box(-np.inf, np.inf, (args.obs_dim,), np.float32)
    act_space = gym.spaces.Box(-1.0, 1.0, (args.act_dim,), np.float32)
    tensors = {}
    if not args.no_policy:
        for name, net in (("actor", Actor(args.latent_dim, args.act_dim, args.hidden)),
                          ("critic", Critic(args.latent_dim, args.act_dim, args.hidden))):
            tensors |= {f"{name}.{k}": v for k, v in net.state_dict().items()}
    with tempfile.TemporaryDirectory() as tmp:
        path = save_checkpoint(tmp, model, observation_space=obs_space, action_space=act_space,
                               tensors=tensors)
        ckpt = load_checkpoint(path)
    planner = MPPIController(
        ckpt, horizon=args.horizon, population=args.population, elites=args.elites,
        iterations=args.iterations, device=args.device, seed=0, precision=args.precision,
    )
    device = planner.device
    print(describe())
    print(f"device {device}")
    print(
        f"settings: obs {args.obs_dim}, action {args.act_dim}, latent {args.latent_dim}, hidden "
        f"{args.hidden}x{args.hidden}, horizon {args.horizon}, population {args.population}, "
        f"elites {args.elites}, iterations {args.iterations}, rollouts in {planner.precision}"
    )

    # FLOP per action, from the layer sizes.
    za = args.latent_dim + args.act_dim
    per_row_dyn = linear_flops([za, args.hidden, args.hidden, args.latent_dim])
    per_row_rew = linear_flops([za, args.hidden, args.hidden, 1])
    rows = args.population * args.horizon * args.iterations
    flop = rows * (per_row_dyn + per_row_rew)
    # The planner skips the last step's dynamics (its latent is unused without a critic).
    executed = flop - args.population * args.iterations * per_row_dyn

    size = args.mm_size
    rate = matmul_rate(size, size, size, 8, device)
    floor = flop / (rate * 1e9)
    print(f"fp32 matmul rate {rate:.1f} GFLOP/s (best of 8, torch.mm {size}x{size}x{size})")
    shaped = matmul_rate(args.population, args.hidden, args.hidden, 8, device)
    print(f"fp32 matmul rate at the planner's shape {shaped:.1f} GFLOP/s "
          f"(torch.mm {args.population}x{args.hidden}x{args.hidden}; floor there "
          f"{flop / (shaped * 1e9):.4f} s/action)")
    print(f"FLOP/action {flop / 1e9:.2f} GFLOP ({rows} rows of dynamics + reward; "
          f"{executed / 1e9:.2f} GFLOP executed, last-step dynamics skipped)")
    print(f"floor {floor:.4f} s/action")

    rng = np.random.default_rng(0)
    one = rng.standard_normal(args.obs_dim).astype(np.float32)
    many = rng.standard_normal((args.batch, args.obs_dim)).astype(np.float32)

    def median_seconds(obs: np.ndarray) -> float:
        for _ in range(2):  # warm-up
            planner.act(obs)
        return statistics.median(timed(lambda: planner.act(obs), device)
                                 for _ in range(args.actions))

    single = median_seconds(one)
    batch = median_seconds(many)
    print(f"batch {args.batch}: {batch:.4f} s/plan, {batch / args.batch:.4f} s/action per env, "
          f"{batch / (args.batch * floor):.2f}x floor")
    print(f"one observation: {single / floor:.2f}x floor, "
          f"{flop / single / 1e9:.1f} GFLOP/s achieved")
    if args.profile:
        print(breakdown(lambda: planner.act(one), 3))
    if presets:
        print(f"presets at 1 thread, batch 1 (median of {args.preset_actions} actions; "
              f"{'no actor/critic' if args.no_policy else 'actor and critic stored'}):")
        timings = preset_latencies(ckpt, presets, one, args.preset_actions, args.device,
                                   args.precision)
        base = dict((n, s) for n, s, _ in timings).get("paper")
        for name, seconds, preset_planner in timings:
            ratio = f", {base / seconds:.1f}x faster than paper" if base and name != "paper" else ""
            print(f"  preset {name}: {1000 * seconds:.2f} ms/action{ratio} "
                  f"({describe_planner(preset_planner)})")
    print(f"seconds/action {single:.4f}")


if __name__ == "__main__":
    main()
