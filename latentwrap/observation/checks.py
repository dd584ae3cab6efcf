"""The parts of the observation check (:func:`latentwrap.observation.check_observation`): Dict
keys by name, real numeric dtypes, each entry's shape and the batch size, with the messages that
name the entry at fault.

Example:
    >>> fits((), (1,)), fits((6,), (2, 3)), fits((3, 2), (2, 3))
    (True, True, False)
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, Protocol

import numpy as np

__all__ = ["batch_of", "check_kind", "entries", "entry_array", "fits"]


class _Spec(Protocol):
    """What the checks read of an :class:`~latentwrap.observation.ObservationSpec`."""

    shape: tuple[int, ...]
    keys: tuple[str, ...] | None
    key_shapes: Mapping[str, tuple[int, ...]]

    @property
    def pixels(self) -> bool: ...


def fits(got: tuple[int, ...], want: tuple[int, ...]) -> bool:
    """Whether an entry of shape ``got`` is one of shape ``want``: the same shape, the same up to
    axes of size 1 (``()`` for ``(1,)``), or raveled (``(6,)`` for ``(2, 3)``). A transposed
    ``(3, 2)`` for ``(2, 3)`` is not: its values would land in the wrong places."""
    got, want = tuple(got), tuple(want)
    if got == want or got == (math.prod(want),):
        return True
    return tuple(s for s in got if s != 1) == tuple(s for s in want if s != 1)


def _kind(dtype: Any) -> str:
    """numpy's one-letter dtype kind, also for a torch dtype (``torch.bfloat16`` is ``"f"``)."""
    if isinstance(dtype, np.dtype):
        return dtype.kind
    name = str(dtype).removeprefix("torch.")
    for prefix, kind in (("bool", "b"), ("complex", "c"), ("uint", "u"), ("int", "i"),
                         ("float", "f"), ("bfloat", "f"), ("half", "f"), ("double", "f")):
        if name.startswith(prefix):
            return kind
    return "O"


_KIND_WORDS = {"b": "bool", "c": "complex", "O": "object", "U": "string", "S": "bytes",
               "V": "structured", "M": "datetime", "m": "timedelta"}


def entries(spec: _Spec, obs: Any, where: str) -> dict[str | None, Any]:
    """The observation's parts by Dict key (``{None: obs}`` for a Box), keys checked by name."""
    if spec.keys is None:
        if isinstance(obs, Mapping):
            raise TypeError(f"{where}: the checkpoint expects a Box observation (an array of "
                            f"shape {spec.shape}), got a dict with keys {list(obs)}")
        return {None: obs}
    if not isinstance(obs, Mapping):
        raise TypeError(f"{where}: expected a dict observation with keys {list(spec.keys)}, "
                        f"got {type(obs).__name__}")
    fix = "pass the observation the env built by latentwrap.make_env_from_checkpoint gives"
    missing = [k for k in spec.keys if k not in obs]
    if missing:
        raise ValueError(f"{where}: the observation lacks Dict key(s) {missing} (it has "
                         f"{list(obs)}); {fix}")
    extra = [k for k in obs if k not in spec.key_shapes]
    if extra:
        raise ValueError(f"{where}: the observation has Dict key(s) {extra} the checkpoint does "
                         f"not know (it expects {list(spec.keys)}); {fix}")
    return {k: obs[k] for k in spec.keys}


def _what(key: str | None) -> str:
    return "observation" if key is None else f"observation entry {key!r}"


def entry_array(spec: _Spec, value: Any, key: str | None, where: str) -> np.ndarray:
    try:
        arr = np.asarray(value)
    except (ValueError, TypeError) as exc:  # ragged nested lists, CUDA tensors...
        raise ValueError(f"{where}: {_what(key)} is not an array of numbers ({exc})") from None
    check_kind(arr.dtype, key, where)
    if spec.pixels and arr.dtype != np.uint8:
        if arr.dtype.kind == "f":
            raise ValueError(f"{where}: {_what(key)} is {arr.dtype}; a pixel checkpoint takes "
                             "uint8 frames (0-255), as latentwrap's pixel envs give them")
        if arr.size and (arr.min() < 0 or arr.max() > 255):
            raise ValueError(f"{where}: {_what(key)} has values outside 0-255 "
                             f"({arr.min()} to {arr.max()}); a pixel checkpoint takes uint8 "
                             "frames")
    return arr


