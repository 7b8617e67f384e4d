"""A stage's PIQP solvers handed to the next stage of its structure (banded_sqp.PIQP_REUSE): the same
PIQP points, to the bit, as a solver set up afresh (the reference, PIQP_REUSE = False), the same
optimum, and a released solver taken by one stage only."""

from __future__ import annotations

import numpy as np
import pytest
from optimiser_swing import swing_problem

from kamambare.mechanics.loads import SwingLoad
from kamambare.optimise import banded, banded_sqp
from kamambare.optimise.banded import build_banded_stage
from kamambare.optimise.banded_sqp import BandedSQP, solve_coupled_banded


def _solve_recording(p, load, reuse: bool, monkeypatch):  # type: ignore[no-untyped-def]
    """solve_coupled_banded with PIQP_REUSE = reuse: (the solution, the PIQP points x of its solves)."""
    xs: list = []
    status = BandedSQP._piqp_status

    def recording(self, solver):  # type: ignore[no-untyped-def]
        out = status(self, solver)
        xs.append(solver.result.x.copy())
        return out

    monkeypatch.setattr(banded_sqp, "PIQP_REUSE", reuse)
    monkeypatch.setattr(BandedSQP, "_piqp_status", recording)
    sol = solve_coupled_banded(p, load)
    monkeypatch.setattr(BandedSQP, "_piqp_status", status)
    return sol, xs


def test_reused_piqp_solver_gives_the_fresh_solvers_points(monkeypatch):  # type: ignore[no-untyped-def]
    # (SMALL_N_FAR off: a solver that made a loose solve is not handed on — the test below)
    monkeypatch.setattr(banded_sqp, "SMALL_N_FAR", False)
    p, load = swing_problem(J_m=5e-6), SwingLoad(2)
    banded.clear_shared_stores()
    ref, xs_ref = _solve_recording(p, load, False, monkeypatch)  # (each stage sets up its own: the reference)
    assert ref.fixed_point_info["piqp_reused"] == 0 and len(xs_ref) >= 2
    _solve_recording(p, load, True, monkeypatch)  # (releases its solvers to the structure's store)
    got, xs = _solve_recording(p, load, True, monkeypatch)  # (takes them: updated, not set up)
    assert got.fixed_point_info["piqp_reused"] >= 1
    assert len(xs) == len(xs_ref)
    for a, b in zip(xs, xs_ref):
        assert np.array_equal(a, b)  # PIQP's own points, not only the polished steps
    assert np.array_equal(got.w, ref.w)
    assert got.energy.joule_J == ref.energy.joule_J
    banded.clear_shared_stores()


def test_released_piqp_solver_is_taken_once(monkeypatch):  # type: ignore[no-untyped-def]
    monkeypatch.setattr(banded_sqp, "PIQP_REUSE", True)
    monkeypatch.setattr(banded_sqp, "SMALL_N_FAR", False)
    banded.clear_shared_stores()
    p, load = swing_problem(J_m=5e-6), SwingLoad(2)
    solve_coupled_banded(p, load)  # (its solvers released into the store)
    stage = build_banded_stage(p)
    assert stage.store is not None
    a, b = BandedSQP(p, load, stage), BandedSQP(p, load, stage)
    pool, _ = a._piqp_pool()
    (pattern, solver), = pool["_piqp_relaxed"]
    assert a._take_piqp_spare("_piqp_relaxed", pattern) is solver
    assert b._take_piqp_spare("_piqp_relaxed", pattern) is None  # (not shared by two stages at once)
    assert a._take_piqp_spare("_piqp_relaxed", (pattern[0], pattern[1][:-1])) is None
    banded.clear_shared_stores()


def test_a_solver_that_made_a_loose_solve_is_not_handed_on(monkeypatch):  # type: ignore[no-untyped-def]
    """SMALL_N_FAR's solves at PIQP_EPS_FAR: the solver that made one is not released into the store (a
    later stage given it took other floats than a fresh solver's: the plan then depended on what the
    process had planned before — tests/optimise/test_small_n_far.py)."""
    monkeypatch.setattr(banded_sqp, "PIQP_REUSE", True)
    monkeypatch.setattr(banded_sqp, "SMALL_N_FAR", True)
    banded.clear_shared_stores()
    p, load = swing_problem(J_m=5e-6), SwingLoad(2)
    loose: list = []
    status = BandedSQP._piqp_status

    def recording(self, solver):  # type: ignore[no-untyped-def]
        if self._far_probe is not None:
            loose.append(solver)
        return status(self, solver)

    monkeypatch.setattr(BandedSQP, "_piqp_status", recording)
    solve_coupled_banded(p, load)
    assert loose  # (the bench swing's first subproblems are far steps)
    pool, _ = BandedSQP(p, load, build_banded_stage(p))._piqp_pool()
    kept = [solver for spares in pool.values() for _, solver in spares]
    assert not any(any(k is s for s in loose) for k in kept)
    banded.clear_shared_stores()


if __name__ == "__main__":  # pragma: no cover
    pytest.main([__file__])


def _rows_of(stage):  # type: ignore[no-untyped-def]
    return [(qp._A_coo, qp._A_shape, qp.b) for qp in stage.qps]


def test_kept_dynamics_rows_give_the_stages_own(monkeypatch):  # type: ignore[no-untyped-def]
    """banded.KEEP_DYNAMICS_ROWS: a stage's ZOH rows taken from its structure's store — the joint QPs'
    equalities and right sides the same arrays, to the bit, as rows built for it (KEEP_DYNAMICS_ROWS
    = False, the reference) — and a stage of another structure (another t_f: another ZOH step) not
    given them."""
    from dataclasses import replace

    banded.clear_shared_stores()
    p = swing_problem(J_m=5e-6)
    others = [replace(p, t_f=45.0), swing_problem(J_m=5e-6, N=80), p]
    monkeypatch.setattr(banded, "KEEP_DYNAMICS_ROWS", True)
    first = build_banded_stage(p)
    kept = [build_banded_stage(q) for q in others]
    monkeypatch.setattr(banded, "KEEP_DYNAMICS_ROWS", False)
    banded.clear_shared_stores()
    for st, q in zip(kept, others):
        ref = build_banded_stage(q)
        for (a, sa, ba), (r, sr, br) in zip(_rows_of(st), _rows_of(ref)):
            assert sa == sr and np.array_equal(ba, br)
            assert all(np.array_equal(x, y) for x, y in zip(a, r))
        T = np.zeros((q.N, len(q.joints)))
        for x, y in zip(st.solve_all(T), ref.solve_all(T)):
            assert np.array_equal(x.z, y.z)
    assert kept[-1].store["kept"]["dynamics_rows"] is first.store["kept"]["dynamics_rows"]  # (taken, not built)
    banded.clear_shared_stores()
