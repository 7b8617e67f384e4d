"""What every stage shares: the :class:`Stage` protocol, the QP windows, the stage
problem and its solution by the scenario's method, and the t_f rule."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np
import pinocchio as pin

from .. import progress
from ..errors import InputError
from ..optimise import tf_rule
from ..optimise.method import solve_stage
from ..optimise.qp import JointSpec, StageProblem
from ..optimise.solution import StageSolution
from ..optimise.stage_result import StageResult
from ..optimise.time_grid import UNIFORM
from . import twin
from .context import GaitState, WalkContext
from .drive_solve import is_ideal_drive, solve_with_drive
from .scenario import Stage as StageSpec
from .scenario import stage_grid, stage_N  # (re-exported: grid, planner, tests)

# --------------------------------------------------------------------------- helpers


def _window(name: str, spec: StageSpec, model: pin.Model) -> tuple[float, float]:
    """The QP's position window for a joint [rad]: the robot's own, the URDF's joint range
    (``urdf/kamambare.urdf.xacro``), or the scenario's ``joint_windows``, which must lie within it
    (an InputError names the stage and joint otherwise).  No margin
    of ours around the start–target range: where a plan waits is the robot's business."""
    j = model.getJointId(name)
    lo_u = float(model.lowerPositionLimit[model.joints[j].idx_q])
    hi_u = float(model.upperPositionLimit[model.joints[j].idx_q])
    if name in spec.joint_windows:
        lo, hi = spec.joint_windows[name]
        if lo < lo_u or hi > hi_u:  # never clipped in silence: the user asked for more than the robot has
            raise InputError(f"joint_windows.{name} = [{lo:.6g}, {hi:.6g}] rad reaches outside "
                             f"the URDF's range [{lo_u:.6g}, {hi_u:.6g}] rad of {name}; give a window inside it")
        return lo, hi
    return lo_u, hi_u


def label_windows(res, spec: StageSpec, margin_joints: Sequence[str] = (), margin: float | None = None) -> None:  # type: ignore[no-untyped-def]
    """Say in ``res.constraints`` where each joint's window comes from: "urdf", "scenario"
    (``joint_windows``) or "closure_margin_rad" (a support stage's independent joints, with the
    margin [rad]), so that a reader knows which numbers are the robot's."""
    if not res.constraints:
        return
    for j in res.constraints.get("joints", []):
        if j["name"] in spec.joint_windows:
            j["window_source"] = "scenario"
        elif j["name"] in margin_joints:
            j["window_source"] = "closure_margin_rad"
            j["closure_margin_rad"] = margin
        else:
            j["window_source"] = "urdf"


def _problem(spec: StageSpec, ctx: WalkContext, joints: Sequence[JointSpec], t_f: float,
             cap: float | None, paths: tuple = ()) -> StageProblem:
    opt = ctx.scenario.optimizer
    return StageProblem(name=spec.name, joints=tuple(joints), N=stage_N(spec, opt), t_f=t_f, motor=ctx.motor, r=ctx.r,
                        V_max=ctx.scenario.limits.V_max_V, total_current_cap=cap, path_constraints=tuple(paths),
                        grid=stage_grid(spec, opt))


@dataclass(frozen=True)
class WarmStart:
    """A start for the coupled SQP of the next solve of stage ``stage`` at ``t_f`` [s]: per joint
    (by name) the net-torque current w = u / K_m [A] of each interval, (N,) — what
    :func:`kamambare.optimise.method.solve_stage` takes as ``W0``.  The grid check's N/2 plan gets
    one from the N plan (:func:`kamambare.gait.grid.coarse_warm_start`).  ``method``: the method
    for those solves (None: the scenario's); "coupled" skips §6.4's check and the fixed point, for
    a stage whose first plan was the coupled SQP's without a fixed point (its check failed)."""

    stage: str
    t_f: float
    W: dict[str, np.ndarray]
    method: str | None = None
    #: under a drive model: the smoothing speed ω [rad/s] the first plan was accepted at; the drive's
    #: continuation then starts there from W (:func:`kamambare.gait.drive_solve.solve_with_drive`)
    drive_omega: float | None = None

    def for_problem(self, problem: StageProblem) -> np.ndarray | None:
        """(N, n) in the problem's joint order, or None where it does not fit: another stage, another
        t_f (an attempt of the t_f rule the first plan did not end at), other joints or another N."""
        if problem.name != self.stage or abs(problem.t_f - self.t_f) > 1e-12 * max(1.0, abs(self.t_f)):
            return None
        cols = [self.W.get(name) for name in problem.joint_names]
        if any(c is None or c.shape != (problem.N,) for c in cols):
            return None
        return np.column_stack(cols)  # type: ignore[arg-type]


_WARM: ContextVar[WarmStart | None] = ContextVar("kamambare_warm_start", default=None)


