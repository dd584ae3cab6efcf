"""Update metrics kept on the device between read-backs, with a device-side NaN/inf watch.

Reading a CUDA tensor on the host (``.item()``, ``float()``, ``.cpu()``) waits for every kernel
queued before it. The pipeline logs one update per 100 agent steps, so with
:class:`LazyMetrics` the other updates read nothing back: each one's losses are folded into a
few device tensors (which loss first went NaN/inf, at which update, with what value), and the
logged update reads those back together with its own metrics, in one transfer each. A
non-finite loss is then reported with the loss, its value and the env step of the update it
came from, however many updates ago that was.

Example:
    >>> import torch
    >>> watch = LazyMetrics()
    >>> watch.record({"loss/critic": torch.tensor(0.5)}, env_step=10)
    >>> watch.record({"loss/critic": torch.tensor(float("inf"))}, env_step=12)
    >>> watch.pending
    2
    >>> watch.check()
    Traceback (most recent call last):
    ...
    latentwrap.errors.NonFiniteLossError: loss/critic is inf
    >>> watch.pending
    0
"""

from __future__ import annotations

import torch

from pretrain.agent import Metrics, NonFiniteLossError

__all__ = ["LOSSES", "LazyMetrics", "lazy_by_default", "read_back"]

#: The losses an update checks, in the order it computes them.
LOSSES = ("loss/consistency", "loss/critic", "loss/actor")


def lazy_by_default(device: str | torch.device) -> bool:
    """Whether the pipeline keeps metrics on ``device`` by default: on CUDA, where each
    read-back stalls the GPU's queue; not on the CPU, where it costs nothing.

    Example:
        >>> lazy_by_default("cuda"), lazy_by_default("cpu")
        (True, False)
    """
    return torch.device(device).type == "cuda"


class LazyMetrics:
    """Finds the first NaN/inf loss of the updates since the last :meth:`check`, on the device.

    Per update (:meth:`record`), a handful of device operations and no host synchronisation;
    :meth:`check` reads the result back once.
    """

    def __init__(self) -> None:
        self._names: tuple[str, ...] = ()
        self._first: torch.Tensor | None = None  # per loss: update index of its first NaN/inf
        self._value: torch.Tensor | None = None  # per loss: that value
        self._steps: list[int] = []  # env step of each update since the last check

    @property
    def pending(self) -> int:
        """Updates recorded since the last :meth:`check`."""
        return len(self._steps)

    def record(self, metrics: Metrics, env_step: int) -> None:
        """Folds the losses of one lazy update (0-dim tensors) into the device-side flags.

        Args:
            metrics: What :meth:`pretrain.agent.Agent.update` returned with ``lazy=True``.
            env_step: The env step of the update, named if one of its losses is non-finite.
        """
        names = tuple(n for n in LOSSES if n in metrics)
        losses = torch.stack([metrics[n].detach().float() for n in names])
        if self._first is None or names != self._names:
            if self._steps:
                self.check()  # the set of losses changed: settle the earlier updates first
            self._names = names
            self._first = torch.full_like(losses, -1.0)
            self._value = torch.zeros_like(losses)
        new = ~torch.isfinite(losses) & (self._first < 0)
        # update indices as floats: exact far beyond the ~50 updates between two logged ones
        self._first = torch.where(new, float(len(self._steps)), self._first)
        self._value = torch.where(new, losses, self._value)
        self._steps.append(env_step)

    def check(self) -> None:
        """Reads the flags back (one transfer) and starts a new window.

        Raises:
            NonFiniteLossError: Naming the first non-finite loss of the window (the earliest
                update; in one update, the loss computed first), its value, and, as
                ``env_step``, the env step of its update.
        """
        if not self._steps or self._first is None or self._value is None:
            return
        first, value = torch.cat([self._first, self._value]).cpu().view(2, -1).tolist()
        steps, names = self._steps, self._names
        self._steps = []
        self._first.fill_(-1.0)
        bad = [(int(index), i) for i, index in enumerate(first) if index >= 0]
        if bad:
            index, i = min(bad)
            raise NonFiniteLossError(f"{names[i]} is {value[i]}", env_step=steps[index])


def read_back(metrics: Metrics) -> dict[str, float]:
    """An update's metrics as floats, reading its tensors back in one transfer.

    Example:
        >>> read_back({"loss/actor": torch.tensor(-1.5), "train/std": 0.2})
        {'loss/actor': -1.5, 'train/std': 0.2}
    """
    names = [k for k, v in metrics.items() if isinstance(v, torch.Tensor)]
    values = []
    if names:
        values = torch.stack([metrics[k].detach().float() for k in names]).cpu().tolist()
    read = dict(zip(names, values, strict=True))
    return {k: float(read.get(k, v)) for k, v in metrics.items()}
