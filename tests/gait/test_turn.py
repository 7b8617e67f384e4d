"""Turning on two diagonal grippers (kamambare/gait/turn.py) and the turns the generator
composes from it (generator.compose_turn), checked from forward kinematics (Pinocchio) of
the configurations: the yaw from the platform's quaternion, the grips from the gripper
frames, the level from the platform's rotation, the legs' hip-to-grip distances from the
hip joints' placements."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

import test_gait as default_checks  # the default walk's checks (tests/gait on the path)
from kamambare.cli import main
from kamambare.errors import UnreachableError
from kamambare.gait import generator as gen
from kamambare.gait import plan_cycle
from kamambare.gait.turn import TurnStances, platform_yaw, rot2
from kamambare.robot.model import build_robot_model, leg_index
from test_generator import FLOOR, GOAL, goal_scenario, walk_states


@pytest.fixture(scope="module")
def turns():
    return TurnStances(gen._family())


def _fk(model, q):
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    return data


@pytest.mark.parametrize("pair", [(1, 3), (2, 4)])
@pytest.mark.parametrize("psi", [-0.4, -0.2, 0.15, 0.4])
def test_a_pair_turns_the_platform_about_its_grips_level_and_by_the_yaw_asked(turns, pair, psi):
    model = turns.family.model
    s = 0.02
    q0, q = turns.family.configuration(pair, s), turns.configuration(pair, s, psi)
    d0, d = _fk(model, q0), _fk(model, q)
    for leg in pair:  # the grips have not moved (point and link-5 orientation)
        f = leg_index(model, leg).frame_A
        err = pin.log6(d0.oMf[f].actInv(d.oMf[f])).vector
        assert np.max(np.abs(err)) < 1e-9
    R = pin.Quaternion(q[6], q[3], q[4], q[5]).toRotationMatrix()
    assert abs(platform_yaw(q) - psi) < 1e-9 and abs(R[2, 2] - 1.0) < 1e-12  # the yaw asked, level
    # the reason: the two legs' hip-to-grip distances in the surface plane are equal
    rho = [np.linalg.norm((d.oMf[leg_index(model, leg).frame_A].translation
                           - d.oMi[model.getJointId(f"leg{leg}_q1")].translation)[:2]) for leg in pair]
    assert abs(rho[0] - rho[1]) < 1e-9
    # and P stays on the circle of radius |s| round the grips' midpoint
    A = [d.oMf[leg_index(model, leg).frame_A].translation[:2] for leg in pair]
    assert abs(np.linalg.norm(q[:2] - 0.5 * (A[0] + A[1])) - s) < 1e-9


def test_off_the_circle_the_platform_does_not_turn_by_the_yaw_asked(turns):
    """The check above can fail: P carried to where the circle would be for ψ, but along the
    centre's direction for a yaw of half of it, lands at another yaw."""
    pair, s, psi = (1, 3), 0.02, 0.4
    wrong = turns.centre(pair, s, psi / 2)
    from kamambare.mechanics.closed_chain import SupportChain

    q0 = turns.family.configuration(pair, s)
    chain = SupportChain(turns.family.model, pair, q0, ("platform_x", "platform_y"))
    q = q0
    for k in range(1, 21):
        q = chain.continue_to(q, q0[:2] + k / 20 * (wrong - q0[:2]))
    assert abs(platform_yaw(q) - psi) > 0.1


def test_the_yaw_reach_is_measured_and_past_it_the_closure_ends(turns):
    reach = turns.reach((1, 3), 0.02)
    assert 0.3 < reach < 0.6  # measured 0.45 rad at 0.02 m
    assert turns.reach((2, 4), 0.02) == pytest.approx(reach)  # a quarter turn maps one pair to the other
    with pytest.raises(UnreachableError) as err:
        turns.configuration((1, 3), 0.02, reach + 0.05)
    assert "cannot turn the platform" in str(err.value)


def test_the_body_rises_as_the_pair_turns(turns):
    """ρ grows with |ψ| (the hips swing away from the grips), so the body rises: h is even
    in ψ and lowest at ψ = 0 (what the lift height of the legs in the air allows for)."""
    h = [turns.height((1, 3), 0.02, psi) for psi in (-0.3, -0.1, 0.0, 0.1, 0.3)]
    assert h[2] == pytest.approx(gen._family().height(0.02), abs=1e-9)
    assert h[0] == pytest.approx(h[4], abs=1e-9) and h[1] == pytest.approx(h[3], abs=1e-9)
    assert h[0] > h[1] > h[2]


