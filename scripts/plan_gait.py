#!/usr/bin/env python3
"""Plan one gait cycle: the same as `kamambare plan [options]` (see docs/cli.md).

    python scripts/plan_gait.py [--scenario FILE] [--out DIR] [--force] [--no-plots] [--no-replay]

Any other `kamambare` subcommand can be given first (`python scripts/plan_gait.py replay DIR`).
"""

import sys

from kamambare.cli import main

COMMANDS = {"plan", "scenario", "replay", "urdf", "-h", "--help"}

if __name__ == "__main__":
    argv = sys.argv[1:]
    if not argv or argv[0] not in COMMANDS:
        argv = ["plan", *argv]
    sys.exit(main(argv))
