"""Velocity and acceleration kinematics (ch. 3) against Pinocchio, with the thesis's errata."""

import math

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kamambare.errors import InputError
from kamambare.robot.jacobians import (
    euler_rate_matrix,
    euler_rate_matrix_dot,
    euler_rate_matrix_dot_printed,
    leg_acceleration,
    leg_jacobian,
    leg_jacobian_det,
    leg_jacobian_dot,
    leg_jacobian_printed,
    omega_F,
    platform_Jq,
    platform_Jx,
    platform_Jx1,
    platform_Jx_dot,
    thesis_Jq_leg,
    thesis_Jq_leg_det,
    thesis_Jq_leg_dot,
)
from kamambare.robot.kinematics import euler_zyz_angles, euler_zyz_matrix, platform_fk, thesis_angles
from kamambare.robot.model import build_leg_model, build_robot_model, leg_index, robot_configuration

SET = settings(max_examples=120, deadline=None)
angle = st.floats(-math.pi, math.pi, allow_nan=False)
rate = st.floats(-2.0, 2.0, allow_nan=False)
vec4 = lambda s: st.tuples(s, s, s, s).map(np.array)  # noqa: E731
legs = st.sampled_from([1, 2, 3, 4])
LOCAL, LWA = pin.ReferenceFrame.LOCAL, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_LEG = {l: build_leg_model(l) for l in (1, 2, 3, 4)}
_ROBOT = build_robot_model()


# ------------------------------------------------------------------ leg in the air
@SET
@given(legs, vec4(angle))
def test_leg_jacobian_3_33_equals_pinocchio_frame_jacobian(leg, q):
    m = _LEG[leg]
    d = m.createData()
    fA, fE = m.getFrameId(f"leg{leg}_A"), m.getFrameId(f"leg{leg}_E")
    J = pin.computeFrameJacobian(m, d, q, fA, LWA)
    pin.framesForwardKinematics(m, d, q)
    R_OE = d.oMf[fE].rotation
    np.testing.assert_allclose(leg_jacobian(q)[:3], R_OE.T @ J[:3], atol=1e-9)
    assert np.allclose(leg_jacobian(q)[3], [0, 0, 0, 1])


@SET
@given(legs, vec4(angle), vec4(rate), vec4(rate))
def test_leg_acceleration_3_38_equals_pinocchio_classical_acceleration(leg, q, dq, ddq):
    m = _LEG[leg]
    d = m.createData()
    fA, fE = m.getFrameId(f"leg{leg}_A"), m.getFrameId(f"leg{leg}_E")
    pin.forwardKinematics(m, d, q, dq, ddq)
    pin.updateFramePlacements(m, d)
    a = pin.getFrameClassicalAcceleration(m, d, fA, LWA).linear
    R_OE = d.oMf[fE].rotation
    acc = leg_acceleration(q, dq, ddq)
    np.testing.assert_allclose(acc[:3], R_OE.T @ a, atol=1e-9)
    assert acc[3] == pytest.approx(ddq[3], abs=1e-15)


def test_leg_jacobian_dot_is_the_time_derivative():
    rng = np.random.default_rng(1)
    q, dq = rng.uniform(-2, 2, 4), rng.uniform(-1, 1, 4)
    h = 1e-6
    fd = (leg_jacobian(q + h * dq) - leg_jacobian(q - h * dq)) / (2 * h)
    np.testing.assert_allclose(leg_jacobian_dot(q, dq), fd, atol=1e-8)


def test_leg_jacobian_vectorised():
    q = np.random.default_rng(2).uniform(-3, 3, (10, 4))
    np.testing.assert_allclose(leg_jacobian(q), np.array([leg_jacobian(x) for x in q]), atol=0)


@SET
@given(vec4(angle))
def test_det_J_A_closed_form(q):
    assert leg_jacobian_det(q) == pytest.approx(np.linalg.det(leg_jacobian(q)), abs=1e-12)


def test_eq_3_33_printed_entries_are_wrong():
    q = np.array([0.7, 0.4, -1.1, 0.2])
    printed, right = leg_jacobian_printed(q), leg_jacobian(q)
    bad = {(0, 2), (1, 2), (2, 1), (3, 0)}
    for i in range(4):
        for j in range(4):
            if (i, j) in bad:
                assert abs(printed[i, j] - right[i, j]) > 1e-3, (i, j)
            else:
                assert printed[i, j] == pytest.approx(right[i, j], abs=1e-15), (i, j)


