"""Where a benchmark's time goes: torch profiler self-times, matrix products against the rest.

Used by ``update_throughput.py --profile`` and ``mppi_latency.py --profile``; prints lines like

    profile (5 calls): 129.0 ms per call (profiled), matrix products 77.6 ms (60%), ...
"""

from __future__ import annotations

from collections.abc import Callable

from torch.profiler import ProfilerActivity, profile

#: ops whose self time is a dense matrix product (forward or backward).
MATMUL_OPS = ("aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm", "aten::matmul",
              "aten::linear")


def breakdown(fn: Callable[[], object], calls: int, top: int = 8) -> str:
    """Runs ``fn`` ``calls`` times under the profiler; returns the per-call time split by op.

    Example:
        >>> import torch
        >>> a = torch.randn(64, 64)
        >>> report = breakdown(lambda: torch.relu(a @ a), 2)
        >>> report.startswith("profile (2 calls)") and "aten::mm" in report
        True
    """
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(calls):
            fn()
    events = [e for e in prof.key_averages() if e.self_cpu_time_total > 0]
    total = sum(e.self_cpu_time_total for e in events) / calls / 1e3  # ms per call
    matmul = sum(e.self_cpu_time_total for e in events if e.key in MATMUL_OPS) / calls / 1e3
    lines = [f"profile ({calls} calls): {total:.1f} ms per call (profiled), matrix products "
             f"{matmul:.1f} ms ({100 * matmul / total:.0f}%), everything else "
             f"{total - matmul:.1f} ms"]
    for e in sorted(events, key=lambda e: -e.self_cpu_time_total)[:top]:
        ms = e.self_cpu_time_total / calls / 1e3
        lines.append(f"  {e.key:32s} {ms:7.2f} ms per call  {e.count // calls:5d} calls")
    return "\n".join(lines)
