"""Points that pose a stage the same problem plan it once (the task's stage memo): the rows are
those of planning every point alone, bit for bit; the reuse is counted; a point whose axis
touches a stage (or its start) plans that stage; a stage's infeasibility is reused as its result
would be; the engine puts the points that may share into one task."""

from __future__ import annotations

import json

import pytest
from sweep_fixtures import small_base_text, write_sweep

from kamambare.sweep.command import run_sweep, share_of
from kamambare.sweep.engine import UNIT_MAX, pack, share_units
from kamambare.sweep.point import PointTask, plan_batch
from kamambare.sweep.spec import expand, load_sweep
from kamambare.sweep.table import read_table

#: the columns that are not the plan's: wall times, the worker, how many stages were reused
NOT_THE_PLAN = {"planning_s", "worker", "reused_stages", "planning_cpu_s"}
UNREACHABLE = "[3.0, 3.0, 0.0]"


def _rows(f, reuse):
    points = [p for p, _ in expand(load_sweep(f))]
    return plan_batch([PointTask(p.index, p.point_id, p.scenario_text, f"point {p.index}", keep_plan=True,
                                 reuse=reuse) for p in points])


def _plan_columns(row):
    return {k: v for k, v in row.items() if k not in NOT_THE_PLAN}


def _without_timings(doc):
    """A results.json document without its timings (every ``t_proc_s``, ``wall_s``, ``planning*``) and
    its source: what /work/tools/cmp.py skips."""
    if isinstance(doc, dict):
        return {k: _without_timings(v) for k, v in doc.items()
                if k not in ("t_proc_s", "wall_s", "source") and not k.startswith("planning")}
    if isinstance(doc, list):
        return [_without_timings(x) for x in doc]
    return doc


