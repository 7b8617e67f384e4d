"""examples/ideal-cycle.toml: the default cycle with the thesis's ideal drive on the ideal drive's grid (the
packaged default of before the RS-540 / 70103 drive became it; docs/drive-and-grid.md).  It must stay the
packaged default but for its documented lines — ``[drive] ideal = true``, stage I without ``grid =
"adaptive"`` (uniform), IV (l=1), IV (l=3) without ``N = 400`` (the ``[optimizer]`` N) and ``grid_reference
= "half"`` (the N/2 plan, validated against the 2N plan with the ideal drive; the drive's: "double") — so that the
README's ideal-drive figures describe the default cycle; tests/ideal_drive.py gives the same scenario
from the packaged file (the tests that plan it).  And the hand window stage I was planned on under the
drive before grid = "adaptive" (kept as the reference the adaptive window was measured against) must be
valid at N, N/2 (the grid check) and 2N."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from ideal_drive import ideal_scenario

from kamambare.gait.scenario import default_scenario, load_scenario
from kamambare.mechanics.drive import DriveParams
from kamambare.optimise.time_grid import ADAPTIVE, TimeGrid

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "ideal-cycle.toml"
#: the hand-placed window stage I was planned on before grid = "adaptive" (README: the reference measured)
WINDOW = TimeGrid.parse([[0.96, 0.25], [0.015, 0.5], [0.025, 0.25]])


def test_the_ideal_example_is_the_default_but_for_its_documented_lines() -> None:
    ex, base = load_scenario(EXAMPLE), default_scenario()
    assert ex.drive == DriveParams.ideal() and ex.drive.torque_is_ideal
    assert base.drive == DriveParams() and not base.drive.torque_is_ideal  # the default: every drive value its default
    stage_I = next(s for s in base.stages if s.name == "I")
    assert stage_I.grid is ADAPTIVE
    assert [s.N for s in base.stages if s.name.startswith("IV")] == [400, 400]
    stages = tuple(replace(s, grid=None) if s.name == "I" else
                   replace(s, N=None) if s.name in ("IV (l=1)", "IV (l=3)") else s for s in base.stages)
    assert ex.stages == stages
    # and the grid check's reference: the N/2 plan (validated with the ideal drive), the drive's the 2N plan
    assert ex.optimizer.grid_reference == "half" and base.optimizer.grid_reference == "double"
    assert replace(ex, drive=base.drive, stages=base.stages, source=base.source,
                   optimizer=replace(ex.optimizer, grid_reference="double")) == base
    # the tests' ideal cycle (tests/ideal_drive.py) is this file
    assert replace(ideal_scenario(second_order="escape"), source=ex.source) == ex


def test_the_hand_onset_window_is_a_grid_at_N_half_and_double() -> None:
    base = default_scenario()
    stage = replace(next(s for s in base.stages if s.name == "I"), grid=WINDOW)
    N = base.optimizer.N
    for n in (N // 2, N, 2 * N):
        stage.grid.check(n, stage="I")
    t = stage.grid.times(stage.t_f, N)
    dts = stage.grid.dts(stage.t_f, N)
    # half of N in 38.4-39.0 s (the dash's onset at 38.97-38.98 s in the N = 100 and 200 plans): 6 ms there
    window = (t[1:] > 38.4 + 1e-9) & (t[1:] <= 39.0 + 1e-9)
    assert window.sum() == N // 2 and abs(dts[window].max() - 0.006) < 1e-12
