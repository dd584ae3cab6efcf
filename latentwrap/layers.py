"""The network pieces every latentwrap model is built from, and the fast paths that read them.

:func:`mlp` builds the MLPs of the world model, the actor and the critic; :func:`shared_input_mlps`
runs several of them on one input with one first product; :func:`orthogonal_init_` is their
initialisation. The planner and the encoder evaluate ``mlp``-built nets outside ``nn.Module``
calls where a call's overhead dominates: :func:`linear_elu_steps` reads a net's layers,
:func:`elu_` is the in-place activation of the planner's buffers, and :class:`NumpyMLP` runs a
net on one observation in numpy.

Example:
    >>> import numpy as np
    >>> net = mlp(3, (16,), 2)
    >>> x = np.ones((1, 3), np.float32)
    >>> fast = NumpyMLP.of(net)(x)
    >>> bool(np.allclose(fast, net(torch.from_numpy(x)).detach().numpy(), atol=1e-6))
    True
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["NumpyMLP", "elu_", "linear_elu_steps", "mlp", "orthogonal_init_",
           "shared_input_mlps"]


def mlp(
    in_dim: int,
    hidden_dims: Sequence[int],
    out_dim: int,
    activation: type[nn.Module] = nn.ELU,
) -> nn.Sequential:
    """Builds ``Linear -> activation`` for each hidden width, then a final ``Linear``.

    Args:
        in_dim: Input features.
        hidden_dims: Width of each hidden layer (may be empty).
        out_dim: Output features; the output has no activation.
        activation: Module class placed after every hidden ``Linear``.

    Returns:
        The network, orthogonally initialised with zero biases.

    Example:
        >>> mlp(3, (16, 16), 2)
        Sequential(
          (0): Linear(in_features=3, out_features=16, bias=True)
          (1): ELU(alpha=1.0)
          (2): Linear(in_features=16, out_features=16, bias=True)
          (3): ELU(alpha=1.0)
          (4): Linear(in_features=16, out_features=2, bias=True)
        )
    """
    layers: list[nn.Module] = []
    dims = [in_dim, *hidden_dims]
    for d_in, d_out in zip(dims[:-1], dims[1:], strict=True):
        layers += [nn.Linear(d_in, d_out), activation()]
    layers.append(nn.Linear(dims[-1], out_dim))
    net = nn.Sequential(*layers)
    net.apply(orthogonal_init_)
    return net


def shared_input_mlps(x: torch.Tensor, nets: Sequence[nn.Sequential]) -> list[torch.Tensor]:
    """Several ``mlp``-built nets applied to the same input, their first layers as one product.

    The first ``Linear`` of every net reads ``x``, so their weights are stacked and applied in
    one matrix product (one wide product runs faster than several skinny ones), followed by one
    activation call when every net has the same activation next; each net's remaining layers
    then run on its slice of the result. The parameters stay those of the nets, so state dicts
    and gradients are the same as calling each net on ``x``, and so are the outputs, to float
    rounding.

    Args:
        x: The shared input ``(..., in_dim)``.
        nets: Nets starting with a ``Linear`` of ``in_dim`` inputs, e.g. from :func:`mlp`.

    Returns:
        ``[net(x) for net in nets]``, computed as above.

    Example:
        >>> nets = [mlp(3, (8,), 2), mlp(3, (8,), 1)]
        >>> x = torch.randn(4, 3)
        >>> fused = shared_input_mlps(x, nets)
        >>> all(torch.allclose(f, net(x), atol=1e-6) for f, net in zip(fused, nets))
        True
    """
    firsts = [net[0] for net in nets]
    if len(nets) < 2 or not all(type(f) is nn.Linear and f.bias is not None for f in firsts):
        return [net(x) for net in nets]
    h = F.linear(x, torch.cat([f.weight for f in firsts]), torch.cat([f.bias for f in firsts]))
    rest = [net[1:] for net in nets]
    acts = [r[0] if len(r) else None for r in rest]
    if all(type(a) is nn.ELU and a.alpha == acts[0].alpha for a in acts):
        h = acts[0](h)  # one activation over the stacked outputs
        rest = [r[1:] for r in rest]
    parts = h.split([f.out_features for f in firsts], dim=-1)
    return [r(part) if len(r) else part for r, part in zip(rest, parts, strict=True)]


def orthogonal_init_(module: nn.Module) -> None:
    """Orthogonal weights and zero biases for ``Linear`` and ``Conv2d`` layers (in place)."""
    if isinstance(module, (nn.Linear, nn.Conv2d)):
        gain = nn.init.calculate_gain("relu") if isinstance(module, nn.Conv2d) else 1.0
        nn.init.orthogonal_(module.weight, gain=gain)
        if module.bias is not None:
            nn.init.zeros_(module.bias)


def linear_elu_steps(net: nn.Module) -> list[nn.Linear | float] | None:
    """The layers of a ``Sequential`` of ``Linear`` and ``ELU`` modules, or ``None`` for any other.

    Each ``Linear`` is returned as is and each ``ELU`` as its ``alpha``; a subclass of either
    (which may compute something else) makes it ``None``.

    Example:
        >>> linear_elu_steps(mlp(3, (8,), 2))[1]
        1.0
        >>> linear_elu_steps(nn.Sequential(nn.Linear(3, 2), nn.ReLU())) is None
        True
    """
    if not isinstance(net, nn.Sequential) or len(net) == 0:
        return None
    steps: list[nn.Linear | float] = []
    for layer in net:
        if type(layer) is nn.ELU:
            steps.append(float(layer.alpha))
        elif type(layer) is nn.Linear:
            steps.append(layer)
        else:
            return None
    return steps


def elu_(x: torch.Tensor, scratch: torch.Tensor) -> None:
    """ELU (alpha 1) in place, as ``relu(x) + min(exp(x) - 1, 0)`` through ``scratch``.

    ``F.elu`` evaluates ``expm1``, which torch does not vectorise on the CPU; ``exp`` is, and
    these four passes over a buffer that stays in cache cost less than ``F.elu(x, inplace=True)``
    at planning sizes. The result differs from ``F.elu`` by at most 6e-8 (the rounding of
    ``exp(x) - 1`` near 0); NaN stays NaN, ``+inf`` stays ``+inf``, ``-inf`` gives -1.

    Example:
        >>> x = torch.tensor([-1.0, 0.0, 2.0])
        >>> elu_(x, torch.empty(3))
        >>> x
        tensor([-0.6321,  0.0000,  2.0000])
    """
    torch.exp(x, out=scratch)
    scratch.sub_(1.0).clamp_(max=0.0)
    x.clamp_(min=0.0).add_(scratch)


class _LinearView:
    """Numpy views of one ``nn.Linear``'s float32 CPU weight (transposed) and bias."""

    __slots__ = ("layer", "weight", "bias_param", "weight_ptr", "bias_ptr", "weight_t", "bias")

    def __init__(self, layer: nn.Linear) -> None:
        self.layer, self.weight, self.bias_param = layer, layer.weight, layer.bias
        self.weight_ptr = layer.weight.data_ptr()
        self.bias_ptr = None if layer.bias is None else layer.bias.data_ptr()
        self.weight_t = layer.weight.detach().numpy().T
        self.bias = None if layer.bias is None else layer.bias.detach().numpy()

    def current(self) -> bool:
        """The layer holds the same parameters, in the same memory, as when the views were made."""
        layer, bias = self.layer, self.bias_param
        return (layer.weight is self.weight and layer.bias is bias
                and self.weight.data_ptr() == self.weight_ptr
                and (bias is None or bias.data_ptr() == self.bias_ptr))


