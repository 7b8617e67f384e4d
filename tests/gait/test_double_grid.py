"""The 2N plan under the drive, started from the N plan prolonged onto the split grid
(kamambare.gait.grid.plan_double): it plans where the cold 2N plan of stage I does not, and it is what
validates the N/2 estimate (issue 12 item 4: "an error estimate that a test validates against the 2N
solve").  Measured figures: README, "The drive", *An adaptive onset window* (**2N**)."""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import pytest

import kamambare.gait.drive_solve as ds
from kamambare.gait.grid import check_grid, joule, plan_coarse_first, plan_double
from kamambare.gait.planner import stage_with_start
from kamambare.gait.scenario import default_scenario
from kamambare.mechanics.drive import DriveParams
from kamambare.optimise.time_grid import UNIFORM, TimeGrid

#: stage I's derived grid of the packaged default (results.json's ``grid`` at N = 200; the note's
#: "to plan it by hand")
STAGE_I_GRID = TimeGrid.parse([[0.96421875, 0.25], [0.015625, 0.5], [0.02015625, 0.25]])


def _stage(name: str, N: int, grid: TimeGrid = UNIFORM):  # type: ignore[no-untyped-def]
    """Stage ``name`` of the packaged default (the RS-540 drive) at N on ``grid``, no grid check."""
    sc = default_scenario()
    sc = replace(sc, optimizer=replace(sc.optimizer, N=N, N_swing=None, grid_check=False),
                 stages=tuple(replace(s, N=None, grid=grid) for s in sc.stages))
    return stage_with_start(sc, name)


def _three(name: str, N: int, grid: TimeGrid = UNIFORM):  # type: ignore[no-untyped-def]
    """(N/2 plan, N plan, 2N plan): the planner's order (N/2 cold, N from it), then plan_double."""
    ctx, stage, start = _stage(name, N, grid)
    res, _, half = plan_coarse_first(ctx, stage, start)
    return half, res, plan_double(ctx, stage, start, res)


@pytest.mark.parametrize("name", ["II (l=2)", "III (l=2,4)"])
def test_the_2N_plan_from_the_prolongation_is_within_the_half_estimate(name: str) -> None:
    """A swing and a support stage under the drive at N = 100: the 2N plan is the warm one (the
    drive's continuation started from the prolonged N plan at its ω, one smoothing speed), it
    converges, and its change from N is within the N/2 estimate, itself within the 1 % tolerance.
    Measured (under load): II (l=2) estimate 2.21 %, change −0.55 %; III (l=2,4) 0.066 %, +0.017 %."""
    half, res, fine = _three(name, 100)
    assert (half.N, res.N, fine.N) == (50, 100, 200)
    info = fine.energy_balance["drive_solve"]
    assert fine.converged and info["warm_start"] and len(info["continuation"]) == 1
    assert info["smoothing_speed_rad_s"] == res.energy_balance["drive_solve"]["smoothing_speed_rad_s"]
    est = abs(joule(res) - joule(half)) / joule(res)
    change = abs(joule(fine) - joule(res)) / joule(res)
    assert change <= est, (change, est)
    if name == "III (l=2,4)":
        assert est <= 0.01


def test_stage_I_on_its_derived_grid_the_estimate_does_not_bound_the_2N_change() -> None:
    """Stage I of the packaged default on its derived grid (N = 40 here, to be fast): the 2N plan from
    the prolongation converges warm, but the loss moves 1.5 % from N to 2N where the N/2 estimate says
    0.08 %: on stage I the estimate does not predict the 2N change (at the default N = 200: 0.06 %
    against −0.81 %, README).  Recorded as a test so that a change that makes the estimate bound it,
    or the 2N plan fail, is seen."""
    half, res, fine = _three("I", 40, STAGE_I_GRID)
    assert fine.N == 80 and fine.converged and fine.energy_balance["drive_solve"]["warm_start"]
    est = abs(joule(res) - joule(half)) / joule(res)
    change = (joule(fine) - joule(res)) / joule(res)
    assert est < 0.005 and change < -5 * est, (est, change)  # measured 0.080 %, −1.50 %


def test_the_prolonged_start_raises_only_the_warm_solves_iteration_cap(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """Within prolonged_start a warm drive solve gets PROLONGED_MAX_ITERATIONS; the cold path (the
    ideal solve's continuation) and any warm solve outside it keep MAX_ITERATIONS."""
    seen: list[int] = []

    class Fail(Exception):
        pass

    def fake_banded(problem, load, W0=None, max_iterations=None, **kw):  # type: ignore[no-untyped-def]
        seen.append(max_iterations)
        raise Fail

    monkeypatch.setattr(ds, "solve_coupled_banded", fake_banded)
    monkeypatch.setattr(ds, "smooth_drive_load", lambda *a, **k: None)
    problem = SimpleNamespace(motor=None, step=1.0)
    ideal = SimpleNamespace(w=None, notes=[], energy=SimpleNamespace(joule_J=1.0))
    for ctxm, warm, expect in ((ds.prolonged_start(), True, ds.PROLONGED_MAX_ITERATIONS),
                               (ds.prolonged_start(), False, ds.MAX_ITERATIONS),
                               (None, True, ds.MAX_ITERATIONS)):
        seen.clear()
        w = (0.0, 1.0) if warm else None
        if ctxm is None:
            with pytest.raises(Fail):
                ds.solve_with_drive(problem, object(), DriveParams(), lambda p, ld: ideal, warm=w)
        else:
            with ctxm, pytest.raises(Fail):
                ds.solve_with_drive(problem, object(), DriveParams(), lambda p, ld: ideal, warm=w)
        assert seen == [expect], (warm, seen)
    assert ds.PROLONGED_MAX_ITERATIONS > ds.MAX_ITERATIONS
    with pytest.raises(ValueError), ds.prolonged_start(0):
        pass


def test_the_2N_grid_check_under_the_drive_is_the_prolonged_plan() -> None:
    """check_grid with grid_reference = "double" under the drive plans the 2N plan by plan_double
    (warm): its reference is the 2N plan's loss and N."""
    ctx, stage, start = _stage("II (l=2)", 100)
    ctx = replace(ctx, scenario=replace(ctx.scenario, optimizer=replace(ctx.scenario.optimizer,
                                                                        grid_reference="double")))
    res, _ = stage.plan(ctx, start)
    fine = plan_double(ctx, stage, start, res)
    check_grid(ctx, stage, start, res)
    g = res.grid_error_estimate
    assert g["reference"] == "double" and g["N_reference"] == 200
    assert g["joule_reference_J"] == pytest.approx(joule(fine), rel=1e-12)
    assert g["relative_change"] == pytest.approx(abs(joule(fine) - joule(res)) / joule(fine), rel=1e-12)
