"""Holding is a limit like any other: the currents of the motors that hold still during a stage
(the gripping legs while a leg swings, the legs locked in the air while the platform moves)
are checked against the motor bound and the stage's total-current cap.

A breach is an :class:`~kamambare.errors.LimitsError` (exit 3) naming stage, leg, joint and
time.  Unlike a moving joint's peak, a static hold's current does not depend on t_f (the torque
is the configuration's gravity load), so lengthening t_f cannot help: the message says so.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..errors import LimitsError


def check_holding(stage: str, names: Sequence[str], current: np.ndarray, I_max: Sequence[float],
                  dt: float | np.ndarray, total_cap: float | None = None) -> None:
    """Raise LimitsError when a holding motor's |i| [A] exceeds its I_max [A] at some sample
    t_j = j Δt (j = 1..N), or when the holding motors alone exceed ``total_cap`` [A].
    ``dt`` [s]: Δt, or on a graded grid the sample times t_1..t_N (N,) themselves.

    names: joint names ("leg3_q2"), one per column of ``current`` (N, m)."""
    i = np.abs(np.asarray(current, float))
    if i.size == 0:
        return

    def at(j: int) -> float:  # t_j [s] of sample row j (t_1 at row 0)
        return float((j + 1) * dt) if np.ndim(dt) == 0 else float(np.asarray(dt)[j])

    lim = np.asarray(I_max, float)[None, :]
    over = i - lim
    if np.any(over > 0.0):
        j, c = np.unravel_index(int(np.argmax(over)), over.shape)
        name = names[c]
        raise LimitsError(
            f"holding current {i[j, c]:.4g} A exceeds I_max {lim[0, c]:.4g} A at t = {at(j):.4g} s; "
            f"a static hold does not get cheaper with a longer t_f (its torque is the stance's load): change "
            f"the stance, the gear ratio or the drive (efficiency_driven)",
            stage=stage, leg=_leg(name), joint=name, limit="I_max (holding)")
    if total_cap is not None:
        total = i.sum(axis=1)
        j = int(np.argmax(total))
        if total[j] > total_cap:
            worst = int(np.argmax(i[j]))
            raise LimitsError(
                f"the holding motors alone draw {total[j]:.4g} A > the total-current cap {total_cap:.4g} A at "
                f"t = {at(j):.4g} s (largest: {names[worst]} {i[j, worst]:.4g} A); a longer t_f does not "
                f"lower a static hold", stage=stage, leg=_leg(names[worst]), joint=names[worst],
                limit="total current (holding)")


def _leg(name: str) -> int | None:
    try:
        return int(name.split("_")[0][3:])
    except (ValueError, IndexError):
        return None


def check_stage_holding(res, names: Sequence[str], grounded: Sequence[int], limits) -> None:  # type: ignore[no-untyped-def]
    """:func:`check_holding` for a planned stage ``res`` (its ``holding_current``): a gripping
    leg's motors against ``limits.I_max_support_A``, a leg's in the air against
    ``limits.I_max_swing_A``, all of them against ``limits.total_current_stage_A``."""
    if res.holding_current is None:
        return
    I_max = [limits.I_max_support_A if _leg(nm) in grounded else limits.I_max_swing_A for nm in names]
    check_holding(res.name, names, res.holding_current, I_max, res.dt if res.uniform else res.times[1:],
                  limits.total_current_stage_A)
