"""Position kinematics (ch. 2) against Pinocchio, with the thesis's errata."""

import math

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from kamambare.errors import InputError, UnreachableError
from kamambare.robot.kinematics import (
    euler_zyz_angles,
    euler_zyz_matrix,
    gripper_rotation_grounded,
    leg_fk,
    leg_gripper_rotation,
    leg_ik,
    leg_in_workspace,
    our_angles,
    platform_fk,
    platform_ik,
    platform_workspace,
    rot_y,
    rot_z,
    thesis_angles,
    thesis_BP,
    thesis_dh_chain,
    thesis_platform_rotation,
    wrap,
)
from kamambare.robot.model import build_leg_model, build_robot_model, leg_index, robot_configuration
from kamambare.robot.params import DEFAULT

G = DEFAULT.geometry
SET = settings(max_examples=150, deadline=None)
angle = st.floats(-math.pi, math.pi, allow_nan=False)
joints = st.tuples(angle, angle, angle, angle).map(np.array)
legs = st.sampled_from([1, 2, 3, 4])

_LEG_MODELS = {l: build_leg_model(l) for l in (1, 2, 3, 4)}
_ROBOT = build_robot_model()


def pin_leg_A(leg, q):
    m = _LEG_MODELS[leg]
    d = m.createData()
    pin.framesForwardKinematics(m, d, q)
    eMa = d.oMf[m.getFrameId(f"leg{leg}_E")].actInv(d.oMf[m.getFrameId(f"leg{leg}_A")])
    eMg = d.oMf[m.getFrameId(f"leg{leg}_E")].actInv(d.oMf[m.getFrameId(f"leg{leg}_gripper")])
    return eMa.translation, eMg.rotation


def contains(sols, q, tol=1e-7):
    return np.min(np.abs(wrap(np.asarray(sols) - q)).max(axis=1)) < tol


# ------------------------------------------------------------------ Euler Z-Y'-Z''
@SET
@given(angle, st.floats(0, math.pi), angle)
def test_euler_matrix_is_Rz_Ry_Rz_and_every_branch_inverts(phi, theta, psi):
    R = euler_zyz_matrix(phi, theta, psi)
    np.testing.assert_allclose(R, rot_z(phi) @ rot_y(theta) @ rot_z(psi), atol=1e-15)
    branches = euler_zyz_angles(R)
    for b in branches:
        np.testing.assert_allclose(euler_zyz_matrix(*b), R, atol=1e-9)
    if abs(math.sin(theta)) > 1e-6:
        assert len(branches) == 2
        assert any(abs(b[1] - theta) < 1e-6 and abs(wrap(b[0] - phi)) < 1e-6 and abs(wrap(b[2] - psi)) < 1e-6
                   for b in branches)


def test_eq_2_11_printed_element_22_is_wrong():
    phi, theta, psi = 0.3, 0.7, -1.1
    R = euler_zyz_matrix(phi, theta, psi)
    cf, sf, ct, sp, cp = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(psi), math.cos(psi)
    printed_22 = -sf * ct * sp + cf * sp
    assert abs(R[1, 1] - printed_22) > 0.1
    assert R[1, 1] == pytest.approx(-sf * ct * sp + cf * cp, abs=1e-15)


@pytest.mark.parametrize("s", [0.9, -2.5, math.pi])
def test_euler_degenerate_theta_0_returns_sum_on_psi(s):
    R = euler_zyz_matrix(s - 0.4, 0.0, 0.4)
    (b,) = euler_zyz_angles(R)
    assert b[0] == 0.0 and b[1] == 0.0
    assert wrap(b[2] - s) == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(euler_zyz_matrix(*b), R, atol=1e-12)


@pytest.mark.parametrize("phi,psi", [(0.3, 1.0), (-2.0, 0.5), (1.0, 1.0)])
def test_euler_degenerate_theta_pi_returns_difference_on_psi(phi, psi):
    R = euler_zyz_matrix(phi, math.pi, psi)
    (b,) = euler_zyz_angles(R)
    assert b[0] == 0.0 and b[1] == pytest.approx(math.pi)
    assert wrap(b[2] - (psi - phi)) == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(euler_zyz_matrix(*b), R, atol=1e-12)


