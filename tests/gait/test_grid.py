"""The grid check: the 2N plan decides, and a stage over the tolerance is not called converged."""

from __future__ import annotations

from dataclasses import dataclass, replace
from types import SimpleNamespace

import numpy as np
import pytest
from ideal_drive import ideal_scenario

from kamambare.gait.grid import check_grid
from kamambare.optimise.stage_result import StageResult


@dataclass
class _Ctx:
    scenario: object


class _Stage:
    """Plans with a Joule loss E(N) = 1 + 1/N (first order in the grid)."""

    def plan(self, ctx, start):
        opt = ctx.scenario.optimizer
        N = round(opt.N * opt.N_scale)
        res = StageResult(name="S", kind="swing", legs=(2,), grounded=(1, 3), method="m", t_f=1.0, N=N,
                          converged=True)
        res.energy_balance = {"stage": {"joule_J": 1.0 + 1.0 / N}}
        return res, None


@pytest.mark.parametrize("N, ok", [(20, False), (200, True)])
def test_the_2N_plan_decides(N, ok):
    sc = ideal_scenario()
    ctx = _Ctx(replace(sc, optimizer=replace(sc.optimizer, N=N, grid_reference="double")))
    res, _ = _Stage().plan(ctx, None)
    check_grid(ctx, _Stage(), None, res)
    g = res.grid_error_estimate
    fine = 1.0 + 1.0 / (2 * N)
    assert g["N_fine"] == 2 * N and g["joule_fine_J"] == pytest.approx(fine)
    assert g["relative_change"] == pytest.approx((1.0 / (2 * N)) / fine)
    assert g["within_tolerance"] is ok and res.converged is ok


@pytest.mark.parametrize("N, ok", [(40, False), (200, True)])
def test_the_half_plan_decides(N, ok):
    """With grid_reference = "half" the N/2 plan is the reference: e = |E(N) − E(N/2)| / E(N),
    for this first-order E twice the change to 2N (a safe estimate)."""
    sc = ideal_scenario()
    ctx = _Ctx(replace(sc, optimizer=replace(sc.optimizer, N=N, grid_reference="half")))
    res, _ = _Stage().plan(ctx, None)
    check_grid(ctx, _Stage(), None, res)
    g = res.grid_error_estimate
    e, e_half = 1.0 + 1.0 / N, 1.0 + 2.0 / N
    assert g["N_reference"] == N // 2 and g["joule_reference_J"] == pytest.approx(e_half)
    assert g["relative_change"] == pytest.approx((e_half - e) / e)
    assert g["relative_change"] > (e - (1.0 + 0.5 / N)) / (1.0 + 0.5 / N)  # above the change to 2N
    assert g["within_tolerance"] is ok and res.converged is ok


def _plan_default(name: str, scale: float = 1.0):
    """Stage ``name`` of the default cycle from its planned start, at its default N times ``scale``."""
    from kamambare.gait.planner import stage_with_start

    sc = ideal_scenario()
    return stage_with_start(replace(sc, optimizer=replace(sc.optimizer, N_scale=scale, grid_check=False)), name)


@pytest.mark.parametrize("name", ["I", "II (l=2)", "III (l=1)"])
def test_the_half_estimate_bounds_the_change_to_the_2N_plan(name):
    """The default scenario's check (grid_reference = "half") against the 2N plan: its estimate at
    the default N is at least the change from N to 2N, and both are under the 1 % tolerance.  Stage
    I stands for the support stages (III (l=2,4) converges faster: 0.04 % from 100 to 200), II (l=2)
    for the swings at N = 200, III (l=1) for the lifts at their N = 400 (the mirrored stages give the
    same numbers)."""
    from kamambare.gait.grid import joule

    sc = ideal_scenario()
    opt = sc.optimizer
    assert opt.grid_check and opt.grid_reference == "half" and opt.grid_tolerance == 0.01
    ctx, stage, start = _plan_default(name)
    res, _ = stage.plan(ctx, start)
    check_grid(replace(ctx, scenario=replace(ctx.scenario, optimizer=replace(ctx.scenario.optimizer,
                                                                                grid_reference="half"))),
               stage, start, res)
    est = res.grid_error_estimate
    assert est["reference"] == "half" and est["N_reference"] == res.N // 2
    ctx2, stage2, start2 = _plan_default(name, 2.0)
    fine, _ = stage2.plan(ctx2, start2)
    assert fine.N == 2 * res.N
    change = abs(joule(fine) - joule(res)) / joule(fine)
    assert change <= est["relative_change"] <= opt.grid_tolerance
    assert est["within_tolerance"] and res.converged


