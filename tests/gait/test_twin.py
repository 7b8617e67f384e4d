"""Twin stages (kamambare.gait.twin): the mirror swings of the cycle pose their moving legs the same
problem; the second is planned from the first's plans only where its own SQP stops there, and is
otherwise planned cold.  On the ideal example at N = 40 (its III lifts at 80) and on the packaged
default (the drive) at N = 20, to keep the tests short."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from kamambare.gait import planner, twin
from kamambare.gait.context import WalkContext, initial_state
from kamambare.gait.grid import joule
from kamambare.gait.scenario import default_scenario, load_scenario
from kamambare.gait.stage import _problem
from kamambare.optimise.path_constraint import PathRows


def _walk(scenario, N_scale: float):  # type: ignore[no-untyped-def]
    """(ctx, stages, starts, names) of ``scenario`` with every N times ``N_scale``."""
    opt = scenario.optimizer
    sc = replace(scenario, optimizer=replace(opt, N=max(4, int(round(opt.N * N_scale))),
                                             N_swing=None if opt.N_swing is None else
                                             max(4, int(round(opt.N_swing * N_scale)))),
                 stages=tuple(replace(s, N=None if s.N is None else max(4, int(round(s.N * N_scale))))
                              for s in scenario.stages))
    ctx = WalkContext.from_scenario(sc)
    stages = planner.build_walk(sc)
    starts = [initial_state(ctx)]
    for s in stages[:-1]:
        starts.append(s.end_state(ctx, starts[-1]))
    return ctx, stages, starts, [s.spec.name for s in stages]


EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "ideal-cycle.toml"


@pytest.fixture(scope="module")
def ideal():  # type: ignore[no-untyped-def]
    return _walk(load_scenario(EXAMPLE), 0.2)


def _longer(stage, factor: float = 1.05):  # type: ignore[no-untyped-def]
    """``stage`` with its t_f ``factor`` times longer (another problem)."""
    return replace(stage, spec=replace(stage.spec, t_f=stage.spec.t_f * factor), _geometry={})


def _moved_target(problem, dtheta: float = 1e-3):  # type: ignore[no-untyped-def]
    """``problem`` with its q2's target ``dtheta`` rad further (another problem)."""
    joints = list(problem.joints)
    joints[1] = replace(joints[1], theta_target=joints[1].theta_target + dtheta)
    return replace(problem, joints=tuple(joints))


def test_the_mirror_swings_are_found_from_their_problems_and_a_moved_target_is_not(ideal) -> None:  # type: ignore[no-untyped-def]
    ctx, stages, starts, names = ideal
    posed = [s.posed(ctx, st) if hasattr(s, "posed") else None for s, st in zip(stages, starts)]
    pairs = {names[k]: names[j] for k, j in twin.find_twins(posed).items()}
    assert pairs == {"II (l=4)": "II (l=2)", "III (l=3)": "III (l=1)", "IV (l=3)": "IV (l=1)"}
    k2, k4 = names.index("II (l=2)"), names.index("II (l=4)")
    S, why = twin.twin_map(posed[k2], posed[k4], *twin.probe_motion(posed[k2][0]))
    assert why == "" and S.tolist() == [-1.0, 1.0, 1.0]  # leg 4's q1 turns the other way
    assert planner.twin_groups(ctx, stages, starts) == [[0], [1, 2], [3, 4], [5], [6, 7]]
    moved = (_moved_target(posed[k4][0]), posed[k4][1])
    assert twin.twin_map(posed[k2], moved, *twin.probe_motion(posed[k2][0])) == (None, (
        "joint q2's start, target, window, I_max or via-points"))
    posed[k4] = _longer(stages[k4]).posed(ctx, starts[k4])
    assert names[k4] not in {names[k] for k in twin.find_twins(posed)}
    assert twin.twin_map(posed[k2], posed[k4], *twin.probe_motion(posed[k2][0]))[1].startswith("t_f")


