"""Mobility of the platform on gripping legs: SPEC §3's claims, both contact models.

Stances are built with the IK (kinematics.grounded_leg_ik) so that the grippers are
on the plane z = 0 with link 5 normal to it, and checked on the Pinocchio model.
"""

import math

import numpy as np
import pinocchio as pin
import pytest

from kamambare.errors import InputError
from kamambare.robot.kinematics import grounded_leg_ik
from kamambare.robot.mobility import constraint_jacobian, platform_mobility
from kamambare.robot.model import build_robot_model, leg_index, robot_configuration

MODEL = build_robot_model()
CONTACTS = ("weld", "point_axis")
H = 0.256  # platform height of the symmetric stance [m]


def _pick(leg, P, R):
    """The knee-out branch (q2 near 0.5, q3 < 0) of the grounded-leg IK."""
    sols = [s for s in grounded_leg_ik(leg, P, R) if abs(s[1] - 0.5) < 0.6 and s[2] < 0]
    assert sols, f"no knee-out solution for leg {leg}"
    return min(sols, key=lambda s: abs(s[0]))


def stance(R=np.eye(3), legs=(1, 3), q1=None, P=(0.0, 0.0, H)):
    P = np.asarray(P, float)
    J = np.zeros(16)
    for l in legs:
        s = _pick(l, P, R)
        if q1 and l in q1:  # horizontal platform: any q1 keeps link 5 vertical
            s = s.copy()
            s[0] = q1[l]
        J[4 * (l - 1) : 4 * l] = s
    q = robot_configuration(P, R, J)
    d = MODEL.createData()
    pin.framesForwardKinematics(MODEL, d, q)
    for l in legs:  # genuinely gripping: A on the plane, link 5 along -z
        idx = leg_index(MODEL, l)
        assert abs(d.oMf[idx.frame_A].translation[2]) < 1e-12
        np.testing.assert_allclose(d.oMf[idx.frame_gripper].rotation[:, 0], [0, 0, -1], atol=1e-12)
    return q, d


@pytest.mark.parametrize("contact", CONTACTS)
def test_symmetric_stance_has_3_platform_dof_a_constraint_singularity(contact):
    q, d = stance()
    np.testing.assert_allclose(q[7 + 0 : 7 + 4], [0.0, 0.5007, -2.0715, 0.0], atol=1e-3)  # SPEC's q2, q3
    np.testing.assert_allclose(q[7 + 8 : 7 + 12], q[7:11], atol=1e-12)  # mirror images through P
    A1 = d.oMf[leg_index(MODEL, 1).frame_A].translation
    assert np.hypot(*A1[:2]) == pytest.approx(0.663, abs=1e-3)  # 0.663 m from P, 0.256 m below
    mob = platform_mobility(MODEL, q, (1, 3), contact)
    assert mob.n_constraints == {"weld": 12, "point_axis": 10}[contact]
    assert mob.rank_deficiency == 1
    assert mob.platform_dof == 3


@pytest.mark.parametrize("contact", CONTACTS)
def test_every_mirror_stance_is_singular(contact):
    # legs 1 and 3 mirror images through P with q1 ≠ 0: still the singular set
    q, _ = stance(q1={1: 0.3, 3: 0.3})
    mob = platform_mobility(MODEL, q, (1, 3), contact)
    assert mob.rank_deficiency == 1 and mob.platform_dof == 3


@pytest.mark.parametrize("contact", CONTACTS)
@pytest.mark.parametrize("q1", [{1: 0.3, 3: -0.2}, {1: 0.0, 3: 0.4}, {1: -0.5, 3: 0.1}])
def test_unsymmetric_horizontal_stances_have_2_platform_dof(contact, q1):
    q, _ = stance(q1=q1)
    mob = platform_mobility(MODEL, q, (1, 3), contact)
    assert mob.rank_deficiency == 0 and mob.platform_dof == 2


@pytest.mark.parametrize("contact", CONTACTS)
@pytest.mark.parametrize("tilt", [0.05, 0.1, -0.08])
def test_coplanar_unsymmetric_stances_are_back_to_2(contact, tilt):
    axis = np.array([1.0, 1.0, 0.0]) / math.sqrt(2)  # perpendicular to the 1–3 diagonal
    q, d = stance(R=pin.exp3(axis * tilt))
    # D1, E1, P, D3, E3 in one vertical plane (the thesis's 7th equation of 6.1)
    n = np.cross(np.array([1.0, -1.0, 0.0]) / math.sqrt(2), [0, 0, 1])
    for l in (1, 3):
        for f in (f"leg{l}_E", f"leg{l}_link3"):
            assert abs(n @ d.oMf[MODEL.getFrameId(f)].translation) < 1e-12
    assert abs(q[7 + 1] - q[7 + 9]) > 0.01  # not symmetric: the legs differ
    mob = platform_mobility(MODEL, q, (1, 3), contact)
    assert mob.rank_deficiency == 0 and mob.platform_dof == 2


@pytest.mark.parametrize("contact", CONTACTS)
def test_generic_stance_has_2_platform_dof(contact):
    q, _ = stance(R=pin.exp3(np.array([0.05, -0.08, 0.2])))
    mob = platform_mobility(MODEL, q, (1, 3), contact)
    assert mob.platform_dof == 2 and mob.platform_motions.shape == (6, 2)


@pytest.mark.parametrize("contact", CONTACTS)
def test_three_gripping_legs_leave_no_freedom(contact):
    q, _ = stance(R=pin.exp3(np.array([0.05, -0.08, 0.2])), legs=(1, 2, 3))
    mob = platform_mobility(MODEL, q, (1, 2, 3), contact)
    assert mob.rank_deficiency == 0 and mob.platform_dof == 0


