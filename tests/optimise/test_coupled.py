"""The safeguarded coupled solver, total-current caps, dependent joints and the t_f rule."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest
from optimiser_swing import R, swing_problem
from scipy.linalg import null_space

from kamambare.errors import LimitsError
from kamambare.mechanics.loads import SwingLoad
from kamambare.mechanics.motor import build_motor_maps, invert_motor
from kamambare.optimise.coupled import solve_coupled
from kamambare.optimise.method import solve_stage
from kamambare.optimise.stage_result import JointSeries
from kamambare.optimise.tf_rule import dependent_violation, with_t_f_rule
from kamambare.robot.model import build_leg_model


class IndependentEnergy:
    """Joule loss of the stage as a function of the rotor inputs u (N, n), built only from the
    motor maps and CRBA + nonLinearEffects (not the optimiser's code paths)."""

    def __init__(self, p):
        self.p = p
        self.maps = build_motor_maps(p.motor, R, p.N, p.dt)
        self.model = build_leg_model(2)
        self.data = self.model.createData()

    def trajectory(self, u):
        cols = [self.maps.simulate_joint(u[:, b], js.theta0) for b, js in enumerate(self.p.joints)]
        th = np.column_stack([c[0] for c in cols])
        dth = np.column_stack([c[1] for c in cols])
        ddth = np.column_stack([c[2] for c in cols])
        return th, dth, ddth

    def __call__(self, u):
        th, dth, ddth = self.trajectory(u)
        tau = []
        for q, v, a in zip(th[1:], dth[1:], ddth):
            q4, v4, a4 = np.r_[q, 0], np.r_[v, 0], np.r_[a, 0]
            M = pin.crba(self.model, self.data, q4)
            M = np.triu(M) + np.triu(M, 1).T
            tau.append((M @ a4 + pin.nonLinearEffects(self.model, self.data, q4, v4))[:3])
        i = (u + R * np.array(tau)) / self.p.motor.K_m
        return self.p.motor.R_a * np.sum(i**2) * self.p.dt

    def equality_rows(self, active_window=()):
        """Rows (in u, joint-major) of θ(t_N), θ̇(t_N), via-points and the given active window samples."""
        N, n = self.p.N, len(self.p.joints)
        rows = []
        for b, js in enumerate(self.p.joints):
            for vec in [self.maps.F[-1], self.maps.G[-1]] + [self.maps.F[k - 1] for k, _ in js.via_points]:
                r = np.zeros(n * N)
                r[b * N:(b + 1) * N] = vec
                rows.append(r)
        for b, j in active_window:
            r = np.zeros(n * N)
            r[b * N:(b + 1) * N] = self.maps.F[j]
            rows.append(r)
        return np.array(rows)


def directional_derivatives(E, u, dirs, eps):
    out = []
    for d in dirs:
        D = d.reshape(u.shape[1], u.shape[0]).T
        out.append((E(u + eps * D) - E(u - eps * D)) / (2 * eps))
    return np.array(out)


@pytest.fixture(scope="module")
def compared():
    """auto with compare (J_m = 1e-3: the map contracts): the fixed point is the plan, the coupled
    optimum is reported beside it; that optimum again, by the SQP from the fixed point."""
    p = swing_problem(J_m=1e-3)
    fp = solve_stage(p, SwingLoad(2), compare=True)
    return p, solve_coupled(p, SwingLoad(2), W0=fp.w), fp


def test_coupled_optimum_is_lower_than_the_fixed_point(compared):
    p, s, fp = compared
    assert fp.method == "fixed-point" and fp.converged
    assert s.converged and s.method == "coupled-sqp"
    # the fixed point is an equilibrium of per-joint problems, not the coupled optimum
    assert s.energy.joule_J < fp.energy.joule_J * (1 - 1e-3)
    assert fp.coupled_energy is not None and fp.coupled_energy.joule_J == pytest.approx(s.energy.joule_J, rel=1e-12)
    assert any("coupled SQP from the fixed point" in n for n in fp.notes)


def test_coupled_optimum_is_stationary_on_the_constraint_manifold(compared):
    p, s, _ = compared
    E = IndependentEnergy(p)
    assert E(s.u) == pytest.approx(s.energy.joule_J, rel=1e-9)
    # no inequality is active here: the gradient must vanish on the null space of the equalities
    assert np.abs(s.current).max() < 2.0 and np.abs(s.voltage).max() < 10.0
    for b, js in enumerate(p.joints):
        assert s.theta[1:-1, b].min() > js.theta_min + 1e-3 and s.theta[1:-1, b].max() < js.theta_max - 1e-3
    Z = null_space(E.equality_rows())
    rng = np.random.default_rng(0)
    scale = np.abs(s.u).max()
    tangent = [Z @ rng.normal(size=Z.shape[1]) for _ in range(4)]
    tangent = [t / np.abs(t).max() * scale for t in tangent]
    eps = 1e-3
    dd = directional_derivatives(E, s.u, tangent, eps)
    # the same size of step along a non-tangent direction changes the energy at first order: reference
    ref = directional_derivatives(E, s.u, [np.abs(t) for t in tangent[:1]], eps)
    assert np.abs(dd).max() <= 1e-5 * abs(ref[0])


@pytest.fixture(scope="module")
def small_rotor():
    p = swing_problem(J_m=5e-6)
    return p, solve_stage(p, SwingLoad(2))


def test_auto_falls_back_to_the_coupled_method_when_the_map_does_not_contract(small_rotor):
    p, s = small_rotor
    assert s.method == "coupled-sqp" and s.converged
    assert s.fixed_point_info["converged"] is False
    assert s.spectral_radius > 1


def test_coupled_solution_meets_terminal_conditions_and_limits(small_rotor):
    p, s = small_rotor
    E = IndependentEnergy(p)
    th, dth, _ = E.trajectory(s.u)
    np.testing.assert_allclose(th, s.theta, atol=1e-9)
    for b, js in enumerate(p.joints):
        assert abs(th[-1, b] - js.theta_target) <= 1e-9 and abs(dth[-1, b]) <= 1e-9
        for k, value in js.via_points:
            assert abs(th[k, b] - value) <= 1e-9
        assert th[:, b].min() >= js.theta_min - 1e-9 and th[:, b].max() <= js.theta_max + 1e-9
    assert np.abs(s.current).max() <= 2.8 + 1e-9 and np.abs(s.voltage).max() <= 12 + 1e-9
    assert E(s.u) == pytest.approx(s.energy.joule_J, rel=1e-9)


def test_coupled_solution_with_active_window_is_stationary(small_rotor):
    p, s = small_rotor
    E = IndependentEnergy(p)
    active = [(b, j) for b, js in enumerate(p.joints) for j in range(p.N - 1)
              if min(s.theta[j + 1, b] - js.theta_min, js.theta_max - s.theta[j + 1, b]) < 1e-9]
    assert active, "this case is meant to have the window active"
    Z = null_space(E.equality_rows(active))
    rng = np.random.default_rng(1)
    scale = np.abs(s.u).max()
    tangent = [Z @ rng.normal(size=Z.shape[1]) for _ in range(3)]
    tangent = [t / np.abs(t).max() * scale * 1e-2 for t in tangent]
    dd = directional_derivatives(E, s.u, tangent, 1e-2)
    ref = directional_derivatives(E, s.u, [np.abs(tangent[0])], 1e-2)
    assert np.abs(dd).max() <= 1e-4 * abs(ref[0])


def test_total_current_cap_is_met(compared):
    p0, s0, _ = compared
    peak = s0.energy.peak_total
    p = swing_problem(J_m=1e-3, cap=0.85 * peak)
    s = solve_stage(p, SwingLoad(2), method="coupled")
    assert s.converged
    assert np.abs(s.current).sum(axis=1).max() <= 0.85 * peak + 1e-8
    assert s.energy.joule_J >= s0.energy.joule_J - 1e-12


def _mirror_dependent(p, sol, bound):
    """A dependent joint moving as 3 × q1, without load: its motor current is inertial."""
    dth, ddth = 3 * sol.dtheta[:, 0], 3 * sol.ddtheta[:, 0]
    ms = invert_motor(p.motor, p.r, dth[1:], ddth, np.zeros(p.N))
    th = 3 * sol.theta[:, 0]
    return JointSeries("leg2_dep", "dependent", bound, th.min() - 1, th.max() + 1, th, dth, ddth, ms.u,
                       np.zeros(p.N), ms.current, ms.voltage)


def _attempt(p, bound=None, **kw):
    def attempt(t_f):
        q = replace(p, t_f=t_f)
        sol = solve_stage(q, SwingLoad(2), method="fixed-point", **kw)
        if bound is None:
            return sol, None
        dep = _mirror_dependent(q, sol, bound)
        return (sol, dep), dependent_violation(dep, q.vmax)
    return attempt


def test_tf_rule_lengthens_until_the_dependent_joint_fits():
    p = swing_problem(J_m=1e-3)
    (_, dep0), t_f, steps = with_t_f_rule(p.t_f, _attempt(p, 10.0), p.name)
    assert not steps and t_f == 60.0
    bound = 0.5 * float(np.abs(dep0.current).max())
    (sol, dep), t_f, steps = with_t_f_rule(p.t_f, _attempt(p, bound), p.name)
    assert steps
    for k, step in enumerate(steps):
        assert step["joint"] == "leg2_dep" and step["limit"] == "current" and step["peak"] > bound
        assert step["bound"] == bound and "leg2_dep" in step["reason"]
        assert step["t_f"] == pytest.approx(60.0 * 1.25 ** (k + 1))
        assert step["t_f_from"] == pytest.approx(60.0 * 1.25 ** k)
    assert t_f == pytest.approx(60.0 * 1.25 ** len(steps)) and sol.problem.t_f == pytest.approx(t_f)
    assert np.abs(dep.current).max() <= bound
    with pytest.raises(LimitsError) as e:
        with_t_f_rule(p.t_f, _attempt(p, bound), p.name, max_factor=t_f / 60.0 / 1.2)
    assert "leg2_dep" in str(e.value) and "current" in str(e.value) and "II (l=2)" in str(e.value)
    assert e.value.context["joint"] == "leg2_dep" and e.value.context["limit"] == "current"


def test_too_short_tf_fails_after_the_rule_naming_joint_and_limit():
    p = swing_problem(J_m=1e-3, t_f=0.5)
    with pytest.raises(LimitsError) as e:
        with_t_f_rule(p.t_f, _attempt(p), p.name, max_factor=2.0)
    msg = str(e.value)
    assert "II (l=2)" in msg and "leg2_q" in msg and "to 0.976562 s" in msg  # 0.5 × 1.25³, the last t_f within ×2
    assert "current" in e.value.context["limit"] or "voltage" in e.value.context["limit"]


def test_auto_with_a_cap_the_fixed_point_breaks_goes_coupled(compared):
    p0, s0, _ = compared
    cap = 0.85 * s0.energy.peak_total
    p = swing_problem(J_m=1e-3, cap=cap)
    s = solve_stage(p, SwingLoad(2))  # auto: the fixed point converges but cannot see the cap
    assert s.method == "coupled-sqp" and s.converged
    assert np.abs(s.current).sum(axis=1).max() <= cap + 1e-8
    with pytest.raises(LimitsError) as e:
        solve_stage(p, SwingLoad(2), method="fixed-point")
    assert "total current cap" in str(e.value) and "II (l=2)" in str(e.value)


def test_structured_lagrangian_curvature_equals_the_generic_assembly():
    from kamambare.optimise.coupled import CoupledSQP
    from kamambare.optimise.qp import build_stage_qps

    p = swing_problem(J_m=5e-6)
    mats, qps = build_stage_qps(p)
    rng = np.random.default_rng(0)
    W = np.column_stack([qp.solve(rng.normal(size=p.N)).w for qp in qps])
    sqp = CoupledSQP(p, SwingLoad(2), mats)
    s = sqp.evaluate(W)
    weights = rng.normal(size=(p.N, 3))
    sqp.structured = True
    fast = sqp.second_order(s, weights)
    sqp.structured = False
    generic = sqp.second_order(s, weights)
    assert np.abs(fast - generic).max() <= 1e-12 * np.abs(generic).max()


def test_load_hessian_matches_finite_differences_of_torques():
    load = SwingLoad(2)
    rng = np.random.default_rng(2)
    N = 4
    th = np.array([0.1, 0.6, -2.17]) + 0.2 * rng.normal(size=(N, 3))
    dth = 0.5 * rng.normal(size=(N, 3))
    ddth = rng.normal(size=(N, 3))
    w = rng.normal(size=(N, 3))
    H = load.weighted_hessian(th, dth, ddth, w)
    x0 = np.hstack([th, dth, ddth])

    def phi(x):  # Σ_a w_a τ_a per sample, from torques only
        return np.sum(w * load.torques(x[:, :3], x[:, 3:6], x[:, 6:]), axis=1)

    h = 1e-4
    for p_ in range(9):
        for q_ in range(9):
            e_p = np.zeros(9); e_p[p_] = h
            e_q = np.zeros(9); e_q[q_] = h
            fd = (phi(x0 + e_p + e_q) - phi(x0 + e_p - e_q) - phi(x0 - e_p + e_q) + phi(x0 - e_p - e_q)) / (4 * h * h)
            np.testing.assert_allclose(H[:, p_, q_], fd, atol=2e-5 * (1 + np.abs(H).max()))


def test_load_hessian_velocity_block_is_the_christoffel_form():
    """SwingLoad's θ̇θ̇ block (the Christoffel form of ∂M/∂θ) against an independent exact one:
    ∂τ/∂θ̇ is linear in θ̇, so differences of Pinocchio's exact ∂τ/∂θ̇ over a unit step in θ̇ are
    exact (no truncation); and its θ–θ̇ block against central differences of ∂τ/∂θ̇ in θ."""
    load = SwingLoad(2)
    rng = np.random.default_rng(7)
    N = 6
    th = np.array([0.1, 0.6, -2.17]) + 0.3 * rng.normal(size=(N, 3))
    dth = 0.7 * rng.normal(size=(N, 3))
    ddth = rng.normal(size=(N, 3))
    w = rng.normal(size=(N, 3))
    H = load.weighted_hessian(th, dth, ddth, w)
    Dv0 = load.derivatives(th, dth, ddth)[1]
    Hvv = np.empty((N, 3, 3))
    Hqv = np.empty((N, 3, 3))
    for c in range(3):
        e = np.zeros(3)
        e[c] = 1.0
        Dv1 = load.derivatives(th, dth + e, ddth)[1]
        Hvv[:, :, c] = np.einsum("ja,jab->jb", w, Dv1 - Dv0)
        h = 1e-5
        Dp = load.derivatives(th + h * e, dth, ddth)[1]
        Dm = load.derivatives(th - h * e, dth, ddth)[1]
        Hqv[:, c, :] = np.einsum("ja,jab->jb", w, Dp - Dm) / (2 * h)  # row θ_c, columns θ̇
    scale = np.abs(Hvv).max()
    assert scale > 1e-3  # the block is not trivially zero
    np.testing.assert_allclose(H[:, 3:6, 3:6], Hvv, rtol=0, atol=1e-6 * scale)
    np.testing.assert_allclose(H[:, 0:3, 3:6], Hqv, rtol=0, atol=1e-6 * np.abs(Hqv).max())
    np.testing.assert_array_equal(H, H.transpose(0, 2, 1))


def test_negative_curvature_flip_equals_the_full_eigendecomposition():
    """The partial (selected-range) eigen-modification against numpy's whole spectrum."""
    from kamambare.optimise.coupled import _flip_negative_curvature

    rng = np.random.default_rng(5)
    X = rng.normal(size=(40, 40))
    Q, _ = np.linalg.qr(X)
    lam = np.r_[-3.0, -1e-3, 0.0, 1e-12, np.linspace(0.5, 20.0, 36)]
    B = (Q * lam) @ Q.T
    eps = 1e-8 * np.linalg.norm(B)
    w, V = np.linalg.eigh(B)
    expected = (V * np.maximum(np.abs(w), eps)) @ V.T
    out = _flip_negative_curvature(B)
    np.testing.assert_allclose(out, expected, atol=1e-10)
    assert np.linalg.eigvalsh(out).min() >= eps * (1 - 1e-6)
    np.testing.assert_array_equal(_flip_negative_curvature(np.eye(3)), np.eye(3))


def test_secant_update_meets_the_secant_condition():
    """Dennis–Gay–Welsch: S⁺ s = y♯ = (Ji⁺ − Ji)ᵀ w exactly, S⁺ symmetric; no update when yᵀs ≤ 0."""
    from kamambare.optimise.coupled import _secant_update

    rng = np.random.default_rng(11)
    n = 12
    S = rng.normal(size=(n, n))
    S = S + S.T
    Ji, Ji1 = np.eye(n) + 0.1 * rng.normal(size=(n, n)), np.eye(n) + 0.1 * rng.normal(size=(n, n))
    w = rng.normal(size=n)
    di = Ji @ (0.01 * rng.normal(size=n))
    step = 0.01 * rng.normal(size=n)
    y = (Ji1 - Ji).T @ w + 2.0 * Ji.T @ di
    if y @ step <= 0:
        step = -step
        di = -di
    out = _secant_update(S, step, Ji1, Ji, w, di)
    np.testing.assert_allclose(out @ step, (Ji1 - Ji).T @ w, atol=1e-10)
    np.testing.assert_allclose(out, out.T, atol=1e-12)
    # a pair with negative curvature along the step is not used
    same = _secant_update(S, step, Ji1, Ji, w, -di - 10 * np.linalg.solve(Ji.T, step))
    assert same is S


def test_a_dense_subproblem_that_proxsuite_cannot_solve_returns_within_its_bound():
    """An ill-conditioned QP (cond(H) = 1e13, 40 two-sided rows, ε_abs = 1e-11), as the turn-90
    example's goal expansion met one: with ProxSuite's default bounds (10 000 outer × 1 500 Newton
    steps) this one takes 1.55 million Newton steps and ≈ 34 s without converging (measured; such a
    solve at nN = 200 ran > 10 min); :func:`dense_qp` must stop it within its bound."""
    from kamambare.optimise.coupled import QP_MAX_ITER, QP_MAX_ITER_IN, dense_qp

    rng = np.random.default_rng(0)
    n = 60
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    H = (Q * np.logspace(-2, 11, n)) @ Q.T
    H = 0.5 * (H + H.T)
    g = 1e3 * rng.standard_normal(n)
    A, b = rng.standard_normal((2, n)), np.zeros(2)
    C = rng.standard_normal((40, n))
    qp = dense_qp(n, 2, 40)
    qp.init(H, g, A, b, C, -0.01 * np.ones(40), 0.01 * np.ones(40), False)
    qp.solve()
    info = qp.results.info
    assert str(info.status).endswith("PROXQP_MAX_ITER_REACHED")  # the case: it is not solvable to 1e-11
    assert info.iter_ext <= QP_MAX_ITER
    assert info.iter <= QP_MAX_ITER * QP_MAX_ITER_IN


@pytest.mark.parametrize("case", ["spread", "one_row"])
def test_the_dense_sqp_stops_at_a_point_whose_rows_are_each_met_to_round_off(monkeypatch, case):
    """The dense SQP's feasibility is the banded one's (the largest row violation ≤ FEAS_TOL, not the ℓ1
    sum): with every iterate given 2000 rows each past by 1e-12 (sum +2e-9) the swing still converges,
    at the unperturbed optimum (1e-12); with one row past by 2e-9 it does not.  With main's test (the sum
    ≤ 1e-9) the "spread" case fails ("line search failed": seen)."""
    from kamambare.optimise import coupled

    p, load = swing_problem(J_m=5e-6, N=40), SwingLoad(2)
    ref = coupled._solve_coupled(p, load, None, 1e-10, 60, None)
    assert ref.converged
    real = coupled.CoupledSQP.evaluate

    def evaluate(self, *a, **k):  # type: ignore[no-untyped-def]
        s = real(self, *a, **k)
        s.viol += 2000 * 1e-12 if case == "spread" else 2e-9
        s.viol_max = max(s.viol_max, 1e-12 if case == "spread" else 2e-9)
        return s

    monkeypatch.setattr(coupled.CoupledSQP, "evaluate", evaluate)
    sol = coupled._solve_coupled(p, load, None, 1e-10, 30 if case == "spread" else 12, None)
    if case == "spread":
        assert sol.converged, sol.notes[-1]
        assert sol.energy.joule_J == pytest.approx(ref.energy.joule_J, rel=1e-12)
    else:
        assert not sol.converged, sol.notes[-1]


@pytest.mark.parametrize("N", [50, 1100])
def test_the_swing_loads_one_pass_equals_torques_and_derivatives_to_the_bit(N, monkeypatch):
    """RneaLoad.load (τ with the derivatives, one closed-form basis: what the SQPs' first trial of a line
    search takes) gives the floats of torques() and derivatives() at the same point, at N below and
    above rnea_trig's BLOCK (1024: the blocked path), and a second point of the same shape after the
    first (the basis kept for one point must not serve another: seen failing with _trig_parts' test
    of the point reduced to its shape); and without the closed form (Pinocchio) the same as well."""
    from kamambare.mechanics import loads

    rng = np.random.default_rng(7)
    for closed in (True, False):
        if not closed and N > 200:
            continue  # (Pinocchio's per-sample loop: the small N suffices)
        monkeypatch.setattr(loads, "CLOSED_FORM", closed)
        load = SwingLoad(2)
        for _ in range(2):
            x = (rng.uniform(-1.0, 1.0, (N, 3)), rng.normal(0.0, 0.3, (N, 3)), rng.normal(0.0, 2.0, (N, 3)))
            one = load.load(*x)
            tau = load.torques(*x)
            D = load.derivatives(*x)
            assert np.array_equal(one.tau, tau)
            assert all(np.array_equal(a, b) for a, b in zip((one.dtau_dq, one.dtau_dv, one.dtau_da), D))
        if closed:
            assert load._use_trig() is not None  # (the closed form's path was the one tested)
