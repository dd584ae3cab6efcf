"""``python -m latentwrap zoo``: the pretrained latents shipped with latentwrap, as a table.

Example:
    >>> main(["zoo"])  # doctest: +ELLIPSIS
    | name | env id | env steps | TCRL return | authors' mean (at) | SAC raw / latent (50k) |
    ...
    0
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from latentwrap.checkpoint import zoo


def main(argv: Sequence[str] | None = None) -> int:
    """Parses ``argv`` (default ``sys.argv[1:]``) and runs the command; returns the exit code."""
    p = argparse.ArgumentParser(prog="python -m latentwrap", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    sub.add_parser("zoo", help="print the latent zoo: name, env, env steps, returns")
    p.parse_args(argv)
    return zoo.main()


if __name__ == "__main__":
    sys.exit(main())
