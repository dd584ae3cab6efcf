"""``python -m pretrain``: pretrain a TCRL checkpoint for a task.

Example:
    python -m pretrain --env dm_control/cartpole-swingup-v0 --steps 100000 --seed 1 --out runs/cs
    python -m pretrain --resume --out runs/cs          # continue an interrupted run
    python -m pretrain --env Pendulum-v1 --steps 20000 --set batch_size=256 --set lr=1e-3
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import typing
from collections.abc import Sequence
from pathlib import Path

from pretrain.config import Config

__all__ = ["main", "parse_args"]


def _count(text: str) -> int:
    """A whole number of steps, also in float notation (``1e4``)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if not value.is_integer():
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}")
    return int(value)


def _coerce(field: dataclasses.Field, text: str) -> object:
    hint = typing.get_type_hints(Config)[field.name]
    if typing.get_origin(hint) is dict:  # e.g. planner={"horizon": 8}
        value = json.loads(text)
        if not isinstance(value, dict):
            raise ValueError(f"{field.name} takes a JSON object, got {text!r}")
        return value
    args = [a for a in typing.get_args(hint) if a is not type(None)] or [hint]
    base = args[0]
    if text.lower() == "none" and type(None) in typing.get_args(hint):
        return None
    if base is bool:
        if text.lower() in ("1", "true", "yes"):
            return True
        if text.lower() in ("0", "false", "no"):
            return False
        raise ValueError(f"{field.name} takes true/false, got {text!r}")
    if base is int:
        try:
            return _count(text)
        except argparse.ArgumentTypeError as exc:
            raise ValueError(str(exc)) from None
    if base in (float, str):
        return base(text)
    return json.loads(text)


def parse_args(argv: Sequence[str] | None = None) -> tuple[Config, bool, bool]:
    """Parses the command line into ``(config, resume, progress)``.

    Example:
        >>> cfg, resume, _ = parse_args(["--env", "Pendulum-v1", "--steps", "1e4",
        ...                              "--set", "batch_size=64"])
        >>> cfg.env, cfg.steps, cfg.batch_size, resume
        ('Pendulum-v1', 10000, 64, False)
    """
    p = argparse.ArgumentParser(prog="python -m pretrain", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    d = Config()
    p.add_argument("--env", default=None, help=f"Gymnasium env id (default {d.env})")
    p.add_argument("--steps", default=None, type=_count,
                   help="env steps (default by preset: 500k easy, 1M medium, 5M hard)")
    p.add_argument("--seed", default=None, type=int, help=f"seed (default {d.seed})")
    p.add_argument("--out", default=None, help=f"output directory (default {d.out})")
    p.add_argument("--mode", default=None, choices=["ddpg", "dynamics"],
                   help="ddpg: TCRL (DDPG on latents); dynamics: TCRL-dynamics (MPPI only)")
    p.add_argument("--device", default=None, help="auto (CUDA when present), cpu, cuda, ...")
    p.add_argument("--threads", default=None, type=int,
                   help="torch CPU threads (1 per run when several runs share the cores)")
    p.add_argument("--eval-every", default=None, type=_count, help="env steps between evals")
    p.add_argument("--eval-episodes", default=None, type=int, help="episodes per evaluation")
    p.add_argument("--bf16", action="store_true", help="bfloat16 autocast for the updates")
    p.add_argument("--pixels", action="store_true",
                   help="learn from rendered frames (set image_size, frame_stack, camera_id, "
                        "inverse_dynamics with --set)")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --out from its last checkpoint")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override any Config field (repeatable), e.g. --set batch_size=256")
    args = p.parse_args(argv)

    values: dict[str, object] = {}
    if args.resume:
        out = Path(args.out or d.out)
        saved = out / "config.json"
        if saved.is_file():
            values.update(json.loads(saved.read_text()))
    fields = {f.name: f for f in dataclasses.fields(Config)}
    for item in args.set:
        name, sep, text = item.partition("=")
        if not sep or name not in fields:
            p.error(f"--set takes FIELD=VALUE with FIELD one of {sorted(fields)}; got {item!r}")
        try:
            values[name] = _coerce(fields[name], text)
        except ValueError as exc:
            p.error(f"--set {item}: {exc}")
    direct = {"env": args.env, "steps": args.steps,
              "seed": args.seed, "out": args.out, "mode": args.mode, "device": args.device,
              "threads": args.threads,
              "eval_every": args.eval_every,
              "eval_episodes": args.eval_episodes, "bf16": True if args.bf16 else None,
              "pixels": True if args.pixels else None}
    values.update({k: v for k, v in direct.items() if v is not None})
    return Config(**values), args.resume, not args.no_progress


def main(argv: Sequence[str] | None = None) -> int:
    """Runs the CLI; returns the process exit code."""
    from pretrain.agent import NonFiniteLossError
    from pretrain.trainer import Trainer

    cfg, resume, progress = parse_args(argv)
    try:
        trainer = Trainer(cfg, resume=resume, progress=progress)
        result = trainer.run()
    except NonFiniteLossError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 3
    except (FileNotFoundError, ValueError, TypeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({**result, "out": str(trainer.out)}))
    return 130 if result["interrupted"] else 0


if __name__ == "__main__":
    sys.exit(main())
