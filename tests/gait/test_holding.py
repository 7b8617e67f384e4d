"""Holding is a limit: a holding current over I_max or the cap is an exit-3 error naming stage,
leg, joint and time; one under them passes; and the [drive] section is read strictly."""

from __future__ import annotations

import re

import numpy as np
import pytest

from kamambare.errors import InfeasibleError, LimitsError, ScenarioError
from kamambare.gait.holding import check_holding, check_stage_holding
from kamambare.gait.scenario import Limits, default_scenario_text, parse_scenario
from kamambare.mechanics.drive import DriveParams
from kamambare.optimise.stage_result import StageResult

NAMES = ["leg1_q2", "leg1_q3", "leg4_q2"]


def test_a_hold_within_the_limits_passes():
    i = np.array([[1.0, -2.0, 0.5], [3.4, -3.4, 2.7]])
    check_holding("II (l=2)", NAMES, i, [3.5, 3.5, 2.8], 0.5, total_cap=14.0)


def test_a_hold_over_I_max_names_stage_leg_joint_and_time():
    i = np.zeros((4, 3))
    i[2, 1] = -3.6  # sample t_3 = 3 Δt
    with pytest.raises(LimitsError) as exc:
        check_holding("II (l=2)", NAMES, i, [3.5, 3.5, 2.8], 0.5)
    e = exc.value
    assert isinstance(e, InfeasibleError) and e.exit_code == 3
    text = str(e)
    assert "stage II (l=2)" in text and "leg 1" in text and "joint leg1_q3" in text
    assert "t = 1.5 s" in text and "t_f" in text


def test_the_holding_motors_alone_over_the_cap():
    i = np.full((3, 3), 2.5)
    with pytest.raises(LimitsError, match="total-current cap"):
        check_holding("I", NAMES, i, [3.5, 3.5, 3.5], 1.0, total_cap=7.0)


def test_stage_holding_uses_the_support_limit_for_gripping_legs():
    res = StageResult(name="II (l=2)", kind="swing", legs=(2,), grounded=(1, 3), method="x", t_f=2.0, N=2)
    res.holding_current = np.array([[3.0, 0.0, 0.0], [0.0, 0.0, 0.0]])  # leg 1 grips: 3.5 A allowed
    check_stage_holding(res, NAMES, (1, 3), Limits())
    res.holding_current = np.array([[0.0, 0.0, 3.0], [0.0, 0.0, 0.0]])  # leg 4 in the air: 2.8 A
    with pytest.raises(LimitsError, match="leg4_q2"):
        check_stage_holding(res, NAMES, (1, 3), Limits())


def _without_drive(text: str) -> str:
    out = re.sub(r"(?ms)^\[drive\].*?(?=^\[)", "", text, count=1)
    assert "[drive]" in text and "[drive]" not in out
    return out


def test_drive_section_defaults_and_overrides():
    # the packaged scenario plans with the RS-540 / 70103 drive: an empty [drive], every value its default
    assert parse_scenario(default_scenario_text()).drive == DriveParams()
    base = _without_drive(default_scenario_text())
    assert parse_scenario(base).drive == DriveParams.ideal()  # no [drive]: the thesis's ideal drive (the goal examples)
    assert parse_scenario(base + "\n[drive]\n").drive == DriveParams()
    sc = parse_scenario(base + "\n[drive]\nefficiency_driven = -0.2\nregeneration = true\n")
    assert sc.drive.self_locking and sc.drive.regeneration
    assert parse_scenario(base + "\n[drive]\nideal = true\n").drive == DriveParams.ideal()


@pytest.mark.parametrize("text, key", [
    ("efficiency_driving = 1.5", "drive"),
    ("regeneration = 1", "drive.regeneration"),
    ("bogus = 1", "drive.bogus"),
    ("ideal = \"yes\"", "drive.ideal"),
    ("smoothing_speed_rad_s = 0.1", "drive"),  # wider than smoothing_start
    ("smoothing_tolerance = 0", "drive"),
])
def test_drive_section_errors_name_the_key(text, key):
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(_without_drive(default_scenario_text()) + f"\n[drive]\n{text}\n", "s.toml")
    assert exc.value.context.get("key") == key and exc.value.context.get("file") == "s.toml"
