"""`python -m hardware.emulator`: the MILR emulator standalone (same flags as `milr emulate`)."""

from __future__ import annotations

import sys

from hardware.emulator.cli import main

if __name__ == "__main__":
    sys.exit(main())
