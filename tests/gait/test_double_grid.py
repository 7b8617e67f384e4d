"""The 2N plan under the drive, started from the N plan prolonged onto the split grid
(kamambare.gait.grid.plan_double): it plans where the cold 2N plan of stage I does not, and it is the
packaged default's grid check (``grid_reference = "double"``), which replaced the N/2 estimate because
that estimate does not bound the 2N change under the drive (issue 12 item 4; stage I at N = 40 below:
0.08 % against 1.5 %).  Measured figures: docs/drive-and-grid.md, *Where it stands* (the whole default:
``python scripts/grid_table.py --plan DIR``) and *An adaptive onset window* (**2N**)."""

from __future__ import annotations

import contextlib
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


def _stage(name: str, N: int, grid: TimeGrid = UNIFORM, grid_check: bool = False,  # type: ignore[no-untyped-def]
           grid_tolerance: float | None = None):
    """Stage ``name`` of the packaged default (the RS-540 drive) at N on ``grid``; ``grid_check``: its
    grid check as packaged (its reference and tolerance, or ``grid_tolerance``), else none."""
    sc = default_scenario()
    opt = replace(sc.optimizer, N=N, N_swing=None, grid_check=grid_check and sc.optimizer.grid_check)
    if grid_tolerance is not None:
        opt = replace(opt, grid_tolerance=grid_tolerance)
    sc = replace(sc, optimizer=opt, stages=tuple(replace(s, N=None, grid=grid) for s in sc.stages))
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


def _banded_sqp_gets(monkeypatch, name: str, default: object, inside: bool, warm: bool) -> object:  # type: ignore[no-untyped-def]
    """What solve_with_drive hands the banded SQP as its argument ``name`` (``default`` where it is not
    given), within prolonged_start or not, from a warm start or cold: a fake SQP records it and ends
    the solve."""
    seen: list[object] = []

    class Fail(Exception):
        pass

    def fake_banded(problem, load, W0=None, **kw):  # type: ignore[no-untyped-def]
        seen.append(kw.get(name, default))
        raise Fail

    monkeypatch.setattr(ds, "solve_coupled_banded", fake_banded)
    monkeypatch.setattr(ds, "smooth_drive_load", lambda *a, **k: None)
    problem = SimpleNamespace(motor=None, step=1.0)
    ideal = SimpleNamespace(w=None, notes=[], energy=SimpleNamespace(joule_J=1.0))
    with ds.prolonged_start() if inside else contextlib.nullcontext(), pytest.raises(Fail):
        ds.solve_with_drive(problem, object(), DriveParams(), lambda p, ld: ideal, warm=(0.0, 1.0) if warm else None)
    assert len(seen) == 1, seen
    return seen[0]


