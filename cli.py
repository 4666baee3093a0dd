#!/usr/bin/env python3
"""``python cli.py run --profile sim`` from a clone: the same command as the installed ``follower``.

The package's own entry point is :mod:`follower.cli` (what ``pip install`` wires up as
``follower``); this file only puts the checkout on the path and hands over to it.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from follower.cli import entry  # noqa: E402  (after the path is set)

if __name__ == "__main__":
    entry()
