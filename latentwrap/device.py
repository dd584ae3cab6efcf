"""Choosing the torch device: ``"auto"`` is CUDA when present, else CPU; anything else is checked
against the devices this machine has, before any tensor is made. :func:`native_bf16` says
whether a device runs bf16 arithmetic natively (the CPU's flags, the GPU's capability).

Example:
    >>> resolve_device("cpu")
    device(type='cpu')
    >>> resolve_device("tpu")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    ValueError: device 'tpu' is not a torch device; this machine has: auto, cpu...
"""

from __future__ import annotations

from pathlib import Path

import torch

__all__ = ["BF16_CPU_FLAGS", "CPU_FLAGS_OF_INTEREST", "available_devices", "cpu_flags",
           "native_bf16", "read_cpuinfo", "resolve_device"]

#: CPU flags (``/proc/cpuinfo``) under which bf16 matrix products run natively.
BF16_CPU_FLAGS = ("amx_bf16", "avx512_bf16")
#: The flags a speed figure should be read beside.
CPU_FLAGS_OF_INTEREST = ("avx2", "avx512f", "avx512_bf16", "amx_bf16")


def read_cpuinfo() -> str:
    """The text of ``/proc/cpuinfo``, or ``""`` where there is none (not Linux)."""
    try:
        return Path("/proc/cpuinfo").read_text()
    except OSError:
        return ""


def cpu_flags() -> frozenset[str]:
    """The CPU's feature flags: the first ``flags`` line of :func:`read_cpuinfo` (x86).

    Example:
        >>> all(isinstance(flag, str) for flag in cpu_flags())
        True
    """
    for line in read_cpuinfo().splitlines():
        key, sep, value = line.partition(":")
        if sep and key.strip() == "flags":
            return frozenset(value.split())
    return frozenset()


def native_bf16(device: str | torch.device) -> bool:
    """Whether ``device`` runs bf16 arithmetic natively.

    CUDA: the GPU supports bf16 without emulation (compute capability 8.0 and later). CPU: one
    of :data:`BF16_CPU_FLAGS` is in :func:`cpu_flags`. Any other device: ``False``.
    """
    device = torch.device(device)
    if device.type == "cuda":
        if not torch.cuda.is_available():
            return False
        with torch.cuda.device(device):
            return bool(torch.cuda.is_bf16_supported(including_emulation=False))
    if device.type == "cpu":
        return any(flag in cpu_flags() for flag in BF16_CPU_FLAGS)
    return False


def available_devices() -> list[str]:
    """The devices this machine can run on: ``"cpu"``, then each CUDA GPU, MPS and XPU.

    Example:
        >>> available_devices()[0]
        'cpu'
    """
    found = ["cpu"]
    if torch.cuda.is_available():
        found += [f"cuda:{i}" for i in range(torch.cuda.device_count())]
    mps = getattr(torch.backends, "mps", None)
    if mps is not None and mps.is_available():
        found.append("mps")
    xpu = getattr(torch, "xpu", None)
    if xpu is not None and xpu.is_available():
        found += [f"xpu:{i}" for i in range(xpu.device_count())]
    return found


def _count(kind: str) -> int:
    if kind == "cuda":
        return torch.cuda.device_count() if torch.cuda.is_available() else 0
    if kind == "mps":
        mps = getattr(torch.backends, "mps", None)
        return int(mps is not None and mps.is_available())
    xpu = getattr(torch, "xpu", None)
    return xpu.device_count() if xpu is not None and xpu.is_available() else 0


def resolve_device(device: str | torch.device = "auto") -> torch.device:
    """The ``torch.device`` for ``device``, checked to exist on this machine.

    Args:
        device: ``"auto"`` (CUDA when available, else CPU), ``"cpu"``, ``"cuda"``,
            ``"cuda:N"``, ``"mps"``, ``"xpu"``, or a ``torch.device``.

    Returns:
        The device.

    Raises:
        TypeError: If ``device`` is neither a string nor a ``torch.device``.
        ValueError: If it names no torch device (``"tpu"``) or one this machine lacks
            (``"cuda"`` without CUDA, ``"cuda:7"`` with one GPU); the message lists what is
            available.

    Example:
        >>> resolve_device("auto").type in ("cuda", "cpu")
        True
    """
    if isinstance(device, str) and device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if not isinstance(device, (str, torch.device)):
        raise TypeError(f"device must be a string such as 'auto', 'cpu' or 'cuda', or a "
                        f"torch.device, got {type(device).__name__} {device!r}")
    available = ", ".join(["auto", *available_devices()])
    try:
        resolved = torch.device(device)
    except (RuntimeError, ValueError):
        raise ValueError(f"device {device!r} is not a torch device; this machine has: "
                         f"{available}") from None
    if resolved.type == "cpu":
        return resolved
    if resolved.type not in ("cuda", "mps", "xpu"):
        raise ValueError(f"device {device!r} is not one latentwrap runs on; this machine has: "
                         f"{available}")
    count = _count(resolved.type)
    if count == 0:
        raise ValueError(f"device {str(device)!r} is not available: this machine has no "
                         f"{resolved.type.upper()} device; use one of: {available}")
    if resolved.index is not None and resolved.index >= count:
        raise ValueError(f"device {str(device)!r} is not available: this machine has {count} "
                         f"{resolved.type.upper()} device(s); use one of: {available}")
    return resolved
