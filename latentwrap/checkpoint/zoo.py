"""The latent zoo: pretrained checkpoints shipped inside the package, loadable by name.

Wherever a checkpoint path is accepted (:func:`~latentwrap.load_checkpoint`, both wrappers, the
SB3 helpers, :class:`~latentwrap.MPPIController`, :func:`~latentwrap.make_env_from_checkpoint`),
a zoo name works too, from any working directory and in any install (editable or a wheel). An
existing path always wins over a name, so a local directory called ``cartpole-swingup`` is loaded
as that directory.

The files live in ``latentwrap/checkpoint/latents/``: one ``<name>.safetensors`` per latent
(bf16 storage) and ``index.json``, which records each file's SHA-256 and the figures on its card
(``docs/zoo/<name>.md``). A file that is missing or does not match its hash raises
:class:`~latentwrap.CheckpointError` naming the file and how to reinstall.

Two kinds of latent ship, named in the table's ``kind`` column and by :func:`kind`:

- ``ddpg`` (a task's plain name, ``cartpole-swingup``): trained with its own DDPG agent
  (``--mode ddpg``), for model-free agents on the latent and for plans guided by the stored
  actor and critic;
- ``dynamics`` (``cartpole-swingup-dynamics``): trained on data its own MPPI plans collected
  (``--mode dynamics``, the paper's TCRL-dynamics, at the paper's per-task action repeat), no
  actor and no critic, for planning only (``MPPIController.from_preset(name, "realtime")``).

``python -m latentwrap zoo`` prints the zoo as a table.

Example:
    >>> from latentwrap import zoo  # doctest: +ELLIPSIS
    >>> "cartpole-swingup" in zoo.names()
    True
    >>> zoo.entry("cartpole-swingup")["env_id"]
    'dm_control/cartpole-swingup-v0'
    >>> zoo.kind("cartpole-swingup")
    'ddpg'
    >>> zoo.resolve_name("cartpole-swingp")
    Traceback (most recent call last):
    ...
    latentwrap.errors.UnknownLatentError: no checkpoint at cartpole-swingp, and it is not a zoo ...
"""

from __future__ import annotations

import difflib
import hashlib
import json
import os
import sys
from functools import cache
from pathlib import Path
from typing import Any

from latentwrap.errors import CheckpointError, UnknownLatentError

__all__ = ["KINDS", "UnknownLatentError", "ZOO_DIR", "entry", "kind", "names", "path",
           "resolve_name", "table"]

ZOO_DIR = Path(__file__).resolve().parent / "latents"
"""Where the zoo's files are installed."""
INDEX = "index.json"
_REINSTALL = ("reinstall latentwrap to restore it (pip install --force-reinstall --no-deps "
              "latentwrap, or pip install -e . again in a checkout)")


#: What each kind of latent is for, as the table's ``kind`` column says it.
KINDS = {"ddpg": "features + actor (DDPG)", "dynamics": "planning only (MPPI)"}


@cache
def _index() -> dict[str, dict[str, Any]]:
    file = ZOO_DIR / INDEX
    try:
        data = json.loads(file.read_text())
        latents = data["latents"]
        if not isinstance(latents, dict):
            raise TypeError(f"'latents' is a {type(latents).__name__}, not an object")
    except FileNotFoundError:
        raise CheckpointError(f"the zoo index {file} is missing; {_REINSTALL}") from None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise CheckpointError(f"the zoo index {file} is damaged ({exc}); {_REINSTALL}") from exc
    return latents


def names(kind: str | None = None) -> list[str]:
    """The zoo's names, sorted; only those of ``kind`` (a key of :data:`KINDS`) if given.

    Raises:
        ValueError: For a ``kind`` that is not a key of :data:`KINDS`.
    """
    if kind is None:
        return sorted(_index())
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {sorted(KINDS)}, got {kind!r}")
    return sorted(n for n, e in _index().items() if (e.get("mode") or "ddpg") == kind)


def kind(name: str) -> str:
    """``"ddpg"`` or ``"dynamics"``: how ``name`` was trained, so what it is for (:data:`KINDS`).

    Raises:
        UnknownLatentError: If ``name`` is not in the zoo.
    """
    return entry(name).get("mode") or "ddpg"


def entry(name: str) -> dict[str, Any]:
    """The index record of ``name``: ``file``, ``sha256``, ``env_id``, ``env_steps``,
    ``eval_return`` and the card's figures (``None`` where not measured).

    Raises:
        UnknownLatentError: If ``name`` is not in the zoo (the message lists the names).
    """
    latents = _index()
    if name not in latents:
        raise UnknownLatentError(_unknown(name, f"{name!r} is not a zoo name"))
    return dict(latents[name])


def path(name: str, *, verify: bool = True) -> Path:
    """The installed file of zoo latent ``name``, checked against its recorded SHA-256.

    Raises:
        UnknownLatentError: If ``name`` is not in the zoo.
        CheckpointError: If the file is missing or damaged (with how to reinstall).
    """
    record = entry(name)
    file = ZOO_DIR / record["file"]
    if not file.is_file():
        raise CheckpointError(f"the zoo file {file} of {name!r} is missing; {_REINSTALL}")
    if verify and _sha256(file) != record["sha256"]:
        raise CheckpointError(
            f"the zoo file {file} of {name!r} is damaged (its SHA-256 differs from the one "
            f"recorded in {ZOO_DIR / INDEX}); {_REINSTALL}")
    return file


