"""The scenario format: parsing the default, and every validation error naming its key."""

from __future__ import annotations

import math
import re
import tomllib

import pytest

from kamambare.errors import ScenarioError
from kamambare.gait.scenario import (
    Scenario,
    default_scenario,
    default_scenario_text,
    load_scenario,
    parse_scenario,
)
from kamambare.robot.params import MotorParams

MINIMAL = """
schema = "kamambare.scenario/1"
[start]
platform_position = [0.0, 0.0, 0.256]
[start.grips]
leg1 = [0.4688, -0.4688, 0.0]
leg2 = [0.4688, 0.4688, 0.0]
leg3 = [-0.4688, 0.4688, 0.0]
leg4 = [-0.4688, -0.4688, 0.0]
[[stages]]
name = "I"
kind = "support"
grounded = [1, 3]
t_f = 40.0
platform_target = [0.05, 0.05]
[[stages]]
name = "II (l=2)"
kind = "swing"
leg = 2
t_f = 60
grip_target = [0.5, 0.5, 0.0]
joint_windows = { leg2_q2 = [-0.87, 0.78] }
"""


def test_default_scenario_parses_and_matches_its_toml():
    s = default_scenario()
    assert isinstance(s, Scenario)
    raw = tomllib.loads(default_scenario_text())
    assert len(s.stages) == len(raw["stages"])
    for st, r in zip(s.stages, raw["stages"]):
        assert st.name == r["name"] and st.kind == r["kind"] and st.t_f == r["t_f"]
    assert s.optimizer.N == raw["optimizer"]["N"]
    assert s.robot.urdf is None and s.r == pytest.approx(1 / raw["robot"]["gear_ratio"])
    assert [list(g) for g in s.start.grips] == [raw["start"]["grips"][f"leg{i}"] for i in range(1, 5)]


def test_minimal_defaults_and_types():
    s = parse_scenario(MINIMAL, "m.toml")
    assert s.optimizer.N == 100 and s.optimizer.xi == 1e-7 and s.optimizer.method == "auto"
    assert s.limits.I_max_support_A == 3.5 and s.limits.total_current_swing_leg_A == 7.0
    assert s.gravity == (0.0, 0.0, -9.81)
    sw = s.stages[1]
    assert sw.t_f == 60.0 and isinstance(sw.t_f, float)  # an integer is accepted as a number
    assert sw.grounded == (1, 3)  # default: the other diagonal pair
    assert sw.lift_height == 0.0  # no via-point unless asked for: the clearance constraint lifts the gripper
    assert sw.joint_windows == {"leg2_q2": (-0.87, 0.78)}
    assert s.stages[0].moving_legs == (1, 3) and sw.moving_legs == (2,)
    assert s.motor_params() == MotorParams()


def test_motor_overrides_apply():
    s = parse_scenario(MINIMAL + "\n[motor]\nJ_m = 1e-3\nR_a = 0.3\n", "m.toml")
    m = s.motor_params()
    assert (m.J_m, m.R_a, m.K_m) == (1e-3, 0.3, MotorParams().K_m)
    assert s.robot_params().motor.J_m == 1e-3


def _edit(old: str, new: str) -> str:
    assert old in MINIMAL, old
    return MINIMAL.replace(old, new, 1)


