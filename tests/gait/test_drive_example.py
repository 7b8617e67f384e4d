"""examples/drive-cycle.toml: the default cycle under the RS-540 / 70103 drive on the grid that converges
stage I (README, "The drive": *An adaptive onset window*).  It must stay the packaged default but for
the documented lines — the drive (no ``ideal = true``), stage I's ``grid = "adaptive"`` (the planner
places the onset window: kamambare.gait.grid.adaptive_grid), IV (l=1) and IV (l=3) at N = 400 — so that
the README's figures for it describe the default cycle; and the hand window it replaced (kept as the
reference it was measured against) must be valid at N, N/2 (the grid check) and 2N."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from kamambare.gait.scenario import default_scenario, load_scenario
from kamambare.mechanics.drive import DriveParams
from kamambare.optimise.time_grid import ADAPTIVE, TimeGrid

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "drive-cycle.toml"
#: the hand-placed window stage I was planned on before grid = "adaptive" (README: the reference measured)
WINDOW = TimeGrid.parse([[0.96, 0.25], [0.015, 0.5], [0.025, 0.25]])


def test_the_drive_example_is_the_default_but_for_its_documented_lines() -> None:
    ex, base = load_scenario(EXAMPLE), default_scenario()
    assert base.drive.torque_is_ideal and not ex.drive.torque_is_ideal
    assert ex.drive == DriveParams()  # every drive value its default (sources in kamambare/mechanics/drive.py)
    stages = tuple(replace(s, grid=ADAPTIVE) if s.name == "I" else
                   replace(s, N=400) if s.name in ("IV (l=1)", "IV (l=3)") else s for s in base.stages)
    assert ex.stages == stages
    assert replace(ex, drive=base.drive, stages=base.stages, source=base.source) == base


def test_the_hand_onset_window_is_a_grid_at_N_half_and_double() -> None:
    ex = load_scenario(EXAMPLE)
    stage = replace(next(s for s in ex.stages if s.name == "I"), grid=WINDOW)
    N = ex.optimizer.N
    for n in (N // 2, N, 2 * N):
        stage.grid.check(n, stage="I")
    t = stage.grid.times(stage.t_f, N)
    dts = stage.grid.dts(stage.t_f, N)
    # half of N in 38.4-39.0 s (the dash's onset at 38.97-38.98 s in the N = 100 and 200 plans): 6 ms there
    window = (t[1:] > 38.4 + 1e-9) & (t[1:] <= 39.0 + 1e-9)
    assert window.sum() == N // 2 and abs(dts[window].max() - 0.006) < 1e-12
