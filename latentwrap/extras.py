"""The optional dependencies (pyproject's extras) that some envs need, and the error that names
the extra to install when one is missing.

The DeepMind Control Suite (``dm_control/<domain>-<task>-v0`` ids) is the ``dmc`` extra:
dm-control needs labmaze, which has wheels for Python 3.10 to 3.12 only, so the core library
installs without it.

Example:
    >>> require_dmc("Pendulum-v1")  # not a DMC id: nothing to check
    >>> DMC_INSTALL
    "pip install 'latentwrap[dmc]'"
"""

from __future__ import annotations

import importlib.util

__all__ = ["DMC_INSTALL", "DMC_PREFIX", "require_dmc"]

DMC_PREFIX = "dm_control/"
"""The Gymnasium namespace shimmy registers the DeepMind Control Suite envs under."""

DMC_INSTALL = "pip install 'latentwrap[dmc]'"
"""What installs the DMC envs' packages (dm-control, MuJoCo, shimmy)."""

# (distribution, import name) of what the dm_control/ ids need at env creation
_DMC_MODULES = (("dm-control", "dm_control"), ("shimmy", "shimmy"))


def require_dmc(env_id: str) -> None:
    """Checks that a ``dm_control/`` id's packages are installed, without importing them.

    Importing them waits until the GL backend is chosen (see :mod:`latentwrap.rendering`), so
    this only looks them up. Other ids need nothing and pass.

    Args:
        env_id: A Gymnasium id.

    Raises:
        ModuleNotFoundError: For a ``dm_control/`` id while dm-control or shimmy is missing; the
            message names the ``dmc`` extra.

    Example:
        >>> require_dmc("CartPole-v1")
    """
    if not env_id.startswith(DMC_PREFIX):
        return
    missing = [(dist, module) for dist, module in _DMC_MODULES
               if importlib.util.find_spec(module) is None]
    if missing:
        names = " and ".join(dist for dist, _ in missing)
        raise ModuleNotFoundError(
            f"{env_id!r} is a DeepMind Control Suite env, which needs {names} (not installed); "
            f"install the dmc extra with {DMC_INSTALL} (Python 3.10 to 3.12)",
            name=missing[0][1],
        )
