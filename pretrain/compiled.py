"""``torch.compile`` for the agent's loss functions, with a fall back to eager on failure.

Each stage of the update (the consistency loss over the H-step rollout, the critic loss, the
actor loss, the latents the policy stages see) is a function of the modules and of tensors. With
compilation on, each runs through ``torch.compile`` (inductor, whole graph, static shapes): the
forward pass is one compiled graph, and its backward, derived by AOTAutograd, another, compiled
at the first ``backward()``. The optimiser steps stay eager. Random draws are made eagerly and
passed in, so the compiled update takes the same noise as the eager one.

The first failure of a compiled stage, while it is compiled or when it runs (no C++ compiler, an
op the compiler does not support), turns compilation off for every stage of the set; one
``RuntimeWarning`` names the cause, and the stage is redone eagerly from the same inputs.

Example:
    >>> import torch
    >>> losses = CompiledLosses({"square": lambda x: (x * x).sum()}, enabled=False)
    >>> float(losses.run("square", (torch.tensor([1.0, 2.0]),), lambda out: out))
    5.0
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import torch

__all__ = ["CompiledLosses", "COMPILE_WARNING"]

#: The start of the warning printed when compilation fails.
COMPILE_WARNING = "torch.compile failed, the update runs eagerly from here on"


class CompiledLosses:
    """Named loss functions, run compiled (when ``enabled``) or eagerly.

    Args:
        fns: The eager functions by name; each takes tensors and returns tensors.
        enabled: Compile them; ``False`` runs them as they are.
        passthrough: Exceptions of :meth:`run`'s ``finish`` that are not compilation failures
            (e.g. a non-finite loss): raised as they are, compilation stays on.
    """

    def __init__(self, fns: Mapping[str, Callable[..., Any]], *, enabled: bool,
                 passthrough: tuple[type[BaseException], ...] = ()) -> None:
        self.eager = dict(fns)
        self.passthrough = passthrough
        #: the cause of the failure that turned compilation off, if one did
        self.failure: str | None = None
        self.compiled: dict[str, Callable[..., Any]] = {}
        if enabled:
            try:
                self.compiled = {name: torch.compile(fn, fullgraph=True, dynamic=False)
                                 for name, fn in self.eager.items()}
            except Exception as exc:  # any failure means: run eagerly
                self._fall_back(exc)

    @property
    def active(self) -> bool:
        """Whether the functions still run compiled."""
        return bool(self.compiled)

    def run(self, name: str, args: Sequence[Any], finish: Callable[[Any], Any]) -> Any:
        """``finish(fn(*args))`` with the function ``name``, compiled while that works.

        ``finish`` takes the function's outputs and does what must happen before any state
        changes (checks, ``backward()``, where a compiled backward is built and run); if the
        compiled function or its backward fails, ``finish`` is called again on the eager outputs
        of the same ``args``, so it must be safe to redo (e.g. zero the gradients first).
        """
        fn = self.compiled.get(name)
        if fn is not None:
            try:
                return finish(fn(*args))
            except self.passthrough:
                raise
            except Exception as exc:  # any failure means: run eagerly
                self._fall_back(exc)
        return finish(self.eager[name](*args))

    def _fall_back(self, exc: BaseException) -> None:
        lines = str(exc).strip().splitlines()
        first = lines[0] if lines else ""
        cause = f"{type(exc).__name__}: {first[:300]}" if first else type(exc).__name__
        self.failure = cause
        self.compiled = {}
        warnings.warn(f"{COMPILE_WARNING} ({cause})", RuntimeWarning, stacklevel=3)
