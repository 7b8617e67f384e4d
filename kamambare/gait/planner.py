"""The cycle planner: the scenario's stages as stage objects, planned at once on
worker processes from start states known before anything is optimised."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Callable

import numpy as np

from ..errors import (
    InputError,
    KamambareError,
)
from ..optimise.stage_result import StageResult
from ..optimise.threads import single_thread_blas
from ..parallel import fork_map, worker_count
from .collision_check import check_self_collision, checker
from .context import GaitState, WalkContext, initial_state
from .drive_solve import is_ideal_drive
from .grid import check_grid, is_adaptive, plan_adaptive, plan_coarse_first
from .pair_swing import PairSwingStage
from .scenario import Scenario
from .stage import Stage, stage_grid, stage_N
from .support import SupportStage
from .swing import SwingStage

Progress = Callable[[str], None]

if TYPE_CHECKING:
    from .stage_memo import StageMemo


# --------------------------------------------------------------------------- the walk


def build_walk(scenario: Scenario) -> list[Stage]:
    """The scenario's stages as stage objects, in order; a swing marked ``concurrent`` joins
    the swing before it as one :class:`~kamambare.gait.pair_swing.PairSwingStage`."""
    stages: list[Stage] = []
    for k, spec in enumerate(scenario.stages):
        if spec.kind == "swing" and spec.concurrent:  # with the previous swing, as one stage
            prev = stages.pop() if stages and isinstance(stages[-1], SwingStage) else None
            if prev is None:
                raise InputError("a concurrent swing needs a swing of another leg before it",
                                 key=f"stages[{k}].concurrent")
            stages.append(PairSwingStage(prev.spec, spec))
            continue
        if spec.kind == "support":
            stages.append(SupportStage(spec))
        elif spec.kind == "swing":
            stages.append(SwingStage(spec))
        else:  # the scenario parser admits only these two
            raise InputError(f"unknown stage kind {spec.kind!r}", key=f"stages[{k}].kind")
    return stages


def stage_with_start(scenario: Scenario, name: str) -> tuple[WalkContext, Stage, GaitState]:
    """The context, stage ``name`` and the state it starts from (its predecessors' planned
    ``end_state``s, nothing optimised): what a study of one stage (the grid study, a test)
    plans with ``stage.plan(ctx, start)``.  An unknown name is an InputError."""
    ctx = WalkContext.from_scenario(scenario)
    stages = build_walk(scenario)
    names = [s.spec.name for s in stages]
    if name not in names:
        raise InputError(f"no stage named {name!r} (the scenario's stages: {', '.join(names)})", key="stages")
    k = names.index(name)
    start = initial_state(ctx)
    for s in stages[:k]:
        start = s.end_state(ctx, start)
    return ctx, stages[k], start


#: Largest difference [m, rad] between where a stage ended and where the next one was
#: planned to start (its predecessor's ``end_state``) for the two to join as one motion.
#: Above it (never on the default walk: the gaps there are below 1e-14) the next stage is
#: planned again from the actual end.  1e-9: under the drive (the packaged default) the
#: coupled SQP meets a stage's terminal conditions to 4e-12–1e-10 (its equality residual on a
#: graded or N = 400 grid), and at 1e-12 seven of the eight stages were planned twice, a third
#: of the cycle's time, for a joint 1e-10 rad/m apart — 1e5 below the simulation's tracking (2e-5 rad).
CONTINUITY_TOL = 1e-9


def _coarse_first(ctx: WalkContext, stage: Stage) -> bool:
    """Whether the grid check's N/2 plan comes first and starts the N plan (:func:`plan_coarse_first`):
    under ``grid_reference = "half"`` with an even N ≥ 4, for a swing, and for every stage under a
    drive model (the N plan's continuation then starts from the N/2 plan at its smoothing speed:
    the drive cycle, now the packaged default, --jobs 1, 55.3 -> 40.9 s CPU in the same minutes, every stage's loss
    within 0.05 % of the N-first order's; docs/drive-and-grid.md).  Under a drive model also with
    ``"double"`` (the packaged default's): the N/2 plan starts the N plan, the N plan the 2N plan, and the
    N/2 plan's change is recorded beside the measured one; there N/2 must be a grid of the stage (the
    scenario checked N and 2N only), else the N plan comes first."""
    opt = ctx.scenario.optimizer
    drive = not is_ideal_drive(ctx.scenario)
    # under a drive also with grid_reference = "double" (the N plan's start; the 2N plan from the N plan)
    if not (opt.grid_check and (drive or (opt.grid_reference == "half" and type(stage) is SwingStage))):
        return False
    N = stage_N(stage.spec, opt)
    if N % 2 or N < 4:
        return False
    if opt.grid_reference != "half":  # (the scenario checked the grid at N and 2N only: N/2 must fit it too)
        try:
            stage_grid(stage.spec, opt).check(N // 2)
        except InputError:
            return False
    return True


def _plan_stage(ctx: WalkContext, stage: Stage, start: GaitState) -> tuple[StageResult, GaitState]:
    try:
        with single_thread_blas():  # one BLAS thread per planning process: no oversubscription
            if is_adaptive(ctx, stage):  # grid = "adaptive": N/2 plans place the grid, then N on it
                res, end, other, stage = plan_adaptive(ctx, stage, start)
                planned = (res, end, other)
            else:
                planned = plan_coarse_first(ctx, stage, start) if _coarse_first(ctx, stage) else None
            if planned is not None:  # the N/2 plan first, the N plan warm-started from it
                res, end, other = planned
            else:  # (or where that N/2 plan, cold, failed: the N plan first)
                other = None
                res, end = stage.plan(ctx, start)
            check_self_collision(ctx, res)  # the URDF's collision bodies, every sample
            if ctx.scenario.optimizer.grid_check:  # the same stage at N/2 or 2N (kamambare.gait.grid)
                check_grid(ctx, stage, start, res, other=other)
            return res, end
    except KamambareError as exc:
        raise exc.within(stage=stage.spec.name)


#: Whether a twin stage (the same moving-leg problem as an earlier stage's, :mod:`kamambare.gait.twin`)
#: is planned from its leader's plans, verified by its own SQP, on the leader's worker after it.
TWINS = True


def twin_groups(ctx: WalkContext, stages: list[Stage], starts: list[GaitState]) -> list[list[int]]:
    """The stages as groups planned one after another on one worker: a leader and its twins
    (:func:`kamambare.gait.twin.find_twins`, from the problems the stages pose from their starts), every
    other stage alone; in the order of each group's first stage.  Without :data:`TWINS`, every stage alone."""
    from . import twin

    if not TWINS:
        return [[k] for k in range(len(stages))]
    posed = []
    with single_thread_blas():
        for stage, start in zip(stages, starts):
            try:
                posed.append(stage.posed(ctx, start) if hasattr(stage, "posed") else None)
            except KamambareError:  # (its own plan will say why)
                posed.append(None)
    leader_of = twin.find_twins(posed)
    groups: dict[int, list[int]] = {}
    for k in range(len(stages)):
        groups.setdefault(leader_of.get(k, k), []).append(k)
    return list(groups.values())


def _plan_twin(ctx: WalkContext, stage: Stage, start: GaitState, leader: str,
               solved: list) -> tuple[StageResult, GaitState]:  # type: ignore[type-arg]
    """A twin stage: its chain with each optimiser solve its leader's, verified
    (:func:`kamambare.gait.twin.following`); where one is rejected (or the chain fails on the twin's
    motion: its own checks are the cold plan's too, which then says so itself), the stage planned cold."""
    from . import twin

    try:
        with twin.following(leader, solved) as f:
            res, end = _plan_stage(ctx, stage, start)
    except (twin.TwinRejected, KamambareError) as why:
        res, end = _plan_stage(ctx, stage, start)
        res.notes.append(f"twin of {leader}: not taken ({why}); planned on its own")
        return res, end
    res.twin = f.record()
    res.notes.append(f"twin of {leader}: planned from its plans at N = "
                     f"{', '.join(str(e['N']) for e in f.log)}, each verified by this stage's own SQP "
                     "(its own stop test at the twin's point)")
    return res, end


def _plan_group(ctx: WalkContext, stages: list[Stage], starts: list[GaitState],
                group: list[int]) -> list[tuple[int, StageResult, GaitState]]:
    """Plan a group of :func:`twin_groups`: its first stage, then its twins from that stage's solves."""
    from . import twin

    lead, *twins = group
    if not twins:
        return [(lead, *_plan_stage(ctx, stages[lead], starts[lead]))]
    with twin.recording() as solved:
        out = [(lead, *_plan_stage(ctx, stages[lead], starts[lead]))]
    for k in twins:
        out.append((k, *_plan_twin(ctx, stages[k], starts[k], stages[lead].spec.name, solved)))
    return out


def _preload_for_workers(ctx: WalkContext | None = None) -> None:
    """Load, once and before the workers fork, what every stage's planning loads at its first use
    (each worker would load it again): numpy.ma (numpy.unique's first call, in the banded stage's
    build: ≈ 24 ms; a lazy module under the command line, ``kamambare._lazy_imports``),
    numpy.polynomial (the ZOH's viscous loss), PIQP, QDLDL (the KKT solves), the swing load's
    closed form (``kamambare.mechanics.rnea_trig``), the BLAS thread controller (its scan of the
    loaded libraries) and, given ``ctx``, the self-collision model of its robot (the URDF's
    collision geometry built by Pinocchio: ≈ 6 ms a process, ``collision_check.checker``)."""
    import piqp  # noqa: F401
    import qdldl  # noqa: F401

    from ..mechanics import rnea_trig  # noqa: F401

    np.ma.MaskedArray  # noqa: B018  (the attribute access executes a lazily registered module)
    np.polynomial.Polynomial  # noqa: B018
    with single_thread_blas():
        pass
    if ctx is not None and ctx.scenario.clearance.self_collision:
        checker(ctx.model)


def dispatch_order(stages: list, opt) -> list[int]:  # type: ignore[no-untyped-def]
    """The order the workers take the stages in (indices into ``stages``): the longest first, so that
    the last stage a worker starts is a short one (longest-processing-time first).  A support stage
    first (its closed-chain load costs ≈ 10× a swing's a sample), then by the stage's N, largest
    first (a stage's chain — its N/2, N and 2N plans — grows with N), then in the scenario's order.
    The plans do not depend on it: every stage is planned from its own start, computed before."""
    return sorted(range(len(stages)), key=lambda k: (stages[k].spec.kind != "support",
                                                     -stage_N(stages[k].spec, opt), k))


def _memoised(memo: "StageMemo", scenario: Scenario, stages: list[Stage], starts: list[GaitState],
              group: list[int], plan: Callable[[], list]) -> Callable[[], list]:  # type: ignore[type-arg]
    """``plan`` (a :func:`twin_groups` group's) through ``memo``, under the group's key: its stages' keys
    in order (:func:`kamambare.gait.stage_memo.group_key`; a twin is planned from its leader's solves)."""
    from .stage_memo import group_key

    key = group_key(scenario, stages, starts, group)
    return lambda: memo.plan(key, [stages[k].spec.name for k in group], plan)


def plan_cycle(scenario: Scenario, progress: Progress | None = None, jobs: int | None = None,
               timing: dict[str, float] | None = None,
               on_result: Callable[[int, StageResult], None] | None = None,
               memo: "StageMemo | None" = None) -> list[StageResult]:
    """Plan every stage of the scenario; each starts where the previous ended.

    Every stage starts and ends at rest at a configuration its targets fix, so all
    start states are known before anything is optimised (``end_state``): the stages
    are then planned independently, on ``jobs`` worker processes (default: the CPUs
    available; 1 plans in this process, in order).  Afterwards each stage's last
    configuration is checked against the next one's start (``CONTINUITY_TOL``).
    The plan is the same for any ``jobs``.  A twin stage — the same moving-leg problem as an earlier
    stage's, :func:`twin_groups` — is planned after that stage on its worker, from its plans where its
    own SQP verifies them (:mod:`kamambare.gait.twin`); the groups start in :func:`dispatch_order` of
    their first stages.

    ``timing``, when given, gets the seconds spent building (the context: model and
    scenario; the stages; their start states) added to its ``"build"`` and those planning
    the stages (worker processes included) as ``"plan"``; this process's CPU seconds in each
    added to ``"build_cpu"`` and set as ``"plan_cpu"``.  ``on_result(k, result)``, when
    given, is called in this process as each stage's result arrives (again for a stage planned
    again), while the others are still planned: the command line encodes results.json's
    entries there.

    ``memo`` (:class:`~kamambare.gait.stage_memo.StageMemo`), when given: a group of
    :func:`twin_groups` whose problems (the scenario but the other stages, its stages, their start
    states) are in it is taken from it, not planned; a group planned in this process is stored in it
    (a design sweep: ``kamambare.sweep``).

    Raises the project's errors (with the stage named): InputError, InfeasibleError
    (unreachable targets, limits no t_f meets), NotConvergedError.
    """
    t0, c0 = time.perf_counter(), time.process_time()
    # (on one BLAS thread as the stages are: the start states are the same floats whoever calls —
    # the console script, which starts OpenBLAS on one thread, or a caller of main() or of this)
    with single_thread_blas():
        ctx = WalkContext.from_scenario(scenario)
        stages = build_walk(scenario)
        starts = [initial_state(ctx)]
        for stage in stages[:-1]:
            try:
                starts.append(stage.end_state(ctx, starts[-1]))
            except KamambareError as exc:
                raise exc.within(stage=stage.spec.name)
    n = len(stages)
    jobs = worker_count(n, jobs)
    results: list[StageResult | None] = [None] * n
    ends: list[GaitState | None] = [None] * n

    def record(k: int, res: StageResult, end: GaitState) -> None:
        results[k], ends[k] = res, end
        if progress is not None:
            progress(f"stage {k + 1}/{n}: {res.name} ({res.kind}): {res.method}, k = {res.iterations}, "
                     f"converged = {res.converged}, {res.t_proc_s:.3f} s")
        if on_result is not None:
            on_result(k, res)

    t1, c1 = time.perf_counter(), time.process_time()
    if jobs > 1 and progress is not None:
        progress(f"planning {n} stages on {jobs} processes")
    if jobs > 1:
        _preload_for_workers(ctx)
    # a twin after its leader on the leader's worker (kamambare.gait.twin); the groups by their leaders' order
    groups = twin_groups(ctx, stages, starts)
    rank = {k: i for i, k in enumerate(dispatch_order(stages, ctx.scenario.optimizer) if jobs > 1 else range(n))}
    order = sorted(range(len(groups)), key=lambda g: rank[groups[g][0]])
    tasks = [lambda g=g: _plan_group(ctx, stages, starts, g) for g in groups]
    if memo is not None:  # (the key, here; a group planned on a worker process is not stored)
        tasks = [_memoised(memo, scenario, stages, starts, g, tasks[i]) for i, g in enumerate(groups)]
    for _, planned in fork_map(tasks, jobs, order):
        for k, res, end in planned:
            record(k, res, end)
    for k in range(1, n):
        prev = ends[k - 1]
        assert prev is not None
        gap = float(np.max(np.abs(prev.q - starts[k].q)))
        if gap > CONTINUITY_TOL or prev.gripping != starts[k].gripping:
            if progress is not None:
                progress(f"stage {stages[k].spec.name}: its predecessor ended {gap:.3g} from the planned start; "
                         f"planning it again from there")
            starts[k] = prev
            if memo is None:
                record(k, *_plan_stage(ctx, stages[k], starts[k]))
            else:  # (as the group [k]: _plan_group of a stage without twins is _plan_stage)
                again = lambda: [(k, *_plan_stage(ctx, stages[k], starts[k]))]  # noqa: E731
                for _, res, end in _memoised(memo, scenario, stages, starts, [k], again)():
                    record(k, res, end)
    if timing is not None:
        timing["build"] = timing.get("build", 0.0) + (t1 - t0)
        timing["build_cpu"] = timing.get("build_cpu", 0.0) + (c1 - c0)
        timing["plan"] = time.perf_counter() - t1
        timing["plan_cpu"] = time.process_time() - c1  # (this process's: the stages on workers are not in it)
    t = 0.0
    for k in range(n):  # the stages' times, after any t_f extensions
        t += results[k].t_f  # type: ignore[union-attr]
        ends[k].t = t  # type: ignore[union-attr]
    return results  # type: ignore[return-value]