def check_kind(dtype: Any, key: str | None, where: str) -> None:
    kind = _kind(dtype)
    if kind not in "fiu":
        words = _KIND_WORDS.get(kind, str(dtype))
        fix = ("take the real part (or the magnitude) yourself if that is what the model "
               "was trained on" if kind == "c" else "convert it to floats")
        raise TypeError(f"{where}: {_what(key)} has dtype {dtype} ({words}); observations "
                        f"must be real numbers (float or integer); {fix}")


def batch_of(spec: _Spec, shapes: dict[str | None, tuple[int, ...]],
              batch: int | str | None, where: str) -> int | None:
    """The batch size the entries' shapes show (``None``: one observation), checked."""
    want = {None: spec.shape} if spec.keys is None else dict(spec.key_shapes)
    exact = spec.keys is None  # a Box takes its exact shape; Dict entries may be reshaped
    fit = (lambda g, w: g == w) if exact else fits
    if batch is None:
        for key, got in shapes.items():
            if not fit(got, want[key]):
                raise ValueError(_shape_error(spec, shapes, key, None, where))
        return None
    if batch == "any":
        leads = {s[0] for s in shapes.values() if s}
        n = leads.pop() if len(leads) == 1 else None
        if n is None or n == 0:
            sizes = {k: (s[0] if s else None) for k, s in shapes.items()}
            raise ValueError(
                f"{where}: a batch needs one leading batch size N >= 1 on every "
                f"{'entry' if spec.keys else 'observation'}, got shapes "
                f"{_show(shapes)} (batch sizes {_show(sizes)}); the checkpoint expects "
                f"{_show(want)} for one observation")
    elif isinstance(batch, bool) or not isinstance(batch, int) or batch < 1:
        raise TypeError(f"batch must be None, 'any' or an int >= 1, got {batch!r}")
    else:
        n = batch
    for key, got in shapes.items():
        if not got or got[0] != n:
            lead = got[0] if got else "no batch axis"
            raise ValueError(
                f"{where}: {_what(key)} has shape {got} (batch size {lead}), expected "
                f"{(n, *want[key])} for a batch of {n}; every "
                f"{'entry' if spec.keys else 'observation'} needs the batch size first"
                + ("" if spec.keys is None else f" (entry shapes: {_show(shapes)})"))
        if not fit(got[1:], want[key]):
            raise ValueError(_shape_error(spec, shapes, key, n, where))
    return n


def _show(mapping: Mapping[str | None, Any]) -> Any:
    return mapping[None] if None in mapping else dict(mapping)


def _shape_error(spec: _Spec, shapes: Mapping[str | None, tuple[int, ...]],
                 key: str | None, n: int | None, where: str) -> str:
    lead = () if n is None else (n,)
    if spec.keys is None:
        return (f"{where}: observation has shape {shapes[None]}, expected "
                f"{(*lead, *spec.shape)}; build the env the checkpoint was trained on "
                "(latentwrap.make_env_from_checkpoint)")
    want = spec.key_shapes[key]
    got = shapes[key][len(lead):]
    head = f"{where}: Dict observation entry {key!r} has shape {got}"
    if math.prod(got) != math.prod(want):
        total = sum(math.prod(s[len(lead):]) for s in shapes.values())
        head += (f" where the checkpoint expects {want}: the observation flattens to shape "
                 f"{(*lead, total)}, expected {(*lead, *spec.shape)}")
    else:
        head += (f", the checkpoint expects {want} (the same size, another layout: its values "
                 "would land in the wrong places)")
    return (f"{head}; entry shapes are {dict(shapes)}, the checkpoint expects "
            f"{dict(spec.key_shapes)}")
