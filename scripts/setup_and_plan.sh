#!/usr/bin/env bash
# Set up a virtual environment with the project, then plan the built-in default gait cycle.
# (The RS-540 / 70103 drive, its grid check at 2N: ≈ 27–30 s CPU, 16.219 J moving + 45.749 J holding, exit 0 — README, *Sample output*; the thesis's ideal drive:
#  bash scripts/setup_and_plan.sh --scenario examples/ideal-cycle.toml --out kamambare-out --force.)
# Extra arguments go to `kamambare plan` (default output directory: ./kamambare-out, replaced).
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}
[ -x "$VENV/bin/python" ] || python3 -m venv "$VENV"
"$VENV/bin/python" -m pip install -q --upgrade pip
"$VENV/bin/python" -m pip install -q -e .
# An editable install leaves the package uncompiled, and where PYTHONDONTWRITEBYTECODE is set
# (containers often set it) every start would compile it again (≈60 ms of kamambare plan's start).
"$VENV/bin/python" -m compileall -q kamambare
if [ "$#" -eq 0 ]; then set -- --out kamambare-out --force; fi
exec "$VENV/bin/kamambare" plan "$@"