def test_euler_inverse_rejects_bad_input():
    with pytest.raises(InputError, match="shape"):
        euler_zyz_angles(np.eye(2))
    with pytest.raises(InputError, match="NaN"):
        euler_zyz_angles(np.full((3, 3), np.nan))
    with pytest.raises(InputError, match="not a rotation"):
        euler_zyz_angles(2 * np.eye(3))


# ------------------------------------------------------------------ leg in the air
@SET
@given(legs, joints)
def test_leg_fk_eq_2_20_equals_pinocchio(leg, q):
    A, R = pin_leg_A(leg, q)
    np.testing.assert_allclose(leg_fk(q), A, atol=1e-9)
    np.testing.assert_allclose(leg_gripper_rotation(q), R, atol=1e-9)


def test_leg_fk_vectorised():
    q = np.random.default_rng(0).uniform(-3, 3, (20, 4))
    np.testing.assert_allclose(leg_fk(q), np.array([leg_fk(x) for x in q]), atol=1e-15)


@SET
@given(legs, joints)
def test_leg_ik_of_fk_contains_q(leg, q):
    A = leg_fk(q)
    assume(abs(math.sin(q[2])) > 1e-6)  # not stretched/folded: elbow branches distinct
    sols = leg_ik(A, psi=q[3], leg=leg)
    assert contains(sols, q)
    assert len(sols) in (2, 4)


@SET
@given(legs, st.floats(0.0, 1.0), st.floats(-1.0, 1.0), st.floats(-0.8, 0.8))
def test_fk_of_leg_ik_is_the_target(leg, x, y, z):
    A = np.array([x, y, z])
    assume(leg_in_workspace(A, leg))
    sols = leg_ik(A, leg=leg)
    for q in sols:
        np.testing.assert_allclose(leg_fk(q), A, atol=1e-9)
        np.testing.assert_allclose(pin_leg_A(leg, q)[0], A, atol=1e-9)


def test_leg_ik_returns_four_branches_elbow_and_q1_plus_pi():
    q = np.array([0.3, 1.2, -2.0, 0.1])  # near enough that the q1 + π branch reaches too
    sols = leg_ik(leg_fk(q), psi=0.1)
    assert len(sols) == 4
    q1s = sorted(set(np.round(sols[:, 0], 9)))
    assert len(q1s) == 2 and abs(wrap(q1s[1] - q1s[0] - math.pi)) < 1e-9
    # elbow up / down: q3 of both signs on each q1 branch
    for v in q1s:
        on = sols[np.isclose(sols[:, 0], v)]
        assert sorted(np.sign(on[:, 2])) == [-1.0, 1.0]


def test_eq_2_55_printed_inequality_is_reversed():
    """(2.55) prints (L̄4+L3)² ≤ d² ≤ (L̄4−L3)²: no point satisfies it, yet the leg reaches."""
    q = np.array([0.0, 0.4, -1.0, 0.0])
    A = leg_fk(q)
    d2 = (math.hypot(A[0], A[1]) - G.L2) ** 2 + A[2] ** 2
    printed = (G.L4bar + G.L3) ** 2 <= d2 <= (G.L4bar - G.L3) ** 2
    corrected = (G.L4bar - G.L3) ** 2 <= d2 <= (G.L4bar + G.L3) ** 2
    assert not printed and corrected and leg_in_workspace(A)


def test_eq_2_61_is_no_workspace_bound():
    """(2.61) claims x² + y² ≥ L2²; a target on the q1 axis (x = y = 0) is reachable."""
    A = np.array([0.0, 0.0, 0.5])
    assert A[0] ** 2 + A[1] ** 2 < G.L2**2
    for q in leg_ik(A, leg=1):
        np.testing.assert_allclose(leg_fk(q), A, atol=1e-12)


def test_unreachable_leg_target_names_leg_target_and_bound():
    with pytest.raises(UnreachableError) as e:
        leg_ik([0.9, 0.3, 0.2], leg=2)
    msg = str(e.value)
    assert msg.startswith("leg 2:")
    assert "[0.9, 0.3, 0.2]" in msg
    assert "beyond the reach L3 + L̄4 = 0.7 m" in msg
    assert "m from E" in msg and e.value.context["leg"] == 2


