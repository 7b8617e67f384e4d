#!/usr/bin/env python3
"""Plan one gait cycle: the same as `kamambare plan [options]` (see docs/cli.md).

    python scripts/plan_gait.py [--scenario FILE] [--out DIR] [--force] [--no-plots] [--no-replay]

Any other `kamambare` subcommand can be given first (`python scripts/plan_gait.py replay DIR`).
"""

import argparse
import sys

from kamambare.cli import build_parser, main


def commands() -> set[str]:
    """What may come first: every subcommand of `kamambare` (read from its parser, so a new one is
    passed through too), -h / --help and --version."""
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return set(sub.choices) | {"-h", "--help", "--version"}


if __name__ == "__main__":
    argv = sys.argv[1:]
    if not argv or argv[0] not in commands():
        argv = ["plan", *argv]
    sys.exit(main(argv))
