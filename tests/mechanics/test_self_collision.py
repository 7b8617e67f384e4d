"""Self-collision from the URDF's collision bodies (Coal through Pinocchio): the pairs, a distance
against an independent segment-to-segment computation, and the planner's error on contact."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from scipy.optimize import minimize

from kamambare.errors import InfeasibleError
from kamambare.gait.collision_check import check_self_collision
from kamambare.gait.context import WalkContext, initial_state
from kamambare.gait.scenario import default_scenario
from kamambare.mechanics.self_collision import SelfCollision
from kamambare.optimise.stage_result import StageResult

Q3 = 7 + 4 + 2  # leg 2's q3 in q


@pytest.fixture(scope="module")
def setup():
    sc = default_scenario()
    ctx = WalkContext.from_scenario(sc)
    return ctx, SelfCollision(ctx.model), initial_state(ctx).q


def _folded(q0, q3):
    q = q0.copy()
    q[Q3 - 1], q[Q3] = 2.3, q3  # leg 2 (in the air) lifted and folded
    return q


def test_every_pair_but_a_body_and_its_parent(setup):
    _, sc, _ = setup
    pairs = set(sc.pairs)
    assert len(sc.names) == 17 and len(pairs) == 120
    assert ("platform", "leg1_link2") not in pairs and ("leg1_link2", "leg1_link3") not in pairs
    assert ("platform", "leg1_link3") in pairs and ("leg2_link3", "leg2_gripper") in pairs


def test_a_distance_against_an_independent_minimisation(setup):
    """Folded at the URDF's limit (q3 = −170°), link 3 and the gripper pass 13 mm apart.  The
    closest point of the gripper is on its proximal end disk, that of link 3 on its side: so the
    distance is min over s ∈ [0, 1] (link 3's axis) and the points p of the disk (radius 9.6 mm,
    centre b(0), normal the gripper's axis) of ‖a(s) − p‖ − r_3, by SciPy, against Coal's."""
    ctx, sc, q0 = setup
    q = _folded(q0, -2.9670597283903604)
    got = {(a.first, a.second): a.distance_m for a in sc.closest(q[None])}[("leg2_link3", "leg2_gripper")]
    model, data = ctx.model, ctx.model.createData()
    pin.framesForwardKinematics(model, data, q)
    M3, Mg = data.oMf[model.getFrameId("leg2_link3")], data.oMf[model.getFrameId("leg2_gripper")]

    def gap(x):
        s, rho, phi = x
        a = M3.translation + M3.rotation[:, 0] * 0.3 * s
        p = Mg.translation + rho * (np.cos(phi) * Mg.rotation[:, 1] + np.sin(phi) * Mg.rotation[:, 2])
        return np.linalg.norm(a - p) - 0.012

    best = min((minimize(gap, x0, bounds=[(0, 1), (0, 0.0096), (-4 * np.pi, 4 * np.pi)], method="L-BFGS-B",
                         options={"ftol": 1e-15, "gtol": 1e-12})
                for x0 in ([0.3, 0.005, 0.0], [0.4, 0.005, 2.0], [0.3, 0.005, 4.0], [0.5, 0.001, -2.0])),
               key=lambda r: r.fun)
    assert 0.0 < best.x[0] < 1.0
    assert got == pytest.approx(best.fun, abs=2e-6)
    assert 0.005 < got < 0.03


def test_links_that_meet_are_an_error_naming_stage_links_and_time(setup):
    ctx, _, q0 = setup
    Q = np.repeat(q0[None], 11, axis=0)
    res = StageResult(name="II (l=2)", kind="swing", legs=(2,), grounded=(1, 3), method="m", t_f=10.0, N=10)
    res.q = Q.copy()
    check_self_collision(ctx, res)  # the start stance: nothing meets
    Q[4:] = _folded(q0, -3.1)  # past the URDF's −170°: the gripper folds into link 3
    res.q = Q
    with pytest.raises(InfeasibleError, match=r"leg2_link3 and leg2_gripper meet at t = 4 s \(sample 4 of 10\)") as e:
        check_self_collision(ctx, res)
    assert e.value.exit_code == 3 and "II (l=2)" in str(e.value)