def test_eq_3_33_row_4_is_neither_psi_dot_nor_the_gripper_spin():
    """Row 4 prints [c23, 0, 0, 1].  ψ̇ = q̇4 is [0, 0, 0, 1]; the gripper's spin about its
    own axis (Pinocchio, LOCAL angular x) is s23 q̇1 + q̇4: neither is c23 q̇1 + q̇4."""
    leg = 1
    m = _LEG[leg]
    d = m.createData()
    q = np.array([0.3, 0.4, -1.5, 0.2])
    J = pin.computeFrameJacobian(m, d, q, m.getFrameId("leg1_gripper"), LOCAL)
    s23, c23 = math.sin(q[1] + q[2]), math.cos(q[1] + q[2])
    np.testing.assert_allclose(J[3], [s23, 0, 0, 1], atol=1e-12)
    assert abs(c23 - s23) > 0.1


# ------------------------------------------------------------------ platform on a grounded leg
def _grounded(leg, q_leg, A, gamma):
    """Free-flyer configuration with leg ``leg`` gripping at A (weld, yaw γ)."""
    P, R = platform_fk(leg, q_leg, A, gamma)
    J = np.zeros(16)
    J[4 * (leg - 1) : 4 * leg] = q_leg
    return robot_configuration(P, R, J), R


def _closed_chain_velocity(leg, q, dq_leg):
    """Base velocity making the gripper's twist zero, and the full v."""
    m = _ROBOT
    d = m.createData()
    idx = leg_index(m, leg)
    pin.computeJointJacobians(m, d, q)
    pin.updateFramePlacements(m, d)
    JG = pin.getFrameJacobian(m, d, idx.frame_gripper, LOCAL)
    cols = list(idx.idx_v)
    vb = -np.linalg.solve(JG[:, :6], JG[:, cols] @ dq_leg)
    v = np.zeros(m.nv)
    v[:6] = vb
    v[cols] = dq_leg
    return v, d, idx


@SET
@given(legs, vec4(angle), vec4(rate), st.floats(-1, 1), angle)
def test_Jq_3_8_and_Jx_3_11_equal_pinocchio_on_a_welded_leg(leg, q_leg, dq, ax, gamma):
    A = np.array([ax, -ax / 2, 0.1])
    q, R = _grounded(leg, q_leg, A, gamma)
    m = _ROBOT
    v, d, idx = _closed_chain_velocity(leg, q, dq)
    if np.linalg.cond(pin.getFrameJacobian(m, d, idx.frame_gripper, LOCAL)[:, :6]) > 1e8:
        return
    JE = pin.getFrameJacobian(m, d, idx.frame_E, LWA)
    vE = JE[:3] @ v
    th = thesis_angles(q_leg, gamma)
    dth = dq  # the mapping has constant offsets only
    np.testing.assert_allclose(thesis_Jq_leg(th) @ np.array([dth[3], dth[2], dth[1]]), vE, atol=1e-9)
    # right-hand side: v_P and ω in {O}
    R_OP = d.oMi[1].rotation
    vP, w = R_OP @ v[:3], R_OP @ v[3:6]
    np.testing.assert_allclose(platform_Jx(
        [leg], R_OP, rates="twist") @ np.r_[vP, w], vE, atol=1e-9)
    # Euler-rate form, J_x = J_x1 J_x2, away from sin θ_P = 0
    e = euler_zyz_angles(R_OP)[0]
    if abs(math.sin(e[1])) > 1e-3:
        edot = np.linalg.solve(euler_rate_matrix(e[0], e[1]), w)
        np.testing.assert_allclose(platform_Jx([leg], R_OP, euler=e) @ np.r_[vP, edot], vE, atol=1e-8)


