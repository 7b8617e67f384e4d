"""The gripper's clearance as a nonlinear constraint of the coupled SQP: the banded SQP and the
dense reference reach the same optimum with clearance rows active, and the rows are what keeps
the gripper up (without them the same swing goes below the required height)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from ideal_drive import ideal_scenario

from kamambare.gait.context import WalkContext
from kamambare.gait.planner import build_walk, initial_state
from kamambare.mechanics.clearance import Clearance, required_height
from kamambare.optimise.path_constraint import PathRows

N = 40
RAMP = 0.1  # the clearance ramp these heights were chosen for (fixed here, not the default)
#: (ramp shape, h_min [m]): h_min high enough that the folded leg's optimum meets it (it stays above
#: 0.15 m); the quadratic ramp asks less near the grips, so its case needs 0.19 m (2 rows held; at 0.18 m
#: none).  At 0.2 m (ELASTIC_CASES) the banded SQP's second subproblem at t_f = 60 s is infeasible
#: (PIQP_PRIMAL_INFEASIBLE; HiGHS's LP agrees: the linearised clearance rows with the window, either
#: alone feasible).  The dense SQP never meets that linearisation: the T = 0 start's Hessian is not
#: positive definite on the equalities' null space and the two SQPs convexify it differently (the
#: dense one flips its negative eigenvalues, the banded one projects each sample's block on the PSD
#: cone), so their first steps (1.2 and 0.98) land on different iterates; given the banded iterate,
#: the dense subproblem fails too (ProxSuite at its iteration bound).  Without an elastic mode the
#: t_f rule planned the banded swing at 75 s (linear ramp) / 93.75 s (quadratic) where the dense SQP
#: plans 60 s; with it (kamambare.optimise.elastic) both plan 60 s, the same optimum.
CASES = [("linear", 0.18), ("quadratic", 0.19)]
ELASTIC_CASES = [("linear", 0.2), ("quadratic", 0.2)]


def _plan(formulation: str, height: float, shape: str):
    sc = ideal_scenario()
    sc = replace(sc, optimizer=replace(sc.optimizer, N=N, formulation=formulation),
                 clearance=replace(sc.clearance, height_m=height, ramp_fraction=RAMP, ramp=shape),
                 stages=tuple(replace(s, lift_height=0.0) for s in sc.stages))
    ctx = WalkContext.from_scenario(sc)
    stages = build_walk(sc)
    start = stages[0].end_state(ctx, initial_state(ctx))  # II (l=2) starts where I ends
    res, _ = stages[1].plan(ctx, start)
    return ctx, start, res


def _slack(ctx, start, res, height, shape):
    """h(θ_j) − h_req(t_j) at t_1..t_{N−1} from plain forward kinematics of the planned q."""
    c = Clearance(ctx.model, start.q, 2, (0, 1, 2), ctx.normal, ctx.surface_point)
    th = np.column_stack([js.theta for js in res.joints])[1:]
    lower = required_height(N, height, ctx.scenario.clearance.ramp_fraction, 0.05, 0.0, shape=shape)
    return (c.height(th) - lower)[:-1]


@pytest.fixture(scope="module", params=CASES, ids=[c[0] for c in CASES])
def banded(request):
    shape, h_min = request.param
    return (*_plan("banded", h_min, shape), shape, h_min)


def test_banded_and_dense_reach_the_same_optimum_with_clearance_active(banded):
    ctx, start, b, shape, H_MIN = banded
    _, _, d = _plan("dense", H_MIN, shape)
    assert b.converged and d.converged
    assert b.active_constraints["counts"]["clearance"] >= 1
    # the same rows active (one may sit at the counting tolerance, 1e-6 m, in one solution only)
    assert abs(b.active_constraints["counts"]["clearance"] - d.active_constraints["counts"]["clearance"]) <= 1
    eb, ed = b.energy_balance["stage"]["joule_J"], d.energy_balance["stage"]["joule_J"]
    assert eb == pytest.approx(ed, rel=1e-6)
    thb = np.column_stack([js.theta for js in b.joints])
    thd = np.column_stack([js.theta for js in d.joints])
    assert np.max(np.abs(thb - thd)) < 1e-5
    assert _slack(ctx, start, b, H_MIN, shape).min() >= -1e-8


def test_the_clearance_rows_decide_the_motion(banded):
    """Without the requirement (height 0) the optimum is below H_MIN where the rows were active."""
    ctx, start, b, shape, H_MIN = banded
    _, _, free = _plan("banded", 0.0, shape)
    assert _slack(ctx, start, free, H_MIN, shape).min() < -1e-3
    assert free.energy_balance["stage"]["joule_J"] < b.energy_balance["stage"]["joule_J"]


def test_results_list_the_clearance_rows(banded):
    _, _, b, shape, H_MIN = banded
    (pc,) = b.constraints["path_constraints"]
    assert pc["kind"] == "clearance" and pc["leg"] == 2
    assert pc["samples"] == list(range(1, N)) and len(pc["lower_m"]) == N - 1
    assert max(pc["lower_m"]) == pytest.approx(H_MIN)
    assert pc["ramp"] == {"height_m": H_MIN, "ramp_fraction": RAMP, "shape": shape}


def test_path_rows_reject_a_lower_bound_of_the_wrong_grid():
    class _C:
        name, columns, lower = "c", (0,), np.zeros(5)
    from kamambare.errors import InputError
    with pytest.raises(InputError, match="lower bounds for N = 6"):
        PathRows([_C()], 6, 1)


@pytest.mark.parametrize(("shape", "h_min"), ELASTIC_CASES, ids=[c[0] for c in ELASTIC_CASES])
def test_an_infeasible_subproblem_is_solved_elastic_and_the_swing_planned_at_its_t_f(monkeypatch, shape, h_min):
    """At h_min = 0.2 m the banded SQP meets an infeasible subproblem at t_f = 60 s (the comment on
    ELASTIC_CASES): its elastic mode solves the ℓ1-elastic subproblem there (counted in the SQP's
    stats and said in the notes), the SQP goes on, and the swing is planned at 60 s, as the dense SQP
    plans it, at the same optimum: the Joule loss to 1e-9 relative (4e-10 / 2e-10: the banded SQP
    stops at its KKT test, KKT_TOL = 1e-6, the dense one at its step's round-off; with the KKT test
    at 1e-9 both agree to 2e-14), the same clearance rows held (±1), θ to 1e-5 rad, and the gripper
    above its required height.  (Fails with elastic.ELASTIC = False: the t_f rule then plans the
    banded swing at 75 / 93.75 s.)"""
    from kamambare.optimise import banded_sqp

    stats = []
    real = banded_sqp.solve_coupled_banded

    def spy(*a, **k):  # type: ignore[no-untyped-def]
        sol = real(*a, **k)
        stats.append((sol.converged, sol.fixed_point_info["sqp_stats"]))
        return sol

    monkeypatch.setattr(banded_sqp, "solve_coupled_banded", spy)
    ctx, start, b = _plan("banded", h_min, shape)
    monkeypatch.setattr(banded_sqp, "solve_coupled_banded", real)
    _, _, d = _plan("dense", h_min, shape)
    assert b.converged and d.converged
    assert d.t_f == 60.0 and b.t_f == 60.0
    assert not b.t_f_extensions
    ok, st = stats[-1]
    assert ok and st["elastic_steps"] >= 1 and st["elastic_solves"] >= st["elastic_steps"]
    assert any(note.startswith("elastic mode: ") for note in b.notes)
    assert not any(note.startswith("elastic mode: ") for note in d.notes)
    eb, ed = b.energy_balance["stage"]["joule_J"], d.energy_balance["stage"]["joule_J"]
    assert eb == pytest.approx(ed, rel=1e-9)
    assert abs(b.active_constraints["counts"]["clearance"] - d.active_constraints["counts"]["clearance"]) <= 1
    thb = np.column_stack([js.theta for js in b.joints])
    thd = np.column_stack([js.theta for js in d.joints])
    assert np.max(np.abs(thb - thd)) < 1e-5
    assert _slack(ctx, start, b, h_min, shape).min() >= -1e-8


def test_a_swing_no_t_f_planned_before_is_planned_by_the_elastic_mode():
    """At h_min = 0.25 m (the quadratic ramp) main's banded SQP met an infeasible subproblem at every
    t_f up to 4 × 60 s (the t_f rule's cap: LimitsError, "position window or clearance") and the dense
    SQP stops on a subproblem ProxSuite does not solve (NotConvergedError); with the elastic mode the
    banded SQP plans it at 60 s, converged, the gripper above its required height at every sample and
    clearance rows held.  (Fails with elastic.ELASTIC = False: LimitsError.)"""
    ctx, start, b = _plan("banded", 0.25, "quadratic")
    assert b.converged and b.t_f == 60.0 and not b.t_f_extensions
    assert any(note.startswith("elastic mode: ") for note in b.notes)
    assert b.active_constraints["counts"]["clearance"] >= 1
    assert _slack(ctx, start, b, 0.25, "quadratic").min() >= -1e-8
