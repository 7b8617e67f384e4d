"""One joint's QP: closed form when no inequality is active, KKT when some are."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kamambare.errors import JointLimitError, LimitsError
from kamambare.mechanics.motor import build_motor_maps
from kamambare.optimise.qp import JointQP, JointSpec, StageProblem, build_joint_qp, build_stage_qps
from kamambare.robot.params import MotorParams

R = 1.0 / 719.0
N, TF = 60, 60.0


def one_joint(spec, J_m=1e-3, N=N, t_f=TF, V_max=12.0):
    m = MotorParams(J_m=J_m)
    maps = build_motor_maps(m, R, N, t_f / N)
    mats = build_joint_qp(spec, maps, V_max)
    return m, maps, mats, JointQP(mats, stage="test")


def closed_form_U(m, maps, theta0, target, T, via=()):
    """Minimiser of Σ (u + rτ)² s.t. θ_m(t_N) = θ̃_m, θ̇_m(t_N) = 0 (+ via rows): derived by hand.

    U = Zᵀ (Z Zᵀ)⁻¹ b − r (I − Zᵀ (Z Zᵀ)⁻¹ Z) T,   b = [θ̃_m − θ_m0, 0, ...].
    """
    rows = [maps.F[-1], maps.G[-1]] + [maps.F[k - 1] for k, _ in via]
    rhs = [(target - theta0) / R, 0.0] + [(v - theta0) / R for _, v in via]
    Z = np.array(rows)
    b = np.array(rhs)
    Wi = np.linalg.inv(Z @ Z.T)
    P = Z.T @ Wi @ Z
    return Z.T @ Wi @ b - R * (np.eye(maps.N) - P) @ T, Z, b


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 100_000), st.booleans())
def test_unconstrained_qp_equals_closed_form(seed, with_via):
    rng = np.random.default_rng(seed)
    theta0, target = rng.uniform(-0.5, 0.5, 2)
    via = ((N // 2, float(rng.uniform(-0.5, 0.5))),) if with_via else ()
    spec = JointSpec("j", theta0, target, -50.0, 50.0, 1e3, via)
    m, maps, mats, qp = one_joint(spec, V_max=1e4)
    T = rng.normal(scale=2.0, size=N)
    sol = qp.solve(T)
    U = m.K_m * sol.w
    U_ref, _, _ = closed_form_U(m, maps, theta0, target, T, via)
    # no inequality may be active for this to be the right comparison
    assert np.abs(sol.w + mats.c_of(T)).max() < 1e3 - 1
    np.testing.assert_allclose(U, U_ref, rtol=1e-8, atol=1e-8 * np.abs(U_ref).max())


def test_printed_closed_form_5_66_is_wrong():
    """(5.64)-(5.67) print C2 = H (I − Q⁻¹/2 Zᵀ W⁻¹ Z) with H = 2 R_a r / K_m²: sign and scale wrong.

    Right: C2 = −r (I − P) (i.e. −Q⁻¹H(I − P)).  C1 as printed is right when the initial
    position is subtracted from Θ̃ (the printed (5.43) omits θ_m0).
    """
    rng = np.random.default_rng(3)
    spec = JointSpec("j", 0.1, 0.4, -50.0, 50.0, 1e3)
    m, maps, mats, qp = one_joint(spec, V_max=1e4)
    T = rng.normal(scale=2.0, size=N)
    U_qp = m.K_m * qp.solve(T).w
    _, Z, b = closed_form_U(m, maps, 0.1, 0.4, T)
    Q = 2 * m.R_a / m.K_m**2 * np.eye(N)
    H = 2 * m.R_a * R / m.K_m**2 * np.eye(N)
    Qi2 = np.linalg.inv(Q) / 2
    W = Z @ Qi2 @ Z.T
    C1T = (b @ np.linalg.inv(W) @ Z @ Qi2)
    C2_printed = H @ (np.eye(N) - Qi2 @ Z.T @ np.linalg.inv(W) @ Z)
    C2_right = -R * (np.eye(N) - Z.T @ np.linalg.inv(Z @ Z.T) @ Z)
    np.testing.assert_allclose(C1T + C2_right @ T, U_qp, rtol=1e-8, atol=1e-8 * np.abs(U_qp).max())
    err = np.abs(C1T + C2_printed @ T - U_qp).max() / np.abs(U_qp).max()
    assert err > 1.0


def kkt_check(mats, c, sol, tol=1e-7):
    """Independent KKT check: multipliers by least squares on the active rows."""
    N = mats.N
    js, mo = mats.spec, mats.maps.motor
    w = sol.w
    i = w + c
    V = mo.R_a * i + mo.K_b * (mo.K_m * mats.maps.G @ w)
    th = R * mo.K_m * mats.maps.F @ w + js.theta0
    # rows g(w) = D w + d ≤ 0 : current ±, voltage ±, window ±
    Dv = mo.R_a * np.eye(N) + mo.K_b * mo.K_m * mats.maps.G
    Dth = R * mo.K_m * mats.maps.F
    D = np.vstack([np.eye(N), -np.eye(N), Dv, -Dv, Dth, -Dth])
    val = np.concatenate([i - js.I_max, -i - js.I_max, V - mats.V_max, -V - mats.V_max,
                          th - js.theta_max, js.theta_min - th])
    assert val.max() <= tol, f"primal infeasible by {val.max()}"
    Aeq = np.vstack([Dth[-1], R * mo.K_m * mats.maps.G[-1]] + [Dth[k - 1] for k, _ in js.via_points])
    eq = np.concatenate([[th[-1] - js.theta_target, R * mo.K_m * mats.maps.G[-1] @ w],
                         [th[k - 1] - v for k, v in js.via_points]])
    assert np.abs(eq).max() <= 1e-9
    active = val >= -tol
    grad = 2 * (w + c)
    M = np.vstack([Aeq, D[active]]).T
    mult, *_ = np.linalg.lstsq(M, -grad, rcond=None)
    stationarity = np.abs(grad + M @ mult).max()
    mu = mult[Aeq.shape[0]:]
    assert stationarity <= 1e-6 * (1 + np.abs(grad).max()), stationarity
    assert mu.size == 0 or mu.min() >= -1e-6 * (1 + np.abs(mu).max()), f"dual infeasible: {mu.min()}"
    # complementarity: only active rows carry multipliers, so μᵀ g = Σ μ g over active rows
    assert abs(mu @ val[active]) <= 1e-6 * (1 + np.abs(mu).sum())
    return int(active.sum())


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 100_000))
def test_constrained_qp_satisfies_kkt(seed):
    rng = np.random.default_rng(seed)
    spec = JointSpec("j", 0.0, float(rng.uniform(0.1, 0.5)), -0.05, 0.55, float(rng.uniform(0.75, 1.2)),
                     ((N // 2, float(rng.uniform(0.0, 0.5))),))
    m, maps, mats, qp = one_joint(spec, J_m=1e-3, V_max=float(rng.uniform(3.0, 12.0)))
    T = rng.normal(scale=0.5, size=N) + 1.5 * np.sin(np.linspace(0, 4, N))
    sol = qp.solve(T)
    kkt_check(mats, mats.c_of(T), sol)


def test_some_constraint_is_active_and_kkt_holds():
    spec = JointSpec("j", 0.0, 0.3, -0.02, 0.35, 0.3)
    m, maps, mats, qp = one_joint(spec)
    T = 1.2 * np.ones(N)  # holding it takes r·1.2/K_m ≈ 0.25 A; the window's top (0.35) binds
    sol = qp.solve(T)
    assert kkt_check(mats, mats.c_of(T), sol) >= 1


def test_warm_started_update_equals_fresh_solve():
    spec = JointSpec("j", 0.0, 0.3, -0.1, 0.4, 1.0, ((20, 0.35),))
    rng = np.random.default_rng(5)
    T1, T2 = rng.normal(size=N), rng.normal(size=N)
    _, _, _, qp = one_joint(spec)
    qp.solve(T1)
    w_warm = qp.solve(T2).w
    _, _, _, fresh = one_joint(spec)
    np.testing.assert_allclose(w_warm, fresh.solve(T2).w, rtol=1e-7, atol=1e-9)


def test_too_short_tf_names_the_binding_limit():
    spec = JointSpec("leg2_q1", 0.0, 0.5, -0.78, 0.59, 2.8)
    _, _, _, qp = one_joint(spec, J_m=5e-6, N=40, t_f=0.3)
    with pytest.raises(LimitsError) as e:
        qp.solve(np.zeros(40))
    msg = str(e.value)
    assert "leg2_q1" in msg and "stage test" in msg
    assert "current" in e.value.context["limit"] or "voltage" in e.value.context["limit"]


def test_target_outside_window_is_refused():
    spec = JointSpec("leg2_q3", -2.17, -3.0, -2.8, -0.5, 2.8)
    p = StageProblem("II (l=2)", (spec,), 50, 60.0, MotorParams(), R)
    with pytest.raises(JointLimitError) as e:
        build_stage_qps(p)
    assert "leg2_q3" in str(e.value) and "II (l=2)" in str(e.value) and "window" in str(e.value)


def test_enforce_equalities_lands_exactly_with_the_least_change():
    """A solver's point within its tolerance moved onto A w = b: the rest conditions hold to
    round-off, and the move is orthogonal to the equalities' null space (the least one)."""
    from kamambare.optimise.qp import enforce_equalities

    spec = JointSpec("leg2_q1", 0.1, 0.5, -1.0, 1.0, 3.5, via_points=((30, 0.4),))
    _, _, mats, qp = one_joint(spec)
    w = qp.solve(np.zeros(N)).w
    rng = np.random.default_rng(2)
    noisy = w + 1e-9 * rng.normal(size=N)
    fixed = enforce_equalities(mats, noisy)
    assert np.abs(mats.A @ fixed - mats.b).max() <= 1e-13 * (1 + np.abs(mats.b).max())
    move = fixed - noisy
    Z = np.linalg.svd(mats.A)[2][mats.A.shape[0]:]  # null-space basis of A
    assert np.abs(Z @ move).max() <= 1e-6 * np.abs(move).max()  # (a move along the null space: ~1)
    th = mats.Sth @ fixed + mats.sth
    assert th[-1] == pytest.approx(0.5, abs=1e-13) and th[29] == pytest.approx(0.4, abs=1e-13)
