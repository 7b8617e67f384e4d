"""The banded stage's fast assembly against its reference (COO) assembly, array for array.

The per-joint KKT matrices are written from [P Aᵀ; A 0]'s CSC with the active rows put in place
(``BandedJointQP.kkt_matrix``), the ZOH rows column by column (``dynamics_rows``), a stage's joints
with their equality rows on the same samples share one factor, and the ZOH recursion runs in Python
floats: each is checked here against the straightforward construction it replaces, bit for bit
(the same matrices give SuperLU the same factors, so the fixed point's iterates are unchanged).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import scipy.sparse as sp
from optimiser_swing import swing_problem

from kamambare.mechanics.loads import SwingLoad
from kamambare.optimise import banded
from kamambare.optimise.banded import (
    build_banded_stage,
    dynamics_rows,
    dynamics_rows_coo,
    joint_dynamics,
)
from kamambare.optimise.fixed_point import iterate
from kamambare.optimise.qp import JointSpec
from kamambare.optimise.time_grid import TimeGrid

GRADED = TimeGrid(((0.85, 0.5), (0.15, 0.5)))


def _problems():
    p = swing_problem(J_m=1e-3, N=40)
    # a joint with two via-points (one row each), and one with none
    j2 = JointSpec("leg2_q2", 0.6, 0.6, -0.3, 1.4, 2.8, ((10, 0.8), (20, 0.9)))
    two = replace(p, joints=(p.joints[0], j2, p.joints[2]))
    return [p, replace(p, grid=GRADED), two, swing_problem(J_m=5e-6, N=7)]


def _same_csc(A: sp.csc_matrix, B: sp.csc_matrix) -> bool:
    return (A.shape == B.shape and all(getattr(A, f).dtype == getattr(B, f).dtype
                                       and np.array_equal(getattr(A, f), getattr(B, f))
                                       for f in ("indptr", "indices", "data")))


def _kkt_reference(qp, iv: np.ndarray, iw: np.ndarray, it: np.ndarray) -> sp.csc_matrix:  # type: ignore[no-untyped-def]
    """K = [P Eᵀ; E 0] on the active set (iv, iw, it) as BandedJointQP._factor assembled it at
    commit e8a45fa, inline: E = [A; voltage rows iv (R_a on w, K_b/r on θ̇); unit rows of w_iw and
    θ_it], one COO from A's own COO (``qp.A.tocoo()``): nothing shared with the package's
    ``_active_rows``, ``_A_coo`` or ``_kkt_coo`` (which kkt_matrix and kkt_matrix_coo both use)."""
    N = qp.N
    Ac = qp.A.tocoo()
    n_eq = qp.A.shape[0]
    m = n_eq + iv.size + iw.size + it.size
    o1 = n_eq
    o2 = o1 + iv.size
    o3 = o2 + iw.size
    er = np.concatenate([Ac.row, o1 + np.repeat(np.arange(iv.size), 2), o2 + np.arange(iw.size), o3 + np.arange(it.size)])
    ec = np.concatenate([Ac.col, np.stack([3 * iv, 3 * iv + 2], axis=1).reshape(-1), 3 * iw, 3 * it + 1])
    ev = np.concatenate([Ac.data, np.tile([qp.dyn.R_a, qp.dyn.Kb_over_r], iv.size), np.ones(iw.size + it.size)])
    n3 = 3 * N
    rows = np.concatenate([np.arange(0, n3, 3), n3 + er, ec])
    cols = np.concatenate([np.arange(0, n3, 3), ec, n3 + er])
    vals = np.concatenate([qp.dyn.cost_diag(N), ev, ev])
    return sp.csc_matrix((vals, (rows, cols)), shape=(n3 + m, n3 + m))


@pytest.mark.parametrize("k", range(4))
def test_dynamics_rows_equal_the_coo_assembly(k):
    p = _problems()[k]
    dyn = joint_dynamics(p)
    (M, X0), (Mr, X0r) = dynamics_rows(dyn, p.N), dynamics_rows_coo(dyn, p.N)
    assert _same_csc(M, Mr) and np.array_equal(X0, X0r)


@pytest.mark.parametrize("k", range(4))
def test_kkt_matrix_equals_the_coo_assembly_on_any_active_set(k):
    """Random active sets (voltage, current and window rows, overlapping samples), and none: the
    fast assembly equals the package's COO reference and the independent one of commit e8a45fa
    (_kkt_reference: a bug in the shared ``_active_rows`` fails here; seen, R_a and K_b/r swapped)."""
    p = _problems()[k]
    st = build_banded_stage(p)
    rng = np.random.default_rng(k)
    N = p.N
    for qp in st.qps:
        none = np.zeros(0, np.intp)
        assert _same_csc(qp.kkt_matrix(none, none, none), qp.kkt_matrix_coo(none, none, none))
        assert _same_csc(qp.kkt_matrix(none, none, none), _kkt_reference(qp, none, none, none))
        for _ in range(12):
            iv, iw, it = (np.flatnonzero(rng.random(N) < f) for f in rng.random(3) * 0.6)
            K = qp.kkt_matrix(iv, iw, it)
            assert _same_csc(K, qp.kkt_matrix_coo(iv, iw, it)), (qp.spec.name, iv, iw, it)
            assert _same_csc(K, _kkt_reference(qp, iv, iw, it)), (qp.spec.name, iv, iw, it)


def test_the_equalities_csc_is_the_stacked_dynamics_and_end_rows():
    """A (built at its first use from the COO triplets) = [ZOH rows; terminal rows; via rows]."""
    p = _problems()[2]
    st = build_banded_stage(p)
    N = p.N
    Md, _ = dynamics_rows_coo(st.dyn, N)
    for qp in st.qps:
        js = qp.spec
        E = np.zeros((2 + len(js.via_points), 3 * N))
        E[0, 3 * (N - 1) + 1], E[1, 3 * (N - 1) + 2] = 1.0, p.t_f
        for r, (kk, _) in enumerate(js.via_points):
            E[2 + r, 3 * (kk - 1) + 1] = 1.0
        ref = sp.vstack([Md, sp.csc_matrix(E)], format="csc")
        assert _same_csc(qp.A, ref)


def test_joints_share_a_factor_only_where_their_equality_rows_coincide():
    """Joints 1 and 3 (terminal rows only) share the factor of the empty active set, joint 2 (a
    via-point) has its own; each factor solves its own joint's KKT system."""
    p = swing_problem(J_m=1e-3, N=30)
    st = build_banded_stage(p)
    key = tuple(np.zeros(p.N, np.int8).tobytes() for _ in range(3))
    f = [qp._factor(key)[0] for qp in st.qps]
    assert f[0] is f[2] and f[1] is not f[0]
    rng = np.random.default_rng(0)
    none = np.zeros(0, np.intp)
    for qp, lu in zip(st.qps, f):
        K = qp.kkt_matrix_coo(none, none, none)
        x = rng.normal(size=K.shape[0])
        assert np.abs(K @ lu.solve(K @ x) - K @ x).max() <= 1e-10 * np.abs(K @ x).max()


