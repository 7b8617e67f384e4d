"""The thesis's outer loop (§5.3, figs. 5.3–5.4) and what a solved stage holds.

Fixed point T = f(T) on the stacked joint-side load torques T (N, n):

    T⁰ = 0;  for k = 1, 2, ...:
        each joint's QP with T^(k−1)  →  U_b                    (5.29)–(5.37)
        integrate the motors (exact ZOH) → θ, θ̇, θ̈ joint side   (5.68)–(5.71)
        T^k = load.torques(θ(t_j), θ̇(t_j), θ̈(t_j⁻))            (5.16), (5.72)
        stop when ‖T^k − T^(k−1)‖∞ ≤ ξ                         (5.40)

The reported trajectory is the one of the last QPs (built with T^(k−1)) and
the reported τ = T^k is recomputed from it, so the stage is self-consistent:
the dynamics of the reported trajectory give the reported τ exactly, and the
QP that produced it used a τ within ξ of it.  Currents are i = (u + r τ)/K_m
with the reported τ.

A closed chain's dependent motors.  A support stage's loss counts all its motors,
the dependent joints' as well as the independent ones'; the per-joint QPs (5.29)–(5.37) can
only act on the independent joints, and a dependent motor's current depends on all of them
through the closure, so the thesis's loop cannot minimise it.  The fixed point is therefore
reported on the all-motor basis (``energy`` counts the dependent motors at its motion, as the
stage's reported ``joule_energy_J`` does) while it minimises the independent motors' loss only:
its gap to the coupled SQP's optimum, which minimises all of them, is what the thesis's method
leaves on the table (a note on the solution states it).

A fixed point is an equilibrium of per-joint problems, not the optimum of the
coupled problem (see :mod:`kamambare.optimise.coupled`).  Whether the map contracts is
decided by numbers the thesis does not give (J_m above all); the certificate
(:mod:`kamambare.optimise.certificate`) reports it, and a stage that does not converge
is never called converged.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .. import progress
from ..errors import InputError
from ..mechanics.loads import StageLoad
from .banded import BandedSolution, BandedStage, build_banded_stage
from .certificate import (
    FROBENIUS_EXACT_MAX,
    FROBENIUS_PROBES,
    certify_banded,
    certify_stage,
    check_at_start,
    check_at_start_banded,
)
from .qp import (
    JointQP,
    JointQPMatrices,
    QPSolution,
    StageProblem,
    build_stage_qps,
    enforce_equalities,
    polish_active_set,
)
from .solution import StageSolution, assemble_solution, trajectory_from_w
from .threads import single_thread_blas

#: The formulations of a stage's QPs: "banded" (states as variables, PIQP and exact sparse KKT
#: solves, linear in N: the default) and "dense" (condensed in U, ProxSuite dense: the reference
#: the banded one is tested against, kept while that test exists).
FORMULATIONS = ("banded", "dense")


@dataclass
class FixedPointRun:
    """Raw outcome of the iteration (the solution is built from it)."""

    W: np.ndarray  # (N, n) last QP solutions
    T_used: np.ndarray  # the T^(k−1) those QPs used (the certificate's point)
    residuals: list[float]
    converged: bool
    reason: str
    qp_solutions: list[QPSolution] | list[BandedSolution]


def iterate(problem: StageProblem, load: StageLoad, mats: list[JointQPMatrices] | BandedStage,
            qps: list[JointQP] | None,
            xi: float = 1e-7, max_iterations: int = 100, patience: int = 15,
            T0: np.ndarray | None = None) -> FixedPointRun:
    """Run the thesis's outer loop from T⁰ (default 0).

    Stops when ‖T^k − T^(k−1)‖∞ ≤ ξ (converged), at max_iterations, when the
    residual is non-finite or above 1e6 N m (diverged), or when it has not
    improved on its best for ``patience`` iterations (stalled/oscillating).
    QP infeasibility raises LimitsError (from the QP).
    """
    if tuple(load.joint_names) != problem.joint_names:
        raise InputError(f"load joints {load.joint_names} differ from the stage's {problem.joint_names}",
                         stage=problem.name)
    N, n = problem.N, len(problem.joints)
    T = np.zeros((N, n)) if T0 is None else np.array(T0, dtype=float)
    W = np.empty((N, n))
    residuals: list[float] = []
    best = np.inf
    since_best = 0
    reason = "max_iterations"
    converged = False
    sols: list[QPSolution] = []
    T_used = T
    banded = isinstance(mats, BandedStage)
    for _ in range(max_iterations):
        if banded:
            sols = mats.solve_all(T)
            th, dth, ddth = mats.trajectory_of(sols, W)  # (fills W with the QPs' w)
        else:
            sols = [qp.solve(T[:, b], polish=False) for b, qp in enumerate(qps)]
            for b, s in enumerate(sols):
                W[:, b] = s.w
            th, dth, ddth = trajectory_from_w(mats, W)
        T_used = T
        T_new = load.torques(th[1:], dth[1:], ddth)
        res = float(np.abs(T_new - T).max()) if np.isfinite(T_new).all() else float("inf")
        residuals.append(res)
        progress.solver_step(problem.name, "fixed-point", len(residuals), res)
        if res <= xi:
            converged, reason = True, "converged"
            break
        if not np.isfinite(res) or res > 1e6:
            reason = "diverged"
            break
        if res < best:
            best, since_best = res, 0
        else:
            since_best += 1
            if since_best >= patience:
                reason = "stalled"
                break
        T = T_new
    if banded:  # the banded QPs' solutions are exact KKT points already (the reported τ is
        # recomputed from the re-integrated motion by assemble_solution)
        return FixedPointRun(W.copy(), T_used.copy(), residuals, converged, reason, sols)
    # polish the reported QP solutions (exact KKT on their active sets)
    for b, (m, sol) in enumerate(zip(mats, sols)):
        pol = polish_active_set(m, m.c_of(T_used[:, b]), sol)
        if pol is not None:
            sols[b] = pol
            W[:, b] = pol.w
        W[:, b] = enforce_equalities(m, W[:, b])
    return FixedPointRun(W.copy(), T_used.copy(), residuals, converged, reason, sols)


def observed_ratio(residuals: list[float], tail: int = 5) -> float:
    """Median of r_(k+1)/r_k over the last ``tail`` steps (the empirical contraction)."""
    r = np.asarray(residuals, float)
    r = r[np.isfinite(r) & (r > 0)]
    if r.size < 3:
        return float("nan")
    ratios = r[1:] / r[:-1]
    return float(np.median(ratios[-tail:]))


Built = tuple  # (list[JointQPMatrices], list[JointQP]) from build_stage_qps, or a BandedStage


def build(problem: StageProblem, formulation: str = "banded"):  # type: ignore[no-untyped-def]
    """A stage's QPs in the given formulation (see FORMULATIONS), built once."""
    if formulation not in FORMULATIONS:
        raise InputError(f"unknown formulation {formulation!r} (one of {', '.join(FORMULATIONS)})",
                         stage=problem.name)
    return build_banded_stage(problem) if formulation == "banded" else build_stage_qps(problem)


