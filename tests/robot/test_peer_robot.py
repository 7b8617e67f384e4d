"""Generality: the swing optimiser on a leg of a peer quadruped (Solo12 from example-robot-data)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from scipy.integrate import solve_ivp

from kamambare.mechanics.loads import RneaLoad
from kamambare.optimise.method import solve_stage
from kamambare.optimise.qp import JointSpec, StageProblem
from kamambare.robot.params import MotorParams

SHARE = Path(pin.__file__).resolve()
for parent in SHARE.parents:
    if (parent / "cmeel.prefix" / "share").exists():
        SHARE = parent / "cmeel.prefix" / "share"
        break
URDF = SHARE / "example-robot-data" / "robots" / "solo_description" / "robots" / "solo12.urdf"

#: A Solo-like actuator (brushless motor through a 9:1 belt reduction): numbers for this test only.
SOLO_MOTOR = MotorParams(R_a=0.35, K_m=0.025, K_b=0.025, B_m=1e-5, J_m=4e-5, V_max=24.0)
SOLO_R = 1.0 / 9.0
STAND = {"HAA": 0.0, "HFE": 0.8, "KFE": -1.6}


@pytest.fixture(scope="module")
def solo():
    if not URDF.exists():
        pytest.skip(f"example-robot-data's Solo12 not installed at {URDF}")
    # the kinematic/inertial model needs no meshes; package_dirs would matter for the geometry only
    model = pin.buildModelFromUrdf(str(URDF))  # fixed base: the body held, one leg swinging
    q_ref = np.zeros(model.nq)
    for j in range(1, model.njoints):
        q_ref[model.joints[j].idx_q] = STAND[model.names[j].split("_")[1]]
    return model, q_ref


def swing(N=100, t_f=1.0):
    specs = (
        JointSpec("FL_HAA", 0.0, 0.1, -0.5, 0.5, 12.0),
        JointSpec("FL_HFE", 0.8, 0.5, -0.2, 1.6, 12.0),
        JointSpec("FL_KFE", -1.6, -1.2, -2.6, -0.4, 12.0, ((N // 2, -2.1),)),  # fold to lift the foot
    )
    return StageProblem("swing FL (Solo12)", specs, N, t_f, SOLO_MOTOR, SOLO_R)


def test_solo_swing_is_planned_and_dynamically_consistent(solo):
    model, q_ref = solo
    p = swing()
    load = RneaLoad(model, ("FL_HAA", "FL_HFE", "FL_KFE"), q_ref=q_ref)
    s = solve_stage(p, load)
    assert s.converged
    # independent dynamics: CRBA + nonLinearEffects on the Solo model
    data = model.createData()
    idx = [model.joints[model.getJointId(n)].idx_v for n in load.joint_names]
    for j in range(0, p.N, 7):
        q = q_ref.copy(); v = np.zeros(model.nv); a = np.zeros(model.nv)
        q[idx], v[idx], a[idx] = s.theta[j + 1], s.dtheta[j + 1], s.ddtheta[j]
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        tau = (M @ a + pin.nonLinearEffects(model, data, q, v))[idx]
        np.testing.assert_allclose(tau, s.tau[j], atol=1e-7 if s.method == "fixed-point" else 1e-10)
    # re-integrate the motors and check terminal conditions and limits
    m = p.motor
    for b, js in enumerate(p.joints):
        x = np.array([js.theta0 / SOLO_R, 0.0])
        th = [js.theta0]
        for uj in s.u[:, b]:
            x = solve_ivp(lambda t, y: [y[1], (uj - m.B_m * y[1]) / m.J_m], (0, p.dt), x,
                          method="DOP853", rtol=1e-13, atol=1e-12).y[:, -1]
            th.append(SOLO_R * x[0])
        th = np.array(th)
        assert np.abs(th - s.theta[:, b]).max() <= 1e-9
        assert abs(th[-1] - js.theta_target) <= 1e-9 and abs(SOLO_R * x[1]) <= 1e-9
        for k, value in js.via_points:
            assert abs(th[k] - value) <= 1e-9
        assert js.theta_min - 1e-9 <= th.min() and th.max() <= js.theta_max + 1e-9
    assert np.abs(s.current).max() <= 12.0 + 1e-9 and np.abs(s.voltage).max() <= 24.0 + 1e-9
    assert s.energy.joule_J > 0


def test_solo_load_rejects_an_unknown_joint(solo):
    model, q_ref = solo
    from kamambare.errors import InputError

    with pytest.raises(InputError, match="FL_XYZ"):
        RneaLoad(model, ("FL_XYZ",), q_ref=q_ref)
