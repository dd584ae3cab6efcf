"""The planner's sampling distribution: noise around the plan mean, the elite memory, the refit.

:class:`ActionSampler` draws a population of action sequences ``clamp(mean + std * noise, -1, 1)``
whose noise is white (``beta = 0``) or coloured: temporally correlated, with a power spectrum
``1 / f**beta`` along the horizon (:func:`coloured_noise`), so that a sequence explores a few
smooth moves rather than a jitter the dynamics average away (iCEM, Pinneri et al., 2020).
:class:`EliteMemory` puts the best sequences of one iteration back among the next iteration's
samples, and, shifted by one step, among the next plan's. :func:`refit` is one MPPI update of
the mean and std from the elites.

Example:
    >>> import torch
    >>> gen = torch.Generator().manual_seed(0)
    >>> noise = coloured_noise((4096, 12, 1), beta=2.0, generator=gen)
    >>> lag1 = (noise[:, 1:] * noise[:, :-1]).mean() / noise.square().mean()
    >>> noise.shape, round(float(noise.std()), 1), bool(lag1 > 0.5)
    (torch.Size([4096, 12, 1]), 1.0, True)
"""

from __future__ import annotations

import math

import torch

__all__ = ["ActionSampler", "EliteMemory", "coloured_noise", "refit"]


def coloured_noise(
    shape: tuple[int, ...],
    beta: float,
    generator: torch.Generator | None = None,
    *,
    device: str | torch.device | None = None,
    out: torch.Tensor | None = None,
) -> torch.Tensor:
    """Standard Gaussian noise of ``shape`` ``(..., H, A)``, coloured ``1 / f**beta`` along ``H``.

    Every element has mean 0 and variance 1 whatever ``beta``; ``beta`` sets how the power is
    spread over frequencies along the second-to-last axis (the horizon): ``0`` is white noise,
    drawn by ``torch.randn`` itself (so it draws exactly the numbers ``torch.randn`` would),
    ``1`` pink, ``2`` brown (a random walk's spectrum); larger is smoother. Coloured noise is
    drawn in the frequency domain: Gaussian coefficients scaled by ``f**(-beta / 2)`` (the
    lowest frequency standing in for ``f = 0``), transformed back with an inverse real FFT and
    divided by the resulting standard deviation.

    Args:
        shape: ``(..., H, A)``; the axes before ``H`` are independent samples.
        beta: The spectrum's exponent, ``>= 0``.
        generator: The random generator (``None``: torch's default one).
        device: Where to draw (``None``: ``out``'s device, else the default).
        out: Filled with the noise and returned, if given.

    Returns:
        The noise, ``float32``.
    """
    if device is None and out is not None:
        device = out.device
    if beta == 0.0:
        return torch.randn(shape, generator=generator, device=device, out=out)
    *lead, horizon, action_dim = shape
    freqs = torch.fft.rfftfreq(horizon, device=device)
    freqs[0] = 1.0 / horizon  # f = 0 has no finite power: give it the lowest frequency's
    scale = freqs.pow(-beta / 2.0)
    # A white sequence's real and imaginary coefficients each carry half the power of the
    # purely real ones (f = 0 and, for an even horizon, the Nyquist frequency).
    real_only = torch.zeros_like(scale, dtype=torch.bool)
    real_only[0] = True
    if horizon % 2 == 0:
        real_only[-1] = True
    part_std = torch.where(real_only, scale, scale * math.sqrt(0.5))
    coeff_shape = (*lead, action_dim, freqs.numel())
    real = torch.randn(coeff_shape, generator=generator, device=device) * part_std
    imag = torch.randn(coeff_shape, generator=generator, device=device) * part_std
    imag.masked_fill_(real_only, 0.0)
    noise = torch.fft.irfft(torch.complex(real, imag), n=horizon, dim=-1)
    # irfft divides by H. A real-only coefficient adds its variance to each step, a complex one
    # (and its conjugate, 2 Re(c e^{i w t})) four times its parts' variance.
    variance = (torch.where(real_only, 1.0, 4.0) * part_std.square()).sum() / horizon**2
    noise = noise.mul_(variance.rsqrt()).transpose(-1, -2)
    if out is None:
        return noise.contiguous()
    return out.copy_(noise)


