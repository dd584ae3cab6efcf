"""Older import paths that keep working after a module moved into a subpackage.

``latentwrap.mppi`` was the planner before the planner became :mod:`latentwrap.planner`; code
that imports the old path gets the module from its new home, through a finder on
``sys.meta_path``, without a file left behind at the old place. Names that a moved module no
longer has raise :class:`~latentwrap.errors.MovedNameError` saying where they went; names kept
under an old spelling warn with a ``DeprecationWarning`` and return the new object.

Example:
    >>> import latentwrap.mppi, latentwrap.planner.controller
    >>> latentwrap.mppi.MPPIController is latentwrap.planner.controller.MPPIController
    True
    >>> from latentwrap.actions import require_box_actions  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    latentwrap.errors.MovedNameError: ...require_box_actions is now ...validation.check_box_actions
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import types
import warnings
from collections.abc import Mapping, Sequence
from typing import Any

from latentwrap.errors import MovedNameError

__all__ = ["MOVED_MODULES", "RENAMED", "moved_name"]

#: old module path -> the module it is now
MOVED_MODULES: Mapping[str, str] = {
    "latentwrap.mppi": "latentwrap.planner.controller",
    "latentwrap.sampling": "latentwrap.planner.sampling",
    "latentwrap.rollout": "latentwrap.planner.rollout",
    "latentwrap.guidance": "latentwrap.planner.guidance",
    "latentwrap.planner_settings": "latentwrap.planner.settings",
    "latentwrap.checkpoint_schema": "latentwrap.checkpoint.schema",
    "latentwrap.zoo": "latentwrap.checkpoint.zoo",
    "latentwrap.observation_checks": "latentwrap.observation.checks",
    "latentwrap.actions": "latentwrap.envs.action_repeat",
    "latentwrap.pixels": "latentwrap.envs.pixels",
    "latentwrap.rendering": "latentwrap.envs.rendering",
    "latentwrap.extras": "latentwrap.envs.dmc",
}

#: ``(module, old name) -> (new dotted path, kept)``: kept names warn and still work, the
#: others raise :class:`MovedNameError`
RENAMED: Mapping[tuple[str, str], tuple[str, bool]] = {
    ("latentwrap", "ActionRepeat"): ("latentwrap.envs.CountedRepeatAction", True),
    ("latentwrap.actions", "ActionRepeat"): ("latentwrap.envs.CountedRepeatAction", True),
    ("latentwrap.pixels", "FrameStack"): ("latentwrap.envs.ConcatFrameStack", True),
    ("latentwrap.pixels", "PixelObservation"): ("latentwrap.envs.ResizedRenderObservation", True),
    ("latentwrap.actions", "require_box_actions"): ("latentwrap.validation.check_box_actions",
                                                    False),
    ("latentwrap.actions", "recorded_action_bounds"): (
        "latentwrap.checkpoint.schema.check_action_bounds", False),
    ("latentwrap.checkpoint_schema", "validate_config"): (
        "latentwrap.checkpoint.schema.check_config", False),
}


def _resolve(path: str) -> Any:
    module, _, name = path.rpartition(".")
    return getattr(importlib.import_module(module), name)


def moved_name(module: str, name: str) -> Any:
    """The object an old ``module.name`` spelling stands for, or ``AttributeError``.

    Raises:
        MovedNameError: If the name moved and the old spelling is not kept.
        AttributeError: If ``module`` never had ``name``.
    """
    if (module, name) in RENAMED:
        new, kept = RENAMED[module, name]
        if not kept:
            raise MovedNameError(f"{module}.{name} is now {new}", name=name)
        warnings.warn(f"{module}.{name} is now {new}; the old name will go in a later release",
                      DeprecationWarning, stacklevel=3)
        return _resolve(new)
    raise AttributeError(f"module {module!r} has no attribute {name!r}")


class _OldPath(types.ModuleType):
    """What an old module path imports as: the new module's names, and the renamed ones."""

    def __init__(self, old: str, new: types.ModuleType) -> None:
        super().__init__(old, new.__doc__)
        self.__dict__["_new"] = new

    def __getattr__(self, name: str) -> Any:
        try:
            return getattr(self.__dict__["_new"], name)
        except AttributeError:
            return moved_name(self.__name__, name)

    def __setattr__(self, name: str, value: Any) -> None:
        # module attributes set by the import system stay here, the rest (a monkeypatch) goes
        # to the module the code reads them from
        if name.startswith("__") and name.endswith("__"):
            super().__setattr__(name, value)
        else:
            setattr(self.__dict__["_new"], name, value)

    def __delattr__(self, name: str) -> None:
        delattr(self.__dict__["_new"], name)

    def __dir__(self) -> list[str]:
        return dir(self.__dict__["_new"])


class _MovedModuleFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Answers imports of :data:`MOVED_MODULES`' old paths."""

    def find_spec(self, fullname: str, path: Sequence[str] | None = None,
                  target: types.ModuleType | None = None) -> importlib.machinery.ModuleSpec | None:
        if fullname not in MOVED_MODULES:
            return None
        return importlib.machinery.ModuleSpec(fullname, self)

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> types.ModuleType:
        return _OldPath(spec.name, importlib.import_module(MOVED_MODULES[spec.name]))

    def exec_module(self, module: types.ModuleType) -> None:
        pass


if not any(isinstance(f, _MovedModuleFinder) for f in sys.meta_path):
    sys.meta_path.append(_MovedModuleFinder())
