"""The banded SQP's curvature model for a load without second derivatives (the closed chain's):
near the solution each step is taken with the model — Gauss–Newton, or Gauss–Newton plus the
structured secant estimate — that predicted the last step's change of the Lagrangian better
(NL2SOL's adaptive choice, :meth:`kamambare.optimise.banded_sqp.BandedSQP.choose_model`)."""

from __future__ import annotations

import numpy as np
import pytest
from optimiser_swing import swing_problem
from stage_capture import stage_one_at

from kamambare.mechanics.loads import SwingLoad
from kamambare.optimise.banded import build_banded_stage
from kamambare.optimise.banded_sqp import BandedSQP, solve_coupled_banded


class NoHessian:
    """The load with its second derivatives hidden: the SQP estimates the curvature by secant."""

    def __init__(self, inner):  # type: ignore[no-untyped-def]
        self.inner = inner
        self.joint_names = inner.joint_names

    def __getattr__(self, k):  # type: ignore[no-untyped-def]
        if k == "weighted_hessian":
            raise AttributeError(k)
        return getattr(self.inner, k)


# I_max = 0.3 A: the current bound holds at the optimum (peak 0.40 A free), so the multipliers' share counts
@pytest.mark.parametrize("I_max", [2.8, 0.3])
def test_the_model_choice_prefers_the_exact_curvature_and_rejects_a_wrong_one(monkeypatch, I_max):
    """On the swing (whose load has exact Hessians, hidden from the SQP), at every step the choice
    is asked to judge, the exact second-order term Σ w ∇²i (computed independently, by the load's
    own Hessians) must win over Gauss–Newton, and four times it (the secant's overestimate seen on
    the support stages) must lose.  Fails when the predicted change or the actual one is wrong
    (a missing factor ½, a sign), or when the choice is fixed (always one model).  (The multipliers'
    share of the actual change is not discriminated here: on the held current rows Δi is second order.)"""
    p, load = swing_problem(J_m=5e-6, N=100, I_max=I_max), SwingLoad(2)
    st = build_banded_stage(p)
    W0 = np.column_stack([s.w for s in st.solve_all(np.zeros((p.N, 3)))])
    th, dth, _ = st.trajectory(W0)
    exact = BandedSQP(p, load, st)
    verdicts, held = [], []
    real = BandedSQP.choose_model

    def spy(self, s, trial, mg, Jr, ir, dz, di, alpha, S2, known=None):  # type: ignore[no-untyped-def]
        Sx = exact.curvature(s, self.weights_from(s, mg))
        held.append(float(np.abs(mg).max()))
        verdicts.append((real(self, s, trial, mg, Jr, ir, dz, di, alpha, Sx, known=known),
                         real(self, s, trial, mg, Jr, ir, dz, di, alpha, 4.0 * Sx, known=known),
                         float(np.abs(dz).max())))
        return real(self, s, trial, mg, Jr, ir, dz, di, alpha, S2, known=known)

    monkeypatch.setattr(BandedSQP, "choose_model", spy)
    sqp = BandedSQP(p, NoHessian(load), st)
    s, _, converged, _ = sqp.solve(W0, th[1:], dth[1:])
    assert converged
    judged = [v for v in verdicts if v[2] > 1e-6]  # (below, the changes are at f's round-off)
    assert len(judged) >= 2, verdicts
    assert all(v[0] == "secant" and v[1] == "gauss-newton" for v in judged), verdicts
    assert (max(held) > 0.01) == (I_max < 1.0), held  # the current rows' multipliers
    ref, _, ok, _ = BandedSQP(p, load, st).solve(W0, th[1:], dth[1:])
    assert ok and s.f == pytest.approx(ref.f, rel=1e-12)


@pytest.fixture(scope="module")
def stage_one():
    """(problem, load) of stage I of the default cycle (grasp contact, N = 100) as the planner poses it."""
    return stage_one_at(100)


def test_the_support_stage_stops_sooner_than_with_the_secant_alone_at_the_same_optimum(stage_one, monkeypatch):
    """Stage I (a closed chain: exact first derivatives only).  With the secant model forced near
    the solution (the SQP before the adaptive choice) its steps stall and grow again below ≈ 1e-5 A;
    the adaptive choice takes Gauss–Newton there and stops in fewer iterations, at the same loss
    (1e-9 relative).  Fails when the choice keeps the secant model (or is not made)."""
    problem, load = stage_one
    sol = solve_coupled_banded(problem, load)
    stats = sol.fixed_point_info["sqp_stats"]
    monkeypatch.setattr(BandedSQP, "choose_model", lambda self, *a, **kw: "secant")
    old = solve_coupled_banded(problem, load)
    print(f"adaptive: {sol.iterations} iterations ({stats['gauss_newton_models']} Gauss–Newton, "
          f"{stats['secant_models']} secant), secant alone: {old.iterations}")
    assert sol.converged and old.converged
    assert sol.energy.joule_J == pytest.approx(old.energy.joule_J, rel=1e-9)
    assert sol.iterations + 2 <= old.iterations