class NumpyMLP:
    """A CPU float32 ``Sequential`` of ``Linear`` and ``ELU`` layers, evaluated in numpy.

    The same float32 math as the module (``x @ W.T + b``, then ELU as
    ``max(x, 0) + alpha * expm1(min(x, 0))``), without torch's per-call dispatch. The arrays are
    views of the parameters' memory (``Tensor.numpy()`` shares it), so in-place updates
    (optimiser and EMA steps, ``load_state_dict``) are seen at once; :meth:`current` says when a
    layer or a parameter was replaced, and the views must be taken again with :meth:`of`.
    inf and NaN propagate silently, as in torch.

    Example:
        >>> net = mlp(2, (4,), 1)
        >>> fast = NumpyMLP.of(net)
        >>> fast(np.zeros((1, 2), np.float32)).shape, fast.current()
        ((1, 1), True)
        >>> net[0] = nn.Linear(2, 4)
        >>> fast.current()
        False
    """

    def __init__(self, net: nn.Sequential, steps: list[_LinearView | float]) -> None:
        self.net = net
        self.children = tuple(net)
        self.steps = steps

    @classmethod
    def of(cls, net: nn.Module) -> NumpyMLP | None:
        """``net`` in numpy, or ``None`` unless it is a ``Sequential`` of float32 CPU ``Linear``
        and ``ELU`` layers."""
        steps = linear_elu_steps(net)
        if steps is None or any(
                not isinstance(s, float)
                and (s.weight.device.type != "cpu" or s.weight.dtype != torch.float32)
                for s in steps):
            return None
        return cls(net, [s if isinstance(s, float) else _LinearView(s) for s in steps])

    def current(self) -> bool:
        """Whether the net still has the layers and parameter memory the views were made from."""
        layers = tuple(self.net)
        if len(layers) != len(self.children) or any(
                a is not b for a, b in zip(layers, self.children, strict=True)):
            return False
        return all(isinstance(s, float) or s.current() for s in self.steps)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """``net(x)`` for a float32 array ``(..., in_features)``; ``x`` is never written."""
        h = x
        with np.errstate(all="ignore"):
            for step in self.steps:
                if isinstance(step, float):  # ELU(alpha = step), in place, bit for bit
                    h = h.copy() if h is x else h
                    neg = np.minimum(h, 0)
                    np.expm1(neg, out=neg)
                    if step != 1.0:
                        neg *= step
                    np.maximum(h, 0, out=h)
                    h += neg
                    continue
                h = h @ step.weight_t
                if step.bias is not None:
                    h += step.bias
        return h