def test_stage_with_start_walks_to_the_stage_and_names_an_unknown_one():
    """The start it gives stage III (l=2,4) is the end of its predecessor, planned or not: the
    packaged walk's III (l=3) ends where III (l=2,4) starts (its end_state), checked here against
    that predecessor's own end_state; a wrong name is an InputError listing the stages."""
    from kamambare.errors import InputError
    from kamambare.gait.planner import stage_with_start

    sc = ideal_scenario()
    ctx, stage, start = stage_with_start(sc, "III (l=2,4)")
    _, prev, prev_start = stage_with_start(sc, "III (l=3)")
    assert stage.spec.name == "III (l=2,4)"
    np.testing.assert_allclose(start.q, prev.end_state(ctx, prev_start).q, atol=0.0)
    with pytest.raises(InputError, match="no stage named 'IX'.*III \\(l=2,4\\)"):
        stage_with_start(sc, "IX")


@pytest.fixture(scope="module")
def driven_swing_losses():
    """Swing II (l=2) of the default cycle under the RS-540 / 70103 drive: its moving Joule loss at
    N = 100, 200, 400 (cold plans) with the drive's load at the intervals' midpoints (the default), the
    2N plan of the N = 200 plan as the packaged grid check plans it (``("double", 200)``:
    :func:`kamambare.gait.grid.plan_double`, continued from the N plan), and at N = 100, 200 with the load
    sampled at t_j (load_point = "end", the model before)."""
    from kamambare.gait.grid import plan_double
    from kamambare.gait.planner import stage_with_start
    from kamambare.mechanics.drive import DriveParams

    base = ideal_scenario()
    out = {}
    for point, Ns in (("midpoint", (100, 200, 400)), ("end", (100, 200))):
        for N in Ns:
            sc = replace(base, drive=DriveParams(load_point=point),
                         optimizer=replace(base.optimizer, N=N, N_swing=None, grid_check=False),
                         stages=tuple(replace(s, N=None) for s in base.stages))
            ctx, stage, start = stage_with_start(sc, "II (l=2)")
            res, _ = stage.plan(ctx, start)
            assert res.converged, res.notes[-2:]
            out[point, N] = res.energy_balance["stage"]["joule_J"]
            if point == "midpoint" and N == 200:
                fine = plan_double(ctx, stage, start, res)
                assert fine.converged, fine.notes[-2:]
                out["double", 200] = fine.energy_balance["stage"]["joule_J"]
    return out


def test_the_drive_swing_converges_in_the_grid(driven_swing_losses):
    """At the midpoints the half estimate at N = 200 and the change to the 2N plan continued from the
    N plan (the packaged check's) are both within the 1 % tolerance (measured 0.55 % and 0.66 %: here the
    half estimate does not bound the next change, the drive's optimum is not monotone in N, but both are
    within it).  The cold N = 400 plan lands on another optimum of the 2N problem (0.230923 J against the
    continued plan's 0.231714 J, measured; before the swing's load had its closed form, with Hessians
    3e-8 off, it landed at 0.23132 J): the spread of the drive's optima, 0.3 %, is not the grid's — the
    reason the check follows the optimum the planner reports (tests/gait/test_double_grid.py)."""
    e = driven_swing_losses
    half = abs(e["midpoint", 200] - e["midpoint", 100]) / e["midpoint", 200]
    double = abs(e["double", 200] - e["midpoint", 200]) / e["double", 200]
    assert half < 0.01 and double < 0.01, (half, double)
    # the cold 2N plan is a plan of the same problem: within the tolerance of the continued one's optimum
    assert abs(e["midpoint", 400] - e["double", 200]) / e["double", 200] < 0.01


def test_the_drive_sampled_at_t_j_does_not(driven_swing_losses):
    """The check can fail: with the load and the gearbox's switch sampled at t_j the same swing moves
    4.5 % from N = 100 to 200 (first order; 11 % below its continuous-time loss at N = 100)."""
    e = driven_swing_losses
    assert abs(e["end", 200] - e["end", 100]) / e["end", 200] > 0.02


