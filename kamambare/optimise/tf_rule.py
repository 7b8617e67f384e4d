"""The thesis's remedy for broken motor limits (§6.5, figs. 6.22–6.23): lengthen t_f.

A stage is planned for t_f; when the plan breaks a limit the optimiser cannot see
(a dependent joint's current or voltage, its position window, the total current
of all the stage's motors) or the optimiser finds no motion within the limits
(:class:`~kamambare.errors.LimitsError`), t_f is multiplied by ``growth`` (1.25)
and the stage planned again, up to ``max_factor`` (4) times the requested t_f.
Every step is recorded; past the cap a LimitsError names the stage, the joint and
the binding limit of the last attempt.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, TypeVar

import numpy as np

from .. import progress
from ..errors import InputError, LimitsError
from .stage_result import JointSeries

T = TypeVar("T")


@dataclass(frozen=True)
class Violation:
    """A broken limit: which joint (or "all motors"), which limit, the peak and the bound
    (in the limit's unit: A, V or rad), and the sentence that says so."""

    joint: str
    limit: str
    peak: float
    bound: float
    message: str


def dependent_violation(js: JointSeries, V_max: float) -> Violation | None:
    """A dependent joint's first broken limit (current, voltage, position window), or None."""
    i_peak = float(np.max(np.abs(js.current)))
    if i_peak > js.I_max * (1 + 1e-9):
        return Violation(js.name, "current", i_peak, js.I_max,
                         f"dependent joint {js.name}: current {i_peak:.3f} A exceeds I_max {js.I_max:g} A")
    v_peak = float(np.max(np.abs(js.voltage)))
    if v_peak > V_max * (1 + 1e-9):
        return Violation(js.name, "voltage", v_peak, V_max,
                         f"dependent joint {js.name}: voltage {v_peak:.3f} V exceeds V_max {V_max:g} V")
    lo, hi = float(np.min(js.theta)), float(np.max(js.theta))
    if lo < js.theta_min - 1e-9 or hi > js.theta_max + 1e-9:
        peak, bound = (lo, js.theta_min) if lo < js.theta_min - 1e-9 else (hi, js.theta_max)
        return Violation(js.name, "position window", peak, bound,
                         f"dependent joint {js.name}: angle leaves its window [{js.theta_min:.4f}, "
                         f"{js.theta_max:.4f}] rad (range reached [{lo:.4f}, {hi:.4f}])")
    return None


def total_current_violation(total: np.ndarray, cap: float, t_f: float) -> Violation | None:
    """The stage's total current Σ |i| (N,) [A] at t_1..t_N against its cap, or None."""
    j = int(np.argmax(total))
    if total[j] <= cap * (1 + 1e-9):
        return None
    return Violation("all motors", "total current cap", float(total[j]), cap,
                     f"total current {total[j]:.3f} A at t = {(j + 1) * t_f / total.size:.3g} s exceeds the "
                     f"stage cap {cap:g} A")


def with_t_f_rule(t_f: float, attempt: Callable[[float], tuple[T, Violation | None]], stage: str,
                  growth: float = 1.25, max_factor: float = 4.0) -> tuple[T, float, list[dict]]:
    """Plan with the t_f rule: ``attempt(t_f)`` returns (plan, the limit it breaks or None),
    or raises LimitsError when the optimiser finds no motion within the limits.

    Returns (plan, t_f used [s], extensions); each extension is
    ``{"t_f_from", "t_f", "joint", "limit", "peak", "bound", "reason"}`` (peak and bound
    are None when the optimiser found no motion at all).
    """
    if not growth > 1.0:
        raise InputError(f"t_f growth factor must be > 1, got {growth}", stage=stage)
    t_f0 = t_f = float(t_f)
    extensions: list[dict] = []
    while True:
        last_error: LimitsError | None = None
        try:
            value, why = attempt(t_f)
        except LimitsError as exc:
            last_error = exc
            why = Violation(str(exc.context.get("joint", "?")), str(exc.context.get("limit", "?")),
                            float("nan"), float("nan"), exc.message)
        if why is None:
            return value, t_f, extensions
        t_next = t_f * growth
        if t_next > t_f0 * max_factor * (1 + 1e-12):
            context = dict(last_error.context) if last_error is not None else {"joint": why.joint,
                                                                               "limit": why.limit}
            context.pop("stage", None)
            raise LimitsError(
                f"{why.message}; lengthening t_f from {t_f0:g} s to {t_f:g} s (×{growth:g} a step, at most "
                f"×{max_factor:g}) did not meet it", stage=stage, **context)
        finite = np.isfinite(why.peak)
        extensions.append({"t_f_from": t_f, "t_f": t_next, "joint": why.joint, "limit": why.limit,
                           "peak": why.peak if finite else None, "bound": why.bound if finite else None,
                           "reason": why.message})
        progress.stage_event(stage, f"t_f {t_f:g} s → {t_next:g} s: {why.message}")
        t_f = t_next