# --------------------------------------------------------------------------- composed turns


@pytest.mark.parametrize("yaw", [math.pi / 2, -0.5, 0.3])
def test_the_composed_turn_reaches_the_yaw_in_place(yaw):
    sc = gen.expand_goal(goal_scenario(f"displacement = [0.0, 0.0]\nyaw = {yaw}\nt_f_support = 6.0\n"
                                       "t_f_swing = 6.0"))
    model = build_robot_model()
    ctx, states = walk_states(sc)
    end = states[-1].q
    assert abs(platform_yaw(end) - yaw) < gen.YAW_TOLERANCE  # from the configuration, not the bookkeeping
    assert np.linalg.norm(end[:2] - states[0].q[:2]) < sc.goal.tolerance
    assert sorted(states[-1].gripping) == [1, 2, 3, 4]
    lo, hi = model.lowerPositionLimit[7:], model.upperPositionLimit[7:]
    for st in states:  # level all the way, within the joint ranges
        R = pin.Quaternion(st.q[6], st.q[3], st.q[4], st.q[5]).toRotationMatrix()
        assert abs(R[2, 2] - 1.0) < 1e-9
        assert np.all(st.q[7:] >= lo - 1e-12) and np.all(st.q[7:] <= hi + 1e-12)
    turns_per_stroke = [s["turn_rad"] for s in sc.gait["strokes"]]
    assert sum(turns_per_stroke) == pytest.approx(yaw, abs=1e-9)
    assert all(abs(t) <= 2 * (sc.gait["turn"]["yaw_reach_rad"] - gen.TURN_MARGIN) + 1e-12 for t in turns_per_stroke)
    ends = {spec.name: st for spec, st in zip(sc.stages, states[1:])}
    for g in sc.gait["grips"]:  # each landed gripper is where the generator put it, link 5 normal
        q = ends[g["stage"]].q
        np.testing.assert_allclose(ctx.gripper_point(q, g["leg"]), g["point"], atol=1e-9)
        R = ctx.data.oMf[leg_index(model, g["leg"]).frame_A].rotation
        np.testing.assert_allclose(R[:, 0], [0, 0, -1], atol=1e-9)


def test_a_landing_pair_placed_without_the_turn_does_not_carry_the_next_stroke(monkeypatch):
    """The landings must be rotated with the platform: placing the landing pair's stance in
    the frame of the pair that turned (without the stroke's yaw) fails the turn."""
    real = rot2
    monkeypatch.setattr(gen, "rot2", lambda psi: real(0.0))
    with pytest.raises(Exception):
        sc = gen.expand_goal(goal_scenario("displacement = [0.0, 0.0]\nyaw = 1.5707963\nt_f_support = 6.0\n"
                                           "t_f_swing = 6.0"))
        _, states = walk_states(sc)
        assert abs(platform_yaw(states[-1].q) - 1.5707963) < gen.YAW_TOLERANCE