class _Recording:
    """A stage whose plans are kept (check_grid's second plan is otherwise not returned)."""

    def __init__(self, stage):
        self.stage, self.spec, self.plans = stage, stage.spec, []

    def plan(self, ctx, start):
        out = self.stage.plan(ctx, start)
        self.plans.append(out[0])
        return out


@pytest.mark.parametrize("name, cold_k, warm_k", [("II (l=2)", 6, 3), ("III (l=2,4)", 24, 14)])
def test_the_half_plan_from_the_N_plan_reaches_the_cold_loss_in_fewer_iterations(name, cold_k, warm_k):
    """The default check's N/2 plan warm-started from the N plan (grid.coarse_warm_start) reaches the
    cold start's N/2 Joule loss (measured within 5e-14 relative on all 8 stages) in fewer SQP
    iterations (measured: a swing 6 -> 3, III (l=2,4) 24 -> 14).  It fails when the start is wrong:
    from the fine intervals 0..N/2-1 instead of the pairs (2k, 2k+1) the swing's warm plan took 5
    iterations and III (l=2,4)'s 26 (measured), and a start that is not used at all takes the cold
    count."""
    from kamambare.gait.grid import coarse_warm_start

    ctx, stage, start = _plan_default(name)
    ctx = replace(ctx, scenario=replace(ctx.scenario, optimizer=replace(ctx.scenario.optimizer,
                                                                         grid_reference="half")))
    res, _ = stage.plan(ctx, start)
    warm = coarse_warm_start(res, ctx.motor.K_m)
    assert warm is not None and warm.method == "coupled" and set(warm.W) == {
        js.name for js in res.joints if js.role == "independent"}
    k, est = {}, {}
    for label in ("cold", "warm"):
        rec = _Recording(stage)
        check_grid(ctx, rec, start, replace(res, notes=list(res.notes)), warm=label == "warm")
        (other,) = rec.plans
        assert other.N == res.N // 2 and other.converged
        k[label], est[label] = other.iterations, other.energy_balance["stage"]["joule_J"]
    assert est["warm"] == pytest.approx(est["cold"], rel=1e-9, abs=0.0)
    assert k["cold"] >= cold_k - 1 and k["warm"] <= warm_k + 1 and k["warm"] < k["cold"], k


def test_the_coarse_warm_start_is_the_mean_of_each_pair_of_fine_intervals():
    """coarse_warm_start against a hand computation: w = u / K_m per joint, coarse interval k the mean
    of fine 2k and 2k+1; the dependent joints are not in it; an odd N gives none."""
    from kamambare.gait.grid import coarse_warm_start
    from kamambare.optimise.stage_result import JointSeries

    def series(name, role, u):
        z = np.zeros(len(u))
        return JointSeries(name=name, role=role, I_max=1.0, theta_min=-1.0, theta_max=1.0, theta=np.zeros(len(u) + 1),
                           dtheta=np.zeros(len(u) + 1), ddtheta=z, u=np.asarray(u, float), tau_load=z, current=z,
                           voltage=z)

    res = StageResult(name="S", kind="support", legs=(1, 3), grounded=(1, 3), method="coupled-sqp", t_f=2.0, N=4,
                      converged=True)
    res.joints = [series("a", "independent", [1.0, 3.0, 5.0, 9.0]), series("d", "dependent", [1.0, 1.0, 1.0, 1.0])]
    ws = coarse_warm_start(res, K_m=0.5)
    assert ws.stage == "S" and ws.t_f == 2.0 and set(ws.W) == {"a"} and ws.method == "coupled"
    np.testing.assert_allclose(ws.W["a"], [4.0, 14.0], rtol=0, atol=1e-15)  # ((1+3)/2, (5+9)/2) / 0.5
    res.fixed_point_joule_energy_J = 1.0  # a fixed point ran: the N/2 plan by the scenario's method
    assert coarse_warm_start(res, K_m=0.5).method is None
    assert coarse_warm_start(replace(res, N=3, joints=[series("a", "independent", [1.0, 2.0, 3.0])]), 0.5) is None
    # under a drive model: the smoothing speed the N plan was accepted at, for the N/2 plan's continuation
    assert coarse_warm_start(res, K_m=0.5).drive_omega is None  # the ideal drive: none
    res.energy_balance = {"drive_solve": {"continuation": [{"omega_rad_s": 0.00625}, {"omega_rad_s": 0.003125}],
                                          "smoothing_speed_rad_s": 0.003125}}
    assert coarse_warm_start(res, K_m=0.5).drive_omega == 0.003125