def _swing(I_max: float = 2.8):  # type: ignore[no-untyped-def]
    p, load = swing_problem(J_m=5e-6, N=100, I_max=I_max), SwingLoad(2)
    st = build_banded_stage(p)
    W0 = np.column_stack([s.w for s in st.solve_all(np.zeros((p.N, 3)))])
    th, dth, _ = st.trajectory(W0)
    return p, load, st, W0, th[1:], dth[1:]


def test_the_kkt_stop_is_not_fooled_by_a_short_step(monkeypatch):
    """A stage whose iterate is far from stationary but whose steps are short: the swing with its
    Lagrangian's Hessian scaled by 1e6 (the steps 1e6× shorter, the gradient the same).  The first-order
    KKT error (‖P d‖∞ = ‖∇L‖∞ with the subproblem's multipliers) stays large and the SQP does not stop
    in 3 iterations; a test measured in the step (‖d‖∞) would stop it at once.  With the true Hessian
    the same test stops the swing at a point whose KKT error is below KKT_TOL, at the step rules' loss."""
    from kamambare.optimise import banded_sqp

    p, load, st, W0, th, dth = _swing()
    monkeypatch.setattr(banded_sqp, "HELD_KKT_TEST", False)  # (this test is of kkt_error's stop)
    ref, _, ok, _ = BandedSQP(p, load, st).solve(W0, th, dth, kkt_tol=0.0)  # the step rules alone
    errors = []
    real_err = BandedSQP.kkt_error
    monkeypatch.setattr(BandedSQP, "kkt_error", lambda self, *a: errors.append(real_err(self, *a)) or errors[-1])
    s, _, converged, reason = BandedSQP(p, load, st).solve(W0, th, dth)
    assert ok and converged and reason.startswith("converged (first-order KKT"), reason
    assert errors[-1] <= banded_sqp.KKT_TOL < errors[0]
    assert s.f == pytest.approx(ref.f, rel=1e-9)

    real_qp = BandedSQP.with_hessian

    def stiff(self, rows, Bl):  # type: ignore[no-untyped-def]
        return real_qp(self, rows, 1e6 * Bl)

    monkeypatch.setattr(BandedSQP, "with_hessian", stiff)
    monkeypatch.setattr(banded_sqp, "HELD_KKT_TEST", True)  # (nor the held multipliers' test)
    errors.clear()
    steps = []
    real_sub = BandedSQP.subproblem

    def spy(self, *a, **k):  # type: ignore[no-untyped-def]
        out = real_sub(self, *a, **k)
        steps.append(float(np.abs(out[0]).max()))
        return out

    monkeypatch.setattr(BandedSQP, "subproblem", spy)
    _, _, converged, reason = BandedSQP(p, load, st).solve(W0, th, dth, max_iterations=3)
    assert not converged and reason == "max_iterations", reason
    assert max(steps) < 1e-5 and min(errors) > 1e2 * banded_sqp.KKT_TOL, (steps, errors)


def test_the_secant_from_the_start_is_a_hessian_choice_only_on_a_support_stage(stage_one):
    """``secant_from_start`` on stage I (a closed chain, N = 100, the step rules' stop, no
    "acceptable" rule): the secant model from the first iteration instead of Gauss–Newton until a
    step ≤ 1e-3 A changes the model history (more iterations judged by the adaptive choice: the
    check fails where the option does not reach the SQP) but not the KKT point: both converge, the
    Joule loss to 1e-12 relative and the currents to 1e-9 A (measured: the same 16 iterations, 7 → 15 models judged, 2.6e-16 and 2.6e-13 A).  (Under the "acceptable" rule of the
    drive's solves the stop point itself moves: drive_solve.SECANT_FROM_START.)"""
    problem, load = stage_one
    out = {}
    for on in (False, True):
        sol = solve_coupled_banded(problem, load, secant_from_start=on)
        stats = sol.fixed_point_info["sqp_stats"]
        out[on] = (sol, stats["secant_models"] + stats["gauss_newton_models"], sol.iterations)
    (a, ma, ka), (b, mb, kb) = out[False], out[True]
    rel = abs(b.energy.joule_J - a.energy.joule_J) / a.energy.joule_J
    di = float(np.abs(b.current - a.current).max())
    print(f"Gauss–Newton first: {ka} iterations, {ma} models judged; secant from the start: {kb}, {mb}; "
          f"Joule loss {rel:.1e} relative apart, currents {di:.1e} A")
    assert a.converged and b.converged
    assert mb > ma
    assert b.energy.joule_J == pytest.approx(a.energy.joule_J, rel=1e-12)
    assert di <= 1e-9