def _simulate_numpy_scalars(dyn, w, theta0):  # the recursion as it was: numpy's scalars
    N = w.shape[0]
    th, dth = np.empty(N + 1), np.empty(N + 1)
    th[0], dth[0] = theta0, 0.0
    t, v = float(theta0), 0.0
    for j, wj in enumerate(w.tolist()):
        (a11, a12), (a21, a22) = dyn.A[j] if dyn.A.ndim == 3 else dyn.A
        b1, b2 = dyn.b[j] if dyn.A.ndim == 3 else dyn.b
        t, v = a11 * t + a12 * v + b1 * wj, a21 * t + a22 * v + b2 * wj
        th[j + 1], dth[j + 1] = t, v
    return th, dth, dyn.rKm_over_J_m * w - dyn.B_m_over_J_m * dth[1:]


@pytest.mark.parametrize("k", [0, 1])
def test_the_recursion_in_python_floats_is_numpys_bit_for_bit(k):
    p = _problems()[k]
    dyn = joint_dynamics(p)
    w = np.random.default_rng(2).normal(scale=0.3, size=p.N)
    for a, b in zip(dyn.simulate(w, 0.6), _simulate_numpy_scalars(dyn, w, 0.6)):
        assert np.array_equal(a, b)


def test_fixed_point_iterates_equal_the_reference_assembly(monkeypatch):
    """The whole loop on the fast assembly and on the reference one (COO KKT matrices and ZOH rows,
    no shared factors): the same W, residuals and active sets, bit for bit, with inequalities
    active on the way (V_max 4 V, J_m 5e-6: PIQP reads the sets)."""
    p = replace(swing_problem(J_m=5e-6, N=60), V_max=4.0)
    load = SwingLoad(2)
    fast = iterate(p, load, build_banded_stage(p), None, max_iterations=12)
    monkeypatch.setattr(banded.BandedJointQP, "kkt_matrix", _kkt_reference)
    monkeypatch.setattr(banded, "dynamics_rows", banded.dynamics_rows_coo)
    st = build_banded_stage(p)
    for qp in st.qps:  # each joint its own factors
        qp.factor_cache = {}
    ref = iterate(p, load, st, None, max_iterations=12)
    assert np.array_equal(fast.W, ref.W) and fast.residuals == ref.residuals
    assert sum(int(np.abs(a).sum()) for s in fast.qp_solutions for a in s.active) > 0 or \
        any(qp.piqp_solves for qp in st.qps)
    for a, b in zip(fast.qp_solutions, ref.qp_solutions):
        assert all(np.array_equal(x, y) for x, y in zip(a.active, b.active))