def test_a_warm_start_is_used_only_where_it_fits():
    """WarmStart.for_problem: the columns in the problem's joint order; None for another stage, another
    t_f (an attempt of the t_f rule the N plan did not end at), another N or a joint it lacks."""
    from types import SimpleNamespace

    from kamambare.gait.stage import WarmStart

    ws = WarmStart(stage="S", t_f=40.0, W={"a": np.arange(3.0), "b": -np.arange(3.0)})

    def problem(name="S", t_f=40.0, N=3, joints=("b", "a")):
        return SimpleNamespace(name=name, t_f=t_f, N=N, joint_names=joints)

    np.testing.assert_array_equal(ws.for_problem(problem()), np.column_stack([-np.arange(3.0), np.arange(3.0)]))
    for p in (problem(name="T"), problem(t_f=50.0), problem(N=4), problem(joints=("a", "c"))):
        assert ws.for_problem(p) is None


@pytest.mark.parametrize("ideal", [True, False])
def test_the_warm_start_reaches_the_solver_with_the_ideal_drive_only(monkeypatch, ideal):
    """stage._solve passes a fitting warm start (W0 and its method) to solve_stage with the ideal
    drive; under a drive model the ideal solve starts cold with the scenario's method (warm-started,
    IV (l=1) at N/2 ended 0.6 % above the cold start's optimum), and the warm currents go to the
    drive's continuation with the smoothing speed they were accepted at (WarmStart.drive_omega), or,
    without one, nowhere."""
    from types import SimpleNamespace

    import kamambare.gait.stage as stage_mod
    from kamambare.mechanics.drive import DriveParams

    seen = {}
    monkeypatch.setattr(stage_mod, "solve_stage", lambda p, ld, **kw: seen.update(kw) or "solution")

    def fake_drive(p, ld, drive, solve, warm=None):  # type: ignore[no-untyped-def]
        seen["warm"] = warm
        return solve(p, ld)
    monkeypatch.setattr(stage_mod, "solve_with_drive", fake_drive)
    opt = SimpleNamespace(method="auto", xi=1e-7, max_iterations=17, formulation="banded")
    ctx = SimpleNamespace(scenario=SimpleNamespace(optimizer=opt, drive=DriveParams.ideal() if ideal else DriveParams()))
    problem = SimpleNamespace(name="S", t_f=40.0, N=2, joint_names=("a",))
    for omega in (None, 0.003125):
        seen.clear()
        with stage_mod.warm_started(stage_mod.WarmStart("S", 40.0, {"a": np.ones(2)}, method="coupled",
                                                        drive_omega=omega)):
            assert stage_mod._solve(problem, None, ctx) == "solution"
        if ideal:
            assert seen["method"] == "coupled" and "warm" not in seen
            np.testing.assert_array_equal(seen["W0"], np.ones((2, 1)))
        else:
            assert seen["method"] == "auto" and seen["W0"] is None
            if omega is None:
                assert seen["warm"] is None
            else:
                np.testing.assert_array_equal(seen["warm"][0], np.ones((2, 1)))
                assert seen["warm"][1] == omega


@pytest.mark.parametrize("name", ["I", "IV (l=1)"])
def test_the_reference_plan_skips_the_holding_books_not_the_energy(name):
    """The grid check's second plan (grid.reference_plan) is planned for its Joule loss only: the
    same loss and motion, bit for bit, as the full plan, without the holding legs' series, the
    contact wrenches and the grip drift (a support stage keeps its t_f rule's inputs)."""
    from kamambare.gait.grid import energy_only, joule, reference_plan

    ctx, stage, start = _plan_default(name, scale=0.5)
    full, end = stage.plan(ctx, start)
    assert not energy_only()
    with reference_plan():
        assert energy_only()
        ref, end_ref = stage.plan(ctx, start)
    assert not energy_only()
    assert joule(ref) == joule(full) > 0
    assert ref.t_f == full.t_f and np.array_equal(ref.q, full.q) and np.array_equal(end_ref.q, end.q)
    assert full.holding_current is not None and full.gripper_wrench is not None
    assert ref.holding_current is None and ref.gripper_wrench is None


