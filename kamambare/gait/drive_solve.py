"""A stage solved with the drive model (:mod:`kamambare.mechanics.drive`).

The scenario's method first solves the stage with the ideal drive.  From that optimum the
coupled SQP solves it with the smooth drive model at the smoothing speed ω = ``smoothing_start``;
after each solve the exact (switching) model's Joule loss for the same motion is computed, and
while the smoothing error |smooth − exact| / exact exceeds ``smoothing_tolerance`` ω is halved
(each solve warm-started from the previous), down to ``smoothing_speed_rad_s``.  The first solve
that converges within the tolerance is the reported solution: its ``tau`` is the mechanical joint
torque, its currents the smooth drive's at that ω.  A stage that never meets the tolerance is
returned as not converged (the planner exits 4).  ``sol.drive_info`` records every solve and the
smoothing error of the reported one, so the smoothing's effect on the reported figure is stated,
not assumed.  The thesis's fixed point is not used with a non-ideal drive (the drive's switching
makes its map discontinuous).

Why from the ideal optimum, not from a wide band (docs/drive-and-grid.md): the ideal optimum of a
support stage holds and then dashes, a motion mostly outside any band narrower than its speeds.
A continuation from ω = 0.2 rad/s starts with every sample inside the band, where the smooth
model is cheaper than the exact one, and follows a motion that creeps at band speeds: stage I at
N = 40 reached 12.09 J smooth against 72.8 J by the exact model at ω = 0.0125 rad/s, where the
solve from the ideal optimum gives 12.68 J and 12.68 J.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import replace
from typing import Any

import numpy as np

from .. import progress
from ..mechanics.drive import (
    DriveParams,
    IntervalDriveLoad,
    at_load_point,
    drive_torque,
    smooth_drive_load,
)
from ..mechanics.loads import dependent_currents
from ..optimise.banded_sqp import exact_steps, solve_coupled_banded
from ..optimise.qp import StageProblem
from ..optimise.solution import StageSolution

Solve = Callable[[StageProblem, Any], StageSolution]

#: SQP iterations per smoothing speed (a solve that runs out only warm-starts the next; the
#: reported one must converge).  The default cycle's solves take 20–60 at N = 100.
MAX_ITERATIONS = 150
#: The drive's solves also stop at an acceptable point: feasible, and the Joule loss fell by less
#: than 1e-6 relative per iteration over the last 10 (10 ppm in all, 500 times below the default
#: smoothing tolerance).  Near the optimum the band makes the last digits crawl: stage I at N = 100
#: and ω = 6.25e-3 rad/s lost 2.6e-5 of its loss over 50 iterations of steps of 1e-2 A (the dash's
#: edge samples sliding through the band's concave part), never meeting the step rule.
ACCEPTABLE = (10, 1e-6)
#: ω is divided by this at each continuation step.
CONTINUATION_FACTOR = 2.0
#: SQP iterations per smoothing speed of a warm start within :func:`prolonged_start` (the 2N plan
#: from the N plan prolonged onto the split grid, :func:`kamambare.gait.grid.plan_double`).  Stage I
#: of the packaged default on its derived grid at N = 400, from the N = 200 plan at ω = 3.125e-3
#: rad/s: 150 iterations end unconverged (9.5046 J, still falling), after which the cold path's ideal
#: solve fails too; it is accepted after 317 (docs/drive-and-grid.md, *An adaptive onset window*) — with
#: Gauss–Newton until near; with the secant from the start (:data:`SECANT_FROM_START`) its 2N plan from
#: its own N plan takes 20.
PROLONGED_MAX_ITERATIONS = 450

#: Within :func:`prolonged_start`: the SQP iterations a warm solve may take per smoothing speed
#: (None outside it).  Inside it, too:
#:
#: * a warm solve that does not converge at a smoothing speed goes on to the next (narrower) one from
#:   its last iterate, warm, instead of the cold path at once (the cold path runs where none ends
#:   accepted).  The packaged default's III (l=2,4) at 2N = 400: its warm solve at the N plan's
#:   ω = 6.25e-3 rad/s stops ("line search failed", 4.87658 J) and the cold path (the ideal solve at
#:   2N, then 46 iterations at 6.25e-3, again "line search failed" at 4.87658 J, then 29 at 3.125e-3)
#:   cost ≈ 17 s CPU under load to reach what ω = 3.125e-3 from that same point reaches.  (Since the
#:   SQP's feasibility is its largest row violation, :data:`kamambare.optimise.banded_sqp.FEAS_TOL`, that
#:   warm solve converges at the same iterate, 13 iterations, 4.876576 J, accepted at 6.25e-3 rad/s.)
#: * the warm solves' line search evaluates its full step (α = 1) without the load's derivatives
#:   (``trial_derivatives = False`` of :meth:`kamambare.optimise.banded_sqp.BandedSQP.solve`; still
#:   with them after an iteration that took its full step).  From the prolonged N plan the full step
#:   is rejected: stage I of the packaged default at 2N = 400 backtracks to α = 1/8 … 1/64 in every one
#:   of its 317 iterations (5.75 trials each), so the derivatives computed there were never used — the
#:   same iterates, bit for bit, and ≈ 0.06 s CPU fewer per iteration (a load evaluation with
#:   derivatives 0.128 s, without 0.071 s, at N = 400 under load).  (That was with Gauss–Newton until
#:   near; with the secant from the start some full steps are taken, and after one the next full step
#:   keeps its derivatives.)
_PROLONGED: ContextVar[int | None] = ContextVar("kamambare_prolonged_max_iterations", default=None)

#: Whether the drive's solves of a closed chain (a support stage: its load has no second derivatives)
#: use the SQP's structured secant model from their first iteration
#: (``secant_from_start`` of :meth:`kamambare.optimise.banded_sqp.BandedSQP.solve`) instead of
#: Gauss–Newton until a step ≤ 1e-3 A.  On (True below), and it moves the figures — under the drive's
#: "acceptable" stop the stop point is the iterates', so a Hessian choice moves it: with Gauss–Newton
#: first (False, the earlier iterates) stage I stops at the acceptable rule of a crawl, not at an optimum (docs/drive-and-grid.md, *Why
#: the 2N plan rejects its full steps*; ``benchmarks/bench_double_plan.py``).  Why the full step is
#: rejected: at the hold (t < 36 s of stage I) the moving joints creep at |θ̇| ≈ 1e-4–1e-3 rad/s, in
#: the flat middle of the smoothing band (σ = S(|θ̇|/ω), S'(0) = S''(0) = 0), where no derivative
#: of the drive map sees the band; the Gauss–Newton model has no curvature there, so the QP moves
#: the hold's samples to 0.01–0.07 rad/s (3–20 ω), which takes the holding legs' motors from the
#: hold's η_back through the band to 1/η_fwd (their currents 0.41 → 1.97 A): the objective rises
#: instead of falling, and the step is halved 3–7 times (0.3–0.4 A steps, never the 1e-3 A at which
#: the secant model is let in).  The secant (per-sample, partitioned) learns that curvature from
#: the accepted steps: stage I's 2N plan from the prolonged N plan then reaches a first-order KKT
#: point (error 4.5e-7) in 275 iterations, 9.47401 J, 0.27 % below Gauss–Newton-first's acceptable stop
#: (9.49958 J after 317 iterations, where those iterates, run on to 450, were still falling:
#: 9.49851 J); with the acceptable rule it stops after 157 iterations (≈ 0.4 of the CPU) at 9.48179 J.
SECANT_FROM_START = True
_SECANT: ContextVar[bool | None] = ContextVar("kamambare_secant_from_start", default=None)

#: Whether the N plan of a support stage (a closed chain: its load has no second derivatives, the
#: SQP's secant model) warm-started from its N/2 plan (within :func:`from_coarser`) starts one
#: smoothing speed wider than the one the N/2 plan was accepted at (ω·CONTINUATION_FACTOR, where that
#: is a continuation speed), its SQP trusting a KKT solve only where it meets the held rows to
#: WARM_HELD_ROW_TOL [A, V, rad] (:attr:`kamambare.optimise.banded_sqp.BandedSQP.held_row_tol`).  A
#: swing (exact second derivatives), the grid check's 2N plan (:func:`prolonged_start`: from the N plan
#: at its ω it converges in ≈ 20 iterations) and any other warm start keep ω and the SQP's own test.
#: Stage I of the packaged default, its N = 200 plan from the N = 100 plan: at that plan's
#: ω = 3.125e-3 rad/s the SQP stops after 6 iterations (a secant block grown to 3.8e9 by a
#: near-orthogonal pair, PIQP's iteration limit) and the cold path runs (the ideal solve, 150
#: iterations at 6.25e-3, 20 at 3.125e-3: 9.470357 J).  From 6.25e-3 with the SQP's own test it stops
#: "line search failed" after 129 iterations (QDLDL met a held θ bound to 4.9e-9 rad only: the trust
#: test asks 1e-8 relative to the largest held value, and the secant blocks, up to 2.7e5, make the
#: regularisation large), then the cold path (9.470573 J).  With both the warm path ends accepted,
#: 118 iterations at 6.25e-3 and 21 at 3.125e-3: 9.467711 J (−2.8e-4), its smoothing error 0.460 %,
#: without the cold path.  Measured on the whole ``kamambare plan --no-plots --no-replay`` (A/B
#: against main in the same minutes, under load, user + system CPU, three pairs): 61.0 → 54.8,
#: 58.3 → 52.5 and 69.6 → 62.0 s, Σ stages 80.0 → 58.1 s; every other stage equal to every digit; the ideal example
#: unchanged.  (At N = 40 on stage I's derived grid: 9.903 → 9.708 J.)  (The held-row test for every solve instead,
#: the cold paths' too: stage I's N/2 plans change and the warm path ends at 9.473871 J, +3.7e-4,
#: above main's: where these solves stop — the acceptable rule on a crawl — follows the KKT solves'
#: round-off.  More QDLDL refinement, LDL_REFINE_STEPS = 50 in the warm solves only, instead of the
#: held-row test: 9.466884 J.)
WARM_WIDER = True
#: Whether a support stage's drive solves (a closed chain: the SQP's secant) also give the SQP the
#: smooth drive map's own curvature (``hessian = "secant+drive"`` of
#: :func:`kamambare.mechanics.drive.smooth_drive_load`: ``IntervalDriveLoad.drive_curvature``, g_vv ∝ 1/ω²
#: in the band, which the secant learns only after a sample is in it; the secant learns the rest,
#: :meth:`kamambare.optimise.banded_sqp.BandedSQP.drive_curvature`).  On (the default since session 10):
#: without it stage I's drive solves stop at the acceptable rule on a crawl, wherever round-off leaves
#: them (the same disturbance of the evaluations' order moves main's N plan by 5.7e-4, this path's by
#: 2.9e-15), so the reported figure was the crawl's, not an optimum's; with it they end at KKT points.
#: Measured on the packaged default (docs/speed.md, *Session 10: drivecurv*, under load): stage I's chain
#: 29.1 → 17.1 s CPU (level 2's 6.25e-3 rad/s solve 88 → 57 iterations, the N plan's 118 → 38), III
#: (l=2,4) 4.6 → 2.9 s, the whole ``kamambare plan`` 60.5 → 46.3 s CPU; its solves end at first-order
#: KKT points (≤ 4.1e-7) where these end at the acceptable stop of a crawl — and so stage I's N plan
#: moves 9.467711 → 9.470978 J (+3.45e-4; III (l=2,4) ≤ 2.6e-8, the swings bit for bit).
DRIVE_CURVATURE = True
WARM_HELD_ROW_TOL = 1e-10
_COARSER: ContextVar[bool] = ContextVar("kamambare_from_coarser", default=False)


@contextmanager
def from_coarser() -> Iterator[None]:
    """Within the block a warm-started drive solve starts from a coarser grid's plan (the N plan from
    the N/2 plan: :func:`kamambare.gait.grid.plan_adaptive`, :func:`kamambare.gait.grid.plan_coarse_first`),
    where :data:`WARM_WIDER` applies."""
    token = _COARSER.set(True)
    try:
        yield
    finally:
        _COARSER.reset(token)


@contextmanager
def secant_from_start(on: bool = True) -> Iterator[None]:
    """Within the block the drive's solves use the SQP's secant model from their first iteration
    (``on``) or not, whatever :data:`SECANT_FROM_START` says (a study's switch: the figures move)."""
    token = _SECANT.set(bool(on))
    try:
        yield
    finally:
        _SECANT.reset(token)


def _secant_from_start() -> bool:
    on = _SECANT.get()
    return SECANT_FROM_START if on is None else on


@contextmanager
def prolonged_start(max_iterations: int = PROLONGED_MAX_ITERATIONS) -> Iterator[None]:
    """Within the block a warm-started drive solve (:func:`solve_with_drive`'s ``warm``) may take up to
    ``max_iterations`` SQP iterations per smoothing speed instead of :data:`MAX_ITERATIONS`; the cold
    path (and any solve not warm-started) keeps :data:`MAX_ITERATIONS`, and a warm solve that does not
    converge at one smoothing speed goes on to the next from its last iterate (:data:`_PROLONGED`)
    before the cold path is tried.  For the 2N plan started from the N plan's
    prolongation, which starts at an optimum of the coarser grid and only has to follow it."""
    if max_iterations < 1:
        raise ValueError(f"max_iterations must be >= 1, got {max_iterations}")
    token = _PROLONGED.set(int(max_iterations))
    try:
        yield
    finally:
        _PROLONGED.reset(token)


def is_ideal_drive(scenario: object) -> bool:
    """Whether ``scenario`` plans with the thesis's ideal drive: no ``[drive]`` (None) or one whose
    torques are ideal (``ideal = true``)."""
    drive = getattr(scenario, "drive", None)
    return drive is None or drive.torque_is_ideal


def continuation_speeds(drive: DriveParams) -> list[float]:
    """ω_0 = smoothing_start, ω_(k+1) = ω_k / 2, ending exactly at smoothing_speed_rad_s [rad/s]."""
    out = []
    w = drive.smoothing_start
    while w > drive.smoothing_speed_rad_s * (1.0 + 1e-9):
        out.append(w)
        w /= CONTINUATION_FACTOR
    out.append(drive.smoothing_speed_rad_s)
    return out


def exact_model_currents(problem: StageProblem, load: Any, drive: DriveParams, sol: StageSolution) -> np.ndarray:
    """(N, n + m) [A]: the exact switching model's currents for the motion of ``sol`` — the
    independent motors' (u + r τ_drive)/K_m and, for a closed chain, its dependent motors', on the
    same all-motor basis as ``sol.energy`` — with τ and the switch where ``drive.load_point`` says
    (the interval's midpoint state by default: :class:`kamambare.mechanics.drive.MidpointLoad`)."""
    x = (sol.theta[1:], sol.dtheta[1:], sol.ddtheta)
    if drive.load_point == "midpoint":  # the same nodes and midpoint as the optimiser's, the exact map
        exact_load = IntervalDriveLoad(load, drive, None, drive.torque_scale_Nm, problem.motor, problem.step,
                                       hessian=False)
        tau_drive = exact_load.torques(*x)
    else:
        exact_load = None
        tau_drive = drive_torque(load.torques(*x), x[1], drive)[0]
    exact = (sol.u + problem.r * tau_drive) / problem.motor.K_m
    inner_dep = getattr(load, "with_dependent", None)
    if inner_dep is not None and sol.dependent_current is not None:
        if exact_load is not None:
            dep = exact_load.with_dependent(*x)[1]
        else:
            _, dep = inner_dep(*x)
            dep = replace(dep, tau=drive_torque(dep.tau, dep.dtheta, drive)[0])
        exact = np.hstack([exact, dependent_currents(dep, problem.motor, problem.r)[0]])
    return exact


def _joule(problem: StageProblem, current: np.ndarray) -> float:
    """Σ R_a i² Δt [J] over the grid (Δt_j on a graded one)."""
    if problem.uniform:
        return float(problem.motor.R_a * (current**2).sum() * problem.dt)
    return float(problem.motor.R_a * (current**2 * problem.dts[:, None]).sum())


def _all_currents(sol: StageSolution) -> np.ndarray:
    if sol.dependent_current is None:
        return sol.current
    return np.hstack([sol.current, sol.dependent_current])


def solve_with_drive(problem: StageProblem, load: Any, drive: DriveParams, solve: Solve,
                     warm: tuple[np.ndarray, float] | None = None) -> StageSolution:
    """``solve(problem, load)`` (the ideal drive), then the smoothing continuation of the module text.

    ``warm = (W0, ω)``: the grid check's N/2 plan, from the N plan's drive optimum merged to N/2
    (W0 (N, n) [A], :func:`kamambare.gait.grid.coarse_warm_start`) and the smoothing speed ω
    [rad/s] the N plan was accepted at: no ideal solve, the continuation from ω on (the same model
    and acceptance rule), started at the optimum the N plan found instead of repeating the cold
    path to it (stage I of the packaged default, the drive cycle: 150 + 30 SQP iterations cold, docs/drive-and-grid.md).
    Where that does not end accepted, the cold path runs as without it.  (Stage I of the
    packaged default does not: its warm N = 200 plan stops after 6 iterations, "QP subproblem
    PIQP_MAX_ITER_REACHED", a secant block grown to 3.8e9 by a near-orthogonal pair; where that
    update is skipped it reaches a KKT point, 9.521138 J, 0.517 % from the exact model's, above the
    default's 0.5 %, and the cold path's 9.4704 J is a lower optimum:
    :data:`kamambare.optimise.banded_sqp.SECANT_MIN_COS`.  Started one speed wider, at ω = 6.25e-3
    rad/s, from the same N/2 plan it stops "line search failed" after 129 iterations: the iterate
    4.7e-9 rad below a θ window bound (26 samples, Σ 5.0e-9) held by the exact subproblem, whose
    QDLDL solve meets that held row only to 4.9e-9 (the trust test asks 1e-8 relative to the
    largest held value; the secant blocks, up to 2.7e5, make the regularisation δ = 1e-11 max|diag P|
    large): the step keeps the violation, which the merit's model gd − ν viol assumes it removes
    (predicted −8.0e-8, all from ν viol; f itself rises, gd = +4.3e-9).  Solved accurately
    (LDL_REFINE_STEPS = 50, or SuperLU: KKT_LDL = False) that warm path ends accepted, 9.466884 J at
    3.125e-3 rad/s (0.47 %), without the cold path.)  So the N plan of a support stage from its N/2
    plan (within :func:`from_coarser`) starts at 2ω with its held rows solved to 1e-10:
    :data:`WARM_WIDER`, whose text has what it measured."""
    if warm is not None and not drive.torque_is_ideal:
        W0, omega0 = warm
        wider = (WARM_WIDER and _COARSER.get() and _PROLONGED.get() is None
                 and not hasattr(load, "weighted_hessian"))
        if wider:  # (a support stage: one speed wider, its held rows solved to WARM_HELD_ROW_TOL)
            omega0 *= CONTINUATION_FACTOR
        speeds = [w for w in continuation_speeds(drive) if w <= omega0 * (1.0 + 1e-9)]
        if speeds:
            out = _continuation(problem, load, drive, None, np.asarray(W0, float), speeds,
                                max_iterations=_PROLONGED.get() or MAX_ITERATIONS,
                                trial_derivatives=_PROLONGED.get() is None,
                                held_row_tol=WARM_HELD_ROW_TOL if wider else None)
            if out.converged:
                return out
    if drive.torque_is_ideal:
        return solve(problem, load)
    with exact_steps():  # (the continuation follows its start's round-off: banded_sqp.SMALL_N_FAR)
        sol = solve(problem, load)
    return _continuation(problem, load, drive, sol, sol.w, continuation_speeds(drive))


def _continuation(problem: StageProblem, load: Any, drive: DriveParams, ideal: StageSolution | None,
                  W: np.ndarray, speeds: list[float], max_iterations: int = MAX_ITERATIONS,
                  trial_derivatives: bool = True, held_row_tol: float | None = None,
                  origin: str | None = None) -> StageSolution:
    """The drive's solves at ``speeds`` from W (:func:`solve_with_drive`); ``ideal`` the ideal
    drive's solution, None when warm-started (its §6.4 figures are then NaN); ``max_iterations``
    per solve (:data:`MAX_ITERATIONS`; :func:`prolonged_start` raises it for a warm start).
    ``origin``: where a warm start's W comes from, for the note (None: another grid's plan of the
    stage; :mod:`kamambare.gait.twin` says its twin's)."""
    warm = ideal is None
    ideal_joule = float("nan") if ideal is None else ideal.energy.joule_J
    notes = [] if ideal is None else list(ideal.notes)
    steps: list[dict[str, Any]] = []
    # the inner load's curvature when it has it (a swing); else the SQP's secant (a support stage)
    hessian = "drive" if hasattr(load, "weighted_hessian") else ("secant+drive" if DRIVE_CURVATURE else "none")
    accepted = None
    for omega in speeds:
        smooth = smooth_drive_load(load, drive, omega, drive.torque_scale_Nm, hessian=hessian,
                                   motor=problem.motor, dt=problem.step)
        note = getattr(smooth, "hessian_note", None)
        if note and note not in notes:  # (the drive's curvature asked for and not given: say so, once)
            notes.append(note)
        # the banded SQP alone: the dense reference's fallback doubled the time and did not settle either
        trial = solve_coupled_banded(problem, smooth, W0=W, tol=drive.solver_tol, max_iterations=max_iterations,
                                     acceptable=ACCEPTABLE, trial_derivatives=trial_derivatives,
                                     secant_from_start=_secant_from_start(), held_row_tol=held_row_tol)
        exact = exact_model_currents(problem, load, drive, trial)
        joule_exact = _joule(problem, exact)
        joule = float(trial.energy.joule_J)
        rel = abs(joule - joule_exact) / max(joule_exact, 1e-300)
        steps.append({"omega_rad_s": omega, "iterations": int(trial.iterations), "converged": bool(trial.converged),
                      "stop": trial.notes[-1] if trial.notes else "", "joule_J": joule, "exact_model_joule_J": joule_exact, "smoothing_relative_error": rel})
        progress.stage_event(problem.name, f"drive model at ω = {omega:.3g} rad/s: {trial.iterations} SQP "
                                           f"iterations, {joule:.6g} J (exact switching model {joule_exact:.6g} J)")
        sol, W = trial, trial.w
        if trial.converged and rel <= drive.smoothing_tolerance:
            accepted = (omega, exact, joule_exact, rel)
            break
        if warm and not trial.converged and _PROLONGED.get() is None:  # a warm start the SQP cannot finish:
            break                                                       # the cold path instead
    if accepted is None:  # returned as not converged: the planner writes it and exits 4
        last = steps[-1]
        why = ("the coupled SQP did not converge" if not last["converged"] else
               f"the smoothing error {100 * last['smoothing_relative_error']:.3g} % exceeds drive.smoothing_tolerance "
               f"{100 * drive.smoothing_tolerance:.3g} %")
        sol.converged = False
        sol.notes.append(f"drive model: {why} at the smallest smoothing speed ω = {speeds[-1]:.3g} rad/s "
                         f"(drive.smoothing_speed_rad_s)")
        omega, rel = speeds[-1], last["smoothing_relative_error"]
    else:
        omega, exact, joule_exact, rel = accepted
    # the mechanical torque where the drive model takes it (the intervals' midpoints by default), and
    # a closed chain's dependent joints there too: their motors' series are the model's (gait.support)
    sol.tau = smooth.mechanical(sol.theta[1:], sol.dtheta[1:], sol.ddtheta)
    at = at_load_point(load, drive, problem.motor, problem.step)
    sol.load_point = drive.load_point  # type: ignore[attr-defined]
    if hasattr(at, "with_dependent") and sol.dependent_current is not None:
        sol.drive_dependent = at.with_dependent(sol.theta[1:], sol.dtheta[1:], sol.ddtheta)[1]  # type: ignore[attr-defined]
    # §6.4's check of the thesis's fixed point, made on the ideal drive's map (the drive's is discontinuous)
    if ideal is not None:
        sol.lipschitz_bound, sol.spectral_radius = ideal.lipschitz_bound, ideal.spectral_radius
    else:
        sol.lipschitz_bound = sol.spectral_radius = float("nan")
    sol.drive_info = {  # type: ignore[attr-defined]
        "continuation": steps, "warm_start": bool(warm), "ideal_drive_joule_J": ideal_joule, "joule_J": float(sol.energy.joule_J),
        "smoothing_speed_rad_s": float(omega), "exact_model_joule_J": joule_exact,
        "smoothing_error_J": float(sol.energy.joule_J) - joule_exact, "smoothing_relative_error": float(rel),
        "smoothing_tolerance": drive.smoothing_tolerance, "load_point": drive.load_point,
        "switch_nodes": int(drive.switch_nodes),
        "max_current_difference_A": float(np.max(np.abs(exact - _all_currents(sol)))),
    }
    # (a warm start ran no ideal-drive solve: the note says where it started, not a NaN ideal loss)
    if origin is None:
        origin = ("a warm start (another grid's plan of this stage at its smoothing speed; no ideal-drive solve)"
                  if warm else f"the ideal drive's optimum ({ideal_joule:.6g} J)")
    sol.notes = [*notes, *sol.notes, (
        f"drive model: coupled SQP from {origin} at smoothing speeds {speeds[0]:.3g} … "
        f"{omega:.3g} rad/s ({len(steps)} solves); Joule loss {sol.energy.joule_J:.6g} J; the exact switching "
        f"model gives {joule_exact:.6g} J for the same motion ({100 * rel:.2g} %)")]
    return sol
