"""grid = "adaptive" (kamambare.gait.grid.adaptive_grid): the indicator, the derived grid and the loss.

* On the one-joint hold-and-dash of scripts/dash_reduced.py (the plan model's exact discrete optimum:
  onset enumerated, the dash a least-squares problem) the indicator finds the optimum's onset node, and
  the refinement (uniform N/2, then windows of t_f/16 and t_f/64 at N/2) derives a grid on which the
  loss at N is within 1e-3 of the continuous-time optimum (no grid) — where the uniform grid at the same
  N is 2.6 % above it, outside the 1 % grid tolerance.
* Every derived grid's piece boundaries are nodes of N/2, N and 2N (checked by the nesting of the
  nodes themselves, not by TimeGrid.check alone), wherever the switch lies.
* The scenario key: "adaptive" per stage or in [optimizer]; a bad value or an N it cannot use is exit 2
  naming the key and the stage.
* Stage I of the default scenario (ideal drive) at N = 200 on the adaptive grid agrees with the uniform
  N = 800 plan to 1e-3 (−0.010 %), where the uniform N = 200 plan does not (+0.17 %).
* Stage I of the default cycle (the drive) through the planner (at a small N, for speed): the derived grid is the
  plan's, the grid check's reference is the last window plan, results.json records it and the note
  gives a grid that re-parses to the same one.
"""

from __future__ import annotations

import importlib.util
import json
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from ideal_drive import ideal_scenario

from kamambare.errors import InputError, NotConvergedError, ScenarioError
from kamambare.gait import grid as G
from kamambare.gait.planner import _plan_stage, stage_with_start
from kamambare.gait.scenario import (
    default_scenario,
    default_scenario_text,
    parse_scenario,
)
from kamambare.mechanics.drive import DriveParams
from kamambare.mechanics.motor import zoh_intervals
from kamambare.optimise.time_grid import ADAPTIVE, UNIFORM, TimeGrid
from kamambare.robot.params import MotorParams

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("dash_reduced", ROOT / "scripts" / "dash_reduced.py")
dash = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(dash)  # type: ignore[union-attr]

TAU, D, TF = 4.0, 0.3, 40.0  # joint load [N m], lift [rad], t_f [s]


def reduced_plan(grid: TimeGrid, N: int, reverse: bool = False) -> SimpleNamespace:
    """The reduced problem's exact discrete optimum on ``grid`` at N as a plan the indicator reads:
    the joint speed θ̇ (N+1,) [rad/s] at the nodes from the ZOH of its rotor torques.  ``reverse``:
    the same motion played backwards (a dash, then a hold), on the mirrored nodes."""
    m, drive = MotorParams(), DriveParams()
    dts = grid.dts(TF, N)
    loss, k, u = dash.discrete_optimum(m, dts, TAU, D, drive)
    A, B = zoh_intervals(m, dts)
    x, v = np.zeros(2), [0.0]
    for j in range(N):
        x = A[j] @ x + B[j] * u[j]
        v.append(dash.R_GEAR * x[1])
    t = np.concatenate([[0.0], np.cumsum(dts)])
    if reverse:
        v, t = v[::-1], TF - t[::-1]
    return SimpleNamespace(joints=[SimpleNamespace(dtheta=np.asarray(v))], times=t, N=N, t_f=TF, converged=True,
                           loss=loss, onset_node=k)


def test_the_indicator_finds_the_reduced_dash_onset() -> None:
    for N in (100, 200):
        p = reduced_plan(UNIFORM, N)
        sw = G.dash_switch(p)
        assert sw["kind"] == "onset" and sw["node"] == p.onset_node  # measured: 98 of 100, 196 of 200 (39.2 s)
        assert sw["t_s"] == pytest.approx(p.times[p.onset_node])
        back = G.dash_switch(reduced_plan(UNIFORM, N, reverse=True))  # a dash from t = 0, then a hold
        assert back["kind"] == "stop" and back["t_s"] == pytest.approx(TF - p.times[p.onset_node])
    # a motion without a hold (every node above 2 % of the peak but the ends): nothing to refine
    t = np.linspace(0.0, TF, 101)
    sine = SimpleNamespace(joints=[SimpleNamespace(dtheta=np.sin(np.pi * t / TF))], times=t, N=100, t_f=TF)
    assert G.dash_switch(sine) is None


