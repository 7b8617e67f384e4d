"""The default walk planned end to end, checked against independent computations.

One plan of the packaged default scenario (module fixture); every check recomputes
what it tests from the reported series with plain forward kinematics, RNEA or the
motor equations, not from the planner's own bookkeeping.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from ideal_drive import ideal_drive_text, ideal_scenario

from kamambare.errors import InfeasibleError, UnreachableError
from kamambare.gait import WalkContext, initial_state, place_gripper, plan_cycle
from kamambare.gait.scenario import parse_scenario
from kamambare.robot.model import JOINT_NAMES, URDF_PATH, build_robot_model, leg_index


@pytest.fixture(scope="module")
def plan():
    scenario = ideal_scenario()
    return scenario, plan_cycle(scenario, jobs=2)  # stages planned in two worker processes


@pytest.fixture(scope="module")
def model():
    return build_robot_model()


def _frame(model, data, q, name):
    pin.framesForwardKinematics(model, data, q)
    return data.oMf[model.getFrameId(name)].copy()


def test_every_stage_converged_in_the_columns_of_table_6_4(plan):
    _, stages = plan
    assert [s.name for s in stages] == ["I", "II (l=2)", "II (l=4)", "III (l=1)", "III (l=3)", "III (l=2,4)",
                                        "IV (l=1)", "IV (l=3)"]
    for s in stages:
        assert s.converged, (s.name, s.method, s.notes)
        assert s.iterations >= 1


def test_each_stage_starts_where_the_previous_ended_at_rest(plan):
    _, stages = plan
    # 1e-9 m / rad: what the planner accepts before planning a stage again from its predecessor's
    # actual end (gait/planner.py, CONTINUITY_TOL: the SQP meets a stage's end conditions to
    # 4e-12-1e-10), 1e4 below the simulation's tracking error; a stage started anywhere else fails
    for prev, nxt in zip(stages, stages[1:]):
        np.testing.assert_allclose(nxt.q[0], prev.q[-1], atol=1e-9, rtol=0, err_msg=nxt.name)
    for s in stages:
        np.testing.assert_allclose(s.v[0], 0.0, atol=1e-12, err_msg=s.name)
        np.testing.assert_allclose(s.v[-1], 0.0, atol=1e-9, err_msg=s.name)
        assert s.q.shape == (s.N + 1, 23) and s.v.shape == (s.N + 1, 22) and s.a.shape == (s.N, 22)


def test_grounded_grips_never_move_and_link5_stays_normal(plan, model):
    _, stages = plan
    data = model.createData()
    for s in stages:
        for leg in s.grounded:
            ref = _frame(model, data, s.q[0], f"leg{leg}_A")
            np.testing.assert_allclose(ref.rotation[:, 0], [0, 0, -1], atol=1e-9, err_msg=f"{s.name} leg {leg}")
            for q in s.q:
                M = _frame(model, data, q, f"leg{leg}_A")
                np.testing.assert_allclose(M.translation, ref.translation, atol=1e-9)
                np.testing.assert_allclose(M.rotation, ref.rotation, atol=1e-9)
            assert abs(ref.translation[2]) < 1e-9  # on the surface z = 0


def test_swings_land_on_their_targets_with_link5_normal_and_never_touch_the_surface(plan, model):
    scenario, stages = plan
    data = model.createData()
    specs = {sp.name: sp for sp in scenario.stages}
    for s in stages:
        if s.kind != "swing":
            continue
        leg = s.legs[0]
        target = np.asarray(specs[s.name].grip_target)
        end = _frame(model, data, s.q[-1], f"leg{leg}_A")
        np.testing.assert_allclose(end.translation, target, atol=1e-9, err_msg=s.name)
        np.testing.assert_allclose(end.rotation[:, 0], [0, 0, -1], atol=1e-9, err_msg=s.name)
        heights = [_frame(model, data, q, f"leg{leg}_A").translation[2] for q in s.q]
        assert min(heights) >= -1e-9, (s.name, min(heights))
    # legs locked in the air during support stages stay above the surface too
    for s in stages:
        if s.kind == "support":
            for leg in set(range(1, 5)) - set(s.grounded):
                heights = [_frame(model, data, q, f"leg{leg}_A").translation[2] for q in s.q]
                assert min(heights) > 0.0, (s.name, leg, min(heights))


def test_the_platform_ends_displaced_forward(plan):
    scenario, stages = plan
    p0 = stages[0].q[0, :3]
    p1 = stages[-1].q[-1, :3]
    np.testing.assert_allclose(p0, scenario.start.platform_position, atol=1e-12)
    d = p1 - p0
    assert d[1] > 0.15  # forward along +y, as the thesis's walk
    assert abs(d[0]) < 1e-6 and abs(d[2]) < 1e-6  # the zig-zag closes in x and in height
    # and the body stays level all the way (the closure of a cross-diagonal move)
    for s in stages:
        for q in s.q:
            R = pin.Quaternion(q[3:7]).toRotationMatrix()
            assert R[2, 2] > 1 - 1e-9


def test_swing_torques_and_currents_follow_from_the_reported_motion(plan, model):
    """RNEA of the whole robot with the platform still (independent of the leg model and of
    the optimiser's load object) reproduces the load torques; the motor equations the currents,
    through the drive's torque (the smooth model at the stage's reported band ω)."""
    from kamambare.mechanics.drive import smooth_drive_torque

    scenario, stages = plan
    motor = scenario.motor_params()
    r = scenario.r
    fixed = pin.buildModelFromUrdf(str(URDF_PATH))
    fixed.gravity = pin.Motion(np.array(scenario.gravity), np.zeros(3))
    fdata = fixed.createData()
    for s in stages:
        if s.kind != "swing":
            continue
        for js in s.joints:
            k = JOINT_NAMES.index(js.name)
            tau = np.array([pin.rnea(fixed, fdata, s.q[j + 1, 7:], s.v[j + 1, 6:], s.a[j, 6:])[k]
                            for j in range(s.N)])
            np.testing.assert_allclose(js.tau_load, tau, atol=1e-9, err_msg=f"{s.name} {js.name}")
            u = motor.J_m * js.ddtheta / r + motor.B_m * js.dtheta[1:] / r
            np.testing.assert_allclose(js.u, u, rtol=1e-7, atol=1e-12)
            info = s.energy_balance.get("drive_solve")
            tau_drive = tau if info is None else smooth_drive_torque(
                tau, js.dtheta[1:], scenario.drive, info["smoothing_speed_rad_s"], scenario.drive.torque_scale_Nm).value
            i = (u + r * tau_drive) / motor.K_m
            np.testing.assert_allclose(js.current, i, rtol=1e-7, atol=1e-9)
            V = motor.R_a * i + motor.K_b * js.dtheta[1:] / r
            np.testing.assert_allclose(js.voltage, V, rtol=1e-7, atol=1e-8)


def test_every_motor_respects_its_limits(plan):
    scenario, stages = plan
    lim = scenario.limits
    for s in stages:
        total = np.zeros(s.N)
        for js in s.joints:
            assert np.max(np.abs(js.current)) <= js.I_max * (1 + 1e-7), (s.name, js.name)
            assert np.max(np.abs(js.voltage)) <= lim.V_max_V * (1 + 1e-7), (s.name, js.name)
            assert js.theta_min - 1e-9 <= js.theta.min() and js.theta.max() <= js.theta_max + 1e-9
            total += np.abs(js.current)
        cap = lim.total_current_stage_A if s.kind == "support" else lim.total_current_swing_leg_A
        assert total.max() <= cap * (1 + 1e-7)


def test_support_stages_have_two_independent_joints_and_dependents(plan):
    _, stages = plan
    for s in stages:
        if s.kind == "support":
            roles = [js.role for js in s.joints]
            assert roles.count("independent") == 2  # the measured mobility of two diagonal grips
            assert roles.count("dependent") == 6


# --------------------------------------------------------------------------- bad requests


def _scenario_with(text_old: str, text_new: str):
    text = ideal_drive_text()
    assert text_old in text
    return parse_scenario(text.replace(text_old, text_new, 1), source="edited default")


def test_the_plan_does_not_depend_on_how_many_processes_plan_it(plan):
    """In order in this process (jobs=1) and in two workers: the same stages, bit for bit."""
    scenario, stages = plan
    serial = plan_cycle(scenario, jobs=1)
    for a, b in zip(stages, serial):
        assert (a.name, a.method, a.iterations, a.t_f) == (b.name, b.method, b.iterations, b.t_f)
        assert (a.spectral_radius, a.lipschitz_bound) == (b.spectral_radius, b.lipschitz_bound)
        np.testing.assert_array_equal(a.q, b.q)
        for ja, jb in zip(a.joints, b.joints):
            np.testing.assert_array_equal(ja.current, jb.current)


def test_workers_take_the_longest_stages_first():
    """The packaged default's dispatch: the support stages, then the swings by N (the lifts' and IV's
    400 before II's 200), ties in the scenario's order."""
    from kamambare.gait.planner import build_walk, dispatch_order
    from kamambare.gait.scenario import default_scenario

    sc = default_scenario()
    stages = build_walk(sc)
    names = [stages[k].spec.name for k in dispatch_order(stages, sc.optimizer)]
    assert names == ["I", "III (l=2,4)", "III (l=1)", "III (l=3)", "IV (l=1)", "IV (l=3)", "II (l=2)", "II (l=4)"]


def test_a_stage_whose_predecessor_ended_off_its_planned_start_is_planned_again(monkeypatch):
    """The continuity fallback: with a tolerance no gap meets, every stage after the first is
    planned again from where its predecessor actually ended, and the motion joins exactly."""
    import dataclasses

    from kamambare import gait

    scenario = ideal_scenario()
    short = dataclasses.replace(scenario, stages=scenario.stages[:2])
    monkeypatch.setattr(gait.planner, "CONTINUITY_TOL", -1.0)
    said = []
    stages = plan_cycle(short, progress=said.append, jobs=1)
    assert sum("planning it again" in m for m in said) == 1
    np.testing.assert_array_equal(stages[1].q[0], stages[0].q[-1])


def test_an_error_in_a_worker_arrives_with_its_stage_and_context():
    import pickle

    from kamambare.errors import LimitsError

    e = LimitsError("no motion meets the limits", joint="leg1_q1", limit="current").within(stage="I")
    back = pickle.loads(pickle.dumps(e))
    assert type(back) is LimitsError and back.context == e.context and str(back) == str(e)
    assert back.exit_code == 3


def test_unreachable_platform_target_names_stage_and_distance():
    sc = ideal_scenario()
    # stage I: ask for 0.5 m across the diagonal instead of 0.13 m
    old = sc.stages[0].platform_target
    new = (sc.start.platform_position[0] + 0.35, sc.start.platform_position[1] + 0.35)
    bad = _scenario_with(f"platform_target = [{old[0]!r}, {old[1]!r}]", f"platform_target = [{new[0]!r}, {new[1]!r}]")
    with pytest.raises(UnreachableError, match=r"stage I.*out of reach on legs \(1, 3\)"):
        plan_cycle(bad)


def test_inconsistent_grip_target_names_leg_and_nearest_placement():
    sc = ideal_scenario()
    ctx = WalkContext.from_scenario(sc)
    state = initial_state(ctx)
    target = np.asarray(sc.stages[1].grip_target) + np.array([0.05, 0.0, 0.0])
    with pytest.raises(UnreachableError, match=r"leg 2.*cannot be reached with link 5 normal.*nearest placement"):
        place_gripper(ctx, state.q, 2, target, stage="II (l=2)")


def test_start_grip_that_cannot_be_held_is_an_input_location():
    sc = ideal_scenario()
    g = sc.start.grips[0]
    bad = _scenario_with(f"leg1 = [{g[0]!r}, {g[1]!r}, {g[2]!r}]", f"leg1 = [{g[0] + 0.2!r}, {g[1]!r}, {g[2]!r}]")
    with pytest.raises(InfeasibleError, match=r"start\.grips\.leg1"):
        plan_cycle(bad)


def test_grip_target_typed_with_six_decimals_lands_on_the_nearest_normal_placement(plan):
    sc, stages = plan
    ctx = WalkContext.from_scenario(sc)
    q_start = stages[0].q[-1]  # where II (l=2) starts
    exact = np.asarray(sc.stages[1].grip_target)
    typed = np.round(exact, 6)
    assert np.linalg.norm(typed - exact) > 1e-8
    joints = place_gripper(ctx, q_start, 2, typed, stage="II (l=2)")
    q = q_start.copy()
    q[list(leg_index(ctx.model, 2).idx_q)] = joints
    A = ctx.gripper_point(q, 2)
    np.testing.assert_allclose(A, exact, atol=2e-6)
    model, data = ctx.model, ctx.data
    pin.framesForwardKinematics(model, data, q)
    np.testing.assert_allclose(data.oMf[model.getFrameId("leg2_A")].rotation[:, 0], [0, 0, -1], atol=1e-9)
    assert abs(A[2]) < 1e-9


def test_gripper_placement_agrees_with_the_closed_form_grounded_leg_ik(model):
    """kamambare.robot.kinematics.grounded_leg_ik (closed form: q1 puts the leg's plane through the
    vertical, q2 + q3 points link 4 down) against the Gauss–Newton placement on Pinocchio."""
    from kamambare.gait import GripperPlacer
    from kamambare.robot.kinematics import grounded_leg_ik

    data = model.createData()
    placer = GripperPlacer(model, data, np.array([0.0, 0.0, 1.0]))
    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(20):
        rpy = np.r_[rng.uniform(-0.08, 0.08, 2), rng.uniform(-np.pi, np.pi)]
        R = pin.rpy.rpyToMatrix(*rpy)
        P = np.r_[rng.uniform(-1, 1, 2), rng.uniform(0.2, 0.3)]
        for leg in (1, 2, 3, 4):
            for joints in grounded_leg_ik(leg, P, R, 0.0):
                idx = list(leg_index(model, leg).idx_q)
                q = np.concatenate([P, pin.Quaternion(R).coeffs(), np.zeros(16)])
                q[idx] = joints
                lo, hi = model.lowerPositionLimit[idx], model.upperPositionLimit[idx]
                if np.any(joints < lo) or np.any(joints > hi):
                    continue
                pin.framesForwardKinematics(model, data, q)
                target = data.oMf[model.getFrameId(f"leg{leg}_A")].translation.copy()
                guess = q.copy()
                guess[idx[:3]] += rng.uniform(-0.05, 0.05, 3)  # start near, not at, the answer
                found = place_gripper(placer, guess, leg, target, stage="test")
                np.testing.assert_allclose(found[:3], joints[:3], atol=1e-7)
                checked += 1
    assert checked >= 20


def test_support_torques_satisfy_the_closed_chain_equations_of_motion(plan, model):
    """Every joint's reported load torque in a support stage is the closed chain's solution of
    M a + h = Sᵀτ + J_cᵀλ under the scenario's contact model at the reported (q, v, a):
    recomputed here with a fresh SupportChain (independent of the fast load the optimiser
    used), residual checked too."""
    from kamambare.mechanics.closed_chain import SupportChain

    scenario, stages = plan
    for s in stages:
        if s.kind != "support":
            continue
        chain = SupportChain(model, s.grounded, s.q[0], [js.name for js in s.joints if js.role == "independent"],
                             stage=s.name, gravity_world=scenario.gravity, contact=scenario.contact,
                             surface_normal=scenario.start.surface_normal)
        for j in range(0, s.N, 7):
            sol = chain.inverse_dynamics(s.q[j + 1], s.v[j + 1], s.a[j])
            assert sol.residual < 1e-8
            for js in s.joints:
                k = JOINT_NAMES.index(js.name)
                assert abs(js.tau_load[j] - sol.tau[k]) < 1e-8, (s.name, js.name, j)
