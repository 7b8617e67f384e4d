"""The gait generator: a [goal] composed into stages, planned, and checked as any plan.

The composed walk is checked from the configurations (forward kinematics of the stages'
end states, and of the planned series), not from the generator's own bookkeeping; the
planned walk with the default walk's checks (tests/gait/test_gait.py) run on it.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

import test_gait as default_checks  # the default walk's checks (tests/gait on the path)
from kamambare.cli import main
from kamambare.errors import InfeasibleError, ScenarioError
from kamambare.gait import WalkContext, build_walk, initial_state, plan_cycle
from kamambare.gait import generator as gen
from kamambare.gait.examples import example_names, example_text
from kamambare.gait.scenario import parse_scenario
from kamambare.gait.support import SupportStage
from kamambare.gait.swing import SwingStage
from kamambare.robot.model import build_robot_model, leg_index

GOAL = """schema = "kamambare.scenario/1"
description = "test goal"
[motor]
J_m = 5.0e-6
[gravity]
vector = {gravity}
[optimizer]
N = 20
[drive]
ideal = true
[goal]
{goal}
{contact}"""
FLOOR = "[0.0, 0.0, -9.81]"
WALL = "[0.0, -9.81, 0.0]"


def goal_scenario(goal: str, gravity: str = FLOOR, contact: str = ""):
    return parse_scenario(GOAL.format(goal=goal, gravity=gravity, contact=contact))


def walk_states(scenario):
    """The start state and every stage's end state (the stages' own end_state), in order."""
    ctx = WalkContext.from_scenario(scenario)
    state = initial_state(ctx)
    out = [state]
    for spec in scenario.stages:
        stage = SupportStage(spec) if spec.kind == "support" else SwingStage(spec)
        state = stage.end_state(ctx, state)
        out.append(state)
    return ctx, out


# --------------------------------------------------------------------------- reading a goal


def test_a_goal_scenario_reads_without_start_or_stages():
    sc = goal_scenario('displacement = [0.1, -0.2]\nobjective = "time"\nyaw = 0.0')
    assert sc.goal is not None and sc.stages == ()
    assert sc.goal.displacement == (0.1, -0.2) and sc.goal.objective == "time"


@pytest.mark.parametrize("goal, extra, key", [
    ('displacement = [0.1]', "", "goal.displacement"),
    ('displacement = [0.1, 0.0]\nobjective = "fast"', "", "goal.objective"),
    ('displacement = [0.1, 0.0]\nstride = 0.1', "", "goal.stride"),
    ('displacement = [0.1, 0.0]\noffset_min = 0.2', "", "goal.offset_max"),
    ('displacement = [0.1, 0.0]', '[[stages]]\nname = "x"', "stages"),
])
def test_a_bad_goal_names_its_key(goal, extra, key):
    with pytest.raises(ScenarioError) as err:
        parse_scenario(GOAL.format(goal=goal, gravity=FLOOR, contact="") + extra)
    assert err.value.context["key"] == key


# --------------------------------------------------------------------------- composing


@pytest.mark.parametrize("d", [(0.0, 0.3), (0.25, 0.0), (-0.1, 0.17), (0.13 / math.sqrt(2), 0.13 / math.sqrt(2))])
def test_the_composed_walk_carries_the_platform_by_the_goal(d):
    sc = gen.expand_goal(goal_scenario(f"displacement = {list(d)}\nt_f_support = 6.0\nt_f_swing = 6.0"))
    ctx, states = walk_states(sc)
    p0, p1 = states[0].q[:3], states[-1].q[:3]
    np.testing.assert_allclose(p1[:2] - p0[:2], d, atol=1e-9)  # from the configurations, not the bookkeeping
    assert sorted(states[-1].gripping) == [1, 2, 3, 4]  # the walk ends standing on all four
    for st in states:  # level, at yaw 0, all the way
        assert abs(st.q[3]) < 1e-9 and abs(st.q[4]) < 1e-9 and abs(st.q[5]) < 1e-9


def test_the_displacement_check_fails_when_the_strokes_go_the_wrong_way(monkeypatch):
    """The check above can fail: with the two diagonals' directions swapped the strokes
    carry P along x instead of y."""
    monkeypatch.setattr(gen, "ACROSS", {(1, 3): gen.U13, (2, 4): gen.U24})
    gen._family.cache_clear()
    try:
        sc = gen.expand_goal(goal_scenario("displacement = [0.0, 0.2]\nt_f_support = 6.0\nt_f_swing = 6.0"))
        _, states = walk_states(sc)
        assert np.linalg.norm(states[-1].q[:2] - states[0].q[:2] - [0.0, 0.2]) > 0.1
    except InfeasibleError:
        pass  # or the swapped stances do not even close: either way not the goal
    finally:
        gen._family.cache_clear()


@pytest.mark.parametrize("cross", [False, True])
def test_strokes_and_grips_are_within_reach_and_the_joint_ranges(cross):
    sc = gen.expand_goal(goal_scenario(f"displacement = [0.0, {0.45 if not cross else 0.9}]\nt_f_support = 6.0\n"
                                       f"t_f_swing = 6.0\ncross_symmetric = {str(cross).lower()}"))
    goal = sc.goal
    model = build_robot_model()
    ctx, states = walk_states(sc)
    lo, hi = model.lowerPositionLimit[7:], model.upperPositionLimit[7:]
    for st in states:
        assert np.all(st.q[7:] >= lo - 1e-12) and np.all(st.q[7:] <= hi + 1e-12)
    for s in sc.gait["strokes"]:
        for off in (s["offset_from_m"], s["offset_to_m"]):  # never at rest near the singular symmetric stance
            assert goal.offset_min - 1e-12 <= abs(off) <= goal.offset_max + 1e-12
        if cross:
            assert s["length_m"] <= 2 * goal.offset_max + 1e-12
            if s["through_symmetric_stance"]:  # never symmetric about it (the middle sample would sit on it)
                assert abs(abs(s["offset_from_m"]) - abs(s["offset_to_m"])) >= gen.CROSS_ASYMMETRY - 1e-12
        else:
            assert s["length_m"] <= goal.offset_max - goal.offset_min + 1e-12
            assert s["offset_from_m"] * s["offset_to_m"] > 0  # never through the singular symmetric stance
    if cross:  # the long strokes: twice the one-sided ones
        assert sum(s["through_symmetric_stance"] for s in sc.gait["strokes"]) >= 4
        assert max(s["length_m"] for s in sc.gait["strokes"]) > 0.28
    ends = {spec.name: st for spec, st in zip(sc.stages, states[1:])}
    for g in sc.gait["grips"]:  # each landed gripper is where the generator put it, link 5 normal
        q = ends[g["stage"]].q
        np.testing.assert_allclose(ctx.gripper_point(q, g["leg"]), g["point"], atol=1e-9)
        ctx.gripper_point(q, g["leg"])
        R = ctx.data.oMf[leg_index(model, g["leg"]).frame_A].rotation
        np.testing.assert_allclose(R[:, 0], [0, 0, -1], atol=1e-9)
    # the ±q4 range is kept over many strokes because every leg lands with its stance's roll
    assert len(sc.gait["strokes"]) >= 6


def test_without_the_landing_roll_a_long_walk_runs_out_of_q4(monkeypatch):
    """Why grips set gripper_roll: a leg that lands with the roll it left with carries each
    stroke's turn of q4 into the next, and four strokes on a pair take q4 past its range."""
    monkeypatch.setattr(gen.StanceFamily, "roll", lambda self, pair, s, leg: None)
    with pytest.raises(InfeasibleError) as err:
        gen.expand_goal(goal_scenario("displacement = [0.0, 0.9]\nt_f_support = 6.0\nt_f_swing = 6.0"))
    assert "q4" in str(err.value) and "past its lower limit" in str(err.value)


