"""The banded SQP's subproblem shortcuts of session 11 (swing2n), each checked against the path it
shortens: PIQP's relaxed QP carrying a working set of G's rows (``RELAXED_ROWS``) against PIQP on
the whole QP, and the provisional warm repairs (``WARM_PROVISIONAL_REFINE``) against repairs
refined as the SQP's own solves — the same steps to the bit."""

from __future__ import annotations

import numpy as np
import pytest
from optimiser_swing import cold_start, swing_problem

from kamambare.mechanics.loads import SwingLoad

#: the leg-2 swing with I_max = 0.4 A: a few current rows of G bind (N = 200, J_m = 5e-6)
I_MAX_BINDING = 0.4


def _subproblems(p):  # type: ignore[no-untyped-def]
    """``p``'s banded SQP solved from the T = 0 QPs, with every subproblem's data in PIQP's form:
    (sqp, [data_piqp, ...])."""
    from kamambare.optimise.banded_sqp import BandedSQP

    st, W0, th, dth = cold_start(p)
    sqp = BandedSQP(p, SwingLoad(2), st)
    seen = []
    real = BandedSQP.subproblem

    def spy(self, data, data_piqp, fallback=None, *same_qp):  # type: ignore[no-untyped-def]
        seen.append(data_piqp() if callable(data_piqp) else data_piqp)
        return real(self, data, data_piqp, fallback, *same_qp)

    BandedSQP.subproblem = spy
    try:
        sqp.solve(W0, th[1:], dth[1:])
    finally:
        BandedSQP.subproblem = real
    return sqp, seen


def test_the_relaxed_qp_with_the_held_rows_of_g_is_the_whole_qps_solution(monkeypatch):
    """On a subproblem of the swing whose current rows bind (I_max = 0.4 A, N = 200): PIQP on the
    relaxed QP (equalities, θ bounds) violates rows of G, which join the working set; the relaxed QP
    carrying them is then solved, its point taken, and it is the whole QP's solution as PIQP solves
    it (the independent reference): the step to 1e-7 [A, rad, rad/s], the working rows' multipliers
    to 1e-6 of the largest, every other row's 0.  (Fails where the rows' multipliers are not
    carried over, or where the violated rows do not join the set.)"""
    from kamambare.optimise import banded_sqp

    monkeypatch.setattr(banded_sqp, "RELAXED_ROWS", True)
    sqp, seen = _subproblems(swing_problem(J_m=5e-6, N=200, I_max=I_MAX_BINDING))
    checked = 0
    for data in seen:
        whole, status = sqp.piqp(data)
        assert status == "PIQP_SOLVED"
        mu_whole = whole.z_u - whole.z_l
        sqp._relaxed_rows = np.zeros(0, dtype=np.int64)
        first, why = sqp.piqp_relaxed(data)
        if first is not None:  # (no row of G binds in this subproblem)
            continue
        assert why == "relaxed point violates G" and sqp._relaxed_rows.size > 0
        res, status = sqp.piqp_relaxed(data)
        assert status == "PIQP_SOLVED" and res is not None
        assert np.abs(res.x - whole.x).max() <= 1e-7
        mu = res.z_u - res.z_l
        scale = float(np.abs(mu_whole).max())
        assert scale > 0.0
        assert np.abs(mu - mu_whole).max() <= 1e-6 * scale
        outside = np.setdiff1d(np.arange(mu.size), sqp._relaxed_rows)
        assert not mu[outside].any()
        assert np.abs(mu[sqp._relaxed_rows]).max() > 1e-3 * scale  # (a held row among them)
        checked += 1
    assert checked >= 1


def _solve(monkeypatch, switches: dict, **problem):  # type: ignore[no-untyped-def]
    from kamambare.optimise import banded_sqp
    from kamambare.optimise.banded_sqp import solve_coupled_banded

    for name, value in switches.items():
        monkeypatch.setattr(banded_sqp, name, value)
    sol = solve_coupled_banded(swing_problem(**problem), SwingLoad(2))
    assert sol.converged
    return sol, sol.fixed_point_info["sqp_stats"]


def test_the_working_rows_take_the_same_steps_with_fewer_whole_qp_solves(monkeypatch):
    """The swing SQP whose current rows bind (I_max = 0.4 A, N = 200) with RELAXED_ROWS on and
    off: the same iterations and W to the bit; on, fewer PIQP solves of the whole QP (a relaxed
    point taken instead).  (Fails with RELAXED_ROWS off in both runs.)"""
    problem = {"J_m": 5e-6, "N": 200, "I_max": I_MAX_BINDING}
    off, s_off = _solve(monkeypatch, {"RELAXED_ROWS": False}, **problem)
    on, s_on = _solve(monkeypatch, {"RELAXED_ROWS": True}, **problem)
    assert on.iterations == off.iterations
    assert np.array_equal(on.w, off.w)
    assert s_on["piqp_solves"] < s_off["piqp_solves"]
    assert s_on["piqp_relaxed_used"] > s_off["piqp_relaxed_used"]


@pytest.mark.parametrize("problem", [{"J_m": 5e-6, "N": 100}, {"J_m": 5e-6, "N": 400}])
def test_provisional_warm_repairs_take_the_same_steps(monkeypatch, problem):
    """The swing SQP with the warm repairs after the first provisional (WARM_PROVISIONAL_REFINE = 1,
    here from any N: WARM_PROVISIONAL_MIN_N = 0) and refined as the SQP's own solves (None): W to
    the bit, the same iterations, and provisional solves were made (a KKT solve refined once).
    (Fails where the passing set's point is the provisional solve's, not solved again: W then
    differs in its last bits.)"""
    from kamambare.optimise.banded_sqp import BandedSQP

    monkeypatch.setattr("kamambare.optimise.banded_sqp.WARM_PROVISIONAL_MIN_N", 0)
    ref, _ = _solve(monkeypatch, {"WARM_PROVISIONAL_REFINE": None}, **problem)
    provisional = []
    real = BandedSQP.kkt

    def spy(self, data, active, repair=False, refine_steps=None, **k):  # type: ignore[no-untyped-def]
        provisional.append(refine_steps == 1)
        return real(self, data, active, repair=repair, refine_steps=refine_steps, **k)

    monkeypatch.setattr(BandedSQP, "kkt", spy)
    new, _ = _solve(monkeypatch, {"WARM_PROVISIONAL_REFINE": 1}, **problem)
    assert any(provisional)
    assert new.iterations == ref.iterations
    assert np.array_equal(new.w, ref.w)