def test_the_N_plan_from_the_half_plan_reaches_the_cold_loss_in_fewer_iterations():
    """grid.plan_coarse_first (the planner's order for the swings): the N/2 plan first, cold, then the
    N plan from it (fine_warm_start: each coarse interval's current on its two fine intervals).  The N
    plan reaches the cold N plan's Joule loss (measured within 1.4e-14 relative on the six swings of the
    default cycle; 4.6e-15 here) in fewer SQP iterations (6 -> 3); the N/2 plan is the cold one.  It
    fails when the start is wrong: from the coarse currents tiled over the two halves of the grid
    (np.tile for np.repeat) the SQP ended 2e-12 relative away from the cold loss (measured)."""
    from kamambare.gait.grid import (
        coarse_warm_start,
        fine_warm_start,
        joule,
        plan_coarse_first,
    )

    ctx, stage, start = _plan_default("II (l=2)")
    cold, _ = stage.plan(ctx, start)
    res, end, half = plan_coarse_first(ctx, stage, start)
    assert half.N == cold.N // 2 == res.N // 2 and res.converged and half.converged
    assert joule(res) == pytest.approx(joule(cold), rel=1e-12, abs=0.0)
    assert res.iterations < cold.iterations, (res.iterations, cold.iterations)
    assert np.abs(end.q - res.q[-1]).max() == 0.0
    # the start: the coarse current repeated, and the mean of each fine pair gives it back
    fine = fine_warm_start(half, ctx.motor.K_m)
    w = {js.name: js.u / ctx.motor.K_m for js in half.joints if js.role == "independent"}
    assert fine is not None and fine.method is None and set(fine.W) == set(w)
    for name, wc in w.items():
        assert np.array_equal(fine.W[name][0::2], wc) and np.array_equal(fine.W[name][1::2], wc)
    # (coarse_warm_start reads a StageResult: the fine start as one, by its u)
    as_res = replace(half, N=2 * half.N, joints=[replace(js, u=fine.W[js.name] * ctx.motor.K_m)
                                                 for js in half.joints if js.role == "independent"])
    back = coarse_warm_start(as_res, ctx.motor.K_m)
    assert all(np.allclose(back.W[n], w[n], rtol=1e-15, atol=0.0) for n in w)


def test_a_half_plan_of_another_method_is_planned_again():
    """check_grid's ``other`` (the N/2 plan planned first) is used only when it is the same method's
    optimum as the N plan's: a fixed point run on one grid and not on the other, or another N, and
    the N/2 plan is planned again (here: the fake stage's loss, not the one handed in)."""
    sc = ideal_scenario()
    ctx = _Ctx(replace(sc, optimizer=replace(sc.optimizer, N=200, grid_reference="half")))
    res, _ = _Stage().plan(ctx, None)
    given = replace(res, N=100, energy_balance={"stage": {"joule_J": 7.0}})
    for fp_res, fp_other, N_other, used in ((None, None, 100, True), (3.0, None, 100, False),
                                            (None, 3.0, 100, False), (None, None, 50, False)):
        r = replace(res, fixed_point_joule_energy_J=fp_res)
        o = replace(given, fixed_point_joule_energy_J=fp_other, N=N_other)
        check_grid(ctx, _Stage(), None, r, other=o)
        assert r.grid_error_estimate["joule_reference_J"] == (7.0 if used else pytest.approx(1.0 + 1.0 / 100))


def test_a_failing_cold_half_plan_falls_back_to_the_N_plan_first(monkeypatch):
    """plan_coarse_first gives None where the cold N/2 plan does not converge, and the planner then
    plans the N plan first and the N/2 plan from it (what it did before the swings' order changed)."""
    from kamambare.errors import NotConvergedError
    from kamambare.gait import planner
    from kamambare.gait.grid import plan_coarse_first

    class Failing(_Stage):
        def plan(self, ctx, start):
            if ctx.scenario.optimizer.N_scale < 1.0:
                raise NotConvergedError("cold N/2 plan", stage="S")
            return super().plan(ctx, start)

    sc = ideal_scenario()
    fake = _Ctx(replace(sc, optimizer=replace(sc.optimizer, N=200, grid_reference="half")))
    fake.motor = type("M", (), {"K_m": 1.0})()
    assert plan_coarse_first(fake, Failing(), None) is None
    ctx, stage, start = _plan_default("IV (l=1)", scale=0.5)
    ctx = replace(ctx, scenario=replace(ctx.scenario, optimizer=replace(ctx.scenario.optimizer, grid_check=True)))
    assert planner._coarse_first(ctx, stage)
    seen = []
    monkeypatch.setattr(planner, "plan_coarse_first", lambda *a: seen.append(a) or None)
    res, _ = planner._plan_stage(ctx, stage, start)
    assert seen and res.N == 100 and res.grid_error_estimate["N_reference"] == 50
    assert res.iterations == stage.plan(replace(ctx, scenario=replace(ctx.scenario, optimizer=replace(
        ctx.scenario.optimizer, grid_check=False))), start)[0].iterations  # the cold N plan's


