"""Is a stage's reported energy converged in the time grid?  A second plan decides.

``[optimizer] grid_reference`` chooses the second plan:

* "double" (the packaged default's, under the RS-540 / 70103 drive): the stage is planned again from
  the same start with N doubled (same t_f rule, same drive), and the change of the Joule loss per
  doubling at N is measured, e_grid = |E_J(2N) − E_J(N)| / E_J(2N).  Under a drive model the 2N plan
  starts from the N plan prolonged onto the split grid (:func:`plan_double`: the 2N plan of the
  optimum the planner reports; cold, stage I of the packaged default does not plan at 2N on its
  derived grid), and the N plan from the N/2 plan (:func:`plan_coarse_first`), whose change is
  recorded beside the measured one (``half_estimate``).  Measured on the packaged default
  (``python scripts/grid_table.py --plan DIR``; docs/drive-and-grid.md, *Where it stands*): the N/2
  change does not bound the 2N change on II (0.55 % against −0.66 %), III (l=2,4) (0.02 % against
  +0.32 %) and IV (0.14 % against −0.56 %) — nor on stage I while its solves stopped on a crawl (0.06 %
  against −0.81 %; with the secant from the start, drive_solve.SECANT_FROM_START, 0.59 % against
  −0.004 %) —, so the drive's default pays for the 2N plans.
* "half" (the ideal drive's, ``examples/ideal-cycle.toml``): the stage is planned again at N/2, a
  quarter to a half of the cost of the 2N plan, and the estimate of the change from N to 2N is the
  change from N/2 to N, e_grid = |E_J(N) − E_J(N/2)| / E_J(N): for a grid error that falls with N
  (first order: it halves per doubling) this overestimates the next change (by 2 for first order),
  so it is safe where the convergence is monotone; ``tests/gait/test_grid.py`` validates it against
  the 2N plan on stages I, II (l=2) and III (l=1) of the ideal cycle.  Under the drive it is not
  (above; ``tests/gait/test_double_grid.py`` shows it missing the 2N change by 19× on stage I).

Under a drive model the record also carries the exact switching model's loss of both plans' motions
(``exact_model``: the robot's number), both plans' smoothing errors and the triangle bound of the
reported change by the exact model's change and the two smoothing errors; a stage is called converged
in the grid only where both the reported and the exact model's loss move by at most the tolerance.

The N/2 plan starts its coupled SQP from the N plan (``warm = True``, the default;
:func:`coarse_warm_start`): the N/2 grid's samples t_(2k) are the N grid's, and under the ZOH a
coarse interval's net torque is the mean of its two fine intervals' (the impulse over it is the
same).  The start changes where the SQP begins, not which problem it solves: §6.4's check and the
fixed point run as before, and a warm run that does not converge is followed by the cold one
(:func:`kamambare.optimise.method.solve_stage`).  ``tests/gait/test_grid.py`` checks that every
stage of the default cycle reaches the cold start's N/2 loss, in fewer SQP iterations.

Under a drive model (:mod:`kamambare.gait.drive_solve`) a warm start also carries the smoothing
speed ω the plan it comes from was accepted at (``WarmStart.drive_omega``): the drive's
continuation then starts at that ω from the warm currents, without the ideal solve and the wider
bands, and runs the cold path where that does not end accepted.  The planner then plans every
stage N/2 first (:func:`plan_coarse_first`, cold: the ideal solve and the whole continuation at
N/2) and the N plan from it — the reported N plan is then the warm one.

The second plan is planned for its energy only (:func:`energy_only` is true within it): the stage
kinds skip what only the reported plan needs — the holding legs' torques, currents and checks, the
contact wrenches, the grip drift, the gripper-height checks and the window labels (≈ a tenth of a
swing's N/2 plan) — none of which enters the moving motors' Joule loss it is compared by.  Those
checks ran on the N plan, which is the one reported.

``grid = "adaptive"`` (:func:`plan_adaptive`, section at the end): plans at N/2 locate where the
stage's motion switches between holding and dashing and place half of N in a window there; the N/2
plan on that derived grid starts the N plan (and is the check's reference under "half"; under
"double" its figure is recorded beside the 2N change).

``res.grid_error_estimate`` records N, both energies, e_grid, the reference and ``what`` (measured
or estimated; docs/results-schema.md); where e_grid exceeds the scenario's ``[optimizer]
grid_tolerance`` (1 %) the stage is not called converged (the planner then exits 4 and says so).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import replace
from typing import Any

import numpy as np

from ..errors import InfeasibleError, InputError, NotConvergedError
from ..optimise.stage_result import StageResult
from ..optimise.time_grid import ADAPTIVE, UNIFORM, AdaptiveGrid, TimeGrid, check_stage_grid
from .drive_solve import from_coarser, is_ideal_drive, prolonged_start
from .stage import WarmStart, stage_grid, stage_N, warm_started

_ENERGY_ONLY: ContextVar[bool] = ContextVar("kamambare_grid_energy_only", default=False)


def energy_only() -> bool:
    """True within the grid check's second plan: only its moving motors' Joule loss is read, so a
    stage may skip its holding series, contact wrenches, grip drift and height checks."""
    return _ENERGY_ONLY.get()


@contextmanager
def reference_plan() -> Iterator[None]:
    """Within the block, plans are the grid check's second plan (:func:`energy_only`)."""
    token = _ENERGY_ONLY.set(True)
    try:
        yield
    finally:
        _ENERGY_ONLY.reset(token)


