"""The ideal cycle's swing II (l=2) at a large N, as the planner poses it: the banded SQP converges.

At N = 3000 (and 5000, 10⁴) it ran to its iteration cap at a feasible point, the same step
(7.21e-5 at N = 3000) at every iteration: the warm active set's KKT point passed unheld θ bounds by
up to 4.5e-11 rad, within the 1e-10 then admitted, and was taken as the subproblem's solution; its
step raised the ℓ1 violation that the merit weighs by ν ≈ 4e4 above the loss's predicted decrease,
so only α ≈ 2⁻¹⁶ was accepted and the same subproblem came back (docs/speed.md, *Session 10:
stall*).  Now such a rejected full step (its θ violation raised) switches the solve's tolerance on
unheld θ bounds to :data:`kamambare.optimise.banded_sqp.BOUND_KKT_TOL` = 1e-12, which holds them."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from stage_capture import capture

N_STALL = 3000  # the smallest N of 2000 / 2500 / 3000 / 5000 at which it stalled (2500 converged)


@pytest.fixture(scope="module")
def swing_two() -> tuple:
    import kamambare.gait.stage as stage_mod
    from kamambare.gait.planner import stage_with_start
    from kamambare.gait.scenario import parse_scenario

    text = (Path(__file__).resolve().parents[2] / "examples" / "ideal-cycle.toml").read_text()
    text = re.sub(r"(?m)^N = \d+", f"N = {N_STALL}", text, count=1)
    text = re.sub(r"(?m)^grid_check = true", "grid_check = false", text, count=1)
    ctx, stage, start = stage_with_start(parse_scenario(text), "II (l=2)")
    problem, load = capture(stage_mod, "solve_stage", lambda: stage.plan(ctx, start))[:2]
    assert problem.N == N_STALL and len(problem.path_constraints) == 1  # (the clearance rows)
    return problem, load


def test_swing_two_converges_at_large_n(swing_two: tuple, monkeypatch: pytest.MonkeyPatch) -> None:
    """The cold start (the continuation off: the stall was the same with it), 12 iterations allowed
    (it converges in 6; with BOUND_KKT_TOL = 1e-10 the steps stay at 7.21e-5 from the fifth on)."""
    from kamambare.optimise import banded_sqp as bs
    from kamambare.optimise import continuation as cont

    problem, load = swing_two
    monkeypatch.setattr(cont, "CONTINUATION", False)
    # (the path the stall was found on: PIQP's relaxed QP without a working set of G's rows —
    # with it, RELAXED_ROWS, the clearance row at t_(N−1) is carried, the far steps are PIQP's
    # points of that QP, and this run converges in 5 iterations without reaching the stall)
    monkeypatch.setattr(bs, "RELAXED_ROWS", False)
    sol = bs.solve_coupled_banded(problem, load, max_iterations=12)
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