BAD = [
    # (scenario text, key path in the message, words of the problem)
    ("bogus = 1\n" + MINIMAL, "bogus", "unknown key"),
    (MINIMAL + "\nbogus = 1\n", "stages[1].bogus", "unknown key"),
    (MINIMAL + "\n[optimizer]\nN = 1\n", "optimizer.N", ">= 2"),
    (MINIMAL + "\n[optimizer]\nN = 10.0\n", "optimizer.N", "must be an integer"),
    (MINIMAL + "\n[optimizer]\nNN = 10\n", "optimizer.NN", "unknown key"),
    (MINIMAL + "\n[optimizer]\nmethod = \"newton\"\n", "optimizer.method", "must be one of"),
    (MINIMAL + "\n[optimizer]\nxi = nan\n", "optimizer.xi", "finite"),
    (MINIMAL + "\n[optimizer]\nt_f_growth = 1.0\n", "optimizer.t_f_growth", "> 1"),
    (MINIMAL + "\n[limits]\nI_max_swing_A = inf\n", "limits.I_max_swing_A", "finite"),
    (MINIMAL + "\n[limits]\nV_max_V = -12.0\n", "limits.V_max_V", "> 0"),
    (MINIMAL + "\n[limits]\nI_max = 3.0\n", "limits.I_max", "unknown key"),
    (MINIMAL + "\n[motor]\nJ_m = \"5e-6\"\n", "motor.J_m", "must be a number"),
    (MINIMAL + "\n[motor]\nL_a = 1e-3\n", "motor.L_a", "unknown key"),
    (MINIMAL + "\n[gravity]\nvector = [0.0, -9.81]\n", "gravity.vector", "3 numbers"),
    (MINIMAL + "\n[gravity]\nvector = [0.0, true, -9.81]\n", "gravity.vector[1]", "must be a number"),
    (MINIMAL + "\n[robot]\nurdf = \"nowhere.urdf\"\n", "robot.urdf", "not found"),
    (MINIMAL + "\n[notes]\ndeviations = [1]\n", "notes.deviations", "array of strings"),
    (_edit('schema = "kamambare.scenario/1"', 'schema = "kamambare.scenario/2"'), "schema", "must be"),
    (_edit("platform_position = [0.0, 0.0, 0.256]", "platform_position = [0.0, 0.256]"),
     "start.platform_position", "3 numbers"),
    (_edit("leg3 = [-0.4688, 0.4688, 0.0]\n", ""), "start.grips.leg3", "missing"),
    (_edit("leg4 = [-0.4688, -0.4688, 0.0]", "leg4 = [-0.4688, -0.4688, 0.0]\nleg5 = [0, 0, 0]"),
     "start.grips.leg5", "unknown key"),
    (_edit("[start.grips]", "surface_normal = [0.0, 0.0, 2.0]\n[start.grips]"), "start.surface_normal", "unit"),
    (_edit("t_f = 40.0", "t_f = -40.0"), "stages[0].t_f", "> 0"),
    (_edit("t_f = 40.0", "t_f = 0.0"), "stages[0].t_f", "> 0"),
    (_edit("t_f = 60", "t_f = inf"), "stages[1].t_f", "finite"),
    (_edit("t_f = 60", "tf = 60"), "stages[1].t_f", "missing"),
    (_edit('kind = "swing"', 'kind = "walk"'), "stages[1].kind", "support"),
    (_edit("grounded = [1, 3]", "grounded = [1, 3, 4]"), "stages[0].grounded", "exactly 2"),
    (_edit("grounded = [1, 3]", "grounded = [1, 5]"), "stages[0].grounded[1]", "one of"),
    (_edit("grounded = [1, 3]", "grounded = [1, 1]"), "stages[0].grounded[1]", "twice"),
    (_edit("platform_target = [0.05, 0.05]", "platform_target = [0.05, 0.05, 0.2]"),
     "stages[0].platform_target", "2 numbers"),
    (_edit("platform_target = [0.05, 0.05]", "platform_target = [0.05, 0.05]\nleg = 1"),
     "stages[0].leg", "swing stage"),
    (_edit("leg = 2", "leg = 7"), "stages[1].leg", "one of"),
    (_edit("leg = 2", "leg = 2\ngrounded = [2, 4]"), "stages[1].grounded", "cannot also be grounded"),
    (_edit("grip_target = [0.5, 0.5, 0.0]", "grip_target = [0.5, 0.5]"), "stages[1].grip_target", "3 numbers"),
    (_edit("grip_target = [0.5, 0.5, 0.0]", "grip_target = [0.5, 0.5, 0.0]\nlift_height = -0.01"),
     "stages[1].lift_height", ">= 0"),
    (_edit('name = "II (l=2)"', 'name = "I"'), "stages[1].name", "used twice"),
    (_edit("leg2_q2 = [-0.87, 0.78]", "leg2_q2 = [0.78, -0.87]"), "stages[1].joint_windows.leg2_q2", "lo < hi"),
    (_edit("leg2_q2 = [-0.87, 0.78]", "leg2_q9 = [-0.87, 0.78]"), "stages[1].joint_windows.leg2_q9", "unknown joint"),
    (_edit("leg2_q2 = [-0.87, 0.78]", "leg3_q2 = [-0.87, 0.78]"), "stages[1].joint_windows.leg3_q2",
     "does not move"),
    (_edit("leg2_q2 = [-0.87, 0.78]", "leg2_q2 = [-0.87]"), "stages[1].joint_windows.leg2_q2", "2 numbers"),
    (_edit("joint_windows = { leg2_q2 = [-0.87, 0.78] }", "joint_windows = { leg2_q2 = [-0.87, 0.78] }\nextra = 1"),
     "stages[1].extra", "unknown key"),
]