def joule(res: StageResult) -> float:
    """The stage's Joule loss of its moving motors [J] (Σ R_a i² Δt)."""
    e = (res.energy_balance or {}).get("stage", {})
    return float(e.get("joule_J", 0.0))


def coarse_warm_start(res: StageResult, K_m: float) -> WarmStart | None:
    """The N/2 plan's start from the N plan ``res``: per optimised joint w_c,k = (w_2k + w_2k+1) / 2 [A]
    (w = u / K_m, u the net rotor torque [N m], K_m [N m/A]), the mean of the two fine intervals
    that make coarse interval k; None when N is odd or no joint was optimised.  When the N plan is
    the coupled SQP's and no fixed point ran (§6.4's check failed at T⁰), the N/2 plan is the
    coupled SQP's too (``method = "coupled"``: the check is not repeated), so that the estimate
    compares one method's optima on the two grids."""
    W = _optimised_currents(res, K_m)
    if not W or res.N % 2:
        return None
    no_fixed_point = res.method == "coupled-sqp" and res.fixed_point_joule_energy_J is None
    return WarmStart(stage=res.name, t_f=float(res.t_f),
                     W={name: 0.5 * (w[0::2] + w[1::2]) for name, w in W.items() if np.shape(w) == (res.N,)},
                     method="coupled" if no_fixed_point else None, drive_omega=_drive_omega(res))


def fine_warm_start(ref: StageResult, K_m: float) -> WarmStart | None:
    """The N plan's start from the N/2 plan ``ref`` (:func:`plan_coarse_first`): per optimised joint
    each coarse interval's current on both of its fine intervals, w_2k = w_2k+1 = w_c,k [A] (w = u / K_m):
    the same ZOH impulse over the coarse interval, the inverse of :func:`coarse_warm_start`'s mean.
    The method is the scenario's (§6.4's check runs at N as without it); None when no joint was
    optimised."""
    W = _optimised_currents(ref, K_m)
    if not W:
        return None
    return WarmStart(stage=ref.name, t_f=float(ref.t_f), W={name: np.repeat(w, 2) for name, w in W.items()},
                     drive_omega=_drive_omega(ref))


def _optimised_currents(res: StageResult, K_m: float) -> dict[str, np.ndarray]:
    """w = u / K_m [A] of each joint the plan optimised (its independent joints), by name."""
    return {js.name: js.u / K_m for js in res.joints if js.role == "independent"}


def _drive_record(res: StageResult) -> dict[str, Any] | None:
    """The drive solve's record of a plan (``energy_balance["drive_solve"]``, its smoothing
    continuation's), or None with the ideal drive."""
    drive = (res.energy_balance or {}).get("drive_solve") or {}
    return drive if drive.get("continuation") else None


def _drive_omega(res: StageResult) -> float | None:
    """The smoothing speed [rad/s] a plan under a drive model was accepted at (None: the ideal drive)."""
    omega = (_drive_record(res) or {}).get("smoothing_speed_rad_s")
    return None if omega is None else float(omega)