def test_the_refined_grid_gives_the_continuous_optimum_of_the_reduced_dash() -> None:
    m, drive = MotorParams(), DriveParams()
    cont, T = dash.continuous_optimum(m, TF, TAU, D, drive)  # no grid: the Gramian, minimised over T
    N = 100
    grid, window, levels, accepted, last = G.refine_onset(lambda g: reduced_plan(g, N // 2), N,
                                                          energy=lambda p: p.loss)
    assert accepted and not grid.uniform and len(levels) == 3  # uniform, t_f/16, t_f/64
    fine = reduced_plan(grid, N)
    onset = TF - T  # 39.244 s
    assert window[0] * TF < onset < window[1] * TF
    assert abs(G.dash_switch(fine)["t_s"] - onset) <= 2 * float(np.min(grid.dts(TF, N)))
    uniform = reduced_plan(UNIFORM, N).loss
    # measured: adaptive N = 100 +0.0024 %, its N/2 plan +0.0097 %; uniform N = 100 +2.6 %
    assert (fine.loss - cont) / cont < 1e-3 and abs(fine.loss - last.loss) / fine.loss < 0.01
    assert (uniform - cont) / cont > 0.01


def test_a_window_plan_that_fails_keeps_the_last_grid_that_planned() -> None:
    N, calls = 100, []

    def plan(g: TimeGrid) -> SimpleNamespace:
        calls.append(g)
        if len(calls) == 3:  # the t_f/64 window
            raise NotConvergedError("stage R: the coupled SQP did not converge (max_iterations)")
        return reduced_plan(g, N // 2)

    grid, window, levels, accepted, last = G.refine_onset(plan, N, energy=lambda p: p.loss)
    assert grid == calls[1] and not accepted and "error" in levels[-1] and levels[-1]["grid"] == calls[2].to_list()
    assert window[1] - window[0] == pytest.approx(G.FIRST_WINDOW) and last.loss == levels[1]["joule_J"]


@pytest.mark.parametrize("N", [16, 24, 100, 200, 400])
def test_derived_grids_have_their_boundaries_on_nodes_of_half_N_and_double(N: int) -> None:
    for kind in ("onset", "stop"):
        for s in (0.0005, 0.02, 0.3, 0.5, 0.974, 0.99, 0.9995):
            for width in (G.FIRST_WINDOW, G.FINAL_WINDOW, 0.4):
                grid, (a, b) = G.onset_window({"kind": kind, "fraction_of_t_f": s}, width, N)
                t_half, t_n, t_2n = (grid.times(TF, n) for n in (N // 2, N, 2 * N))
                # nested nodes: N/2's are every other of N's, N's every other of 2N's
                assert np.allclose(t_n[::2], t_half, atol=1e-9) and np.allclose(t_2n[::2], t_n, atol=1e-9)
                for n in (N // 2, N, 2 * N):
                    dts = grid.dts(TF, n)
                    inside = (grid.times(TF, n)[1:] > a * TF + 1e-9) & (grid.times(TF, n)[1:] <= b * TF + 1e-9)
                    assert inside.sum() == n // 2 and dts[inside].max() == pytest.approx(width * TF / (n // 2))
                assert a - 1e-12 <= s <= b + 1e-12  # (a window shifted inside [0, t_f] still holds it)
                assert b - a == pytest.approx(width) and 0.0 <= a and b <= 1.0 + 1e-12


def test_adaptive_is_a_scenario_key_and_bad_values_are_exit_2() -> None:
    text = default_scenario_text()
    hand = 'grid = [[0.96, 0.25], [0.015, 0.5], [0.025, 0.25]]'
    assert hand in text or 'grid = "adaptive"' in text
    base = text.replace(hand, 'grid = "adaptive"')
    sc = parse_scenario(base)
    assert next(s for s in sc.stages if s.name == "I").grid is ADAPTIVE
    for bad, words in (('grid = "adaptiv"', "adaptiv"), ('grid = "adaptive"\nN = 31', "N = 31"),
                       ('grid = "adaptive"\nN = 14', "N = 14")):
        with pytest.raises(ScenarioError) as e:
            parse_scenario(base.replace('grid = "adaptive"', bad, 1))
        assert e.value.exit_code == 2 and "stages[0].grid" in str(e.value) and "'I'" in str(e.value)
        assert words in str(e.value)
    opt = parse_scenario(base.replace('grid = "adaptive"', "").replace('grid_tolerance = 0.01',
                                                                     'grid_tolerance = 0.01\ngrid = "adaptive"'))
    assert opt.optimizer.grid is ADAPTIVE
    goal_text = (ROOT / "kamambare" / "data" / "examples" / "walk-1m.toml").read_text()
    assert "[goal]" in goal_text and "[optimizer]" not in goal_text
    parse_scenario(goal_text)
    with pytest.raises(ScenarioError, match="gait generator") as e:  # it plans trial stages directly: exit 2
        parse_scenario(goal_text + '\n[optimizer]\ngrid = "adaptive"\n')
    assert e.value.exit_code == 2 and "optimizer.grid" in str(e.value)
    with pytest.raises(InputError, match="derived by the planner"):  # never planned on unresolved
        ADAPTIVE.dts(TF, 100)


def test_an_adaptive_stage_through_the_planner_records_its_grid() -> None:
    """Stage I of the default cycle (the RS-540 / 70103 drive) at N = 64 with the N/2 grid check (for speed: the
    packaged 2N check's extra plan doubles it; measured 6.4 s CPU under load): the derived grid is the plan's, its
    N/2 plan (the last level's) is the grid check's reference, the record and the
    note say how to plan it by hand.  (At N = 64 the N/2 windows are too coarse to find the onset the
    fine grids converge to: 10.197 J against 9.570 J at N = 200; docs/drive-and-grid.md, *An adaptive onset window*.)"""
    ex = default_scenario()
    sc = replace(ex, optimizer=replace(ex.optimizer, grid_reference="half"),
                 stages=tuple(replace(s, N=64, grid=ADAPTIVE) if s.name == "I" else s for s in ex.stages))
    ctx, stage, start = stage_with_start(sc, "I")
    res, _ = _plan_stage(ctx, stage, start)
    rec = res.grid_adaptive
    assert rec is not None and not res.grid.uniform and res.grid.to_list() == rec["grid"]
    assert [lv["N"] for lv in rec["levels"]] == [32] * len(rec["levels"]) and len(rec["levels"]) >= 3
    assert rec["levels"][0]["grid"] == "uniform" and rec["levels"][-1]["grid"] == rec["grid"]
    ge = res.grid_error_estimate  # (the N/2 check: the 2N plan of the packaged one is test_double_grid's)
    assert ge["reference"] == "half" and ge["N_reference"] == 32
    assert ge["joule_reference_J"] == rec["levels"][-1]["joule_J"]
    note = next(n for n in res.notes if n.startswith("grid: adaptive"))
    by_hand = note.split("to plan it by hand: grid = ")[1]
    assert TimeGrid.parse(json.loads(by_hand)) == res.grid
    from kamambare.output.results import _stage_dict
    out = _stage_dict(res, ctx.motor)
    assert out["grid"] == rec["grid"] and out["grid_adaptive"]["accepted"] == rec["accepted"]
    assert len(out["dts"]) == 64


def test_an_adaptive_stage_agrees_with_a_fine_uniform_reference() -> None:
    """Stage I of the ideal cycle (tests/ideal_drive.py; its optimum holds and then moves in the last ≈ 3 s)
    at N = 200 on grid = "adaptive", through the planner with its grid check, against the same stage on
    the uniform grid at N = 800 (Δt = 0.05 s).  Measured (under load): adaptive 26.93781 J (estimate
    0.042 %, 4.6 s CPU), uniform N = 800 26.94059 J (1.6 s), uniform N = 200 26.98562 J: the adaptive grid
    within 1e-3 of the fine reference (−0.010 %), the uniform one at the same N not (+0.167 %)."""
    base = ideal_scenario()

    def stage_I(N: int, grid, check: bool = True):  # type: ignore[no-untyped-def]
        sc = replace(base, optimizer=replace(base.optimizer, grid_check=check),
                     stages=tuple(replace(s, N=N, grid=grid) if s.name == "I" else s for s in base.stages))
        return stage_with_start(sc, "I")

    ctx, stage, start = stage_I(200, ADAPTIVE)
    res, _ = _plan_stage(ctx, stage, start)
    assert res.converged and res.grid_adaptive["accepted"] and not res.grid.uniform
    assert res.grid_error_estimate["within_tolerance"]
    ctx8, st8, start8 = stage_I(800, UNIFORM, check=False)
    ref = G.joule(st8.plan(ctx8, start8)[0])
    ctx2, st2, start2 = stage_I(200, UNIFORM, check=False)
    uniform = G.joule(st2.plan(ctx2, start2)[0])
    assert abs(G.joule(res) - ref) / ref < 1e-3 < abs(uniform - ref) / ref


def test_the_default_scenario_is_adaptive_on_stage_I_only() -> None:
    sc = default_scenario()
    assert sc.optimizer.grid is UNIFORM
    assert [s.name for s in sc.stages if s.grid is ADAPTIVE] == ["I"]
    assert all(s.grid is None or s.grid == UNIFORM for s in sc.stages if s.name != "I")
