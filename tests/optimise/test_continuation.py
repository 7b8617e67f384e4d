"""The grid continuation of the banded SQP at large N (kamambare/optimise/continuation.py) against the
cold start's optimum, and its pieces: the coarse problem and the prolonged start."""

from __future__ import annotations

import re
from dataclasses import replace

import numpy as np
import pytest
from optimiser_swing import swing_problem

from kamambare.mechanics.loads import SwingLoad
from kamambare.optimise import continuation as cont
from kamambare.optimise.banded import build_banded_stage
from kamambare.optimise.banded_sqp import BandedSQP, solve_coupled_banded
from kamambare.optimise.time_grid import TimeGrid


class _Path:
    """A path constraint of the protocol's shape (only ``lower`` matters to the coarse problem)."""

    name, columns = "test", (0,)

    def __init__(self, lower: np.ndarray) -> None:
        self.lower = lower


def test_the_coarse_problem_is_the_stage_at_every_cth_node():
    p = replace(swing_problem(J_m=5e-6, N=1000), path_constraints=(_Path(np.arange(1000.0)),))
    c, pc = cont.coarsening(p)
    assert (c, pc.N) == (10, 100)
    assert pc.joints[1].via_points == ((50, p.joints[1].via_points[0][1]),)  # sample 500 of 1000 is 50 of 100
    assert [js.theta_target for js in pc.joints] == [js.theta_target for js in p.joints]
    # coarse sample j (1-based) is fine sample 10 j: lower[9], lower[19], ...
    np.testing.assert_array_equal(pc.path_constraints[0].lower, np.arange(9.0, 1000.0, 10.0))
    assert p.path_constraints[0].lower.size == 1000  # (the fine problem's own untouched)
    assert pc.t_f == p.t_f and pc.total_current_cap == p.total_current_cap and pc.V_max == p.V_max
    # a via-point off the coarse nodes, an N no factor divides: no coarse problem
    off = replace(p, joints=(p.joints[0], replace(p.joints[1], via_points=((503, 0.9),)), p.joints[2]))
    assert cont.coarse_problem(off, 10) is None
    assert cont.coarse_problem(off, 8) is None
    assert cont.coarsening(replace(p, N=1003, path_constraints=(),
                                   joints=(p.joints[0], replace(p.joints[1], via_points=()), p.joints[2]))) is None
    # a graded grid: its pieces' boundaries must be coarse nodes
    graded = replace(p, grid=TimeGrid(((0.85, 0.5), (0.15, 0.5))), path_constraints=())
    gc = cont.coarse_problem(graded, 10)
    assert gc is not None and gc.grid == graded.grid
    np.testing.assert_allclose(graded.times[10::10], gc.times[1:], rtol=0, atol=1e-12)
    assert cont.coarse_problem(replace(graded, grid=TimeGrid(((0.5, 0.505), (0.5, 0.495)))), 10) is None


@pytest.mark.parametrize("grid", [TimeGrid(), TimeGrid(((0.85, 0.5), (0.15, 0.5)))])
def test_the_prolonged_start_is_the_coarse_trajectory_and_meets_the_fine_equalities(grid):
    """W held over each coarse interval: the fine ZOH passes through the coarse states at the coarse
    nodes (so the terminal rest and the via-points hold on the fine grid, as the SQP's steps require)."""
    p = replace(swing_problem(J_m=5e-6, N=1000), grid=grid)
    c, pc = cont.coarsening(p)
    coarse = solve_coupled_banded(pc, SwingLoad(2))
    assert coarse.converged
    W = cont.prolong(coarse.w, c)
    assert W.shape == (p.N, 3)
    st = build_banded_stage(p)
    th, dth, _ = st.trajectory(W)
    np.testing.assert_allclose(th[::c], coarse.theta, rtol=0, atol=1e-12)
    np.testing.assert_allclose(dth[::c], coarse.dtheta, rtol=0, atol=1e-11)
    for b, qp in enumerate(st.qps):  # every fine equality (ZOH, terminal rest, via-point) to round-off
        z = np.empty(3 * p.N)
        z[0::3], z[1::3], z[2::3] = W[:, b], th[1:, b], dth[1:, b]
        assert np.abs(qp.A @ z - qp.b).max() <= 1e-11