def test_leg_target_in_the_dead_zone_on_both_branches():
    # d < |L̄4 - L3| = 0.1 on the ρ > 0 branch, and the ρ < 0 branch has d ≥ L2 = 0.1: on the boundary
    A = np.array([0.1, 0.0, 0.0])  # at D itself: d = 0 < 0.1, other branch d = 0.2 reachable
    sols = leg_ik(A, leg=1)
    assert np.all(np.abs(wrap(sols[:, 0] - math.pi)) < 1e-12)


def test_leg_ik_nan_and_shape_raise_input_error():
    with pytest.raises(InputError, match="leg 3: target contains NaN"):
        leg_ik([np.nan, 0.0, 0.1], leg=3)
    with pytest.raises(InputError, match=r"leg 1: target must have shape \(3,\), got shape \(2,\)"):
        leg_ik([0.1, 0.2], leg=1)
    with pytest.raises(InputError, match="leg must be one of"):
        leg_ik([0.4, 0.0, 0.0], leg=7)
    with pytest.raises(InputError, match="psi"):
        leg_ik([0.4, 0.0, 0.0], psi=float("nan"))
    with pytest.raises(InputError, match="shape"):
        leg_fk(np.zeros(3))


# ------------------------------------------------------------------ platform from a grounded leg
def test_table_2_1_needs_alpha_plus_pi_over_2_on_the_theta1_row():
    rng = np.random.default_rng(3)
    for _ in range(20):
        th = rng.uniform(-math.pi, math.pi, 4)
        T = thesis_dh_chain(th)
        np.testing.assert_allclose(T[:3, :3], thesis_platform_rotation(th), atol=1e-12)  # (2.7)
        np.testing.assert_allclose(T[:3, 3], thesis_BP(th), atol=1e-12)  # (2.9)
    T_printed = thesis_dh_chain(th, alpha1=-math.pi / 2)
    assert np.abs(T_printed[:3, 3] - thesis_BP(th)).max() > 1e-3


@SET
@given(legs, joints, st.tuples(*[st.floats(-1, 1)] * 3).map(np.array), angle)
def test_platform_fk_2_8_2_9_equals_pinocchio_free_flyer(leg, q, A, gamma):
    P, R = platform_fk(leg, q, A, gamma)
    J = np.zeros(16)
    J[4 * (leg - 1) : 4 * leg] = q
    m = _ROBOT
    d = m.createData()
    pin.framesForwardKinematics(m, d, robot_configuration(P, R, J))
    idx = leg_index(m, leg)
    np.testing.assert_allclose(d.oMf[idx.frame_A].translation, A, atol=1e-9)
    np.testing.assert_allclose(d.oMf[idx.frame_gripper].rotation, gripper_rotation_grounded(gamma), atol=1e-9)
    # link 5 perpendicular to the surface, pointing into it
    np.testing.assert_allclose(d.oMf[idx.frame_gripper].rotation[:, 0], [0, 0, -1], atol=1e-12)


@SET
@given(joints)
def test_eq_2_13_to_2_15_from_the_thesis_rotation(th):
    R = thesis_platform_rotation(th)
    c23 = math.cos(th[1] + th[2])
    assume(abs(math.sin(th[1] + th[2])) > 1e-3)
    for phi, theta, psi in euler_zyz_angles(R):
        assert math.cos(theta) == pytest.approx(-c23, abs=1e-9)  # (2.13)
        assert abs(math.sin(psi - th[0])) < 1e-9  # (2.14): tan ψ = tan θ1
        assert abs(math.sin(phi - th[3])) < 1e-9  # (2.15): tan φ = tan θ4


def test_angle_mapping_roundtrip():
    q = np.array([0.3, -0.2, 1.1, 2.0])
    np.testing.assert_allclose(our_angles(thesis_angles(q, 0.4), 0.4), q, atol=1e-15)