def test_a_stance_range_past_the_closure_is_infeasible():
    with pytest.raises(InfeasibleError) as err:
        gen.expand_goal(goal_scenario("displacement = [0.0, 0.2]\noffset_max = 0.2\nt_f_support = 6.0\n"
                                      "t_f_swing = 6.0"))
    assert "stance design" in str(err.value) or "stroke" in str(err.value)


# --------------------------------------------------------------------------- planned


@pytest.fixture(scope="module")
def plan():
    sc = gen.expand_goal(goal_scenario("displacement = [0.0, 0.2]\nt_f_support = 6.0\nt_f_swing = 6.0"))
    return sc, plan_cycle(sc, jobs=2)


def test_the_planned_walk_reaches_the_goal_and_converges(plan):
    sc, stages = plan
    assert [s.name for s in stages] == [st.spec.name for st in build_walk(sc)]
    assert len(stages) < len(sc.stages)  # the two legs of a pair swing at once
    assert all(s.converged for s in stages)
    d = stages[-1].q[-1, :2] - stages[0].q[0, :2]
    assert np.linalg.norm(d - np.asarray(sc.goal.displacement)) < sc.goal.tolerance
    np.testing.assert_allclose(d, sc.goal.displacement, atol=1e-9)


@pytest.mark.parametrize("check", [
    default_checks.test_each_stage_starts_where_the_previous_ended_at_rest,
    default_checks.test_every_motor_respects_its_limits,
])
def test_the_generated_walk_passes_the_default_walks_checks(plan, check):
    check(plan)


