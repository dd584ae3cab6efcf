"""Updates per second of the full TCRL update (consistency + critic + actor + EMAs) at the
paper's sizes, beside its FLOP count and the fp32 matmul rate measured in the same run.

    python benchmarks/update_throughput.py --obs-dim 5 --act-dim 1
    python benchmarks/update_throughput.py --obs-dim 223 --act-dim 38 --bf16

Each timed update is the pipeline's: a replay batch sampled on the host, moved to the device
(``--device auto``: CUDA when present) in one copy per tensor, the update, and, on CUDA, its
metrics left on the device (read back once per 50 updates, as the pipeline logs). With neither
``--fp32`` nor ``--bf16`` it measures the pipeline's default precision (fp32); either flag forces
one. It prints the CPU's model and the flags that decide bf16 speed (avx2, avx512f, avx512_bf16,
amx_bf16), and the precision used. On CUDA each timed update ends with a synchronisation, so
its time is the GPU's. With ``--compile`` the update's losses run through ``torch.compile``
(``Config.compile``); the first update, which compiles them, is timed apart (``compile s``, the
first update's time less a steady update's), and the steady updates/s come after the warm-up as
without it. Inductor caches compiled kernels on disk (``TORCHINDUCTOR_CACHE_DIR``), so a second
run of the same shapes compiles faster. ``--fuse-heads`` runs the first layers of nets that read
the same input as one product (``Config.fuse_heads``). With ``--plain`` the plain form of the
update (not compiled, no fused heads, the same precision) is timed too, alternating update by
update with this one, and the ratio printed. The last line printed is
``updates/s X``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from op_profile import breakdown
from provenance import cpu_model, describe

from latentwrap.device import CPU_FLAGS_OF_INTEREST, cpu_flags, native_bf16, resolve_device
from pretrain.agent import Agent
from pretrain.config import Config
from pretrain.data.buffer import ReplayBuffer
from pretrain.metrics import LazyMetrics, lazy_by_default
from pretrain.precision import bf16_warning

#: updates between two read-backs of the pipeline's lazy metrics (100 agent steps / 2)
READ_BACK_EVERY = 50


def synchronize(device: torch.device) -> None:
    """Waits for the device's queued work (CUDA); nothing elsewhere."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def matmul_gflops(n: int = 2048, repeats: int = 10, device: torch.device | None = None) -> float:
    """fp32 GFLOP/s of an ``n x n`` matrix product on ``device`` (the CPU by default)."""
    device = device or torch.device("cpu")
    a, b = torch.randn(n, n, device=device), torch.randn(n, n, device=device)
    torch.mm(a, b)
    synchronize(device)
    start = time.perf_counter()
    for _ in range(repeats):
        torch.mm(a, b)
    synchronize(device)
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


