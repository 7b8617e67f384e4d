"""The default scenario is what kamambare.gait.walk_design derives, and its premises hold."""

import math
import re

import numpy as np
import pytest

from kamambare.errors import UnreachableError
from kamambare.gait.scenario import default_scenario_text, parse_scenario
from kamambare.gait.walk_design import U13, U24, default_scenario_toml, design_default_walk
from kamambare.mechanics.closed_chain import solve_platform_displacement, symmetric_stance


@pytest.fixture(scope="module")
def design():
    return design_default_walk()


#: a float literal of the scenario's text (its coordinates, and those its notes quote)
_FLOAT = re.compile(r"-?\d+\.\d+(?:e[-+]?\d+)?")


def _to_12_digits(text: str) -> str:
    """The text with every float literal written to 12 significant digits: the derivation's last
    digits are the machine's round-off (its libm and BLAS: an AMD EPYC's OpenBLAS writes leg 2's
    z as 0.050000000000000044 where the machine the file was written on wrote 0.04999999999999999),
    1e-12 m and below, not the design."""
    return _FLOAT.sub(lambda m: f"{float(m.group()):.12g}", text)


def test_packaged_default_scenario_is_the_derived_one(design):
    """Every key, value and note as derived; coordinates to 12 significant digits (≤ 1e-12 m)."""
    assert _to_12_digits(default_scenario_text()) == _to_12_digits(default_scenario_toml(design)), (
        "kamambare/data/default_scenario.toml is stale: run python scripts/design_default_scenario.py")
    parse_scenario(default_scenario_toml(design))  # and it is a valid scenario


def test_the_stale_check_sees_a_design_change_but_not_round_off():
    text = default_scenario_text()
    assert _to_12_digits(text.replace("0.8355634960450212", "0.8355634960450211")) == _to_12_digits(text)
    assert _to_12_digits(text.replace("0.8355634960450212", "0.8355634960460212")) != _to_12_digits(text)


def test_start_is_the_printed_P0_and_the_cycle_returns_to_its_height(design):
    np.testing.assert_allclose(design["P0"], [0.392, 0.0, 0.231], atol=1e-12)
    assert design["P_III"][2] == pytest.approx(0.231, abs=1e-12)
    # the forward advance per cycle is (s_max - s_min)·√2 along +y
    d = design["P_III"] - design["P0"]
    np.testing.assert_allclose(d, [0.0, (design["s_max"] - design["s_min"]) * math.sqrt(2), 0.0], atol=1e-12)


def test_stage_targets_stay_within_the_reach_across_the_diagonal(design):
    q2 = design["q2_stance"]
    q = symmetric_stance(q2, -math.pi / 2 - q2)
    # across the 1–3 diagonal the closure holds to s_max and beyond a little ...
    solve_platform_displacement((1, 3), q, (design["s_max"] + 0.01) * U24)
    # ... but not to the thesis's 0.39 m, nor along the diagonal by more than a few cm
    with pytest.raises(UnreachableError):
        solve_platform_displacement((1, 3), q, 0.39 * U24)
    with pytest.raises(UnreachableError):
        solve_platform_displacement((1, 3), q, 0.05 * U13)


def test_landings_sit_on_the_surface_at_the_grip_pattern(design):
    land = design["land"]
    for leg in (1, 2, 3, 4):
        assert abs(land[leg][2]) < 1e-9
    # legs 1, 3 land 0.184 m ahead of where they gripped: the pattern moves with the body
    for leg in (1, 3):
        np.testing.assert_allclose(land[leg] - design["grips"][leg], design["P_III"] - design["P0"], atol=1e-9)
