"""The drive model's discrete Joule loss against the continuous-time loss of the same ZOH motion.

One joint (RS-540, 719:1, the default drive but for a negligible static band, rest_speed = 1e-9
rad/s, so that the continuous-time truth is the switching model itself) lifts a pendulum-like load
τ = τ₀ + k sin θ + I θ̈ in one dash from rest to rest: on every grid (N = 25 … 200 intervals over
T = 10 s) the ZOH input u_j makes θ̇(t_j) follow the same bump v(t) = v₀ sin²(π t/T), so the motion
converges as N grows, and the dash ends at rest exactly at t_N — as the optimiser's dashes do.
The truth: Σ_j ∫ R_a i(t)² dt with i(t) = (u_j + r φ(θ̇(t)) τ(t))/K_m on the exact ZOH path
(scipy's solve_ivp from each interval's start, 8-point Gauss–Legendre on 4 sub-intervals).

The drive model at the intervals' midpoint state (load_point = "midpoint", the default) is second
order: its error falls 4× per halving of Δt.  At t_j ("end", the thesis's sampling) it is first
order (2× per halving) and larger: the rule is one-sided and the last interval, which brings the
dash to rest, is costed as a static hold (η_back instead of 1/η_fwd).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from kamambare.mechanics.drive import (
    DriveParams,
    MidpointLoad,
    at_load_point,
    drive_torque,
)
from kamambare.mechanics.motor import zoh
from kamambare.robot.params import MotorParams

MOTOR = MotorParams(J_m=5e-6)
R = 1.0 / 719.0
T = 10.0
V0 = 0.3  # [rad/s] the bump's peak joint speed
TAU0, K, INERTIA = 1.0, 0.8, 0.05  # [N m], [N m], [kg m²]
DRIVE = DriveParams(rest_speed=1e-9, smoothing_speed_rad_s=1e-9, smoothing_start=1e-9)


class PendulumLoad:
    joint_names = ("j",)

    def torques(self, theta, dtheta, ddtheta):  # type: ignore[no-untyped-def]
        return TAU0 + K * np.sin(theta) + INERTIA * ddtheta


def zoh_dash(N: int):  # type: ignore[no-untyped-def]
    """(θ, θ̇ (N+1,), θ̈(t_j⁻) (N,), u (N,)) joint side / motor side u, θ̇(t_j) = v(t_j) exactly."""
    dt = T / N
    A, B = zoh(MOTOR, dt)
    t = np.linspace(0.0, T, N + 1)
    v = V0 * np.sin(np.pi * t / T) ** 2
    v[-1] = 0.0
    x = np.zeros(2)  # motor side (θ_m, θ̇_m), from rest at θ = 0
    th, dth, u = [0.0], [0.0], []
    for j in range(1, N + 1):
        uj = (v[j] / R - A[1] @ x) / B[1]
        x = A @ x + B * uj
        u.append(uj)
        th.append(R * x[0])
        dth.append(R * x[1])
    u = np.array(u)
    dth = np.array(dth)
    ddth = R * (u - MOTOR.B_m * dth[1:] / R) / MOTOR.J_m
    return np.array(th), dth, ddth, u


def truth(th, dth, u, drive) -> float:  # type: ignore[no-untyped-def]
    N = len(u)
    dt = T / N
    m = MOTOR
    xg, wg = np.polynomial.legendre.leggauss(8)
    sub = 4
    total = 0.0
    load = PendulumLoad()
    for j in range(N):
        f = lambda t, x, uj=u[j]: [x[1], (uj - m.B_m * x[1]) / m.J_m]
        s = solve_ivp(f, (0.0, dt), [th[j] / R, dth[j] / R], method="DOP853", rtol=1e-12, atol=1e-14,
                      dense_output=True)
        for k in range(sub):
            a, b = k * dt / sub, (k + 1) * dt / sub
            ts = 0.5 * (b - a) * (xg + 1.0) + a
            y = s.sol(ts)
            dd = (u[j] - m.B_m * y[1]) / m.J_m
            tau = load.torques(R * y[0], R * y[1], R * dd)
            i = (u[j] + R * drive_torque(tau, R * y[1], drive)[0]) / m.K_m
            total += 0.5 * (b - a) * float(wg @ (m.R_a * i * i))
    return total


def model(th, dth, ddth, u, drive) -> float:  # type: ignore[no-untyped-def]
    """The drive model's Σ R_a i_j² Δt (the exact switching map, where ``drive.load_point`` says)."""
    N = len(u)
    dt = T / N
    at = at_load_point(PendulumLoad(), drive, MOTOR, dt)
    x = (th[1:, None], dth[1:, None], ddth[:, None])
    if isinstance(at, MidpointLoad):
        x = at.state(*x)
    tau = PendulumLoad().torques(*x)
    i = (u[:, None] + R * drive_torque(tau, x[1], drive)[0]) / MOTOR.K_m
    return float(MOTOR.R_a * (i * i).sum() * dt)


@pytest.fixture(scope="module")
def errors():
    out = {"midpoint": [], "end": []}
    for N in (25, 50, 100, 200):
        th, dth, ddth, u = zoh_dash(N)
        for point, errs in out.items():
            d = replace(DRIVE, load_point=point)
            e_true = truth(th, dth, u, d)
            errs.append((model(th, dth, ddth, u, d) - e_true) / e_true)
    return out


def test_the_midpoint_model_is_second_order(errors):
    e = np.abs(np.array(errors["midpoint"]))
    ratios = e[:-1] / e[1:]
    assert np.all(ratios > 3.5), (e, ratios)
    assert e[1] < 2e-3  # at N = 50 (Δt = 0.2 s, as the default cycle's stage I at N = 200)


def test_the_end_sampled_model_is_first_order_and_worse(errors):
    e = np.abs(np.array(errors["end"]))
    ratios = e[:-1] / e[1:]
    assert np.all((ratios > 1.6) & (ratios < 2.6)), (e, ratios)
    assert np.all(e > 10 * np.abs(np.array(errors["midpoint"])))


def test_the_midpoint_state_is_the_zoh_path():
    """midpoint_matrix against solve_ivp from each interval's start (another route to the state)."""
    th, dth, ddth, u = zoh_dash(40)
    dt = T / 40
    at = at_load_point(PendulumLoad(), DRIVE, MOTOR, dt)
    mid = at.state(th[1:], dth[1:], ddth)
    m = MOTOR
    for j in (0, 7, 39):
        f = lambda t, x, uj=u[j]: [x[1], (uj - m.B_m * x[1]) / m.J_m]
        y = solve_ivp(f, (0.0, 0.5 * dt), [th[j] / R, dth[j] / R], rtol=1e-12, atol=1e-14).y[:, -1]
        assert mid[0][j] == pytest.approx(R * y[0], abs=1e-10)
        assert mid[1][j] == pytest.approx(R * y[1], abs=1e-10)
        assert mid[2][j] == pytest.approx(R * (u[j] - m.B_m * y[1]) / m.J_m, rel=1e-8)
