"""The banded formulation (states as variables) against the condensed reference, and its own checks."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from optimiser_swing import swing_problem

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
def test_banded_sqp_steps_are_exact_where_a_target_is_on_its_window_edge(hold_fixed_bounds):
    """A window bound on a sample an equality fixes is never held: with it held (the check's
    failure case) the KKT matrix is singular at every step, no step is exact (PIQP's convexified
    steps only) and the SQP needs about twice the iterations; either way the optimum is the dense
    reference's (1e-9)."""
    from kamambare.optimise.banded_sqp import BandedSQP
    from kamambare.optimise.coupled import _solve_coupled
    from kamambare.optimise.solution import assemble_solution

    p, load = _edge_swing(), SwingLoad(2)
    st = build_banded_stage(p)
    W0 = np.column_stack([s.w for s in st.solve_all(np.zeros((p.N, 3)))])
    th, dth, _ = st.trajectory(W0)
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
        assert sqp.exact_steps == 0 and len(history) > 8
    else:
        assert sqp.exact_steps >= len(history) - 2 and len(history) <= 7


@pytest.mark.parametrize("repairs", [3, None])
def test_banded_sqp_finds_exact_steps_with_hundreds_of_window_rows_active(monkeypatch, repairs):
    """At N = 1000 the swing holds ≈ 1000 window rows; PIQP's active set needs more than three
    primal-dual repairs.  With the module's count the last steps are exact KKT points (Newton's:
    7 iterations, the step falling 1e-3 → 1e-6 → 1e-12); with three (the check's failure case)
    none is, and the SQP converges linearly in 11."""
    from kamambare.optimise import banded_sqp
    from kamambare.optimise.banded_sqp import BandedSQP

    if repairs is not None:
        monkeypatch.setattr(banded_sqp, "ACTIVE_SET_STEPS", repairs)
    p, load = swing_problem(J_m=5e-6, N=1000), SwingLoad(2)
    st = build_banded_stage(p)
    W0 = np.column_stack([s.w for s in st.solve_all(np.zeros((p.N, 3)))])
    th, dth, _ = st.trajectory(W0)
    sqp = BandedSQP(p, load, st)
    _, history, converged, _ = sqp.solve(W0, th[1:], dth[1:])
    assert converged
    if repairs is None:
        assert sqp.exact_steps >= 2 and len(history) <= 8
    else:
        assert sqp.exact_steps == 0 and len(history) >= 10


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