def plan_coarse_first(ctx: Any, stage: Any, start: Any) -> tuple[StageResult, Any, StageResult] | None:
    """(the N plan, its end state, the N/2 plan) of ``stage`` from ``start`` for ``grid_reference =
    "half"`` in the other order: the N/2 plan first (cold, :func:`reference_plan`), then the N plan
    with its SQP started from it (:func:`fine_warm_start`) — a grid continuation.  The planner uses it
    for the swings, where it costs less than the N plan followed by the N/2 plan warm-started from it:
    measured on the default cycle's six swings (one process, CPU) 2.33 → 1.98 s, the N plans 6 → 3 SQP
    iterations, their Joule losses within 1.4e-14 relative of the cold N plans'; on the support stages
    the cold N/2 plans take 16 and 24 iterations (stage I, III (l=2,4)) where the warm ones take 14
    and 14, so they keep the N plan first.  Pass the N/2 plan to :func:`check_grid` as ``other``.

    Under ``method = "auto"`` the N/2 plan is the coupled SQP's from the T⁰ = 0 QPs' solution (what
    "auto" solves from when §6.4's check fails there), without the check: the N/2 plan the N-first
    order plans when the N plan's check failed (:func:`coarse_warm_start`'s ``method = "coupled"``);
    where the N plan then ran a fixed point, :func:`check_grid` plans the N/2 plan again that way.

    Under a drive model the N/2 plan keeps the scenario's method (its ideal solve only starts the
    drive's continuation) and the N plan starts at the N/2 plan's smoothing speed
    (:func:`fine_warm_start`'s ``drive_omega``).

    None when the cold N/2 plan fails (it does not converge, or meets a limit it cannot keep): the
    caller then plans in the N-first order, whose N/2 plan starts from the N plan."""
    coarse = _scaled(ctx, 0.5)
    opt = coarse.scenario.optimizer
    if opt.method == "auto" and is_ideal_drive(ctx.scenario):
        coarse = replace(coarse, scenario=replace(coarse.scenario, optimizer=replace(opt, method="coupled")))
    try:
        with warm_started(None), reference_plan():
            other, _ = stage.plan(coarse, start)
    except (NotConvergedError, InfeasibleError):
        return None
    with warm_started(fine_warm_start(other, ctx.motor.K_m)), from_coarser():
        res, end = stage.plan(ctx, start)
    return res, end, other


def plan_double(ctx: Any, stage: Any, start: Any, res: StageResult) -> StageResult:
    """The 2N plan of ``stage`` from ``start`` on the N plan ``res``'s grid (its own pieces, uniform,
    graded or a derived adaptive one, every interval split in two), started from ``res`` prolonged
    onto the split grid (:func:`fine_warm_start`: each interval's current on both halves, so the ZOH
    states at the N grid's nodes are the N plan's) at the smoothing speed ``res`` was accepted at,
    as the N plan starts from the N/2 plan (:func:`plan_coarse_first`).  Under a drive model the
    warm solve may take :data:`kamambare.gait.drive_solve.PROLONGED_MAX_ITERATIONS` SQP iterations
    (:func:`kamambare.gait.drive_solve.prolonged_start`); where it does not end accepted the cold
    path runs, as for any warm start.  Planned for its energy only (:func:`reference_plan`).

    The grid check uses it for ``grid_reference = "double"`` under a drive model, the packaged
    default's (cold, stage I of the packaged default at N = 400 on its derived grid does not plan: the
    ideal solve's iteration limit); ``scripts/drive_truth.py --prolong`` plans a doubling sequence this
    way.  It is the 2N plan of the optimum ``res`` found: the 2N problem has other optima (stage I on
    its derived grid at N = 40: the cold 2N plan ends 1.7 % below this one, tests/gait/test_double_grid.py),
    and the check measures the grid's effect on the reported one."""
    with warm_started(fine_warm_start(res, ctx.motor.K_m)), reference_plan(), prolonged_start():
        fine, _ = stage.plan(_scaled(ctx, 2.0), start)
    return fine


def _scaled(ctx: Any, factor: float) -> Any:
    """``ctx`` with every stage's N (its own, N_swing or N) times ``factor``."""
    opt = ctx.scenario.optimizer
    return replace(ctx, scenario=replace(ctx.scenario, optimizer=replace(opt, N_scale=opt.N_scale * factor)))


