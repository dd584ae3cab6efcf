"""The updates' precision: float32 by default, bf16 autocast when asked, and whether the
hardware runs bf16 natively.

float32 is the default everywhere (``--bf16`` asks for bf16 autocast, ``--fp32`` forces
float32); what is known of bf16's learning against float32's is in ``docs/results.md``. Where
the hardware has no bf16 arithmetic, bf16 autocast is emulated and can be slower than float32,
so the pipeline warns: a CUDA GPU with bf16 support, or a CPU with the ``amx_bf16`` or
``avx512_bf16`` flag, runs it natively.

Example:
    >>> isinstance(native_bf16("cpu"), bool)
    True
"""

from __future__ import annotations

import torch

from latentwrap.device import BF16_CPU_FLAGS, CPU_FLAGS_OF_INTEREST, cpu_flags, native_bf16

__all__ = ["BF16_CPU_FLAGS", "CPU_FLAGS_OF_INTEREST", "bf16_warning", "cpu_flags",
           "native_bf16"]

def bf16_warning(bf16: bool, device: str | torch.device) -> str | None:
    """The warning to print when bf16 is asked for on ``device`` without native bf16, else
    ``None``."""
    device = torch.device(device)
    if not bf16 or native_bf16(device):
        return None
    if device.type == "cpu":
        have = ", ".join(f for f in CPU_FLAGS_OF_INTEREST if f in cpu_flags()) or "none of them"
        where = (f"this CPU has no {' or '.join(BF16_CPU_FLAGS)} (of "
                 f"{', '.join(CPU_FLAGS_OF_INTEREST)} it has {have})")
    else:
        where = f"{device} has no native bf16"
    return (f"bf16 is forced but {where}: bf16 autocast is emulated there and can run several "
            "times slower than fp32; drop --bf16 (or pass --fp32) to train in fp32")
