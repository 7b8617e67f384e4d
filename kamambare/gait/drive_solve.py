"""A stage solved with the drive model (:mod:`kamambare.mechanics.drive`).

The scenario's method first solves the stage with the ideal drive; from there the coupled SQP
solves it with the smooth drive model, by continuation in the smoothing speed ω: from
``drive.smoothing_start`` down by factors of 4 to ``drive.rest_speed``, each solve warm-started
from the previous one.  The last is the reported solution: its ``tau`` is the mechanical joint
torque, its currents the drive's.  ``sol.drive_info`` records the continuation and the exact
(switching) model's Joule loss for the same motion (``exact_model_joule_J``), so the smoothing's
effect on the reported figure is stated, not assumed.  The thesis's fixed point is not used with
a non-ideal drive (the drive's switching makes its map discontinuous).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Callable

import numpy as np

from .. import progress
from ..mechanics.drive import DriveParams, drive_torque, smooth_drive_load
from ..mechanics.loads import dependent_currents
from ..optimise.coupled import solve_coupled
from ..optimise.qp import StageProblem
from ..optimise.solution import StageSolution

Solve = Callable[[StageProblem, Any], StageSolution]

#: SQP iterations per continuation step (an intermediate step that runs out only warm-starts the
#: next; the last one must converge).
MAX_ITERATIONS = 300
#: ω is divided by this at each continuation step.
CONTINUATION_FACTOR = 4.0


def continuation_speeds(drive: DriveParams) -> list[float]:
    """ω_0 = smoothing_start, ω_(k+1) = ω_k / 4, ending exactly at rest_speed [rad/s]."""
    out = []
    w = drive.smoothing_start
    while w > drive.rest_speed * (1.0 + 1e-12):
        out.append(w)
        w /= CONTINUATION_FACTOR
    out.append(drive.rest_speed)
    return out


def solve_with_drive(problem: StageProblem, load: Any, drive: DriveParams, solve: Solve) -> StageSolution:
    """``solve(problem, load)`` (the ideal drive), then the continuation of the module text."""
    sol = solve(problem, load)
    if drive.torque_is_ideal:
        return sol
    ideal_joule = sol.energy.joule_J
    notes = list(sol.notes)
    W = sol.w
    steps = []
    speeds = continuation_speeds(drive)
    for omega in speeds:
        # the inner load's curvature when it has it (a swing); else the SQP's secant (a support stage)
        smooth = smooth_drive_load(load, drive, omega, drive.torque_scale_Nm,
                                   hessian="drive" if hasattr(load, "weighted_hessian") else "none")
        trial = solve_coupled(problem, smooth, W0=W, tol=drive.solver_tol, max_iterations=MAX_ITERATIONS)
        steps.append({"omega_rad_s": omega, "iterations": int(trial.iterations), "converged": bool(trial.converged),
                      "joule_J": float(trial.energy.joule_J)})
        progress.stage_event(problem.name, f"drive model at ω = {omega:.3g} rad/s: "
                                           f"{trial.iterations} SQP iterations, {trial.energy.joule_J:.6g} J")
        sol, W = trial, trial.w
    if not sol.converged:  # returned as not converged: the planner writes it and exits 4
        sol.notes.append(f"drive model: the coupled SQP did not converge at the rest speed {speeds[-1]:.3g} rad/s "
                         f"(last step {sol.residual_history[-1] if sol.residual_history else float('nan'):.3g})")
    tau = smooth.mechanical(sol.theta[1:], sol.dtheta[1:], sol.ddtheta)
    sol.tau = tau
    exact = (sol.u + problem.r * drive_torque(tau, sol.dtheta[1:], drive)[0]) / problem.motor.K_m
    joule_exact = float(problem.motor.R_a * (exact**2).sum() * problem.dt)
    inner_dep = getattr(load, "with_dependent", None)
    if inner_dep is not None and sol.dependent_current is not None:
        # a closed chain's dependent motors, on the same all-motor basis as sol.energy
        _, dep = inner_dep(sol.theta[1:], sol.dtheta[1:], sol.ddtheta)
        dep = replace(dep, tau=drive_torque(dep.tau, dep.dtheta, drive)[0])
        i_dep = dependent_currents(dep, problem.motor, problem.r)[0]
        joule_exact += float(problem.motor.R_a * (i_dep**2).sum() * problem.dt)
        exact = np.hstack([exact, i_dep])
        sol_current = np.hstack([sol.current, sol.dependent_current])
    else:
        sol_current = sol.current
    sol.drive_info = {  # type: ignore[attr-defined]
        "continuation": steps, "ideal_drive_joule_J": ideal_joule, "joule_J": float(sol.energy.joule_J),
        "exact_model_joule_J": joule_exact,
        "max_current_difference_A": float(np.max(np.abs(exact - sol_current))),
    }
    sol.notes = notes + sol.notes + [
        f"drive model: coupled SQP by continuation in ω ({len(steps)} solves down to {drive.rest_speed:.3g} rad/s); "
        f"Joule loss {sol.energy.joule_J:.6g} J (ideal drive {ideal_joule:.6g} J); the exact switching model "
        f"gives {joule_exact:.6g} J for the same motion"]
    return sol
