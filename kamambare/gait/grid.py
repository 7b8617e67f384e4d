"""Is a stage's reported energy converged in the time grid?  A second plan decides.

``[optimizer] grid_reference`` chooses the second plan:

* "double": the stage is planned again from the same start with N doubled (same t_f rule, same
  drive), and the estimate of the change of the Joule loss per doubling at N is the measured one,
  e_grid = |E_J(2N) − E_J(N)| / E_J(2N).
* "half" (the default scenario's): the stage is planned again at N/2, a quarter to a half of the
  cost of the 2N plan, and the estimate of the change from N to 2N is the change from N/2 to N,
  e_grid = |E_J(N) − E_J(N/2)| / E_J(N): for a grid error that falls with N (first order: it
  halves per doubling) this overestimates the next change (by 2 for first order), so it is safe
  where the convergence is monotone; ``tests/gait/test_grid.py`` validates it against the 2N plan
  on every stage of the default cycle.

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

``res.grid_error_estimate`` records N, both energies, e_grid and the reference; where e_grid
exceeds the scenario's ``[optimizer] grid_tolerance`` (1 %) the stage is not called converged (the
planner then exits 4 and says so).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import replace
from typing import Any

import numpy as np

from ..errors import InfeasibleError, InputError, NotConvergedError
from ..optimise.stage_result import StageResult
from .stage import WarmStart, warm_started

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


def _drive_omega(res: StageResult) -> float | None:
    """The smoothing speed [rad/s] a plan under a drive model was accepted at (None: the ideal drive)."""
    drive = (res.energy_balance or {}).get("drive_solve") or {}
    omega = drive.get("smoothing_speed_rad_s") if drive.get("continuation") else None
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
    drive = getattr(ctx.scenario, "drive", None)
    if opt.method == "auto" and (drive is None or drive.torque_is_ideal):
        coarse = replace(coarse, scenario=replace(coarse.scenario, optimizer=replace(opt, method="coupled")))
    try:
        with warm_started(None), reference_plan():
            other, _ = stage.plan(coarse, start)
    except (NotConvergedError, InfeasibleError):
        return None
    with warm_started(fine_warm_start(other, ctx.motor.K_m)):
        res, end = stage.plan(ctx, start)
    return res, end, other


def _scaled(ctx: Any, factor: float) -> Any:
    """``ctx`` with every stage's N (its own, N_swing or N) times ``factor``."""
    opt = ctx.scenario.optimizer
    return replace(ctx, scenario=replace(ctx.scenario, optimizer=replace(opt, N_scale=opt.N_scale * factor)))


def check_grid(ctx: Any, stage: Any, start: Any, res: StageResult, warm: bool = True,
               other: StageResult | None = None) -> StageResult:
    """Plan ``stage`` again at 2N (or N/2) from ``start`` and fill ``res.grid_error_estimate``
    (``warm``: the N/2 plan's SQP starts from ``res``, :func:`coarse_warm_start`).  ``other``: the
    N/2 plan when it was planned first (:func:`plan_coarse_first`); it is planned again here, as
    above, where it was not the same method's as ``res`` (a fixed point run on one grid and not on
    the other), so that the estimate compares one method's optima."""
    opt = ctx.scenario.optimizer
    reference = opt.grid_reference
    if reference == "half":
        if res.N % 2 or res.N < 4:
            raise InputError(f"grid_reference = \"half\" needs an even N >= 4, got {res.N}", stage=res.name,
                             key="optimizer.N")
        other_N = res.N // 2
    else:
        other_N = 2 * res.N
    if other is not None and (reference != "half" or other.N != other_N or other.method != res.method
                              or (other.fixed_point_joule_energy_J is None) != (res.fixed_point_joule_energy_J is None)):
        other = None  # (not the same method's optimum: planned again from the N plan, as below)
    if other is None:
        optimised = any(js.role == "independent" for js in res.joints)
        start_from = coarse_warm_start(res, ctx.motor.K_m) if (warm and reference == "half" and optimised) else None
        with warm_started(start_from), reference_plan():
            other, _ = stage.plan(_scaled(ctx, other_N / res.N), start)
    e_n, e_o = joule(res), joule(other)
    if reference == "half":
        rel = abs(e_n - e_o) / max(abs(e_n), 1e-300)
    else:
        rel = abs(e_o - e_n) / max(abs(e_o), 1e-300)
    ok = rel <= opt.grid_tolerance
    res.grid_error_estimate = {"N": res.N, "joule_J": e_n, "reference": reference, "N_reference": other.N,
                               "joule_reference_J": e_o, "relative_change": rel, "tolerance": opt.grid_tolerance,
                               "within_tolerance": ok}
    if reference == "double":  # the keys of the 2N check, kept for readers of older files
        res.grid_error_estimate.update({"N_fine": other.N, "joule_fine_J": e_o})
    if not ok:
        res.converged = False
        res.notes.append(f"grid: the Joule loss moves {100 * rel:.3g} % between N = {min(res.N, other.N)} and "
                         f"{max(res.N, other.N)} (> grid_tolerance {100 * opt.grid_tolerance:.3g} %): "
                         "not converged in the grid")
    return res