@SET
@given(legs, joints, st.tuples(*[st.floats(-1, 1)] * 3).map(np.array), angle)
def test_platform_ik_of_fk_contains_q(leg, q, A, gamma):
    P, _ = platform_fk(leg, q, A, gamma)
    th = thesis_angles(q, gamma)
    r = math.cos(th[1] + th[2]) * (math.cos(th[0]) * G.L1 + G.L2) + math.cos(th[2]) * G.L3
    assume(math.hypot(r, math.sin(th[0]) * G.L1) > 1e-6)  # θ4 undefined at fig. 3.3 with sin ψ = 0
    assume(abs(math.sin(th[1])) > 1e-6)  # straight/folded elbow: one branch
    sols = platform_ik(leg, P, th[0], A, gamma)
    assert contains(sols, wrap(q), tol=1e-6)
    for s in sols:
        P2, _ = platform_fk(leg, s, A, gamma)
        np.testing.assert_allclose(P2, P, atol=1e-9)


@SET
@given(legs, st.tuples(*[st.floats(-0.8, 0.8)] * 3).map(np.array), angle)
def test_fk_of_platform_ik_is_the_target(leg, P, psi):
    A = np.zeros(3)
    assume(platform_workspace(P, psi, A).reachable)
    x, y = P[0], P[1]
    assume(x * x + y * y > (math.sin(psi) * G.L1) ** 2)
    for s in platform_ik(leg, P, psi, A):
        P2, R2 = platform_fk(leg, s, A)
        np.testing.assert_allclose(P2, P, atol=1e-9)
        assert s[0] == pytest.approx(wrap(psi), abs=1e-12)  # ψ_P = θ1 = q1


def _xyz(leg, q, A, gamma=0.0):
    P, _ = platform_fk(leg, q, A, gamma)
    return P - A - np.array([0, 0, G.L5 + G.L4])


def test_eq_2_27_and_2_29_printed_signs_are_wrong():
    q = np.array([0.4, 0.5, -2.0, 0.3])
    th = thesis_angles(q)
    x, y, z = _xyz(1, q, np.zeros(3))
    psi, t4 = th[0], th[3]
    s = math.sin(psi)
    # (2.27) as it should read: c4 y - s4 x + sψ L1 = 0; printed: ... + s²ψ L1² = 0
    assert math.cos(t4) * y - math.sin(t4) * x + s * G.L1 == pytest.approx(0.0, abs=1e-12)
    assert abs(math.cos(t4) * y - math.sin(t4) * x + (s * G.L1) ** 2) > 1e-3
    root = math.sqrt(x * x + y * y - (s * G.L1) ** 2)
    corrected = [(-y * s * G.L1 + sg * x * root) / (x * x + y * y) for sg in (1, -1)]
    printed = [(y * s * G.L1 + sg * x * root) / (x * x + y * y) for sg in (1, -1)]
    assert min(abs(c - math.cos(t4)) for c in corrected) < 1e-12
    assert min(abs(c - math.cos(t4)) for c in printed) > 1e-3


def test_eq_2_35_2_36_sign_of_the_sin_psi_term():
    q = np.array([0.7, 0.5, -2.0, 0.3])
    th = thesis_angles(q)
    x, y, z = _xyz(1, q, np.zeros(3))
    s, c = math.sin(th[0]), math.cos(th[0])
    L2b = c * G.L1 + G.L2
    lhs = (math.cos(th[1] + th[2]) * L2b + math.cos(th[2]) * G.L3) ** 2
    assert lhs == pytest.approx(x * x + y * y - (s * G.L1) ** 2, abs=1e-12)  # corrected
    assert abs(lhs - (x * x + y * y + (s * G.L1) ** 2)) > 1e-3  # printed
    # (2.37) is right: cθ2 = (x²+y²+z² - L3² - L̄2² - s²ψ L1²) / (2 L3 L̄2)
    assert math.cos(th[1]) == pytest.approx(
        (x * x + y * y + z * z - G.L3**2 - L2b**2 - (s * G.L1) ** 2) / (2 * G.L3 * L2b), abs=1e-12)