@pytest.mark.parametrize("N", [1000, 2000])
def test_the_continued_swing_has_the_cold_starts_optimum(N, monkeypatch):
    """The swing (J_m = 5e-6) by the continuation (from N / 10) and from the T = 0 QPs: the same
    Joule loss to 1e-9 relative (measured ≤ 1e-13), both certified by the SQP's KKT test; the
    continuation is what ran (its note, one or two fine steps, fewer PIQP solves)."""
    p, load = swing_problem(J_m=5e-6, N=N), SwingLoad(2)
    fast = solve_coupled_banded(p, load)
    monkeypatch.setattr(cont, "CONTINUATION", False)
    cold = solve_coupled_banded(p, load)
    for s in (fast, cold):
        assert s.converged and "first-order KKT error" in s.notes[0]
    assert abs(fast.energy.joule_J / cold.energy.joule_J - 1) <= 1e-9
    assert np.abs(fast.w - cold.w).max() <= 1e-5
    info = fast.fixed_point_info["continuation"]
    assert info["N_coarse"] == N // 10 and info["converged"]
    assert any(n.startswith(f"grid continuation: started from the stage solved at N = {N // 10}") for n in fast.notes)
    assert fast.iterations <= 2 < cold.iterations
    st_f, st_c = fast.fixed_point_info["sqp_stats"], cold.fixed_point_info["sqp_stats"]
    assert st_f["piqp_relaxed_solves"] + st_f["piqp_solves"] < st_c["piqp_relaxed_solves"] + st_c["piqp_solves"]


def test_a_continuation_that_fails_falls_back_to_the_cold_start(monkeypatch):
    """Where the coarse stage does not solve (here: a current bound no motion meets), the fine SQP
    runs from the cold start as without continuation, and says so."""
    p, load = swing_problem(J_m=5e-6, N=1000), SwingLoad(2)
    real = cont.coarsening

    def infeasible(problem):  # type: ignore[no-untyped-def]
        c, pc = real(problem)
        return c, replace(pc, joints=tuple(replace(js, I_max=1e-4) for js in pc.joints))

    monkeypatch.setattr(cont, "coarsening", infeasible)
    sol = solve_coupled_banded(p, load)
    assert sol.converged
    assert any(re.match(r"grid continuation from N = 100 did not converge at N = 100 .*: from the cold start", n)
               for n in sol.notes)
    assert "continuation" not in sol.fixed_point_info
    monkeypatch.setattr(cont, "CONTINUATION", False)
    assert sol.energy.joule_J == solve_coupled_banded(p, load).energy.joule_J


@pytest.mark.parametrize("error", [np.linalg.LinAlgError("singular matrix"), ValueError("array must not contain infs"),
                                   FloatingPointError("overflow encountered")])
def test_a_coarse_solve_that_fails_numerically_falls_back_to_the_cold_start(monkeypatch, error):
    """A numerical failure of the coarse solve (LinAlgError, ValueError, FloatingPointError: not only
    the project's own errors) ends the continuation: the fine SQP runs from the cold start, the note
    names the error; an interrupt (KeyboardInterrupt) or an internal error (RuntimeError) is not
    caught.  Fails if only KamambareError is caught (the error then ends the solve)."""
    from kamambare.optimise import banded_sqp

    p, load = swing_problem(J_m=5e-6, N=1000), SwingLoad(2)
    real = banded_sqp.solve_coupled_banded
    raised = {"error": error}

    def coarse_fails(problem, *a, **kw):  # type: ignore[no-untyped-def]
        if problem.N < p.N:
            raise raised["error"]
        return real(problem, *a, **kw)

    monkeypatch.setattr(banded_sqp, "solve_coupled_banded", coarse_fails)
    sol = real(p, load)
    assert sol.converged and "continuation" not in sol.fixed_point_info
    name = type(error).__name__
    assert any(re.match(rf"grid continuation from N = 100 did not converge at N = 100 \({name}: .*\): from the cold start", n)
               for n in sol.notes), sol.notes
    for other in (KeyboardInterrupt(), RuntimeError("internal error: a test")):
        raised["error"] = other
        with pytest.raises(type(other)):
            real(p, load)