def flags_report(device: torch.device) -> str:
    """The CPU flags that decide bf16 speed, and whether ``device`` runs bf16 natively."""
    flags = cpu_flags()
    have = ", ".join(f"{f} {'yes' if f in flags else 'no'}" for f in CPU_FLAGS_OF_INTEREST)
    native = "yes" if native_bf16(device) else "no"
    return f"cpu flags: {have}; native bf16 on {device}: {native}"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--obs-dim", type=int, default=5)
    p.add_argument("--act-dim", type=int, default=1)
    p.add_argument("--latent-dim", type=int, default=50)
    p.add_argument("--hidden", type=int, default=512)
    p.add_argument("--batch", type=int, default=512)
    p.add_argument("--horizon", type=int, default=5)
    p.add_argument("--updates", type=int, default=40)
    p.add_argument("--device", default="auto", help="auto (CUDA when present), cpu, cuda, ...")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--matmul-size", type=int, default=2048,
                   help="n of the n x n product whose rate gives the floor")
    precision = p.add_mutually_exclusive_group()
    precision.add_argument("--bf16", action="store_true", help="force bf16 autocast")
    precision.add_argument("--fp32", action="store_true", help="force float32")
    p.add_argument("--compile", action="store_true",
                   help="torch.compile the update's losses (Config.compile)")
    p.add_argument("--fuse-heads", action="store_true",
                   help="one product for the first layers of nets that read the same input "
                        "(Config.fuse_heads)")
    p.add_argument("--plain", action="store_true",
                   help="also time the plain form (no fused heads, not compiled, same precision) "
                        "interleaved with this one, and print the ratio")
    p.add_argument("--profile", action="store_true",
                   help="also print where an update's time goes (torch profiler)")
    args = p.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    device = resolve_device(args.device)
    bf16 = True if args.bf16 else False if args.fp32 else Config().bf16
    forced = " (forced)" if args.bf16 or args.fp32 else " (the pipeline's default)"
    lazy = lazy_by_default(device)

    def make_agent(compile: bool, fuse_heads: bool) -> Agent:
        torch.manual_seed(0)
        return Agent((args.obs_dim,), args.act_dim, latent_dim=args.latent_dim,
                     hidden_dim=args.hidden, horizon=args.horizon, bf16=bf16, compile=compile,
                     fuse_heads=fuse_heads, device=device)

    agent = make_agent(args.compile, args.fuse_heads)
    plain = make_agent(False, False) if args.plain else None
    buffer = ReplayBuffer((args.obs_dim,), args.act_dim, horizon=args.horizon, capacity=20_000)
    rng = np.random.default_rng(0)
    for _ in range(20):  # 20 episodes of 500 steps
        buffer.start_episode(rng.standard_normal(args.obs_dim))
        for t in range(500):
            buffer.add(rng.uniform(-1, 1, args.act_dim), float(rng.random()),
                       rng.standard_normal(args.obs_dim), False, t == 499)
    sample_gen = torch.Generator().manual_seed(0)
    noise_gen = sample_gen if device.type == "cpu" else torch.Generator(device).manual_seed(0)
    watch = LazyMetrics()

    def update(agent: Agent = agent) -> None:
        batch = buffer.sample(args.batch, sample_gen).to(device)
        metrics = agent.update(batch, std=0.5, generator=noise_gen, lazy=lazy)
        if lazy:
            watch.record(metrics, 0)
            if watch.pending >= READ_BACK_EVERY:
                watch.check()

    start = time.perf_counter()
    update()  # with --compile: compiles forward and backward of every stage
    synchronize(device)
    first = time.perf_counter() - start
    for _ in range(4):
        update()
        if plain is not None:
            update(plain)
    synchronize(device)
    times, plain_times = [], []
    for _ in range(args.updates):
        for who, out in ((agent, times), (plain, plain_times)):
            if who is None:
                continue
            start = time.perf_counter()
            update(who)
            synchronize(device)
            out.append(time.perf_counter() - start)
    watch.check()
    rate = matmul_gflops(args.matmul_size, device=device)
    flops = update_flops(args.obs_dim, args.act_dim, args.latent_dim, args.hidden, args.batch,
                         args.horizon)
    median = float(np.median(times))
    print(describe())
    print(f"cpu {cpu_model()}")
    print(flags_report(device))
    print(f"precision {Config(bf16=bf16).precision}{forced} on {device}"
          f"{', metrics read back every 50 updates' if lazy else ''}")
    warning = bf16_warning(bf16, device)
    if warning:
        print(f"warning: {warning}")
    print(f"shape obs {args.obs_dim} act {args.act_dim} latent {args.latent_dim} hidden "
          f"{args.hidden} batch {args.batch} H {args.horizon} bf16 {bf16} compile {args.compile} "
          f"fuse_heads {args.fuse_heads}")
    print(f"fp32 matmul GFLOP/s {rate:.0f} ({device})")
    print(f"update GFLOP {flops / 1e9:.1f}  (fp32 floor {flops / 1e9 / rate * 1e3:.0f} ms, "
          f"{rate * 1e9 / flops:.1f} updates/s)")
    if args.compile:
        state = ("compiled" if agent.losses.active
                 else f"fell back to eager: {agent.losses.failure}")
        print(f"compile {state}; first update s {first:.1f}, compile s {first - median:.1f}")
    print(f"update ms median {median * 1e3:.1f}  p10 {np.percentile(times, 10) * 1e3:.1f}  "
          f"p90 {np.percentile(times, 90) * 1e3:.1f}")
    if plain_times:
        plain_median = float(np.median(plain_times))
        print(f"plain form updates/s {1 / plain_median:.2f} (ms median {plain_median * 1e3:.1f}); "
              f"this path {plain_median / median:.2f}x")
    if args.profile:
        print(breakdown(update, 5))
    print(f"updates/s {1 / median:.2f}")


if __name__ == "__main__":
    main()