def test_eq_2_38_2_39_bounds_use_L2_not_L2bar():
    psi = 0.5
    c = math.cos(psi)
    L2b = c * G.L1 + G.L2
    ws = platform_workspace([0.0, 0.0, 1.0], psi, np.zeros(3))
    assert ws.upper == pytest.approx((G.L3 + G.L2) ** 2 + 2 * G.L1 * c * (G.L3 + G.L2) + G.L1**2, abs=1e-14)
    assert ws.lower == pytest.approx((G.L3 - G.L2) ** 2 - 2 * G.L1 * c * (G.L3 - G.L2) + G.L1**2, abs=1e-14)
    printed_upper = (G.L3 + L2b) ** 2 + 2 * G.L1 * c * (G.L3 + L2b) + G.L1**2
    assert abs(printed_upper - ws.upper) > 1e-2
    # the upper bound is attained (stretched leg): choose x² + y² = s²ψ L1² + r², r = L3 + L̄2, z = 0: P - C = (r, -sψ L1) rotated
    r = G.L3 + L2b
    P = np.array([r, -math.sin(psi) * G.L1, G.L4 + G.L5])
    sols = platform_ik(1, P, psi, np.zeros(3))
    for s_ in sols:
        np.testing.assert_allclose(platform_fk(1, s_, np.zeros(3))[0], P, atol=1e-9)


def test_unreachable_platform_target_names_leg_target_and_bound():
    with pytest.raises(UnreachableError) as e:
        platform_ik(3, [1.5, 0.0, 0.4], 0.2, [0.0, 0.0, 0.0])
    msg = str(e.value)
    assert msg.startswith("leg 3: platform target P = [1.5, 0. , 0.4]")
    assert "beyond the reach" in msg and "m from C" in msg
    with pytest.raises(UnreachableError, match=r"leg 1: .*below \|sin ψ_P\| L1"):
        platform_ik(1, [0.0, 0.0, 0.7], 1.0, [0.0, 0.0, 0.0])


def test_platform_ik_and_fk_nan_and_shape_raise_input_error():
    with pytest.raises(InputError, match="leg 2: platform position contains NaN"):
        platform_ik(2, [np.nan, 0, 0.3], 0.0, [0, 0, 0])
    with pytest.raises(InputError, match=r"leg 2: grip point must have shape \(3,\)"):
        platform_ik(2, [0.5, 0, 0.3], 0.0, [0, 0])
    with pytest.raises(InputError, match="psi_P"):
        platform_ik(2, [0.5, 0, 0.3], float("nan"), [0, 0, 0])
    with pytest.raises(InputError, match=r"leg 4: leg joint vector must have shape \(4,\)"):
        platform_fk(4, [0, 0, 0], [0, 0, 0])


# ------------------------------------------------------------------ appendix C (position of E3 from leg 1)
def _E3_minus_A1(th):
    """(C.1), first three rows: E3 - A1 = (2.9) with 2 L1 (E3 is 2 L1 from E1 through P)."""
    from dataclasses import replace

    return thesis_BP(th, replace(G, L1=2 * G.L1))


def test_appendix_C_E3_is_2L1_from_E1_through_P():
    th = np.array([0.3, 0.5, -0.4, 0.2])
    q = our_angles(th)
    P, R = platform_fk(1, q, np.zeros(3))
    m = _ROBOT
    d = m.createData()
    J = np.zeros(16)
    J[:4] = q
    pin.framesForwardKinematics(m, d, robot_configuration(P, R, J))
    np.testing.assert_allclose(d.oMf[m.getFrameId("leg3_E")].translation,
                               _E3_minus_A1(th) + [0, 0, G.L5], atol=1e-12)


def test_eq_C_19_printed_parentheses_are_wrong():
    th = np.array([0.7, 0.5, -0.9, 0.2])  # s23 ≠ 0: the second path of appendix C
    x, y, _ = _E3_minus_A1(th)  # A_x1 = A_y1 = 0
    A, B = math.cos(th[1] + th[2]), math.sin(th[1] + th[2])
    W = A * G.L2 + math.cos(th[2]) * G.L3
    right = [(A * W + sg * math.sqrt(W * W - B * B * (x * x + y * y - 4 * G.L1**2))) / (2 * G.L1 * B * B)
             for sg in (1, -1)]
    assert min(abs(r - math.cos(th[0])) for r in right) < 1e-12
    arg = W * W - B * B * x * x + y * y - 4 * G.L1**2
    printed = [(A * W + sg * math.sqrt(arg)) / (2 * G.L1 * B * B) for sg in (1, -1)] if arg >= 0 else []
    assert all(abs(p - math.cos(th[0])) > 1e-3 for p in printed)


