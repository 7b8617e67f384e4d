"""A support stage under the RS-540 / 70103 drive converges, and its smoothing error is within the
tolerance and is what it says.

Stage I of the default cycle at a test-sized N = 40, posed by the planner (planning stops when
the drive's solve is called) and solved as the planner does (:func:`solve_with_drive`).  The
exact switching model's Joule loss over every motor of the stage is recomputed here from the exact
map and the closure's dependent series.  A band as wide as 0.05 rad/s lets the optimiser creep
inside it, where the smooth model is cheaper than the robot: the smoothing check then refuses the
stage (not converged, the error named) — the check can fail.
"""

from __future__ import annotations

import re
from dataclasses import replace

import numpy as np
import pytest
from ideal_drive import ideal_drive_text, real_drive_text
from stage_capture import capture

import kamambare.gait.stage as stage_mod
from kamambare.gait.context import WalkContext, initial_state
from kamambare.gait.drive_solve import solve_with_drive
from kamambare.gait.planner import build_walk
from kamambare.gait.scenario import default_scenario_text, parse_scenario
from kamambare.mechanics.drive import DriveParams, drive_torque
from kamambare.mechanics.motor import invert_motor, zoh

N = 40


@pytest.fixture
def stage_one():
    """(problem, load, drive, solve) of stage I as the planner poses it at N = 40 — a fresh load for each
    test, as the planner gives each stage its own: the support load carries its grasp's active-set guesses
    and ProxSuite's warm start from call to call, so a load that solved the stage before takes another
    round-off path (module-scoped, the curvature test after the convergence test ended one solve at the
    acceptable stop on an AMD EPYC)."""
    # on the uniform grid (the ideal cycle's: the solve under the drive, not stage I's onset window, is the subject)
    text = re.sub(r"(?m)^N = \d+", f"N = {N}", real_drive_text(ideal_drive_text()), count=1)
    sc = parse_scenario(text)
    assert sc.drive == DriveParams()  # the RS-540 / 70103 drive
    ctx = WalkContext.from_scenario(sc)
    stage = build_walk(sc)[0]
    assert stage.spec.name == "I" and stage.spec.kind == "support"
    return capture(stage_mod, "solve_with_drive", lambda: stage.plan(ctx, initial_state(ctx)))  # (problem, load, drive, solve)


def exact_joule(problem, load, drive, sol) -> float:  # type: ignore[no-untyped-def]
    """Σ R_a i² Δt of the exact switching model over the independent and the dependent motors, at
    the intervals' midpoint states (the drive's load_point), here from the ZOH integrated to them."""
    m, r = problem.motor, problem.r
    A, B = zoh(m, 0.5 * problem.dt)
    thm0, dthm0 = sol.theta[:-1] / r, sol.dtheta[:-1] / r
    th = r * (A[0, 0] * thm0 + A[0, 1] * dthm0 + B[0] * sol.u)
    dth = r * (A[1, 0] * thm0 + A[1, 1] * dthm0 + B[1] * sol.u)
    ddth = r * (sol.u - m.B_m * dth / r) / m.J_m
    tau, dep = load.with_dependent(th, dth, ddth)
    i_ind = (sol.u + r * drive_torque(tau, dth, drive)[0]) / m.K_m
    i_dep = invert_motor(m, r, dep.dtheta, dep.ddtheta, drive_torque(dep.tau, dep.dtheta, drive)[0]).current
    return m.R_a * problem.dt * float((i_ind**2).sum() + (i_dep**2).sum())


def test_a_support_stage_converges_under_the_rs540_drive(stage_one):
    problem, load, drive, solve = stage_one
    sol = solve_with_drive(problem, load, drive, solve)
    info = sol.drive_info
    assert sol.converged, sol.notes[-3:]
    assert info["continuation"][-1]["converged"]
    exact = exact_joule(problem, load, drive, sol)
    assert info["exact_model_joule_J"] == pytest.approx(exact, rel=1e-10)
    assert info["joule_J"] == pytest.approx(sol.energy.joule_J, rel=1e-12)
    assert abs(info["joule_J"] - exact) / exact <= drive.smoothing_tolerance
    assert info["smoothing_relative_error"] == pytest.approx(abs(info["joule_J"] - exact) / exact, rel=1e-9)
    # the drive holds the platform through a back-driven train (η_back² = 0.19 of the ideal hold):
    # stage I's loss falls well below the ideal drive's
    assert info["joule_J"] < 0.7 * info["ideal_drive_joule_J"]
    assert np.all(np.abs(sol.current) <= problem.joints[0].I_max + 1e-9)


