"""The banded SQP's KKT solves by QDLDL on one fixed pattern (optimise.sparse_lu.QuasiDefiniteKKT)
against SuperLU's factorisation of each active set's own KKT matrix (the independent reference)."""

from __future__ import annotations

import numpy as np
import pytest
from optimiser_swing import cold_start, first_subproblem, sqp_with_switch, swing_problem

from kamambare.mechanics.loads import SwingLoad


def _system(sqp, data, active):  # type: ignore[no-untyped-def]
    _, _, beq, _, h_l, h_u, x_l, x_u = data
    ag, ax = active
    ax = ax.copy()
    ax[sqp.x_fixed] = 0
    ig, ix = np.flatnonzero(ag), np.flatnonzero(ax)
    e = np.concatenate([beq, np.where(ag[ig] > 0, h_u[ig], h_l[ig]), np.where(ax[ix] > 0, x_u[ix], x_l[ix])])
    return ag, ax, ig, ix, e


def test_qdldl_solve_of_an_active_set_equals_superlus_factorisation():
    """On PIQP's active set of the swing's first subproblem (N = 200) and on a second one with
    rows added and released: the QDLDL solve (fixed pattern, the inactive rows decoupled, −δ on
    the multipliers' diagonal), refined against the true system, equals SuperLU's solve of that
    active set's own KKT matrix to 1e-9 relative, steps and multipliers; unrefined with a
    regularisation 1e8 times larger it does not (the check can fail: δ is not negligible)."""
    from kamambare.optimise import banded_sqp

    sqp, data, active = first_subproblem(N=200)
    ag, ax, ig, ix, e = _system(sqp, data, active)
    held = np.flatnonzero(ax)
    free = np.setdiff1d(sqp.col[:, :, 1].reshape(-1), np.concatenate([held, sqp.x_fixed]))
    ax2 = ax.copy()
    ax2[held[::max(len(held) // 3, 1)][:3]] = 0
    ax2[free[:2]] = np.where(data[7][free[:2]] < 1e29, 1, -1)
    first = sqp._ldl  # (built by the SQP's own first solve of this subproblem's pattern)
    n0 = first.factorisations if first is not None else 0
    for a_g, a_x in ((ag, ax), (ag, ax2)):
        _, _, ig, ix, e = _system(sqp, data, (a_g, a_x))
        ref = sqp._kkt_solve(data, ig, ix, a_g, a_x, e, fresh=True)  # SuperLU
        assert ref is not None and sqp._kkt_kind == "fresh"
        sol = sqp._ldl_solve(data, ig, ix, e)
        assert sol is not None and sqp._kkt_kind == "ldl"
        sol = sqp._refine(data, sol, ig, ix, e, banded_sqp.LDL_REFINE_STEPS)
        assert sqp._kkt_residual_ok(data, sol, ig, ix, a_g, a_x)
        assert np.abs(sol - ref).max() <= 1e-9 * (1.0 + np.abs(ref).max())
    # the same pattern served both active sets (and the SQP's own solves): one symbolic analysis
    assert sqp._ldl is not None and (first is None or sqp._ldl is first) and sqp._ldl.factorisations == n0 + 2
    # a regularisation that is not small, unrefined: visibly another solution
    sqp._ldl = None
    old = banded_sqp.LDL_DELTA
    banded_sqp.LDL_DELTA = 1e-3
    try:
        rough = sqp._ldl_solve(data, ig, ix, e)
    finally:
        banded_sqp.LDL_DELTA = old
    assert rough is not None and np.abs(rough - ref).max() > 1e-6 * (1.0 + np.abs(ref).max())


def _sqp_with_and_without(monkeypatch, switch: str, problem):  # type: ignore[no-untyped-def]
    """The leg-2 swing's banded SQP with the module switch ``switch`` on, then off: for each,
    (Joule loss, iterations, sqp_stats), each run asserted converged."""
    from kamambare.optimise import banded_sqp
    from kamambare.optimise.banded_sqp import solve_coupled_banded

    runs = []
    for on in (True, False):
        monkeypatch.setattr(banded_sqp, switch, on)
        sol = solve_coupled_banded(problem, SwingLoad(2))
        assert sol.converged
        runs.append((sol.energy.joule_J, sol.iterations, sol.fixed_point_info["sqp_stats"]))
    return runs


def test_sqp_by_qdldl_takes_superlus_steps_to_the_same_optimum(monkeypatch):
    """The whole swing SQP (N = 200) with the KKT solves by QDLDL and by SuperLU (KKT_LDL off):
    the same iterations, repairs and loss (1e-12 relative); the QDLDL run factorises no KKT
    matrix by SuperLU, every solve trusted."""
    (e1, k1, s1), (e0, k0, s0) = _sqp_with_and_without(monkeypatch, "KKT_LDL", swing_problem(J_m=5e-6, N=200))
    assert k1 == k0 and s1["repairs"] == s0["repairs"] and e1 == pytest.approx(e0, rel=1e-12)
    assert s1["kkt_ldl"] > 0 and s1["kkt_ldl_rejected"] == 0 and s1["kkt_factorisations"] == 0
    assert s0["kkt_ldl"] == 0 and s0["kkt_factorisations"] > 0


@pytest.mark.parametrize("fault", ["refused", "wrong"])
def test_an_untrusted_qdldl_solve_falls_back_to_superlu(monkeypatch, fault):
    """QDLDL refusing a factorisation, or returning a wrong solution (a stale or broken factor:
    QDLDL's update does not raise on a zero pivot), is caught: the solve goes to SuperLU (counted
    as rejected) and the SQP reaches the same optimum (1e-12) as with SuperLU alone."""
    from kamambare.optimise import banded_sqp, sparse_lu
    from kamambare.optimise.banded_sqp import solve_coupled_banded

    p, load = swing_problem(J_m=5e-6, N=100), SwingLoad(2)
    monkeypatch.setattr(banded_sqp, "KKT_LDL", False)
    ref = solve_coupled_banded(p, load)
    monkeypatch.setattr(banded_sqp, "KKT_LDL", True)
    if fault == "refused":
        monkeypatch.setattr(sparse_lu.QuasiDefiniteKKT, "factor", lambda self, *a: False)
    else:
        real = sparse_lu.QuasiDefiniteKKT.solve
        monkeypatch.setattr(sparse_lu.QuasiDefiniteKKT, "solve", lambda self, rhs: 1.01 * real(self, rhs) + 1e-3)
    got = solve_coupled_banded(p, load)
    st = got.fixed_point_info["sqp_stats"]
    assert got.converged and st["kkt_ldl_rejected"] > 0 and st["kkt_factorisations"] > 0 and st["kkt_ldl"] == 0
    assert got.energy.joule_J == pytest.approx(ref.energy.joule_J, rel=1e-12)


@pytest.mark.parametrize("I_max", [2.8, 0.3])
def test_the_held_multipliers_kkt_test_stops_one_subproblem_earlier_at_the_same_point(monkeypatch, I_max):
    """The swing (N = 200; I_max = 0.3 A holds 11 current rows at the optimum, so that G's
    multipliers count too, not only the window's): with the new iterate tested by the last exact subproblem's
    multipliers (HELD_KKT_TEST) the SQP ends one iteration earlier at the very same iterate as
    without (its W bit for bit), by that test; the test's error at that optimum is ≤ 1e-6, and
    at the start (the T = 0 QPs' point) with the same multipliers it is > 1e-3 (the test can
    fail: it is not a step-length test)."""
    from kamambare.optimise import banded_sqp
    from kamambare.optimise.banded_sqp import BandedSQP

    p, load = swing_problem(J_m=5e-6, N=200, I_max=I_max), SwingLoad(2)
    st, W0, th, dth = start = cold_start(p)
    runs = {}
    for on, (sqp, s, history, converged, reason) in sqp_with_switch(monkeypatch, "HELD_KKT_TEST", p, load,
                                                                      start).items():
        assert converged
        runs[on] = (sqp, s, len(history), reason)
    (_, s1, k1, why1), (_, s0, k0, why0) = runs[True], runs[False]
    assert "last subproblem's multipliers" in why1 and "last subproblem's multipliers" not in why0
    assert k1 == k0 - 1 and np.array_equal(s1.W, s0.W) and np.array_equal(s1.TH, s0.TH)
    # the error itself: small at the optimum with its multipliers, large at the start with them
    seen = {}
    real = BandedSQP.kkt_error_held

    def spy(self, rows, mg, mx):  # type: ignore[no-untyped-def]
        seen["held"] = (mg, mx)
        return real(self, rows, mg, mx)

    monkeypatch.setattr(BandedSQP, "kkt_error_held", spy)
    monkeypatch.setattr(banded_sqp, "HELD_KKT_TEST", True)
    sqp = BandedSQP(p, load, st)
    s, _, _, _ = sqp.solve(W0, th[1:], dth[1:])
    mg, mx = seen["held"]
    assert (np.count_nonzero(mg) > 0) == (I_max < 1.0)  # (the current rows held, or not)

    def error_at(state):  # type: ignore[no-untyped-def]
        Jl = sqp.local_jacobian(state)
        return real(sqp, sqp.qp_data(state, Jl, None), mg, mx)

    assert error_at(s) <= banded_sqp.KKT_TOL
    assert error_at(sqp.evaluate(W0, th[1:], dth[1:])) > 1e-3


@pytest.mark.parametrize("I_max", [2.8, 0.3])
def test_piqp_without_gs_rows_is_taken_only_where_its_point_meets_them(monkeypatch, I_max):
    """PIQP first on the subproblem without G's rows (RELAXED_PIQP): on the swing (N = 200) whose
    optimum holds no current row (I_max 2.8 A) its point meets every row and is taken for every
    PIQP call; with I_max = 0.3 A (current rows held) it violates them at least once and PIQP
    solves the whole QP there.  Either way the SQP takes the same iterations to the same optimum
    (1e-12) as with PIQP on the whole QP alone."""
    (e1, k1, s1), (e0, k0, s0) = _sqp_with_and_without(monkeypatch, "RELAXED_PIQP",
                                                       swing_problem(J_m=5e-6, N=200, I_max=I_max))
    assert e1 == pytest.approx(e0, rel=1e-12) and k1 == k0
    assert s0["piqp_relaxed_solves"] == 0 and s0["piqp_solves"] > 0
    assert s1["piqp_relaxed_solves"] > 0
    if I_max > 1.0:
        assert s1["piqp_relaxed_used"] == s1["piqp_relaxed_solves"] and s1["piqp_solves"] == 0
    else:
        assert s1["piqp_relaxed_used"] < s1["piqp_relaxed_solves"] and s1["piqp_solves"] > 0


def test_qdldl_matrix_kept_between_active_sets_equals_a_fresh_one():
    """QuasiDefiniteKKT keeps its matrix between factorisations and rewrites P's and G's entries
    only when their arrays change, G's rows only where their activity changed: along a sequence
    of active sets (G's current and voltage rows held and released, bounds too, then a new P
    and a new G), its matrix equals, entry for entry, the matrix a fresh object builds for that
    active set, and so do the solves.  (Missing a changed row — e.g. writing the new rows only
    where they became active — leaves a released row's coupling in the matrix: the check fails.)"""
    from kamambare.optimise import banded_sqp
    from kamambare.optimise.sparse_lu import QuasiDefiniteKKT

    sqp, data, _ = first_subproblem(N=60)
    P, G = data[0], data[3]
    scale = float(np.abs(P.diagonal()).max())

    def fresh():  # type: ignore[no-untyped-def]
        return QuasiDefiniteKKT(sqp.B_pattern.row, sqp.B_pattern.col, sqp.Aeq, G.indptr.copy(), G.indices.copy(),
                                G.shape[0], sqp._bound_cols, banded_sqp.LDL_DELTA * scale)

    kept = fresh()
    rng = np.random.default_rng(3)
    m_g, n_b = G.shape[0], sqp._bound_cols.size
    act_g, act_b = np.zeros(m_g, bool), np.zeros(n_b, bool)
    rhs = rng.standard_normal(kept.size)
    p_data, g_data = P.data, G.data
    for k in range(6):
        act_g, act_b = act_g.copy(), act_b.copy()
        held_g, held_b = np.flatnonzero(act_g), np.flatnonzero(act_b)
        act_g[held_g[::2]], act_b[held_b[::2]] = False, False  # released
        act_g[rng.choice(m_g, 5, replace=False)] = True  # held
        act_b[rng.choice(n_b, 3, replace=False)] = True
        assert k == 0 or held_g.size >= 2
        if k == 4:  # a new subproblem: other arrays (and values) for P and G
            p_data, g_data = 1.1 * P.data, 0.9 * G.data
        ref = fresh()
        assert kept.factor(p_data, g_data, act_g, act_b) and ref.factor(p_data, g_data, act_g, act_b)
        assert np.array_equal(kept._K.data, ref._K.data), k
        assert np.array_equal(kept.solve(rhs), ref.solve(rhs))
    assert act_g.any() and kept.factorisations == 6


def test_the_refined_residual_decides_the_round_off_test_as_a_recomputed_one():
    """The round-off test of a refined solve uses the residual the refinement left
    (BandedSQP._refined) instead of new sparse products: on an exact and on a perturbed solve
    (1e-6: not at round-off) it gives the recomputed residual's answer, True and False."""
    sqp, data, active = first_subproblem(N=200)
    ag, ax, ig, ix, e = _system(sqp, data, active)
    from kamambare.optimise import banded_sqp

    sol = sqp._refine(data, sqp._ldl_solve(data, ig, ix, e), ig, ix, e, banded_sqp.LDL_REFINE_STEPS,
                      banded_sqp.LDL_REFINE_TOL)
    for noise, expected in ((0.0, True), (1e-6, False)):
        x = sol + noise * np.random.default_rng(1).standard_normal(sol.size)
        x = sqp._refine(data, x, ig, ix, e, steps=0)  # no step: the residual of x itself kept
        assert sqp._refined[0] is x
        kept = sqp._kkt_residual_ok(data, x, ig, ix, ag, ax)
        sqp._refined = None
        assert kept == sqp._kkt_residual_ok(data, x, ig, ix, ag, ax) == expected
    # another solution than the refined one is tested by its own residual, not the one kept
    sqp._refine(data, sol, ig, ix, e, steps=0)
    assert sqp._refined[0] is sol and not sqp._kkt_residual_ok(data, x, ig, ix, ag, ax)


def test_a_warm_active_set_closing_in_is_repaired_past_warm_steps(monkeypatch):
    """The swing at N = 100 (J_m = 5e-6): the third subproblem's warm set (the second step's
    active set) changes by 6, then 4 rows, then is exact: repaired past WARM_STEPS it is the step
    (2 PIQP solves in the SQP, 4 repairs), where WARM_STEPS alone gave up after 2 and called PIQP
    (3 solves, the failure case: WARM_STEPS_MAX = WARM_STEPS); the same iterates (the very same
    floats: the last KKT solve is on the same active set).  A warm set far from the subproblem's
    (the second: 44 rows at its first repair) still goes to PIQP after WARM_STEPS."""
    from kamambare.optimise import banded_sqp
    from kamambare.optimise.banded_sqp import BandedSQP

    p, load = swing_problem(J_m=5e-6, N=100), SwingLoad(2)
    st, W0, th, dth = cold_start(p)
    runs = {}
    for cap in (16, banded_sqp.WARM_STEPS):
        monkeypatch.setattr(banded_sqp, "WARM_STEPS_MAX", cap)
        sqp = BandedSQP(p, load, st)
        s, history, converged, _ = sqp.solve(W0, th[1:], dth[1:])
        assert converged
        runs[cap] = (s, len(history), sqp.stats())
    (s1, k1, st1), (s0, k0, st0) = runs[16], runs[banded_sqp.WARM_STEPS]
    assert st1["piqp_relaxed_solves"] + st1["piqp_solves"] == 2 and st1["shortcuts"] == 2
    assert st0["piqp_relaxed_solves"] + st0["piqp_solves"] == 3 and st0["shortcuts"] == 1
    assert st1["repairs"] <= st0["repairs"]  # (measured 4 and 4: the warm repairs replace PIQP's)
    assert k1 == k0 and np.array_equal(s1.W, s0.W) and s1.f == s0.f


def test_a_far_first_warm_repair_goes_to_piqp_at_once_with_the_same_steps(monkeypatch):
    """The swing at N = 100 (J_m = 5e-6): the second subproblem's first warm repair changes 44
    rows (> WARM_CHANGE_MAX × nN = 9): with WARM_FAR_STOP_MAX_N it goes to PIQP at once instead of
    after a second repair (not exact either): one warm repair and one QDLDL solve fewer, the same
    PIQP solves and the same W to the bit.  The third subproblem's warm set, closing in (6, then 4
    rows), is still repaired to exactness without PIQP (a rule that stopped at any first repair
    would call PIQP a third time: the check fails)."""
    from kamambare.optimise import banded_sqp
    from kamambare.optimise.banded_sqp import BandedSQP

    p, load = swing_problem(J_m=5e-6, N=100), SwingLoad(2)
    st, W0, th, dth = cold_start(p)
    runs, on = {}, banded_sqp.WARM_FAR_STOP_MAX_N
    for max_n in (on, 0):
        monkeypatch.setattr(banded_sqp, "WARM_FAR_STOP_MAX_N", max_n)
        sqp = BandedSQP(p, load, st)
        s, history, converged, _ = sqp.solve(W0, th[1:], dth[1:])
        assert converged
        runs[max_n] = (s, len(history), sqp.stats())
    (s1, k1, st1), (s0, k0, st0) = runs[on], runs[0]
    assert on > p.N
    assert st1["piqp_relaxed_solves"] + st1["piqp_solves"] == st0["piqp_relaxed_solves"] + st0["piqp_solves"] == 2
    assert st1["warm_repairs"] == st0["warm_repairs"] - 1 and st1["kkt_ldl"] == st0["kkt_ldl"] - 1
    assert st1["shortcuts"] == st0["shortcuts"] == 2
    assert k1 == k0 and np.array_equal(s1.W, s0.W) and s1.f == s0.f


def test_the_kkt_pattern_without_gs_rows_gives_the_same_swing(monkeypatch):
    """The swing at N = 1000 (J_m = 5e-6, ≥ LDL_WITHOUT_G_MIN_N): no current, voltage or cap row is
    ever held, so every QDLDL solve is on the pattern without G's rows (smaller: no G row nor its
    multiplier); the same SQP (iterations, repairs, exact steps) and its Joule loss to 1e-12
    relative as on the full pattern (LDL_WITHOUT_G off, the reference).  An active set that holds
    a row of G switches the stage to the full pattern, whose solve is a KKT point of that set to
    round-off (the residual test against the unregularised system: the G-free matrix has no row for
    it).  (The set here holds a current row that the swing never binds: an ill-conditioned system,
    SuperLU's and QDLDL's solutions 1e-5 apart after refinement, both at round-off.)"""
    from kamambare.optimise import banded_sqp

    p = swing_problem(J_m=5e-6, N=1000)
    runs = sqp_with_switch(monkeypatch, "LDL_WITHOUT_G", p, SwingLoad(2))
    (sqp1, s1, h1, ok1, _), (sqp0, s0, h0, ok0, _) = runs[True], runs[False]
    assert ok1 and ok0 and len(h1) == len(h0)
    st1, st0 = sqp1.stats(), sqp0.stats()
    assert (st1["repairs"], st1["exact_steps"], st1["kkt_ldl"]) == (st0["repairs"], st0["exact_steps"], st0["kkt_ldl"])
    assert sqp1._ldl is None and sqp1._ldl_free is not None and sqp0._ldl_free is None
    assert sqp1._ldl_free.size == sqp0._ldl.size - sqp0._ldl.m_g and sqp0._ldl.m_g >= 2 * sqp0.n * sqp0.N
    assert s1.f == pytest.approx(s0.f, rel=1e-12)
    # a held current row switches the stage to the full pattern
    monkeypatch.setattr(banded_sqp, "LDL_WITHOUT_G", True)
    monkeypatch.setattr(banded_sqp, "FAR_STEP", 0.0)  # (the first step by KKT solves: the pattern built)
    sqp, data, (ag, ax) = first_subproblem(N=1000)
    assert sqp._ldl_free_ok and sqp._ldl_free is not None and sqp._ldl is None  # (its first step: G-free)
    ag = ag.copy()
    ax = ax.copy()
    ax[sqp.x_fixed] = 0
    ag[333] = 1  # the current row of joint 0 at sample 333, held at its upper bound
    ig, ix = np.flatnonzero(ag), np.flatnonzero(ax)
    e = np.concatenate([data[2], np.where(ag[ig] > 0, data[5][ig], data[4][ig]), np.where(ax[ix] > 0, data[7][ix], data[6][ix])])
    sol = sqp._ldl_solve(data, ig, ix, e)
    assert sol is not None and sqp._ldl_with_g and sqp._ldl is not None and sqp._ldl.m_g == data[3].shape[0]
    sol = sqp._refine(data, sol, ig, ix, e, banded_sqp.LDL_REFINE_STEPS, banded_sqp.LDL_REFINE_TOL)
    assert sqp._kkt_residual_ok(data, sol, ig, ix, ag, ax)
    # ... and stays on it for the stage: a set without G's rows now factorised there too
    n_full, n_free = sqp._ldl.factorisations, sqp._ldl_free.factorisations
    ag[333] = 0
    e0 = np.delete(e, sqp.Aeq.shape[0] + np.flatnonzero(ig == 333))
    assert sqp._ldl_solve(data, np.flatnonzero(ag), ix, e0) is not None
    assert (sqp._ldl.factorisations, sqp._ldl_free.factorisations) == (n_full + 1, n_free)


def test_warm_repairs_that_return_to_a_set_seen_go_to_piqp_at_once():
    """A warm start's repairs that return to an active set already tried (here every repair, made
    to hand back the set it was given: A → A, the shortest cycle) would spend the whole
    WARM_STEPS_MAX budget on the same KKT solve — each changed 0 rows, so never "far": the loop
    stops at the first return and PIQP is called, as the cold repair loop does (STOP_ON_CYCLE).
    The SQP still converges, on PIQP's points, to the swing's optimum."""
    from kamambare.optimise.banded_sqp import WARM_STEPS_MAX, BandedSQP

    p, load = swing_problem(J_m=5e-6, N=100), SwingLoad(2)
    st, W0, th, dth = cold_start(p)
    ref = BandedSQP(p, load, st).solve(W0, th[1:], dth[1:])[0]
    sqp = BandedSQP(p, load, st)
    orig, calls = sqp.kkt, []

    def kkt_back_to_the_same_set(data, active, repair=False):
        out = orig(data, active, repair=repair)
        calls.append(active)
        return out if out is None or out[3] is None else (*out[:3], active)

    sqp.kkt = kkt_back_to_the_same_set
    s, history, converged, _ = sqp.solve(W0, th[1:], dth[1:])
    stats = sqp.stats()
    assert converged and stats["cycles"] >= 1
    n_qp = len(history)
    assert len(calls) <= 2 * n_qp + 2 < WARM_STEPS_MAX  # (one warm try and one after PIQP a subproblem)
    assert abs(s.f - ref.f) <= 1e-9 * abs(ref.f)


def test_kkt_norm_is_the_kkt_matrixs_infinity_norm_within_its_bound_entries():
    """BandedSQP._kkt_norm (the denominator of the refinement's backward-error stop) against the
    explicit KKT matrix's ‖K‖∞ (kkt_matrix, absolute row sums): equal to round-off (1e-14
    relative), with the held bounds' unit entries in their own columns only, with and without rows
    of G held, and with P scaled by 1e-9 (no unit added to every column, no floor at 1: seen
    failing before that fix, the norm 1 above the exact one); with a row of G held its entries
    count (the norm without them fails: checked)."""
    sqp, data, (ag, ax) = first_subproblem(N=200)
    P, G = data[0], data[3]
    Gr = G.tocsr()
    for scale in (1.0, 1e-9):
        d_s = (scale * P, *data[1:])
        for held_g in ((), (33, 250), range(2 * sqp.n * sqp.N)):  # (none; two; every current and voltage row)
            a_g = ag.copy()
            a_g[list(held_g)] = 1
            _, _, ig, ix, _ = _system(sqp, data, (a_g, ax))
            exact = float(abs(sqp.kkt_matrix(d_s[0], Gr, ig, ix)).sum(axis=1).max())
            assert sqp._kkt_norm(d_s, ig, ix) == pytest.approx(exact, rel=1e-14, abs=0)
    no_g = sqp._kkt_norm(data, np.zeros(0, int), ix)
    assert no_g < float(abs(sqp.kkt_matrix(P, Gr, ig, ix)).sum(axis=1).max())  # (G's held rows make the norm)


def test_refinement_stopped_at_round_off_backward_error_gives_the_same_swing(monkeypatch):
    """The swing at N = 2000 (J_m = 5e-6, where the stop applies): the QDLDL solves' refinement
    stopped where it stalls at a normwise backward error of ε (LDL_REFINE_BACKWARD, LDL_REFINE_STALL)
    takes fewer steps and gives the same SQP (iterations, repairs, exact steps) and Joule loss to
    1e-12 relative as the full refinement (off, the reference).  One stopped solve (the first
    subproblem's, on PIQP's active set: ill-conditioned, SuperLU's and QDLDL's multipliers 7e-3 apart)
    checked against the explicit KKT matrix: backward error ≤ ε, as near SuperLU's solution as the
    full refinement (within 2×), trusted.  A stop far from round-off (backward error 1e-4, no stall
    asked) is refused by the round-off test (the check can fail)."""
    from kamambare.optimise import banded_sqp
    from kamambare.optimise.banded_sqp import BandedSQP

    p = swing_problem(J_m=5e-6, N=2000)
    st, W0, th, dth = cold_start(p)
    runs = {}
    for eta in (float(np.finfo(float).eps), 0.0):
        monkeypatch.setattr(banded_sqp, "LDL_REFINE_BACKWARD", eta)
        sqp = BandedSQP(p, SwingLoad(2), st)
        runs[eta > 0] = (sqp, *sqp.solve(W0, th[1:], dth[1:]))
    (sqp1, s1, h1, ok1, _), (sqp0, s0, h0, ok0, _) = runs[True], runs[False]
    assert ok1 and ok0 and len(h1) == len(h0)
    st1, st0 = sqp1.stats(), sqp0.stats()
    assert (st1["repairs"], st1["exact_steps"], st1["kkt_ldl"]) == (st0["repairs"], st0["exact_steps"], st0["kkt_ldl"])
    assert st1["kkt_refine_backward_stops"] > 0 and st0["kkt_refine_backward_stops"] == 0
    assert st1["kkt_refinements"] < st0["kkt_refinements"]
    assert s1.f == pytest.approx(s0.f, rel=1e-12)
    # one solve, checked independently
    monkeypatch.setattr(banded_sqp, "LDL_REFINE_BACKWARD", float(np.finfo(float).eps))
    sqp, data, active = first_subproblem(N=2000)
    ag, ax, ig, ix, e = _system(sqp, data, active)
    rhs = np.concatenate([-data[1], e])
    K = sqp.kkt_matrix(data[0], data[3].tocsr(), ig, ix)
    k_inf = float(abs(K).sum(axis=1).max())
    lu = sqp._refine(data, sqp._kkt_solve(data, ig, ix, ag, ax, e, fresh=True), ig, ix, e, 3)  # SuperLU
    raw = sqp._ldl_solve(data, ig, ix, e)
    full = sqp._refine(data, raw.copy(), ig, ix, e, banded_sqp.LDL_REFINE_STEPS, banded_sqp.LDL_REFINE_TOL)
    n0, r0 = sqp.kkt_refine_backward_stops, sqp.kkt_refinements
    sol = sqp._refine(data, raw.copy(), ig, ix, e, banded_sqp.LDL_REFINE_STEPS, banded_sqp.LDL_REFINE_TOL,
                      backward=True)
    assert sqp.kkt_refine_backward_stops == n0 + 1 and sqp.kkt_refinements - r0 < banded_sqp.LDL_REFINE_STEPS
    assert sqp._kkt_residual_ok(data, sol, ig, ix, ag, ax)
    eta = np.abs(rhs - K @ sol).max() / (k_inf * np.abs(sol).max() + np.abs(rhs).max())
    assert eta <= np.finfo(float).eps
    nz = sqp.nz
    for part in (slice(0, nz), slice(nz, None)):  # (the step, the multipliers)
        assert np.abs(sol[part] - lu[part]).max() <= 2.0 * np.abs(full[part] - lu[part]).max()
    monkeypatch.setattr(banded_sqp, "LDL_REFINE_BACKWARD", 1e-4)
    monkeypatch.setattr(banded_sqp, "LDL_REFINE_STALL", 0.0)
    rough = sqp._refine(data, raw.copy(), ig, ix, e, banded_sqp.LDL_REFINE_STEPS, banded_sqp.LDL_REFINE_TOL,
                        backward=True)
    assert not sqp._kkt_residual_ok(data, rough, ig, ix, ag, ax)


def test_a_long_step_takes_piqps_point_the_subproblems_solution_and_the_same_swing(monkeypatch):
    """FAR_STEP: the swing at N = 1000 (where it applies), whose first two subproblems are steps of
    0.69 and 0.2 A / rad, takes PIQP's point there instead of the KKT solves and repairs.  That point is the subproblem's solution: feasible to 1e-9, stationary with PIQP's
    multipliers to 1e-7 relative (the equalities' λ by least squares), and the exact KKT point
    (repaired to exactness from PIQP's set, the reference) within 1e-7 — and the SQP is the same as
    with FAR_STEP off (iterations; its step sizes to 1e-7; the Joule loss to 1e-12 relative) with
    fewer repairs.  Checked to fail: a step 1e-3 off is not stationary."""
    from optimiser_swing import repair_until_exact

    from kamambare.optimise import banded_sqp
    from kamambare.optimise.banded_sqp import BandedSQP, piqp_active_set
    from kamambare.optimise.sparse_lu import matvec, rmatvec

    p = swing_problem(J_m=5e-6, N=1000)
    st, W0, th, dth = cold_start(p)
    taken, real = [], BandedSQP.subproblem

    def spy(self, data, data_piqp, fallback=None, *same_qp):  # type: ignore[no-untyped-def]
        n0 = self.far_piqp_points
        out = real(self, data, data_piqp, fallback, *same_qp)
        if self.far_piqp_points > n0:
            taken.append((self, data, out))
        return out

    runs = {}
    for far in (banded_sqp.FAR_STEP, 0.0):
        monkeypatch.setattr(banded_sqp, "FAR_STEP", far)
        monkeypatch.setattr(BandedSQP, "subproblem", spy)
        sqp = BandedSQP(p, SwingLoad(2), st)
        runs[far > 0] = (sqp, *sqp.solve(W0, th[1:], dth[1:]))
    (sqp1, s1, h1, ok1, _), (sqp0, s0, h0, ok0, _) = runs[True], runs[False]
    assert ok1 and ok0 and len(h1) == len(h0)
    assert np.allclose(h1, h0, rtol=1e-7, atol=0)
    assert s1.f == pytest.approx(s0.f, rel=1e-12)
    st1, st0 = sqp1.stats(), sqp0.stats()
    assert st1["far_piqp_points"] == len(taken) >= 1 and st0["far_piqp_points"] == 0
    assert st1["repairs"] < st0["repairs"] and st1["exact_steps"] >= 1  # (the last steps exact)

    def stationarity(sqp, data, d, mg, mx):  # type: ignore[no-untyped-def]
        P, q, G = data[0], data[1], data[3]
        r = matvec(P, d) + q + rmatvec(G, mg) + mx
        from scipy.sparse.linalg import spsolve

        lam = spsolve((sqp.Aeq @ sqp.Aeq.T).tocsc(), -(sqp.Aeq @ r))  # (least squares: the normal equations)
        return float(np.abs(r + rmatvec(sqp.Aeq, lam)).max()) / (1.0 + float(np.abs(q).max()))

    sqp, data, (d, mg, mx, status, exact) = taken[0]
    _, _, beq, G, h_l, h_u, x_l, x_u = data
    assert status == "SOLVED" and not exact and sqp._step_size(data, d) >= banded_sqp.FAR_STEP
    gv = matvec(G, d)
    assert np.abs(matvec(sqp.Aeq, d) - beq).max() <= 1e-9
    assert (gv <= h_u + 1e-9).all() and (gv >= h_l - 1e-9).all() and (d <= x_u + 1e-9).all() and (d >= x_l - 1e-9).all()
    assert stationarity(sqp, data, d, mg, mx) <= 1e-7
    res, _ = sqp.piqp_relaxed(sqp.augmented(data, 0.0))
    (d_ex, *_), _ = repair_until_exact(sqp, data, piqp_active_set(res, data))
    assert np.abs(d - d_ex).max() <= 1e-7 * (1.0 + np.abs(d_ex).max())
    # (the check can fail: a step 1e-3 off in every entry is not stationary)
    assert stationarity(sqp, data, d + 1e-3 * np.sign(d), mg, mx) > 1e-5