@SET
@given(legs, vec4(angle), vec4(rate), vec4(rate), angle)
def test_platform_acceleration_3_26_equals_pinocchio(leg, q_leg, dq, ddq, gamma):
    A = np.array([0.2, 0.1, 0.0])
    q, _ = _grounded(leg, q_leg, A, gamma)
    m = _ROBOT
    v, d, idx = _closed_chain_velocity(leg, q, dq)
    JG = pin.getFrameJacobian(m, d, idx.frame_gripper, LOCAL)
    if np.linalg.cond(JG[:, :6]) > 1e6:
        return
    cols = list(idx.idx_v)
    pin.forwardKinematics(m, d, q, v, np.zeros(m.nv))
    drift = pin.getFrameAcceleration(m, d, idx.frame_gripper, LOCAL).vector
    a = np.zeros(m.nv)
    a[cols] = ddq
    a[:6] = -np.linalg.solve(JG[:, :6], JG[:, cols] @ ddq + drift)
    pin.forwardKinematics(m, d, q, v, a)
    pin.updateFramePlacements(m, d)
    assert np.abs(pin.getFrameAcceleration(m, d, idx.frame_gripper, LOCAL).vector).max() < 1e-9
    aE = pin.getFrameClassicalAcceleration(m, d, idx.frame_E, LWA).linear
    th = thesis_angles(q_leg, gamma)
    perm = [3, 2, 1]
    lhs = thesis_Jq_leg_dot(th, dq) @ dq[perm] + thesis_Jq_leg(th) @ ddq[perm]
    np.testing.assert_allclose(lhs, aE, atol=1e-9)
    R_OP = d.oMi[1].rotation
    vP, w = R_OP @ v[:3], R_OP @ v[3:6]
    accP = pin.getClassicalAcceleration(m, d, 1, LWA)
    rhs = platform_Jx_dot([leg], R_OP, w, rates="twist") @ np.r_[vP, w] + platform_Jx(
        [leg], R_OP, rates="twist") @ np.r_[accP.linear, accP.angular]
    np.testing.assert_allclose(rhs, aE, atol=1e-9)


@SET
@given(vec4(angle))
def test_det_Jq_3_22(th):
    assert thesis_Jq_leg_det(th) == pytest.approx(np.linalg.det(thesis_Jq_leg(th)), abs=1e-14)


def test_Jq_dot_3_28_is_the_time_derivative():
    rng = np.random.default_rng(4)
    th, dth = rng.uniform(-2, 2, 4), rng.uniform(-1, 1, 4)
    h = 1e-6
    fd = (thesis_Jq_leg(th + h * dth) - thesis_Jq_leg(th - h * dth)) / (2 * h)
    np.testing.assert_allclose(thesis_Jq_leg_dot(th, dth), fd, atol=1e-9)


def test_block_diagonal_Jq_3_16_and_stacked_Jx1_3_17():
    rng = np.random.default_rng(5)
    ths = [rng.uniform(-2, 2, 4) for _ in range(2)]
    J = platform_Jq(ths)
    assert J.shape == (6, 6) and np.allclose(J[:3, 3:], 0) and np.allclose(J[3:, :3], 0)
    assert platform_Jx1([1, 3], np.eye(3)).shape == (6, 6)


# ------------------------------------------------------------------ Euler rates
def _euler_path(t):
    return np.array([0.3 + 0.5 * t - 0.2 * t * t, 0.8 - 0.3 * t + 0.4 * t * t, -0.5 + 0.7 * t + 0.1 * t**3])


def _omega_fd(t, h=1e-6):
    Rp, Rm, R = (euler_zyz_matrix(*_euler_path(t + h)), euler_zyz_matrix(*_euler_path(t - h)),
                 euler_zyz_matrix(*_euler_path(t)))
    W = (Rp - Rm) / (2 * h) @ R.T
    return np.array([W[2, 1], W[0, 2], W[1, 0]])


def test_eq_3_5_angular_velocity_from_euler_rates():
    t, h = 0.4, 1e-6
    x = _euler_path(t)
    xd = (_euler_path(t + h) - _euler_path(t - h)) / (2 * h)
    np.testing.assert_allclose(euler_rate_matrix(x[0], x[1]) @ xd, _omega_fd(t), atol=1e-8)