def test_the_half_plan_of_a_graded_stage_merges_pairs_of_its_intervals(monkeypatch):
    """A graded stage's N/2 plan (grid_reference = "half") is on the grid whose nodes are every other
    node of N's (each coarse interval two fine ones, the boundary between pieces kept), with the same
    pieces; a piece boundary that is not a node of N/2's grid is refused (exit 2) rather than moved."""
    from kamambare.errors import InputError
    from kamambare.gait.planner import stage_with_start
    from kamambare.optimise.time_grid import TimeGrid

    g = TimeGrid.parse([[0.6, 0.25], [0.4, 0.75]])
    base = ideal_scenario()
    sc = replace(base, optimizer=replace(base.optimizer, N_swing=None),
                 stages=tuple(replace(s, N=40, grid=g) if s.name == "II (l=2)" else s for s in base.stages))
    ctx, stage, start = stage_with_start(sc, "II (l=2)")
    planned = []
    real = type(stage).plan

    def spy(self, c, st):  # type: ignore[no-untyped-def]
        out = real(self, c, st)
        planned.append(out[0])
        return out

    monkeypatch.setattr(type(stage), "plan", spy)
    res, _ = stage.plan(ctx, start)  # N = 40
    check_grid(ctx, stage, start, res)  # the planner's check: N/2 = 20
    fine, coarse = planned
    assert (fine.N, coarse.N) == (40, 20) and coarse.grid == fine.grid == g
    np.testing.assert_allclose(coarse.times, fine.times[0::2], rtol=0, atol=1e-12)
    np.testing.assert_allclose(coarse.dts, fine.dts[0::2] + fine.dts[1::2], rtol=1e-14)
    assert res.grid_error_estimate["N_reference"] == 20
    assert res.energy_balance["stage"]["joule_J"] == pytest.approx(
        ctx.motor.R_a * sum(float((np.asarray(j.current) ** 2 * fine.dts).sum()) for j in fine.joints), rel=1e-12)
    # a boundary on N's grid but not on N/2's: refused by the check's plan, naming the key
    bad = TimeGrid.parse([[0.6, 0.275], [0.4, 0.725]])  # 11 of 40 intervals: no node of the 20-interval grid
    sc_bad = replace(sc, stages=tuple(replace(s, grid=bad) if s.name == "II (l=2)" else s for s in sc.stages))
    ctx_b, stage_b, start_b = stage_with_start(sc_bad, "II (l=2)")
    res_b, _ = stage_b.plan(ctx_b, start_b)
    with pytest.raises(InputError, match="not a node"):
        check_grid(ctx_b, stage_b, start_b, res_b)


def test_under_a_drive_every_stage_is_planned_half_first_and_the_fine_start_carries_omega():
    """planner._coarse_first: the ideal drive keeps the support stages N first (a swing half first);
    under the RS-540 / 70103 drive every stage is planned N/2 first, and fine_warm_start carries the
    N/2 plan's smoothing speed to the N plan's continuation (kamambare.gait.drive_solve)."""
    from kamambare.gait import planner
    from kamambare.gait.grid import fine_warm_start
    from kamambare.gait.planner import build_walk
    from kamambare.mechanics.drive import DriveParams
    from kamambare.optimise.stage_result import JointSeries

    sc = ideal_scenario()
    # (under "double", the drive's default, too: the N/2 plan starts the N plan, the N plan the 2N plan;
    # with the ideal drive "double" plans N first)
    for drive, reference, support_first, swing_first in (
            (DriveParams.ideal(), "half", False, True), (DriveParams(), "half", True, True),
            (DriveParams.ideal(), "double", False, False), (DriveParams(), "double", True, True)):
        s = replace(sc, drive=drive, optimizer=replace(sc.optimizer, grid_check=True, grid_reference=reference))
        ctx = _Ctx(s)
        stages = build_walk(s)
        kinds = {type(st).__name__: planner._coarse_first(ctx, st) for st in stages}
        assert kinds == {"SupportStage": support_first, "SwingStage": swing_first}, (reference, kinds)
    z = np.zeros(2)
    js = JointSeries(name="a", role="independent", I_max=1.0, theta_min=-1.0, theta_max=1.0, theta=np.zeros(3),
                     dtheta=np.zeros(3), ddtheta=z, u=np.array([1.0, 2.0]), tau_load=z, current=z, voltage=z)
    ref = StageResult(name="S", kind="swing", legs=(1,), grounded=(2, 3, 4), method="coupled-sqp", t_f=2.0, N=2,
                      converged=True)
    ref.joints = [js]
    assert fine_warm_start(ref, 0.5).drive_omega is None
    ref.energy_balance = {"drive_solve": {"continuation": [{}], "smoothing_speed_rad_s": 0.00625}}
    ws = fine_warm_start(ref, 0.5)
    assert ws.drive_omega == 0.00625
    np.testing.assert_allclose(ws.W["a"], [2.0, 2.0, 4.0, 4.0], rtol=0, atol=0)


