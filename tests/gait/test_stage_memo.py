"""The stage memo's key covers everything a stage's plan reads (every field of the scenario but
the other stages, the stage, its start state) and nothing of the other stages' own keys; the
memo returns fresh copies and keeps a stage's project error as it keeps a result."""

from __future__ import annotations

import copy
import dataclasses
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from kamambare.errors import InfeasibleError, NotConvergedError
from kamambare.gait.context import GaitState, WalkContext, initial_state
from kamambare.gait.planner import build_walk
from kamambare.gait.scenario import default_scenario_text, parse_scenario
from kamambare.gait.stage_memo import StageMemo, canonical, stage_key


def _walk(scenario):
    ctx = WalkContext.from_scenario(scenario)
    stages = build_walk(scenario)
    starts = [initial_state(ctx)]
    for s in stages[:-1]:
        starts.append(s.end_state(ctx, starts[-1]))
    return stages, starts


def _keys(scenario, stages=None, starts=None):
    if stages is None:
        stages, starts = _walk(scenario)
    return [stage_key(scenario, k, len(stages), stages[k], starts[k]) for k in range(len(stages))]


@pytest.fixture(scope="module")
def default():
    scenario = parse_scenario(default_scenario_text())
    stages, starts = _walk(scenario)
    return scenario, stages, starts, _keys(scenario, stages, starts)


# --------------------------------------------------------------------------- the scenario's fields