def exact_joule(res: StageResult) -> float | None:
    """The exact switching drive model's Joule loss [J] of the plan's motion (the robot's number:
    :func:`kamambare.gait.drive_solve.exact_model_currents`, on the basis of :func:`joule`), or None
    with the ideal drive (no smoothing: :func:`joule` is the model's own)."""
    drive = _drive_record(res)
    return None if drive is None else float(drive["exact_model_joule_J"])


def smoothing_error(res: StageResult) -> float:
    """|smooth − exact| / exact of the plan's Joule loss (0 with the ideal drive): the drive's
    smoothing error, at most ``drive.smoothing_tolerance`` on an accepted plan."""
    drive = _drive_record(res)
    return 0.0 if drive is None else float(drive.get("smoothing_relative_error", 0.0))


def _rel(a: float, b: float) -> float:
    """|a − b| / |b| (b the reference's, the 2N or the N plan's)."""
    return abs(a - b) / max(abs(b), 1e-300)


def check_grid(ctx: Any, stage: Any, start: Any, res: StageResult, warm: bool = True,
               other: StageResult | None = None) -> StageResult:
    """Plan ``stage`` again at 2N (or N/2) from ``start`` and fill ``res.grid_error_estimate``
    (``warm``: the N/2 plan's SQP starts from ``res``, :func:`coarse_warm_start`).  ``other``: the
    N/2 plan when it was planned first (:func:`plan_coarse_first`, :func:`plan_adaptive`); under
    ``"half"`` it is planned again here, as above, where it was not the same method's as ``res`` (a
    fixed point run on one grid and not on the other), so that the estimate compares one method's
    optima.  Under ``"double"`` the N/2 plan, when given, only adds its figure to the record
    (``half_estimate``: what ``"half"`` would have checked, beside the measured 2N change).

    Under a drive model the record also holds the exact switching model's losses of both plans'
    motions (``exact_model``: the robot's number, what ``kamambare simulate`` reproduces) and both
    plans' smoothing errors, and the stage is called converged in the grid only where the reported
    (smooth model's) loss *and* the exact model's move by at most the tolerance.  The two differ by
    the smoothing only: |E_s(2N) − E_s(N)| ≤ |E_x(2N) − E_x(N)| + s(N) E_x(N) + s(2N) E_x(2N), with s
    each plan's smoothing error (≤ ``drive.smoothing_tolerance``), so the record states how much of the
    reported change is the grid and how much the optimiser's use of the smoothing band."""
    opt = ctx.scenario.optimizer
    reference = opt.grid_reference
    half: StageResult | None = None
    if reference == "half":
        if res.N % 2 or res.N < 4:
            raise InputError(f"grid_reference = \"half\" needs an even N >= 4, got {res.N}", stage=res.name,
                             key="optimizer.N")
        other_N = res.N // 2
    else:
        other_N = 2 * res.N
        if other is not None and other.N * 2 == res.N:
            half = other
        other = None
    if other is not None and (other.N != other_N or other.method != res.method
                              or (other.fixed_point_joule_energy_J is None) != (res.fixed_point_joule_energy_J is None)):
        other = None  # (not the same method's optimum: planned again from the N plan, as below)
    if other is None and reference != "half" and warm and not is_ideal_drive(ctx.scenario):
        other = plan_double(ctx, stage, start, res)  # (under a drive: from the N plan's prolongation)
    if other is None:
        optimised = any(js.role == "independent" for js in res.joints)
        start_from = coarse_warm_start(res, ctx.motor.K_m) if (warm and reference == "half" and optimised) else None
        with warm_started(start_from), reference_plan():
            other, _ = stage.plan(_scaled(ctx, other_N / res.N), start)
    e_n, e_o = joule(res), joule(other)
    # the change relative to the finer plan's loss (2N's; under "half" the N plan's)
    rel = _rel(e_n, e_o) if reference == "double" else _rel(e_o, e_n)
    record: dict[str, Any] = {
        "N": res.N, "joule_J": e_n, "reference": reference, "N_reference": other.N, "joule_reference_J": e_o,
        "relative_change": rel, "tolerance": opt.grid_tolerance,
        "what": ("measured: |E(2N) − E(N)| / E(2N) of the moving motors' Joule loss, the 2N plan solved "
                 "(kamambare.gait.grid.plan_double)" if reference == "double" else
                 "estimated: |E(N) − E(N/2)| / E(N), the N/2 plan's change taken for the change to 2N "
                 "(not a bound under the drive: docs/drive-and-grid.md, *Where it stands*)")}
    ok = rel <= opt.grid_tolerance
    x_n, x_o = exact_joule(res), exact_joule(other)
    if x_n is not None and x_o is not None:
        rel_x = _rel(x_n, x_o) if reference == "double" else _rel(x_o, x_n)
        s_n, s_o = smoothing_error(res), smoothing_error(other)
        record["exact_model"] = {
            "joule_J": x_n, "joule_reference_J": x_o, "relative_change": rel_x,
            "smoothing_relative_error": s_n, "smoothing_relative_error_reference": s_o,
            # the triangle inequality, relative to the same denominator as relative_change
            "bound_on_relative_change": (abs(x_n - x_o) + s_n * x_n + s_o * x_o)
            / max(abs(e_o if reference == "double" else e_n), 1e-300)}
        ok = ok and rel_x <= opt.grid_tolerance
    if half is not None:
        record["half_estimate"] = {"N_half": half.N, "joule_half_J": joule(half),
                                   "relative_change": _rel(joule(half), e_n)}
        xh = exact_joule(half)
        if xh is not None and x_n is not None:
            record["half_estimate"]["exact_model_relative_change"] = _rel(xh, x_n)
    record["within_tolerance"] = ok
    res.grid_error_estimate = record
    if reference == "double":  # the keys of the 2N check, kept for readers of older files
        res.grid_error_estimate.update({"N_fine": other.N, "joule_fine_J": e_o})
    if not ok:
        res.converged = False
        over = [f"the Joule loss moves {100 * rel:.3g} %"] if rel > opt.grid_tolerance else []
        if "exact_model" in record and record["exact_model"]["relative_change"] > opt.grid_tolerance:
            over.append(f"the exact switching model's loss moves {100 * record['exact_model']['relative_change']:.3g} %"
                        + ("" if over else f" (the reported one {100 * rel:.3g} %)"))
        res.notes.append(f"grid: {' and '.join(over)} between N = {min(res.N, other.N)} and "
                         f"{max(res.N, other.N)} (> grid_tolerance {100 * opt.grid_tolerance:.3g} %): "
                         "not converged in the grid")
    return res