def test_the_planners_swing_at_N_1000_is_continued_to_the_same_optimum(monkeypatch):
    """Swing II (l=2) as the planner poses it (the ideal cycle at [optimizer] N = 1000: the
    clearance's path rows, the leg's current cap) by solve_stage ("auto": §6.4's check fails, the
    SQP from the T = 0 start, continued): the same energy as without continuation to 1e-9 (measured
    5e-15), the note that it was continued."""
    import sys

    from ideal_drive import ideal_drive_text

    import kamambare.gait.stage as stage_mod
    from kamambare.gait import plan_cycle
    from kamambare.gait.scenario import parse_scenario
    from kamambare.optimise.method import solve_stage

    class Captured(BaseException):  # (not an Exception: the planner reports those per stage)
        pass

    got = {}
    real = stage_mod.solve_stage

    def grab(problem, load, **kw):  # type: ignore[no-untyped-def]
        if problem.name == "II (l=2)":
            got["args"] = (problem, load, kw)
            raise Captured
        return real(problem, load, **kw)

    text = re.sub(r"(?m)^N = \d+", "N = 1000", ideal_drive_text(), count=1)
    text = re.sub(r"(?m)^grid_check = .*$", "grid_check = false", text)
    monkeypatch.setattr(stage_mod, "solve_stage", grab)
    with pytest.raises(Captured):
        plan_cycle(parse_scenario(text), jobs=1)
    monkeypatch.setattr(stage_mod, "solve_stage", real)
    assert "ideal_drive" in sys.modules
    problem, load, kw = got["args"]
    assert problem.N == 1000 and problem.path_constraints and problem.total_current_cap is not None
    fast = solve_stage(problem, load, **kw)
    monkeypatch.setattr(cont, "CONTINUATION", False)
    cold = solve_stage(problem, load, **kw)
    assert fast.method == cold.method == "coupled-sqp" and fast.converged and cold.converged
    assert abs(fast.energy.joule_J / cold.energy.joule_J - 1) <= 1e-9
    assert any(n.startswith("grid continuation: started from the stage solved at N = 100") for n in fast.notes)
    assert not any(n.startswith("grid continuation") for n in cold.notes)


@pytest.mark.parametrize("N", [300, 3000])
def test_the_rung_hint_finds_the_rung_of_the_search_from_zero(N):
    """BandedSQP.reduced_pd from a hint (the coarse grid's last rung) returns the rung the search
    from f = 0 finds on a first subproblem (the lowest whose Cholesky factor exists), for every hint
    of the ladder; at N = 3000 that rung is f = 1e8, at N = 300 a lower one."""
    from optimiser_swing import first_subproblem

    from kamambare.optimise.banded_sqp import LADDER, BandedSQP

    sqp, data, _ = first_subproblem(N=N, k=2)
    P = data[0]
    fresh = BandedSQP(sqp.p, sqp.load, sqp.stage)
    assert fresh.reduced_pd(P)
    rung, used = fresh._rho_last, fresh._rho_used
    found = set()
    for hint in LADDER:
        other = BandedSQP(sqp.p, sqp.load, sqp.stage)
        other.rung_hint = hint
        assert other.reduced_pd(P)
        assert (other._rho_last, other._rho_used) == (rung, used), hint
        assert other.rung_hint is None  # (used once: the next subproblem searches from the last rung)
        found.add(other._rho_last)
    assert found == {rung} and (rung == 1e8) == (N == 3000)