def test_the_certificates_alpha_solves_a_shared_factor_once_and_is_unchanged():
    """‖𝔍_f‖_F with the joints' shared factor solved once per column block equals the figure with
    every joint solved on its own (the same factor in a distinct tuple), to the bit; and the
    exact one of the dense Jacobian."""
    from kamambare.optimise.certificate import BandedMapJacobian

    p = swing_problem(J_m=1e-3, N=40)
    st = build_banded_stage(p)
    T = np.random.default_rng(4).normal(scale=0.2, size=(p.N, 3))
    J = BandedMapJacobian(st, st.solve_all(T), SwingLoad(2))
    assert J.factors[0][1] is J.factors[2][1] and J.factors[1][1] is not J.factors[0][1]
    shared, _ = J.frobenius()
    J.factors = [(qp, (f[0], *f[1:])) for qp, f in J.factors]  # distinct tuples: no reuse
    assert J.factors[0][1] is not J.factors[2][1]
    alone, _ = J.frobenius()
    assert shared == alone
    assert shared == pytest.approx(np.linalg.norm(J.dense(), "fro"), rel=1e-12)


def _alpha_joint_outermost(J, chunk: int) -> float:
    """‖𝔍_f‖_F by the joint-outermost loop the certificate had before (every block of every
    distinct factor kept): the reference the block-outermost loop must equal to the bit."""
    N, n = J.N, J.n
    Dq, Dv, Da = J.D
    total = 0.0
    responses: dict = {}
    for b in range(n):
        f = J.factors[b][1]
        for k0 in range(0, N, chunk):
            got = responses.get((id(f), k0))
            if got is None:
                cols = np.arange(k0, min(N, k0 + chunk))
                E = np.zeros((N, cols.size))
                E[cols, np.arange(cols.size)] = 1.0
                got = responses[(id(f), k0)] = J._joint_response(b, E)
            dth, ddth, dacc = got
            for a in range(n):
                blk = Dq[:, a, b, None] * dth + Dv[:, a, b, None] * ddth + Da[:, a, b, None] * dacc
                total += float((blk * blk).sum())
    return float(np.sqrt(total))


def test_the_certificates_alpha_keeps_one_column_block_alive_and_sums_in_the_old_order(monkeypatch):
    """The exact α holds one column block's responses at a time (one per distinct factor, so
    memory O(N), not every block of every factor: O(N²)), and its figure equals the old
    joint-outermost loop's to the bit (the same (b, k0, a) terms summed in the same order).
    Fails if the blocks are kept for the whole loop (live responses = distinct factors × blocks)."""
    import weakref

    from kamambare.optimise.certificate import BandedMapJacobian

    p = swing_problem(J_m=1e-3, N=40)
    st = build_banded_stage(p)
    T = np.random.default_rng(4).normal(scale=0.2, size=(p.N, 3))
    J = BandedMapJacobian(st, st.solve_all(T), SwingLoad(2))
    distinct = len({id(f) for _, f in J.factors})
    assert distinct == 2
    chunk = 8  # 5 column blocks
    live = [0, 0]  # now, most

    original = BandedMapJacobian._joint_response

    def counted(self, b, dT):  # type: ignore[no-untyped-def]
        r = original(self, b, dT)
        live[0] += 1
        live[1] = max(live[1], live[0])

        def gone() -> None:
            live[0] -= 1

        weakref.finalize(r[0], gone)
        return r

    monkeypatch.setattr(BandedMapJacobian, "_joint_response", counted)
    got, exact = J.frobenius(chunk=chunk)
    assert exact
    assert live[1] <= distinct + 1 < distinct * 5  # this block's, and the last one still named
    monkeypatch.setattr(BandedMapJacobian, "_joint_response", original)
    assert got == _alpha_joint_outermost(J, chunk)
    assert J.frobenius()[0] == _alpha_joint_outermost(J, 64)
