"""``python -m pretrain`` (or ``latentwrap-pretrain``): pretrain a TCRL checkpoint for a task.

Example:
    python -m pretrain --env dm_control/cartpole-swingup-v0 --steps 100000 --seed 1 --out runs/cs
    python -m pretrain --resume --out runs/cs          # continue an interrupted run
    python -m pretrain --env Pendulum-v1 --steps 20000 --set batch_size=256 --set lr=1e-3
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import difflib
import functools
import inspect
import json
import sys
import textwrap
import typing
from collections.abc import Sequence
from pathlib import Path

from pretrain.config import Config

__all__ = ["checked_args", "field_docs", "parse_args"]

_TRUE, _FALSE = ("1", "true", "yes", "on"), ("0", "false", "no", "off")


def _count(text: str) -> int:
    """A whole number of steps, also in float notation (``1e4``)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if not value.is_integer():
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}")
    return int(value)


def field_docs() -> dict[str, str]:
    """Each :class:`~pretrain.config.Config` field's docstring, read from the class's source.

    A dataclass field's docstring is a string statement after the field, which Python does not
    keep at runtime; it is read here with ``ast``.

    Example:
        >>> field_docs()["batch_size"]
        'Sub-trajectories per update.'
    """
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(Config)))
    except (OSError, TypeError):  # no source at hand: the help lists types and defaults only
        return {}
    docs: dict[str, str] = {}
    body = tree.body[0].body
    for node, after in zip(body, body[1:], strict=False):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                and isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant)
                and isinstance(after.value.value, str)):
            docs[node.target.id] = inspect.cleandoc(after.value.value)
    return docs


def _type_name(f: dataclasses.Field) -> str:
    return f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))


def _default(f: dataclasses.Field) -> object:
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return f.default


@functools.cache  # read once per process: the source is parsed with ast
def _fields_help() -> str:
    """The help's list of every Config field: ``name: type = default`` and its docstring."""
    docs = field_docs()
    lines = ["Config fields, each as FIELD: TYPE = DEFAULT (set any with --set FIELD=VALUE;",
             "the flags above set the fields of their name and win over --set):"]
    for f in dataclasses.fields(Config):
        lines.append(f"  {f.name}: {_type_name(f)} = {_default(f)!r}")
        doc = " ".join(docs.get(f.name, "").replace("``", "").split())
        if doc:
            lines.append(textwrap.fill(doc, width=96, initial_indent=" " * 6,
                                       subsequent_indent=" " * 6))
    return "\n".join(lines)


def _expected(f: dataclasses.Field) -> str:
    """What a field takes, in words, for an error message."""
    hint = typing.get_type_hints(Config)[f.name]
    args = [a for a in typing.get_args(hint) if a is not type(None)] or [hint]
    base = dict if typing.get_origin(hint) is dict else args[0]
    words = {int: "a whole number, 1e4 notation too", float: "a number", str: "text",
             bool: "true or false", dict: "a JSON object"}.get(base, "a JSON value")
    if type(None) in typing.get_args(hint):
        words += ", or none"
    return f"{_type_name(f)} ({words})"


def _example(f: dataclasses.Field) -> str:
    """A ``--set`` argument that would be accepted for the field."""
    default = _default(f)
    hint = typing.get_type_hints(Config)[f.name]
    if typing.get_origin(hint) is dict:
        return f"--set '{f.name}={{\"horizon\": 8}}'"
    if default is None:
        base = ([a for a in typing.get_args(hint) if a is not type(None)] or [hint])[0]
        value = {int: "100", float: "0.1"}.get(base, "...")
        return f"--set {f.name}={value} or --set {f.name}=none"
    if isinstance(default, bool):
        return f"--set {f.name}={str(not default).lower()}"
    return f"--set {f.name}={default}"


def _coerce(f: dataclasses.Field, text: str) -> object:
    """``text`` as a value of the field's declared type.

    Raises:
        ValueError: If ``text`` is not such a value (the message says what is expected).
    """
    hint = typing.get_type_hints(Config)[f.name]
    optional = type(None) in typing.get_args(hint)
    if optional and text.lower() == "none":
        return None
    if typing.get_origin(hint) is dict:  # e.g. planner={"horizon": 8}
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = None
        if not isinstance(value, dict):
            raise ValueError
        return value
    base = ([a for a in typing.get_args(hint) if a is not type(None)] or [hint])[0]
    if base is bool:
        if text.lower() in _TRUE:
            return True
        if text.lower() in _FALSE:
            return False
        raise ValueError
    if base is int:
        try:
            return _count(text)
        except argparse.ArgumentTypeError:
            raise ValueError from None
    if base in (float, str):
        return base(text)
    return json.loads(text)


def _set_value(item: str, fields: dict[str, dataclasses.Field]) -> tuple[str, object]:
    """``FIELD=VALUE`` parsed into the field's name and its typed value.

    Raises:
        ValueError: Naming the field, what it takes and a form that works.
    """
    name, sep, text = item.partition("=")
    if name not in fields:
        close = difflib.get_close_matches(name, fields, n=1)
        hint = f"did you mean {close[0]!r}? " if close else ""
        raise ValueError(f"--set {item}: {name!r} is not a Config field; {hint}"
                         "`python -m pretrain --help` lists every field with its type and "
                         "default")
    f = fields[name]
    if not sep:
        raise ValueError(f"--set {item}: expected FIELD=VALUE, e.g. {_example(f)}")
    try:
        return name, _coerce(f, text)
    except ValueError:
        raise ValueError(f"--set {item}: {name} takes {_expected(f)}, got {text!r}; "
                         f"e.g. {_example(f)}") from None


