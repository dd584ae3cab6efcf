"""Shared by the scripts that study a run's last snapshot: arguments, loading, provenance.

    p = run_snapshot.parser(__doc__)
    p.add_argument("--episodes", type=int, default=3)
    args = p.parse_args()
    trainer = run_snapshot.load(args)  # prints the machine, revision and command
"""

from __future__ import annotations

import argparse
import sys

import torch
from provenance import describe

from pretrain.trainer import Trainer


def parser(doc: str | None) -> argparse.ArgumentParser:
    """An argument parser with the run directory and ``--threads``."""
    p = argparse.ArgumentParser(description=doc,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", help="a run directory holding config.json and resume.safetensors")
    p.add_argument("--threads", type=int, default=1)
    return p


def load(args: argparse.Namespace) -> Trainer:
    """The run's trainer from its last resume state, after printing where the figures come from."""
    torch.set_num_threads(args.threads)
    trainer = Trainer.from_run(args.run)
    print(describe())
    print(f"command: python {' '.join(sys.argv)}")
    return trainer