def test_the_continuation_applies_where_the_sqps_large_n_rules_do(monkeypatch):
    """banded_sqp.continuation_applies is the SQP's own test (large_n_rules_apply: N ≥ LDL_WITHOUT_G_MIN_N, an exact
    Hessian, the step rules' stop), not a copy of it: moving LDL_WITHOUT_G_MIN_N moves both."""
    from kamambare.optimise import banded_sqp

    load = SwingLoad(2)
    p = swing_problem(J_m=5e-6, N=500)
    assert load.exact_hessian is True
    assert not banded_sqp.continuation_applies(p, load, None) and not banded_sqp.large_n_rules_apply(p.N, load, None)
    monkeypatch.setattr(banded_sqp, "LDL_WITHOUT_G_MIN_N", 500)
    assert banded_sqp.continuation_applies(p, load, None) and banded_sqp.large_n_rules_apply(p.N, load, None)
    assert not banded_sqp.continuation_applies(p, load, (3, 1e-6))
    monkeypatch.setattr(cont, "CONTINUATION", False)
    assert not banded_sqp.continuation_applies(p, load, None)


def test_the_prolonged_active_set_holds_a_bound_where_both_ends_of_its_coarse_interval_do():
    """prolong_active against a loop over the fine samples: fine sample s (0-based) lies in coarse
    interval s // c, between coarse samples s // c − 1 (the start for the first) and s // c; it holds
    a bound where both do on the same side, the coarse sample itself where s = c (s // c + 1) − 1;
    G's per-sample blocks (current, voltage rows: row k N + j) alike."""
    rng = np.random.default_rng(3)
    Nc, n, c, k = 7, 2, 4, 2 * 2
    ax_c = rng.integers(-1, 2, size=3 * n * Nc).astype(np.int8)
    ag_c = np.concatenate([rng.integers(-1, 2, size=k * Nc), [1, -1, 1]]).astype(np.int8)  # (+ 3 path rows)
    ag, ax = cont.prolong_active((ag_c, ax_c), Nc, n, c, k)
    N = c * Nc
    assert ax.shape == (3 * n * N,) and ag.shape == (k * N,)

    def expect(coarse):  # type: ignore[no-untyped-def]  # coarse(j, m) → the fine (s, m)
        out = {}
        for s in range(N):
            j = s // c
            for m in range(coarse.shape[1]):
                here, before = coarse[j, m], (coarse[j - 1, m] if j else 0)
                out[s, m] = here if (s == c * (j + 1) - 1 or here == before) else 0
        return np.array([[out[s, m] for m in range(coarse.shape[1])] for s in range(N)])

    np.testing.assert_array_equal(ax.reshape(N, 3 * n), expect(ax_c.reshape(Nc, 3 * n)))
    np.testing.assert_array_equal(ag.reshape(k, N).T, expect(ag_c[:k * Nc].reshape(k, Nc).T))
    assert ax.reshape(N, 3 * n)[c - 1::c].tolist() == ax_c.reshape(Nc, 3 * n).tolist()  # (the coarse nodes)


def test_the_fine_step_from_the_prolonged_active_set_is_the_subproblems_solution(monkeypatch):
    """The swing (J_m = 5e-6) at N = 5000 continued from N = 500: the fine grid's first subproblem
    solved from the coarse solution's active set prolonged (repairs_from: KKT repairs until exact, no
    PIQP at N = 5000) gives the optimum of the same continuation with the hint off (PIQP on that
    subproblem, HINT_REPAIRS = 0) to 1e-9 in energy (measured 7e-14); the step the hook returns is the
    KKT point the SQP's own kkt (its refinement, LDL_REFINE_STEPS) gives on that set, to the bit (not
    the provisional repairs' once-refined solve)."""
    p, load = swing_problem(J_m=5e-6, N=5000), SwingLoad(2)
    real = cont.repairs_from
    checked = []

    def checking(active, steps=cont.HINT_REPAIRS):  # type: ignore[no-untyped-def]
        hook = real(active, steps)

        def wrapped(sqp, data):  # type: ignore[no-untyped-def]
            found = hook(sqp, data)
            if found is not None:
                again = sqp.kkt(data, found[0], repair=True)
                assert again is not None and again[3] is None
                for a, b in zip(found[1][:3], again[:3]):
                    np.testing.assert_array_equal(a, b)
                checked.append(sqp.N)
            return found

        wrapped.record = hook.record  # type: ignore[attr-defined]
        return wrapped

    monkeypatch.setattr(cont, "repairs_from", checking)
    budget = cont.HINT_REPAIRS
    fast = solve_coupled_banded(p, load)
    monkeypatch.setattr(cont, "HINT_REPAIRS", 0)
    ref = solve_coupled_banded(p, load)
    assert fast.converged and ref.converged
    hint = fast.fixed_point_info["continuation"]["hint"]
    assert hint["outcome"] == "exact" and 0 < hint["repairs"] <= budget and checked == [5000]
    st_f, st_r = fast.fixed_point_info["sqp_stats"], ref.fixed_point_info["sqp_stats"]
    assert st_f["piqp_relaxed_solves"] + st_f["piqp_solves"] == 0 < st_r["piqp_relaxed_solves"] + st_r["piqp_solves"]
    assert "hint" not in ref.fixed_point_info["continuation"]
    assert abs(fast.energy.joule_J / ref.energy.joule_J - 1) <= 1e-9
    assert np.abs(fast.w - ref.w).max() <= 1e-6


