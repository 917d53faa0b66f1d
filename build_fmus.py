#!/usr/bin/env python3
"""Build every FMU script components/fmus/<Name>.py into fmus/<Name>.fmu.

    python build_fmus.py [Name ...] [--out DIR] [--no-validate] [--quiet]

(``-o`` is an alias of ``--out``; a relative DIR is taken relative to the working directory.)

The logic lives in cosim/runtime/build.py (also behind ``softarm build``); ``build_all`` is
re-exported.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from cosim.runtime.build import build_all, main  # noqa: E402

__all__ = ["build_all", "main"]

if __name__ == "__main__":
    sys.exit(main())
