"""The plan run as the thesis's layered control would (fig. 6.26): planned current as feedforward,
a joint PID on the planned trajectory, the leg simulated by Pinocchio's forward dynamics (ABA).

Plant (joint side, rotor reflected through the gearbox, from (5.6) with θ_m = θ / r):
    (M(q) + J_m/r² I) q̈ + h(q, q̇) + (B_m/r²) q̇ = (K_m / r) i,
with J_m/r² as ``model.armature`` (ABA accounts for it) and the damping applied as a torque.
Between grid points the reference is the exact ZOH motion under the planned u_j, and the
feedforward current is i_ff(t) = (u_j + r τ_ref(t)) / K_m (the plan's current, which the plan
samples at t_j).  RK4 with a step 20× finer than Δt.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
import scipy.linalg
from optimiser_swing import R, swing_problem

from kamambare.mechanics.loads import SwingLoad
from kamambare.optimise.method import solve_stage
from kamambare.robot.model import build_leg_model

SUB = 20


class Reference:
    """Planned joint θ, θ̇, θ̈ at t_j + k h (exact ZOH between samples, k = 0..SUB−1)."""

    def __init__(self, p, s):
        m = p.motor
        self.p, self.s = p, s
        h = p.dt / SUB
        A = np.array([[0.0, 1.0], [0.0, -m.B_m / m.J_m]])
        self.E = []
        for k in range(SUB):
            M = np.zeros((3, 3))
            M[:2, :2] = A * k * h
            M[:2, 2] = np.array([0.0, 1.0 / m.J_m]) * k * h
            self.E.append(scipy.linalg.expm(M))

    def at(self, j, k):
        m, s = self.p.motor, self.s
        E = self.E[k]
        u = s.u[j]
        x0 = np.vstack([s.theta[j] / R, s.dtheta[j] / R])  # (2, 3)
        x = E[:2, :2] @ x0 + E[:2, 2:3] * u[None, :]
        th, dth = R * x[0], R * x[1]
        ddth = R * (u - m.B_m * x[1]) / m.J_m
        return th, dth, ddth, u


def simulate(p, s, bandwidth=2.0):
    """Closed loop with a PID tuned to ``bandwidth`` [rad/s] on the reflected inertia."""
    m = p.motor
    inertia = m.J_m / R**2 + 0.05  # reflected rotor + a bound on the links' own inertia [kg m²]
    gain = R / m.K_m  # A per N m at the joint
    kp = inertia * bandwidth**2 * gain
    kd = 2.0 * inertia * bandwidth * gain
    ki = 0.1 * bandwidth * kp
    full = build_leg_model(2)
    model = pin.buildReducedModel(full, [full.getJointId("leg2_q4")], np.zeros(4))
    model.armature = np.full(3, m.J_m / R**2)
    data = model.createData()
    rdata = build_leg_model(2).createData()
    rmodel = build_leg_model(2)
    h = p.dt / SUB
    steps = p.N * SUB

    ref = Reference(p, s)

    def ff_current(k):
        th, dth, ddth, u = ref.at(k // SUB, k % SUB)
        tau = pin.rnea(rmodel, rdata, np.r_[th, 0], np.r_[dth, 0], np.r_[ddth, 0])[:3]
        return (u + R * tau) / m.K_m, th, dth

    def accel(q, v, i):
        torque = m.K_m * i / R - (m.B_m / R**2) * v
        return pin.aba(model, data, q, v, torque)

    q = s.theta[0].copy()
    v = np.zeros(3)
    integ = np.zeros(3)
    errs, ffs, fbs = [], [], []
    for k in range(steps):
        iff, th_ref, dth_ref = ff_current(k)
        e = th_ref - q
        ed = dth_ref - v
        ifb = kp * e + kd * ed + ki * integ
        i = iff + ifb  # held over the step (the controller's sample-and-hold)
        errs.append(np.abs(e).max())
        ffs.append(iff)
        fbs.append(ifb)
        # RK4 on the plant with the current held
        k1q, k1v = v, accel(q, v, i)
        k2q, k2v = v + 0.5 * h * k1v, accel(q + 0.5 * h * k1q, v + 0.5 * h * k1v, i)
        k3q, k3v = v + 0.5 * h * k2v, accel(q + 0.5 * h * k2q, v + 0.5 * h * k2v, i)
        k4q, k4v = v + h * k3v, accel(q + h * k3q, v + h * k3v, i)
        q = q + h / 6 * (k1q + 2 * k2q + 2 * k3q + k4q)
        v = v + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
        integ += h * e
    errs.append(np.abs(s.theta[-1] - q).max())
    return np.array(errs), np.array(ffs), np.array(fbs), q


@pytest.mark.parametrize("J_m,method", [(1e-3, "fixed-point"), (5e-6, "coupled")])
def test_plan_tracks_through_forward_dynamics(J_m, method):
    p = swing_problem(J_m=J_m)
    s = solve_stage(p, SwingLoad(2), method=method)
    errs, ffs, fbs, q_end = simulate(p, s)
    assert errs.max() <= 1e-3
    rms_ff = np.sqrt(np.mean(ffs**2))
    rms_fb = np.sqrt(np.mean(fbs**2))
    assert rms_fb <= 0.05 * rms_ff, (rms_fb, rms_ff)
    np.testing.assert_allclose(q_end, [0.3, 0.6, -2.17], atol=1e-3)


def test_a_wrong_feedforward_sign_is_caught():
    """The same loop with i = (u − r τ)/K_m (the printed (5.23)) needs a large feedback: the test can fail."""
    p = swing_problem(J_m=1e-3)
    s = solve_stage(p, SwingLoad(2), method="fixed-point")
    wrong = type(s)(**{**s.__dict__})
    wrong.u = s.u - 2 * R * s.tau  # so that (u' + rτ)/K_m = (u − rτ)/K_m
    errs, ffs, fbs, _ = simulate(p, wrong)
    assert np.sqrt(np.mean(fbs**2)) > 0.05 * np.sqrt(np.mean(ffs**2)) or errs.max() > 1e-3