class ActionSampler:
    """Draws a population of action sequences around a plan's mean, in a reused noise buffer.

    Args:
        beta: Exponent of the noise's spectrum along the horizon (``0``: white).
        generator: The planner's random generator.
    """

    def __init__(self, beta: float, generator: torch.Generator) -> None:
        self.beta = beta
        self.generator = generator
        self._noise: torch.Tensor | None = None

    def sample(self, mean: torch.Tensor, std: torch.Tensor, out: torch.Tensor) -> None:
        """Fills ``out`` ``(N, P, H, A)`` with ``clamp(mean + std * noise, -1, 1)``.

        ``mean`` and ``std`` are ``(N, H, A)``, one Gaussian per env.
        """
        if self._noise is None or self._noise.shape != out.shape:
            self._noise = torch.empty_like(out)
        coloured_noise(tuple(out.shape), self.beta, self.generator, out=self._noise)
        torch.addcmul(mean.unsqueeze(1), std.unsqueeze(1), self._noise, out=out)
        out.clamp_(-1.0, 1.0)


class EliteMemory:
    """The best sequences of the last iteration, kept to be evaluated again.

    Within a plan, :meth:`insert` writes the previous iteration's ``count`` best sequences over
    the last ``count`` fresh samples; at the next plan (:meth:`shift`) they move one step ahead,
    and the first iteration takes all but their last step (which stays freshly sampled). An env
    that starts an episode, or a plan without warm start, has nothing to insert until its first
    iteration is done.

    Args:
        count: Sequences kept per env (``0`` keeps none and makes every method a no-op).
    """

    def __init__(self, count: int) -> None:
        self.count = count
        self._elites = torch.empty(0)
        self._valid = torch.empty(0, dtype=torch.bool)
        self._shifted = False

    def allocate(self, n: int, horizon: int, action_dim: int, device: torch.device) -> None:
        """Empties the memory, sized for ``n`` envs."""
        self._elites = torch.zeros(n, self.count, horizon, action_dim, device=device)
        self._valid = torch.zeros(n, dtype=torch.bool, device=device)
        self._shifted = False

    def shift(self, has_plan: torch.Tensor | None) -> None:
        """Moves the kept sequences one step ahead for a new plan; ``None`` forgets them all.

        Args:
            has_plan: ``(N,)``: which envs continue an episode (the others forget theirs).
        """
        if not self.count:
            return
        if has_plan is None:
            self._valid.fill_(False)
            return
        self._valid &= has_plan
        self._elites[:, :, :-1] = self._elites[:, :, 1:].clone()
        self._shifted = True

    def insert(self, samples: torch.Tensor) -> None:
        """Writes the kept sequences over the last ``count`` of ``samples`` ``(N, P, H, A)``."""
        if not self.count or not bool(self._valid.any()):
            return
        steps = samples.shape[2] - 1 if self._shifted else samples.shape[2]
        rows = samples[:, -self.count:, :steps]
        keep = self._valid.view(-1, 1, 1, 1)
        rows.copy_(torch.where(keep, self._elites[:, :, :steps], rows))

    def store(self, elite_actions: torch.Tensor) -> None:
        """Keeps the first ``count`` of ``elite_actions`` ``(N, K, H, A)``, best first."""
        if not self.count:
            return
        self._elites.copy_(elite_actions[:, : self.count])
        self._valid.fill_(True)
        self._shifted = False


def refit(
    mean: torch.Tensor,
    std: torch.Tensor,
    elite_actions: torch.Tensor,
    elite_returns: torch.Tensor,
    *,
    temperature: float,
    momentum: float,
    min_std: float,
    max_std: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """One MPPI refit, in place: softmax weights over the elites, then their weighted mean/std.

    Args:
        mean: ``(N, H, A)`` current mean, updated in place (``momentum`` blends old and new).
        std: ``(N, H, A)`` current std, replaced in place by the weighted std, clamped.
        elite_actions: ``(N, K, H, A)``.
        elite_returns: ``(N, K)``; non-finite entries must already be ``-inf``.
        temperature, momentum, min_std, max_std: As for :class:`~latentwrap.planner.MPPIController`.

    Returns:
        ``(weights, ok)``: the normalised ``(N, K)`` weights and an ``(N,)`` mask of the envs that
        had at least one finite elite; the others keep their mean and std unchanged.
    """
    best = elite_returns.amax(dim=1, keepdim=True)
    ok = torch.isfinite(best).squeeze(1)
    # exp(T * (G - max G)); rows without a finite return give NaN here and are zeroed.
    weights = torch.exp(temperature * (elite_returns - best)).nan_to_num_(nan=0.0)
    weights /= weights.sum(dim=1, keepdim=True).clamp_min(torch.finfo(weights.dtype).tiny)
    new_mean = torch.einsum("nk,nkha->nha", weights, elite_actions)
    deviation = (elite_actions - new_mean.unsqueeze(1)).square_()
    new_std = torch.einsum("nk,nkha->nha", weights, deviation).sqrt_().clamp_(min_std, max_std)
    keep = ok.view(-1, 1, 1)
    mean.copy_(torch.where(keep, momentum * mean + (1.0 - momentum) * new_mean, mean))
    std.copy_(torch.where(keep, new_std, std))
    return weights, ok
