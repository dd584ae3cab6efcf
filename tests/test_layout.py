"""The package layout: concepts in layers, one-way imports, no circles, exported names, packaging.

Each concept of latentwrap is a module or a subpackage, and the concepts stand in layers: a
module imports from its own concept and from the layers below, never above. A newcomer reads
the package bottom up; a move that breaks the picture fails here.
"""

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

#: each package's concepts, bottom up; a concept imports only from its own layer or lower ones
LAYERS: dict[str, tuple[frozenset[str], ...]] = {
    "latentwrap": tuple(map(frozenset, (
        {"latentwrap._version", "latentwrap.errors", "latentwrap.validation",
         "latentwrap.device", "latentwrap._moved"},
        {"latentwrap.layers"},
        {"latentwrap.model"},
        {"latentwrap.observation"},
        {"latentwrap.checkpoint"},
        {"latentwrap.encoder", "latentwrap.policy", "latentwrap.envs"},
        {"latentwrap.planner", "latentwrap.wrappers"},
        {"latentwrap.sb3"},
        {"latentwrap", "latentwrap.__main__"},
    ))),
    "pretrain": tuple(map(frozenset, (
        {"pretrain.config", "pretrain.run_files", "pretrain.precision", "pretrain.resume",
         "pretrain.compiled", "pretrain.data"},
        {"pretrain.cli", "pretrain.agent"},
        {"pretrain.metrics"},
        {"pretrain.trainer"},
        {"pretrain.preflight"},
        {"pretrain.__main__", "pretrain.sweep"},
        {"pretrain"},
    ))),
}
#: the subpackages that each stand for one concept
SUBPACKAGES = ("latentwrap.checkpoint", "latentwrap.envs", "latentwrap.observation",
               "latentwrap.planner", "pretrain.data", "pretrain.sweep")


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
    # importing a.b.c first runs the packages a and a.b, unless they are the importer's own
    # (already running when it is imported)
    own = {".".join(importer.split(".")[:i]) for i in range(1, importer.count(".") + 1)}
    parents = {".".join(n.split(".")[:i]) for n in names for i in range(1, n.count(".") + 1)}
    return {n for n in (*names, *(parents - own)) if n in MODULES}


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
    assert "latentwrap.checkpoint.format" in graph["latentwrap.planner.controller"]
    assert "latentwrap.model" in graph["pretrain.agent"]
    assert "latentwrap.planner" in graph["latentwrap"]
    # a submodule's import also runs its packages: the circle through a package is seen
    assert "latentwrap.checkpoint" in graph["latentwrap.encoder"]


def test_a_circle_through_a_package_init_is_caught() -> None:
    # the check below can fail: a module of one package importing a sibling package whose
    # __init__ imports the first one back is a circle
    graph = {"p.a": {"q", "q.b"}, "q": {"q.b"}, "q.b": {"p.a"}, "p": {"p.a"}}
    assert _cycle(graph) is not None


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


def _concept(module: str) -> str:
    """The concept a latentwrap module belongs to: its subpackage, or itself."""
    for package in SUBPACKAGES:
        if module == package or module.startswith(package + "."):
            return package
    return module


def _layer(module: str) -> int:
    concept = _concept(module)
    for i, layer in enumerate(LAYERS[module.split(".")[0]]):
        if concept in layer:
            return i
    raise AssertionError(f"{module} belongs to no layer of LAYERS: add its concept there")


def test_every_module_has_a_layer_and_imports_downwards() -> None:
    wrong = []
    for name, targets in _graph().items():
        package = name.split(".")[0]
        for target in targets:
            if target.split(".")[0] == package and _layer(target) > _layer(name):
                wrong.append(f"{name} (layer {_layer(name)}) imports {target} "
                             f"(layer {_layer(target)})")
    assert not wrong, "\n".join(wrong)


def test_the_layer_check_can_fail() -> None:
    assert _layer("latentwrap.planner.controller") > _layer("latentwrap.checkpoint.format")
    assert _layer("pretrain.sweep.worker") > _layer("pretrain.trainer")
    with pytest.raises(AssertionError, match="no layer"):
        _layer("latentwrap.newthing")


def test_the_planner_reads_an_observation_inside_its_own_package_and_the_encoder() -> None:
    # following an observation through MPPIController.act: the planner's modules import no
    # other concept that acts on it than the encoder (and what they all build on)
    allowed = {"latentwrap.planner", "latentwrap.encoder", "latentwrap.policy",
               "latentwrap.checkpoint", "latentwrap.model", "latentwrap.layers",
               "latentwrap.validation", "latentwrap.errors", "latentwrap.device"}
    for name, targets in _graph().items():
        if name.startswith("latentwrap.planner"):
            outside = {_concept(t) for t in targets} - allowed
            assert not outside, f"{name} imports {sorted(outside)}"


@pytest.mark.parametrize("package", SUBPACKAGES)
def test_each_subpackage_exports_its_public_pieces(package: str) -> None:
    import importlib

    module = importlib.import_module(package)
    assert module.__doc__ and module.__all__, f"{package} needs a docstring and __all__"
    for name in module.__all__:
        assert hasattr(module, name), f"{package}.__all__ names {name}, which it lacks"
    # each public class and function of its modules is exported or used inside it: the
    # package's __all__ names the main ones, and each module's own __all__ what it offers
    for path in sorted((ROOT / package.replace(".", "/")).glob("*.py")):
        sub = importlib.import_module(_module_name(path))
        for name in getattr(sub, "__all__", ()):
            assert hasattr(sub, name), f"{sub.__name__}.__all__ names {name}, which it lacks"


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
        assert ScalarEntriesAsVectors.__module__ == "latentwrap.observation.spec"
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