def test_the_prolonged_start_raises_only_the_warm_solves_iteration_cap(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """Within prolonged_start a warm drive solve gets PROLONGED_MAX_ITERATIONS; the cold path (the
    ideal solve's continuation) and any warm solve outside it keep MAX_ITERATIONS."""
    for inside, warm, expect in ((True, True, ds.PROLONGED_MAX_ITERATIONS), (True, False, ds.MAX_ITERATIONS),
                                 (False, True, ds.MAX_ITERATIONS)):
        assert _banded_sqp_gets(monkeypatch, "max_iterations", None, inside, warm) == expect, (inside, warm)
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


def test_the_default_grid_check_is_the_2N_change_where_the_half_estimate_misses_it(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """Issue 12 item 4: the grid check with the packaged default's reference (``[optimizer]
    grid_reference`` as packaged, the 2N plan) at a given tolerance (0.5 %, not the packaged one: see
    below), planned as the planner plans a stage (planner._plan_stage: N/2 cold, N from it, the check), on stage
    I's derived grid at N = 40 (where the N/2 change, 0.08 %, is ≈ 1/19 of the change to 2N, −1.5 %;
    with the SQP's secant model from the start, drive_solve.SECANT_FROM_START, the N/2 change is 0.18 %,
    the change to 2N −0.68 %, and the check's tolerance here 0.5 %, so that it still refuses the stage):

    * the check's figure is the change of the reported loss to the 2N plan solved outside it (a scenario
      at 2N, from the N plan's prolongation at its smoothing speed: the 2N plan of the reported plan's
      optimum); with ``grid_reference = "half"`` (the N/2 estimate) the first assertion fails (0.08 % <
      1.5 %), and so it does for any estimate below the measured change;
    * its reference is a converged 2N plan, and it says it is measured, not estimated;
    * the exact switching model's change is recorded, and the reported change is within the triangle
      bound |ΔE_x| + s(N) E_x(N) + s(2N) E_x(2N) from it and the two smoothing errors;
    * the N/2 plan's figure is recorded beside it (``half_estimate``), below the measured change here;
    * over the tolerance given (0.5 %) at N = 40: the stage is refused, and the note says why.

    Recorded, not required: the 2N problem has other optima — the cold 2N plan (the ideal solve and the
    whole continuation at N = 80) ends 1.0 % below the 2N plan continued from the N plan (measured 9.741
    against 9.836 J; with Gauss–Newton until near, 1.7 %: 9.612 against 9.781 J; the cold N = 40 plan
    9.751 J against the planner's 9.929 J).  The check measures the
    grid's effect on the optimum the planner reports, not the distance to another optimum; docs/drive-and-grid.md,
    *Where it stands*.  The case is the N plan's of the warm start at the N/2 plan's ω (WARM_WIDER off): with
    the N plan from its N/2 plan one smoothing speed wider (drive_solve.WARM_WIDER, packaged) the N = 40 plan
    ends at 9.708 J (9.903 J without), its change to 2N 0.037 %, the N/2 estimate 2.2 %: no case for this.
    Nor with the drive's curvature beside the secant (drive_solve.DRIVE_CURVATURE, packaged since session
    10): the N plan then ends at a KKT point, not the acceptable stop of a crawl, and its change to 2N is
    0.037 %; so both are off here, to make the case (a reported plan far from its 2N plan) the check must see."""
    from kamambare.gait.drive_solve import prolonged_start
    from kamambare.gait.grid import exact_joule, fine_warm_start
    from kamambare.gait.planner import _plan_stage
    from kamambare.gait.stage import warm_started

    monkeypatch.setattr(ds, "WARM_WIDER", False)
    monkeypatch.setattr(ds, "DRIVE_CURVATURE", False)
    tol = 0.005
    ctx, stage, start = _stage("I", 40, STAGE_I_GRID, grid_check=True, grid_tolerance=tol)
    res, _ = _plan_stage(ctx, stage, start)
    g = res.grid_error_estimate
    fctx, fstage, fstart = _stage("I", 80, STAGE_I_GRID)  # (the 2N plan solved outside the check: no check)
    with warm_started(fine_warm_start(res, fctx.motor.K_m)), prolonged_start():
        fine, _ = fstage.plan(fctx, fstart)
    assert fine.N == 80 and fine.converged and fine.energy_balance["drive_solve"]["warm_start"]
    change = abs(joule(fine) - joule(res)) / joule(fine)
    assert change > tol, change  # (measured 0.68 %; 1.5 % with Gauss–Newton until near: a change the check must see)
    assert g["relative_change"] >= change * (1 - 1e-9), (g, change)
    assert g["N_reference"] == 2 * res.N and g["what"].startswith("measured")
    assert g["joule_reference_J"] == pytest.approx(joule(fine), rel=1e-9)
    x = g["exact_model"]
    assert x["joule_reference_J"] == pytest.approx(exact_joule(fine), rel=1e-9)
    assert x["relative_change"] == pytest.approx(abs(x["joule_J"] - x["joule_reference_J"]) / x["joule_reference_J"])
    assert g["relative_change"] <= x["bound_on_relative_change"] * (1 + 1e-12)
    for s in (x["smoothing_relative_error"], x["smoothing_relative_error_reference"]):
        assert 0 <= s <= ctx.scenario.drive.smoothing_tolerance
    assert g["half_estimate"]["N_half"] == res.N // 2
    assert g["half_estimate"]["relative_change"] < 0.5 * g["relative_change"], g  # (0.18 % against 0.68 %)
    assert g["within_tolerance"] is False and res.converged is False
    assert any(n.startswith("grid: the Joule loss moves") for n in res.notes)
    with warm_started(None):
        cold, _ = fstage.plan(fctx, fstart)
    assert cold.converged and not cold.energy_balance["drive_solve"]["warm_start"]
    assert joule(cold) < 0.995 * joule(fine), (joule(cold), joule(fine))


def test_a_warm_started_drive_stage_says_so_and_prints_no_nan() -> None:
    """The N plan under the drive is warm-started from the N/2 plan (no ideal-drive solve ran): its notes
    say it started from the warm start, and no note of the planned stage prints a NaN (it wrote
    "(ideal drive nan J)")."""
    import re

    ctx, stage, start = _stage("II (l=2)", 100)
    res, _, half = plan_coarse_first(ctx, stage, start)
    assert res.energy_balance["drive_solve"]["warm_start"] and not half.energy_balance["drive_solve"]["warm_start"]
    drive_notes = [n for n in res.notes if n.startswith("drive model: coupled SQP from")]
    assert drive_notes and "warm start" in drive_notes[-1], res.notes
    for r in (res, half):
        bad = [n for n in r.notes if re.search(r"\bnan\b", n, re.IGNORECASE)]
        assert not bad, bad


def test_within_the_prolonged_start_a_warm_solve_that_stops_goes_on_to_the_next_speed(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """Within prolonged_start (the 2N plan), a warm drive solve that does not converge at the first
    smoothing speed goes on warm to the next from its last iterate, and the ideal solve (the cold path)
    does not run; outside it the warm start gives way to the cold path at once, as before."""
    import numpy as np

    calls: list[tuple[float, float]] = []
    ideal_calls: list[int] = []

    def fake_banded(problem, load, W0=None, max_iterations=None, **kw):  # type: ignore[no-untyped-def]
        omega = load.omega
        calls.append((omega, float(np.asarray(W0).ravel()[0])))
        ok = omega < 0.005  # the first speed (6.25e-3) stops, the next (3.125e-3) converges
        z = np.zeros((2, 1))
        return SimpleNamespace(converged=ok, iterations=3, notes=["x"], energy=SimpleNamespace(joule_J=1.0),
                               w=np.full((2, 1), 7.0), current=z, dependent_current=None, theta=np.zeros((3, 1)),
                               dtheta=np.zeros((3, 1)), ddtheta=z)

    problem = _stub_drive_solve(monkeypatch, ds, fake_banded)
    ideal = SimpleNamespace(w=np.zeros((2, 1)), notes=[], energy=SimpleNamespace(joule_J=1.0), lipschitz_bound=0.0,
                            spectral_radius=0.0)

    def solve_ideal(p, ld):  # type: ignore[no-untyped-def]
        ideal_calls.append(1)
        return ideal

    drive = DriveParams()
    assert ds.continuation_speeds(drive) == [0.00625, 0.003125]
    with ds.prolonged_start():
        sol = ds.solve_with_drive(problem, object(), drive, solve_ideal, warm=(np.ones((2, 1)), 0.00625))
    assert sol.converged and not ideal_calls and calls == [(0.00625, 1.0), (0.003125, 7.0)], calls
    assert sol.drive_info["warm_start"] and sol.drive_info["smoothing_speed_rad_s"] == 0.003125
    calls.clear()
    sol = ds.solve_with_drive(problem, object(), drive, solve_ideal, warm=(np.ones((2, 1)), 0.00625))
    assert ideal_calls == [1] and calls[0] == (0.00625, 1.0) and calls[1] == (0.00625, 0.0), calls
    assert not sol.drive_info["warm_start"]


def test_the_grid_table_prints_the_measured_change_beside_the_estimate(tmp_path, capsys, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """scripts/grid_table.py on a results.json: per stage the N/2 estimate, the signed change to 2N of the
    reported and of the exact model's loss, both smoothing errors and the bound; exit 1 when a stage is
    over the tolerance (or has no record), 0 when none is."""
    import importlib.util
    import json
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "scripts" / "grid_table.py"
    spec = importlib.util.spec_from_file_location("grid_table", path)
    gt = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    spec.loader.exec_module(gt)  # type: ignore[union-attr]
    rec = {"N": 200, "joule_J": 10.0, "reference": "double", "N_reference": 400, "joule_reference_J": 9.9,
           "relative_change": 0.1 / 9.9, "tolerance": 0.01, "within_tolerance": True,
           "exact_model": {"joule_J": 10.01, "joule_reference_J": 9.95, "relative_change": 0.06 / 9.95,
                           "smoothing_relative_error": 0.001, "smoothing_relative_error_reference": 0.004,
                           "bound_on_relative_change": 0.0111},
           "half_estimate": {"N_half": 100, "joule_half_J": 10.005, "relative_change": 0.0005}}
    doc = {"stages": [{"name": "I", "grid_error_estimate": rec}], "totals": {}}
    f = tmp_path / "results.json"
    f.write_text(json.dumps(doc))
    (row,) = gt.rows(doc)
    assert row == ["I", "200", "0.050 %", "-1.010 %", "-0.603 %", "0.100 / 0.400 %", "1.110 %", "yes"]
    monkeypatch.setattr("sys.argv", ["grid_table.py", str(f)])
    assert gt.main() == 0
    assert "-1.010 %" in capsys.readouterr().out
    doc["stages"][0]["grid_error_estimate"]["within_tolerance"] = False
    f.write_text(json.dumps(doc))
    assert gt.main() == 1


def test_within_the_prolonged_start_the_warm_solves_skip_the_full_steps_derivatives(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """Within prolonged_start (the 2N plan) a warm drive solve asks the banded SQP not to evaluate the
    load's derivatives at the line search's full step (``trial_derivatives = False``: from the
    prolonged N plan it is rejected); the cold path and any solve outside it keep them."""
    for inside, warm, expect in ((True, True, False), (True, False, True), (False, True, True)):
        assert _banded_sqp_gets(monkeypatch, "trial_derivatives", True, inside, warm) is expect, (inside, warm)


def test_the_banded_sqp_without_the_full_steps_derivatives_reaches_the_same_iterates() -> None:
    """``trial_derivatives = False``: the same SQP iterates and loss (to round-off) on stage I under the
    drive model at N = 40 from the T = 0 QPs' start, without the derivative evaluation at each
    rejected full step (those at the accepted iterates, which the next iteration needs, remain)."""
    import numpy as np

    from kamambare.optimise.banded_sqp import solve_coupled_banded

    ctx, stage, start = _stage("I", 40)
    got: dict = {}
    import kamambare.gait.support as support_mod

    real = support_mod._solve

    def spy(problem, load, c):  # type: ignore[no-untyped-def]
        got.update(problem=problem, load=load)
        raise RuntimeError("captured")

    support_mod._solve = spy
    try:
        with pytest.raises(RuntimeError):
            stage.plan(ctx, start)
    finally:
        support_mod._solve = real
    problem, inner = got["problem"], got["load"]
    drive = ctx.scenario.drive
    smooth = ds.smooth_drive_load(inner, drive, drive.smoothing_start, drive.torque_scale_Nm, hessian="none",
                                  motor=problem.motor, dt=problem.step)
    counts = {"derivatives": 0}

    class Counting:
        def __init__(self, inner):  # type: ignore[no-untyped-def]
            self.inner = inner

        def __getattr__(self, name):  # type: ignore[no-untyped-def]
            return getattr(self.inner, name)

        def load(self, *x):  # type: ignore[no-untyped-def]
            counts["derivatives"] += 1
            return self.inner.load(*x)

        def derivatives(self, *x):  # type: ignore[no-untyped-def]
            counts["derivatives"] += 1
            return self.inner.derivatives(*x)

    out = {}
    for flag in (True, False):
        counts["derivatives"] = 0
        sol = solve_coupled_banded(problem, Counting(smooth), tol=drive.solver_tol, max_iterations=40,
                                   acceptable=ds.ACCEPTABLE, trial_derivatives=flag)
        out[flag] = (sol, counts["derivatives"])
    (a, na), (b, nb) = out[True], out[False]
    assert a.iterations == b.iterations and a.converged == b.converged
    # (both end at an acceptable stop of the same path, whose last digits are round-off: 1.1e-10 apart on
    # an AMD EPYC, within the project's 1e-9 for the same optimum)
    assert b.energy.joule_J == pytest.approx(a.energy.joule_J, rel=1e-9)
    assert np.allclose(a.w, b.w, rtol=0, atol=1e-8)
    # (the derivative evaluations at the accepted iterates and the solution's are the same in both;
    # with them at the full step, one more per iteration whose full step was rejected)
    assert 0 < na - nb <= a.iterations, (na, nb, a.iterations)


def test_the_drive_solves_ask_for_the_secant_from_the_start_only_when_switched_on(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """``secant_from_start`` reaches the banded SQP as drive_solve.SECANT_FROM_START says, and as
    :func:`kamambare.gait.drive_solve.secant_from_start` says within its block, warm or cold, within
    prolonged_start or not."""
    for module_default in (False, True):
        monkeypatch.setattr(ds, "SECANT_FROM_START", module_default)
        for inside, warm in ((True, True), (True, False), (False, True), (False, False)):
            assert _banded_sqp_gets(monkeypatch, "secant_from_start", False, inside, warm) is module_default
            for on in (False, True):
                with ds.secant_from_start(on):
                    assert _banded_sqp_gets(monkeypatch, "secant_from_start", False, inside, warm) is on


def test_the_secant_from_the_start_takes_the_2N_plans_full_steps_where_gauss_newton_halves_them(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """Why stage I's 2N plan rejects its full step (drive_solve.SECANT_FROM_START): at the hold the
    Gauss–Newton model has no curvature in the smoothing band's flat middle, and the QP's steps take
    the hold's samples through the band.  Stage I on its derived grid, N = 40 → 80, from the prolonged
    N plan: with the secant model from the first iteration the line search needs fewer trial points
    per iteration and the 2N plan fewer iterations, to a loss no higher than Gauss–Newton's (it stops
    at the acceptable rule of a crawl).  Fails where the option does not reach the SQP (the same
    iterates: equal counts).  The case is the secant's alone (drive_solve.DRIVE_CURVATURE off): with the
    drive's own curvature in the model (packaged since session 10) Gauss–Newton's first iterations have
    the band's curvature too, and the two take 19 and 21 iterations to the same loss (3.5e-7)."""
    import kamambare.optimise.banded_sqp as bsqp

    monkeypatch.setattr(ds, "DRIVE_CURVATURE", False)
    ctx, stage, start = _stage("I", 40, STAGE_I_GRID)
    res = plan_coarse_first(ctx, stage, start)[0]
    trials = [0]
    real = bsqp.trial_point

    def counted(*a, **k):  # type: ignore[no-untyped-def]
        trials[0] += 1
        return real(*a, **k)

    out = {}
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(bsqp, "trial_point", counted)
        for on in (False, True):
            trials[0] = 0
            with ds.secant_from_start(on):
                fine = plan_double(ctx, stage, start, res)
            k = fine.energy_balance["drive_solve"]["continuation"][-1]["iterations"]
            out[on] = (k, trials[0] / k, joule(fine), fine.converged)
    (k0, t0, e0, c0), (k1, t1, e1, c1) = out[False], out[True]
    assert c0 and c1
    assert k1 < k0 and t1 < t0, out
    assert e1 <= e0 * (1 + 1e-6), out


def test_the_double_plan_benchmarks_tight_runs_reach_plan_doubles_iteration_cap() -> None:
    """benchmarks/bench_double_plan.py's ``--tight`` runs: within ``tight_stop(cap)`` the
    ``prolonged_start()`` that plan_double calls (grid's name for it) sets the warm solves' cap to
    ``cap`` and the acceptable stop is tightened; both are restored after.  (The benchmark set
    ``prolonged_start.__defaults__`` before, on contextlib's wrapper: seen failing here, the cap
    stayed PROLONGED_MAX_ITERATIONS.)"""
    import importlib.util
    from pathlib import Path

    from kamambare.gait import grid

    path = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_double_plan.py"
    spec = importlib.util.spec_from_file_location("bench_double_plan", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)  # type: ignore[union-attr]
    acceptable = ds.ACCEPTABLE
    with bench.tight_stop(1234):
        assert ds.ACCEPTABLE == (50, 1e-10)
        with grid.prolonged_start():
            assert ds._PROLONGED.get() == 1234
    assert ds.ACCEPTABLE == acceptable
    with grid.prolonged_start():
        assert ds._PROLONGED.get() == ds.PROLONGED_MAX_ITERATIONS


def test_a_support_stages_warm_drive_solve_starts_one_speed_wider(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """From a coarser grid's plan (from_coarser) and outside prolonged_start a warm drive solve of a
    support stage (a load without second derivatives) starts at 2ω, ω the smoothing speed its warm start was accepted at, and asks the SQP for its held
    rows to 1e-10 (WARM_WIDER, WARM_HELD_ROW_TOL; stage I of the packaged default: at ω its N plan's
    secant blows up and the cold path runs); a swing's (a load with ``weighted_hessian``) and the
    prolonged 2N plan's and any other warm start's at ω with the SQP's own test.  Off (the check's
    failure case): ω."""
    import numpy as np

    calls: list[float] = []
    tols: list[float | None] = []

    def fake_banded(problem, load, W0=None, **kw):  # type: ignore[no-untyped-def]
        calls.append(load.omega)
        tols.append(kw.get("held_row_tol"))
        z = np.zeros((2, 1))
        return SimpleNamespace(converged=True, iterations=1, notes=["x"], energy=SimpleNamespace(joule_J=1.0),
                               w=z, current=z, dependent_current=None, theta=np.zeros((3, 1)),
                               dtheta=np.zeros((3, 1)), ddtheta=z)

    problem = _stub_drive_solve(monkeypatch, ds, fake_banded)
    drive = replace(DriveParams(), smoothing_speed_rad_s=0.0015625)
    assert ds.continuation_speeds(drive) == [0.00625, 0.003125, 0.0015625]
    support, swing = object(), SimpleNamespace(weighted_hessian=None)

    def first(load, wider=True, inside=False, coarser=True) -> float:  # type: ignore[no-untyped-def]
        calls.clear()
        tols.clear()
        monkeypatch.setattr(ds, "WARM_WIDER", wider)
        with ds.prolonged_start() if inside else contextlib.nullcontext(), \
                ds.from_coarser() if coarser else contextlib.nullcontext():
            sol = ds.solve_with_drive(problem, load, drive, None, warm=(np.ones((2, 1)), 0.003125))
        assert sol.drive_info["warm_start"]
        return calls[0]

    assert first(support) == 0.00625 and tols[0] == ds.WARM_HELD_ROW_TOL == 1e-10
    for load, wider, inside, coarser in ((swing, True, False, True), (support, True, True, True),
                                         (support, False, False, True), (support, True, False, False)):
        assert first(load, wider, inside, coarser) == 0.003125 and tols[0] is None, (load, wider, inside, coarser)


def _stub_drive_solve(monkeypatch, ds, fake_banded):  # type: ignore[no-untyped-def]
    """drive_solve with its SQP replaced by ``fake_banded`` and the drive's model by stubs (what the
    continuation tests watch is which smoothing speeds and options reach the SQP); the stage problem."""
    import numpy as np

    monkeypatch.setattr(ds, "solve_coupled_banded", fake_banded)
    monkeypatch.setattr(ds, "smooth_drive_load",
                        lambda load, drive, omega, *a, **k: SimpleNamespace(omega=omega, mechanical=lambda *x: 0.0))
    monkeypatch.setattr(ds, "exact_model_currents", lambda *a: np.zeros((2, 1)))
    monkeypatch.setattr(ds, "_joule", lambda *a: 1.0)
    monkeypatch.setattr(ds, "at_load_point", lambda *a: object())
    return SimpleNamespace(motor=None, step=1.0, name="S")


def test_the_double_plan_benchmarks_phases_follow_the_planners_chain() -> None:
    """``bench_double_plan.py --phases`` (its :func:`phases`): one row a drive solve, in the planner's order
    (the cold N/2 plan's ideal-drive solve and its smoothing speeds, then the N plan, then the 2N plan),
    and the SQP's methods restored afterwards.  Seen failing
    with the ideal solve's patch removed (no "(ideal drive)" row) and with the patches left in place."""
    import importlib.util
    import pathlib

    import kamambare.optimise.banded_sqp as bsqp

    path = pathlib.Path(__file__).resolve().parents[2] / "benchmarks" / "bench_double_plan.py"
    spec = importlib.util.spec_from_file_location("bench_double_plan", path)
    bench = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    spec.loader.exec_module(bench)  # type: ignore[union-attr]
    real = (bsqp.BandedSQP.evaluate, bsqp.solve_coupled_banded, ds.solve_coupled_banded)
    lines: list[str] = []
    rows = bench.phases("II (l=2)", 40, out=lines.append)
    assert (bsqp.BandedSQP.evaluate, bsqp.solve_coupled_banded, ds.solve_coupled_banded) == real
    assert rows[0]["phase"] == "N/2 plan (ideal drive)" and rows[0]["N"] == 20 and rows[0]["omega"] is None
    assert [r["N"] for r in rows if r["omega"] is not None][-2:] == [40, 80]
    assert [r["phase"] for r in rows if r["omega"] is not None][-2:] == ["N plan", "2N plan"]
    assert all(r["iterations"] > 0 and r["eval"] + r["eval_d"] > 0 for r in rows if r["omega"] is not None)
    assert lines[-1].startswith("CPU [s] by plan:")
