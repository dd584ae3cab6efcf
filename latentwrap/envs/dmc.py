"""The optional dependencies (pyproject's extras) that some envs need, and the command that
installs a missing one on the running Python.

The DeepMind Control Suite (``dm_control/<domain>-<task>-v0`` ids) is the ``dmc`` extra, which
the core library installs without. dm-control declares labmaze, which has wheels for Python 3.10
to 3.12 only; the control suite does not use it (labmaze builds ``dm_control.locomotion``'s
mazes). On Python 3.13 and newer the extra therefore installs with uv, whose dependency override
(the file :data:`DMC_OVERRIDES`, shipped with the package) leaves labmaze out;
:func:`dmc_install_command` gives the command for the running Python.

Example:
    >>> require_dmc("Pendulum-v1")  # not a DMC id: nothing to check
    >>> DMC_INSTALL
    "pip install 'latentwrap[dmc]'"
    >>> dmc_install_command((3, 12))
    "pip install 'latentwrap[dmc]'"
"""

from __future__ import annotations

import importlib.util
import shlex
import sys
from pathlib import Path

__all__ = ["DMC_HINT", "DMC_INSTALL", "DMC_OVERRIDES", "DMC_PREFIX", "DMC_REQUIREMENTS",
           "dmc_install_command", "missing_dmc", "require_dmc"]

DMC_PREFIX = "dm_control/"
"""The Gymnasium namespace shimmy registers the DeepMind Control Suite envs under."""

DMC_INSTALL = "pip install 'latentwrap[dmc]'"
"""What installs the DMC envs' packages (dm-control, MuJoCo, shimmy) on Python 3.10 to 3.12."""

DMC_REQUIREMENTS = ("dm-control>=1.0.21", "mujoco>=3.2", "shimmy[dm-control]>=2.0")
"""The ``dmc`` extra's requirements, as pyproject.toml declares them."""

DMC_OVERRIDES = Path(__file__).resolve().parents[1] / "dmc_overrides.txt"
"""uv's overrides file for the ``dmc`` extra: it drops labmaze on Python 3.13 and newer."""

DMC_HINT = "install the dmc extra"
"""The words that every missing-DMC message carries (the test suite's skip looks for them)."""

#: The first Python that labmaze has no wheel for.
_NO_LABMAZE = (3, 13)

# (distribution, import name) of what the dm_control/ ids need at env creation
_DMC_MODULES = (("dm-control", "dm_control"), ("shimmy", "shimmy"))


def dmc_install_command(version: tuple[int, int] | None = None) -> str:
    """The shell command that installs the ``dmc`` extra's packages on a Python version.

    Args:
        version: ``(major, minor)`` of the Python to install on; the running one by default.

    Returns:
        On Python 3.10 to 3.12, ``pip install 'latentwrap[dmc]'``. From 3.13 on, a pip install
        of uv, then ``python -m uv pip install`` of :data:`DMC_REQUIREMENTS` with
        :data:`DMC_OVERRIDES` as the override file (which leaves labmaze out). Run from the
        environment's ``python``, uv installs into that environment.

    Example:
        >>> cmd = dmc_install_command((3, 13))
        >>> cmd.startswith("python -m pip install uv && python -m uv pip install 'dm-control")
        True
        >>> "--override" in cmd and cmd.endswith("dmc_overrides.txt")
        True
    """
    if (version or sys.version_info[:2]) < _NO_LABMAZE:
        return DMC_INSTALL
    packages = " ".join(shlex.quote(r) for r in DMC_REQUIREMENTS)
    return (f"python -m pip install uv && python -m uv pip install {packages} "
            f"--override {shlex.quote(str(DMC_OVERRIDES))}")


def missing_dmc(env_id: str) -> list[str]:
    """The distributions that a ``dm_control/`` id needs and that are not installed.

    Only looks them up (importing them waits until the GL backend is chosen, see
    :mod:`latentwrap.envs.rendering`).

    Args:
        env_id: A Gymnasium id.

    Returns:
        The missing distributions' names (``dm-control``, ``shimmy``); empty for an id outside
        the ``dm_control/`` namespace, or where both are installed.

    Example:
        >>> missing_dmc("Pendulum-v1")
        []
    """
    if not env_id.startswith(DMC_PREFIX):
        return []
    return [dist for dist, module in _DMC_MODULES if importlib.util.find_spec(module) is None]


def require_dmc(env_id: str) -> None:
    """Checks that a ``dm_control/`` id's packages are installed, without importing them.

    Other ids need nothing and pass.

    Args:
        env_id: A Gymnasium id.

    Raises:
        ModuleNotFoundError: For a ``dm_control/`` id while dm-control or shimmy is missing; the
            message names the ``dmc`` extra and the command that installs it on this Python
            (:func:`dmc_install_command`).

    Example:
        >>> require_dmc("CartPole-v1")
    """
    missing = missing_dmc(env_id)
    if missing:
        names = " and ".join(missing)
        raise ModuleNotFoundError(
            f"{env_id!r} is a DeepMind Control Suite env, which needs {names} (not installed); "
            f"{DMC_HINT} with: {dmc_install_command()}",
            name=dict(_DMC_MODULES)[missing[0]],
        )
