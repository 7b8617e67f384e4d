"""Shared fixtures: a genuine small planned-looking cycle built from the model, not the planner.

``synthetic_stages`` makes two swing stages (legs 2 then 4) with the platform fixed at the
default stance: a minimum-jerk motion of q1, q2 (up and back down) and q3 of the swinging leg;
joint-side load torques from Pinocchio's RNEA on the whole robot with the platform fixed;
the motor series from the motor model of ch. 5 (θ_m = θ / r, u = J_m θ̈_m + B_m θ̇_m,
τ_m = u + r τ, i_a = τ_m / K_m, V_a = R_a i_a + K_b θ̇_m), and the holding motors of the
grounded legs from the same RNEA (θ̇_m = 0: i = r τ / K_m).  It is data with the shapes and
physics of a plan, for the results / plots / replay tests.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from kamambare.optimise.stage_result import JointSeries, StageResult
from kamambare.robot.model import build_fixed_platform_model, build_robot_model, robot_configuration
from kamambare.robot.params import MotorParams

STANCE = np.tile([0.0, 0.5, -2.07, 0.0], 4)
P0 = np.array([0.0, 0.0, 0.256])


def _minjerk(T: float, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    s = t / T
    return (10 * s**3 - 15 * s**4 + 6 * s**5,
            (30 * s**2 - 60 * s**3 + 30 * s**4) / T,
            (60 * s - 180 * s**2 + 120 * s**3) / T**2)


def _bump(T: float, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(1 - cos 2π t/T)/2 and its derivatives: 0 → 1 → 0 with zero end velocities."""
    w = 2 * np.pi / T
    return (1 - np.cos(w * t)) / 2, w * np.sin(w * t) / 2, w**2 * np.cos(w * t) / 2


def make_swing(leg: int, start: np.ndarray, t_f: float = 6.0, N: int = 30,
               motor: MotorParams | None = None, r: float = 1 / 719.0,
               name: str | None = None) -> tuple[StageResult, np.ndarray]:
    """A swing of ``leg`` from the 16 joint angles ``start``; returns the stage and the end angles."""
    motor = MotorParams() if motor is None else motor
    fixed = build_fixed_platform_model()
    fdata = fixed.createData()
    t = np.linspace(0.0, t_f, N + 1)
    i0 = 4 * (leg - 1)
    delta = np.array([0.25, 0.0, 0.0, 0.0])  # q1 turns; q2 lifts and returns (below)
    s, ds, dds = _minjerk(t_f, t)
    b, db, ddb = _bump(t_f, t)
    th = np.repeat(start[None, :], N + 1, axis=0)
    dth = np.zeros_like(th)
    ddth = np.zeros_like(th)
    for k in range(3):
        th[:, i0 + k] = start[i0 + k] + delta[k] * s
        dth[:, i0 + k] = delta[k] * ds
        ddth[:, i0 + k] = delta[k] * dds
    th[:, i0 + 1] += 0.3 * b  # lift with q2
    dth[:, i0 + 1] += 0.3 * db
    ddth[:, i0 + 1] += 0.3 * ddb
    tau = np.array([pin.rnea(fixed, fdata, th[j], dth[j], ddth[j]) for j in range(N + 1)])
    q = np.array([robot_configuration(P0, np.eye(3), th[j]) for j in range(N + 1)])
    v = np.hstack([np.zeros((N + 1, 6)), dth])
    a = np.hstack([np.zeros((N, 6)), ddth[1:]])
    joints = []
    for k in range(4):
        c = i0 + k
        dthm = dth[1:, c] / r
        u = motor.J_m * ddth[1:, c] / r + motor.B_m * dthm
        cur = (u + r * tau[1:, c]) / motor.K_m
        joints.append(JointSeries(
            name=f"leg{leg}_q{k + 1}", role="independent", I_max=2.8, theta_min=-3.0, theta_max=3.0,
            theta=th[:, c].copy(), dtheta=dth[:, c].copy(), ddtheta=ddth[1:, c].copy(), u=u,
            tau_load=tau[1:, c].copy(), current=cur, voltage=motor.R_a * cur + motor.K_b * dthm))
    grounded = tuple(sorted({1, 2, 3, 4} - {leg, (leg + 1) % 4 + 1}))
    hold_cols = [4 * (g - 1) + k for g in grounded for k in range(4)]
    hold_tau = tau[1:, hold_cols]
    hold_cur = r * hold_tau / motor.K_m
    stage = StageResult(
        name=name or f"II (l={leg})", kind="swing", legs=(leg,), grounded=grounded,
        method="fixed-point", t_f=t_f, N=N, iterations=4, converged=True,
        residual_history=[1.0, 1e-2, 1e-5, 1e-9], lipschitz_bound=float("nan"),
        t_proc_s=0.01, q=q, v=v, a=a, joints=joints, holding_torque=hold_tau,
        holding_current=hold_cur, holding_joule_energy_J=float(motor.R_a * np.sum(hold_cur**2) * t_f / N),
    )
    return stage, th[-1].copy()


@pytest.fixture(scope="session")
def synthetic_stages() -> list[StageResult]:
    s1, end1 = make_swing(2, STANCE)
    s2, _ = make_swing(4, end1, t_f=8.0, N=40)
    return [s1, s2]


def stance_grips() -> np.ndarray:
    """World gripper points A_1..A_4 of STANCE with the platform at P0 (Pinocchio FK)."""
    from kamambare.robot.model import leg_index

    model = build_robot_model()
    data = model.createData()
    pin.framesForwardKinematics(model, data, robot_configuration(P0, np.eye(3), STANCE))
    return np.array([data.oMf[leg_index(model, leg).frame_A].translation for leg in (1, 2, 3, 4)])


@pytest.fixture(scope="session")
def synthetic_scenario():
    """A scenario whose start stance is the synthetic stages' (tests must not depend on the
    packaged default scenario's numbers, which the planner's owner tunes)."""
    from kamambare.gait.scenario import parse_scenario

    g = stance_grips()
    grips = "\n".join(f"leg{k + 1} = [{float(g[k, 0])!r}, {float(g[k, 1])!r}, {float(g[k, 2])!r}]" for k in range(4))
    text = f"""
schema = "kamambare.scenario/1"
description = "synthetic: two swings from the stance of tests/conftest.py"
[start]
platform_position = [{float(P0[0])!r}, {float(P0[1])!r}, {float(P0[2])!r}]
[start.grips]
{grips}
[[stages]]
name = "II (l=2)"
kind = "swing"
leg = 2
t_f = 6.0
grip_target = [0.0, 0.0, 0.0]
[[stages]]
name = "II (l=4)"
kind = "swing"
leg = 4
t_f = 8.0
grip_target = [0.0, 0.0, 0.0]
"""
    return parse_scenario(text, "<synthetic>")


@pytest.fixture(scope="session")
def robot_model() -> pin.Model:
    return build_robot_model()
