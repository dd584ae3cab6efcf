"""Rolling action sequences out through a world model and summing their discounted rewards:
the planner's inner loop.

:func:`discounted_returns` is the reference, through the model's own ``step``/``reward``;
:class:`BufferedRollout` computes the same for a plain ``mlp``-built :class:`WorldModel` in place,
in buffers reused across calls, which is what makes planning fast on a CPU.

Example:
    >>> import torch
    >>> from latentwrap.model import WorldModel
    >>> model = WorldModel((3,), 1, latent_dim=4, hidden_dims=(8,))
    >>> z0, actions = torch.zeros(2, 4), torch.zeros(2, 5, 3, 1)  # 2 envs, 5 sequences, 3 steps
    >>> discounts = [0.9**t for t in range(4)]
    >>> with torch.no_grad():  # the buffers are written with out=, which autograd refuses
    ...     fast, _ = BufferedRollout(model)(z0, actions, discounts, last_latent=False)
    ...     slow, _ = discounted_returns(model, z0, actions, discounts, last_latent=False)
    >>> fast.shape, bool(torch.allclose(fast, slow, atol=1e-6))
    (torch.Size([10]), True)
"""

from __future__ import annotations

from typing import Any

import torch

from latentwrap.layers import elu_, linear_elu_steps
from latentwrap.model import WorldModel

__all__ = ["BufferedRollout", "discounted_returns"]


