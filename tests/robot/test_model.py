"""The robot description: generated URDF, loaders, names, masses and eq. (2.20)."""

import numpy as np
import pinocchio as pin
import pytest
import yourdfpy

from kamambare.errors import InputError
from kamambare.robot.model import (
    JOINT_NAMES,
    URDF_PATH,
    build_leg_model,
    build_robot_model,
    leg_index,
    urdf_staleness,
)
from kamambare.robot.params import DEFAULT


def test_committed_urdf_is_not_stale():
    diff = urdf_staleness()
    assert diff == "", "urdf/kamambare.urdf is stale; run `kamambare urdf`:\n" + diff


def test_pinocchio_loads_16_revolute_joints_and_total_mass():
    model = build_robot_model()
    assert model.nq == 23 and model.nv == 22
    names = [model.names[j] for j in range(2, model.njoints)]
    assert tuple(names) == JOINT_NAMES
    assert all(model.joints[j].shortname() == "JointModelRZ" or "R" in model.joints[j].shortname()
               for j in range(2, model.njoints))
    total = sum(inertia.mass for inertia in model.inertias)
    assert total == pytest.approx(5.25 + 4 * 0.76, abs=1e-12)
    assert total == pytest.approx(DEFAULT.masses.total_mass, abs=1e-12)


def test_yourdfpy_loads_the_same_robot():
    robot = yourdfpy.URDF.load(str(URDF_PATH), load_meshes=False)
    revolute = [j for j in robot.robot.joints if j.type == "revolute"]
    assert len(revolute) == 16
    assert {j.name for j in revolute} == set(JOINT_NAMES)
    mass = sum(link.inertial.mass for link in robot.robot.links if link.inertial is not None)
    assert mass == pytest.approx(8.29, abs=1e-12)


def test_each_joint_has_a_transmission_with_the_gear_reduction():
    # yourdfpy does not read <transmission>; plain XML does
    import xml.etree.ElementTree as ET

    root = ET.parse(URDF_PATH).getroot()
    transmissions = root.findall("transmission")
    assert sorted(t.find("joint").get("name") for t in transmissions) == sorted(JOINT_NAMES)
    for t in transmissions:
        reduction = float(t.find("actuator/mechanicalReduction").text)
        assert reduction == pytest.approx(DEFAULT.gearbox.ratio)


def test_vertices_are_at_L1_with_radial_x_axis():
    model = build_robot_model()
    data = model.createData()
    pin.framesForwardKinematics(model, data, pin.neutral(model))
    for leg in (1, 2, 3, 4):
        oMe = data.oMf[model.getFrameId(f"leg{leg}_E")]
        p = oMe.translation
        assert np.hypot(p[0], p[1]) == pytest.approx(DEFAULT.geometry.L1, abs=1e-15)
        assert p[2] == pytest.approx(0.0, abs=1e-15)
        np.testing.assert_allclose(oMe.rotation[:, 0], np.r_[p[:2] / np.hypot(*p[:2]), 0], atol=1e-15)
        np.testing.assert_allclose(oMe.rotation[:, 2], [0, 0, 1], atol=1e-15)


def test_diagonal_pairs_are_1_3_and_2_4():
    model = build_robot_model()
    data = model.createData()
    pin.framesForwardKinematics(model, data, pin.neutral(model))
    E = {leg: data.oMf[model.getFrameId(f"leg{leg}_E")].translation for leg in (1, 2, 3, 4)}
    np.testing.assert_allclose(E[1], -E[3], atol=1e-15)
    np.testing.assert_allclose(E[2], -E[4], atol=1e-15)
    # consecutive legs are a side apart, diagonal legs 2 L1 apart
    assert np.linalg.norm(E[1] - E[2]) == pytest.approx(np.sqrt(2) * 0.3)
    assert np.linalg.norm(E[1] - E[3]) == pytest.approx(0.6)


def _eq_2_20(q, g=DEFAULT.geometry):
    c1, s1 = np.cos(q[0]), np.sin(q[0])
    c2, s2 = np.cos(q[1]), np.sin(q[1])
    c23, s23 = np.cos(q[1] + q[2]), np.sin(q[1] + q[2])
    radial = c23 * g.L4bar + c2 * g.L3 + g.L2
    return np.array([radial * c1, radial * s1, s23 * g.L4bar + s2 * g.L3])


@pytest.mark.parametrize("leg", [1, 2, 3, 4])
def test_leg_model_gripper_point_is_eq_2_20(leg):
    model = build_leg_model(leg)
    data = model.createData()
    rng = np.random.default_rng(leg)
    for _ in range(50):
        q = rng.uniform(-np.pi, np.pi, 4)
        pin.framesForwardKinematics(model, data, q)
        eMa = data.oMf[model.getFrameId(f"leg{leg}_E")].actInv(data.oMf[model.getFrameId(f"leg{leg}_A")])
        np.testing.assert_allclose(eMa.translation, _eq_2_20(q), atol=1e-12)
        # q4 does not move A
        q2 = q.copy()
        q2[3] += 1.0
        pin.framesForwardKinematics(model, data, q2)
        eMa2 = data.oMf[model.getFrameId(f"leg{leg}_E")].actInv(data.oMf[model.getFrameId(f"leg{leg}_A")])
        np.testing.assert_allclose(eMa2.translation, eMa.translation, atol=1e-12)


def test_positive_q2_q3_lift_the_leg():
    model = build_leg_model(1)
    data = model.createData()
    A = model.getFrameId("leg1_A")
    pin.framesForwardKinematics(model, data, np.zeros(4))
    z0 = data.oMf[A].translation[2]
    for k in (1, 2):
        q = np.zeros(4)
        q[k] = 0.2
        pin.framesForwardKinematics(model, data, q)
        assert data.oMf[A].translation[2] > z0 + 0.01


def test_leg_index_and_bad_leg():
    model = build_robot_model()
    idx = leg_index(model, 3)
    assert idx.idx_q == (15, 16, 17, 18) and idx.idx_v == (14, 15, 16, 17)
    with pytest.raises(InputError, match="leg must be one of"):
        leg_index(model, 5)
    with pytest.raises(InputError, match="leg must be one of"):
        build_leg_model(0)