# --------------------------------------------------------------------------- grid = "adaptive"
#
# Mesh refinement on the dash's onset (docs/drive-and-grid.md, *An adaptive onset window*).  Under the
# drive the optimum of a support stage holds and then dashes, and what the grid decides is the
# switch between the two: the onset moves later and the dash gets more abrupt as Δt at the onset
# falls (stage I: 37.6, 38.0, 38.5 s on uniform Δt = 0.4, 0.2, 0.1 s; 38.72, 38.84, 38.90, 38.98 s at
# 0.08 ... 0.012 s), and the loss settles once Δt there is ≈ 12 ms.  The hold before it is exact on
# any grid.  So the procedure refines where the motion switches, as an hp mesh refinement refines
# where the control is discontinuous, and it locates that switch from plans of the stage itself:
#
# 0. plan the stage at N/2 on the uniform grid (cold) and locate its switch (:func:`dash_switch`);
# 1. plan it at N/2 on a window grid (:func:`onset_window`: half of the intervals in a window of
#    ``FIRST_WINDOW`` t_f, reaching ``3/4`` of its width into the dash from the switch, because the
#    switch moves toward the dash as the grid is refined), and locate the switch again;
# 2. zoom: the window ``ZOOM`` times narrower around the new switch, down to ``FINAL_WINDOW`` t_f;
#    at the final width a grid is accepted when the switch located on it lies inside its window by
#    at least ``GUARD`` of its width at both ends, else the window is re-centred on it (at most
#    ``MAX_LEVELS`` window plans in all; the last grid is kept, and the record says it was not accepted).
#
# The accepted grid is fixed: its N/2 plan (the last level's) is the grid check's reference and
# starts the N plan (:func:`fine_warm_start`), as :func:`plan_coarse_first`.  Every piece boundary
# is a multiple of 2/N in interval share, so a node of N/2, N and 2N.

