"""The gripper's clearance and its Jacobian against finite differences of Pinocchio's forward
kinematics."""

from __future__ import annotations

import numpy as np
import pytest
import pinocchio as pin

from kamambare.mechanics.clearance import Clearance
from kamambare.robot.model import build_robot_model


def _setup(normal=(0.0, 0.0, 1.0)):
    model = build_robot_model()
    q = pin.neutral(model)
    q[2] = 0.25
    return model, q, Clearance(model, q, 2, (0, 1, 2), np.array(normal), np.zeros(3))


def test_jacobian_against_finite_differences():
    model, q, c = _setup(normal=(0.1, -0.2, 0.97))
    rng = np.random.default_rng(3)
    th = rng.uniform(-0.8, 0.8, size=(6, 3)) + np.array([0.0, 0.6, -2.0])
    h, J = c.jacobian(th)
    assert np.allclose(h, c.height(th), atol=1e-14)
    step = 1e-6
    for b in range(3):
        e = np.zeros(3)
        e[b] = step
        fd = (c.height(th + e) - c.height(th - e)) / (2 * step)
        assert np.max(np.abs(fd - J[:, b])) < 1e-8
    # the check can fail: a Jacobian in the LOCAL frame (the wrong axes) is caught
    pin.computeJointJacobians(model, c.data, c._q(th[0]))
    pin.updateFramePlacements(model, c.data)
    local = c.normal @ pin.getFrameJacobian(model, c.data, c.idx.frame_A, pin.ReferenceFrame.LOCAL)[:3][:, c._iv]
    assert np.max(np.abs(local - J[0])) > 1e-3


def test_hessian_against_finite_differences_of_the_exact_jacobian():
    model, q, c = _setup(normal=(0.1, -0.2, 0.97))
    rng = np.random.default_rng(5)
    th = rng.uniform(-0.8, 0.8, size=(5, 3)) + np.array([0.0, 0.6, -2.0])
    H = c.hessian(th)
    step = 1e-6
    for b in range(3):
        e = np.zeros(3)
        e[b] = step
        fd = (c.jacobian(th + e)[1] - c.jacobian(th - e)[1]) / (2 * step)  # (N, n): ∂²h/∂θ_b∂θ_·
        assert np.max(np.abs(fd - H[:, b, :])) < 1e-8
    assert np.allclose(H, H.transpose(0, 2, 1), atol=1e-15)
    # the check can fail: the cross product of the wrong pair (distal axis × proximal lever) is caught
    pin.computeJointJacobians(model, c.data, c._q(th[0]))
    pin.updateFramePlacements(model, c.data)
    J6 = pin.getFrameJacobian(model, c.data, c.idx.frame_A, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
    wrong = c.normal @ np.cross(J6[3:, c._iv[2]], J6[:3, c._iv[0]])
    assert abs(wrong - H[0, 0, 2]) > 1e-3


def test_required_height_ramps_from_a_grip_and_is_free_at_the_target():
    from kamambare.mechanics.clearance import required_height

    h = required_height(100, 0.02, 0.1, 0.0, 0.0)
    assert h[-1] == -np.inf
    assert h[4] == pytest.approx(0.02 * 0.05 / 0.1) and h[49] == pytest.approx(0.02)
    assert h[89] == pytest.approx(0.02) and h[97] == pytest.approx(0.02 * 0.02 / 0.1)
    lifted = required_height(100, 0.02, 0.1, 0.05, 0.0)  # a start in the air: h_min from the start
    assert lifted[0] == pytest.approx(0.02)
