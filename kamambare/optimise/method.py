"""The planner's entry to the optimiser: one stage by "fixed-point", "coupled" or "auto"
(§6.4's precondition, then the thesis's loop; the coupled SQP when the map does not
contract or the loop does not converge), and how an unsolved stage is reported.

The t_f rule for the limits the optimiser cannot see is :mod:`kamambare.optimise.tf_rule`.
"""

from __future__ import annotations

import time
from typing import Literal

import numpy as np

from ..errors import InputError, LimitsError, NotConvergedError
from ..mechanics.loads import StageLoad
from .certificate import StartCheck
from .coupled import solve_coupled
from .fixed_point import build, solve_fixed_point, start_check
from .qp import StageProblem
from .solution import StageSolution

Method = Literal["auto", "fixed-point", "coupled"]


def _cap_breach(problem: StageProblem, fp: StageSolution) -> str | None:
    """How a fixed point breaks the stage's total-current cap (the per-joint QPs cannot
    see it), or None."""
    cap = problem.total_current_cap
    if cap is None:
        return None
    peak = float(np.abs(fp.current).sum(axis=1).max())
    return None if peak <= cap + 1e-9 else f"its total current peaks at {peak:.4g} A over the cap {cap:.4g} A"


def _path_breach(problem: StageProblem, fp: StageSolution) -> str | None:
    """How a fixed point breaks the stage's path constraints (the clearance; the per-joint QPs
    cannot see them), or None."""
    from .path_constraint import PathRows

    rows = PathRows(problem.path_constraints, problem.N, len(problem.joints), problem.name)
    if not rows:
        return None
    worst = float(rows.slack(rows.evaluate(fp.theta[1:])).min())
    return None if worst >= -1e-9 else f"it breaks its clearance by {-worst:.4g} m"


def feasible_start(problem: StageProblem, built, W0: np.ndarray) -> np.ndarray | None:  # type: ignore[no-untyped-def]
    """W0 (N, n) [A] moved to the nearest point that meets each joint's linear constraints (the ends,
    via-points and window: min Σ (w − w0)², the joint's own QP with c = −w0), or None when a QP finds
    none.  (The current and voltage bounds of that QP are the true ones shifted by w0 + c(τ); they
    are the coupled problem's nonlinear rows, which the SQP meets itself.)  A start that misses the
    ends makes the banded SQP's first line search fail (the grid check's averaged start misses them
    by up to 0.01 rad), so the warm start is given to it this way."""
    qps = built.qps if hasattr(built, "qps") else built[1]
    tau = -problem.motor.K_m * W0 / problem.r  # c = r τ / K_m = −w0
    try:
        return np.column_stack([qp.solve(tau[:, b]).w for b, qp in enumerate(qps)])
    except LimitsError:
        return None


