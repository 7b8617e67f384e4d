"""The scripts a user runs by the README: ``scripts/plan_gait.py`` passes every subcommand through, and
``scripts/grid_table.py`` reports a missing or malformed results.json and a closed pipe as the command
line does (one line, exit 2; quietly, exit 141), not with a traceback."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import pytest

from kamambare import cli

PY = sys.executable
SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def _subcommands() -> set[str]:
    sub = next(a for a in cli.build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return set(sub.choices)


def test_plan_gait_passes_every_subcommand_through(tmp_path):
    """`python scripts/plan_gait.py plots DIR` was run as `plan plots DIR` (the script knew four commands)."""
    for command in sorted(_subcommands()):
        p = subprocess.run([PY, str(SCRIPTS / "plan_gait.py"), command, "--help"], cwd=tmp_path,
                           capture_output=True, text=True, timeout=120)
        assert p.returncode == 0 and p.stdout.startswith(f"usage: kamambare {command} "), (command, p.stderr)
    p = subprocess.run([PY, str(SCRIPTS / "plan_gait.py"), "--version"], cwd=tmp_path, capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0 and p.stdout.startswith("kamambare "), p.stderr


@pytest.mark.parametrize("content, problem", [(None, "results file not found"), ("{", "malformed JSON")])
def test_grid_table_names_a_bad_results_file(tmp_path, content, problem):
    f = tmp_path / "results.json"
    if content is not None:
        f.write_text(content)
    p = subprocess.run([PY, str(SCRIPTS / "grid_table.py"), str(f)], cwd=tmp_path, capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    assert p.stderr.strip() == f"grid_table: error: file {f}: {problem}" or (
        p.stderr.startswith(f"grid_table: error: file {f}: {problem}") and p.stderr.count("\n") == 1), p.stderr


def test_grid_table_into_a_closed_pipe_ends_quietly(tmp_path, synthetic_stages):
    from kamambare.gait.scenario import default_scenario
    from kamambare.output.results import build_results, write_results

    f = tmp_path / "results.json"
    write_results(f, build_results(synthetic_stages, default_scenario()))
    cmd = f"'{PY}' '{SCRIPTS / 'grid_table.py'}' '{f}'"
    p = subprocess.run(f"{cmd} | (exec 0<&-; sleep 1); exit ${{PIPESTATUS[0]}}", shell=True, executable="/bin/bash",
                       cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert (p.returncode, p.stderr) == (141, ""), p.stderr