def resolve_name(ckpt: str | os.PathLike) -> str | os.PathLike:
    """``ckpt`` itself if it exists as a path or is not a plain name; else the zoo file it names.

    Raises:
        UnknownLatentError: For a plain name (no directory part, no suffix) that is neither an
            existing path nor a zoo name; the message lists the names and the closest one.
        CheckpointError: If the zoo file is missing or damaged.
    """
    if not isinstance(ckpt, str) or os.path.exists(ckpt) or not _plain(ckpt):
        return ckpt
    if ckpt not in _index():
        raise UnknownLatentError(_unknown(ckpt, f"no checkpoint at {ckpt}, and it is not a zoo "
                                                "name"))
    return path(ckpt)


def _plain(text: str) -> bool:
    return bool(text) and os.sep not in text and "/" not in text and not Path(text).suffix


def _unknown(name: str, problem: str) -> str:
    known = names()
    close = difflib.get_close_matches(name, known, n=1)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    return (f"{problem}{hint} The zoo holds: {', '.join(known)}. Pass one of them, or the "
            "path of a directory written by `python -m pretrain --out DIR`.")


@cache
def _sha256(file: Path) -> str:
    digest = hashlib.sha256()
    with open(file, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _fmt(value: Any, spec: str = ".1f") -> str:
    return "-" if value is None else format(value, spec)


def _verdict(e: dict[str, Any]) -> str:
    """The table's ``latent vs raw`` cell: the verdict, the difference of mean final returns with
    its interval, the permutation test's p-value, and whether neither input learned; ``-`` where
    not measured.

    Example:
        >>> _verdict({"sac_verdict": "better", "sac_difference": [64.4, 37.8, 92.5],
        ...           "sac_p": 0.0079})
        'better, +64 [+38, +92], p 0.008'
    """
    verdict = e.get("sac_verdict")
    if not verdict:
        return "-"
    word, *flag = verdict.split("; ", 1)
    if e.get("sac_difference"):
        value, low, high = e["sac_difference"]
        word += f", {value:+.0f}" + ("" if low is None else f" [{low:+.0f}, {high:+.0f}]")
    if e.get("sac_p") is not None:
        word += f", p {e['sac_p']:.3f}"
    return "; ".join([word, *flag])


def _seeds(e: dict[str, Any]) -> str:
    """The table's ``seeds`` cell: pretraining seeds run (where several ran, a DDPG latent ships
    the best one, a planning latent the one it names) and SAC runs on raw states + on the latent.

    Example:
        >>> _seeds({"seed": 2, "seeds_run": [1, 2], "sac_runs": [5, 5]})
        '2, best ships / 5+5'
        >>> _seeds({"seed": 1, "seeds_run": [1, 2], "mode": "dynamics"})
        '2, seed 1 ships / -'
    """
    pretraining = len(e.get("seeds_run") or [e.get("seed")])
    shipped = f"seed {e.get('seed')}" if e.get("mode") == "dynamics" else "best"
    text = f"{pretraining}, {shipped} ships" if pretraining > 1 else f"{pretraining}"
    runs = e.get("sac_runs")
    return text + " / " + ("-" if not runs else f"{runs[0]}+{runs[1]}")


def table() -> str:
    """The zoo as a Markdown table: name, kind (:data:`KINDS`), env id, env steps, the training
    run's last evaluation return (the greedy actor, or the greedy plan for a ``dynamics``
    latent) beside the authors' mean at the same budget, SAC on raw states / on the latent at
    50k env steps (mean final return), the verdict on the latent against raw states with the
    difference of means, its 95% bootstrap interval and the exact permutation test's p-value
    (its card says why), and how many seeds
    stand behind the figures: pretraining seeds run (which one ships) / SAC runs raw+latent."""
    head = ["name", "kind", "env id", "env steps", "TCRL return", "authors' mean (at)",
            "SAC raw / latent (50k)", "latent vs raw: latent - raw [95% CI], p",
            "seeds: TCRL / SAC raw+latent"]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for name in names():
        e = entry(name)
        sac = f"{_fmt(e.get('sac_raw'))} / {_fmt(e.get('sac_latent'))}"
        authors = _fmt(e.get("authors_mean"))
        if e.get("authors_step"):
            authors += f" ({e['authors_step'] // 1000}k)"
        lines.append(f"| {name} | {KINDS[e.get('mode') or 'ddpg']} | `{e['env_id']}` | "
                     f"{e['env_steps']:,} | "
                     f"{_fmt(e.get('eval_return'))} | {authors} | {sac} | "
                     f"{_verdict(e)} | {_seeds(e)} |")
    return "\n".join(lines)


def main() -> int:
    """``python -m latentwrap zoo``: prints :func:`table`; a damaged index is one ``error:`` line
    and exit code 2."""
    try:
        print(table())
    except CheckpointError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0
