"""Image augmentation for pixel training: DrQ-style random shifts.

Example:
    >>> import torch
    >>> from pretrain.data.augment import random_shift
    >>> window = torch.randint(0, 256, (6, 4, 9, 32, 32), dtype=torch.uint8)  # (H + 1, B, ...)
    >>> shifted = random_shift(window, torch.Generator().manual_seed(0))
    >>> shifted.shape == window.shape, shifted.dtype
    (True, torch.uint8)
"""

from __future__ import annotations

import math

import torch

__all__ = ["random_shift"]


def random_shift(
    obs: torch.Tensor, generator: torch.Generator | None = None, pad: int = 4
) -> torch.Tensor:
    """Shifts each sample's images by a random whole number of pixels, replicating the edges.

    Equivalent to padding by ``pad`` (replicating the border pixels) and cropping back to
    ``(H, W)`` at an offset drawn uniformly from ``0 .. 2 * pad`` in each direction, as in
    DrQ/DrQ-v2, but exact (integer shifts, no interpolation) and done as one gather.

    ``obs`` is ``(..., B, C, H, W)``: axis ``-4`` indexes samples, which get independent shifts;
    all leading axes before it (time steps of a sub-trajectory) share their sample's shift, so
    the consistency targets stay aligned with the online input. A 3-D ``(C, H, W)`` input is one
    sample. Callable as ``augment(obs, generator)``.

    Args:
        obs: Images of any dtype (uint8 or float), ``(..., C, H, W)``.
        generator: Source of randomness (shifts are drawn on its device); ``None`` uses torch's
            global generator.
        pad: Largest shift in pixels; 0 returns ``obs`` itself.

    Returns:
        A new tensor of ``obs``'s shape, dtype and device (``obs`` itself when ``pad == 0``).

    Raises:
        TypeError: If ``obs`` is not a tensor or ``pad`` not an int.
        ValueError: If ``obs`` has fewer than 3 dimensions or ``pad < 0``.

    Example:
        >>> import torch
        >>> img = torch.arange(16.0).view(1, 1, 4, 4)
        >>> random_shift(img, pad=0) is img
        True
        >>> out = random_shift(img, torch.Generator().manual_seed(3), pad=1)
        >>> out.shape, bool(torch.isin(out, img).all())  # every pixel comes from the image
        (torch.Size([1, 1, 4, 4]), True)
    """
    if not isinstance(obs, torch.Tensor):
        raise TypeError(f"obs must be a torch.Tensor, got {type(obs).__name__}")
    if isinstance(pad, bool) or not isinstance(pad, int):
        raise TypeError(f"pad must be an int >= 0, got {type(pad).__name__} {pad!r}")
    if pad < 0:
        raise ValueError(f"pad must be an int >= 0, got {pad}")
    if obs.dim() < 3:
        raise ValueError(
            f"obs must be images (..., C, H, W), got shape {tuple(obs.shape)}"
        )
    if pad == 0:
        return obs
    *lead, channels, height, width = obs.shape
    samples = lead[-1] if lead else 1
    shared = math.prod(lead[:-1])  # time steps that share one shift per sample

    # Offsets in -pad..pad per sample; rows/columns clamped at the border = replicate padding.
    device = generator.device if generator is not None else obs.device
    offsets = torch.randint(
        -pad, pad + 1, (samples, 2), generator=generator, device=device
    ).to(obs.device)
    rows = (torch.arange(height, device=obs.device) + offsets[:, :1]).clamp_(0, height - 1)
    cols = (torch.arange(width, device=obs.device) + offsets[:, 1:]).clamp_(0, width - 1)
    pixels = (rows[:, :, None] * width + cols[:, None, :]).view(1, samples, 1, height * width)

    flat = obs.reshape(shared, samples, channels, height * width)
    index = pixels.expand(shared, samples, channels, height * width)
    return torch.gather(flat, -1, index).view(obs.shape)