def test_a_far_prolonged_active_set_goes_to_piqp_at_once(monkeypatch):
    """At N = 2000 from 200 the first repair of the prolonged set changes 714 rows (G's and every bound's,
    counted together) against nN = 6000, the number of θ bounds (> HINT_FAR of it):
    the hook gives up after that one repair and the subproblem is PIQP's as with the hint off — the
    same relaxed PIQP solves, and the same point: the Joule loss to 1e-12 relative and θ to 1e-10 rad.
    W only to 1e-7 A: the final exact KKT solves of the two routes may take different active sets that
    both pass the KKT-point test (rows and multipliers' signs to 1e-9, ``banded.KKT_POINT_TOL``) — on an
    AMD EPYC's OpenBLAS, 824 of the 6000 entries differ, by ≤ 2.6e-8 A, θ by 6e-12 rad, the loss by
    5e-15 (an Intel machine's ran both to the same set, W to 1e-12)."""
    p, load = swing_problem(J_m=5e-6, N=2000), SwingLoad(2)
    fast = solve_coupled_banded(p, load)
    hint = fast.fixed_point_info["continuation"]["hint"]
    assert hint["outcome"] == "far" and hint["repairs"] == 1 and hint["changes"][0] > cont.HINT_FAR * 3 * p.N
    monkeypatch.setattr(cont, "HINT_REPAIRS", 0)
    ref = solve_coupled_banded(p, load)
    assert fast.converged and ref.converged
    assert fast.fixed_point_info["sqp_stats"]["piqp_relaxed_solves"] == ref.fixed_point_info["sqp_stats"]["piqp_relaxed_solves"]
    assert abs(fast.energy.joule_J - ref.energy.joule_J) <= 1e-12 * ref.energy.joule_J
    assert np.abs(np.asarray(fast.theta) - np.asarray(ref.theta)).max() <= 1e-10
    assert np.abs(fast.w - ref.w).max() <= 1e-7


class _StandInSQP:
    """A stand-in for BandedSQP's kkt: the set (a counter in its masks) is exact once it has been
    repaired ``exact_after`` times; each repair changes one bound (never far, never a cycle)."""

    def __init__(self, exact_after: int) -> None:
        self.exact_after, self.solved, self.refinements = exact_after, [], []
        self.n, self.N = 3, 100
        self.ldl_refine_steps, self._refine_backward = 3, False

    kkt_provisional = BandedSQP.kkt_provisional  # (BandedSQP's own, on this stand-in's kkt)

    def kkt(self, data, act, repair=False, **refinement):  # type: ignore[no-untyped-def]
        k = int(act[1][0])
        self.solved.append(k)
        self.refinements.append(refinement)
        if k >= self.exact_after:
            return "d", "mg", "mx", None
        ax = act[1].copy()
        ax[0] = k + 1
        return "d", "mg", "mx", (act[0], ax)


