"""The windows the optimiser is given: the URDF's joint ranges, but for the one margin left (a
support stage's independent joints, ``[clearance] closure_margin_rad``); a swing's clearance rows
instead of a q2 bound and a via-point."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from ideal_drive import ideal_drive_text, ideal_scenario
from stage_capture import capture

import kamambare.gait.stage as stage_mod
from kamambare.errors import ScenarioError
from kamambare.gait.context import WalkContext
from kamambare.gait.planner import build_walk, initial_state
from kamambare.gait.scenario import parse_scenario


def _problem(k: int, sc=None):  # type: ignore[no-untyped-def]
    """(problem, ctx, start) of stage k of the default cycle as the planner poses it."""
    sc = ideal_scenario() if sc is None else sc
    ctx = WalkContext.from_scenario(sc)
    stages = build_walk(sc)
    st = initial_state(ctx)
    for s in stages[:k]:
        st = s.end_state(ctx, st)
    problem = capture(stage_mod, "solve_stage", lambda: stages[k].plan(ctx, st))[0]
    return problem, ctx, st


def _urdf(model, name):  # type: ignore[no-untyped-def]
    i = model.joints[model.getJointId(name)].idx_q
    return float(model.lowerPositionLimit[i]), float(model.upperPositionLimit[i])


def test_a_swing_has_the_urdf_windows_and_clearance_rows_but_no_via_point():
    p, ctx, _ = _problem(1)  # II (l=2)
    assert p.N == ctx.scenario.optimizer.N
    for js in p.joints:
        assert (js.theta_min, js.theta_max) == _urdf(ctx.model, js.name)
        assert js.via_points == ()
    (c,) = p.path_constraints
    assert c.name == "clearance" and c.leg == 2 and c.columns == (0, 1, 2)
    assert np.isneginf(c.lower[-1]) and np.max(c.lower[:-1]) == pytest.approx(0.02)


def test_a_support_stage_keeps_the_closure_margin_and_says_so():
    p, ctx, st = _problem(0)  # I
    end = build_walk(ctx.scenario)[0].end_state(ctx, st)
    for margin in (0.02, 0.05):
        sc = ideal_scenario()
        sc = replace(sc, clearance=replace(sc.clearance, closure_margin_rad=margin))
        p, ctx, st = _problem(0, sc)
        for js in p.joints:
            k = 7 + ctx.model.joints[ctx.model.getJointId(js.name)].idx_q - 7
            a, b = sorted((float(st.q[k]), float(end.q[k])))
            lo, hi = _urdf(ctx.model, js.name)
            assert js.theta_min == pytest.approx(max(lo, a - margin), abs=1e-12)
            assert js.theta_max == pytest.approx(min(hi, b + margin), abs=1e-12)
        assert p.path_constraints == ()


@pytest.mark.parametrize("key, value, message", [("ramp_fraction", "0.7", "(0, 0.5]"),
                                                 ("closure_margin_rad", "-0.1", ">= 0"),
                                                 ("height_m", "true", "number"),
                                                 ("ramp", '"cubic"', "quadratic")])
def test_clearance_keys_are_checked(key, value, message):
    text = ideal_drive_text()
    start = text.index(f"\n{key} = ") + 1
    end = text.index("\n", start)
    with pytest.raises(ScenarioError, match=r"clearance\." + key) as e:
        parse_scenario(text[:start] + f"{key} = {value}" + text[end:])
    assert message in str(e.value)


def test_a_scenario_window_outside_the_urdf_range_is_an_error_naming_the_joint():
    """A ``joint_windows`` entry wider than the URDF's range is refused, not clipped in silence;
    one inside it is the window the optimiser gets."""
    from kamambare.errors import InputError

    sc = ideal_scenario()
    ctx = WalkContext.from_scenario(sc)
    lo, hi = _urdf(ctx.model, "leg2_q2")
    inside = (lo + 0.1, hi - 0.1)
    stages = list(sc.stages)
    stages[1] = replace(stages[1], joint_windows={"leg2_q2": inside})
    p, _, _ = _problem(1, replace(sc, stages=tuple(stages)))
    (js,) = [j for j in p.joints if j.name == "leg2_q2"]
    assert (js.theta_min, js.theta_max) == inside
    stages[1] = replace(stages[1], joint_windows={"leg2_q2": (lo - 0.1, hi)})
    with pytest.raises(InputError, match=r"joint_windows\.leg2_q2 .* outside the URDF's range"):
        _problem(1, replace(sc, stages=tuple(stages)))