def solve_fixed_point(problem: StageProblem, load: StageLoad, xi: float = 1e-7,
                      max_iterations: int = 100, certify: bool = True,
                      certificate_samples: int = 0, built: Built | BandedStage | None = None,
                      formulation: str = "banded") -> StageSolution:
    """The thesis's method for one stage; returns a solution with ``converged`` set honestly.

    With ``certify`` the Jacobian of T → f(T) at the solution gives
    lipschitz_bound (α, Frobenius) and spectral_radius (see certificate.py);
    ``certificate_samples`` > 0 also evaluates α at sampled points around it.
    ``built``: the stage's QPs when the caller has them (else they are built here in
    ``formulation``).
    """
    with single_thread_blas():
        if built is None:
            built = build(problem, formulation)
        return _solve_fixed_point(problem, load, xi, max_iterations, certify, certificate_samples, built)


def _solve_fixed_point(problem: StageProblem, load: StageLoad, xi: float, max_iterations: int,
                       certify: bool, certificate_samples: int, built: Built | None) -> StageSolution:
    t0 = time.perf_counter()
    if isinstance(built, BandedStage):
        mats, qps = built, None
    else:
        mats, qps = build_stage_qps(problem) if built is None else built
    run = iterate(problem, load, mats, qps, xi=xi, max_iterations=max_iterations)
    sol = assemble_solution(problem, mats, run.W, load, iterations=len(run.residuals),
                            residual_history=run.residuals, converged=run.converged,
                            method="fixed-point")
    sol.observed_ratio = observed_ratio(run.residuals)
    sol.fixed_point_info = {"reason": run.reason}
    if certify and np.all(np.isfinite(run.T_used)) and run.reason != "diverged":
        if qps is None:
            cert = certify_banded(mats, load, run.T_used, samples=certificate_samples)
            if not cert.frobenius_exact:
                sol.notes.append(f"α estimated by Hutchinson's estimator ({FROBENIUS_PROBES} probes): n·N > "
                                 f"{FROBENIUS_EXACT_MAX} columns")
        else:
            cert = certify_stage(mats, qps, load, run.T_used, samples=certificate_samples)
        sol.lipschitz_bound = cert.frobenius
        sol.spectral_radius = cert.spectral_radius
        sol.lipschitz_sampled_max = cert.frobenius_sampled_max
    if sol.dependent_names:
        sol.notes.append(f"fixed point: its per-joint QPs minimise the {len(problem.joints)} independent motors' "
                         f"loss only; its energy counts all {len(problem.joints) + len(sol.dependent_names)} motors "
                         f"(the dependent ones at its motion)")
    if not run.converged:
        sol.notes.append(f"fixed point {run.reason} after {len(run.residuals)} iterations, "
                         f"last residual {run.residuals[-1]:.3g} N m")
    sol.fixed_point_energy = sol.energy
    sol.t_proc_s = time.perf_counter() - t0
    return sol


def start_check(problem: StageProblem, load: StageLoad, built: Built | BandedStage | None = None,
                formulation: str = "banded"):  # -> certificate.StartCheck
    """§6.4's precondition for ``problem``: α and ρ of 𝔍_f at T⁰ = 0, the loop's first iterate
    (``built``: the stage's QPs when the caller has them, else built in ``formulation``)."""
    with single_thread_blas():
        if built is None:
            built = build(problem, formulation)
        T0 = np.zeros((problem.N, len(problem.joints)))
        if isinstance(built, BandedStage):
            return check_at_start_banded(built, load, T0)
        mats, qps = built
        return check_at_start(mats, qps, load, T0)

