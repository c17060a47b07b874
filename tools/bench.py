"""The emulator's benchmark as a script (the same as `hil bench`), for people and CI logs.

    python tools/bench.py              # the table and the closing note
    python tools/bench.py --json       # the figures as JSON
    python tools/bench.py --quick --no-cold

Everything is measured by hil.bench; this only forwards the arguments.
"""
from __future__ import annotations

import sys

from hil.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", *sys.argv[1:]]))