def test_a_band_the_motion_creeps_in_is_refused(stage_one):
    problem, load, drive, solve = stage_one
    wide = replace(drive, smoothing_start=0.05, smoothing_speed_rad_s=0.05)
    sol = solve_with_drive(problem, load, wide, solve)
    info = sol.drive_info
    assert info["smoothing_relative_error"] > wide.smoothing_tolerance
    assert exact_joule(problem, load, wide, sol) > 1.5 * info["joule_J"]  # the creep is cheap to the model only
    assert not sol.converged
    assert "smoothing error" in sol.notes[-2] and "drive.smoothing_speed_rad_s" in sol.notes[-2]


def test_a_stage_may_set_its_own_switch_nodes():
    """[[stages]] switch_nodes overrides [drive] switch_nodes for that stage (1..16, else exit 2)."""
    from kamambare.errors import ScenarioError

    base = real_drive_text(default_scenario_text())
    text = base.replace('name = "I"\n', 'name = "I"\nswitch_nodes = 4\n', 1)
    sc = parse_scenario(text)
    assert sc.stages[0].switch_nodes == 4 and sc.stages[1].switch_nodes is None
    for bad in ("0", "17"):
        with pytest.raises(ScenarioError):
            parse_scenario(base.replace('name = "I"\n', f'name = "I"\nswitch_nodes = {bad}\n', 1))
    # the drive a stage's solves (and its second-order check) use: the stage's own nodes, else [drive]'s
    from kamambare.gait.stage import stage_drive

    assert stage_drive(sc, "I").switch_nodes == 4
    assert stage_drive(sc, sc.stages[1].name).switch_nodes == sc.drive.switch_nodes != 4


def _counting(solve):  # type: ignore[no-untyped-def]
    calls = []

    def counted(p, ld, *a, **kw):  # type: ignore[no-untyped-def]
        calls.append(1)
        return solve(p, ld, *a, **kw)
    return counted, calls


def test_the_grid_checks_warm_start_skips_the_ideal_solve_and_the_wide_band(stage_one):
    """The N/2 plan's start from the N plan (``warm = (W0, ω)``): no ideal solve, the continuation
    from the N plan's ω, the same optimum as the cold path in fewer SQP iterations.  Here W0 is the
    cold optimum itself: the warm solve must stay there (a warm path that moved to another optimum,
    or ran the cold path again, fails)."""
    problem, load, drive, solve = stage_one
    cold = solve_with_drive(problem, load, drive, solve)
    assert cold.converged
    omega = cold.drive_info["smoothing_speed_rad_s"]
    counted, calls = _counting(solve)
    warm = solve_with_drive(problem, load, drive, counted, warm=(cold.w, omega))
    assert warm.converged and not calls  # the ideal drive's solve did not run
    info = warm.drive_info
    assert info["warm_start"] and not cold.drive_info["warm_start"]
    assert [s["omega_rad_s"] for s in info["continuation"]] == [omega]
    # within the acceptable stop's 10 ppm (drive_solve.ACCEPTABLE): it may only crawl further down
    assert info["joule_J"] == pytest.approx(cold.drive_info["joule_J"], rel=1e-5)
    assert info["joule_J"] <= cold.drive_info["joule_J"] * (1.0 + 1e-9)
    assert info["continuation"][0]["iterations"] < sum(s["iterations"] for s in cold.drive_info["continuation"])


def test_a_warm_start_that_is_not_accepted_runs_the_cold_path(stage_one):
    """Where the warm continuation does not end accepted (here a band the motion creeps in, refused
    from any start), the cold path runs as without the warm start: the ideal solve is called."""
    problem, load, drive, solve = stage_one
    wide = replace(drive, smoothing_start=0.05, smoothing_speed_rad_s=0.05)
    counted, calls = _counting(solve)
    W0 = np.zeros((problem.N, len(problem.joints)))
    sol = solve_with_drive(problem, load, wide, counted, warm=(W0, 0.05))
    assert len(calls) == 1 and not sol.drive_info["warm_start"] and not sol.converged