def test_the_generated_walk_keeps_its_grips(plan):
    default_checks.test_grounded_grips_never_move_and_link5_stays_normal(plan, build_robot_model())


def test_every_swinging_leg_lands_on_its_target_and_never_touches_the_surface(plan):
    """Pairs included: each leg of a two-leg stage ends at its own spec's target, link 5 normal."""
    sc, stages = plan
    model = build_robot_model()
    data = model.createData()
    targets = {}
    for sp in sc.stages:
        if sp.kind == "swing":
            targets.setdefault(sp.leg, []).append(np.asarray(sp.grip_target))
    seen = {leg: 0 for leg in targets}
    for s in stages:
        if s.kind != "swing":
            continue
        for leg in s.legs:
            end = default_checks._frame(model, data, s.q[-1], f"leg{leg}_A")
            np.testing.assert_allclose(end.translation, targets[leg][seen[leg]], atol=1e-9, err_msg=s.name)
            np.testing.assert_allclose(end.rotation[:, 0], [0, 0, -1], atol=1e-9, err_msg=s.name)
            seen[leg] += 1
            heights = [default_checks._frame(model, data, q, f"leg{leg}_A").translation[2] for q in s.q]
            assert min(heights) >= -1e-9, (s.name, leg, min(heights))
    assert seen == {leg: len(v) for leg, v in targets.items()}


def test_the_holding_torques_of_two_legs_swinging_at_once_solve_the_equations_of_motion(plan):
    """Recomputed per sample by the closed chain's inverse dynamics with both legs' (q, v, a)
    (not the batched holding series the stage used)."""
    from kamambare.mechanics.closed_chain import SupportChain
    from kamambare.robot.model import JOINT_NAMES

    sc, stages = plan
    model = build_robot_model()
    pairs = [s for s in stages if s.kind == "swing" and len(s.legs) == 2]
    assert pairs
    for s in pairs[:2]:
        chain = SupportChain(model, s.grounded, s.q[0], (), stage=s.name, gravity_world=sc.gravity) \
            if len(s.grounded) == 3 else SupportChain(model, s.grounded, s.q[0],
                                                      [f"leg{s.grounded[0]}_q1", f"leg{s.grounded[1]}_q1"],
                                                      stage=s.name, gravity_world=sc.gravity)
        hold = [k for k, nm in enumerate(JOINT_NAMES) if int(nm[3]) not in s.legs]
        moving = np.abs(s.v[1:, 6:]).max(axis=1) > 0
        assert moving.any()
        for j in range(0, s.N, 5):
            sol = chain.inverse_dynamics(s.q[j + 1], s.v[j + 1], s.a[j])
            assert sol.residual < 1e-8
            np.testing.assert_allclose(s.holding_torque[j], sol.tau[hold], atol=1e-8, err_msg=f"{s.name} {j}")
        # the check can fail: the holding torques of one leg swinging alone are not these
        la = s.legs[0]
        ia = leg_index(model, la)
        alone, _ = chain.holding_torque_series(la, s.q[1:, list(ia.idx_q)], s.v[1:, list(ia.idx_v)],
                                               s.a[:, list(ia.idx_v)])
        assert np.max(np.abs(alone[:, hold] - s.holding_torque)) > 1e-4


