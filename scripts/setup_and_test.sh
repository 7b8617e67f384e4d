#!/usr/bin/env bash
# Set up a virtual environment with the project and its test extras, then run the test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}
[ -x "$VENV/bin/python" ] || python3 -m venv "$VENV"
"$VENV/bin/python" -m pip install -q --upgrade pip
"$VENV/bin/python" -m pip install -q -e '.[test]'
# An editable install leaves the package uncompiled, and where PYTHONDONTWRITEBYTECODE is set
# (containers often set it) every start would compile it again (≈60 ms of kamambare plan's start).
"$VENV/bin/python" -m compileall -q kamambare
set +e
"$VENV/bin/python" -m pytest -q "$@"
rc=$?
set -e
# pytest's 5 means "no test collected": that is a failure here, not a pass.
exit $rc
