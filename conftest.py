"""pytest collection for the whole checkout, so that the suite runs where an extra is absent.

- The SB3 integration's module is skipped (its doctests need stable-baselines3) where
  stable-baselines3 is absent.
- Where the ``dmc`` extra (dm-control, shimmy) is absent, a test or doctest that builds a
  ``dm_control/`` env stops at :func:`latentwrap.extras.require_dmc`'s error; that error is
  reported as a skip naming the extra and the command that installs it on this Python, and every
  other failure stays a failure. With the extra installed (on Python 3.13 too, see
  :func:`latentwrap.extras.dmc_install_command`) nothing changes.
"""

from __future__ import annotations

import doctest
import importlib.util

import pytest

collect_ignore = [] if importlib.util.find_spec("stable_baselines3") else ["latentwrap/sb3.py"]

DMC_MISSING = any(importlib.util.find_spec(m) is None for m in ("dm_control", "shimmy"))


def needs_missing_dmc(excinfo: pytest.ExceptionInfo | None) -> bool:
    """Whether ``excinfo`` is ``require_dmc``'s error while the dmc extra is absent."""
    from latentwrap.extras import DMC_HINT

    if not DMC_MISSING or excinfo is None:
        return False
    error = excinfo.value
    if isinstance(error, doctest.UnexpectedException):  # raised inside a doctest example
        error = error.exc_info[1]
    return isinstance(error, ModuleNotFoundError) and DMC_HINT in str(error)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo):
    outcome = yield
    report = outcome.get_result()
    if report.failed and needs_missing_dmc(call.excinfo):
        from latentwrap.extras import dmc_install_command

        report.outcome = "skipped"
        report.longrepr = (str(item.path), item.location[1] or 0,
                           f"Skipped: needs the dmc extra ({dmc_install_command()})")