#: the dash: every node where the fastest moving joint is at least this fraction of its peak speed
#: (the hold before stage I's dash drifts at 0.7 mrad/s, 0.15 % of its 0.45 rad/s peak)
ONSET_SPEED_FRACTION = 0.02
#: the first window's width [fraction of t_f]: 1/16 (stage I: 2.5 s, 50 ms steps at N/2 = 100)
FIRST_WINDOW = 1.0 / 16.0
#: each zoom divides the window's width by this (and Δt in it)
ZOOM = 4.0
#: the accepted window's width [fraction of t_f]: 1/64 (stage I: 0.625 s, 12.5 ms steps at N/2 = 100,
#: 6.25 ms at N = 200 — the measured ≈ 12 ms at N/2 below which stage I's loss settles)
FINAL_WINDOW = 1.0 / 64.0
#: the share of the stage's intervals inside the window (the rest split between the pieces around it)
WINDOW_SHARE = 0.5
#: how far into the dash the window reaches past the switch, as a fraction of its width
INTO_DASH = 0.75
#: the switch must lie at least this fraction of the window's width inside it for the grid to be accepted
GUARD = 0.125
#: window plans at most (two zooms, then up to two re-centrings)
MAX_LEVELS = 4


def dash_switch(res: StageResult, fraction: float = ONSET_SPEED_FRACTION) -> dict[str, Any] | None:
    """Where the plan ``res`` switches between holding and dashing: the indicator of ``grid = "adaptive"``.

    The speed of the stage's motion at node k is s_k = max over its moving joints of |θ̇_j(t_k)| [rad/s]
    (independent and dependent); the dash is the run of nodes around the peak where s_k ≥ ``fraction``
    × the peak.  Its onset is the last node before it (a hold precedes it), its stop the first node
    after it (a hold follows it); of the two the one that borders the longer hold is the switch (a
    dash that ends at rest at t_f has no stop inside the stage).  Returns {"kind": "onset" | "stop",
    "t_s": t [s], "fraction_of_t_f", "node", "dt_s": the Δt of the interval on the dash's side of the
    switch, "peak_speed_rad_s", "t_peak_s", "hold_s": the hold's length}, or None when the motion has
    no hold (it moves over the whole stage: nothing to refine)."""
    if not res.joints:
        return None
    sp = np.max(np.abs(np.vstack([np.asarray(j.dtheta, float) for j in res.joints])), axis=0)  # (N+1,)
    t = res.times
    kp = int(np.argmax(sp))
    peak = float(sp[kp])
    if not peak > 0:
        return None
    slow = sp < fraction * peak
    before = np.nonzero(slow[:kp])[0]
    after = kp + np.nonzero(slow[kp:])[0]
    cands = []
    if before.size and before[-1] > 0:  # the onset: the dash starts after a hold from t = 0
        k = int(before[-1])
        cands.append(("onset", k, float(t[k]), float(t[k + 1] - t[k])))
    if after.size and after[0] < res.N:  # the stop: a hold follows it until t_f
        k = int(after[0])
        cands.append(("stop", k, float(t[k]), float(t[k] - t[k - 1])))
    if not cands:
        return None
    hold = lambda c: c[2] if c[0] == "onset" else float(t[-1]) - c[2]
    kind, k, ts, dt = max(cands, key=hold)
    return {"kind": kind, "t_s": ts, "fraction_of_t_f": ts / float(t[-1]), "node": k, "dt_s": dt,
            "peak_speed_rad_s": peak, "t_peak_s": float(t[kp]), "hold_s": hold((kind, k, ts, dt))}