def test_the_generated_walk_satisfies_the_equations_of_motion(plan):
    model = build_robot_model()
    default_checks.test_swing_torques_and_currents_follow_from_the_reported_motion(plan, model)
    default_checks.test_support_torques_satisfy_the_closed_chain_equations_of_motion(plan, model)


def test_a_wall_goal_sideways_plans_and_holds_the_grips():
    """The generator's geometry on a wall (gravity along −y), under the free-wrench weld: the
    default grasp model's bending bound refuses this sideways stroke on a wall (what a grasp
    can hold decides what a wall allows)."""
    sc = gen.expand_goal(goal_scenario("displacement = [0.12, 0.0]\nt_f_support = 6.0\nt_f_swing = 6.0", WALL,
                                       '[contact]\nmodel = "weld"\n'))
    assert sc.gait["surface"]["kind"] == "wall"
    stages = plan_cycle(sc, jobs=2)
    assert all(s.converged for s in stages)
    np.testing.assert_allclose(stages[-1].q[-1, :2] - stages[0].q[0, :2], [0.12, 0.0], atol=1e-9)
    default_checks.test_grounded_grips_never_move_and_link5_stays_normal((sc, stages), build_robot_model())


def test_the_duration_is_chosen_by_the_objective():
    """"time" takes the shortest duration that plans; "energy" the candidate of least loss."""
    sc = gen.expand_goal(goal_scenario("displacement = [0.0, 0.1]\nt_f_support = 6.0\nt_f_swing = 6.0"))
    ctx, states = walk_states(sc)
    k = next(i for i, sp in enumerate(sc.stages) if sp.kind == "swing")
    fast = gen.choose_t_f(sc, sc.stages[k], states[k], "time", 3.0, jobs=1)
    assert fast["chosen_s"] == pytest.approx(3.0)
    thrifty = gen.choose_t_f(sc, sc.stages[k], states[k], "energy", 3.0, jobs=1)
    energies = {c["t_f_s"]: c["energy_J"] for c in thrifty["candidates"] if c["feasible"]}
    assert len(energies) >= 4 and min(energies) >= 3.0
    assert energies[min(energies, key=energies.get)] == pytest.approx(
        next(c["energy_J"] for c in thrifty["candidates"] if c["t_f_used_s"] == thrifty["chosen_s"]))
    # holding loss grows with t_f: on a floor the least-energy swing is not the longest one
    assert thrifty["chosen_s"] < max(energies)


# --------------------------------------------------------------------------- examples


def test_the_shipped_examples_are_listed_and_parse(capsys):
    names = example_names()
    assert {"walk-1m", "turn-90", "wall-climb-0.5m", "incline-30"} <= set(names)
    for n in names:
        sc = parse_scenario(example_text(n), n)
        assert sc.goal is not None
    assert main(["scenario", "--example", "walk-1m"]) == 0
    assert "displacement = [0.0, 1.0]" in capsys.readouterr().out
    assert main(["scenario", "--example", "nowhere"]) == 2
    assert "walk-1m" in capsys.readouterr().err