def discounted_returns(
    model: WorldModel,
    z0: torch.Tensor,
    actions: torch.Tensor,
    discounts: list[float],
    last_latent: bool,
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Rolls ``actions`` ``(N, P, H, A)`` out from ``z0`` ``(N, L)`` through ``model.step``.

    Args:
        model: Any world model with ``step(z, a)`` and ``reward(z, a)``.
        z0: One latent per env; each of its ``P`` sequences starts there.
        actions: ``P`` action sequences of ``H`` steps per env.
        discounts: ``discounts[t]`` weighs the reward of step ``t``.
        last_latent: Also return the latent after the last step (else the last step predicts
            only its reward).

    Returns:
        The discounted reward sums ``(N * P,)`` and the last latent ``(N * P, L)`` or ``None``.
    """
    n, p, h, _ = actions.shape
    z = z0.repeat_interleave(p, dim=0)
    flat = actions.view(n * p, h, -1)
    returns = torch.zeros(n * p, device=z.device, dtype=z.dtype)
    for t in range(h):
        if t < h - 1 or last_latent:
            z, r = model.step(z, flat[:, t])
        else:
            r = model.reward(z, flat[:, t])  # the last latent is not needed
        returns.add_(r, alpha=discounts[t])
    return returns, (z if last_latent else None)


def _linear_layers(net: torch.nn.Module) -> list[tuple[torch.Tensor, torch.Tensor | None]] | None:
    """``(weight, bias)`` of an ``mlp``-built net (Linear, ELU(1), ..., Linear), else ``None``."""
    steps = linear_elu_steps(net)
    if steps is None or len(steps) % 2 == 0:
        return None
    if any(isinstance(s, float) != (i % 2 == 1) or (isinstance(s, float) and s != 1.0)
           for i, s in enumerate(steps)):
        return None
    return [(s.weight, s.bias) for s in steps[::2]]


class BufferedRollout:
    """``WorldModel.step`` rolled out over preallocated buffers, for the planner's hot loop.

    The same ops as ``model.step`` (one ``(z, a)`` concatenation feeding both heads, then
    ``addmm`` and ELU per layer, the ELU through :func:`elu_`), so the same numbers as
    :func:`discounted_returns` to float32 rounding, but written in place into buffers reused
    across steps, iterations and plans: at planning sizes, fresh multi-megabyte tensors per layer
    cost page faults and cache misses comparable to the matmuls themselves. Weights are read from
    the model at every call, never copied, so a model under training is always current.

    With ``dtype=torch.bfloat16`` (``None``, the default, computes in the latents' own dtype)
    the products and activations run in bf16 (the discounted sums
    stay float32): several times faster where the hardware has bf16 arithmetic
    (:func:`latentwrap.device.native_bf16`), at bf16's 8-bit mantissa. The weights are then cast
    once and cast again only when a parameter changes (its memory or its version counter, which
    every in-place update bumps: optimiser and EMA steps, ``load_state_dict``; a write through
    ``param.data`` bypasses the counter and is not seen).

    Args:
        model: A plain ``mlp``-built :class:`WorldModel` (:meth:`supports`).
        dtype: ``None`` or ``torch.bfloat16``.
    """

    def __init__(self, model: WorldModel, dtype: torch.dtype | None = None) -> None:
        if dtype not in (None, torch.bfloat16):
            raise ValueError(f"dtype must be None or torch.bfloat16, got {dtype}")
        self.model = model
        self.dtype = dtype
        self._rows = -1
        self._buffers: dict[str, Any] = {}
        self._cast: dict[int, tuple[torch.Tensor, int, int, torch.Tensor]] = {}

    @staticmethod
    def supports(model: WorldModel) -> bool:
        """Whether ``model`` is a plain WorldModel (no overridden verbs) built by ``mlp``."""
        cls = type(model)
        return (
            all(getattr(cls, v) is getattr(WorldModel, v) for v in ("step", "next", "reward"))
            and _linear_layers(model.dynamics) is not None
            and _linear_layers(model.reward_head) is not None
        )

    def _allocate(self, rows: int, like: torch.Tensor) -> None:
        model = self.model
        kw = {"device": like.device, "dtype": self.dtype or like.dtype}
        za = model.latent_dim + model.action_dim
        self._buffers = {
            "za": torch.empty(rows, za, **kw),
            "z": torch.empty(rows, model.latent_dim, **kw),
            "r": torch.empty(rows, 1, **kw),
            "returns": torch.empty(rows, device=like.device, dtype=like.dtype),
            "dynamics": [torch.empty(rows, w.shape[0], **kw)
                         for w, _ in _linear_layers(model.dynamics)[:-1]],
            "reward": [torch.empty(rows, w.shape[0], **kw)
                       for w, _ in _linear_layers(model.reward_head)[:-1]],
        }
        widest = max(b.shape[1] for b in (*self._buffers["dynamics"], *self._buffers["reward"]))
        self._buffers["scratch"] = torch.empty(rows, widest, **kw)
        self._rows = rows

    def _in_dtype(self, tensor: torch.Tensor | None) -> torch.Tensor | None:
        """``tensor`` in the rollout's dtype: itself without one, else a cast kept until the
        parameter changes."""
        if tensor is None or self.dtype is None or tensor.dtype == self.dtype:
            return tensor
        key = id(tensor)
        cached = self._cast.get(key)
        if (cached is None or cached[0] is not tensor or cached[1] != tensor.data_ptr()
                or cached[2] != tensor._version):
            cached = (tensor, tensor.data_ptr(), tensor._version,
                      tensor.detach().to(self.dtype))
            self._cast[key] = cached
        return cached[3]

    def _layers(self, net: torch.nn.Module) -> list[tuple[torch.Tensor, torch.Tensor | None]]:
        return [(self._in_dtype(w), self._in_dtype(b)) for w, b in _linear_layers(net)]

    @staticmethod
    def _mlp(layers: list, x: torch.Tensor, hidden: list[torch.Tensor], out: torch.Tensor,
             scratch: torch.Tensor) -> None:
        for i, (weight, bias) in enumerate(layers):
            dst = out if i == len(layers) - 1 else hidden[i]
            if bias is None:
                torch.mm(x, weight.t(), out=dst)
            else:
                torch.addmm(bias, x, weight.t(), out=dst)
            if dst is not out:
                elu_(dst, scratch[:, : dst.shape[1]])
            x = dst

    def __call__(
        self, z0: torch.Tensor, actions: torch.Tensor, discounts: list[float], last_latent: bool
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Rolls ``actions`` ``(N, P, H, A)`` out from ``z0`` ``(N, L)``.

        Returns:
            The discounted reward sums ``(N * P,)`` and, if ``last_latent``, the last latent
            ``(N * P, L)`` (else ``None``); both are buffers that the next call overwrites.
        """
        n, p, h, _ = actions.shape
        rows, latent = n * p, z0.shape[1]
        if (rows != self._rows or self._buffers["returns"].dtype != z0.dtype
                or self._buffers["za"].device != z0.device):
            self._allocate(rows, z0)
        buf = self._buffers
        za, z, r, returns = buf["za"], buf["z"], buf["r"], buf["returns"]
        dynamics = self._layers(self.model.dynamics)
        reward = self._layers(self.model.reward_head)
        za.view(n, p, -1)[:, :, :latent] = z0.unsqueeze(1)
        flat = actions.view(rows, h, -1)
        returns.zero_()
        for t in range(h):
            za[:, latent:] = flat[:, t]
            self._mlp(reward, za, buf["reward"], r, buf["scratch"])
            returns.add_(r.view(rows), alpha=discounts[t])
            if t < h - 1 or last_latent:
                self._mlp(dynamics, za, buf["dynamics"], z, buf["scratch"])
                za[:, :latent] = z  # the prediction is fed back, never re-encoded
        if not last_latent:
            return returns, None
        return returns, (z if z.dtype == z0.dtype else z.to(z0.dtype))
