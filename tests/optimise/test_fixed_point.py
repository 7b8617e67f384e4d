"""The thesis's outer loop: convergence, self-consistency, re-integration, certificate."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from optimiser_swing import R, swing_problem
from scipy.integrate import solve_ivp

from kamambare.errors import NotConvergedError
from kamambare.mechanics.loads import SwingLoad
from kamambare.optimise.certificate import map_jacobian
from kamambare.optimise.fixed_point import solve_fixed_point
from kamambare.optimise.method import solve_stage
from kamambare.optimise.qp import build_stage_qps
from kamambare.optimise.solution import trajectory_from_w
from kamambare.robot.model import build_leg_model

XI = 1e-7


@pytest.fixture(scope="module")
def converged():
    p = swing_problem(J_m=1e-3)
    return p, solve_fixed_point(p, SwingLoad(2), xi=XI)


def independent_torques(theta, dtheta, ddtheta):
    """τ = M(q) q̈ + h(q, q̇) with CRBA and nonLinearEffects (not RNEA), q4 locked at 0."""
    model = build_leg_model(2)
    data = model.createData()
    out = []
    for th, dth, ddth in zip(theta, dtheta, ddtheta):
        q = np.r_[th, 0.0]
        v = np.r_[dth, 0.0]
        a = np.r_[ddth, 0.0]
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        out.append((M @ a + pin.nonLinearEffects(model, data, q, v))[:3])
    return np.array(out)


def reintegrate(p, u, theta0):
    """θ, θ̇ joint side from the piecewise-constant u by solve_ivp (independent of the ZOH maps)."""
    m = p.motor
    dt = p.dt
    x = np.array([theta0 / R, 0.0])
    xs = [x]
    for uj in u:
        sol = solve_ivp(lambda t, y: [y[1], (uj - m.B_m * y[1]) / m.J_m], (0, dt), x,
                        method="DOP853", rtol=1e-13, atol=1e-12)
        x = sol.y[:, -1]
        xs.append(x)
    xs = np.array(xs)
    return R * xs[:, 0], R * xs[:, 1]


def test_converges_like_the_thesis(converged):
    p, s = converged
    assert s.converged and s.method == "fixed-point"
    assert 3 <= s.iterations <= 25  # the thesis reports 5-20
    assert s.residual_history[-1] <= XI
    assert all(b < a for a, b in zip(s.residual_history, s.residual_history[1:]))


def test_self_consistent(converged):
    p, s = converged
    tau = independent_torques(s.theta[1:], s.dtheta[1:], s.ddtheta)
    assert np.abs(tau - s.tau).max() <= XI
    np.testing.assert_allclose(s.current, (s.u + R * tau) / p.motor.K_m, atol=1e-6)


def test_reintegration_terminal_conditions_and_limits(converged):
    p, s = converged
    for b, js in enumerate(p.joints):
        th, dth = reintegrate(p, s.u[:, b], js.theta0)
        assert np.abs(th - s.theta[:, b]).max() <= 1e-9
        assert np.abs(dth - s.dtheta[:, b]).max() <= 1e-9
        assert abs(th[-1] - js.theta_target) <= 1e-9
        assert abs(dth[-1]) <= 1e-9
        for k, value in js.via_points:
            assert abs(th[k] - value) <= 1e-9
        assert th.min() >= js.theta_min - 1e-9 and th.max() <= js.theta_max + 1e-9
    assert np.abs(s.current).max() <= 2.8 + 1e-9
    V = p.motor.R_a * s.current + p.motor.K_b * s.dtheta[1:] / R
    np.testing.assert_allclose(V, s.voltage, rtol=1e-12, atol=1e-12)
    assert np.abs(V).max() <= 12.0


def test_energy_is_joule_loss_of_the_currents(converged):
    p, s = converged
    i = s.current
    assert s.energy.joule_J == pytest.approx(p.motor.R_a * np.sum(i**2) * p.dt, rel=1e-12)
    assert s.energy.charge_Ah == pytest.approx(np.abs(i).sum() * p.dt / 3600, rel=1e-12)
    assert s.energy.battery_share == pytest.approx(s.energy.charge_Ah / 14.0)


def fixed_point_map(p, load, mats, qps, T):
    W = np.column_stack([qp.solve(T[:, b]).w for b, qp in enumerate(qps)])
    th, dth, ddth = trajectory_from_w(mats, W)
    return load.torques(th[1:], dth[1:], ddth)


def test_certificate_jacobian_matches_finite_differences(converged):
    p, s = converged
    load = SwingLoad(2)
    mats, qps = build_stage_qps(p)
    T = s.tau
    sols = [qp.solve(T[:, b]) for b, qp in enumerate(qps)]
    J = map_jacobian(mats, sols, T, load)
    rng = np.random.default_rng(0)
    for _ in range(3):
        d = rng.normal(size=T.shape)
        eps = 1e-4
        fp = fixed_point_map(p, load, mats, qps, T + eps * d)
        fm = fixed_point_map(p, load, mats, qps, T - eps * d)
        fd = ((fp - fm) / (2 * eps)).T.reshape(-1)  # joint-major like the Jacobian
        lin = J @ d.T.reshape(-1)
        assert np.abs(fd - lin).max() <= 1e-5 * (1 + np.abs(lin).max())


def test_spectral_radius_predicts_the_observed_contraction(converged):
    _, s = converged
    assert s.spectral_radius < 1
    assert s.observed_ratio == pytest.approx(s.spectral_radius, rel=0.1)
    # the thesis's α (Frobenius) bounds ρ from above
    assert s.lipschitz_bound >= s.spectral_radius


def test_small_rotor_inertia_is_reported_not_hidden():
    p = swing_problem(J_m=5e-6)
    s = solve_fixed_point(p, SwingLoad(2), xi=XI, max_iterations=60)
    assert not s.converged
    assert s.spectral_radius > 1 and s.lipschitz_bound > 1
    with pytest.raises(NotConvergedError) as e:
        solve_stage(p, SwingLoad(2), method="fixed-point", max_iterations=60)
    assert "II (l=2)" in str(e.value) and "fixed point" in str(e.value)


def test_finite_difference_mixin_matches_exact_rnea_derivatives():
    from kamambare.mechanics.loads import FiniteDifferenceDerivatives

    exact = SwingLoad(2)

    class TorquesOnly(FiniteDifferenceDerivatives):
        joint_names = exact.joint_names

        def torques(self, theta, dtheta, ddtheta):
            return exact.torques(theta, dtheta, ddtheta)

    rng = np.random.default_rng(4)
    th = np.array([0.1, 0.6, -2.17]) + 0.3 * rng.normal(size=(6, 3))
    dth, ddth = rng.normal(size=(6, 3)), rng.normal(size=(6, 3))
    for D_fd, D_ex in zip(TorquesOnly().derivatives(th, dth, ddth), exact.derivatives(th, dth, ddth)):
        np.testing.assert_allclose(D_fd, D_ex, atol=1e-7)
    # and the exact ∂τ/∂θ̈ is the (symmetric) mass matrix of CRBA
    model = build_leg_model(2)
    data = model.createData()
    M = pin.crba(model, data, np.r_[th[0], 0.0])
    M = np.triu(M) + np.triu(M, 1).T
    np.testing.assert_allclose(exact.derivatives(th, dth, ddth)[2][0], M[:3, :3], atol=1e-12)


def test_spectral_radius_equals_all_eigenvalues():
    """ARPACK's largest-modulus eigenvalue against numpy's full spectrum, on a certificate
    Jacobian and on random (non-normal, complex-spectrum) matrices."""
    from kamambare.optimise.certificate import spectral_radius

    p = swing_problem(J_m=5e-6)
    load = SwingLoad(2)
    mats, qps = build_stage_qps(p)
    T = np.zeros((p.N, len(p.joints)))
    J = map_jacobian(mats, [qp.solve(T[:, b], polish=False) for b, qp in enumerate(qps)], T, load)
    rng = np.random.default_rng(3)
    for A in (J, rng.normal(size=(60, 60)), np.triu(rng.normal(size=(40, 40))), rng.normal(size=(5, 5))):
        assert spectral_radius(A) == pytest.approx(np.abs(np.linalg.eigvals(A)).max(), rel=1e-8)


@pytest.mark.parametrize("J_m, runs", [(1e-3, True), (5e-6, False)])
def test_precondition_decides_whether_the_loop_runs(J_m, runs):
    """§6.4: the map's Jacobian at T⁰ = 0 decides.  Where it contracts (heavy rotor) the loop
    runs and converges; where it expands the loop is not run, and running it anyway (the
    forced "fixed-point" method) indeed does not converge."""
    from kamambare.optimise.fixed_point import start_check

    p = swing_problem(J_m=J_m)
    check = start_check(p, SwingLoad(2))
    assert check.contracting is runs
    assert check.frobenius >= check.spectral_radius  # α bounds ρ
    s = solve_stage(p, SwingLoad(2))
    if runs:
        assert s.method == "fixed-point" and s.converged
    else:
        assert s.method == "coupled-sqp" and s.converged
        assert s.fixed_point_info["iterations"] == 0 and "not run" in s.fixed_point_info["reason"]
        assert s.spectral_radius == pytest.approx(check.spectral_radius)
        forced = solve_fixed_point(p, SwingLoad(2), xi=XI, max_iterations=60)
        assert not forced.converged
