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


@pytest.mark.parametrize("k", range(4))
def test_dynamics_rows_equal_the_coo_assembly(k):
    p = _problems()[k]
    dyn = joint_dynamics(p)
    (M, X0), (Mr, X0r) = dynamics_rows(dyn, p.N), dynamics_rows_coo(dyn, p.N)
    assert _same_csc(M, Mr) and np.array_equal(X0, X0r)


@pytest.mark.parametrize("k", range(4))
def test_kkt_matrix_equals_the_coo_assembly_on_any_active_set(k):
    """Random active sets (voltage, current and window rows, overlapping samples), and none."""
    p = _problems()[k]
    st = build_banded_stage(p)
    rng = np.random.default_rng(k)
    N = p.N
    for qp in st.qps:
        none = np.zeros(0, np.intp)
        assert _same_csc(qp.kkt_matrix(none, none, none), qp.kkt_matrix_coo(none, none, none))
        for _ in range(12):
            iv, iw, it = (np.flatnonzero(rng.random(N) < f) for f in rng.random(3) * 0.6)
            assert _same_csc(qp.kkt_matrix(iv, iw, it), qp.kkt_matrix_coo(iv, iw, it)), (qp.spec.name, iv, iw, it)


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
    monkeypatch.setattr(banded.BandedJointQP, "kkt_matrix", banded.BandedJointQP.kkt_matrix_coo)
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
