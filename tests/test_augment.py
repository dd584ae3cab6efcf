"""Random-shift augmentation: shapes and dtypes, one shift per sample over time, exactness."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from pretrain.data.augment import random_shift

torch.set_num_threads(1)


def _window(steps: int = 3, batch: int = 8, channels: int = 6, size: int = 16) -> torch.Tensor:
    # Random pixels (fixed seed), so that a shift is recoverable from the output.
    gen = torch.Generator().manual_seed(0)
    shape = (steps, batch, channels, size, size)
    return torch.randint(0, 256, shape, generator=gen, dtype=torch.uint8)


def _shift_of(out: torch.Tensor, img: torch.Tensor, pad: int) -> tuple[int, int]:
    """The (dy, dx) in -pad..pad for which ``out`` is ``img`` replicate-padded and cropped."""
    padded = F.pad(img.float().unsqueeze(0), (pad, pad, pad, pad), mode="replicate")[0]
    height, width = img.shape[-2:]
    found = [
        (dy, dx)
        for dy in range(-pad, pad + 1)
        for dx in range(-pad, pad + 1)
        if torch.equal(padded[..., pad + dy:pad + dy + height, pad + dx:pad + dx + width],
                       out.float())
    ]
    assert found, "output is not an integer shift of the input"
    return found[0]


@pytest.mark.parametrize("dtype", [torch.uint8, torch.float32])
def test_shape_and_dtype_are_preserved(dtype: torch.dtype) -> None:
    obs = _window().to(dtype)
    for x in (obs, obs[0], obs[0, 0], obs.unsqueeze(0)):  # (T, B, ...), (B, ...), (C, H, W), 6-D
        out = random_shift(x, torch.Generator().manual_seed(0))
        assert out.shape == x.shape and out.dtype == dtype and out.device == x.device


def test_matches_replicate_pad_then_crop_with_one_shift_per_sample_over_time() -> None:
    obs = _window(steps=4, batch=16)
    out = random_shift(obs, torch.Generator().manual_seed(1), pad=4)
    shifts = []
    for b in range(obs.shape[1]):
        per_step = {_shift_of(out[t, b], obs[t, b], 4) for t in range(obs.shape[0])}
        assert len(per_step) == 1, f"sample {b} got different shifts over time: {per_step}"
        shifts.append(per_step.pop())
    assert len(set(shifts)) > 1, "all samples got the same shift"
    assert all(abs(dy) <= 4 and abs(dx) <= 4 for dy, dx in shifts)


def test_reproducible_with_a_generator() -> None:
    obs = _window()
    a = random_shift(obs, torch.Generator().manual_seed(7))
    b = random_shift(obs, torch.Generator().manual_seed(7))
    c = random_shift(obs, torch.Generator().manual_seed(8))
    assert torch.equal(a, b) and not torch.equal(a, c)


def test_zero_pad_is_identity_and_nonzero_pad_moves_pixels() -> None:
    obs = _window()
    assert random_shift(obs, pad=0) is obs
    # Over many samples, some shift is non-zero.
    assert not torch.equal(random_shift(_window(batch=64), torch.Generator().manual_seed(0)),
                           _window(batch=64))


def test_agent_call_forms() -> None:
    # self.augment(batch.obs, generator) and self.augment(nstep_obs.unsqueeze(0), generator)[0]
    gen = torch.Generator().manual_seed(0)
    window = _window(steps=6, batch=4, channels=9, size=32)
    assert random_shift(window, gen).shape == (6, 4, 9, 32, 32)
    assert random_shift(window[-1].unsqueeze(0), gen)[0].shape == (4, 9, 32, 32)


def test_refuses_bad_input() -> None:
    with pytest.raises(TypeError, match="torch.Tensor"):
        random_shift([[1, 2]])  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"images \(\.\.\., C, H, W\)"):
        random_shift(torch.zeros(4, 4))
    with pytest.raises(ValueError, match="pad must be an int >= 0"):
        random_shift(torch.zeros(3, 4, 4), pad=-1)
    with pytest.raises(TypeError, match="pad must be an int"):
        random_shift(torch.zeros(3, 4, 4), pad=1.5)  # type: ignore[arg-type]