def onset_window(switch: dict[str, Any], width: float, N: int) -> tuple[TimeGrid, tuple[float, float]]:
    """The graded grid with ``WINDOW_SHARE`` of N's intervals in a window of ``width`` (a fraction of
    t_f) at the switch ``switch`` (:func:`dash_switch`), reaching ``INTO_DASH`` of its width into the
    dash (after an onset, before a stop) and shifted to lie within [0, t_f]; the rest of the intervals
    split equally between the pieces before and after it (all to one where the window touches an end).
    Every boundary is a whole number of N/2's intervals (a share of k / (N/2)), so a node of N/2, N and
    2N.  Returns (the grid, the window (start, end) as fractions of t_f)."""
    check_stage_grid(ADAPTIVE, N)  # (the one rule: an even N >= ADAPTIVE_MIN_N)
    if not 0 < width < 1:
        raise InputError(f"the adaptive window's width must be within (0, 1) of t_f, got {width!r}", key="grid")
    s = float(switch["fraction_of_t_f"])
    lead = (1.0 - INTO_DASH) if switch["kind"] == "onset" else INTO_DASH
    a = min(max(s - lead * width, 0.0), 1.0 - width)
    b = a + width
    M = N // 2
    n_w = round(WINDOW_SHARE * M)
    rest = M - n_w
    edge = 1e-12
    if a <= edge:
        a, b = 0.0, width
        spans = [(width, n_w), (1.0 - width, rest)]
    elif b >= 1.0 - edge:
        a, b = 1.0 - width, 1.0
        spans = [(1.0 - width, rest), (width, n_w)]
    else:
        n_before = rest // 2
        spans = [(a, n_before), (width, n_w), (1.0 - b, rest - n_before)]
    # (the time fractions rounded to 1e-10, so that the grid a user copies from the note is this one)
    pieces = [[round(L, 10), n / M] for L, n in spans]
    pieces[-1][0] = round(1.0 - sum(p[0] for p in pieces[:-1]), 10)
    pieces[-1][1] = 1.0 - sum(p[1] for p in pieces[:-1])
    return TimeGrid.parse(pieces), (a, b)


def _with_grid(stage: Any, grid: TimeGrid) -> Any:
    """``stage`` with its own time grid set to ``grid`` (a pair of swings: both); its cached end
    geometry (which does not depend on the grid) comes along."""
    if hasattr(stage, "first") and hasattr(stage, "second"):
        return replace(stage, first=replace(stage.first, grid=grid), second=replace(stage.second, grid=grid))
    return replace(stage, spec=replace(stage.spec, grid=grid))


def is_adaptive(ctx: Any, stage: Any) -> bool:
    """Whether the stage's grid is ``"adaptive"`` (its own or ``[optimizer] grid``)."""
    return isinstance(stage_grid(stage.spec, ctx.scenario.optimizer), AdaptiveGrid)


def refine_onset(plan: Callable[[TimeGrid], Any], N: int, energy: Callable[[Any], float] = joule,
                 ) -> tuple[TimeGrid, tuple[float, float] | None, list[dict[str, Any]], bool, Any]:
    """The refinement of ``grid = "adaptive"`` (the comment above :data:`ONSET_SPEED_FRACTION`) with
    ``plan(grid)`` planning the stage at N/2 on ``grid`` (a result with ``joints``, ``times``, ``N``,
    ``t_f``, ``converged``; ``energy`` its Joule loss [J]).  Returns (the derived grid, its window as
    fractions of t_f or None, every level's record, whether the grid was accepted, the last plan: on
    the derived grid).  A window plan that raises NotConvergedError or InfeasibleError ends the
    refinement on the last grid that planned (not accepted; the level's record keeps the error)."""
    levels: list[dict[str, Any]] = []

    def run(grid: TimeGrid) -> tuple[Any, dict[str, Any] | None]:
        res = plan(grid)
        sw = dash_switch(res)
        levels.append({"N": int(res.N), "grid": grid.to_list(), "joule_J": float(energy(res)),
                       "converged": bool(res.converged), "t_f": float(res.t_f), "switch": sw})
        return res, sw

    res, sw = run(UNIFORM)
    grid, accepted, width = UNIFORM, False, FIRST_WINDOW
    window: tuple[float, float] | None = None
    while sw is not None and len(levels) <= MAX_LEVELS:
        trial, trial_window = onset_window(sw, width, N)
        levels[-1]["next_window_fraction"] = list(trial_window)
        try:
            res_new, new = run(trial)
        except (NotConvergedError, InfeasibleError) as exc:  # keep the last grid that planned
            levels.append({"N": int(res.N), "grid": trial.to_list(), "error": str(exc)})
            break
        grid, window, res = trial, trial_window, res_new
        if new is None:
            break
        inside = window[0] + GUARD * width <= new["fraction_of_t_f"] <= window[1] - GUARD * width
        levels[-1]["switch_inside_window"] = bool(inside)
        if width <= FINAL_WINDOW * (1 + 1e-9) and inside:
            accepted = True
            break
        if width > FINAL_WINDOW * (1 + 1e-9):  # zoom
            width = max(width / ZOOM, FINAL_WINDOW)
        sw = new  # (at the final width: re-centred on the switch it found)
    return grid, window, levels, accepted, res


