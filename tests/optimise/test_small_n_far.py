"""SMALL_N_FAR (banded_sqp): below N = 1000 a cold start's far steps are PIQP's points at PIQP_EPS_FAR,
the next subproblem starting from their active sets; the same optimum as the exact steps."""

from __future__ import annotations

import numpy as np
import pytest
from optimiser_swing import swing_problem

from kamambare.mechanics.loads import SwingLoad
from kamambare.optimise import banded_sqp
from kamambare.optimise.banded_sqp import solve_coupled_banded


def _solve(monkeypatch, on: bool, W0=None, **switches):  # type: ignore[no-untyped-def]
    monkeypatch.setattr(banded_sqp, "SMALL_N_FAR", on)
    for name, value in switches.items():
        monkeypatch.setattr(banded_sqp, name, value)
    sol = solve_coupled_banded(swing_problem(J_m=5e-6, N=100), SwingLoad(2), W0=W0)
    assert sol.converged
    return sol, sol.fixed_point_info["sqp_stats"]


def test_far_steps_below_n_1000_reach_the_exact_steps_optimum_with_fewer_solves(monkeypatch):
    """The swing of bench_stage (N = 100, J_m = 5e-6, steps 0.69, 0.20, 0.017, 1.2e-4): with SMALL_N_FAR its
    first two steps are PIQP's points at PIQP_EPS_FAR (no KKT solve makes them exact), the third
    subproblem starts from the second's set (so PIQP twice, not three times: seen failing with the far
    point's set dropped, as at N ≥ 1000 — three relaxed PIQP solves), the PIQP iterations and KKT solves
    fewer (seen failing with PIQP_EPS_FAR not passed to PIQP: 28 iterations, as without it); the same
    iterations and stop, the Joule loss and every current within round-off of the exact steps' path."""
    ref, s_ref = _solve(monkeypatch, False)
    far, s_far = _solve(monkeypatch, True)
    assert s_ref["far_piqp_points"] == 0 and s_far["far_piqp_points"] == 2
    assert s_far["piqp_relaxed_solves"] == s_ref["piqp_relaxed_solves"] == 2 and s_far["piqp_tight_again"] == 0
    assert s_far["piqp_iterations"] < s_ref["piqp_iterations"]
    assert s_far["kkt_ldl"] == s_ref["kkt_ldl"] - 2
    assert far.iterations == ref.iterations and far.notes[-1] == ref.notes[-1]
    assert far.energy.joule_J == pytest.approx(ref.energy.joule_J, rel=1e-12)
    np.testing.assert_allclose(far.w, ref.w, rtol=0, atol=1e-10)


def test_a_point_at_the_loose_tolerance_that_is_not_far_is_solved_again_as_without_it(monkeypatch):
    """Where PIQP's point at PIQP_EPS_FAR is not a far step (here every step: FAR_STEP = 1e9), the same solver
    solves again at PIQP_EPS and the subproblem goes on as without SMALL_N_FAR: PIQP's points the same to
    the bit (PIQP starts every solve afresh), and so the SQP's.  Seen failing with the second solve left
    at PIQP_EPS_FAR, and with it made after an update of the same data (PIQP rescales its stored
    matrices: 1e-15 off) — the KKT steps from their sets were still the same floats."""
    points = []
    real = banded_sqp.BandedSQP._piqp_point

    def recorded(self, *a, **k):  # type: ignore[no-untyped-def]
        res, status, same = real(self, *a, **k)
        points.append(res.x.copy())
        return res, status, same

    monkeypatch.setattr(banded_sqp.BandedSQP, "_piqp_point", recorded)
    ref, s_ref = _solve(monkeypatch, False, FAR_STEP=1e9)
    ref_points, points[:] = list(points), []
    again, s_again = _solve(monkeypatch, True, FAR_STEP=1e9)
    assert s_again["piqp_tight_again"] == 1 and s_ref["piqp_tight_again"] == 0  # (the first subproblem's)
    assert s_again["piqp_iterations"] > s_ref["piqp_iterations"]  # (the loose try's counted)
    assert len(points) == len(ref_points) >= 2
    assert all(np.array_equal(x, y) for x, y in zip(points, ref_points))
    assert np.array_equal(again.w, ref.w) and again.energy.joule_J == ref.energy.joule_J


def test_only_a_cold_starts_first_subproblem_tries_the_loose_tolerance_without_a_warm_start(monkeypatch):
    """A start at the optimum (the converged swing's W, solved again: a warm start) is not a cold one: its
    first subproblem asks PIQP at PIQP_EPS only where it has no warm set (no loose try wasted), and its
    steps are the exact steps' — the same floats as without SMALL_N_FAR.  Seen failing with every
    first subproblem expected far (one PIQP solve asked again)."""
    cold, _ = _solve(monkeypatch, True)
    W0 = cold.w  # (the first step at round-off: not a far one)
    ref, s_ref = _solve(monkeypatch, False, W0=W0)
    warm, s_warm = _solve(monkeypatch, True, W0=W0)
    assert s_warm["piqp_tight_again"] == 0 and s_warm["far_piqp_points"] == 0
    assert s_warm["piqp_relaxed_solves"] == s_ref["piqp_relaxed_solves"] >= 1
    assert np.array_equal(warm.w, ref.w)
