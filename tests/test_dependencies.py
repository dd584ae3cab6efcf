"""Declared dependencies: what each extra brings, and the core library without the DMC extra."""

from __future__ import annotations

import importlib.util
import os
import re
import shlex
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DMC_MODULES = ("dm_control", "shimmy", "mujoco")
_NAME = re.compile(r"^\s*([A-Za-z0-9][A-Za-z0-9._-]*)\s*(?:\[([^\]]*)\])?")


def _project() -> dict:
    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _names(requirements: list[str], extras: dict[str, list[str]]) -> set[str]:
    """The distributions ``requirements`` name, with ``latentwrap[...]`` expanded to its extras."""
    names: set[str] = set()
    for requirement in requirements:
        name, chosen = _NAME.match(requirement).groups()
        if _norm(name) == "latentwrap":
            for extra in (chosen or "").split(","):
                names |= _names(extras[extra.strip()], extras)
        else:
            names.add(_norm(name))
    return names


def test_the_dev_extra_brings_every_other_extra() -> None:
    # README's `pip install -e ".[dev]"` then runs everything, DMC envs, SB3 and sweeps included
    extras = _project()["optional-dependencies"]
    dev = _names(extras["dev"], extras)
    for extra, requirements in extras.items():
        missing = _names(requirements, extras) - dev
        assert not missing, f"the dev extra lacks the {extra} extra's {sorted(missing)}"


def test_the_core_install_leaves_the_dmc_packages_to_their_extra() -> None:
    # dm-control needs labmaze, which has no wheel for Python 3.13: the core must not need it
    project = _project()
    extras = project["optional-dependencies"]
    assert {"dm-control", "shimmy", "mujoco"} <= _names(extras["dmc"], extras)
    assert not {"dm-control", "shimmy", "mujoco", "labmaze"} & _names(
        project["dependencies"], extras)


def test_every_dependency_has_a_lower_bound() -> None:
    # the lowest-versions check (.ci/lowest-versions) installs these bounds and tests them
    project = _project()
    requirements = project["dependencies"] + [
        r for reqs in project["optional-dependencies"].values() for r in reqs
        if _norm(_NAME.match(r).group(1)) != "latentwrap"]
    unbounded = [r for r in requirements if ">=" not in r]
    assert not unbounded, f"no lower bound: {unbounded}"


