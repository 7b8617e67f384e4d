"""The banded formulation (states as variables) against the condensed reference, and its own checks."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from optimiser_swing import (
    cold_start,
    first_subproblem,
    repair_until_exact,
    sqp_with_switch,
    swing_problem,
)

from kamambare.errors import InputError
from kamambare.mechanics.loads import SwingLoad
from kamambare.optimise import banded
from kamambare.optimise.banded import build_banded_stage, check_memory, estimated_bytes
from kamambare.optimise.certificate import BandedMapJacobian, map_jacobian
from kamambare.optimise.qp import build_stage_qps


def cases():
    return [(1e-3, 12.0), (5e-6, 12.0), (5e-6, 4.0)]


@pytest.mark.parametrize("J_m,V_max", cases())
def test_banded_qp_has_the_condensed_optimum(J_m, V_max):
    """Same QP in two formulations: the same w to 1e-9 A and the same loss to 1e-10, with
    inequalities active (the low V_max and J_m make the voltage and window rows bind)."""
    N = 80
    p = replace(swing_problem(J_m=J_m, N=N), V_max=V_max)
    mats, qps = build_stage_qps(p)
    st = build_banded_stage(p)
    rng = np.random.default_rng(3)
    active = 0
    for _ in range(4):
        T = rng.normal(scale=0.4, size=(N, 3))
        for b in range(3):
            try:
                ref = qps[b].solve(T[:, b])
            except Exception as e:  # both must refuse the same problems
                with pytest.raises(type(e)):
                    st.qps[b].solve(T[:, b])
                continue
            new = st.qps[b].solve(T[:, b])
            c = mats[b].c_of(T[:, b])
            np.testing.assert_allclose(new.w, ref.w, atol=1e-9)
            e_ref, e_new = ((ref.w + c) ** 2).sum(), ((new.w + c) ** 2).sum()
            assert abs(e_new / e_ref - 1) <= 1e-10
            # the states are the ZOH recursion of w (checked against the dense maps)
            np.testing.assert_allclose(new.theta, mats[b].Sth @ new.w + mats[b].sth, atol=1e-11)
            active += sum(int(np.abs(a).sum()) for a in new.active)
    if V_max < 12.0:
        assert active > 0, "this case is meant to have inequalities active"


def test_the_active_set_shortcut_is_the_same_optimum_as_a_fresh_solve():
    """A re-solve that starts from the last active set (one KKT solve, verified) equals PIQP
    from scratch; a wrong active set is rejected (the verification can fail)."""
    N = 60
    p = replace(swing_problem(J_m=5e-6, N=N), V_max=5.0)
    st = build_banded_stage(p)
    rng = np.random.default_rng(1)
    T1, T2 = rng.normal(scale=0.3, size=(2, N))
    qp = st.qps[2]
    qp.solve(T1)
    warm = qp.solve(T2)
    fresh = build_banded_stage(p).qps[2].solve(T2)
    np.testing.assert_allclose(warm.w, fresh.w, atol=1e-10)
    # every window and current row held at its upper bound is not a KKT point: refused
    c = qp.c_of(T2)
    wrong = (np.zeros(N, np.int8), np.ones(N, np.int8), np.zeros(N, np.int8))
    assert qp.kkt_point(c, wrong) is None


def test_banded_map_jacobian_equals_the_dense_one():
    """The certificate's 𝔍_f as an operator (KKT factors of the banded QPs) against the dense
    condensed one, column by column."""
    N = 30
    p = swing_problem(J_m=1e-3, N=N)
    load = SwingLoad(2)
    T = np.random.default_rng(0).normal(scale=0.2, size=(N, 3))
    mats, qps = build_stage_qps(p)
    J_ref = map_jacobian(mats, [qp.solve(T[:, b]) for b, qp in enumerate(qps)], T, load)
    st = build_banded_stage(p)
    Jop = BandedMapJacobian(st, st.solve_all(T), load)
    J = Jop.dense()
    assert np.abs(J - J_ref).max() <= 1e-8 * np.abs(J_ref).max()
    fro, exact = Jop.frobenius()
    assert exact and fro == pytest.approx(np.linalg.norm(J_ref, "fro"), rel=1e-10)


def test_hutchinson_estimate_of_alpha_is_close(monkeypatch):
    """Above FROBENIUS_EXACT_MAX columns α is estimated: within 25 % of the exact value here
    (64 Rademacher probes; the estimator's relative spread is ≈ √(2/64) of ‖𝔍‖²_F)."""
    from kamambare.optimise import certificate

    N = 40
    p = swing_problem(J_m=1e-3, N=N)
    st = build_banded_stage(p)
    T = np.zeros((N, 3))
    Jop = BandedMapJacobian(st, st.solve_all(T), SwingLoad(2))
    exact, _ = Jop.frobenius()
    monkeypatch.setattr(certificate, "FROBENIUS_EXACT_MAX", 0)
    est, is_exact = Jop.frobenius()
    assert not is_exact and est == pytest.approx(exact, rel=0.25) and est != exact


def test_memory_estimate_refuses_a_stage_too_large_with_its_size():
    p = swing_problem(N=100)
    need = estimated_bytes(10**9, 3)
    with pytest.raises(InputError) as e:
        check_memory(replace(p, N=10**9), available=need - 1)
    msg = str(e.value)
    assert e.value.context["key"] == "optimizer.N" and "GiB" in msg and f"{need:,} B" in msg
    check_memory(replace(p, N=10**9), available=need)  # at the estimate it is let through
    # the estimate is linear in N (the banded solve's footprint)
    assert estimated_bytes(2000, 3) == 2 * estimated_bytes(1000, 3)


def test_block_secant_update_meets_the_secant_equation_per_sample():
    """The per-sample structured update: S⁺ s = y♯ in each block where yᵀs > 0 (DGW's condition);
    a block with yᵀs ≤ 0 is left as it was."""
    from kamambare.optimise.banded_sqp import _secant_update_blocks

    rng = np.random.default_rng(4)
    Ns, n = 7, 2
    S = np.zeros((Ns, 3 * n, 3 * n))
    step = rng.normal(size=(Ns, 3 * n))
    Jl_last = rng.normal(size=(Ns, n, 3 * n))
    Jl = Jl_last + 0.1 * rng.normal(size=(Ns, n, 3 * n))
    w = rng.normal(size=(Ns, n))
    di = np.einsum("jai,ji->ja", Jl_last, step)  # consistent with the step: yᵀs = ... + 2|J s|² > 0
    out = _secant_update_blocks(S, step, Jl, Jl_last, w, di)
    ys_ = np.einsum("jai,ja->ji", Jl - Jl_last, w)
    y = ys_ + 2 * np.einsum("jai,ja->ji", Jl_last, di)
    ok = (y * step).sum(axis=1) > 0
    assert ok.any()
    res = np.einsum("jik,jk->ji", out, step) - ys_
    assert np.abs(res[ok]).max() <= 1e-10 * (1 + np.abs(ys_).max())
    np.testing.assert_allclose(out, out.transpose(0, 2, 1), atol=1e-12)
    bad = ~ok
    if bad.any():
        assert np.all(out[bad] == 0)


def test_block_secant_update_skips_near_orthogonal_pairs(monkeypatch):
    """SECANT_MIN_COS: a block whose (s, y) are near orthogonal (cos 4e-5, as the update of stage I's
    warm N plan that grew a block to 3.8e9) is updated at main's 1e-14 — its norm ≈ |y| / (|s| cos),
    the blow-up — and kept at 1e-4, while a well-posed pair (cos 0.3) is updated at both.  Fails when
    the threshold is not the module's constant, or the update no longer divides by yᵀs."""
    import kamambare.optimise.banded_sqp as bsqp

    s = np.array([[1e-3, 0.0, 0.0], [1e-3, 0.0, 0.0]])
    cos = np.array([4e-5, 0.3])
    y = np.stack([np.array([c, np.sqrt(1 - c * c), 0.0]) * 0.19 for c in cos])
    S = np.zeros((2, 3, 3))
    Jl_last = np.zeros((2, 1, 3))  # (then y = y♯ = (Jl − Jl_last)ᵀ w with w = 1)
    Jl = y[:, None, :]
    w, di = np.ones((2, 1)), np.zeros((2, 1))
    loose = bsqp._secant_update_blocks(S, s, Jl, Jl_last, w, di)
    assert bsqp.SECANT_MIN_COS == 1e-14
    assert np.abs(loose[0]).max() > 0.1 * 0.19 / (1e-3 * 4e-5)  # ≈ 4.7e6: the near-orthogonal blow-up
    monkeypatch.setattr(bsqp, "SECANT_MIN_COS", 1e-4)
    tight = bsqp._secant_update_blocks(S, s, Jl, Jl_last, w, di)
    assert np.all(tight[0] == 0)  # kept
    np.testing.assert_array_equal(tight[1], loose[1])  # the well-posed pair's update unchanged
    np.testing.assert_allclose(tight[1] @ s[1], y[1], rtol=1e-10)  # S⁺ s = y♯


def test_single_thread_blas_sets_one_thread():
    from threadpoolctl import threadpool_info

    from kamambare.optimise.threads import single_thread_blas

    with single_thread_blas():
        inside = [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]
    assert inside and all(k == 1 for k in inside)


def test_no_dense_n_by_n_matrix_in_a_banded_stage(monkeypatch):
    """The banded solve builds no motor maps (F, G: N × N) and allocates nothing quadratic:
    forbid build_motor_maps and every numpy array of ≥ N² elements while a stage is solved
    (the exact α works on blocks of 64 columns: O(N) each)."""
    from kamambare.mechanics import motor
    from kamambare.optimise.method import solve_stage

    N = 600
    p = swing_problem(J_m=5e-6, N=N)
    load = SwingLoad(2)
    monkeypatch.setattr(motor, "build_motor_maps", lambda *a, **k: pytest.fail("motor maps built"))
    import kamambare.optimise.qp as qpmod

    monkeypatch.setattr(qpmod, "build_motor_maps", lambda *a, **k: pytest.fail("motor maps built"))
    sizes = []
    orig_zeros, orig_empty, orig_eye = np.zeros, np.empty, np.eye

    def watch(fn):  # type: ignore[no-untyped-def]
        def inner(shape, *a, **k):  # type: ignore[no-untyped-def]
            out = fn(shape, *a, **k)
            sizes.append(out.size)
            return out
        return inner

    monkeypatch.setattr(np, "zeros", watch(orig_zeros))
    monkeypatch.setattr(np, "empty", watch(orig_empty))
    monkeypatch.setattr(np, "eye", lambda n, *a, **k: (sizes.append(n * n), orig_eye(n, *a, **k))[1])
    sol = solve_stage(p, load, method="auto", compare=True)
    assert sol.converged
    assert max(sizes) < N * N, max(sizes)


def test_banded_and_dense_stage_agree_on_the_swing():
    """solve_stage in both formulations: the same plan and energies (1e-9)."""
    from kamambare.optimise.method import solve_stage

    for J_m in (1e-3, 5e-6):
        p = swing_problem(J_m=J_m, N=100, cap=7.0)
        a = solve_stage(p, SwingLoad(2), compare=True, formulation="banded")
        b = solve_stage(p, SwingLoad(2), compare=True, formulation="dense")
        assert a.method == b.method
        assert a.energy.joule_J == pytest.approx(b.energy.joule_J, rel=1e-9)
        if b.coupled_energy is not None:
            assert a.coupled_energy.joule_J == pytest.approx(b.coupled_energy.joule_J, rel=1e-9)
        assert a.spectral_radius == pytest.approx(b.spectral_radius, rel=1e-6)


def test_unknown_formulation_is_refused():
    from kamambare.optimise.method import solve_stage

    with pytest.raises(InputError, match="formulation"):
        solve_stage(swing_problem(N=20), SwingLoad(2), formulation="sparse")


def test_memory_refusal_is_before_any_allocation(monkeypatch):
    """build_banded_stage refuses before it builds anything (the dynamics are not computed)."""
    monkeypatch.setattr(banded, "joint_dynamics", lambda *a: pytest.fail("built before the check"))
    monkeypatch.setattr(banded, "available_bytes", lambda: 1)
    with pytest.raises(InputError, match="optimizer.N|lower N"):
        build_banded_stage(swing_problem(N=100))


def _edge_swing(N: int = 100):  # type: ignore[no-untyped-def]
    """The swing with q2's target on its window's lower edge (as the cycle's swings have it)."""
    from kamambare.optimise.qp import JointSpec, StageProblem
    from kamambare.robot.params import MotorParams

    specs = (JointSpec("leg2_q1", 0.0, 0.3, -0.78, 0.59, 2.8),
             JointSpec("leg2_q2", 0.6, 0.3, 0.3, 1.4, 2.8, ((N // 2, 0.9),)),
             JointSpec("leg2_q3", -2.17, -2.17, -2.8, -0.5, 2.8))
    return StageProblem("II (l=2)", specs, N, 60.0, MotorParams(J_m=5e-6), 1.0 / 719.0, V_max=12.0)


@pytest.mark.parametrize("hold_fixed_bounds", [False, True])
def test_banded_sqp_steps_are_exact_where_a_target_is_on_its_window_edge(hold_fixed_bounds, monkeypatch):
    """A window bound on a sample an equality fixes is never held: with it held (the check's
    failure case) the KKT matrix is singular at every step and no step is exact (PIQP's points
    only: since PIQP is given the true subproblem they still converge, in 6 iterations, where its
    convexified points took more than 8); either way the optimum is the dense reference's (1e-9).
    (The failure case by SuperLU, which refuses the singular matrix: QDLDL's regularised solve of
    the consistent singular system, refined to round-off, is a KKT point all the same.)  SMALL_N_FAR
    off: its far steps are PIQP's points by design, not the KKT solves this reads."""
    from kamambare.optimise import banded_sqp
    from kamambare.optimise.banded_sqp import BandedSQP

    monkeypatch.setattr(banded_sqp, "SMALL_N_FAR", False)
    if hold_fixed_bounds:
        monkeypatch.setattr(banded_sqp, "KKT_LDL", False)
    from kamambare.optimise.coupled import _solve_coupled
    from kamambare.optimise.solution import assemble_solution

    p, load = _edge_swing(), SwingLoad(2)
    st, W0, th, dth = cold_start(p)
    sqp = BandedSQP(p, load, st)
    if hold_fixed_bounds:
        sqp.x_fixed = np.zeros(0, int)
    s, history, converged, _ = sqp.solve(W0, th[1:], dth[1:])
    assert converged
    ref = _solve_coupled(p, load, None, 1e-10, 60, None)
    sol = assemble_solution(p, st, s.W, load, iterations=len(history), residual_history=history,
                            converged=True, method="coupled-sqp")
    assert sol.energy.joule_J == pytest.approx(ref.energy.joule_J, rel=1e-9)
    if hold_fixed_bounds:
        assert sqp.exact_steps == 0
    else:
        assert sqp.exact_steps >= len(history) - 2 and len(history) <= 7


def _threshold_active_set(res, data):  # type: ignore[no-untyped-def]
    """The active set read from PIQP's point by the fixed thresholds used before (slack ≤ 1e-8 or
    multiplier > 1e-7 relative): the failure case of the identification test."""
    from kamambare.optimise.banded import INF

    _, _, _, G, h_l, h_u, x_l, x_u = data
    d, mg, mx = res.x, res.z_u - res.z_l, res.z_bu - res.z_bl
    gv = G @ d
    sc = 1e-7 * (1.0 + max(float(np.abs(mg).max()) if mg.size else 0.0, float(np.abs(mx).max())))
    up = ((h_u - gv <= 1e-8) & (h_u < INF / 2)) | (mg > sc)
    lo = (((gv - h_l <= 1e-8) & (h_l > -INF / 2)) | (mg < -sc)) & ~up
    xu = ((x_u - d <= 1e-8) & (x_u < INF / 2)) | (mx > sc)
    xl = (((d - x_l <= 1e-8) & (x_l > -INF / 2)) | (mx < -sc)) & ~xu
    return up.astype(np.int8) - lo.astype(np.int8), xu.astype(np.int8) - xl.astype(np.int8)


@pytest.mark.parametrize("rule", ["indicator", "thresholds"])
def test_banded_sqp_reads_piqps_active_set_so_that_few_repairs_make_it_exact(monkeypatch, rule):
    """At N = 1000 the swing holds ≈ 1300 window rows, their arcs ending in a zig-zag of held
    and free samples (free ones 1e-9–1e-8 rad inside).  Read from PIQP's point by z > s, the
    active set is exact after at most three primal-dual repairs: with ACTIVE_SET_STEPS = 3 all
    steps but at most one are exact KKT points (measured: 4 of 5).  Read by the fixed thresholds
    used before (the check's failure case) none is (0 of 5, PIQP's points taken instead: 15 repairs
    spent for nothing; with 8 repairs allowed still 0 of 5, 40 repairs)."""
    from kamambare.optimise import banded_sqp
    from kamambare.optimise.banded_sqp import BandedSQP

    monkeypatch.setattr(banded_sqp, "ACTIVE_SET_STEPS", 3)
    monkeypatch.setattr(banded_sqp, "FAR_STEP", 0.0)  # (every step by the KKT solves: what this reads)
    if rule == "thresholds":
        monkeypatch.setattr(banded_sqp, "piqp_active_set", _threshold_active_set)
    p, load = swing_problem(J_m=5e-6, N=1000), SwingLoad(2)
    st, W0, th, dth = cold_start(p)
    sqp = BandedSQP(p, load, st)
    _, history, converged, _ = sqp.solve(W0, th[1:], dth[1:])
    assert converged
    if rule == "indicator":
        assert sqp.exact_steps >= len(history) - 1 and len(history) <= 6
    else:
        assert sqp.exact_steps == 0


class _OutsideOnce:
    """The swing's load, but the ``bad``-th evaluation raises what a closed chain raises at a
    singular closure (call 1 is the SQP's start, call 2 its first line-search trial, α = 1)."""

    def __init__(self, bad: int = 2) -> None:
        self.inner, self.bad, self.calls = SwingLoad(2), bad, 0

    def _count(self) -> None:
        self.calls += 1
        if self.calls == self.bad:
            from kamambare.errors import SingularityError

            raise SingularityError("dependent block of the constraint Jacobian is singular (test)")

    def torques(self, *x):  # type: ignore[no-untyped-def]
        self._count()
        return self.inner.torques(*x)

    def load(self, *x):  # type: ignore[no-untyped-def]
        """(τ with its derivatives in one pass: the SQPs' start and first trials, evaluate_load)"""
        self._count()
        return self.inner.load(*x)

    def __getattr__(self, name):  # type: ignore[no-untyped-def]
        return getattr(self.inner, name)


@pytest.mark.parametrize("formulation", ["banded", "dense"])
def test_sqp_line_search_rejects_a_trial_outside_the_loads_domain(formulation):
    """A trial point where the load is not defined (a SingularityError: the turn-90 example's
    first stroke, whose SQP crept towards the singular closure) is a rejected trial, the step is
    halved, and the SQP reaches the same optimum (1e-9) as with a load defined everywhere.
    Before, the error left the SQP and failed the stage (the check fails so: the error raised)."""
    from kamambare.optimise.banded_sqp import solve_coupled_banded
    from kamambare.optimise.coupled import _solve_coupled

    p = swing_problem(J_m=5e-6, N=60)
    solve = (lambda ld: solve_coupled_banded(p, ld)) if formulation == "banded" else \
        (lambda ld: _solve_coupled(p, ld, None, 1e-10, 60, None))
    ref = solve(SwingLoad(2))
    load = _OutsideOnce()
    got = solve(load)
    assert load.calls > 2 and ref.converged and got.converged
    assert got.energy.joule_J == pytest.approx(ref.energy.joule_J, rel=1e-9)


def test_bordered_kkt_solves_give_the_fresh_factorisations_steps(monkeypatch):
    """The repairs of an active set solved by bordering the last LU (BORDER_MAX rows changed
    at most) take the same steps as fresh factorisations of every KKT matrix (BORDER_MAX = 0):
    the same iterations and optimum (1e-12), with fewer factorisations.  Both solves are checked
    against the KKT residual in the stationarity and in the rows held."""
    from kamambare.optimise import banded_sqp
    from kamambare.optimise.banded_sqp import BandedSQP

    p, load = swing_problem(J_m=5e-6, N=400), SwingLoad(2)
    st, W0, th, dth = cold_start(p)
    monkeypatch.setattr(banded_sqp, "KKT_LDL", False)  # (the SuperLU path, where bordering is used)
    runs, default = {}, banded_sqp.BORDER_MAX
    for border in (default, 0):
        monkeypatch.setattr(banded_sqp, "BORDER_MAX", border)
        sqp = BandedSQP(p, load, st)
        s, history, converged, _ = sqp.solve(W0, th[1:], dth[1:])
        assert converged
        runs[border] = (s.f, len(history), sqp.kkt_factorisations, sqp.kkt_bordered)
    (f_b, k_b, fac_b, bord_b), (f_0, k_0, fac_0, bord_0) = runs[default], runs[0]
    assert k_b == k_0 and f_b == pytest.approx(f_0, rel=1e-12)
    assert bord_0 == 0 and bord_b > 0 and fac_b < fac_0


def _system(sqp, data, active):  # type: ignore[no-untyped-def]
    _, _, beq, _, h_l, h_u, x_l, x_u = data
    ag, ax = active
    ig, ix = np.flatnonzero(ag), np.flatnonzero(ax)
    e = np.concatenate([beq, np.where(ag[ig] > 0, h_u[ig], h_l[ig]), np.where(ax[ix] > 0, x_u[ix], x_l[ix])])
    return ig, ix, e


def test_kkt_refinement_brings_a_perturbed_solve_back_to_round_off():
    """One KKT solve on PIQP's active set, its solution perturbed by 1e-6: the refinement
    (sol += K⁻¹ (rhs − K sol), the residual by sparse products) brings its residual back to
    round-off and the solution, step and multipliers, to the plain solve's (a sign error in the residual or a wrong
    operator makes the refinement diverge or stop short: the check fails)."""
    from kamambare.optimise import banded_sqp

    sqp, data, (ag, ax) = first_subproblem()
    ax = ax.copy()
    ax[sqp.x_fixed] = 0
    ig, ix, e = _system(sqp, data, (ag, ax))
    sol = sqp._kkt_solve(data, ig, ix, ag, ax, e, fresh=True)
    scale = 1.0 + float(np.abs(data[1]).max())
    r_plain = float(np.abs(sqp._kkt_residual(data, sol, ig, ix, e)).max())
    noisy = sol + 1e-6 * np.random.default_rng(5).standard_normal(sol.size)
    r_noisy = float(np.abs(sqp._kkt_residual(data, noisy, ig, ix, e)).max())
    before = sqp.kkt_refinements
    refined = sqp._refine(data, noisy, ig, ix, e)
    r_ref = float(np.abs(sqp._kkt_residual(data, refined, ig, ix, e)).max())
    assert banded_sqp.REFINE_STEPS >= 1 and sqp.kkt_refinements > before
    assert r_noisy > 1e-8 * scale and r_ref <= max(10 * r_plain, 1e-13 * scale)
    assert np.abs(refined - sol).max() <= 1e-9 * (1.0 + np.abs(sol).max())  # d and the multipliers


def test_bordered_operator_solves_any_right_hand_side_as_a_fresh_factorisation(monkeypatch):
    """The bordered operator (the base's LU bordered by the rows added and removed) applied to a
    random right-hand side equals a fresh factorisation's solve of the new active set (1e-8
    relative): the operator the refinement uses, not only the first right-hand side."""
    from kamambare.optimise import banded_sqp

    sqp, data, (ag, ax) = first_subproblem()
    monkeypatch.setattr(banded_sqp, "KKT_LDL", False)  # (bordering is the SuperLU path's)
    ax = ax.copy()
    ax[sqp.x_fixed] = 0
    ig, ix, e = _system(sqp, data, (ag, ax))
    assert sqp._kkt_solve(data, ig, ix, ag, ax, e, fresh=True) is not None  # the base
    held = np.flatnonzero(ax)
    free_theta = np.setdiff1d(sqp.col[:, :, 1].reshape(-1), np.concatenate([held, sqp.x_fixed]))
    ax2 = ax.copy()
    ax2[held[::max(len(held) // 4, 1)][:4]] = 0  # four released
    x_u = data[7]
    ax2[free_theta[:3]] = np.where(x_u[free_theta[:3]] < 1e29, 1, -1)  # three added
    ig2, ix2, e2 = _system(sqp, data, (ag, ax2))
    assert sqp._kkt_solve(data, ig2, ix2, ag, ax2, e2, fresh=False) is not None
    assert sqp._kkt_kind == "bordered"
    rhs = np.random.default_rng(3).standard_normal(sqp.nz + sqp.Aeq.shape[0] + ig2.size + ix2.size)
    bordered = sqp._kkt_op(rhs)
    sqp._kkt_solve(data, ig2, ix2, ag, ax2, e2, fresh=True)
    fresh = sqp._kkt_op(rhs)
    assert np.abs(bordered - fresh).max() <= 1e-8 * np.abs(fresh).max()


def test_piqp_is_given_the_true_subproblem_not_a_convexified_one():
    """Second subproblem of the swing at N = 1000 (a sample's Hessian block indefinite, the
    reduced Hessian positive definite): PIQP's point for the true P (what the SQP gives it,
    always) and for P + ρ AᵀA (ρ the rung the definiteness test found: its fallback) is the
    true QP's exact KKT point (found by repairs from PIQP's active set) to 1e-6, with multipliers
    to 1e-3 / 1e-4 of their scale (measured 1.0e-4 / 1.8e-5); the convexified QP (each block made
    positive semi-definite, what PIQP was given before) is ≥ 1e-3 away: the check fails on it.
    (The iterates meet the equalities, so b = 0 here and the q shift −ρ Aᵀb is not exercised.)"""
    import scipy.sparse as sp

    from kamambare.optimise import banded_sqp
    from kamambare.optimise.banded_sqp import _sym_blocks_psd

    sqp, data, data_piqp, res = first_subproblem(N=1000, k=2, with_piqp_data=True)
    assert sqp._rho_used > 0.0  # (P itself indefinite)
    assert abs(data_piqp[0] - data[0]).max() == 0.0  # the true P (in the augmented form's pattern)
    active = banded_sqp.piqp_active_set(res, data)
    out, active = repair_until_exact(sqp, data, active)
    d, _, mx = out[:3]
    for form, tol in ((data_piqp, 1e-3), (sqp.augmented(data, sqp._rho_used), 1e-4)):
        r, status = sqp.piqp(form)
        assert status == "PIQP_SOLVED"
        assert np.abs(r.x - d).max() <= 1e-6
        assert np.abs((r.z_bu - r.z_bl) - mx).max() <= tol * (1.0 + np.abs(mx).max())
    # the convexified QP's solution (the blocks' negative eigenvalues set to 0) is another point
    P = data[0]
    n3 = 3 * sqp.n
    blocks = np.stack([P[c][:, c].toarray() for c in sqp.col.reshape(sqp.N, n3)])
    Bc = _sym_blocks_psd(blocks)
    Pc = sp.csc_matrix((Bc.reshape(-1), (sqp.B_rows, sqp.B_cols)), shape=P.shape)
    res_c, status = sqp.piqp(sqp.augmented((Pc, *data[1:]), 0.0))
    assert status == "PIQP_SOLVED" and np.abs(res_c.x - d).max() >= 1e-3

def test_a_rejected_step_at_round_off_is_not_backtracked(monkeypatch):
    """With the step rules off (tol = 0) the swing's SQP ends where its full step is rejected
    and the predicted decrease is at round-off (|∇f·d| ≤ 1e-13 (1 + f), feasible): "no further
    decrease along the step", at once — one trial point an iteration, not the 30 halvings
    (each a load evaluation: 9 s of 32 on stage I at N = 10⁴, all rejected) that reached the same
    verdict there; the same optimum as the step rules' (1e-12).  Without the early stop (the
    check's failure case) a halving now and then passes on round-off and the SQP runs to its 60
    iterations, 849 trials."""
    from kamambare.optimise import banded_sqp
    from kamambare.optimise.banded_sqp import BandedSQP

    calls = []
    real = banded_sqp.trial_point
    monkeypatch.setattr(banded_sqp, "trial_point", lambda *a, **k: calls.append(1) or real(*a, **k))
    p, load = swing_problem(J_m=5e-6, N=100), SwingLoad(2)
    st, W0, th, dth = cold_start(p)
    ref, _, ok, _ = BandedSQP(p, load, st).solve(W0, th[1:], dth[1:])
    calls.clear()
    s, history, converged, reason = BandedSQP(p, load, st).solve(W0, th[1:], dth[1:], tol=0.0)
    assert ok and converged and reason == "converged (no further decrease along the step)"
    assert len(calls) == len(history)
    assert s.f == pytest.approx(ref.f, rel=1e-12)


def test_piqp_is_given_the_true_p_where_the_augmentation_needs_too_large_a_rho(monkeypatch):
    """The swing at N = 3000 (J_m = 5e-6): from the second subproblem on the definiteness test
    finds P + f ρ₀ AᵀA positive definite only at f = 1e8 > AUGMENT_MAX.  PIQP given the true P
    there (indefinite, positive definite on the equalities' null space): every step an exact KKT
    point (measured: 4 of 4, 12 repairs).  Given the convexified QP instead (each block made
    PSD: the code before, the check's failure case) its active set is far from the true QP's,
    the repairs do not settle and a step is PIQP's convexified point (measured: 3 of 4, 37
    repairs).  The same optimum either way (1e-9).  (FAR_STEP off: its long steps take PIQP's point
    without asking for exactness, which is what this measures.)"""
    from kamambare.optimise import banded_sqp

    monkeypatch.setattr(banded_sqp, "FAR_STEP", 0.0)
    runs = {}
    for true_p, (sqp, s, history, converged, _) in sqp_with_switch(
            monkeypatch, "TRUE_P_ABOVE_MAX", swing_problem(J_m=5e-6, N=3000), SwingLoad(2)).items():
        assert converged and sqp._rho_last > banded_sqp.AUGMENT_MAX
        runs[true_p] = (s.f, len(history), sqp.exact_steps, sqp.repairs)
    f1, k1, exact1, rep1 = runs[True]
    f0, k0, exact0, rep0 = runs[False]
    assert exact1 == k1 and rep1 <= 20
    assert exact0 < k0 and rep0 > rep1
    assert f1 == pytest.approx(f0, rel=1e-9)


def test_a_held_row_past_its_bound_by_round_off_is_the_updates_fixed_point(monkeypatch):
    """The exact KKT point of the swing's first subproblem (N = 300), one held θ bound passed by
    1.5e-10 rad (the feasibility tolerance is 1e-10; measured on stage I at N = 4000: held bounds
    passed by 1.2e-10–1.9e-10 after refinement): the primal-dual update would return the same
    active set, so the point is accepted (counted), not "repaired" into itself until the budget
    is spent (HELD_ROUNDOFF off, the check's failure case: the repair returns the same set).  A
    free bound passed by as much is still a violation: the repair holds it."""
    from kamambare.optimise import banded_sqp

    sqp, data, ig, ix, ag, ax, e, sol = _exact_point_of_a_repaired_set(N=300)
    x_l, x_u = data[6], data[7]
    held = ix[0]
    free = next(c for c in sqp._bound_cols if ax[c] == 0 and x_u[c] < 1e29 and c not in sqp.x_fixed)
    past = sol.copy()
    past[held] = (x_u[held] if ax[held] > 0 else x_l[held]) + np.sign(ax[held]) * 1.5e-10
    sqp.held_roundoff = 0
    got = sqp._kkt_point(data, past, ig, ix, ag, ax, repair=True)
    assert got is not None and got[3] is None and sqp.held_roundoff == 1
    monkeypatch.setattr(banded_sqp, "HELD_ROUNDOFF", False)
    got = sqp._kkt_point(data, past, ig, ix, ag, ax, repair=True)
    assert got[3] is not None and np.array_equal(got[3][0], ag) and np.array_equal(got[3][1], ax)
    monkeypatch.setattr(banded_sqp, "HELD_ROUNDOFF", True)
    past = sol.copy()
    past[free] = x_u[free] + 1.5e-10
    got = sqp._kkt_point(data, past, ig, ix, ag, ax, repair=True)
    assert got[3] is not None and got[3][1][free] == 1


def test_repairs_that_return_to_a_seen_active_set_take_piqps_point_at_once(monkeypatch):
    """A repair loop that cycles (measured on stage I at N = 10⁴: two θ bounds released for
    multipliers of −0.4 and −0.8, then violated by 4e-10 rad when free, 16 repairs in 5 of 12
    subproblems) is deterministic: the budget would be spent going round and PIQP's point
    taken.  With the repairs made to cycle A → B → A, the subproblem returns that very point
    (bit for bit) after 2 KKT solves instead of ACTIVE_SET_STEPS (STOP_ON_CYCLE off: the check's
    failure case, the budget spent).  (SMALL_N_FAR off: its first step would be PIQP's far point, no repair.)"""
    from kamambare.optimise import banded_sqp

    monkeypatch.setattr(banded_sqp, "SMALL_N_FAR", False)
    sqp, data, (ag, ax) = first_subproblem(N=100)
    other = (ag.copy(), ax.copy())
    other[1][np.flatnonzero(ax)[:1]] = 0
    data_piqp = sqp.augmented(data, sqp._rho_used)
    res = sqp.piqp(data_piqp)[0]  # (one PIQP point for both runs)
    monkeypatch.setattr(sqp, "piqp_relaxed", lambda data: (res, "PIQP_SOLVED"))
    got = {}
    for stop in (True, False):
        monkeypatch.setattr(banded_sqp, "STOP_ON_CYCLE", stop)
        calls = []

        def cycling(data, active, repair=False, calls=calls):  # type: ignore[no-untyped-def]
            calls.append(1)
            nxt = other if np.array_equal(active[1], ax) else (ag, ax)
            return np.zeros(sqp.nz), np.zeros(ag.size), np.zeros(ax.size), nxt

        monkeypatch.setattr(sqp, "kkt", cycling)
        sqp._last_active = None
        d, _, _, status, exact = sqp.subproblem(data, data_piqp)
        assert status == "SOLVED" and not exact
        got[stop] = (d, len(calls))
    assert got[True][1] == 2 and got[False][1] == banded_sqp.ACTIVE_SET_STEPS
    assert np.array_equal(got[True][0], got[False][0]) and np.array_equal(got[True][0], res.x)


def test_a_piqp_solve_short_of_its_tolerance_is_run_again_at_the_looser_one(monkeypatch):
    """PIQP_EPS made unreachable (1e-16, below round-off: 200 iterations a solve; 1e-15 is
    reached on the true P at N = 300, 1e-14 was not on the augmented one): the solve is run again
    to PIQP_EPS_ACCEPT (counted) and the SQP takes the path the default tolerance takes (no PIQP
    on the whole QP, the same repairs, the same optimum).  Without the second run
    (PIQP_EPS_ACCEPT = 1e-16 as well, the check's failure case) the relaxed solve counts as
    failed and PIQP is run on the whole QP."""
    from kamambare.optimise import banded_sqp
    from kamambare.optimise.banded_sqp import solve_coupled_banded

    p, load = swing_problem(J_m=5e-6, N=300), SwingLoad(2)
    ref = solve_coupled_banded(p, load)
    monkeypatch.setattr(banded_sqp, "PIQP_EPS", 1e-16)
    again = solve_coupled_banded(p, load)
    monkeypatch.setattr(banded_sqp, "PIQP_EPS_ACCEPT", 1e-16)
    without = solve_coupled_banded(p, load)
    s_ref, s_again, s_without = (x.fixed_point_info["sqp_stats"] for x in (ref, again, without))
    assert ref.converged and again.converged
    assert s_ref["piqp_retries"] == 0 and s_again["piqp_retries"] >= 1 and s_without["piqp_retries"] == 0
    assert s_again["piqp_solves"] == s_ref["piqp_solves"] == 0 and s_again["repairs"] == s_ref["repairs"]
    assert s_without["piqp_solves"] > 0
    assert again.energy.joule_J == pytest.approx(ref.energy.joule_J, rel=1e-12)


def test_a_long_step_is_not_taken_from_the_convexified_fallbacks_point(monkeypatch):
    """FAR_STEP takes PIQP's point for a long step only where that point is the subproblem's own
    QP's (the true P or P + ρ AᵀA).  Where PIQP fails on the true P and its fallback is the
    convexified QP (each block made PSD: TRUE_P_ABOVE_MAX above AUGMENT_MAX), that point belongs
    to another QP (the swing's second subproblem at N = 100: ≥ 1e-3 away), so the KKT repairs from
    its active set decide the step instead (counted: no far point).  The same-QP fallback still
    gives the far point.  Without the distinction (the check's failure case: seen failing with
    the fallback counted as the same QP, far_piqp_points 1) the convexified point was returned."""
    from kamambare.optimise import banded_sqp
    from kamambare.optimise.banded_sqp import _sym_blocks_psd

    sqp, data, data_piqp, res = first_subproblem(N=100, k=2, with_piqp_data=True)
    x_true = res.x.copy()  # (PIQP's result is its solver's: overwritten by the next solve)
    blocks = np.stack([data[0][c][:, c].toarray() for c in sqp.col.reshape(sqp.N, 3 * sqp.n)])
    Pc = sqp.B_pattern.csc(_sym_blocks_psd(blocks))
    convexified = sqp.augmented((Pc, *data[1:]), 0.0)
    res_c, status = sqp.piqp(convexified)
    x_c = res_c.x.copy()
    assert status == "PIQP_SOLVED" and np.abs(x_c - x_true).max() >= 1e-3
    real_piqp = sqp.piqp

    def failing_on_true(form, *a, **k):  # type: ignore[no-untyped-def]
        return (None, "PIQP_MAX_ITER_REACHED") if form is data_piqp else real_piqp(form, *a, **k)

    monkeypatch.setattr(sqp, "piqp_relaxed", lambda form: (None, "PIQP_MAX_ITER_REACHED"))
    monkeypatch.setattr(sqp, "piqp", failing_on_true)
    monkeypatch.setattr(banded_sqp, "FAR_STEP", 1e-12)  # (every step "long")
    sqp._far_piqp_ok = True
    for same, far_expected in ((False, 0), (True, 1)):
        sqp._last_active, sqp.far_piqp_points = None, 0
        d, _, _, status, _ = sqp.subproblem(data, data_piqp, lambda: convexified, True, same)
        assert status == "SOLVED" and sqp.far_piqp_points == far_expected
        if not same:
            assert np.abs(d - x_c).max() >= 1e-3  # (not the convexified point: the repairs' step)
        else:
            assert np.abs(d - x_c).max() <= 1e-8  # (PIQP's point of that form, to its tolerance)


def test_the_round_off_shortcuts_apply_only_to_the_closed_forms_exact_hessian(monkeypatch):
    """FAR_STEP, LDL_WITHOUT_G and the refinement's backward-error stop (``_ldl_free_ok``, N ≥ 1000)
    were measured on the swing with the closed form's exact Hessian: they apply where the load says
    ``exact_hessian`` (RneaLoad with the closed form), not to any load with a ``weighted_hessian``
    — the swing's RneaLoad without the closed form (CLOSED_FORM off: Pinocchio, finite differences
    or complex step) is left out.  Seen failing with the gate on ``weighted_hessian`` alone (the
    code before: _ldl_free_ok True for both)."""
    from kamambare.mechanics import loads
    from kamambare.optimise.banded_sqp import BandedSQP

    p = swing_problem(J_m=5e-6, N=1000)
    st, W0, th, dth = cold_start(p)
    got = {}
    for closed in (True, False):
        monkeypatch.setattr(loads, "CLOSED_FORM", closed)
        load = SwingLoad(2)
        assert load.exact_hessian is closed and load.weighted_hessian is not None
        sqp = BandedSQP(p, load, st)
        sqp.solve(W0, th[1:], dth[1:], max_iterations=1)
        got[closed] = sqp._ldl_free_ok
    assert got == {True: True, False: False}


def test_a_refined_solve_that_misses_a_held_row_is_not_trusted(monkeypatch):
    """A QDLDL solve (refined, trusted by the round-off test) of the swing's exact active set (N = 300)
    that meets one held θ bound only to 5e-9 rad, short of it (measured on support stage I of the
    packaged default, warm at N = 200: 4.9e-9 rad, within the relative test's 1e-8 of the largest held
    value): with held_row_tol = 1e-10 (absolute: what the drive's warm solves of a support stage ask,
    drive_solve.WARM_HELD_ROW_TOL) not trusted, solved again by SuperLU, whose point meets the bound to
    1e-10.  With 0 (HELD_ROW_TOL, the SQP's default: the relative test alone, the check's failure case)
    the inexact point is accepted as the subproblem's solution."""
    from kamambare.optimise import banded_sqp

    sqp, data, ig, ix, ag, ax, e, exact = _exact_point_of_a_repaired_set(N=300)
    x_l, x_u = data[6], data[7]
    held = ix[0]
    bound = x_u[held] if ax[held] > 0 else x_l[held]
    short = exact.copy()
    short[held] = bound - np.sign(ax[held]) * 5e-9

    def fake_ldl(data, ig, ix, e):  # type: ignore[no-untyped-def]
        sqp._kkt_kind, sqp._kkt_op = "ldl", lambda rhs: np.zeros_like(rhs)  # (refinement: no change)
        return short.copy()

    monkeypatch.setattr(sqp, "_ldl_solve", fake_ldl)
    monkeypatch.setattr(banded_sqp, "KKT_LDL", True)
    got = {}
    for tol in (1e-10, 0.0):
        sqp.held_row_tol = tol
        sqp.kkt_held_inexact = sqp.kkt_ldl_rejected = 0
        out = sqp.kkt(data, (ag, ax), repair=True)
        assert out is not None and out[3] is None
        got[tol] = (abs(float(out[0][held]) - bound), sqp.kkt_held_inexact, sqp.kkt_ldl_rejected)
    assert got[1e-10][0] <= 1e-10 and got[1e-10][1:] == (1, 1), got
    assert got[0.0][0] == pytest.approx(5e-9, rel=1e-6) and got[0.0][1:] == (0, 0), got
    assert banded_sqp.HELD_ROW_TOL == 0.0  # (the SQP's default: the relative test alone)


def _exact_point_of_a_repaired_set(N: int):  # type: ignore[no-untyped-def]
    """The first subproblem of the swing at N samples, its active set repaired until exact (the fixed
    columns not counted as held), and that set's KKT solution: (sqp, data, ig, ix, ag, ax, e, sol)."""
    sqp, data, active = first_subproblem(N=N)
    _, active = repair_until_exact(sqp, data, active)
    ag, ax = active[0], active[1].copy()
    ax[sqp.x_fixed] = 0
    ig, ix, e = _system(sqp, data, (ag, ax))
    return sqp, data, ig, ix, ag, ax, e, sqp._kkt_solve(data, ig, ix, ag, ax, e, fresh=True)


def test_feasibility_is_the_largest_row_violation_not_the_sum():
    """The SQPs' feasibility tests take the largest row violation (ℓ∞, each row in its own unit) against
    FEAS_TOL, not the ℓ1 sum (the merit's): 2001 θ rows each past their window by 1e-12 rad (round-off;
    Σ 2.0e-9 rad, which main's test, the sum ≤ 1e-9, called infeasible) are feasible, one row past by
    2e-9 rad is not, nor one current past I_max by 2e-9 A; the dense SQP's evaluation gives the same
    measure.  Main's measure (the sum, :meth:`BandedSQP.violation`) calls the first case infeasible (asserted)."""
    from kamambare.optimise import coupled
    from kamambare.optimise.banded_sqp import FEAS_TOL, BandedSQP

    p, load = swing_problem(J_m=5e-6, N=700), SwingLoad(2)
    st, W0, th, dth = cold_start(p)
    sqp = BandedSQP(p, load, st)
    N, n = p.N, len(p.joints)
    i, V = np.zeros((N, n)), np.zeros((N, n))
    mid = np.broadcast_to(0.5 * (sqp.th_min + sqp.th_max), (N, n)).copy()
    spread = mid.copy()
    spread[:667] = sqp.th_max + 1e-12  # 2001 rows at round-off
    one = mid.copy()
    one[350, 1] = sqp.th_max[1] + 2e-9
    assert sqp.violation(i, V, spread) > 1.5e-9  # (main's test: infeasible)
    assert sqp.violation_max(i, V, spread) <= FEAS_TOL
    assert sqp.violation_max(i, V, one) > FEAS_TOL
    i_one = i.copy()
    i_one[10, 2] = -(sqp.Imax[2] + 2e-9)
    assert sqp.violation_max(i_one, V, mid) > FEAS_TOL and sqp.violation_max(i, V, mid) == 0.0
    s = sqp.evaluate(W0, th[1:], dth[1:])
    assert s.viol_max == sqp.violation_max(s.i, s.V, s.TH) <= s.viol + 1e-300
    # the dense SQP: the same rows, the same measure
    from kamambare.optimise.qp import build_stage_qps

    dense = coupled.CoupledSQP(p, load, build_stage_qps(p)[0])
    ds = dense.evaluate(s.W)
    assert ds.viol_max == coupled.largest_row_violation(ds.i, ds.V, ds.th[1:], dense.Imax, dense.Vmax, dense.th_min,
                                                        dense.th_max, dense.cap)


@pytest.mark.parametrize("case", ["spread", "one_row"])
def test_the_sqp_stops_at_a_point_whose_rows_are_each_met_to_round_off(monkeypatch, case):
    """The swing's SQP (step rules off, tol = 0: it ends by the round-off stop, which asks feasibility)
    with every iterate given 2000 rows each past by 1e-12 (ℓ1 sum +2e-9, largest 1e-12): it still ends
    "no further decrease along the step" at the unperturbed optimum (1e-12); given one row past by 2e-9
    instead it is infeasible to the end and does not converge.  With main's test (the sum ≤ 1e-9 in every
    stop) the "spread" case fails (it runs to its 30 iterations, "max_iterations": seen)."""
    from kamambare.optimise import banded_sqp
    from kamambare.optimise.banded_sqp import BandedSQP

    p, load = swing_problem(J_m=5e-6, N=100), SwingLoad(2)
    st, W0, th, dth = cold_start(p)
    ref, _, ok, _ = BandedSQP(p, load, st).solve(W0, th[1:], dth[1:], tol=0.0)
    assert ok
    real = BandedSQP.evaluate

    def evaluate(self, *a, **k):  # type: ignore[no-untyped-def]
        s = real(self, *a, **k)
        if case == "spread":
            s.viol += 2000 * 1e-12
            s.viol_max = max(s.viol_max, 1e-12)
        else:
            s.viol += 2e-9
            s.viol_max = max(s.viol_max, 2e-9)
        return s

    monkeypatch.setattr(banded_sqp.BandedSQP, "evaluate", evaluate)
    s, _, converged, reason = BandedSQP(p, load, st).solve(W0, th[1:], dth[1:], tol=0.0, max_iterations=30)
    if case == "spread":
        assert converged and reason == "converged (no further decrease along the step)", reason
        assert s.f == pytest.approx(ref.f, rel=1e-12)
    else:
        assert not converged, reason


def test_the_path_rows_count_in_the_largest_row_violation():
    """A path constraint's rows (g(θ_j) ≥ lower_j) enter the feasibility measure row by row, in their own
    unit: 600 rows past by 1e-12 make the largest 1e-12 (feasible), one row past by 2e-9 makes it 2e-9 (not);
    the merit's ℓ1 sum counts them all.  Fails without the path rows in ``viol_max`` (it reads 0: seen)."""
    from kamambare.optimise.banded_sqp import FEAS_TOL, BandedSQP

    p0, load = swing_problem(J_m=5e-6, N=600), SwingLoad(2)
    st, W0, th, dth = cold_start(p0)
    g = th[1:, 0].copy()

    class _Lin:  # g = θ of joint 0, its lower bound set relative to the start's angles
        name, columns = "lin", (0,)

        def __init__(self, lower):  # type: ignore[no-untyped-def]
            self.lower = lower

        def values(self, TH):  # type: ignore[no-untyped-def]
            return TH[:, 0].copy(), np.ones((TH.shape[0], 1))

    for past, expected in ((np.full(600, 1e-12), 1e-12), (np.where(np.arange(600) == 300, 2e-9, -1.0), 2e-9)):
        p = replace(p0, path_constraints=(_Lin(g + past),))
        sqp = BandedSQP(p, load, st)
        s = sqp.evaluate(W0, th[1:], dth[1:])
        base = sqp.violation_max(s.i, s.V, s.TH)
        assert base == 0.0
        assert s.viol_max == pytest.approx(expected, rel=1e-3, abs=0)
        assert (s.viol_max <= FEAS_TOL) == (expected < FEAS_TOL)
        assert s.viol == pytest.approx(sqp.violation(s.i, s.V, s.TH) + np.maximum(past, 0).sum(), rel=1e-3, abs=0)


def test_a_line_search_failed_at_an_infeasible_point_is_retried_with_the_held_rows_met(monkeypatch):
    """HELD_ROW_RETRY_TOL: every exact subproblem solution of the swing (N = 300) made to pass one held θ
    bound by 5e-9 rad (what a trusted QDLDL solve did on the ideal cycle's stage I at N = 10⁴: a held
    bound past by 3.2e-9 rad) while ``held_row_tol`` is 0 (the SQP's default): each step then leaves a
    violation the ℓ1 merit's model counts as removed, and the line search fails.  With the retry the
    failed iteration is solved again with the held rows met (the fault gone with held_row_tol > 0) and
    the SQP converges to the unperturbed optimum; with the retry off (HELD_ROW_RETRY_TOL = 0) it stops
    "line search failed" (or at the cap) — the failure the retry removes."""
    from kamambare.optimise import banded_sqp
    from kamambare.optimise.banded_sqp import BandedSQP

    p, load = swing_problem(J_m=5e-6, N=300), SwingLoad(2)
    st, W0, th, dth = cold_start(p)
    clean = BandedSQP(p, load, st)
    s0, _, ok0, _ = clean.solve(W0, th[1:], dth[1:])
    assert ok0

    def faulty(sqp):  # type: ignore[no-untyped-def]
        real = sqp.kkt
        faults = [0]

        def kkt(data, active, repair=False):  # type: ignore[no-untyped-def]
            out = real(data, active, repair=repair)
            if out is None or sqp.held_row_tol > 0 or (repair and out[3] is not None):
                return out
            ax = active[1].copy()
            ax[sqp.x_fixed] = 0
            held = np.flatnonzero(ax)
            if held.size:
                d = out[0].copy()
                d[held[0]] += np.sign(ax[held[0]]) * 5e-9  # (past the bound, outwards)
                faults[0] += 1
                return (d, *out[1:])
            return out

        monkeypatch.setattr(sqp, "kkt", kkt)
        return faults

    got = {}
    for retry in (banded_sqp.HELD_ROW_RETRY_TOL, 0.0):
        monkeypatch.setattr(banded_sqp, "HELD_ROW_RETRY_TOL", retry)
        sqp = BandedSQP(p, load, st)
        faults = faulty(sqp)
        s, _, ok, why = sqp.solve(W0, th[1:], dth[1:])
        got[retry] = (ok, why, s.f, sqp.held_row_retries, faults[0])
    ok, why, f, retries, faults = got[1e-10]
    assert faults > 0 and retries == 1 and ok, got
    assert f == pytest.approx(s0.f, rel=1e-9), (f, s0.f)
    ok_off, why_off, _, retries_off, faults_off = got[0.0]
    assert faults_off > 0 and retries_off == 0 and not ok_off, got


def _t0_point(p):  # type: ignore[no-untyped-def]
    """The T = 0 QPs' z of every joint (the coupled SQP's cold start), concatenated."""
    st = build_banded_stage(p)
    return np.concatenate([s.z for s in st.solve_all(np.zeros((p.N, len(p.joints))))]), st


def test_stages_of_one_structure_share_one_store_and_solve_as_a_stage_built_afresh(monkeypatch):
    """A second stage of one structure finds the first's store (shared_store): its T = 0 QPs factorise
    nothing (SuperLU not called) and give the floats of a stage built with an empty store; the coupled
    SQP on it (its equalities, AᵀA and A Aᵀ's LU from the store) the W of a solve with every store
    emptied, to the bit.  A second stage that differs in data only (targets, V_max) shares the store too."""
    from kamambare.optimise import banded_sqp, sparse_lu
    from kamambare.optimise.coupled import solve_coupled

    monkeypatch.setattr(banded, "_shared_stores", {})
    p = swing_problem(J_m=5e-6, N=60)
    z_fresh, st = _t0_point(p)
    assert st.store is not None and st.store["factors"]
    calls = [0]
    real = banded.sparse_lu

    def counted(K):  # type: ignore[no-untyped-def]
        calls[0] += 1
        return real(K)

    monkeypatch.setattr(banded, "sparse_lu", counted)
    z_again, st2 = _t0_point(p)
    assert st2.store is st.store and calls[0] == 0
    assert np.array_equal(z_again, z_fresh)
    other = replace(p, joints=(replace(p.joints[0], theta_target=0.25), *p.joints[1:]), V_max=10.0)
    z_other, st3 = _t0_point(other)
    assert st3.store is st.store and calls[0] == 0
    monkeypatch.setattr(banded, "_shared_stores", {})
    z_other_fresh, st4 = _t0_point(other)
    assert st4.store is not st.store and calls[0] > 0 and np.array_equal(z_other, z_other_fresh)

    load = SwingLoad(2)
    kept = solve_coupled(p, load)  # (the store of p's structure built above: kept, then found again)
    assert "sqp_equalities" in banded._shared_stores[banded.structure_key(p, banded.joint_dynamics(p))]["kept"]
    kept2 = solve_coupled(p, load)
    monkeypatch.setattr(banded, "_shared_stores", {})
    monkeypatch.setattr(banded_sqp, "_sqp_patterns", {})
    monkeypatch.setattr(sparse_lu, "_kkt_structures", {})
    fresh = solve_coupled(p, load)
    assert np.array_equal(kept.w, fresh.w) and np.array_equal(kept2.w, fresh.w)
    assert kept.fixed_point_info["sqp_stats"] == fresh.fixed_point_info["sqp_stats"]


@pytest.mark.parametrize("what", ["t_f", "via", "N", "J_m"])
def test_stages_of_another_structure_get_their_own_store(monkeypatch, what):
    """Two stages that differ in what the KKT matrices are made of (t_f in the terminal rows, the
    via-point's sample, N, the motor's ZOH) do not share a store: the second's T = 0 point, solved
    after the first's, equals it solved with the stores emptied (the second stage solved on the first's
    factor would meet the first's equalities).  Seen failing: [via] with the via samples left out of
    structure_key, [J_m] with the ZOH's A and b left out, [t_f] with those and t_f left out (t_f and N
    also enter through the ZOH's step t_f / N, so either alone is redundant with it)."""
    monkeypatch.setattr(banded, "_shared_stores", {})
    p = swing_problem(J_m=5e-6, N=60)
    q2 = p.joints[1]
    other = {"t_f": replace(p, t_f=45.0),
             "via": replace(p, joints=(p.joints[0], replace(q2, via_points=((20, q2.via_points[0][1]),)), p.joints[2])),
             "N": swing_problem(J_m=5e-6, N=61),
             "J_m": swing_problem(J_m=2e-5, N=60)}[what]
    _, st = _t0_point(p)
    z_after, st2 = _t0_point(other)
    assert st2.store is not st.store
    monkeypatch.setattr(banded, "_shared_stores", {})
    z_alone, _ = _t0_point(other)
    assert np.array_equal(z_after, z_alone)


def test_no_store_above_its_size_bound(monkeypatch):
    """Above SHARED_STORE_MAX_NZ variables a stage keeps its factors to itself (the large-N solves'
    memory as before): no store, BandedStage.kept builds each call."""
    monkeypatch.setattr(banded, "SHARED_STORE_MAX_NZ", 3 * 3 * 60 - 1)
    monkeypatch.setattr(banded, "_shared_stores", {})
    _, st = _t0_point(swing_problem(J_m=5e-6, N=60))
    assert st.store is None and not banded._shared_stores
    assert st.kept("x", lambda: [1]) is not st.kept("x", lambda: [1])


class _GuardedDict(dict):
    """A store's dict that records every insertion, eviction and iteration made without ``lock`` held."""

    def __init__(self, lock) -> None:  # type: ignore[no-untyped-def]
        super().__init__()
        self.lock, self.unlocked, self.ops = lock, [], []

    def _check(self, op: str) -> None:
        self.ops.append(op)
        if not self.lock.locked():
            self.unlocked.append(op)

    def __setitem__(self, k, v):  # type: ignore[no-untyped-def]
        self._check("set")
        super().__setitem__(k, v)

    def setdefault(self, k, v=None):  # type: ignore[no-untyped-def]
        self._check("setdefault")
        return super().setdefault(k, v)

    def pop(self, *a):  # type: ignore[no-untyped-def]
        self._check("pop")
        return super().pop(*a)

    def __iter__(self):  # type: ignore[no-untyped-def]
        self._check("iter")
        return super().__iter__()


def test_the_shared_store_is_changed_only_under_its_lock(monkeypatch):
    """Every insertion into a shared store's dicts (the joint QPs' factors and K0 patterns, BandedStage.kept)
    and every eviction (which iterates the factors) holds the store's lock: two threads of one process
    (a Dask worker with nthreads > 1) may solve stages of one structure at once, and an unlocked insert
    during an eviction's iteration raises "dictionary changed size during iteration".  Seen failing
    with kept's check-then-insert and _factor's insert and eviction unlocked."""
    import threading

    lock = threading.Lock()
    store = {"factors": _GuardedDict(lock), "kept": _GuardedDict(lock), "lock": lock}
    monkeypatch.setattr(banded, "shared_store", lambda problem, dyn: store)
    p = swing_problem(J_m=5e-6, N=60)
    st = build_banded_stage(p)
    assert st.store is store and all(qp.factor_lock is lock for qp in st.qps)
    for qp in st.qps:
        qp.factors_kept = 1  # (evictions from the second active set on)
    st.solve_all(np.zeros((p.N, len(p.joints))))
    for qp in st.qps:  # (four active sets a joint: one voltage row held at a sample each)
        for j in (5, 15, 25, 35):
            av = np.zeros(p.N, np.int8)
            av[j] = 1
            z = np.zeros(p.N, np.int8)
            assert qp._factor((z.tobytes(), av.tobytes(), z.tobytes())) is not None
    assert st.kept("x", lambda: [1.0]) is st.kept("x", lambda: [2.0])
    assert "pop" in store["factors"].ops and "iter" in store["factors"].ops  # (an eviction happened)
    assert store["factors"].unlocked == [] and store["kept"].unlocked == []


def test_the_sqps_shared_equalities_are_read_only(monkeypatch):
    """The coupled SQP's Aeq and AᵀA, kept in the structure's store for every stage of it in a process,
    refuse an in-place change (their data, indices and indptr are flagged read-only); the SQP still
    solves on them.  Seen failing with them writeable."""
    from kamambare.optimise.banded_sqp import solve_coupled_banded

    monkeypatch.setattr(banded, "_shared_stores", {})
    p = swing_problem(J_m=5e-6, N=60)
    sol = solve_coupled_banded(p, SwingLoad(2))
    assert sol.converged
    Aeq, AtA = banded._shared_stores[banded.structure_key(p, banded.joint_dynamics(p))]["kept"]["sqp_equalities"]
    for M in (Aeq, AtA):
        for a in (M.data, M.indices, M.indptr):
            with pytest.raises(ValueError, match="read-only"):
                a[0] += 1
        with pytest.raises(ValueError, match="read-only"):
            M *= 2.0


def test_the_store_counters_count_and_clear_shared_stores_resets_them(monkeypatch):
    """SHARED_STORE_STATS counts the stores built and found again; clear_shared_stores empties the
    stores and resets it (seen failing: the counters kept their counts).  The SQP's patterns share
    the stores' size bound (banded_sqp.SQP_PATTERNS_MAX_NZ is banded's SHARED_STORE_MAX_NZ)."""
    from kamambare.optimise import banded_sqp

    monkeypatch.setattr(banded, "_shared_stores", {})
    monkeypatch.setattr(banded, "SHARED_STORE_STATS", {"built": 5, "reused": 7})
    banded.clear_shared_stores()
    assert banded.SHARED_STORE_STATS == {"built": 0, "reused": 0} and not banded._shared_stores
    p = swing_problem(J_m=5e-6, N=60)
    build_banded_stage(p)
    build_banded_stage(p)
    assert banded.SHARED_STORE_STATS == {"built": 1, "reused": 1}
    assert banded_sqp.SQP_PATTERNS_MAX_NZ == banded.SHARED_STORE_MAX_NZ


def test_piqps_first_attempt_is_capped_and_its_retry_starts_afresh(monkeypatch):
    """A PIQP solve short of PIQP_EPS stops after PIQP_FIRST_MAX_ITER iterations (not PIQP_MAX_ITER) and
    is run again at PIQP_EPS_ACCEPT with PIQP_MAX_ITER; PIQP (interior point) starts that retry afresh,
    so its point does not depend on where the first attempt stopped: the SQP's iterates, counters
    (but the iterations) and optimum are those of an uncapped first attempt, bit for bit.  PIQP_EPS
    made unreachable (1e-16), a first attempt of 5 iterations (below the ≈ 13 the retry needs: a retry
    left at the first attempt's cap fails, and the check with it).  (SMALL_N_FAR off: its far steps' first
    try at PIQP_EPS_FAR, capped too, would take other paths in the two runs.)"""
    from kamambare.optimise import banded_sqp
    from kamambare.optimise.banded_sqp import solve_coupled_banded

    monkeypatch.setattr(banded_sqp, "SMALL_N_FAR", False)
    p, load = swing_problem(J_m=5e-6, N=300), SwingLoad(2)
    monkeypatch.setattr(banded_sqp, "PIQP_EPS", 1e-16)
    monkeypatch.setattr(banded_sqp, "PIQP_FIRST_MAX_ITER", banded_sqp.PIQP_MAX_ITER)
    ref = solve_coupled_banded(p, load)
    monkeypatch.setattr(banded_sqp, "PIQP_FIRST_MAX_ITER", 5)
    capped = solve_coupled_banded(p, load)
    s_ref, s_cap = (x.fixed_point_info["sqp_stats"] for x in (ref, capped))
    assert ref.converged and capped.converged and s_ref["piqp_retries"] == s_cap["piqp_retries"] >= 1
    # every first attempt ran to its cap: 200 − 5 iterations fewer per retry
    assert s_ref["piqp_iterations"] - s_cap["piqp_iterations"] == \
        (banded_sqp.PIQP_MAX_ITER - 5) * s_ref["piqp_retries"]
    for key in ("piqp_solves", "piqp_relaxed_solves", "repairs", "exact_steps"):
        assert s_cap[key] == s_ref[key], key
    assert np.array_equal(capped.w, ref.w) and capped.energy.joule_J == ref.energy.joule_J