def _close(a, b, where):
    """Equal, floats bit for bit: the memo returns the planner's own floats, and the planner's do not
    depend on what the process planned before (session 12: a PIQP solver that made a loose solve is no
    spare — between the merge of slsqp2 and that fix these tests had to compare to 1e-12 / 1e-9)."""
    if isinstance(a, dict) and isinstance(b, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            _close(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list) and isinstance(b, list):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _close(x, y, f"{where}[{i}]")
    else:
        assert a == b or (a != a and b != b), (where, a, b)  # (NaN: the same NaN column)


def _same_bit_for_bit(with_memo, without):
    """The rows (every column but the timings, the worker and the reuse count) and the kept
    results.json (but its timings) of the two runs: the same, bit for bit."""
    assert len(with_memo) == len(without)
    for (a, ta), (b, tb) in zip(with_memo, without):
        _close(_plan_columns(a), _plan_columns(b), f"point {a['point']}")
        if ta is not None:
            _close(_without_timings(json.loads(ta)), _without_timings(json.loads(tb)), f"plan {a['point']}")


def test_a_stage_local_axis_reuses_the_other_stages_bit_for_bit(tmp_path):
    # stage II (l=2)'s duration: stage I is the same problem at every value (planned once a gear ratio)
    f = write_sweep(tmp_path, """
[axes]
"robot.gear_ratio" = [269.0, 719.0]
'stages["II (l=2)"].t_f' = [40.0, 50.0, 60.0]
""")
    with_memo, without = _rows(f, True), _rows(f, False)
    assert [r["status"] for r, _ in with_memo] == ["ok"] * 6
    assert [r["reused_stages"] for r, _ in with_memo] == [0, 1, 1, 0, 1, 1]
    assert [r["reused_stages"] for r, _ in without] == [0] * 6
    _same_bit_for_bit(with_memo, without)
    kept = json.loads(with_memo[1][1])
    assert kept["totals"]["planning_reused_stages"] == ["I"]


def test_an_axis_on_the_first_stage_replans_it_and_reuses_the_next(tmp_path):
    # stage I's duration: stage II (l=2) starts where I ends, whatever I's t_f: reused; I is planned
    f = write_sweep(tmp_path, '[axes]\n"stages[0].t_f" = [40.0, 50.0, 60.0]\n')
    with_memo, without = _rows(f, True), _rows(f, False)
    assert [r["reused_stages"] for r, _ in with_memo] == [0, 1, 1]
    _same_bit_for_bit(with_memo, without)
    # stage I's target moves II's start: nothing is reused
    f = write_sweep(tmp_path, '[axes]\n"stages[0].platform_target" = [[0.4839238815542512, 0.09192388155425116], [0.4839, 0.0919]]\n', name="t.toml")
    rows = _rows(f, True)
    assert [r["status"] for r, _ in rows] == ["ok", "ok"], [r["message"] for r, _ in rows]
    assert [r["reused_stages"] for r, _ in rows] == [0, 0]
    _same_bit_for_bit(rows, _rows(f, False))


def test_a_stage_s_infeasibility_is_reused_as_its_result_is(tmp_path):
    import tomllib

    grip = json.dumps(tomllib.loads(small_base_text())["stages"][1]["grip_target"])
    f = write_sweep(tmp_path, f"""
[axes]
"stages[0].t_f" = [40.0, 50.0]
"stages[1].grip_target" = [{grip}, {UNREACHABLE}]
""")
    with_memo, without = _rows(f, True), _rows(f, False)
    assert [r["status"] for r, _ in with_memo] == ["ok", "infeasible", "ok", "infeasible"]
    # point 1 reuses I (its t_f is point 0's), point 2 reuses II (ok), point 3 reuses I and II's error
    assert [r["reused_stages"] for r, _ in with_memo] == [0, 1, 1, 2]
    assert with_memo[3][0]["message"] == with_memo[1][0]["message"]
    _same_bit_for_bit(with_memo, without)


def test_points_that_may_share_go_to_one_task(tmp_path):
    f = write_sweep(tmp_path, """
[axes]
"robot.gear_ratio" = [269.0, 400.0, 719.0]
"limits.I_max_swing_A" = [2.5, 2.8]
'stages["II (l=2)"].t_f' = [40.0, 50.0, 60.0, 70.0]
""")
    spec = load_sweep(f)
    points = [p for p, _ in expand(spec)]
    tasks = [PointTask(p.index, p.point_id, p.scenario_text, "x", share=share_of(spec, p.params)) for p in points]
    assert len({t.share for t in tasks}) == 6  # gear ratio x I_max: the stage axis is not in it
    for workers in (1, 2, 6):  # whole groups: enough of them for every worker
        units = share_units(tasks, workers)
        assert [[t.index for t in u] for u in units] == [list(range(4 * g, 4 * g + 4)) for g in range(6)]
    units = share_units(tasks, 12)  # 2 points at most a unit, that every worker has work: halves
    assert [len(u) for u in units] == [2] * 12 and {t.share for t in units[0]} == {tasks[0].share}
    # one group of 40: cut in near-equal chunks of at most UNIT_MAX (a task of a few plans' time)
    one = [PointTask(k, str(k), "", "x", share="g") for k in range(40)]
    assert [len(u) for u in share_units(one, 1)] == [13, 13, 14] and UNIT_MAX == 16
    assert [len(u) for u in share_units(one, 3)] == [13, 13, 14]
    assert [len(u) for u in share_units(one, 4)] == [10] * 4
    # packed whole into tasks of about `size` points (short plans), never cut
    assert [len(t) for t in pack(share_units(tasks, 1), 10)] == [8, 8, 8]
    assert [len(t) for t in pack(share_units(tasks, 1), 1)] == [4] * 6
    # without reuse, a point a unit: the batches of before
    off = [PointTask(t.index, t.point_id, t.scenario_text, "x", reuse=False, share=t.share) for t in tasks]
    assert [len(u) for u in share_units(off, 1)] == [1] * 24


@pytest.mark.parametrize("reuse", [True, False])
def test_the_command_with_and_without_reuse(tmp_path, reuse):
    f = write_sweep(tmp_path, """
[axes]
"robot.gear_ratio" = [269.0, 719.0]
"stages[1].t_f" = [40.0, 50.0, 60.0]
""")
    out = tmp_path / "out"
    res = run_sweep(load_sweep(f), out, sweep_file=f, workers=1, plots=False, tty=False, reuse=reuse)
    rows = read_table(out / "sweep.parquet")
    assert [r["status"] for r in rows] == ["ok"] * 6
    # one worker: each gear ratio's 3 points in one task, stage I planned once a gear ratio
    assert res["reused"] == (4 if reuse else 0) == sum(r["reused_stages"] for r in rows)
    alone = {r["point"]: r for r, _ in _rows(f, False)}
    for r in rows:
        expect = _plan_columns(alone[r["point"]])
        _close({k: r[k] for k in expect}, expect, f"point {r['point']}")


def test_twins_are_reused_as_their_group(tmp_path):
    """A twin (kamambare.gait.twin) is planned from its leader's solves: the memo's unit is the group.
    The ideal cycle at N = 20: at II (l=2)'s own t_f, II (l=2) and II (l=4) are twins; 5 s longer they
    are not, and II (l=4) is planned cold — never taken from the point where it followed its leader."""
    import re
    import tomllib

    import tomli_w
    from ideal_drive import ideal_drive_text

    text = re.sub(r"(?m)^N = 200 ", "N = 20 ", ideal_drive_text(), count=1)
    text = re.sub(r"(?m)^N = 400 ", "N = 40 ", text).replace("\ngrid_check = true", "\ngrid_check = false", 1)
    doc = tomllib.loads(text)
    texts = []
    for t_i in (doc["stages"][0]["t_f"], doc["stages"][0]["t_f"] + 5.0):
        for t_ii in (doc["stages"][1]["t_f"], doc["stages"][1]["t_f"] + 5.0):
            d = tomllib.loads(text)
            d["stages"][0]["t_f"], d["stages"][1]["t_f"] = t_i, t_ii
            texts.append(tomli_w.dumps(d))
    runs = [plan_batch([PointTask(i, str(i), x, "p", keep_plan=True, reuse=reuse) for i, x in enumerate(texts)])
            for reuse in (True, False)]
    followers = [[s["name"] for s in json.loads(t)["stages"] if s.get("twin")] for _, t in runs[0]]
    assert followers == [["II (l=4)", "III (l=3)", "IV (l=3)"], ["III (l=3)", "IV (l=3)"]] * 2
    # 1: all but the II pair (now two stages alone); 2: all but I; 3: everything (I from 2, II from 1)
    assert [r["reused_stages"] for r, _ in runs[0]] == [0, 6, 7, 8]
    _same_bit_for_bit(*runs)