def test_a_goal_that_turns_and_translates_says_what_the_robot_can_do(capsys, tmp_path):
    f = tmp_path / "turn.toml"
    f.write_text(GOAL.format(goal="displacement = [0.0, 0.3]\nyaw = 1.5707963", gravity=FLOOR, contact=""))
    code = main(["plan", "--scenario", str(f), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 3 and "yaw" in err and "two" in err.lower() and "Traceback" not in err
    assert not (tmp_path / "out").exists()


@pytest.fixture(scope="module")
def planned_turn():
    """A 0.6 rad turn (one stroke, a pair landing) under the default grasp contact."""
    sc = gen.expand_goal(goal_scenario("displacement = [0.0, 0.0]\nyaw = 0.6\nt_f_support = 3.0\n"
                                       "t_f_swing = 6.0"))
    return sc, plan_cycle(sc, jobs=2)


def test_the_planned_turn_converges_and_ends_at_its_yaw(planned_turn):
    sc, stages = planned_turn
    assert all(s.converged for s in stages)
    assert abs(platform_yaw(stages[-1].q[-1]) - 0.6) < gen.YAW_TOLERANCE
    assert np.linalg.norm(stages[-1].q[-1, :2] - stages[0].q[0, :2]) < sc.goal.tolerance


@pytest.mark.parametrize("check", [
    default_checks.test_each_stage_starts_where_the_previous_ended_at_rest,
    default_checks.test_every_motor_respects_its_limits,
])
def test_the_planned_turn_passes_the_default_walks_checks(planned_turn, check):
    check(planned_turn)


def test_the_planned_turn_keeps_its_grips_and_satisfies_the_equations_of_motion(planned_turn):
    model = build_robot_model()
    default_checks.test_grounded_grips_never_move_and_link5_stays_normal(planned_turn, model)
    default_checks.test_swing_torques_and_currents_follow_from_the_reported_motion(planned_turn, model)
    default_checks.test_support_torques_satisfy_the_closed_chain_equations_of_motion(planned_turn, model)


def test_the_shipped_turn_90_example_plans_to_its_yaw(capsys, tmp_path):
    """`kamambare scenario --example turn-90` then `kamambare plan --scenario` on it: exit 0,
    the platform's last configuration (results.json) within YAW_TOLERANCE of a quarter turn
    and within goal.tolerance of where it started."""
    import json

    assert main(["scenario", "--example", "turn-90"]) == 0
    f = tmp_path / "turn-90.toml"
    text = capsys.readouterr().out
    assert "[drive]" not in text
    # the ideal drive: the turn's geometry is the subject (the drive's second solve of each of its
    # stages made this plan take minutes)
    f.write_text(text + "\n[drive]\nideal = true\n")
    assert main(["plan", "--scenario", str(f), "--out", str(tmp_path / "out"), "--no-plots", "--no-replay"]) == 0
    res = json.loads((tmp_path / "out" / "results.json").read_text())
    q0, q1 = np.asarray(res["stages"][0]["q"][0]), np.asarray(res["stages"][-1]["q"][-1])
    assert abs(platform_yaw(q1) - math.pi / 2) < gen.YAW_TOLERANCE
    assert np.linalg.norm(q1[:2] - q0[:2]) < 0.01
    assert all(s["converged"] for s in res["stages"])


def test_a_tight_tolerance_turns_on_smaller_circles():
    """P drifts round the circles in proportion to their radius: a 5 mm tolerance is met by
    halving the radius (goal.offset_min 0.02 → 0.01 m); 1 mm is refused, saying why."""
    sc = gen.expand_goal(goal_scenario("displacement = [0.0, 0.0]\nyaw = 1.5707963\ntolerance = 0.005\n"
                                       "t_f_support = 6.0\nt_f_swing = 6.0"))
    _, states = walk_states(sc)
    assert np.linalg.norm(states[-1].q[:2] - states[0].q[:2]) < 0.005
    assert sc.gait["turn"]["offset_m"] == pytest.approx(0.01)
    with pytest.raises(Exception) as err:
        gen.expand_goal(goal_scenario("displacement = [0.0, 0.0]\nyaw = 1.5707963\ntolerance = 0.001\n"
                                      "t_f_support = 6.0\nt_f_swing = 6.0"))
    assert "from the start" in str(err.value) and "tolerance" in str(err.value)


def test_the_second_turn_stroke_plans_at_a_longer_duration():
    """Regression: the contact's distribution QP, reused and warm started from another sample,
    reported PROXQP_PRIMAL_INFEASIBLE at this stroke's first sample (t_f 6 s) although a fresh
    solve solves it: it is now solved once more from a cold start before being called infeasible."""
    from kamambare.gait import WalkContext, build_walk, initial_state

    sc = gen.expand_goal(goal_scenario("displacement = [0.0, 0.0]\nyaw = 1.5707963\nt_f_support = 6.0\n"
                                       "t_f_swing = 6.0"))
    ctx = WalkContext.from_scenario(sc)
    st = initial_state(ctx)
    for stage in build_walk(sc):
        if stage.spec.name.startswith("02 turn"):
            res, _ = stage.plan(ctx, st)
            assert res.converged and res.contact_model == "grasp"
            return
        st = stage.end_state(ctx, st)
    raise AssertionError("no second turn stroke")