def test_eq_C_3_printed_denominator_is_wrong():
    th = np.array([0.7, 0.5, -0.5, 0.2])  # s23 = 0: the first path (A = c23 = 1)
    x, y, _ = _E3_minus_A1(th)
    W = G.L2 + math.cos(th[2]) * G.L3
    right = (x * x + y * y - 4 * G.L1**2 - W * W) / (4 * G.L1 * W)
    printed = (x * x + y * y - 4 * G.L1**2 - W * W) / (4 * G.L1**2 * W * W)
    assert right == pytest.approx(math.cos(th[0]), abs=1e-12)
    assert abs(printed - math.cos(th[0])) > 1e-2


def test_platform_ik_theta4_undefined_above_C_returns_the_documented_choice():
    q = np.array([0.0, 0.0, 0.0, 0.7])  # θ3 = π/2, θ23 = π/2: E straight above C, sin ψ = 0
    P, _ = platform_fk(1, q, np.zeros(3))
    sols = platform_ik(1, P, 0.0, np.zeros(3))
    assert np.all(sols[:, 3] == 0.0)  # θ4 = 0 (γ = 0)
    for s in sols:
        np.testing.assert_allclose(platform_fk(1, s, np.zeros(3))[0], P, atol=1e-9)


@pytest.mark.parametrize("s23_sign", [1, -1])
def test_psi_P_equals_theta1_only_when_sin_theta23_is_negative(s23_sign):
    """§2.3.1 ends 'ψ_P = θ1'; (2.14) only gives tan ψ_P = tan θ1: ψ_P = θ1 + π when sθ23 > 0."""
    th = np.array([0.4, 0.5, s23_sign * 0.3 - 0.5, 0.2])
    assert np.sign(math.sin(th[1] + th[2])) == s23_sign
    R = thesis_platform_rotation(th)
    branch = [b for b in euler_zyz_angles(R) if b[1] > 0][0]  # θ_P in (0, π)
    expected = th[0] + (math.pi if s23_sign > 0 else 0.0)
    assert wrap(branch[2] - expected) == pytest.approx(0.0, abs=1e-12)


def test_printed_formulas_that_are_right():
    th = np.array([0.4, 0.6, -1.3, 0.25])
    R = thesis_platform_rotation(th)
    c1, s1, c4, s4 = math.cos(th[0]), math.sin(th[0]), math.cos(th[3]), math.sin(th[3])
    c23, s23 = math.cos(th[1] + th[2]), math.sin(th[1] + th[2])
    # (2.19) as printed equals (2.7) transposed
    R219 = np.array([[c4 * c23 * c1 + s4 * s1, s4 * c23 * c1 - c4 * s1, c1 * s23],
                     [-c4 * c23 * s1 + s4 * c1, -s4 * c23 * s1 - c4 * c1, -s1 * s23],
                     [s23 * c4, s23 * s4, -c23]])
    np.testing.assert_allclose(R219, R.T, atol=1e-15)
    # (2.28) with x, y, z of (2.21)–(2.23)
    x, y, z = _xyz(1, our_angles(th), np.zeros(3))
    s = math.sin(th[0])
    assert c4**2 * (x * x + y * y) + 2 * c4 * y * s * G.L1 + (s * G.L1) ** 2 - x * x == pytest.approx(0, abs=1e-14)
    # (2.42): one of its two roots is sθ3
    L2b = math.cos(th[0]) * G.L1 + G.L2
    c2, s2 = math.cos(th[1]), math.sin(th[1])
    den = G.L3**2 + 2 * c2 * G.L3 * L2b + L2b**2
    roots = [((c2 * L2b + G.L3) * z + sg * s2 * L2b * math.sqrt(den - z * z)) / den for sg in (1, -1)]
    assert min(abs(r - math.sin(th[2])) for r in roots) < 1e-12
    # (C.20): sθ2 = -A sθ3 ± B cθ3 with A = cθ23, B = ±sθ23
    A, B = c23, s23
    assert min(abs(-A * math.sin(th[2]) + sg * B * math.cos(th[2]) - s2) for sg in (1, -1)) < 1e-14
