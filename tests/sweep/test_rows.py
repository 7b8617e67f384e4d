"""A row's figures against the stages they summarise (computed here from the series), the
non-dominated set against an independent sweep-line, the table's files and the progress line."""

from __future__ import annotations

import itertools
import random

import numpy as np
import pyarrow.parquet as pq
import pytest

from kamambare.output.results import build_results
from kamambare.sweep.command import Progress
from kamambare.sweep.plots import draw_all, pareto_front
from kamambare.sweep.point import FIGURES, META, summarise
from kamambare.sweep.spec import Axis
from kamambare.sweep.table import SweepTable


def test_row_figures_from_the_stage_series(synthetic_stages, synthetic_scenario):
    res = build_results(synthetic_stages, synthetic_scenario)
    row = summarise(res)
    cur = np.concatenate([np.abs(j.current) for s in synthetic_stages for j in s.joints])
    volt = np.concatenate([np.abs(j.voltage) for s in synthetic_stages for j in s.joints])
    hold = np.concatenate([np.abs(s.holding_current).ravel() for s in synthetic_stages])
    assert row["peak_current_swing_A"] == cur.max() and row["peak_current_support_A"] == 0.0
    assert row["peak_voltage_V"] == volt.max() and row["peak_holding_current_A"] == hold.max()
    total = max(np.sum([np.abs(j.current) for j in s.joints], axis=0).max() for s in synthetic_stages)
    assert row["peak_total_current_A"] == pytest.approx(total, rel=1e-12)
    disp = np.linalg.norm(synthetic_stages[-1].q[-1, :3] - synthetic_stages[0].q[0, :3])
    assert row["displacement_m"] == pytest.approx(disp, abs=1e-15)
    lim = synthetic_scenario.limits
    # which limit is closest to its bound, from the peaks here
    util = {"limits.I_max_swing_A": cur.max() / lim.I_max_swing_A, "limits.V_max_V": volt.max() / lim.V_max_V,
            "limits.total_current_swing_leg_A": total / lim.total_current_swing_leg_A}
    assert row["binding_limit"] == max(util, key=util.get)
    assert row["binding_utilisation"] == pytest.approx(max(util.values()), rel=1e-12)
    # a tighter voltage bound makes it the binding one
    res["limits"]["V_max_V"] = volt.max() / 0.99
    tight = summarise(res)
    assert tight["binding_limit"] == "limits.V_max_V" and tight["binding_utilisation"] == pytest.approx(0.99)
    assert row["t_f_extensions"] == 0 and row["t_f_added_s"] == 0.0 and row["extended_stages"] == ""
    assert row["cycle_time_s"] == sum(s.t_f for s in synthetic_stages)
    assert set(row) == {name for name, _ in FIGURES}


def test_t_f_extensions_are_counted_with_the_time_they_add(synthetic_stages, synthetic_scenario):
    res = build_results(synthetic_stages, synthetic_scenario)
    t_f = res["stages"][1]["t_f"]
    res["stages"][1]["t_f_extensions"] = [
        {"t_f_from": t_f / 1.25**2, "t_f": t_f / 1.25, "joint": "leg4_q2", "limit": "current"},
        {"t_f_from": t_f / 1.25, "t_f": t_f, "joint": "leg4_q3", "limit": "voltage"}]
    row = summarise(res)
    assert row["t_f_extensions"] == 2
    assert row["t_f_added_s"] == pytest.approx(t_f - t_f / 1.25**2)
    assert row["extended_stages"] == "II (l=4): leg4_q3 voltage"


def _front_by_sweep_line(pts):
    """Non-dominated (max speed, min energy): sorted by speed descending, a point is on the front
    when it is cheaper than every faster-or-equal point seen so far (ties handled apart)."""
    order = sorted(range(len(pts)), key=lambda i: (-pts[i][0], pts[i][1]))
    front, best = [], float("inf")
    for i in order:
        if pts[i][1] < best or (pts[i][1] == best and any(pts[j] == pts[i] for j in front)):
            front.append(i)
            best = min(best, pts[i][1])
    return sorted(front)


def test_pareto_front():
    pts = [(1.0, 5.0), (2.0, 6.0), (2.0, 7.0), (0.5, 4.0), (0.4, 4.5), (3.0, 9.0)]
    assert pareto_front(pts) == [0, 1, 3, 5]
    rng = random.Random(3)
    for _ in range(50):
        pts = [(rng.choice([0.1, 0.2, 0.3, 0.4]), rng.choice([1.0, 2.0, 3.0])) for _ in range(12)]
        assert pareto_front(pts) == _front_by_sweep_line(pts), pts


def test_table_files_types_and_plots(tmp_path):
    axes = [Axis("robot.gear_ratio", ("robot", "gear_ratio"), (269.0, 719.0)),
            Axis("optimizer.N", ("optimizer", "N"), (10, 20)),
            Axis("stages[1].grip_target", ("stages", 1, "grip_target"), ([0.1, 0.2, 0.0], [0.2, 0.2, 0.0]))]
    combos = list(itertools.product(*(a.values for a in axes)))
    params = {f"id{k}": dict(zip([a.key for a in axes], c)) for k, c in enumerate(combos)}
    t = SweepTable(tmp_path, axes, params)
    rng = random.Random(1)
    for k, pid in enumerate(params):
        row = {"point": k, "point_id": pid, "status": "ok" if k % 3 else "infeasible",
               "message": "" if k % 3 else "stage I: limits", "planning_s": 0.1, "worker": "w"}
        if k % 3:
            row.update({name: (rng.random() + 0.1 if kind == "f" else 0 if kind == "i" else "x")
                        for name, kind in FIGURES})
        t.add(row)
    t.close()
    t.write()
    table = pq.read_table(tmp_path / "sweep.parquet")
    assert table.column_names[:5] == ["point", "point_id", "robot.gear_ratio", "optimizer.N",
                                      "stages[1].grip_target"]
    assert str(table.schema.field("optimizer.N").type) == "int64"
    assert str(table.schema.field("robot.gear_ratio").type) == "double"
    rows = table.to_pylist()
    assert rows[1]["stages[1].grip_target"] == "[0.2, 0.2, 0.0]" and rows[0]["electrical_energy_J"] is None
    assert len(table.column_names) == len(META) + len(FIGURES) + len(axes)
    # a journal with a half-written last line: the rows before it are read back
    with open(tmp_path / "rows.jsonl", "a") as f:
        f.write('{"point": 99, "point_id"')
    (tmp_path / "sweep.parquet").unlink()
    again = SweepTable(tmp_path, axes, params)
    assert again.load() == len(params)
    paths = draw_all(rows, axes, tmp_path / "plots")
    assert [p.name for p in paths] == ["pareto.png", "axis-robot.gear_ratio.png", "axis-optimizer.N.png",
                                       "axis-stages_1_.grip_target.png"]
    assert all(p.stat().st_size > 10_000 for p in paths)


def test_progress_without_a_terminal_prints_plain_lines(capsys):
    p = Progress(total=4, already=1, every_s=0.0, tty=False)
    p.point("ok")
    p.point("infeasible")
    p.close()
    lines = capsys.readouterr().err.splitlines()
    assert lines[-1].startswith("kamambare: sweep: 3/4 points, 1 failed, ") and "plans/s" in lines[-1]
    assert len(lines) == 3