def test_the_default_cycles_first_stroke_plans_on_a_wall():
    """The issue's reproduction: the default scenario with gravity along −y (a wall, +y up)
    stopped at stage I with a dependent joint 0.011 rad outside a ±0.02 rad start–target
    window at 4 × t_f; a dependent joint's window is now its joint range."""
    from kamambare.gait.scenario import default_scenario_text

    text = default_scenario_text().replace("vector = [0.0, 0.0, -9.81]", "vector = [0.0, -9.81, 0.0]")
    # the weld (a free gripper wrench): the window alone is tested; under the default grasp
    # model the bending bound, not a window, is what refuses stage I on a wall
    text = text.replace('model = "grasp"', 'model = "weld"', 1)
    # the ideal drive: the window is the subject (under the default drive this stage's SQP does not
    # settle at N = 40: the loss crawls at ~2e-6 of itself per iteration, above the acceptable rule)
    from ideal_drive import ideal_drive_text

    sc = parse_scenario(ideal_drive_text(text))
    sc = replace(sc, stages=sc.stages[:1], optimizer=replace(sc.optimizer, N=40))
    (stage,) = plan_cycle(sc, jobs=1)
    assert stage.converged
    dependent = [js for js in stage.joints if js.role == "dependent"]
    assert dependent and all(js.theta_max - js.theta_min > 1.0 for js in dependent)


def test_a_stroke_through_the_symmetric_stance_stays_on_the_translation_branch(plan):
    """Item: strokes through the symmetric stance.  Along the planned stroke (every sample of
    the series the optimiser produced), from forward kinematics alone: P's offset from the
    grips' line changes sign, the grips do not move, the platform stays level at yaw 0, and
    P's height is the stance family's h(|s|) (the level branch, even in s, not the tilted
    one that crosses it at s = 0)."""
    import pinocchio as pin

    sc, stages = plan
    crossing = [s for s in sc.gait["strokes"] if s["through_symmetric_stance"]]
    assert crossing
    fam = gen._family()
    model = build_robot_model()
    data = model.createData()
    for info in crossing:
        res = next(r for r in stages if r.name == info["stage"])
        pair = tuple(info["legs"])
        u = gen.ACROSS[pair]
        offsets = []
        ref = None
        for q in res.q:
            pin.framesForwardKinematics(model, data, q)
            grips = [data.oMf[leg_index(model, leg).frame_A] for leg in pair]
            if ref is None:
                ref = [g.copy() for g in grips]
            for g0, g in zip(ref, grips):
                assert np.max(np.abs(pin.log6(g0.actInv(g)).vector)) < 1e-9
            mid = 0.5 * (grips[0].translation + grips[1].translation)
            s = float((q[:2] - mid[:2]) @ u)
            offsets.append(s)
            R = pin.Quaternion(q[6], q[3], q[4], q[5]).toRotationMatrix()
            assert abs(R[2, 2] - 1.0) < 1e-9 and abs(R[1, 0]) < 1e-3  # level; the yaw the optimised path leaves (≈1e-5)
            assert abs((q[2] - grips[0].translation[2]) - fam.height(abs(s))) < 1e-6
        assert offsets[0] * offsets[-1] < 0 and min(abs(x) for x in offsets) < 0.01
        assert offsets[0] == pytest.approx(info["offset_from_m"], abs=1e-9)
        assert offsets[-1] == pytest.approx(info["offset_to_m"], abs=1e-9)


# --------------------------------------------------------------------------- what the grasp holds


def test_the_stance_is_the_thesis_s_where_the_grasp_holds_it_and_lower_on_a_wall():
    floor = goal_scenario("displacement = [0.0, 0.2]")
    fam, held, info = gen.choose_stance(floor, floor.goal)
    assert info["height_m"] == gen.THESIS_HEIGHT and held == pytest.approx(floor.goal.offset_max)
    wall = goal_scenario("displacement = [0.0, 0.2]", WALL)
    fam_w, held_w, info_w = gen.choose_stance(wall, wall.goal)
    assert info_w["height_m"] < gen.THESIS_HEIGHT and held_w > floor.goal.offset_min
    # the thesis's stance at the chosen range's end is refused on the wall, by the bending bound
    why = gen.stance_held(gen._family(), wall, (1, 3), held_w)
    assert why is not None and "bending" in why
    assert gen.stance_held(fam_w, wall, (1, 3), held_w) is None
    # a lower body: P nearer the wall in the chosen stances
    assert fam_w.height(0.05) < gen._family().height(0.05) - 0.03