def _lead(ctx, stages, starts, names, name):  # type: ignore[no-untyped-def]
    k = names.index(name)
    with twin.recording() as solved:
        res, _ = planner._plan_stage(ctx, stages[k], starts[k])
    return res, solved


def _check_own_limits(ctx, stage, start, res) -> None:  # type: ignore[no-untyped-def]
    """The plan ``res`` against its own stage's problem, independently of the SQP: ends, windows,
    current and voltage bounds, the total current cap and the clearance rows at every sample."""
    problem, _ = stage.posed(ctx, start)
    problem = _problem(stage.spec, ctx, problem.joints, res.t_f, cap=problem.total_current_cap,
                       paths=problem.path_constraints)
    lim = ctx.scenario.limits
    theta = np.column_stack([js.theta for js in res.joints])
    for b, (j, js) in enumerate(zip(problem.joints, res.joints)):
        assert js.name == j.name
        assert abs(js.theta[0] - j.theta0) <= 1e-9 and abs(js.theta[-1] - j.theta_target) <= 1e-8
        assert js.theta.min() >= j.theta_min - 1e-9 and js.theta.max() <= j.theta_max + 1e-9
        assert np.abs(js.current).max() <= j.I_max + 1e-8
        assert np.abs(js.voltage).max() <= lim.V_max_V + 1e-8
        assert abs(js.dtheta[0]) <= 1e-9 and abs(js.dtheta[-1]) <= 1e-8
    total = np.abs(np.column_stack([js.current for js in res.joints])).sum(axis=1)
    assert total.max() <= problem.total_current_cap + 1e-8
    rows = PathRows(problem.path_constraints, problem.N, len(problem.joints), problem.name)
    assert float(rows.slack(rows.evaluate(theta[1:])).min()) >= -1e-9