def _lower_bound_checker():
    """``.ci/check_lower_bounds.py``, what the lowest-versions check confirms its install with."""
    pytest.importorskip("tomllib")
    path = ROOT / ".ci" / "check_lower_bounds.py"
    spec = importlib.util.spec_from_file_location("check_lower_bounds", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_lower_bound_check_catches_a_version_above_its_bound() -> None:
    checker = _lower_bound_checker()
    project = {"dependencies": ["numpy>=1.24", "gymnasium>=1.4,<2"],
               "optional-dependencies": {"dmc": ["shimmy[dm-control]>=2.0"],
                                         "dev": ["latentwrap[dmc]", "Pytest>=7"]}}
    bounds = checker.lower_bounds(project, ["dev"])
    assert bounds == {"numpy": "1.24", "gymnasium": "1.4", "shimmy": "2.0", "pytest": "7"}
    installed = {"numpy": "1.24.0", "gymnasium": "1.4.1", "shimmy": "2.0.0", "pytest": None}
    assert checker.mismatches(bounds, installed, set()) == [
        "gymnasium: declared >=1.4, installed 1.4.1", "pytest: declared >=7, installed None"]
    assert checker.mismatches(bounds, installed, {"gymnasium", "pytest"}) == []
    assert checker.release("2.13.0+cpu") == checker.release("2.13") == (2, 13)


def test_the_lower_bound_check_covers_every_declared_dependency() -> None:
    project = _project()
    bounds = _lower_bound_checker().lower_bounds(project, ["dev"])
    extras = project["optional-dependencies"]
    assert set(bounds) == _names(project["dependencies"] + extras["dev"], extras)


def _run_without_dmc(code: str) -> subprocess.CompletedProcess:
    """Runs ``code`` in a fresh interpreter where dm_control, shimmy and MuJoCo cannot import."""
    block = "import sys\n" + "".join(
        f"sys.modules[{m!r}] = None  # import fails: the dmc extra 'missing'\n"
        for m in DMC_MODULES)
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    return subprocess.run([sys.executable, "-c", block + textwrap.dedent(code)], cwd=ROOT,
                          env=env, capture_output=True, text=True, timeout=600, check=False)


def test_the_core_library_works_without_the_dmc_extra(tmp_path: Path) -> None:
    done = _run_without_dmc(f"""
        import os
        import re
        import numpy as np
        import pytest
        from latentwrap import *
        from latentwrap.envs.dmc import dmc_install_command
        from latentwrap import LatentObservationWrapper, WorldModel, make_env
        from latentwrap.envs.pixels import make_pixel_env
        from pretrain.config import Config
        from pretrain.trainer import Trainer

        env = make_env("Pendulum-v1", action_repeat=2)
        obs, _ = env.reset(seed=0)
        assert obs.shape == (3,)

        dmc = "dm_control/cartpole-swingup-v0"
        for build in (lambda: make_env(dmc), lambda: make_env(dmc, pixels={{"size": 16}}),
                      lambda: make_pixel_env(dmc, size=16),
                      lambda: Trainer(Config(env=dmc, out={str(tmp_path)!r}), progress=False)):
            with pytest.raises(ModuleNotFoundError, match=re.escape(dmc_install_command())):
                build()
        assert "MUJOCO_GL" not in os.environ  # no GL probe ran: it needs dm_control
        assert all(sys.modules[m] is None for m in {DMC_MODULES!r})  # nothing replaced them
        print("ok")
    """)
    assert done.returncode == 0 and done.stdout.split()[-1:] == ["ok"], done.stderr[-3000:]


def test_the_blocked_dmc_imports_really_fail() -> None:
    # the simulation above means something: a DMC env cannot be built under it
    done = _run_without_dmc("""
        import gymnasium as gym
        import shimmy
    """)
    assert done.returncode != 0 and "shimmy" in done.stderr


def test_without_the_dmc_extra_a_dmc_test_is_skipped_and_other_failures_stay(
        tmp_path: Path) -> None:
    # the root conftest.py turns require_dmc's error into a skip, only that error, and only
    # while the extra is absent: the suite then runs on a Python without the extra
    shutil.copy(ROOT / "conftest.py", tmp_path)  # the hook under test, beside the cases
    (tmp_path / "test_cases.py").write_text(textwrap.dedent('''
        from latentwrap import make_env

        def test_builds_a_dmc_env():
            make_env("dm_control/cartpole-swingup-v0")

        def test_a_missing_module_of_another_kind():
            import a_module_that_does_not_exist  # noqa: F401

        def test_fails():
            assert make_env("Pendulum-v1").observation_space.shape == (4,)

        def dmc_doctest():
            """
            >>> make_env("dm_control/cartpole-swingup-v0")
            """
    '''))
    done = _run_without_dmc(f"""
        import pytest
        sys.exit(pytest.main(["-q", "-rs", "-p", "no:cacheprovider", "--doctest-modules",
                              "--rootdir", {str(ROOT)!r}, "-c", {str(ROOT / "pyproject.toml")!r},
                              {str(tmp_path / "test_cases.py")!r}]))
    """)
    summary = done.stdout.strip().splitlines()[-1]
    assert "2 failed" in summary and "2 skipped" in summary, done.stdout[-3000:]
    assert done.stdout.count("needs the dmc extra") == 2, done.stdout[-3000:]


def test_the_dmc_requirements_are_the_extras() -> None:
    # the install command for Python 3.13 names the packages itself: they must not drift
    from latentwrap.envs.dmc import DMC_REQUIREMENTS

    assert list(DMC_REQUIREMENTS) == _project()["optional-dependencies"]["dmc"]


def test_the_dmc_overrides_file_ships_with_the_package() -> None:
    from latentwrap.envs.dmc import DMC_OVERRIDES

    assert DMC_OVERRIDES.is_file() and DMC_OVERRIDES.parent == ROOT / "latentwrap"
    tomllib = pytest.importorskip("tomllib")
    setuptools = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert DMC_OVERRIDES.name in setuptools["package-data"]["latentwrap"]


def _override_lines() -> list[str]:
    from latentwrap.envs.dmc import DMC_OVERRIDES

    lines = (line.strip() for line in DMC_OVERRIDES.read_text().splitlines())
    return [line for line in lines if line and not line.startswith("#")]


@pytest.mark.parametrize("version, kept", [("3.10", True), ("3.12", True), ("3.13", False),
                                           ("3.14", False)])
def test_the_dmc_overrides_drop_labmaze_from_python_3_13_on_only(version: str,
                                                                  kept: bool) -> None:
    # uv replaces every requirement on labmaze with this line: under its marker, below 3.13 the
    # requirement stays as dm-control declares it, from 3.13 on it is gone; nothing else changes
    requirements = pytest.importorskip("packaging.requirements")
    (line,) = _override_lines()
    override = requirements.Requirement(line)
    assert override.name == "labmaze" and not override.specifier
    assert override.marker.evaluate({"python_version": version}) is kept


def test_the_dmc_install_command_fits_the_python() -> None:
    from latentwrap.envs.dmc import (
        DMC_INSTALL,
        DMC_OVERRIDES,
        DMC_REQUIREMENTS,
        dmc_install_command,
    )

    assert dmc_install_command((3, 10)) == dmc_install_command((3, 12)) == DMC_INSTALL
    for version in ((3, 13), (3, 14)):
        words = shlex.split(dmc_install_command(version))
        first, second = words[:words.index("&&")], words[words.index("&&") + 1:]
        assert first == ["python", "-m", "pip", "install", "uv"]
        assert second[:5] == ["python", "-m", "uv", "pip", "install"]
        assert second[5:] == [*DMC_REQUIREMENTS, "--override", str(DMC_OVERRIDES)]
    assert dmc_install_command() == dmc_install_command(sys.version_info[:2])
