"""Updates per second of the full TCRL update (consistency + critic + actor + EMAs) at the
paper's sizes, beside its FLOP count and the fp32 matmul rate measured in the same run.

    python benchmarks/update_throughput.py --obs-dim 5 --act-dim 1
    python benchmarks/update_throughput.py --obs-dim 223 --act-dim 38 --bf16

The last line printed is ``updates/s X``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from op_profile import breakdown
from provenance import describe

from pretrain.agent import Agent
from pretrain.buffer import ReplayBuffer


def matmul_gflops(n: int = 2048, repeats: int = 10) -> float:
    """fp32 GFLOP/s of an ``n x n`` matrix product."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    torch.mm(a, b)
    start = time.perf_counter()
    for _ in range(repeats):
        torch.mm(a, b)
    return 2 * n**3 * repeats / (time.perf_counter() - start) / 1e9


def update_flops(obs_dim: int, act_dim: int, latent: int, hidden: int, batch: int,
                 horizon: int) -> float:
    """Matrix-product FLOPs of one update (forward = 2*in*out per row, backward = 2x forward)."""
    def mlp(i: int, o: int) -> int:
        return 2 * (i * hidden + hidden * hidden + hidden * o)
    enc, za = mlp(obs_dim, latent), latent + act_dim
    dyn_rew = mlp(za, latent) + mlp(za, 1)
    actor = 2 * (latent * hidden + hidden * hidden + hidden * act_dim)
    critic = 2 * (za * hidden + 2 * (hidden * hidden + hidden))
    flops = 3 * batch * enc + horizon * batch * enc          # online enc (fwd+bwd) + targets
    flops += 3 * horizon * batch * dyn_rew                   # rollout fwd+bwd
    flops += 2 * batch * enc                                 # encode o_t, o_{t+n} for the policy
    flops += batch * (actor + critic)                        # target
    flops += 3 * batch * critic                              # critic fwd+bwd
    flops += 3 * batch * (actor + critic)                    # actor loss fwd+bwd (through critic)
    return float(flops)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--obs-dim", type=int, default=5)
    p.add_argument("--act-dim", type=int, default=1)
    p.add_argument("--latent-dim", type=int, default=50)
    p.add_argument("--hidden", type=int, default=512)
    p.add_argument("--batch", type=int, default=512)
    p.add_argument("--horizon", type=int, default=5)
    p.add_argument("--updates", type=int, default=40)
    p.add_argument("--bf16", action="store_true")
    p.add_argument("--profile", action="store_true",
                   help="also print where an update's time goes (torch profiler)")
    args = p.parse_args()

    torch.manual_seed(0)
    agent = Agent((args.obs_dim,), args.act_dim, latent_dim=args.latent_dim,
                  hidden_dim=args.hidden, horizon=args.horizon, bf16=args.bf16)
    buffer = ReplayBuffer((args.obs_dim,), args.act_dim, horizon=args.horizon, capacity=20_000)
    rng = np.random.default_rng(0)
    for _ in range(20):  # 20 episodes of 500 steps
        buffer.start_episode(rng.standard_normal(args.obs_dim))
        for t in range(500):
            buffer.add(rng.uniform(-1, 1, args.act_dim), float(rng.random()),
                       rng.standard_normal(args.obs_dim), False, t == 499)
    gen = torch.Generator().manual_seed(0)
    for _ in range(5):
        agent.update(buffer.sample(args.batch, gen), std=0.5, generator=gen)
    times = []
    for _ in range(args.updates):
        start = time.perf_counter()
        agent.update(buffer.sample(args.batch, gen), std=0.5, generator=gen)
        times.append(time.perf_counter() - start)
    rate = matmul_gflops()
    flops = update_flops(args.obs_dim, args.act_dim, args.latent_dim, args.hidden, args.batch,
                         args.horizon)
    median = float(np.median(times))
    print(describe())
    print(f"shape obs {args.obs_dim} act {args.act_dim} latent {args.latent_dim} hidden "
          f"{args.hidden} batch {args.batch} H {args.horizon} bf16 {args.bf16}")
    print(f"fp32 matmul GFLOP/s {rate:.0f}")
    print(f"update GFLOP {flops / 1e9:.1f}  (fp32 floor {flops / 1e9 / rate * 1e3:.0f} ms, "
          f"{rate * 1e9 / flops:.1f} updates/s)")
    print(f"update ms median {median * 1e3:.1f}  p10 {np.percentile(times, 10) * 1e3:.1f}  "
          f"p90 {np.percentile(times, 90) * 1e3:.1f}")
    if args.profile:
        print(breakdown(lambda: agent.update(buffer.sample(args.batch, gen), std=0.5,
                                             generator=gen), 5))
    print(f"updates/s {1 / median:.2f}")


if __name__ == "__main__":
    main()