@pytest.mark.parametrize("contact", CONTACTS)
def test_three_legs_with_1_and_3_mirrored_keep_one_instantaneous_freedom(contact):
    # a finding beyond SPEC §3: the 1–3 constraint singularity survives a third grip
    q, _ = stance(legs=(1, 2, 3))
    mob = platform_mobility(MODEL, q, (1, 2, 3), contact)
    assert mob.rank_deficiency == 1 and mob.platform_dof == 1


def test_one_leg_leaves_four_and_no_leg_six():
    q, _ = stance(legs=(1,))
    assert platform_mobility(MODEL, q, (1,), "weld").platform_dof == 4  # §2.1: P and ψ_P
    assert platform_mobility(MODEL, q, (), "weld").platform_dof == 6


def test_platform_motions_satisfy_the_constraints():
    q, _ = stance(q1={1: 0.3, 3: -0.2})
    Jc = constraint_jacobian(MODEL, q, (1, 3), "weld")
    mob = platform_mobility(MODEL, q, (1, 3), "weld")
    for k in range(mob.platform_dof):
        # some joint rates complete each platform twist into an admissible motion
        tw = mob.platform_motions[:, k]
        x, *_ = np.linalg.lstsq(Jc[:, 6:], -Jc[:, :6] @ tw, rcond=None)
        assert np.abs(Jc[:, :6] @ tw + Jc[:, 6:] @ x).max() < 1e-10


def test_mobility_rejects_bad_input():
    q, _ = stance()
    with pytest.raises(InputError, match="shape"):
        platform_mobility(MODEL, q[:-1])
    bad = q.copy()
    bad[0] = np.nan
    with pytest.raises(InputError, match="NaN"):
        platform_mobility(MODEL, bad)
    with pytest.raises(InputError, match="contact"):
        platform_mobility(MODEL, q, contact="glue")
    with pytest.raises(InputError, match="repeat"):
        platform_mobility(MODEL, q, (1, 1))


# ------------------------------------------------------------------ what the third freedom is
def _project(q, cols, targets, grounded=(1, 3)):
    """Gauss–Newton (minimum-norm steps) back onto the welds; returns the projected q."""
    d = MODEL.createData()
    for _ in range(60):
        pin.framesForwardKinematics(MODEL, d, q)
        r = np.concatenate([pin.log6(targets[l].actInv(d.oMf[leg_index(MODEL, l).frame_gripper])).vector
                            for l in grounded])
        if np.linalg.norm(r) < 1e-14:
            break
        J = constraint_jacobian(MODEL, q, grounded, "weld")[:, list(cols)]
        v = np.zeros(MODEL.nv)
        v[list(cols)] = -np.linalg.lstsq(J, r, rcond=1e-10)[0]
        q = pin.integrate(MODEL, q, v)
    return q


def test_symmetric_stance_is_where_two_2_parameter_branches_cross():
    """Second-order test: Q = wᵀ J̇_c(t) t on the 3-D null space has eigenvalues (-a, 0, +a):
    the tangent cone is two planes meeting along the yaw line.  Moving along either plane
    and projecting back costs O(ε²); off them, O(ε).  No 3-parameter family exists."""
    from kamambare.robot.mobility import second_order

    q0, d = stance()
    so = second_order(MODEL, q0, (1, 3), "weld")
    ev = so.eigenvalues
    assert ev[0] < -0.05 and ev[2] > 0.05 and abs(ev[1]) < 1e-9
    # the common line is a pure yaw of the platform (ω_z in the base frame)
    c = so.common_tangent[:6] / np.linalg.norm(so.common_tangent[:6])
    assert abs(abs(c[5]) - 1.0) < 1e-9
    pin.framesForwardKinematics(MODEL, d, q0)
    targets = {l: d.oMf[leg_index(MODEL, l).frame_gripper].copy() for l in (1, 3)}

    def correction(t, eps):
        v = np.zeros(MODEL.nv)
        v[list(so.cols)] = eps * t / np.linalg.norm(t)
        q = pin.integrate(MODEL, q0, v)
        return np.linalg.norm(pin.difference(MODEL, q, _project(q, so.cols, targets))) / eps

    for k in range(2):  # on a branch: the correction shrinks with ε
        t = so.branch_tangents[:, k]
        assert correction(t, 1e-2) < 0.02 and correction(t, 1e-3) < 0.002
    E = np.linalg.eigh(so.Q)[1]
    off = so.null_basis @ E[:, 2]  # Q ≠ 0 there: not a tangent
    assert correction(off, 1e-3) > 0.5
    # branch A translates across the 1–3 diagonal (no tilt); branch B tilts about the
    # horizontal axis perpendicular to the diagonal (the coplanar family)
    plat = [so.branch_tangents[:6, k] for k in range(2)]
    across = np.array([1.0, 1.0, 0.0]) / np.sqrt(2)
    kinds = sorted(("across" if abs(p[:3] @ across) > 0.5 * np.linalg.norm(p[:3]) and
                    np.linalg.norm(p[3:5]) < 1e-6 else "tilt") for p in
                   [p - (p @ c) * c for p in plat])
    assert kinds == ["across", "tilt"]


def test_second_order_needs_one_lost_row():
    from kamambare.robot.mobility import second_order

    q, _ = stance(q1={1: 0.3, 3: -0.2})
    with pytest.raises(InputError, match="exactly one lost constraint row"):
        second_order(MODEL, q, (1, 3), "weld")