def test_when_no_stance_is_held_the_error_says_what_can_be(monkeypatch):
    """The choice can fail: with a margin no grasp meets (gravity ×5) nothing is held."""
    monkeypatch.setattr(gen, "GRASP_MARGIN", 4.0)
    wall = goal_scenario("displacement = [0.0, 0.2]", WALL)
    with pytest.raises(InfeasibleError) as err:
        gen.choose_stance(wall, wall.goal)
    msg = str(err.value)
    assert "cannot hold" in msg and "what can be held" in msg and "gripper leg" in msg


def test_a_wall_climb_plans_under_the_default_grasp_within_its_bounds():
    """The wall under the default grasp (refused before by 0.012 N m of bending): every
    support stage's gripper wrenches (results' world-frame wrenches at A, projected on the
    bounds' axes) within the grasp's bounds, the grips held, the goal reached."""
    sc = gen.expand_goal(goal_scenario("displacement = [0.0, 0.15]\nt_f_support = 12.0\nt_f_swing = 6.0", WALL))
    assert sc.gait["stance"]["holding"]["height_m"] < gen.THESIS_HEIGHT
    stages = plan_cycle(sc, jobs=2)
    assert all(s.converged for s in stages)
    np.testing.assert_allclose(stages[-1].q[-1, :2] - stages[0].q[0, :2], [0.0, 0.15], atol=1e-9)
    default_checks.test_grounded_grips_never_move_and_link5_stays_normal((sc, stages), build_robot_model())
    for s in stages:
        if s.kind != "support":
            continue
        assert s.contact_model == "grasp"
        b = s.wrench_bounds
        for leg in s.grounded:
            W = np.asarray(s.gripper_wrench[f"leg{leg}"])  # (K, 6): force, moment at A, world frame
            axes = np.asarray(b["axes"][f"leg{leg}"])  # rows n, t1, t2
            m_t = W[:, 3:] @ axes[1:].T  # bending about t1, t2
            assert np.max(np.abs(m_t)) <= b["bending_Nm"] * (1 + 1e-6)
            assert np.max(np.abs(W[:, 3:] @ axes[0])) <= b["torsion_Nm"] * (1 + 1e-6)


def test_a_pair_swing_has_its_books_on_the_drive_model(plan):
    """Two legs swinging at once are accounted once on the merged series: an energy balance that
    closes, and the battery's side through the PWM drive — its charge from the electrical power,
    not Σ|i_a| Δt (a pair stage used to carry no books, and the walk's charge then mixed the two) —
    with the holding motors' R_a i² Δt recomputed here from the holding series."""
    from kamambare import gait
    from kamambare.robot.params import Battery

    sc, stages = plan
    pairs = [s for s in stages if s.kind == "swing" and len(s.legs) == 2]
    assert pairs
    motor = gait.WalkContext.from_scenario(sc).motor
    assert sc.drive.bridge_efficiency == 1.0 and sc.drive.regeneration  # the ideal drive ([drive] ideal = true)
    for s in pairs:
        assert s.battery is not None and s.energy_balance is not None, s.name
        eb = s.energy_balance["stage"]
        parts = sum(v for k, v in eb.items() if k not in ("electrical_J", "sampled_minus_exact_J"))
        assert parts == pytest.approx(eb["electrical_J"], rel=1e-9, abs=1e-12), s.name
        assert len(s.energy_balance["joints"]) == len(s.joints) >= 4, s.name  # both legs' motors (a lift: q2, q3)
        holding = float(motor.R_a * np.sum(np.asarray(s.holding_current) ** 2) * s.dt)
        assert s.battery["moving_energy_J"] == pytest.approx(eb["electrical_J"], rel=1e-9), s.name
        assert s.battery["energy_J"] == pytest.approx(eb["electrical_J"] + holding, rel=1e-9), s.name
        assert s.battery["charge_Ah"] == pytest.approx(s.battery["energy_J"] / Battery().voltage / 3600.0,
                                                       rel=1e-9), s.name
        armature = sum(float(np.sum(np.abs(j.current)) * s.dt) for j in s.joints) / 3600.0
        assert s.battery["charge_Ah"] < 0.5 * armature, s.name
        assert s.active_constraints["rows"]["clearance"] == 2 * (s.N - 1), s.name  # both legs' clearance rows
