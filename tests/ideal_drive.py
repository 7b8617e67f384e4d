"""The default cycle with the thesis's ideal drive (``[drive] ideal = true``, stage I on the uniform grid,
IV (l=1), IV (l=3) at the ``[optimizer]`` N: ``examples/ideal-cycle.toml``, the packaged default of before
the drive), for the tests that plan a whole cycle or a stage and are not about the drive: the drive
model's own solves add a second SQP to every stage and its grid (stage I's adaptive onset window, IV at
N = 400) several plans, ≈ 6-8x the ideal cycle's CPU time; and their expected figures were measured on
the ideal cycle.  Or with the RS-540 / 70103 drive (an empty ``[drive]``), the packaged default's (README,
"The drive")."""

from __future__ import annotations

import re
from pathlib import Path

from kamambare.gait.scenario import Scenario, default_scenario_text, parse_scenario

#: the lines of the packaged default that put it on the drive's grid (stage I's onset window, IV at N = 400),
#: each marked "# under the drive" by kamambare/gait/walk_design.py
_DRIVE_GRID = re.compile(r'(?m)^(grid = "adaptive"|N = \d+) +# under the drive.*\n')
#: examples/ideal-cycle.toml's grid_reference line (the packaged default's is "double", under the drive)
_IDEAL_REFERENCE = 'grid_reference = "half"   # the N/2 plan as the reference (validated against the 2N plan: tests/gait/test_grid.py)'


def ideal_drive_text(text: str | None = None, second_order: str = "off") -> str:
    """``text`` (default: the packaged default scenario) with its ``[drive]`` section replaced by
    ``ideal = true`` and the lines that put it on the drive's grid removed (the ideal cycle's grid:
    stage I uniform, IV at the [optimizer] N).  ``second_order``: the ``[optimizer] second_order`` key
    (the tests' default "off": the tests that are not about the second-order test keep the figures and
    the CPU time they were measured with — the escape costs stage I 5-12 s CPU at N = 100-200 and more
    at larger N; its own tests are tests/optimise/test_second_order.py; "escape" (the key's default,
    examples/ideal-cycle.toml's): no line added)."""
    text = default_scenario_text() if text is None else text
    if second_order != "escape":
        text, k = re.subn(r"(?m)^\[optimizer\].*$", f'[optimizer]\nsecond_order = "{second_order}"', text, count=1)
        assert k == 1, "the scenario has no [optimizer] section"
    out, k = re.subn(r"(?ms)^\[drive\].*?(?=^\[)", "[drive]\nideal = true\n\n", text, count=1)
    assert k == 1, "the scenario has no [drive] section"
    # the grid check's reference: the drive's is the 2N plan; the ideal drive's the N/2 plan (validated
    # against the 2N plan there: tests/gait/test_grid.py), as examples/ideal-cycle.toml
    out, k = re.subn(r'(?m)^grid_reference = "double".*$', _IDEAL_REFERENCE, out, count=1)
    assert k == 1, "the scenario has no grid_reference = \"double\" line"
    return _DRIVE_GRID.sub("", out)


def ideal_scenario(second_order: str = "off") -> Scenario:
    """The parsed :func:`ideal_drive_text` (with ``second_order = "escape"`` = examples/ideal-cycle.toml:
    tests/gait/test_ideal_example.py)."""
    return parse_scenario(ideal_drive_text(second_order=second_order), "<ideal default>")


def write_ideal_drive_scenario(directory: Path) -> Path:
    path = Path(directory) / "ideal-drive.toml"
    path.write_text(ideal_drive_text())
    return path


def real_drive_text(text: str | None = None) -> str:
    """``text`` (default: the packaged default scenario) with its ``[drive]`` section emptied: the
    RS-540 / 70103 drive of DriveParams's defaults (the grid lines of ``text`` kept)."""
    text = default_scenario_text() if text is None else text
    out, k = re.subn(r"(?ms)^\[drive\].*?(?=^\[)", "[drive]\n\n", text, count=1)
    assert k == 1, "the scenario has no [drive] section"
    return out
