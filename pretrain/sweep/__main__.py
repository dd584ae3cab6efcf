"""``python -m pretrain.sweep`` (or ``latentwrap-sweep``): :func:`pretrain.sweep.runner.main`.

Only this file runs as ``__main__``; the sweep's code is imported under its own module names,
so Ray's workers import the worker function by name (``pretrain.sweep.worker``).
"""

import sys

from pretrain.sweep import main

if __name__ == "__main__":
    sys.exit(main())