def test_the_drive_curvature_beside_the_secant(stage_one, monkeypatch):
    """drive_solve.DRIVE_CURVATURE (the default; set here): the support stage's SQP sees the smooth drive's own
    curvature beside its secant (IntervalDriveLoad.drive_curvature, BandedSQP.drive_curvature) and
    still meets the drive's acceptance: converged, its exact model's loss recomputed here, within the
    smoothing tolerance, every solve of the continuation converged by the step or KKT rule, none at the
    acceptable stop of a crawl."""
    import kamambare.gait.drive_solve as ds

    problem, load, drive, solve = stage_one
    seen = []
    real = ds.smooth_drive_load

    def spy(*a, **k):  # type: ignore[no-untyped-def]
        out = real(*a, **k)
        seen.append(hasattr(out, "drive_curvature"))
        return out

    monkeypatch.setattr(ds, "smooth_drive_load", spy)
    monkeypatch.setattr(ds, "DRIVE_CURVATURE", True)
    sol = solve_with_drive(problem, load, drive, solve)
    info = sol.drive_info
    assert seen and all(seen)
    assert sol.converged, sol.notes[-3:]
    exact = exact_joule(problem, load, drive, sol)
    assert info["exact_model_joule_J"] == pytest.approx(exact, rel=1e-10)
    assert abs(info["joule_J"] - exact) / exact <= drive.smoothing_tolerance
    # (measured here: 34 iterations at 6.25e-3 rad/s to a KKT point, 14 at 3.125e-3 to the step rule,
    # 11.88299 J; the secant alone: 32 to the acceptable stop on a crawl, 11.90516 J)
    assert all(c["converged"] and "acceptable" not in c["stop"] for c in info["continuation"])


def test_a_stage_without_the_drive_curvature_says_so(stage_one):
    """With the load sampled at t_j (``load_point = "end"``) the drive map's curvature cannot be given
    (IntervalDriveLoad is the midpoint load): the SQP takes its secant alone, and the stage's notes say
    why (seen failing: the note stayed on the load, where no user reads it)."""
    problem, load, drive, solve = stage_one
    sol = solve_with_drive(problem, load, replace(drive, load_point="end"), solve)
    assert any("drive curvature ('secant+drive') not available" in n and "load_point = 'end'" in n
               for n in sol.notes), sol.notes
    assert sum("drive curvature ('secant+drive')" in n for n in sol.notes) == 1  # (once, not once a speed)


def test_the_secant_learns_the_curvature_the_drive_does_not_give():
    """_secant_update_blocks with a known part K (the drive's curvature): the updated block meets the
    secant condition S s = y# − K s (y# = (J₊ − J)ᵀ w), and with K = 0 it is the update without it, bit
    for bit; the condition fails when K is not taken off."""
    from kamambare.optimise.banded_sqp import _secant_update_blocks

    rng = np.random.default_rng(5)
    N, n, m = 4, 3, 2
    S = rng.normal(size=(N, 3 * n, 3 * n))
    S = S + S.transpose(0, 2, 1)
    step = rng.normal(size=(N, 3 * n))
    J0, J1 = rng.normal(size=(N, n + m, 3 * n)), rng.normal(size=(N, n + m, 3 * n))
    w, di = rng.normal(size=(N, n + m)), rng.normal(size=(N, n + m))
    K = rng.normal(size=(N, 3 * n, 3 * n))
    K = K + K.transpose(0, 2, 1)
    # (yᵀs > 0 decides whether a block is updated: the others are kept)
    y = np.einsum("jai,ja->ji", J1 - J0, w) + 2.0 * np.einsum("jai,ja->ji", J0, di)
    ok = (y * step).sum(axis=1) > 0
    assert ok.sum() >= 2
    ysharp = np.einsum("jai,ja->ji", J1 - J0, w)
    Sk = _secant_update_blocks(S, step, J1, J0, w, di, K)
    got = np.einsum("jik,jk->ji", Sk, step)[ok]
    want = (ysharp - np.einsum("jik,jk->ji", K, step))[ok]
    assert np.max(np.abs(got - want)) <= 1e-10 * (1 + np.abs(want).max())
    assert np.array_equal(Sk[~ok], S[~ok])
    assert np.array_equal(_secant_update_blocks(S, step, J1, J0, w, di, np.zeros_like(K)),
                          _secant_update_blocks(S, step, J1, J0, w, di))
    # without K taken off, the condition is the whole y#'s, not the rest's
    S0 = _secant_update_blocks(S, step, J1, J0, w, di)
    assert np.max(np.abs(np.einsum("jik,jk->ji", S0, step)[ok] - want)) > 1e-3
