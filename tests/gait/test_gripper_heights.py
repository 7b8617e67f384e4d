"""gait.support.gripper_heights (the swing's and the support stage's lowest-point checks) against
the context's one-configuration gripper_point and height."""

import numpy as np

from kamambare import gait
from kamambare.gait.scenario import default_scenario
from kamambare.gait.support import gripper_heights


def test_gripper_heights_equal_the_one_point_path_on_every_leg():
    sc = default_scenario()
    ctx = gait.WalkContext.from_scenario(sc)
    q0 = gait.initial_state(ctx).q
    rng = np.random.default_rng(4)
    Q = np.repeat(q0[None], 9, axis=0)
    Q[:, :3] += 0.05 * rng.normal(size=(9, 3))
    Q[:, 7:] += 0.3 * rng.normal(size=(9, 16))
    for leg in (1, 2, 3, 4):
        ref = np.array([ctx.height(ctx.gripper_point(q, leg)) for q in Q])
        got = gripper_heights(ctx, Q, leg)
        assert np.abs(got - ref).max() < 1e-15
        assert np.ptp(ref) > 1e-3  # the configurations differ: the comparison can fail
    # and it does for the wrong leg's frame
    assert np.abs(gripper_heights(ctx, Q, 1) - np.array([ctx.height(ctx.gripper_point(q, 2)) for q in Q])).max() > 1e-3


def _grip_drift_every_row(ctx, grounded, q_ref, Q):
    """grip_drift as it was: every configuration evaluated."""
    import pinocchio as pin

    from kamambare.robot.model import leg_index

    model, data = ctx.model, ctx.data
    frames = [leg_index(model, leg).frame_A for leg in grounded]
    pin.framesForwardKinematics(model, data, q_ref)
    ref = [data.oMf[f].copy() for f in frames]
    worst = 0.0
    for q in Q:
        pin.forwardKinematics(model, data, q)
        for M, f in zip(ref, frames):
            worst = max(worst, float(np.max(np.abs(pin.log6(M.actInv(pin.updateFramePlacement(model, data, f))).vector))))
    return worst


def test_grip_drift_evaluates_each_distinct_grip_pose_once_with_the_same_number():
    """grip_drift evaluates rows equal in the grip frames' path coordinates (free flyer, grounded
    legs) once: the same worst drift as every row evaluated, whether only another leg moves (a
    swing: one distinct row), a grounded leg's joint moves in one row only, or the platform moves."""
    from kamambare.gait.support import grip_drift

    sc = default_scenario()
    ctx = gait.WalkContext.from_scenario(sc)
    q0 = gait.initial_state(ctx).q
    rng = np.random.default_rng(5)
    grounded = (1, 3, 4)
    swing = np.repeat(q0[None], 12, axis=0)
    swing[:, 7 + 4:7 + 8] += 0.3 * rng.normal(size=(12, 4))  # leg 2 swings: the grips do not move
    one = swing.copy()
    one[7, 7 + 13] += 1e-3  # leg 4's third joint, in one row only: that row decides
    platform = swing.copy()
    platform[:, :3] += 1e-3 * rng.normal(size=(12, 3))
    for Q in (swing, one, platform):
        assert grip_drift(ctx, grounded, q0, Q) == _grip_drift_every_row(ctx, grounded, q0, Q)
    assert grip_drift(ctx, grounded, q0, swing) < 1e-12 < grip_drift(ctx, grounded, q0, one)
    assert grip_drift(ctx, grounded, q0, platform) > 1e-4