@pytest.mark.parametrize("lead, follow", [("II (l=2)", "II (l=4)"), ("III (l=1)", "III (l=3)")])
def test_a_twin_is_verified_and_taken_and_is_its_own_stages_optimum(ideal, lead, follow) -> None:  # type: ignore[no-untyped-def]
    ctx, stages, starts, names = ideal
    k = names.index(follow)
    res_lead, solved = _lead(ctx, stages, starts, names, lead)
    res, _ = planner._plan_twin(ctx, stages[k], starts[k], lead, solved)
    assert res.twin is not None and res.twin["of"] == lead
    # the N/2 plan and the N plan, each taken where its own SQP stopped at it
    assert [e["N"] for e in res.twin["plans"]] == [res.N // 2, res.N]
    assert all(e["sqp_iterations"] == 1 and e["max_current_change_A"] <= 1e-9 for e in res.twin["plans"])
    assert res.iterations == 1 and res.converged == res_lead.converged  # (at N = 40 the grid check may fail)
    # independently: the stage planned cold, as without a twin, lands on the same point
    cold, _ = planner._plan_stage(ctx, stages[k], starts[k])
    assert cold.twin is None and cold.iterations > 1
    assert joule(res) == pytest.approx(joule(cold), rel=1e-9)
    assert res.grid_error_estimate["joule_reference_J"] == pytest.approx(
        cold.grid_error_estimate["joule_reference_J"], rel=1e-9)
    for a, b in zip(res.joints, cold.joints):
        assert np.max(np.abs(a.current - b.current)) <= 1e-6
    # its holding legs are its own (not the leader's), and equal to its cold plan's
    assert res.holding_joule_energy_J == pytest.approx(cold.holding_joule_energy_J, rel=1e-9)
    assert abs(res.holding_joule_energy_J - res_lead.holding_joule_energy_J) > 1e-3 * res_lead.holding_joule_energy_J
    assert res.grounded == cold.grounded != res_lead.grounded
    # its own limits and clearance, checked on its series
    _check_own_limits(ctx, stages[k], starts[k], res)
    assert res.lipschitz_bound == pytest.approx(cold.lipschitz_bound, rel=1e-6)


def test_a_stage_that_is_not_its_twins_twin_is_planned_cold(ideal) -> None:  # type: ignore[no-untyped-def]
    """Given as a twin of II (l=2) although its t_f is 5 % longer: no solve of the leader fits, and the
    stage is planned cold, as it is alone."""
    ctx, stages, starts, names = ideal
    k = names.index("II (l=4)")
    _, solved = _lead(ctx, stages, starts, names, "II (l=2)")
    res, _ = planner._plan_twin(ctx, _longer(stages[k]), starts[k], "II (l=2)", solved)
    assert res.twin is None and any("not taken" in n for n in res.notes)
    cold, _ = planner._plan_stage(ctx, _longer(stages[k]), starts[k])
    assert joule(res) == joule(cold) and res.iterations == cold.iterations > 1


def test_the_load_is_compared_at_the_leaders_solution(ideal) -> None:  # type: ignore[no-untyped-def]
    ctx, stages, starts, names = ideal
    k = names.index("II (l=4)")
    _, solved = _lead(ctx, stages, starts, names, "II (l=2)")
    problem, load = stages[k].posed(ctx, starts[k])
    cand = next(s for s in solved if s.problem.N == problem.N)

    class Heavier:  # the same load but 1e-9 of its torque more: another problem
        def torques(self, *x):  # type: ignore[no-untyped-def]
            return load.torques(*x) * (1 + 1e-9)

    f = twin.Follower("II (l=2)", [cand])
    with pytest.raises(twin.TwinRejected, match="load"):
        f.take(problem, Heavier(), cand.method)
    assert f.take(problem, load, cand.method)[0] is cand


def test_a_candidate_its_own_sqp_moves_from_is_rejected(ideal) -> None:  # type: ignore[no-untyped-def]
    """The last gate: past the comparisons (here bypassed), a candidate that is not a KKT point of the
    stage's own problem (the leader's plan given to II (l=4) with its q2's target 1 mrad further) is
    refused by the stage's own SQP, which moves on from it; its own problem takes it."""
    ctx, stages, starts, names = ideal
    k = names.index("II (l=4)")
    _, solved = _lead(ctx, stages, starts, names, "II (l=2)")
    own, load = stages[k].posed(ctx, starts[k])
    cand = next(s for s in solved if s.problem.N == own.N)
    S = np.array([-1.0, 1.0, 1.0])
    own = replace(own, t_f=cand.problem.t_f)
    with pytest.raises(twin.TwinRejected, match="did not stop"):
        twin.verify(_moved_target(own), load, cand, S, cand.method, None, "banded", "II (l=2)")
    sol, entry = twin.verify(own, load, cand, S, cand.method, None, "banded", "II (l=2)")
    assert entry["sqp_iterations"] == 1 and sol.converged


def test_a_drive_twin_is_verified_at_its_leaders_smoothing_speed() -> None:
    """The packaged default (the RS-540 drive, N/2, N and 2N plans) at N = 20: swing IV (l=3) from IV (l=1)."""
    ctx, stages, starts, names = _walk(default_scenario(), 0.1)
    k = names.index("IV (l=3)")
    lead, solved = _lead(ctx, stages, starts, names, "IV (l=1)")
    res, _ = planner._plan_twin(ctx, stages[k], starts[k], "IV (l=1)", solved)
    assert res.twin is not None
    assert [e["N"] for e in res.twin["plans"]] == [res.N // 2, res.N, 2 * res.N]
    drive = res.energy_balance["drive_solve"]
    assert drive["smoothing_speed_rad_s"] == lead.energy_balance["drive_solve"]["smoothing_speed_rad_s"]
    assert [c["iterations"] for c in drive["continuation"]] == [1]
    assert drive["smoothing_relative_error"] <= drive["smoothing_tolerance"]
    assert joule(res) == pytest.approx(joule(lead), rel=1e-12)
    _check_own_limits(ctx, stages[k], starts[k], res)
    assert res.holding_joule_energy_J != pytest.approx(lead.holding_joule_energy_J, rel=1e-3)
