"""The sweep file: axes resolved against the scenario's TOML, validated by the scenario parser,
every problem an exit 2 naming the file and the axis, before anything is written or started."""

from __future__ import annotations

import subprocess
import sys
import tomllib

import pytest
from sweep_fixtures import small_base_text, write_sweep

from kamambare.errors import ScenarioError
from kamambare.gait.scenario import parse_scenario
from kamambare.sweep.spec import axis_values, expand, format_path, load_sweep, parse_key, parse_sweep


def test_lists_ranges_logranges_and_the_grid(tmp_path):
    f = write_sweep(tmp_path, """
[axes]
"robot.gear_ratio" = [269.0, 719.0]
"limits.I_max_support_A" = { range = [2.0, 3.5, 4] }
"motor.J_m" = { logrange = [1e-6, 1e-4, 3] }
""")
    spec = load_sweep(f)
    assert spec.n_points == 2 * 4 * 3
    a, b, c = spec.axes
    assert b.values == pytest.approx((2.0, 2.5, 3.0, 3.5))
    assert c.values == pytest.approx((1e-6, 1e-5, 1e-4), rel=1e-12) and c.log
    pts = expand(spec)
    assert len(pts) == 24 and len({p.point_id for p, _ in pts}) == 24
    # the grid varies the last axis fastest; each point's scenario carries its values
    p, s = pts[5]
    assert p.params == {"robot.gear_ratio": 269.0, "limits.I_max_support_A": 2.5, "motor.J_m": c.values[2]}  # 5 = 1·3 + 2
    assert s.robot.gear_ratio == 269.0 and s.limits.I_max_support_A == 2.5 and s.motor.J_m == c.values[2]
    # everything not swept is the base's
    base = parse_scenario(small_base_text())
    assert s.stages == base.stages and s.start == base.start and s.optimizer == base.optimizer


def test_zip_and_stages_by_index_or_name(tmp_path):
    f = write_sweep(tmp_path, """
combine = "zip"
[axes]
'stages["II (l=2)"].t_f' = [30.0, 45.0]
"stages[0].t_f" = [20, 25]
"optimizer.N" = { range = [10, 30, 2] }
""")
    spec = load_sweep(f)
    assert [a.canonical for a in spec.axes] == ["stages[1].t_f", "stages[0].t_f", "optimizer.N"]
    assert spec.axes[2].values == (10, 30) and all(isinstance(v, int) for v in spec.axes[2].values)
    (p0, s0), (p1, s1) = expand(spec)
    assert (s0.stages[1].t_f, s0.stages[0].t_f, s0.optimizer.N) == (30.0, 20.0, 10)
    assert (s1.stages[1].t_f, s1.stages[0].t_f, s1.optimizer.N) == (45.0, 25.0, 30)
    assert tomllib.loads(p1.scenario_text)["stages"][1]["name"] == "II (l=2)"


def test_a_key_absent_from_the_base_but_known_to_the_parser(tmp_path):
    f = write_sweep(tmp_path, '[axes]\n"motor.K_m" = [0.01, 0.02]\n')
    (_, s0), (_, s1) = expand(load_sweep(f))
    assert (s0.motor.K_m, s1.motor.K_m) == (0.01, 0.02)


def test_a_section_added_to_the_scenario_format_later_is_sweepable(tmp_path):
    """[contact] came after the sweep layer: its keys are axes without a line of sweep code."""
    f = write_sweep(tmp_path, '[axes]\n"contact.bending_Nm" = [5.5, 8.0]\n"contact.model" = ["grasp", "weld"]\n')
    pts = expand(load_sweep(f))
    assert [(s.contact.bending_Nm, s.contact.model) for _, s in pts] == [
        (5.5, "grasp"), (5.5, "weld"), (8.0, "grasp"), (8.0, "weld")]


def test_key_paths():
    assert parse_key('stages["II (l=2)"].t_f') == ["stages", ("II (l=2)",), "t_f"]
    assert parse_key("a.b[3].c") == ["a", "b", 3, "c"]
    assert format_path(("stages", 3, "t_f")) == "stages[3].t_f"
    with pytest.raises(ValueError):
        parse_key("robot..gear_ratio")


