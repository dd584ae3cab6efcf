"""Choosing the torch device: ``"auto"`` is CUDA when present, else CPU; anything else is checked
against the devices this machine has, before any tensor is made.

Example:
    >>> resolve_device("cpu")
    device(type='cpu')
    >>> resolve_device("tpu")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    ValueError: device 'tpu' is not a torch device; this machine has: auto, cpu...
"""

from __future__ import annotations

import torch

__all__ = ["available_devices", "resolve_device"]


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
