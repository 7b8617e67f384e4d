"""The packaged default scenario with the thesis's ideal drive (``[drive] ideal = true``, for the
tests that plan a whole cycle and are not about the drive: the drive model's own solves add a
second SQP to every stage) or with the RS-540 / 70103 drive (an empty ``[drive]``), whichever the
packaged file says (README, "The drive")."""

from __future__ import annotations

import re
from pathlib import Path

from kamambare.gait.scenario import default_scenario_text


def ideal_drive_text(text: str | None = None) -> str:
    """``text`` (default: the packaged default scenario) with its ``[drive]`` section replaced by
    ``ideal = true``."""
    text = default_scenario_text() if text is None else text
    out, k = re.subn(r"(?ms)^\[drive\].*?(?=^\[)", "[drive]\nideal = true\n\n", text, count=1)
    assert k == 1, "the scenario has no [drive] section"
    return out


def write_ideal_drive_scenario(directory: Path) -> Path:
    path = Path(directory) / "ideal-drive.toml"
    path.write_text(ideal_drive_text())
    return path


def real_drive_text(text: str | None = None) -> str:
    """``text`` (default: the packaged default scenario) with its ``[drive]`` section emptied: the
    RS-540 / 70103 drive of DriveParams's defaults."""
    text = default_scenario_text() if text is None else text
    out, k = re.subn(r"(?ms)^\[drive\].*?(?=^\[)", "[drive]\n\n", text, count=1)
    assert k == 1, "the scenario has no [drive] section"
    return out
