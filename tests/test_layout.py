"""The package layout: one-way imports, no hidden function-level imports, sizes, packaging."""

from __future__ import annotations

import ast
import subprocess
import sys
import textwrap
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("latentwrap", "pretrain")
#: the longest a module may grow before it is split, per package
MAX_LINES = {"latentwrap": 450, "pretrain": 500}


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


MODULES = _modules()


def _module_level(tree: ast.Module) -> Iterator[ast.Import | ast.ImportFrom]:
    """Imports that run when the module is imported (also under a top-level if/try)."""
    stack: list[ast.stmt] = list(tree.body)
    while stack:
        node = stack.pop()
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
        elif isinstance(node, (ast.If, ast.Try)):
            stack.extend(node.body + node.orelse + getattr(node, "finalbody", []))
            for handler in getattr(node, "handlers", []):
                stack.extend(handler.body)


def _targets(node: ast.Import | ast.ImportFrom, importer: str) -> set[str]:
    """The project modules an import statement loads (absolute imports only)."""
    if isinstance(node, ast.Import):
        names = [alias.name for alias in node.names]
    else:
        assert node.level == 0, f"{importer}: relative import (the style is absolute imports)"
        base = node.module or ""
        # `from pkg import sub` loads the submodule `pkg.sub`; `from pkg import name`, pkg itself
        names = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base
                 for a in node.names]
    return {n for n in names if n in MODULES}


def _graph() -> dict[str, set[str]]:
    graph = {}
    for name, path in MODULES.items():
        tree = ast.parse(path.read_text(), filename=str(path))
        graph[name] = set().union(*(_targets(n, name) for n in _module_level(tree))) - {name}
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle of ``graph`` (as the list of modules around it), or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        path.pop()
        state[node] = 2
        return None

    for start in sorted(graph):
        if start not in state and (found := visit(start)):
            return found
    return None


def test_the_checker_finds_a_cycle() -> None:
    # the check below can fail: a made-up graph with a cycle is caught
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


def test_the_graph_sees_the_packages_own_imports() -> None:
    graph = _graph()
    assert "latentwrap.checkpoint" in graph["latentwrap.mppi"]
    assert "latentwrap.model" in graph["pretrain.agent"]
    assert "latentwrap.mppi" in graph["latentwrap"]


def test_module_level_imports_have_no_cycle() -> None:
    cycle = _cycle(_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def _nested_imports(path: Path) -> Iterator[tuple[str, int, str]]:
    """``(function, line, module)`` of each import inside a function or class body."""
    tree = ast.parse(path.read_text(), filename=str(path))
    top = set(map(id, _module_level(tree)))
    for scope in ast.walk(tree):
        if not isinstance(scope, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            continue
        for node in ast.walk(scope):
            if isinstance(node, (ast.Import, ast.ImportFrom)) and id(node) not in top:
                names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                         else [node.module or ""])
                for name in names:
                    yield scope.name, node.lineno, name


def test_latentwrap_has_no_function_level_imports_of_itself() -> None:
    found = []
    for name, path in MODULES.items():
        if not name.startswith("latentwrap"):
            continue
        for function, line, module in _nested_imports(path):
            own = module == "latentwrap" or module.startswith("latentwrap.")
            # the one lazy import: the SB3 extra, served on first use by the package __getattr__
            if own and not (name == "latentwrap" and function == "__getattr__"):
                found.append(f"{path.relative_to(ROOT)}:{line} {function}() imports {module}")
    assert not found, "\n".join(found)


def test_latentwrap_never_imports_pretrain() -> None:
    found = []
    for name, path in MODULES.items():
        if not name.startswith("latentwrap"):
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                found += [f"{name}: {a.name}" for a in node.names
                          if a.name.split(".")[0] == "pretrain"]
            elif isinstance(node, ast.ImportFrom):
                if (node.module or "").split(".")[0] == "pretrain":
                    found.append(f"{name}: {node.module}")
    assert not found, found


@pytest.mark.parametrize("name", sorted(MODULES))
def test_modules_stay_small(name: str) -> None:
    lines = len(MODULES[name].read_text().splitlines())
    limit = MAX_LINES[name.split(".")[0]]
    assert lines <= limit, f"{name} has {lines} lines (> {limit}): split it"


# Packaging.


def _pyproject() -> dict:
    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_the_wheel_ships_py_typed_and_no_conftest() -> None:
    assert (ROOT / "latentwrap" / "py.typed").is_file()
    assert not list((ROOT / "latentwrap").rglob("conftest.py"))
    setuptools = _pyproject()["tool"]["setuptools"]
    assert "py.typed" in setuptools["package-data"]["latentwrap"]


def test_the_version_has_one_source() -> None:
    import latentwrap
    from latentwrap import _version

    project = _pyproject()
    assert "version" not in project["project"] and "version" in project["project"]["dynamic"]
    attr = project["tool"]["setuptools"]["dynamic"]["version"]["attr"]
    assert attr == "latentwrap._version.__version__"
    assert latentwrap.__version__ is _version.__version__


# Without SB3.


def _run_without_sb3(code: str) -> subprocess.CompletedProcess:
    """Runs ``code`` in a fresh interpreter where ``import stable_baselines3`` fails."""
    block = "import sys\nsys.modules['stable_baselines3'] = None  # import fails: SB3 'missing'\n"
    return subprocess.run([sys.executable, "-c", block + textwrap.dedent(code)], cwd=ROOT,
                          capture_output=True, text=True, timeout=300, check=False)


def test_star_import_works_without_sb3() -> None:
    done = _run_without_sb3("""
        from latentwrap import *
        import latentwrap
        missing = [n for n in latentwrap.__all__ if n not in globals()]
        assert not missing, missing
        assert ScalarEntriesAsVectors.__module__ == "latentwrap.observation"
        assert sys.modules["stable_baselines3"] is None  # nothing tried to replace it
        try:
            latentwrap.LatentFeaturesExtractor
        except ModuleNotFoundError as exc:
            assert "pip install 'latentwrap[sb3]'" in str(exc), exc
        else:
            raise AssertionError("LatentFeaturesExtractor without SB3")
        print("ok")
    """)
    assert done.returncode == 0 and done.stdout.split()[-1:] == ["ok"], done.stderr[-3000:]


def test_the_blocked_import_really_fails() -> None:
    # the simulation above means something: SB3's modules cannot be imported under it
    done = _run_without_sb3("import latentwrap.sb3\n")
    assert done.returncode != 0 and "stable_baselines3" in done.stderr


def test_sb3_names_are_served_lazily_when_sb3_is_installed() -> None:
    pytest.importorskip("stable_baselines3")
    import latentwrap
    from latentwrap import observation, sb3

    assert latentwrap.LatentFeaturesExtractor is sb3.LatentFeaturesExtractor
    assert latentwrap.latent_policy_kwargs is sb3.latent_policy_kwargs
    assert sb3.ScalarEntriesAsVectors is observation.ScalarEntriesAsVectors
    assert {"LatentFeaturesExtractor", "LatentVecEnvWrapper"} <= set(dir(latentwrap))
    with pytest.raises(AttributeError, match="has no attribute 'nope'"):
        _ = latentwrap.nope