@pytest.mark.parametrize("raw, message", [
    ([], "at least one value"),
    ({"range": [1.0, 2.0]}, r"\[start, stop, count\]"),
    ({"range": [1.0, 2.0, 0]}, "count must be an integer >= 1"),
    ({"range": [1.0, 2.0, 2.5]}, "count must be an integer"),
    ({"range": ["a", 2.0, 3]}, "start must be a finite number"),
    ({"range": [1.0, float("nan"), 3]}, "stop must be a finite number"),
    ({"logrange": [0.0, 1.0, 3]}, "must be > 0"),
    ({"range": [1.0, 2.0, 3], "logrange": [1.0, 2.0, 3]}, "not both"),
    ({"steps": [1.0, 2.0, 3]}, "unknown key 'steps'"),
    ("3.5", "a list of values"),
])
def test_bad_axis_values(raw, message):
    with pytest.raises(ScenarioError, match=message) as e:
        axis_values(raw, "s.toml", "robot.gear_ratio")
    assert e.value.context == {"file": "s.toml", "key": "robot.gear_ratio"}


@pytest.mark.parametrize("body, key, message", [
    ('combine = "cross"\n', "combine", "must be one of"),
    ('axis = {}\n', "axis", "unknown key 'axis'"),
    ('[axes]\n"robot.gear_ration" = [1.0]\n', "robot.gear_ration", r"key robot\.gear_ration: unknown key"),
    ('[axes]\n"gripperx.mu" = [0.5]\n', "gripperx.mu", "unknown key 'gripperx'"),
    ('[axes]\n"contact.model" = ["grasp", "glue"]\n', "contact.model", r"point 1 .*must be one of"),
    ('[axes]\n"stages[9].t_f" = [1.0]\n', "stages[9].t_f", "out of range"),
    ('[axes]\n\'stages["V"].t_f\' = [1.0]\n', 'stages["V"].t_f', "no element of stages is named 'V'"),
    ('[axes]\n"limits" = [1.0]\n', "limits", "a table, not a key"),
    ('[axes]\n"optimizer.N" = [20, 12.5]\n', "optimizer.N", r"point 1 .*must be an integer"),
    ('[axes]\n"stages[1].t_f" = [10.0, -1.0]\n', "stages[1].t_f", "must be > 0"),
    ('[axes]\n"stages[0].lift_height" = [0.1]\n', "stages[0].lift_height", "not a key of a support stage"),
    ('[axes]\n"stages[1].t_f" = [1.0]\n\'stages["II (l=2)"].t_f\' = [2.0]\n', 'stages["II (l=2)"].t_f',
     r"same scenario key stages\[1\]\.t_f"),
    ('combine = "zip"\n[axes]\n"robot.gear_ratio" = [1.0, 2.0]\n"motor.J_m" = [1e-6]\n', "motor.J_m",
     "zip needs axes of equal length"),
])
def test_bad_sweep_files_name_the_file_and_the_axis(tmp_path, body, key, message):
    f = write_sweep(tmp_path, body)
    with pytest.raises(ScenarioError, match=message) as e:
        expand(load_sweep(f))
    assert e.value.context["file"] == str(f) and e.value.context.get("key") == key


def test_a_missing_base_and_a_bad_base(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('base = "nope.toml"\n')
    with pytest.raises(ScenarioError, match="base scenario") as e:
        load_sweep(f)
    assert e.value.context["key"] == "base"
    (tmp_path / "bad.toml").write_text(small_base_text().replace("N = 20", "N = 1"))
    f.write_text('base = "bad.toml"\n')
    with pytest.raises(ScenarioError, match=r"optimizer\.N"):
        load_sweep(f)


def test_the_default_base():
    spec = parse_sweep('base = ""\n[axes]\n"robot.gear_ratio" = [500.0]\n', "s.toml")
    ((p, s),) = expand(spec)
    assert len(s.stages) == 8 and s.robot.gear_ratio == 500.0


def test_the_command_refuses_before_anything_runs(tmp_path):
    f = write_sweep(tmp_path, '[axes]\n"robot.gear_ration" = [269.0]\n')
    p = subprocess.run([sys.executable, "-m", "kamambare.cli", "sweep", str(f), "--out", str(tmp_path / "out")],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr
    assert f"kamambare: error: file {f}, key robot.gear_ration: " in p.stderr
    assert not (tmp_path / "out").exists()
