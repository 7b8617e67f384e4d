"""The gripper's clearance and its Jacobian against finite differences of Pinocchio's forward
kinematics."""

from __future__ import annotations

import numpy as np
import pytest
import pinocchio as pin

from kamambare.errors import InputError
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


def test_batched_chain_equals_pinocchio_per_sample():
    """The batched chain (numpy, all samples at once) against Pinocchio's whole-robot kinematics
    sample by sample: every leg, a tilted and moved platform, other joints (held ones of the leg
    included) away from zero, subsets of the leg's joints moving — h, ∂h/∂θ and ∂²h/∂θ² to round-off."""
    model = build_robot_model()
    rng = np.random.default_rng(11)
    for leg in (1, 2, 3, 4):
        for joints in ((0, 1, 2), (1, 2), (0, 1, 2, 3)):
            q = pin.neutral(model)
            q[:3] = [0.1, -0.2, 0.3]
            q[3:7] = pin.Quaternion(pin.rpy.rpyToMatrix(0.2, -0.3, 0.5)).coeffs()
            q[7:] = rng.uniform(-0.5, 0.5, 16)
            c = Clearance(model, q, leg, joints, np.array([0.1, -0.2, 0.97]), np.array([0.0, 0.1, -0.05]))
            th = rng.uniform(-0.8, 0.8, size=(7, len(joints))) + np.array([0.0, 0.6, -2.0, 0.1])[list(joints)]
            h, J = c.jacobian(th)
            h_ref, J_ref = c.reference_jacobian(th)
            assert np.abs(h - h_ref).max() < 1e-14 and np.abs(c.height(th) - c.reference_height(th)).max() < 1e-14
            assert np.abs(J - J_ref).max() < 1e-14
            assert np.abs(c.hessian(th) - c.reference_hessian(th)).max() < 1e-14
    # the comparison can fail: a held joint (q3 here) taken at zero instead of its q_ref angle is caught
    c = Clearance(model, q, 1, (0, 1), np.array([0.1, -0.2, 0.97]), np.zeros(3))
    c._held[2] = 0.0
    assert np.abs(c.jacobian(th[:, :2])[1] - c.reference_jacobian(th[:, :2])[1]).max() > 1e-3


def test_required_height_ramps_from_a_grip_and_is_free_at_the_target():
    from kamambare.mechanics.clearance import required_height

    for shape, f in (("linear", lambda x: x), ("quadratic", lambda x: x * x)):
        h = required_height(100, 0.02, 0.1, 0.0, 0.0, shape=shape)
        assert h[-1] == -np.inf
        assert h[4] == pytest.approx(0.02 * f(0.05 / 0.1)) and h[49] == pytest.approx(0.02)
        assert h[89] == pytest.approx(0.02) and h[97] == pytest.approx(0.02 * f(0.02 / 0.1))
        lifted = required_height(100, 0.02, 0.1, 0.05, 0.0, shape=shape)  # a start in the air: h_min from the start
        assert lifted[0] == pytest.approx(0.02)
    assert np.array_equal(required_height(40, 0.02, 0.25, 0.0, 0.0),
                          required_height(40, 0.02, 0.25, 0.0, 0.0, shape="quadratic"))  # (the default)
    with pytest.raises(InputError, match="quadratic"):
        required_height(10, 0.02, 0.25, 0.0, 0.0, shape="cubic")


def test_the_ramp_on_a_graded_grid_is_the_formula_at_its_nodes():
    """A graded grid gives t_j / t_f as ``s``: each row is h_min·min(1, (s/r)², ((1 − s)/r)²) at its own
    node (a grip at both ends), the linear one without the squares."""
    from kamambare.mechanics.clearance import required_height

    s = np.array([0.01, 0.05, 0.12, 0.2, 0.5, 0.9, 0.97, 0.995, 1.0])
    r, h_min = 0.25, 0.02
    for shape, p in (("quadratic", 2), ("linear", 1)):
        h = required_height(len(s), h_min, r, 0.0, 0.0, s=s, shape=shape)
        expected = h_min * np.minimum.reduce([np.ones_like(s), (s / r) ** p, ((1 - s) / r) ** p])
        np.testing.assert_allclose(h[:-1], expected[:-1], rtol=1e-14)
        assert h[-1] == -np.inf


@pytest.mark.parametrize("N", [50, 400, 3200, 25600])
def test_the_quadratic_ramp_is_met_by_a_bounded_approach_on_every_grid(N):
    """A grip is reached at rest: a gripper that decelerates at a constant a [m/s²] onto it has
    h(τ) = a τ²/2 at the time τ before it (an independent closed form).  The least such a that meets
    the ramp at every sample is the same on every grid for the quadratic ramp, 2 h_min / t_r²; for
    the linear ramp it is set by the sample one Δt from the grip, 2 h_min / (t_r Δt), and grows ∝ N."""
    from kamambare.mechanics.clearance import required_height

    t_f, h_min, frac = 60.0, 0.02, 0.25
    t_r, dt = frac * t_f, t_f / N
    tau = t_f - dt * np.arange(1, N)  # the time to the grip at t_1..t_(N−1)  [s]
    for shape, a_expected in (("quadratic", 2 * h_min / t_r**2), ("linear", 2 * h_min / (t_r * dt))):
        h = required_height(N, h_min, frac, 0.1, 0.0, shape=shape)[:-1]  # (from the air onto a grip)
        a_least = float(np.max(2.0 * h / tau**2))  # [m/s²] the least constant deceleration meeting every row
        assert a_least == pytest.approx(a_expected, rel=1e-9), shape
