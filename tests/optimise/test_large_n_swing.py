"""The ideal cycle's swing II (l=2) at a large N, as the planner poses it: the banded SQP converges.

At N = 3000 (and 5000, 10⁴) it ran to its iteration cap at a feasible point, the same step
(7.21e-5 at N = 3000) at every iteration: the warm active set's KKT point passed unheld θ bounds by
up to 4.5e-11 rad, within the 1e-10 then admitted, and was taken as the subproblem's solution; its
step raised the ℓ1 violation that the merit weighs by ν ≈ 4e4 above the loss's predicted decrease,
so only α ≈ 2⁻¹⁶ was accepted and the same subproblem came back (docs/speed.md, *Session 10:
stall*).  Now such a rejected full step (its θ violation raised) switches the solve's tolerance on
unheld θ bounds to :data:`kamambare.optimise.banded_sqp.BOUND_KKT_TOL` = 1e-12, which holds them.

That stall was met under ``[clearance] ramp = "linear"``, whose row next to the grip binds from
N ≈ 2000 with a multiplier ∝ N² (the ν above); the packaged ramp is quadratic
(:func:`kamambare.mechanics.clearance.required_height`), under which no clearance row binds on this
swing at N = 3000.  The stall's test keeps the linear ramp, so that the switch stays tested on the
case it was made for; the second test is the quadratic ramp's."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from stage_capture import capture

N_STALL = 3000  # the smallest N of 2000 / 2500 / 3000 / 5000 at which it stalled (2500 converged)


def _swing_two(ramp: str) -> tuple:
    """Swing II (l=2) of the ideal cycle at N_STALL under ``[clearance] ramp`` (its problem and load)."""
    import kamambare.gait.stage as stage_mod
    from kamambare.gait.planner import stage_with_start
    from kamambare.gait.scenario import parse_scenario

    text = (Path(__file__).resolve().parents[2] / "examples" / "ideal-cycle.toml").read_text()
    text = re.sub(r"(?m)^N = \d+", f"N = {N_STALL}", text, count=1)
    text = re.sub(r"(?m)^grid_check = true", "grid_check = false", text, count=1)
    text, k = re.subn(r'(?m)^ramp = "\w+"', f'ramp = "{ramp}"', text, count=1)
    assert k == 1  # (the example sets the ramp)
    sc = parse_scenario(text)
    assert sc.clearance.ramp == ramp
    ctx, stage, start = stage_with_start(sc, "II (l=2)")
    problem, load = capture(stage_mod, "solve_stage", lambda: stage.plan(ctx, start))[:2]
    assert problem.N == N_STALL and len(problem.path_constraints) == 1  # (the clearance rows)
    return problem, load


def _cold(problem, load):  # type: ignore[no-untyped-def]
    """The banded SQP's cold start (the grid continuation off: the stall was the same with it), 12
    iterations allowed."""
    from kamambare.optimise import banded_sqp as bs
    from kamambare.optimise import continuation as cont

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(cont, "CONTINUATION", False)
        # (the path the stall was found on: PIQP's relaxed QP without a working set of G's rows —
        # with it, RELAXED_ROWS, the clearance row at t_(N−1) is carried, the far steps are PIQP's
        # points of that QP, and the linear ramp's run converges in 5 iterations without reaching
        # the stall; the quadratic ramp's test takes the same path, so that the ramp alone decides)
        mp.setattr(bs, "RELAXED_ROWS", False)
        return bs.solve_coupled_banded(problem, load, max_iterations=12)


@pytest.fixture(scope="module")
def swing_two() -> tuple:
    """(problem, load, the cold solve) under the linear ramp: the stall's case."""
    problem, load = _swing_two("linear")
    return problem, load, _cold(problem, load)


def _clearance_margin(problem, sol) -> np.ndarray:  # type: ignore[no-untyped-def]
    """h(θ_j) − h_req,j [m] at t_1..t_(N−1) (t_N is the grip itself, fixed by the target)."""
    pc = problem.path_constraints[0]
    th = np.asarray(sol.theta, float).reshape(-1, len(problem.joints))
    return (pc.clearance.height(th[:, list(pc.columns)])[1:] - pc.lower)[:-1]


def test_swing_two_converges_at_large_n(swing_two: tuple) -> None:
    """The cold start (:func:`_cold`; it converges in 6 iterations; with BOUND_KKT_TOL = 1e-10 the
    steps stay at 7.21e-5 from the fifth on)."""
    from kamambare.optimise import banded_sqp as bs

    problem, load, sol = swing_two
    assert sol.converged, sol.notes
    assert sol.iterations <= 8, sol.residual_history
    assert "first-order KKT error" in sol.notes[-1]  # (a KKT point: the stop, not a step rule)
    # the stall's sign seen once (a rejected full step raised the θ bounds' ℓ1 violation), then
    # the unheld θ bounds met to BOUND_KKT_TOL and the next full step taken
    assert sol.fixed_point_info["sqp_stats"]["bound_tol_switches"] == 1
    th = np.asarray(sol.theta, float).reshape(-1, len(problem.joints))  # (the θ window met to FEAS_TOL)
    lo = np.array([j.theta_min for j in problem.joints])
    hi = np.array([j.theta_max for j in problem.joints])
    assert float(max(np.max(lo - th), np.max(th - hi))) <= bs.FEAS_TOL
    # (its loss, 0.179201897585 J when written, is not pinned here: a figure copied from the code under
    # test checks nothing the KKT stop and the window above do not)


def test_quadratic_ramp_leaves_the_grip_free_at_large_n(swing_two: tuple) -> None:
    """Under the packaged quadratic ramp the same swing at N = 3000 reaches its KKT point with no
    clearance row held and no switch, and its Joule loss is below the linear ramp's, whose row at
    t_(N−1) holds: that row asks h ≥ h_min Δt / t_r one sample before the grip, i.e. a normal
    deceleration ≈ 2 h_min / (t_r Δt), where the swing left to itself arrives at rest with
    h(t_(N−1)) ≈ a Δt² / 2 (a ≈ 0.07 m/s² on this swing, measured at N = 250 … 2000 under both ramps)."""
    lin_problem, _, lin = swing_two
    problem, load = _swing_two("quadratic")
    sol = _cold(problem, load)
    assert sol.converged and "first-order KKT error" in sol.notes[-1], sol.notes
    assert sol.fixed_point_info["sqp_stats"]["bound_tol_switches"] == 0
    margin, lin_margin = _clearance_margin(problem, sol), _clearance_margin(lin_problem, lin)
    assert margin.min() > 1e-6  # (no row held: the ramp asks a bounded deceleration)
    assert lin_margin[-1] <= 1e-9  # (the linear ramp's row next to the grip holds)
    dt = problem.t_f / problem.N
    a_linear = 2.0 * (lin_margin[-1] + lin_problem.path_constraints[0].lower[-2]) / dt**2
    a_quadratic = 2.0 * (margin[-1] + problem.path_constraints[0].lower[-2]) / dt**2
    assert a_linear > 1.5 * a_quadratic  # [m/s²] the linear ramp's deceleration at the grip
    assert sol.energy.joule_J < lin.energy.joule_J