def adaptive_grid(ctx: Any, stage: Any, start: Any) -> tuple[Any, StageResult, dict[str, Any]]:
    """``grid = "adaptive"``: (the stage with its derived grid, the N/2 plan on that grid, the record).
    :func:`refine_onset` with every plan at N/2, cold, energy only (:func:`reference_plan`).  The record
    (results.json's ``grid_adaptive``) lists every level's grid, switch and Joule loss, the derived grid
    and a note that says how to plan it by hand."""
    opt = ctx.scenario.optimizer
    N = stage_N(stage.spec, opt)
    try:
        check_stage_grid(ADAPTIVE, N, stage=stage.spec.name)  # (as at parse time; N_scale may have moved N)
    except InputError as exc:
        raise exc.within(stage=stage.spec.name) from None
    half = _scaled(ctx, 0.5)

    def plan(grid: TimeGrid) -> StageResult:
        with warm_started(None), reference_plan():
            return _with_grid(stage, grid).plan(half, start)[0]

    grid, window, levels, accepted, res = refine_onset(plan, N)
    record = {"procedure": "onset window (kamambare.gait.grid.adaptive_grid)", "N": N,
              "speed_fraction": ONSET_SPEED_FRACTION, "first_window": FIRST_WINDOW, "final_window": FINAL_WINDOW,
              "zoom": ZOOM, "window_share": WINDOW_SHARE, "levels": levels, "grid": grid.to_list(),
              "window_fraction": None if window is None else list(window), "accepted": accepted}
    if grid.uniform:  # (its N/2 plan is the uniform one: the grid check's reference, the N plan's start)
        record["note"] = ("grid: adaptive: the uniform N/2 plan has no hold beside its motion (no switch to "
                          "refine): the uniform grid")
        return _with_grid(stage, UNIFORM), res, record
    last = next(lv for lv in reversed(levels) if lv["grid"] == grid.to_list() and "error" not in lv)
    t_f, sw = float(last["t_f"]), last["switch"]
    where = f"the dash's {sw['kind']} at {sw['t_s']:.4g} s" if sw else "no switch on the last plan"
    record["note"] = (
        f"grid: adaptive: {len(levels)} plans at N = {N // 2} located {where}; derived grid = {grid.to_list()} "
        f"(window {window[0] * t_f:.4g}-{window[1] * t_f:.4g} s, Δt there {window_dt(grid, N, t_f):.3g} s at N = {N}), "
        + ("accepted" if accepted else
           f"NOT accepted (the switch not {100 * GUARD:.3g} % of the window inside it after {MAX_LEVELS} window plans)")
        + f"; to plan it by hand: grid = {grid.to_list()}")
    assert window is not None
    return _with_grid(stage, grid), res, record


def window_dt(grid: TimeGrid, N: int, t_f: float) -> float:
    """The smallest Δt [s] of ``grid`` at N (the window's)."""
    return float(np.min(grid.dts(t_f, N)))


def plan_adaptive(ctx: Any, stage: Any, start: Any) -> tuple[StageResult, Any, StageResult, Any]:
    """(the N plan, its end state, the N/2 plan on the same derived grid, the stage with its
    derived grid) of a stage whose grid is ``"adaptive"``: :func:`adaptive_grid`, then the N plan
    started from the N/2 plan on that grid (:func:`fine_warm_start`), as :func:`plan_coarse_first`."""
    derived, other, record = adaptive_grid(ctx, stage, start)
    with warm_started(fine_warm_start(other, ctx.motor.K_m)), from_coarser():
        res, end = derived.plan(ctx, start)
    res.grid_adaptive = record
    res.notes.append(record["note"])
    return res, end, other, derived
