"""Is a stage's reported energy converged in the time grid?  A second plan at 2N decides.

The stage is planned again from the same start with N doubled (same t_f rule, same drive); the
estimate of the grid error of the Joule loss at N is the relative change

    e_grid = |E_J(2N) − E_J(N)| / E_J(2N)

(for a first-order convergent quadrature the error at N is about e_grid itself, and the error at
2N about half of it).  ``res.grid_error_estimate`` records N, both energies and e_grid; where
e_grid exceeds the scenario's ``[optimizer] grid_tolerance`` the stage is not called converged
(the planner then exits 4 and says so).  Off by default (``grid_check = false``): the second
plan costs ≥ 4× the first with today's dense solvers.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from ..optimise.stage_result import StageResult


def joule(res: StageResult) -> float:
    """The stage's Joule loss of its moving motors [J] (Σ R_a i² Δt)."""
    e = (res.energy_balance or {}).get("stage", {})
    return float(e.get("joule_J", 0.0))


def check_grid(ctx: Any, stage: Any, start: Any, res: StageResult) -> StageResult:
    """Plan ``stage`` again at 2N from ``start`` and fill ``res.grid_error_estimate``."""
    opt = ctx.scenario.optimizer
    fine_ctx = replace(ctx, scenario=replace(ctx.scenario, optimizer=replace(opt, N=2 * res.N)))
    fine, _ = stage.plan(fine_ctx, start)
    e_n, e_2n = joule(res), joule(fine)
    rel = abs(e_2n - e_n) / max(abs(e_2n), 1e-300)
    ok = rel <= opt.grid_tolerance
    res.grid_error_estimate = {"N": res.N, "joule_J": e_n, "N_fine": fine.N, "joule_fine_J": e_2n,
                               "relative_change": rel, "tolerance": opt.grid_tolerance, "within_tolerance": ok}
    if not ok:
        res.converged = False
        res.notes.append(f"grid: the Joule loss moves {100 * rel:.3g} % from N = {res.N} to {fine.N} "
                         f"(> grid_tolerance {100 * opt.grid_tolerance:.3g} %): not converged in the grid")
    return res