@pytest.mark.parametrize("steps", [1, 4])
def test_the_repairs_solve_the_set_of_the_last_allowed_repair(steps):
    """``steps`` repairs allowed: the start set and every repaired set are solved, the last one too
    (a set exact after exactly ``steps`` repairs is found, not sent to PIQP); one more: the budget."""
    data = (None, None, None, np.zeros((4, 1)))
    start = (np.zeros(4, np.int8), np.zeros(3 * 100, np.int8))
    sqp = _StandInSQP(steps)
    hook = cont.repairs_from(start, steps=steps)
    act, out = hook(sqp, data)
    assert hook.record["outcome"] == "exact" and hook.record["repairs"] == steps and int(act[1][0]) == steps
    assert out[3] is None and sorted(set(sqp.solved)) == list(range(steps + 1))
    # (the provisional solves refined HINT_REFINE_STEPS without the backward stop, passed to kkt; the set
    # that passes solved again with the SQP's own refinement; the SQP's attributes untouched)
    fewer = {"refine_steps": cont.HINT_REFINE_STEPS, "refine_backward": False}
    assert sqp.refinements == [fewer] * (steps + 1) + [{}] and sqp.ldl_refine_steps == 3
    sqp = _StandInSQP(steps + 1)
    hook = cont.repairs_from(start, steps=steps)
    assert hook(sqp, data) is None
    assert hook.record["outcome"] == "budget" and hook.record["repairs"] == steps
    assert max(sqp.solved) == steps


def test_a_coarse_active_set_that_does_not_fit_the_fine_layout_turns_the_hint_off():
    """The prolongation reads G's rows a sample from the fine SQP itself (prolonged_repairs: its G_shape);
    a coarse active set that does not fit it (here cut short) turns the hint off with a note — the first
    subproblem PIQP's, the optimum the hint-off one's — instead of raising out of the continuation (seen
    failing: prolong_active's ValueError, outside COARSE_FAILURES' guard); one that fits gives the fine
    SQP's own layout's prolongation (2n + 2ⁿ rows a sample with the cap)."""
    p, load = swing_problem(J_m=5e-6, N=1000), SwingLoad(2)
    stage = build_banded_stage(p)
    calls = []

    def cut(problem, load, continuation=False, **kw):  # type: ignore[no-untyped-def]
        sol = solve_coupled_banded(problem, load, continuation=continuation, **kw)
        if continuation:  # (the coarse solve: its G's mask cut to half its rows)
            ag, ax = sol.fixed_point_info["active_set"]
            sol.fixed_point_info["active_set"] = (ag[:len(ag) // 2], ax)
        else:
            calls.append(kw.get("first_active"))
        return sol

    fine, info = cont.solve_continued(p, load, stage, cut)
    assert fine is not None and fine.converged and calls[0] is not None
    assert info["hint"]["outcome"] == "layout" and info["hint"]["repairs"] == 0
    assert any("coarse active set not used" in note for note in fine.notes)
    ref, _ = cont.solve_continued(p, load, stage, lambda *a, first_active=None, **kw: solve_coupled_banded(*a, **kw))
    assert ref is not None and np.array_equal(fine.w, ref.w)

    class Fine:  # (the layout the hook reads: the fine SQP's n, N and G_shape)
        n, N = 3, 40

        def __init__(self, rows_a_sample: int) -> None:
            self.G_shape = (rows_a_sample * self.N, 9 * self.N)

        def kkt(self, data, act, repair=False, **refinement):  # type: ignore[no-untyped-def]
            self.act = act
            return None

    rng = np.random.default_rng(5)
    k = 2 * 3 + 2 ** 3
    active = (rng.integers(-1, 2, k * 10).astype(np.int8), rng.integers(-1, 2, 9 * 10).astype(np.int8))
    sqp = Fine(k)
    sqp.ldl_refine_steps, sqp._refine_backward = 1, False
    hook = cont.prolonged_repairs(active, 10, 4)
    assert hook(sqp, (None, None, None, np.zeros((k * 40, 1)))) is None and hook.record["outcome"] == "singular"
    expect = cont.prolong_active(active, 10, 3, 4, k)
    np.testing.assert_array_equal(sqp.act[0], expect[0])
    np.testing.assert_array_equal(sqp.act[1], expect[1])
    hook = cont.prolonged_repairs(active, 10, 4)
    assert hook(Fine(k + 1), None) is None and hook.record["outcome"] == "layout"
