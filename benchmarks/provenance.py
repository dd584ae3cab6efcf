"""Where a benchmark figure came from: CPU model, load, torch and thread count, git revision.

Every script in ``benchmarks/`` prints :func:`describe` beside its figures, so a committed
figure names the machine and the code that produced it; the scripts in ``experiments/`` import
it too (they put ``benchmarks/`` on ``sys.path`` first).
"""

from __future__ import annotations

import os
import platform
import subprocess
import sys
from pathlib import Path

import torch

__all__ = ["cpu_model", "git_revision", "load_average", "describe"]

_HERE = Path(__file__).resolve().parent


def cpu_model() -> str:
    """The CPU's model name (from /proc/cpuinfo where there is one)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def git_revision() -> str:
    """Short revision of the checkout, marked ``-dirty`` with uncommitted tracked changes to the
    code (``results/``, which running benchmarks write into, does not count)."""
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, cwd=_HERE, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--",
                                ":/", ":(exclude,top)results"],
                               capture_output=True, text=True, cwd=_HERE, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return rev + ("-dirty" if dirty.strip() else "")


def load_average() -> str:
    """The 1/5/15-minute load averages: figures taken under load are not speed figures."""
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "?"


def describe() -> str:
    """One block naming the machine, the software and the revision."""
    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "none"
    return (
        f"machine: {cpu_model()} ({os.cpu_count()} logical cores, load average "
        f"{load_average()}), GPU {gpu}\n"
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, python "
        f"{sys.version.split()[0]}, OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', 'unset')}\n"
        f"git revision: {git_revision()}"
    )