@contextmanager
def warm_started(warm: WarmStart | None) -> Iterator[None]:
    """Within the block, the solves of ``warm.stage`` that it fits start their SQP from it."""
    token = _WARM.set(warm)
    try:
        yield
    finally:
        _WARM.reset(token)


def stage_drive(scenario, name: str):  # type: ignore[no-untyped-def]
    """The scenario's ``[drive]`` (None where it has none) with stage ``name``'s own ``[[stages]]
    switch_nodes`` where that stage sets them."""
    drive = getattr(scenario, "drive", None)
    spec = next((s for s in getattr(scenario, "stages", ()) if s.name == name), None)
    nodes = getattr(spec, "switch_nodes", None)
    if drive is not None and nodes is not None:
        drive = replace(drive, switch_nodes=nodes)
    return drive


def _solve(problem: StageProblem, load: object, ctx: WalkContext) -> StageSolution:
    """The stage's optimisation, by the scenario's method (:func:`kamambare.optimise.coupled.solve_stage`;
    with "auto" and a fixed point that converges, the coupled SQP also runs from it and its
    energy is reported beside).  Within :func:`warm_started` the coupled SQP starts from the
    warm start where it fits; under a drive model the ideal solve starts cold and the drive's
    continuation starts from the warm start at its ``drive_omega`` (:func:`solve_with_drive`)."""
    opt = ctx.scenario.optimizer
    drive = stage_drive(ctx.scenario, problem.name)  # [drive]; None or ideal: the thesis's drive
    warm = _WARM.get()
    ideal = is_ideal_drive(ctx.scenario)
    W0 = warm.for_problem(problem) if (warm is not None and ideal) else None
    method = (warm.method or opt.method) if (warm is not None and W0 is not None) else opt.method

    def solve(p: StageProblem, ld: object, W0: np.ndarray | None = None) -> StageSolution:
        return solve_stage(p, ld, method=method, xi=opt.xi, max_iterations=opt.max_iterations,  # type: ignore[arg-type]
                           coupled_max_iterations=opt.max_iterations, compare=True,
                           formulation=opt.formulation, W0=W0)

    # (the solve's kind: a twin's solve is matched with its leader's of the same kind, kamambare.gait.twin)
    kind = method if ideal else "drive"
    try:
        follow = twin.follower()
        if follow is not None:  # a twin stage: its leader's solve of this problem, verified
            return twin.solve_following(follow, problem, load, kind, None if ideal else drive, opt.formulation)
        if ideal:
            sol = solve(problem, load, W0)
        else:
            # with the drive model (kamambare.gait.drive_solve): the optimiser's current is the drive's.
            # Warm-started (the grid check's N/2 plan), the drive's SQP starts from W at the first plan's
            # ω, without the ideal solve (warm-started, that solve of IV (l=1) at N/2 led the continuation
            # to another optimum, 0.6 % above the cold start's; docs/drive-and-grid.md)
            drive_W0 = warm.for_problem(problem) if (warm is not None and warm.drive_omega is not None) else None
            sol = solve_with_drive(problem, load, drive, solve,
                                   warm=None if drive_W0 is None else (drive_W0, float(warm.drive_omega)))
        twin.record(problem, load, kind, sol)  # (a leader's: kept for its twin)
        return sol
    finally:
        progress.stage_solved(problem.name)  # the progress lines stop reporting it as in progress


def with_t_f_rule(spec: StageSpec, ctx: WalkContext, attempt):  # type: ignore[no-untyped-def]
    """:func:`kamambare.optimise.tf_rule.with_t_f_rule` from the stage's t_f, with the scenario's
    growth and cap (``optimizer.t_f_growth``, ``optimizer.t_f_max_factor``)."""
    opt = ctx.scenario.optimizer
    return tf_rule.with_t_f_rule(float(spec.t_f), attempt, spec.name, growth=opt.t_f_growth,
                                 max_factor=opt.t_f_max_factor)


def _fill_from_solution(res: StageResult, sol: StageSolution) -> None:
    res.grid = getattr(sol.problem, "grid", UNIFORM)
    res.method = sol.method
    res.iterations = int(sol.iterations)
    res.converged = bool(sol.converged)
    res.residual_history = [float(x) for x in sol.residual_history]
    res.lipschitz_bound = float(sol.lipschitz_bound)
    res.spectral_radius = float(sol.spectral_radius)
    if sol.fixed_point_energy is not None:
        res.fixed_point_joule_energy_J = sol.fixed_point_energy.joule_J
    if sol.coupled_energy is not None:
        res.coupled_joule_energy_J = sol.coupled_energy.joule_J
    res.notes.extend(sol.notes)


class Stage(Protocol):
    """A phase of the gait: it starts and ends at rest, so where it ends is known before
    it is planned (``end_state``), and the stages of a cycle can be planned independently."""

    spec: StageSpec

    def end_state(self, ctx: WalkContext, state: GaitState) -> GaitState: ...

    def plan(self, ctx: WalkContext, state: GaitState) -> tuple[StageResult, GaitState]: ...