@pytest.mark.parametrize("text, key, words", BAD, ids=[b[1] + ":" + b[2] for b in BAD])
def test_validation_error_names_file_key_and_problem(text, key, words):
    with pytest.raises(ScenarioError) as ei:
        parse_scenario(text, "bad.toml")
    msg = str(ei.value)
    assert ei.value.exit_code == 2
    assert "file bad.toml" in msg
    assert re.search(rf"key {re.escape(key)}(?![\w.\[])", msg), msg
    assert words in msg, msg


def test_no_stages():
    text = MINIMAL.split("[[stages]]")[0]
    with pytest.raises(ScenarioError, match=r"key stages: missing"):
        parse_scenario(text, "bad.toml")


def test_malformed_toml_names_the_file(tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text("schema = \n")
    with pytest.raises(ScenarioError, match=rf"file {re.escape(str(p))}: malformed TOML"):
        load_scenario(p)


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(ScenarioError, match="not found"):
        load_scenario(tmp_path / "nope.toml")
    with pytest.raises(ScenarioError, match="directory"):
        load_scenario(tmp_path)


def test_relative_urdf_is_resolved_next_to_the_file(tmp_path):
    from kamambare.robot.model import URDF_PATH

    (tmp_path / "robot.urdf").write_text(URDF_PATH.read_text())
    p = tmp_path / "s.toml"
    p.write_text(MINIMAL + '\n[robot]\nurdf = "robot.urdf"\n')
    assert load_scenario(p).robot.urdf == (tmp_path / "robot.urdf").resolve()


def test_surface_normal_is_unit():
    s = parse_scenario(_edit("[start.grips]", "surface_normal = [0.0, 0.7071, 0.7071]\n[start.grips]"), "x")
    assert math.isclose(math.hypot(*s.start.surface_normal), 1.0, abs_tol=1e-15)


@pytest.mark.parametrize("body, key, words", [
    ('model = "glue"', "contact.model", "one of"),
    ('thesis_reading = "other"', "contact.thesis_reading", "one of"),
    ("bending_Nm = -1.0", "contact.bending_Nm", "> 0"),
    ("squeeze_N = 1.0", "contact.squeeze_N", "unknown key"),
])
def test_contact_section_errors_name_their_key(body, key, words):
    with pytest.raises(ScenarioError) as ei:
        parse_scenario(MINIMAL + f"\n[contact]\n{body}\n", "bad.toml")
    msg = str(ei.value)
    assert re.search(rf"key {re.escape(key)}(?![\w.\[])", msg), msg
    assert words in msg, msg


def test_contact_defaults_and_values():
    from kamambare.robot.params import GRIPPER

    sc = parse_scenario(MINIMAL, "x.toml")
    assert sc.contact.model == "grasp"
    assert sc.contact.bending_Nm == pytest.approx(GRIPPER.bounds()["bending_Nm"])
    sc = parse_scenario(MINIMAL + '\n[contact]\nmodel = "thesis"\nthesis_reading = "least_force"\nmu = 0.5\n', "x")
    assert (sc.contact.model, sc.contact.thesis_reading, sc.contact.mu) == ("thesis", "least_force", 0.5)
    assert default_scenario().contact.model == "grasp"


def test_optimizer_formulation_reaches_the_solver(monkeypatch):
    """``[optimizer] formulation`` is parsed, checked, and handed to solve_stage unchanged."""
    import dataclasses

    from ideal_drive import ideal_drive_text

    import kamambare.gait.stage as stage_mod
    from kamambare.gait.planner import plan_cycle

    # the ideal cycle: the dense reference takes the uniform grid only, and the drive is not the subject
    text = ideal_drive_text().replace("[optimizer]", '[optimizer]\nformulation = "dense"', 1)
    sc = parse_scenario(text)
    assert sc.optimizer.formulation == "dense"
    assert default_scenario().optimizer.formulation == "banded"
    with pytest.raises(ScenarioError, match="formulation"):
        parse_scenario(default_scenario_text().replace("[optimizer]", '[optimizer]\nformulation = "sparse"', 1))
    seen = []
    real = stage_mod.solve_stage

    def spy(*a, **k):
        seen.append(k.get("formulation"))
        return real(*a, **k)

    monkeypatch.setattr(stage_mod, "solve_stage", spy)
    # stage I and the swing after it, on a coarse grid without the grid check (the dense path is slow)
    short = dataclasses.replace(sc, stages=sc.stages[:2], optimizer=dataclasses.replace(
        sc.optimizer, N=100, N_swing=100, grid_check=False))
    plan_cycle(short, jobs=1)
    assert seen and set(seen) == {"dense"}


NODE_HINT = "; choose shares that are multiples of 1/N (of 2/N for the grid check's N/2 plan)"
ADAPTIVE_NEEDS = 'grid = "adaptive" plans the stage at N/2 to place its window: it needs an even N >= 16, got N = '


def _ideal_with(extra: str, stage: str | None = "I", check: str | None = None) -> str:
    """The ideal cycle (grid_check on, grid_reference "half", N = 200) with ``extra`` lines in stage
    ``stage``'s table (None: in [optimizer]) and, with ``check``, grid_reference = check ("off": no check)."""
    from ideal_drive import ideal_drive_text

    text = ideal_drive_text()
    if stage is None:
        text = re.sub(r"(?m)^N = 200", "N = 200\n" + extra, text, count=1)
    else:
        text = text.replace(f'name = "{stage}"\n', f'name = "{stage}"\n{extra}\n', 1)
    if check == "off":
        text = text.replace("grid_check = true", "grid_check = false", 1)
    elif check is not None:
        text = text.replace('grid_reference = "half"', f'grid_reference = "{check}"', 1)
    return text


HALF_NEEDS = "grid_reference = \"half\" needs an even N >= 4, got N = "


@pytest.mark.parametrize("extra, stage, check, key, message", [
    ('grid = "adaptive"\nN = 31', "I", None, "stages[0].grid", ADAPTIVE_NEEDS + "31 (stage 'I')"),
    ('grid = "adaptive"\nN = 14', "I", "off", "stages[0].grid", ADAPTIVE_NEEDS + "14 (stage 'I')"),
    ('N_swing = 14\ngrid = "adaptive"', None, None, "optimizer.grid", ADAPTIVE_NEEDS + "14 (stage 'II (l=2)')"),
    ("grid = [[0.9, 0.335], [0.1, 0.665]]", "I", None, "stages[0].grid",
     "grid: a piece boundary at interval share 0.335 is not a node of the N = 100 grid" + NODE_HINT),
    ("grid = [[0.9, 0.3333], [0.1, 0.6667]]", "I", "off", "stages[0].grid",
     "grid: a piece boundary at interval share 0.3333 is not a node of the N = 200 grid" + NODE_HINT),
    ("N_swing = 150\ngrid = [[0.9, 0.5], [0.1, 0.5]]", None, None, "optimizer.grid",
     "grid: a piece boundary at interval share 0.5 is not a node of the N = 75 grid" + NODE_HINT),
    ("grid = [[0.5, 1e-9], [0.5, 0.999999999]]", "I", None, "stages[0].grid", "grid: a piece has no interval at N = 200"),
    ("N = 31", "I", None, "stages[0].N", HALF_NEEDS + "31 (stage 'I')"),  # (before planning it, not after)
    ("N = 2", "II (l=2)", None, "stages[1].N", HALF_NEEDS + "2 (stage 'II (l=2)')"),
])
def test_a_stage_grid_its_N_cannot_use_is_refused_naming_the_key(extra, stage, check, key, message):
    """A stage's grid against its N (its own, N_swing for a swing, else N) and the grid check's N/2,
    at parse time (time_grid.check_stage_grid): a ScenarioError (exit 2), file and key, these words."""
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(_ideal_with(extra, stage, check), "x.toml")
    assert exc.value.message == message
    assert exc.value.context == {"file": "x.toml", "key": key}
    assert exc.value.exit_code == 2


@pytest.mark.parametrize("extra, stage, check", [
    ('grid = "adaptive"\nN = 16', "I", None),
    ('grid = "adaptive"\nN = 30', "II (l=2)", None),
    ("grid = [[0.9, 0.335], [0.1, 0.665]]", "I", "double"),  # on N = 200's and 400's nodes, not 100's
    ("grid = [[0.9, 0.335], [0.1, 0.665]]", "I", "off"),
    ("grid = [[0.9, 0.25], [0.05, 0.5], [0.05, 0.25]]\nN = 400", "I", None),
])
def test_a_stage_grid_its_N_can_use_parses(extra, stage, check):
    parse_scenario(_ideal_with(extra, stage, check), "x.toml")


def test_stage_N_and_grid_follow_the_stage_then_the_optimizer():
    """The stage's N: its own ``N``, else ``N_swing`` for a swing, else ``[optimizer] N``, times
    N_scale; its grid: its own, else the optimizer's.  One definition serves the parse-time grid
    check and the planner (stage.py imports scenario's: a second copy could drift)."""
    import dataclasses

    from kamambare.gait import scenario as sc_mod
    from kamambare.gait import stage as stage_mod
    from kamambare.optimise.time_grid import ADAPTIVE, UNIFORM

    assert stage_mod.stage_N is sc_mod.stage_N and stage_mod.stage_grid is sc_mod.stage_grid
    sc = parse_scenario(_ideal_with("grid = [[0.9, 0.5], [0.1, 0.5]]", "II (l=4)"), "x.toml")
    by_name = {st.name: st for st in sc.stages}
    opt = sc.optimizer
    for st in sc.stages:
        own = st.N if st.N is not None else opt.N
        assert sc_mod.stage_N(st, opt) == own, st.name
        half = dataclasses.replace(opt, N_scale=0.5, N_swing=120)
        base = st.N if st.N is not None else (120 if st.kind == "swing" else opt.N)
        assert sc_mod.stage_N(st, half) == max(2, round(base * 0.5)), st.name
    assert sc_mod.stage_grid(by_name["II (l=4)"], opt).to_list() == [[0.9, 0.5], [0.1, 0.5]]
    assert sc_mod.stage_grid(by_name["I"], opt) == UNIFORM
    assert sc_mod.stage_grid(by_name["I"], dataclasses.replace(opt, grid=ADAPTIVE)) == ADAPTIVE
    assert any(st.N is not None for st in sc.stages) and any(st.kind == "swing" for st in sc.stages)
