"""Motor + gearbox model: exact ZOH against closed forms and an ODE integrator."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from kamambare.errors import InputError
from kamambare.mechanics.motor import build_motor_maps, invert_motor, zoh
from kamambare.robot.params import MotorParams

R = 1.0 / 719.0


def integrate_ode(motor: MotorParams, U: np.ndarray, dt: float, x0: np.ndarray):
    """J θ̈ + B θ̇ = u_j on [t_(j-1), t_j), integrated interval by interval (independent path)."""
    xs = [np.asarray(x0, float)]
    x = xs[0]
    for u in U:
        sol = solve_ivp(lambda t, y: [y[1], (u - motor.B_m * y[1]) / motor.J_m], (0.0, dt), x,
                        method="DOP853", rtol=1e-13, atol=1e-13 * (1 + np.abs(x).max()))
        x = sol.y[:, -1]
        xs.append(x)
    return np.array(xs)


@pytest.mark.parametrize("x", [0.0, 1e-9, 3e-4, 9.99e-4, 1e-3, 0.0135, 0.0499, 0.05, 0.37, 4.0, 60.0])
def test_zoh_closed_form_against_the_matrix_exponential(x):
    """zoh's closed form against scipy's expm of the augmented matrix [[Ā, B̄], [0, 0]] dt, across
    a = B_m/J_m dt from 0 through the series branch (x < motor.SERIES_BELOW = 0.05) to a rotor settled within dt."""
    import scipy.linalg

    from kamambare.mechanics.motor import continuous_matrices

    dt = 0.37
    m = MotorParams(J_m=2e-5, B_m=x * 2e-5 / dt)
    A, B = continuous_matrices(m)
    M = np.zeros((3, 3))
    M[:2, :2], M[:2, 2] = A * dt, B * dt
    E = scipy.linalg.expm(M)
    Ad, Bd = zoh(m, dt)
    np.testing.assert_allclose(Ad, E[:2, :2], rtol=1e-13, atol=1e-16)
    np.testing.assert_allclose(Bd, E[:2, 2], rtol=1e-12)


def test_zoh_without_friction_is_double_integrator():
    m = MotorParams(J_m=1e-5, B_m=0.0)
    Ad, Bd = zoh(m, 0.6)
    np.testing.assert_allclose(Ad, [[1, 0.6], [0, 1]], atol=1e-15)
    np.testing.assert_allclose(Bd, [0.36 / 2e-5, 0.6 / 1e-5], rtol=1e-13)


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 10_000), st.sampled_from([1e-3, 5e-6]))
def test_stacked_maps_match_ode(seed, J_m):
    rng = np.random.default_rng(seed)
    m = MotorParams(J_m=J_m)
    N, dt = 12, 0.6
    maps = build_motor_maps(m, R, N, dt)
    U = rng.normal(scale=1e-5, size=N)
    x0 = np.array([rng.normal() / R, 0.0])
    th, dth, ddth = maps.simulate(U, x0)
    ref = integrate_ode(m, U, dt, x0)
    scale = np.abs(ref).max(axis=0)
    np.testing.assert_allclose(th, ref[:, 0], rtol=0, atol=1e-10 * scale[0])
    np.testing.assert_allclose(dth, ref[:, 1], rtol=0, atol=1e-10 * scale[1])
    # left-limit acceleration at t_j: derivative of the ODE solution just before t_j
    j = N // 2
    h = 1e-6 * dt
    before = integrate_ode(m, [U[j - 1]], dt - h, ref[j - 1])[-1]
    fd = (ref[j, 1] - before[1]) / h
    assert abs(ddth[j - 1] - fd) <= 1e-4 * (abs(fd) + abs(U).max() / J_m)


def test_invert_motor_recovers_input():
    m = MotorParams(J_m=5e-6)
    N, dt = 40, 1.5
    maps = build_motor_maps(m, R, N, dt)
    rng = np.random.default_rng(1)
    U = rng.normal(scale=1e-4, size=N)
    th, dth, ddth = maps.simulate_joint(U, 0.2)
    tau = rng.normal(size=N)
    ser = invert_motor(m, R, dth[1:], ddth, tau)
    np.testing.assert_allclose(ser.u, U, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(ser.current, (U + R * tau) / m.K_m, rtol=1e-9)
    np.testing.assert_allclose(ser.voltage, m.R_a * ser.current + m.K_b * dth[1:] / R, rtol=1e-12)


def test_bad_motor_parameters_raise():
    with pytest.raises(InputError, match="J_m"):
        zoh(MotorParams(J_m=0.0), 0.1)
    with pytest.raises(InputError, match="dt"):
        zoh(MotorParams(), -1.0)


def test_the_simulators_substep_propagators_are_the_matrix_exponential():
    """mechanics.simulation.zoh_propagators (built from zoh's closed form) against scipy's expm of
    [[A, b], [0, 0]] k h, k = 0..S−1 (the identity at k = 0)."""
    import scipy.linalg

    from kamambare.mechanics.simulation import zoh_propagators

    m = MotorParams(J_m=5e-6, B_m=2e-6)
    h, S = 0.01, 20
    M = np.zeros((3, 3))
    M[0, 1], M[1, 1], M[1, 2] = 1.0, -m.B_m / m.J_m, 1.0 / m.J_m
    P = zoh_propagators(m, h, S)
    for k in range(S):
        np.testing.assert_allclose(P[k], scipy.linalg.expm(M * k * h)[:2], rtol=1e-12, atol=1e-15)
