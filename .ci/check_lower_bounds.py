"""Checks that an environment holds each direct dependency at its declared lower bound.

Run by ``.ci/lowest-versions`` inside the environment it built: a lower bound in pyproject.toml
is a promise only if the tests ran against that exact version, and a resolver that cannot honour
a bound (no wheel for this Python, a conflict) quietly picks a newer one. Prints each
dependency's bound beside the installed version; exits 1 if any differ.

    python .ci/check_lower_bounds.py [--extra dev] [--skip torch]
"""

from __future__ import annotations

import argparse
import re
import sys
from importlib import metadata
from pathlib import Path

import tomllib

ROOT = Path(__file__).resolve().parents[1]
PROJECT = "latentwrap"
_REQUIREMENT = re.compile(
    r"^\s*(?P<name>[A-Za-z0-9][A-Za-z0-9._-]*)\s*(?:\[(?P<extras>[^\]]*)\])?"
    r"\s*(?P<spec>[^;]*)(?:;.*)?$")


def normalize(name: str) -> str:
    """A distribution name in its canonical form: ``Stable_Baselines3`` -> ``stable-baselines3``."""
    return re.sub(r"[-_.]+", "-", name).lower()


def release(version: str) -> tuple[int, ...]:
    """The release numbers of a version, trailing zeros dropped: ``"2.0.0+cpu"`` -> ``(2,)``."""
    numbers = [int(part) for part in re.match(r"\d+(?:\.\d+)*", version).group(0).split(".")]
    while len(numbers) > 1 and numbers[-1] == 0:
        numbers.pop()
    return tuple(numbers)


def lower_bounds(project: dict, extras: list[str]) -> dict[str, str]:
    """``{distribution: lower bound}`` of the core dependencies and of ``extras`` (expanded)."""
    optional = project.get("optional-dependencies", {})
    bounds: dict[str, str] = {}
    pending = list(project.get("dependencies", [])) + [r for e in extras for r in optional[e]]
    while pending:
        match = _REQUIREMENT.match(pending.pop(0))
        name = normalize(match["name"])
        if name == PROJECT:  # a self-reference such as latentwrap[dmc]
            pending += [r for e in (match["extras"] or "").split(",") for r in optional[e.strip()]]
            continue
        bound = re.search(r">=\s*([^,\s]+)", match["spec"])
        if bound is None:
            raise SystemExit(f"{match.string.strip()!r} has no lower bound (>=) to test")
        bounds[name] = bound.group(1)
    return bounds


def mismatches(bounds: dict[str, str], installed: dict[str, str | None],
               skip: set[str]) -> list[str]:
    """The dependencies whose installed version is not their lower bound, as report lines."""
    return [f"{name}: declared >={bound}, installed {installed.get(name)}"
            for name, bound in bounds.items()
            if name not in skip and (installed.get(name) is None
                                     or release(installed[name]) != release(bound))]


def _installed(names: list[str]) -> dict[str, str | None]:
    found: dict[str, str | None] = {}
    for name in names:
        try:
            found[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            found[name] = None
    return found


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--extra", action="append", default=[], help="extras installed too")
    parser.add_argument("--skip", action="append", default=[],
                        help="dependencies allowed above their bound (named in the output)")
    args = parser.parse_args()
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    bounds = lower_bounds(project, args.extra)
    installed = _installed(sorted(bounds))
    skip = {normalize(s) for s in args.skip}
    for name in sorted(bounds):
        note = "  (kept at the build installed beforehand)" if name in skip else ""
        print(f"  {name:<20} >={bounds[name]:<10} installed {installed[name]}{note}")
    bad = mismatches(bounds, installed, skip)
    for line in bad:
        print(f"not at its lower bound: {line}", file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