def _leaves(obj, path=()):
    """(path, value) of every leaf of a parsed scenario (dataclass fields, tuple elements), but its
    ``stages`` and ``source``."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        for f in dataclasses.fields(obj):
            if path == () and f.name in ("stages", "source"):
                continue
            yield from _leaves(getattr(obj, f.name), path + (f.name,))
    elif isinstance(obj, tuple) and obj:
        for i, x in enumerate(obj):
            yield from _leaves(x, path + (i,))
    else:
        yield path, obj


def _changed(value):
    """Another value of the leaf's kind (the scenario is not parsed again: the key's coverage of the
    Scenario object itself, every field of it, defaults included)."""
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1
    if isinstance(value, float):
        return float(np.nextafter(value, np.inf))  # one ulp: the key is exact
    if isinstance(value, str):
        return value + "x"
    if isinstance(value, Path):
        return value / "x"
    if value is None:
        return 1.0
    if isinstance(value, tuple):  # ()
        return (1.0,)
    if isinstance(value, dict):
        return {**value, "x": 1}
    raise AssertionError(f"a leaf of type {type(value).__name__}: extend _changed")


def _replace_at(obj, path, value):
    """``obj`` with the leaf at ``path`` set to ``value`` (a shallow copy on the way; no validation:
    the key is of the object, whatever its values)."""
    if not path:
        return value
    head, rest = path[0], path[1:]
    if isinstance(obj, tuple):
        return obj[:head] + (_replace_at(obj[head], rest, value),) + obj[head + 1:]
    new = copy.copy(obj)
    object.__setattr__(new, head, _replace_at(getattr(obj, head), rest, value))
    return new


def test_every_field_of_the_scenario_is_in_every_stage_s_key(default):
    scenario, stages, starts, keys = default
    leaves = list(_leaves(scenario))
    assert len(leaves) > 60, len(leaves)  # robot, motor, gravity, optimizer, limits, start, drive, contact, ...
    sections = {p[0] for p, _ in leaves}
    assert {"robot", "motor", "gravity", "optimizer", "limits", "start", "drive", "contact", "clearance",
            "description"} <= sections, sections
    for path, value in leaves:
        other = _replace_at(scenario, path, _changed(value))
        new = _keys(other, stages, starts)  # the same stages and starts: only the field differs
        same = [k for k in range(len(keys)) if new[k] == keys[k]]
        assert not same, f"{path} changed, the key of stage(s) {same} did not"


def test_the_source_and_the_other_stages_are_not_in_the_key(default):
    scenario, stages, starts, keys = default
    assert _keys(dataclasses.replace(scenario, source="elsewhere.toml"), stages, starts) == keys
    # another stage's own field changed (the walk's stage objects as they were: only the spec differs)
    for j, spec in enumerate(scenario.stages):
        other = dataclasses.replace(scenario, stages=scenario.stages[:j] + (dataclasses.replace(spec, t_f=spec.t_f + 1.0),)
                                    + scenario.stages[j + 1:])
        walk = build_walk(other)
        new = [stage_key(other, k, len(walk), walk[k], starts[k]) for k in range(len(walk))]
        assert [k for k in range(len(keys)) if new[k] != keys[k]] == [j]


def _doc():
    return tomllib.loads(default_scenario_text())


def test_a_stage_s_own_toml_keys_change_its_key_and_those_whose_start_moves(default):
    scenario, stages, starts, keys = default
    names = [s.name for s in scenario.stages]
    # t_f moves no start: only the stage's own key changes
    for j in (0, 1, 4):
        doc = _doc()
        doc["stages"][j]["t_f"] = doc["stages"][j]["t_f"] * 1.1
        new = _keys(parse_scenario(tomli_w.dumps(doc)))
        assert [k for k in range(len(keys)) if new[k] != keys[k]] == [j], names[j]
    # the first swing's grip target moves the start of the stages after it, whose keys change with
    # it; the stage before keeps its key
    doc = _doc()
    x, y, z = doc["stages"][1]["grip_target"]
    doc["stages"][1]["grip_target"] = [x + 1e-4, y, z]
    other = parse_scenario(tomli_w.dumps(doc))
    walk, starts2 = _walk(other)
    new = _keys(other, walk, starts2)
    moved = [k for k in range(len(keys)) if not np.array_equal(starts2[k].q, starts[k].q)]
    assert 2 in moved and 0 not in moved and 1 not in moved
    changed = [k for k in range(len(keys)) if new[k] != keys[k]]
    assert changed == sorted({1, *moved}), (changed, moved)


def test_every_toml_key_outside_the_stages_changes_every_key(default):
    """Through the parser: each numeric or boolean leaf of the packaged scenario's TOML but
    [[stages]], changed, changes the key of every stage (starts as they were)."""
    scenario, stages, starts, keys = default
    doc = _doc()
    paths = []

    def walk(node, path):
        if isinstance(node, dict):
            for k, v in node.items():
                if path == () and k == "stages":
                    continue
                walk(v, path + (k,))
        elif isinstance(node, list) and node and all(isinstance(x, (int, float)) for x in node):
            paths.append(path + (0,))
        elif isinstance(node, list):
            for i, v in enumerate(node):
                walk(v, path + (i,))
        elif isinstance(node, (bool, int, float)):
            paths.append(path)

    walk(doc, ())
    assert len(paths) > 25, paths
    tried = 0
    for path in paths:
        d = _doc()
        node = d
        for p in path[:-1]:
            node = node[p]
        v = node[path[-1]]
        node[path[-1]] = (not v) if isinstance(v, bool) else v * 1.01 + (0.001 if isinstance(v, float) else 1)
        if isinstance(v, int) and not isinstance(v, bool):
            node[path[-1]] = v + 2  # (an even N stays even: the grid check's N/2)
        try:
            other = parse_scenario(tomli_w.dumps(d))
        except Exception:  # noqa: BLE001 - a value the parser refuses (a unit normal, a range): not a scenario
            continue
        tried += 1
        new = _keys(other, stages, starts)
        assert all(new[k] != keys[k] for k in range(len(keys))), path
    assert tried > 20, tried


def test_the_start_state_is_in_the_key_to_the_bit(default):
    scenario, stages, starts, keys = default
    k = 3
    s = starts[k]
    q = s.q.copy()
    q[7] = np.nextafter(q[7], np.inf)
    for other in (GaitState(q=q, gripping=s.gripping, t=s.t), GaitState(q=s.q.copy(), gripping=s.gripping[::-1], t=s.t),
                  GaitState(q=s.q.copy(), gripping=s.gripping, t=s.t + 1.0)):
        assert stage_key(scenario, k, len(stages), stages[k], other) != keys[k]
    assert stage_key(scenario, k, len(stages), stages[k], GaitState(q=s.q.copy(), gripping=s.gripping, t=s.t)) == keys[k]
    # the stage's position and the walk's length
    assert stage_key(scenario, k + 1, len(stages), stages[k], s) != keys[k]
    assert stage_key(scenario, k, len(stages) + 1, stages[k], s) != keys[k]


def test_the_encoding_is_exact_and_refuses_what_it_cannot_encode():
    assert canonical(0.0) != canonical(-0.0)
    assert len({canonical(x) for x in (1, 1.0, True, "1", (1,), [1], None)}) == 7
    assert canonical((1.0, 2.0)) != canonical((2.0, 1.0))
    assert canonical({"a": 1, "b": 2}) == canonical({"b": 2, "a": 1})
    assert canonical(np.zeros(3)) != canonical(np.zeros(3, dtype=np.float32))
    assert canonical(np.zeros((2, 3))) != canonical(np.zeros((3, 2)))
    assert canonical(("ab", "c")) != canonical(("a", "bc"))
    with pytest.raises(TypeError, match="no exact encoding"):
        canonical(object())


# --------------------------------------------------------------------------- the memo


def test_the_memo_returns_copies_and_keeps_project_errors():
    memo = StageMemo()
    calls = []

    def plan():
        calls.append(1)
        return np.arange(3.0), GaitState(q=np.ones(2), gripping=(1, 2))

    a = memo.plan(b"k", ["I"], plan)
    a[1].t = 5.0  # (plan_cycle sets the end states' t)
    b = memo.plan(b"k", ["I"], plan)
    assert len(calls) == 1 and memo.hits == 1 and memo.take_hits() == ["I"] and memo.take_hits() == []
    assert b[1].t == 0.0 and b[1] is not a[1] and np.array_equal(b[0], a[0])

    def infeasible():
        calls.append(2)
        raise InfeasibleError("no t_f meets the limits").within(stage="II (l=2)")

    for _ in range(2):
        with pytest.raises(InfeasibleError, match="no t_f meets") as e:
            memo.plan(b"bad", ["II (l=2)"], infeasible)
        assert e.value.context["stage"] == "II (l=2)"
    assert calls.count(2) == 1 and memo.hits == 2

    def unconverged():
        calls.append(3)
        raise NotConvergedError("iteration cap")

    for _ in range(2):
        with pytest.raises(NotConvergedError):
            memo.plan(b"nc", ["III"], unconverged)
    assert calls.count(3) == 1

    class Stop(Exception):
        pass

    def stopped():  # a time limit, a bug: not the stage's answer, not kept
        calls.append(4)
        raise Stop

    for _ in range(2):
        with pytest.raises(Stop):
            memo.plan(b"stop", ["IV"], stopped)
    assert calls.count(4) == 2 and len(memo) == 3
