"""README.md's code runs as written, and the scripts the docs name exist.

Every ```python block of README.md runs in a subprocess from the repository root, with its
training budgets cut down (``.learn(50_000)`` -> ``.learn(200)``, ``range(100)`` -> ``range(3)``,
``steps=20_000`` -> ``steps=600``) and ``runs/...`` redirected to a temporary directory, where a
tiny pretraining run stands in for the main job's ``runs/quickstart``. Every ``python -m ...``,
``python examples/...``, ``python benchmarks/...`` and ``python experiments/...`` command named in
README.md, docs/*.md and results/README.md must point at a module or file that exists, every
relative link must resolve, and every ``python -m pretrain`` command in README.md must parse.
"""

from __future__ import annotations

import importlib.util
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = [README, ROOT / "results" / "README.md", *sorted((ROOT / "docs").glob("*.md"))]

#: (pattern, replacement): a README block's budget -> the test's.
BUDGETS = (
    (re.compile(r"\.learn\(\s*[\d_]+\s*\)"), ".learn(200)"),
    (re.compile(r"\brange\(\s*[\d_]+\s*\)"), "range(3)"),
    (re.compile(r"\bsteps=[\d_]+"), "steps=600"),
)
COMMAND = re.compile(
    r"python3?\s+(?:-m\s+(?P<module>[A-Za-z_][\w.]*)"
    r"|(?P<script>(?:examples|benchmarks|experiments)/[\w./-]+\.py))"
)
LINK = re.compile(r"\]\((?P<target>[^)\s]+)\)")


def code_blocks(text: str, language: str) -> list[str]:
    """The bodies of the fenced ```<language> blocks of a Markdown text, in order."""
    return re.findall(rf"^```{language}[ \t]*\n(.*?)^```", text, flags=re.M | re.S)


def cut_budgets(code: str, runs: Path) -> str:
    """``code`` with its training budgets cut down and ``runs/`` moved under ``runs``."""
    for pattern, replacement in BUDGETS:
        code = pattern.sub(replacement, code)
    return re.sub(r"(?<=[\"'])runs/", f"{runs.as_posix()}/", code)


def test_cut_budgets_cuts_what_the_readme_uses(tmp_path) -> None:
    code = 'SAC("MlpPolicy", env).learn(50_000)\nfor _ in range(100): pass\n'
    code += 'Config(steps=20_000, out="runs/pendulum")\n'
    cut = cut_budgets(code, tmp_path)
    assert ".learn(200)" in cut and "range(3)" in cut and "steps=600" in cut
    assert f'out="{tmp_path.as_posix()}/pendulum"' in cut


PYTHON_BLOCKS = code_blocks(README.read_text(), "python")


def test_readme_has_its_python_examples() -> None:
    # the three uses, the main job's follow-up and the checkpoint format each show Python
    assert len(PYTHON_BLOCKS) >= 5, f"found {len(PYTHON_BLOCKS)} ```python blocks in README.md"


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> Path:
    """A ``runs/`` directory holding a tiny ``quickstart`` run, as the main job leaves one."""
    from pretrain.config import Config
    from pretrain.trainer import Trainer

    runs = tmp_path_factory.mktemp("runs")
    cfg = Config(env="Pendulum-v1", steps=400, out=str(runs / "quickstart"), seed_episodes=1,
                 hidden_dim=32, batch_size=32, eval_every=400, eval_episodes=1, threads=1)
    Trainer(cfg, progress=False).run()
    return runs


@pytest.mark.parametrize("index", range(len(PYTHON_BLOCKS)))
def test_readme_python_block_runs(index: int, runs: Path) -> None:
    code = cut_budgets(PYTHON_BLOCKS[index], runs)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                          timeout=600, env=env, check=False)
    assert done.returncode == 0, (
        f"README.md python block {index + 1} failed (exit {done.returncode}):\n{code}\n"
        f"stderr:\n{done.stderr[-3000:]}"
    )


def _module_exists(name: str) -> bool:
    parts = name.split(".")
    if (ROOT / parts[0]).is_dir():  # one of the repository's packages: look for the file
        base = ROOT.joinpath(*parts)
        return base.with_suffix(".py").is_file() or (base / "__main__.py").is_file()
    return importlib.util.find_spec(name) is not None


def _commands() -> list[tuple[str, str]]:
    found = []
    for doc in DOCS:
        for match in COMMAND.finditer(doc.read_text()):
            found.append((doc.relative_to(ROOT).as_posix(), match.group(0)))
    return found


def test_docs_name_commands() -> None:
    names = {doc for doc, _ in _commands()}
    assert "README.md" in names and "docs/results.md" in names and "docs/benchmarks.md" in names


@pytest.mark.parametrize(("doc", "command"), sorted(set(_commands())))
def test_command_in_docs_names_an_existing_script(doc: str, command: str) -> None:
    match = COMMAND.fullmatch(command)
    assert match is not None
    if match.group("module"):
        module = match.group("module")
        # a tool that the doc's own command installs first (`python -m pip install uv && python
        # -m uv ...`, README's Python 3.13 line) is there when its command runs
        name = re.escape(module)
        installs_it = re.search(rf"pip install {name} && python -m {name}\b",
                                (ROOT / doc).read_text())
        assert _module_exists(module) or installs_it, f"{doc}: `{command}`: no such module"
    else:
        assert (ROOT / match.group("script")).is_file(), f"{doc}: `{command}`: no such file"


@pytest.mark.parametrize("doc", [d.relative_to(ROOT).as_posix() for d in DOCS])
def test_relative_links_resolve(doc: str) -> None:
    path = ROOT / doc
    missing = []
    for match in LINK.finditer(path.read_text()):
        target = match.group("target").split("#")[0]
        if not target or re.match(r"[a-z]+:", target):  # anchors, http(s), mailto
            continue
        if not (path.parent / target).exists():
            missing.append(target)
    assert not missing, f"{doc} links to missing paths: {missing}"


def _pretrain_commands() -> list[str]:
    commands = []
    for block in code_blocks(README.read_text(), "bash"):
        for line in block.replace("\\\n", " ").splitlines():
            line = line.split("#")[0].strip()
            if line.startswith("python -m pretrain ") or line == "python -m pretrain":
                commands.append(line)
    return commands


def test_readme_shows_pretrain_commands() -> None:
    assert len(_pretrain_commands()) >= 3


@pytest.mark.parametrize("command", _pretrain_commands())
def test_readme_pretrain_command_parses(command: str) -> None:
    from pretrain.cli import parse_args

    cfg, _, _ = parse_args(shlex.split(command)[3:])
    args = shlex.split(command)
    if "--steps" in args:
        assert cfg.steps == int(args[args.index("--steps") + 1])
    if "--env" in args:
        assert cfg.env == args[args.index("--env") + 1]