def _fake_plan(N: int, joule_J: float, exact_J: float, smoothing: float) -> SimpleNamespace:
    """A planned stage as check_grid reads it: N, method, its moving motors' Joule loss and the drive
    solve's record (the exact switching model's loss of its motion, its smoothing error)."""
    return SimpleNamespace(N=N, name="I", method="coupled-sqp", fixed_point_joule_energy_J=None, converged=True,
                           notes=[], grid_error_estimate=None,
                           energy_balance={"stage": {"joule_J": joule_J},
                                           "drive_solve": {"continuation": [{}], "exact_model_joule_J": exact_J,
                                                           "smoothing_relative_error": smoothing}})


@pytest.mark.parametrize(("exact_coarse", "converged"), [(10.12, False), (10.06, True)])
def test_under_a_drive_the_exact_models_change_alone_can_refuse_a_stage(exact_coarse, converged) -> None:
    """check_grid under a drive: the reported (smooth) loss moves 0.5 % from N/2 to N, within the 1 %;
    the exact switching model's loss of the same motions moves 1.2 % (refused: not converged, and the
    note names the exact model's figure as the one over) or 0.6 % (accepted).  Without the exact
    model's test the first case passes as converged."""
    ctx = SimpleNamespace(scenario=SimpleNamespace(optimizer=SimpleNamespace(grid_reference="half",
                                                                              grid_tolerance=0.01)))
    res = _fake_plan(200, 10.0, 10.0, 0.0)
    coarse = _fake_plan(100, 10.05, exact_coarse, 0.0)
    check_grid(ctx, None, None, res, other=coarse)
    g = res.grid_error_estimate
    assert g["relative_change"] == pytest.approx(0.005) and g["N_reference"] == 100
    assert g["exact_model"]["relative_change"] == pytest.approx(exact_coarse / 10.0 - 1.0)
    assert g["within_tolerance"] is converged and res.converged is converged
    if not converged:
        (note,) = res.notes
        assert "the exact switching model's loss moves 1.2 %" in note and "(the reported one 0.5 %)" in note


@pytest.mark.parametrize(("grid", "first"), [
    (None, True),  # uniform: N/2 = 100 is a grid of the stage
    ([[0.9, 0.5], [0.1, 0.5]], True),  # 100 of 200 intervals: a node of N/2's grid too
    ([[0.9, 0.335], [0.1, 0.665]], False),  # 67 of 200: a node of N's and 2N's grids, not of N/2's
])
def test_under_the_drive_with_the_2N_check_the_half_plan_comes_first_only_where_it_fits(grid, first) -> None:
    """planner._coarse_first under the packaged default (a drive, grid_reference = "double"): the N/2
    plan starts the N plan where N/2 is a grid of the stage; the scenario checks a graded grid at N
    and 2N only, so one whose boundary is no node of N/2's grid plans N first (else the N/2 plan would
    fail to build after parsing accepted the scenario)."""
    from kamambare.gait import planner
    from kamambare.gait.scenario import default_scenario
    from kamambare.optimise.time_grid import TimeGrid

    sc = default_scenario()
    assert sc.optimizer.grid_reference == "double" and sc.optimizer.grid_check
    stage = next(s for s in planner.build_walk(sc) if s.spec.name == "II (l=2)")
    spec = replace(stage.spec, N=200, grid=None if grid is None else TimeGrid.parse(grid))
    assert planner._coarse_first(SimpleNamespace(scenario=sc), replace(stage, spec=spec)) is first