def test_eq_3_25_corrected_and_printed():
    t, h = 0.4, 1e-4
    x = _euler_path(t)
    xd = (_euler_path(t + h) - _euler_path(t - h)) / (2 * h)
    xdd = (_euler_path(t + h) - 2 * x + _euler_path(t - h)) / h**2

    def omega(tt):
        xx = _euler_path(tt)
        xxd = (_euler_path(tt + 1e-6) - _euler_path(tt - 1e-6)) / 2e-6
        return euler_rate_matrix(xx[0], xx[1]) @ xxd

    wdot_fd = (omega(t + h) - omega(t - h)) / (2 * h)
    E = euler_rate_matrix(x[0], x[1])
    right = E @ xdd + euler_rate_matrix_dot(x[0], x[1], xd[0], xd[1]) @ xd
    printed = E @ xdd + euler_rate_matrix_dot_printed(*x, *xd) @ xd
    np.testing.assert_allclose(right, wdot_fd, atol=1e-6)
    assert np.abs(printed - wdot_fd).max() > 1e-2


def test_Omega_F_3_10_is_the_cross_product():
    U, w = np.array([0.1, -0.4, 0.3]), np.array([0.7, 0.2, -0.5])
    np.testing.assert_allclose(omega_F(U) @ w, np.cross(w, U), atol=1e-15)


def test_jacobians_reject_bad_input():
    with pytest.raises(InputError, match="shape"):
        leg_jacobian(np.zeros(3))
    with pytest.raises(InputError, match="NaN"):
        leg_jacobian([0, np.nan, 0, 0])
    with pytest.raises(InputError, match="rates"):
        platform_Jx([1], np.eye(3), rates="quaternion")


# ------------------------------------------------------------------ printed derivatives (errata)
def _Jq_dot_printed_a12_a22(th, dth):
    from kamambare.robot.params import DEFAULT

    g = DEFAULT.geometry
    c3, s3, c4, s4 = math.cos(th[2]), math.sin(th[2]), math.cos(th[3]), math.sin(th[3])
    c23, s23 = math.cos(th[1] + th[2]), math.sin(th[1] + th[2])
    d3, d4, d23 = dth[2], dth[3], dth[1] + dth[2]
    S = s23 * g.L2 + s3 * g.L3
    a12 = s4 * d4 * S - c4 * (-c23 * d23 * g.L2 - c3 * d3 * g.L3)
    a22 = -c4 * d4 * S - s4 * (-c23 * d23 * g.L2 - c3 * d3 * g.L3)
    return a12, a22


def test_eq_3_28_printed_a12_a22_have_the_wrong_sign():
    th, dth = np.array([0.2, 0.5, -0.9, 0.4]), np.array([0.3, -0.6, 0.8, 0.5])
    right = thesis_Jq_leg_dot(th, dth)
    a12, a22 = _Jq_dot_printed_a12_a22(th, dth)
    assert abs(a12 - right[0, 1]) > 1e-2 and abs(a22 - right[1, 1]) > 1e-2


def test_eq_3_39_printed_entries_are_wrong():
    from kamambare.robot.params import DEFAULT

    g = DEFAULT.geometry
    q, dq = np.array([0.6, 0.5, -1.1, 0.2]), np.array([0.4, -0.7, 0.9, 0.3])
    c1, s1 = math.cos(q[0]), math.sin(q[0])
    c2, s2 = math.cos(q[1]), math.sin(q[1])
    c23, s23 = math.cos(q[1] + q[2]), math.sin(q[1] + q[2])
    d1, d2, d23 = dq[0], dq[1], dq[1] + dq[2]
    Z = -s23 * g.L4bar - s2 * g.L3
    printed = {
        (0, 1): -s1 * d1 * Z - c1 * (c23 * d23 * g.L4bar - c2 * d2 * g.L3),
        (1, 1): c1 * d1 * Z + s1 * (c23 * d23 * g.L4bar - c2 * d2 * g.L3),
        (2, 1): -s23 * d23 * g.L4bar + s2 * d2 * g.L3,
        (0, 2): -c23 * d23 * g.L4bar,
        (1, 2): -c23 * d23 * g.L4bar,
        (0, 3): -s23 * d23,
    }
    right = leg_jacobian_dot(q, dq)
    for ij, v in printed.items():
        assert abs(v - right[ij]) > 1e-2, ij
    # the entries printed right
    assert right[0, 0] == pytest.approx(
        -c1 * d1 * (c23 * g.L4bar + c2 * g.L3 + g.L2) - s1 * (-s23 * d23 * g.L4bar - s2 * d2 * g.L3), abs=1e-15)
    assert right[2, 2] == pytest.approx(-s23 * d23 * g.L4bar, abs=1e-15)
