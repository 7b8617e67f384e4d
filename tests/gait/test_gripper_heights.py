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