def solve_stage(problem: StageProblem, load: StageLoad, method: Method = "auto", xi: float = 1e-7,
                max_iterations: int = 100, certify: bool = True, compare: bool = False,
                certificate_samples: int = 0, coupled_max_iterations: int | None = None,
                formulation: str = "banded", W0: np.ndarray | None = None) -> StageSolution:
    """Plan one stage by ``method``:

    * "fixed-point": the thesis's loop alone; NotConvergedError when it does not
      converge, LimitsError when its plan breaks the total-current cap.
    * "coupled": the safeguarded SQP, from the QPs at T⁰ = 0.
    * "auto": §6.4's precondition first, ρ(𝔍_f(T⁰)) < 1.  When it holds the loop
      runs; when the loop converges and meets the cap its solution is the plan, and
      with ``compare`` the SQP also runs from it, its energy reported beside
      (``coupled_energy`` and a note; it can only be lower).  Otherwise the SQP is the
      plan: from the loop's last iterate when the loop ran, else (or when that run
      fails) from the QPs at T⁰; the loop's outcome, or the failed precondition, is
      reported on it.

    A stage no method solves raises LimitsError naming the binding limit, or
    NotConvergedError.  ``max_iterations`` caps the fixed point's loop,
    ``coupled_max_iterations`` the SQP's steps (None: :func:`solve_coupled`'s default).
    ``formulation``: "banded" (states as variables, linear in N, the default) or "dense"
    (the condensed reference; same optima, see :data:`kamambare.optimise.fixed_point.FORMULATIONS`).
    ``W0``: a warm start (N, n) [A] (w = u / K_m per interval) for the coupled SQP where it would
    start from the QPs at T⁰ ("coupled"; "auto" when the fixed point was not run or failed): the
    SQP runs from W0 first, and from where it started before when that run does not converge.
    §6.4's check and the fixed point run as without it: they decide which method plans the stage
    (the grid check's N/2 plan, :mod:`kamambare.gait.grid`, starts from the N plan this way).
    """
    sqp = {} if coupled_max_iterations is None else {"max_iterations": int(coupled_max_iterations)}
    if method not in ("auto", "fixed-point", "coupled"):
        raise InputError(f"unknown method {method!r}", stage=problem.name)
    t0 = time.perf_counter()
    built = build(problem, formulation)  # once: the check, the loop and the SQP share the QPs
    mats = built if formulation == "banded" else built[0]
    if W0 is not None:
        W0 = np.asarray(W0, float)
        if W0.shape != (problem.N, len(problem.joints)) or not np.all(np.isfinite(W0)):
            raise InputError(f"the warm start W0 has shape {W0.shape} (or is not finite); the stage needs "
                             f"({problem.N}, {len(problem.joints)})", stage=problem.name)
    if method == "coupled" and W0 is not None:
        W0 = feasible_start(problem, built, W0)
    if method == "coupled":
        co = solve_coupled(problem, load, W0=W0, mats=mats, **sqp)
        if W0 is not None and not co.converged:
            co = solve_coupled(problem, load, mats=mats, **sqp)
        if not co.converged:
            raise_unsolved(problem, co)
        co.t_proc_s = time.perf_counter() - t0
        return co
    check = start_check(problem, load, built) if method == "auto" else None
    fp: StageSolution | None = None
    fp_error: LimitsError | None = None
    if check is None or check.contracting:
        try:
            fp = solve_fixed_point(problem, load, xi=xi, max_iterations=max_iterations, certify=certify,
                                   certificate_samples=certificate_samples, built=built)
        except LimitsError as e:  # a QP met a T^k it cannot serve: the iteration failed
            if method == "fixed-point":
                raise
            fp_error = e
    breach = (_cap_breach(problem, fp) or _path_breach(problem, fp)) if fp is not None and fp.converged else None
    if method == "fixed-point":
        assert fp is not None
        if not fp.converged:
            raise NotConvergedError(
                f"fixed point did not converge ({fp.fixed_point_info.get('reason')}) after {fp.iterations} "
                f"iterations; last residual {fp.residual_history[-1]:.3g} N m > ξ = {xi:g}; "
                f"α = {fp.lipschitz_bound:.3g}, ρ = {fp.spectral_radius:.3g}",
                stage=problem.name, method="fixed-point")
        if breach is not None:
            raise LimitsError(f"the fixed point breaks a limit the per-joint QPs cannot enforce: {breach} "
                              "(use the coupled method)", stage=problem.name,
                              joint=", ".join(problem.joint_names), limit="total current cap")
        return fp
    if fp is not None and fp.converged and breach is None:
        fp.fixed_point_energy = fp.energy
        if compare:
            co = solve_coupled(problem, load, W0=fp.w, mats=mats, **sqp)
            if co.converged:
                fp.coupled_energy = co.energy
                fp.notes.append(f"coupled SQP from the fixed point: {co.energy.joule_J:.6g} J against the fixed "
                                f"point's {fp.energy.joule_J:.6g} J "
                                f"({100 * (co.energy.joule_J / fp.energy.joule_J - 1):+.2f} %)")
            else:
                fp.notes.append("coupled SQP from the fixed point did not converge: " + co.notes[-1])
        fp.t_proc_s = time.perf_counter() - t0
        return fp
    if breach is not None:
        assert fp is not None
        fp.fixed_point_info["reason"] = "converged but " + breach
        fp.notes.append("fixed point converged, but " + breach)
    co = None
    if fp is not None and np.all(np.isfinite(fp.w)):
        co = solve_coupled(problem, load, W0=fp.w, mats=mats, **sqp)
    assert check is not None  # "auto" (the other methods returned above)
    if (co is None or not co.converged) and W0 is not None:
        W0 = feasible_start(problem, built, W0)  # (here: the check and the loop saw the QPs as without it)
        if W0 is not None:
            co = solve_coupled(problem, load, W0=W0, mats=mats, **sqp)
    if co is None or not co.converged:
        co = solve_coupled(problem, load, W0=check.W0, mats=mats, continuation=True, **sqp)  # (the T = 0 start)
    if not co.converged:
        if fp_error is not None:
            raise fp_error
        raise_unsolved(problem, co)
    if fp is not None:
        attach_fixed_point(co, fp)
    else:
        attach_start_check(co, check)
    co.t_proc_s = time.perf_counter() - t0
    return co


def raise_unsolved(problem: StageProblem, co: StageSolution) -> None:
    """Raise the error of a stage no method solved: LimitsError naming the binding limit
    when the SQP found one, else NotConvergedError."""
    binding = co.fixed_point_info.get("coupled_binding")
    if binding is not None:
        raise LimitsError(f"no motion meets the limits ({co.notes[-1]})", stage=problem.name,
                          joint=", ".join(problem.joint_names), limit=binding)
    raise NotConvergedError(
        "neither the fixed point nor the coupled SQP converged (" + co.notes[-1] + ")",
        stage=problem.name,
    )


def attach_start_check(co: StageSolution, check: StartCheck) -> None:
    """Report on the coupled solution that the fixed point was not run, and why (§6.4)."""
    co.lipschitz_bound = check.frobenius
    co.spectral_radius = check.spectral_radius
    co.fixed_point_info = {"converged": False, "iterations": 0, "residual_history": [],
                           "reason": "not run: " + check.describe()}
    co.notes.append("fixed point not run: " + check.describe())


def attach_fixed_point(co: StageSolution, fp: StageSolution) -> None:
    """Report the fixed point's run (energy, certificate, outcome) on the coupled solution."""
    co.fixed_point_energy = fp.energy
    co.lipschitz_bound = fp.lipschitz_bound
    co.spectral_radius = fp.spectral_radius
    co.lipschitz_sampled_max = fp.lipschitz_sampled_max
    co.observed_ratio = fp.observed_ratio
    co.fixed_point_info = {"converged": fp.converged, "iterations": fp.iterations,
                           "reason": fp.fixed_point_info.get("reason"),
                           "residual_history": fp.residual_history}
    if fp.converged:
        co.notes.append(f"fixed point converged in {fp.iterations} iterations; "
                        f"energies: fixed point {fp.energy.joule_J:.6g} J, coupled {co.energy.joule_J:.6g} J")
    else:
        co.notes.append(f"fixed point {fp.fixed_point_info.get('reason')} after {fp.iterations} iterations "
                        f"(α = {fp.lipschitz_bound:.3g}, ρ = {fp.spectral_radius:.3g})")