def _parser() -> argparse.ArgumentParser:
    # the module docstring, the command's usage, is the help's description
    prog = ("latentwrap-pretrain" if Path(sys.argv[0]).name == "latentwrap-pretrain"
            else "python -m pretrain")
    p = argparse.ArgumentParser(prog=prog, description=__doc__, epilog=_fields_help(),
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default=None, help="Gymnasium env id")
    p.add_argument("--steps", default=None, type=_count, help="env steps to train for (1e5 too)")
    p.add_argument("--seed", default=None, type=int, help="seed")
    p.add_argument("--out", default=None, help="output directory")
    p.add_argument("--mode", default=None, choices=["ddpg", "dynamics"],
                   help="ddpg: TCRL (DDPG on latents); dynamics: TCRL-dynamics (MPPI only)")
    p.add_argument("--device", default=None, help="auto (CUDA when present), cpu, cuda, ...")
    p.add_argument("--threads", default=None, type=int,
                   help="torch CPU threads (1 per run when several runs share the cores)")
    p.add_argument("--eval-every", default=None, type=_count, help="env steps between evals")
    p.add_argument("--eval-episodes", default=None, type=int, help="episodes per evaluation")
    precision = p.add_mutually_exclusive_group()
    precision.add_argument("--bf16", action="store_true",
                           help="bfloat16 autocast for the updates (sets bf16=true)")
    precision.add_argument("--fp32", action="store_true",
                           help="float32 updates, the default (sets bf16=false)")
    p.add_argument("--compile", action="store_true",
                   help="torch.compile the update's losses (sets compile=true)")
    p.add_argument("--pixels", action="store_true",
                   help="learn from rendered frames (set image_size, frame_stack, camera_id, "
                        "inverse_dynamics with --set)")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --out from its last checkpoint")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override any Config field (repeatable; listed below), e.g. "
                        "--set batch_size=256")
    return p


def parse_args(argv: Sequence[str] | None = None) -> tuple[Config, bool, bool]:
    """Parses the command line into ``(config, resume, progress)``.

    Example:
        >>> cfg, resume, _ = parse_args(["--env", "Pendulum-v1", "--steps", "1e4",
        ...                              "--set", "batch_size=64"])
        >>> cfg.env, cfg.steps, cfg.batch_size, resume
        ('Pendulum-v1', 10000, 64, False)
    """
    p = _parser()
    args = p.parse_args(argv)

    values: dict[str, object] = {}
    fields = {f.name: f for f in dataclasses.fields(Config)}
    if args.resume:
        saved = Path(args.out or Config().out) / "config.json"
        if saved.is_file():
            try:
                values.update(_saved_config(saved, fields))
            except ValueError as exc:
                p.error(f"cannot resume: {exc}")
            # a run begun before evaluations took new starts keeps its fixed ones
            values.setdefault("eval_fixed_starts", True)
    for item in args.set:
        try:
            name, value = _set_value(item, fields)
        except ValueError as exc:
            p.error(str(exc))
        values[name] = value
    direct = {"env": args.env, "steps": args.steps,
              "seed": args.seed, "out": args.out, "mode": args.mode, "device": args.device,
              "threads": args.threads,
              "eval_every": args.eval_every,
              "eval_episodes": args.eval_episodes,
              "bf16": True if args.bf16 else (False if args.fp32 else None),
              "compile": True if args.compile else None,
              "pixels": True if args.pixels else None}
    values.update({k: v for k, v in direct.items() if v is not None})
    return Config(**values), args.resume, not args.no_progress


def _saved_config(path: Path, fields: dict[str, dataclasses.Field]) -> dict[str, object]:
    """The fields a run's ``config.json`` holds.

    Raises:
        ValueError: If it is not JSON, not an object, or holds fields Config does not know.
    """
    try:
        saved = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path} is not a readable JSON file ({exc}); restore it, or start "
                         "the run again without --resume") from None
    if not isinstance(saved, dict):
        raise ValueError(f"{path} holds {type(saved).__name__}, not the JSON object "
                         "`python -m pretrain` writes; restore it")
    unknown = sorted(set(saved) - set(fields))
    if unknown:
        raise ValueError(f"{path} has field(s) {str(unknown)[:200]} that no pretraining "
                         "config has; was it written by another program? Restore it, or start "
                         "the run again without --resume")
    return saved


def _error(exc: BaseException) -> str:
    """One ``error:`` line for an exception (a multi-line message is joined)."""
    return "error: " + " ".join(str(exc).split())


def checked_args(argv: Sequence[str] | None = None) -> tuple[Config, bool, bool]:
    """:func:`parse_args`, then every check that needs no env and no model
    (:func:`pretrain.preflight.check_run`): a bad input prints one ``error:`` line to stderr and
    exits with code 2.

    Example:
        >>> checked_args(["--env", "Pendulum-v1", "--set", "lr=inf"])
        Traceback (most recent call last):
        ...
        SystemExit: 2
    """
    cfg, resume, progress = parse_args(argv)
    from pretrain.preflight import check_run  # after parsing: --help needs no torch

    try:
        check_run(cfg, resume=resume)
    except (FileNotFoundError, ValueError, TypeError) as exc:
        print(_error(exc), file=sys.stderr)
        raise SystemExit(2) from None
    return cfg, resume, progress
