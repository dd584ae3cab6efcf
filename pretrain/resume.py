"""Resume state: everything a run needs to continue (weights, optimiser states, replay buffer,
counters, RNG states), in one safetensors file written atomically. Nothing is pickled.

Example:
    >>> import tempfile, torch
    >>> from pretrain.resume import load_state, save_state
    >>> with tempfile.TemporaryDirectory() as d:
    ...     save_state(d + "/s.safetensors", {"w": torch.ones(2)}, {"step": 3})
    ...     tensors, meta = load_state(d + "/s.safetensors")
    >>> tensors["w"].tolist(), meta["step"]
    ([1.0, 1.0], 3)
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import save_file

from latentwrap.errors import ResumeStateError

__all__ = ["ResumeStateError", "check_state", "save_state", "load_state",
           "optimizer_to_tensors", "optimizer_from_tensors"]

#: What every resume state holds: its ``meta`` keys and the tensors outside the modules.
_META_KEYS = ("config", "optimizers", "counters", "np_random")
_COUNTERS = ("env_step", "agent_step", "episode")
_TENSORS = ("rng.generator", "rng.torch")


def save_state(path: str | os.PathLike, tensors: dict[str, torch.Tensor], meta: dict) -> None:
    """Writes tensors plus JSON ``meta`` to ``path`` via a temp file and an atomic rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        save_file({k: v.detach().cpu().contiguous() for k, v in tensors.items()}, tmp,
                  metadata={"meta": json.dumps(meta)})
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def load_state(path: str | os.PathLike) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Inverse of :func:`save_state`.

    Raises:
        ResumeStateError: If the file is not safetensors with a JSON ``meta`` (named).
    """
    meta = _read_meta(path)[0]
    try:
        with safe_open(str(path), framework="pt") as f:
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except (SafetensorError, OSError, ValueError, RuntimeError) as exc:
        raise _error(path, f"its tensors cannot be read ({exc})") from None
    return tensors, meta


def _read_meta(path: str | os.PathLike) -> tuple[Any, set[str]]:
    """The header's JSON ``meta`` and the tensor names, without reading any tensor."""
    try:
        with safe_open(str(path), framework="pt") as f:
            header, names = f.metadata() or {}, set(f.keys())
    except (SafetensorError, OSError, ValueError, RuntimeError) as exc:
        raise _error(path, f"not a safetensors file ({exc})") from None
    if "meta" not in header:
        raise _error(path, "its header has no 'meta' entry")
    try:
        return json.loads(header["meta"]), names
    except json.JSONDecodeError as exc:
        raise _error(path, f"its meta is not valid JSON ({exc})") from None


def check_state(path: str | os.PathLike) -> dict[str, Any]:
    """Reads a pretraining run's resume state's header only and checks it: safetensors, with a
    JSON ``meta`` that holds the config, counters, optimiser and RNG states, and the RNG tensors.

    Returns:
        The ``meta`` object.

    Raises:
        ResumeStateError: Naming what is wrong, e.g. ``not a safetensors file``.

    Example:
        >>> import tempfile
        >>> with tempfile.NamedTemporaryFile(suffix=".safetensors") as f:
        ...     _ = f.write(b"garbage")
        ...     _ = f.flush()
        ...     check_state(f.name)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        latentwrap.errors.ResumeStateError: ... is not a readable resume state: not a safetensors...
    """
    meta, names = _read_meta(path)
    if not isinstance(meta, dict):
        raise _error(path, f"its meta is not a JSON object: {meta!r:.60}")
    missing = [k for k in _META_KEYS if k not in meta]
    if missing:
        raise _error(path, f"its meta lacks {missing}")
    counters = meta["counters"]
    if not isinstance(meta["config"], dict) or not isinstance(counters, dict) or any(
            isinstance(counters.get(k), bool) or not isinstance(counters.get(k), int)
            or counters[k] < 0 for k in _COUNTERS):
        raise _error(path, f"its config or counters are damaged (counters: {counters!r:.80})")
    lacking = [k for k in _TENSORS if k not in names]
    if lacking:
        raise _error(path, f"it lacks the tensors {lacking}")
    return meta


def _error(path: str | os.PathLike, why: str) -> ResumeStateError:
    return ResumeStateError(f"{path} is not a readable resume state: {why}; start the run "
                            "again without --resume (in a new --out), or restore the file")


def optimizer_to_tensors(prefix: str, optim: torch.optim.Optimizer
                         ) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Splits an optimiser's state dict into named tensors and JSON-able metadata."""
    sd = optim.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, dict[str, Any]] = {}
    for pid, state in sd["state"].items():
        for key, value in state.items():
            if torch.is_tensor(value):
                tensors[f"{prefix}.{pid}.{key}"] = value
            else:
                scalars.setdefault(str(pid), {})[key] = value
    return tensors, {"param_groups": sd["param_groups"], "scalars": scalars}


def optimizer_from_tensors(prefix: str, optim: torch.optim.Optimizer,
                           tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> None:
    """Restores what :func:`optimizer_to_tensors` produced into ``optim``.

    A state saved with the same parameters split into other parameter groups (same flat order,
    e.g. before the reward head joined the decayed group) is regrouped: each parameter keeps
    its saved state, and the groups' hyperparameters are those ``optim`` was built with.

    Raises:
        ValueError: If the saved state holds another number of parameters, or a state tensor
            whose shape is not its parameter's.
    """
    state: dict[int, dict[str, Any]] = {}
    for name, value in tensors.items():
        if name.startswith(prefix + "."):
            pid, key = name[len(prefix) + 1:].split(".", 1)
            state.setdefault(int(pid), {})[key] = value
    for pid, values in meta.get("scalars", {}).items():
        state.setdefault(int(pid), {}).update(values)
    # JSON turned tuples (Adam's betas) into lists; give them back as the optimiser made them.
    groups = [{k: tuple(v) if isinstance(v, list) and k != "params" else v
               for k, v in group.items()} for group in meta["param_groups"]]
    if [len(g["params"]) for g in groups] != [len(g["params"]) for g in optim.param_groups]:
        state, groups = _regrouped(optim, state, groups)
    optim.load_state_dict({"state": state, "param_groups": groups})


def _regrouped(optim: torch.optim.Optimizer, state: dict[int, dict[str, Any]],
               groups: list[dict[str, Any]]) -> tuple[dict[int, dict[str, Any]], list[dict]]:
    """Saved per-parameter state moved onto ``optim``'s own groups, by flat parameter order."""
    saved_ids = [pid for group in groups for pid in group["params"]]
    current = optim.state_dict()["param_groups"]
    current_ids = [pid for group in current for pid in group["params"]]
    params = [p for group in optim.param_groups for p in group["params"]]
    if len(saved_ids) != len(current_ids):
        raise ValueError(f"the saved optimiser state holds {len(saved_ids)} parameters, the "
                         f"optimiser {len(current_ids)}; it was saved for another model")
    moved: dict[int, dict[str, Any]] = {}
    for old, new, param in zip(saved_ids, current_ids, params, strict=True):
        if old not in state:
            continue
        for key, value in state[old].items():
            if torch.is_tensor(value) and value.dim() > 0 and value.shape != param.shape:
                raise ValueError(f"saved optimiser state {key!r} of parameter {old} has shape "
                                 f"{tuple(value.shape)}, the parameter {tuple(param.shape)}; "
                                 "it was saved for another model")
        moved[new] = state[old]
    return moved, current
