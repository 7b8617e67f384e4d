"""A planned stage's books: its energy balance per motor, the battery's side through the
drive, which constraints decide the optimum, and the constraints the optimiser used (so that
another tool can re-solve the stage).  Filled by :func:`account_stage`, one call from each stage.

Tolerances of the active-set count (:data:`ACTIVE_TOLERANCE`): a row counts as active when the
solution is within 1e-6 of its bound in the row's unit (rad, A, V); via-points are equalities,
always active.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..mechanics.drive import DriveParams, battery_draw
from ..mechanics.energy_balance import interval_electrical, joint_energy, sum_energies
from ..optimise.solution import StageSolution
from ..optimise.stage_result import StageResult
from ..robot.params import Battery, MotorParams

#: Distance to a bound [rad, A, V] below which a row of the solution counts as active.
ACTIVE_TOLERANCE = {"window_rad": 1e-6, "current_A": 1e-6, "voltage_V": 1e-6, "total_current_A": 1e-6,
                    "clearance_m": 1e-6}


def account_stage(res: StageResult, sol: StageSolution, motor: MotorParams, r: float, drive: DriveParams,
                  battery: Battery = Battery()) -> None:
    """Fill ``res.energy_balance``, ``res.battery``, ``res.active_constraints`` and
    ``res.constraints`` from the stage's joint series, holding series and the solved problem."""
    account_energy(res, motor, r, drive, battery)
    info = getattr(sol, "drive_info", None)  # set by kamambare.gait.drive_solve
    if info is not None:
        res.energy_balance["drive_solve"] = dict(info)
    res.active_constraints, res.constraints = active_constraints(sol)


def account_energy(res: StageResult, motor: MotorParams, r: float, drive: DriveParams,
                   battery: Battery = Battery()) -> None:
    """Fill ``res.energy_balance`` and ``res.battery`` from the stage's joint series and its
    holding series (all the stage's motors: a stage made of two solved problems — two legs
    swinging at once — is accounted here once, on its merged series)."""
    dt = res.step  # Δt [s]; (N,) Δt_j on a graded grid
    per_joint = {}
    e_int = []
    for js in res.joints:
        js.tau_drive = (motor.K_m * np.asarray(js.current) - np.asarray(js.u)) / r
        e = joint_energy(js.theta, js.dtheta, js.u, js.tau_load, js.current, js.voltage, motor, r, dt, drive,
                         zoh_path=(js.role == "independent"))
        per_joint[js.name] = e.as_dict()
        e_int.append(interval_electrical(js.current, js.theta, motor, r, dt))
    stage = sum_energies([_from_dict(d) for d in per_joint.values()]) if per_joint else {}
    hold = np.zeros((res.N, 0)) if res.holding_current is None else np.asarray(res.holding_current, float)
    hold_e = motor.R_a * hold**2 * (dt if np.ndim(dt) == 0 else dt[:, None])  # a static motor: V = R_a i, all Joule loss
    moving = np.array(e_int).T if e_int else np.zeros((res.N, 0))
    draw = battery_draw(np.hstack([moving, hold_e]), dt, drive, battery.voltage)
    moving_draw = battery_draw(moving, dt, drive, battery.voltage)
    res.energy_balance = {
        "stage": stage,
        "holding_electrical_J": float(hold_e.sum()),
        "joints": per_joint,
    }
    res.battery = {
        "energy_J": draw.energy_J,
        "charge_Ah": draw.charge_Ah,
        "share": draw.charge_Ah / battery.capacity_Ah,
        "moving_energy_J": moving_draw.energy_J,
        "bridge_loss_J": draw.bridge_loss_J,
        "regeneration_lost_J": draw.regeneration_lost_J,
        "peak_current_A": draw.peak_current_A,
        "voltage_V": battery.voltage,
    }


def _from_dict(d: dict[str, float]):  # type: ignore[no-untyped-def]
    from ..mechanics.energy_balance import JointEnergy

    return JointEnergy(**d)


def active_constraints(sol: StageSolution) -> tuple[dict[str, Any], dict[str, Any]]:
    """(counts of active rows by class, every constraint the optimiser used) for a solution.

    Classes: window (θ at t_1..t_N at θ̌ or θ̂), current (|i_a| at I_max), voltage (|V_a| at
    V_max), total_current (Σ|i_a| at the cap), via_point (equalities), clearance (the gripper's
    height at its required value, :mod:`kamambare.optimise.path_constraint` rows)."""
    from ..optimise.path_constraint import PathRows

    p = sol.problem
    tol = ACTIVE_TOLERANCE
    th = sol.theta[1:]
    counts = {"window": 0, "current": 0, "voltage": 0, "total_current": 0, "clearance": 0, "via_point": 0}
    rows = {"window": th.size, "current": sol.current.size, "voltage": sol.voltage.size,
            "total_current": sol.current.shape[0] if p.total_current_cap is not None else 0,
            "clearance": 0, "via_point": 0}
    joints = []
    for b, js in enumerate(p.joints):
        counts["window"] += int(np.sum((th[:, b] - js.theta_min <= tol["window_rad"])
                                       | (js.theta_max - th[:, b] <= tol["window_rad"])))
        counts["current"] += int(np.sum(js.I_max - np.abs(sol.current[:, b]) <= tol["current_A"]))
        counts["voltage"] += int(np.sum(p.vmax - np.abs(sol.voltage[:, b]) <= tol["voltage_V"]))
        counts["via_point"] += len(js.via_points)
        rows["via_point"] += len(js.via_points)
        joints.append({"name": js.name, "theta0": js.theta0, "theta_target": js.theta_target,
                       "theta_min": js.theta_min, "theta_max": js.theta_max, "I_max": js.I_max,
                       "via_points": [[int(k), float(v)] for k, v in js.via_points]})
    paths = PathRows(p.path_constraints, p.N, len(p.joints), p.name)
    if paths:
        slack = paths.slack(paths.evaluate(th))
        rows["clearance"] = int(slack.size)
        counts["clearance"] = int(np.sum(slack <= tol["clearance_m"]))
    if p.total_current_cap is not None:
        counts["total_current"] = int(np.sum(p.total_current_cap - np.abs(sol.current).sum(axis=1)
                                             <= tol["total_current_A"]))
    active = {"counts": counts, "rows": rows, "tolerance": dict(tol)}
    used = {"N": int(p.N), "t_f": float(p.t_f), "grid": p.grid.to_list(), "r": float(p.r), "V_max_V": float(p.vmax),
            "total_current_cap_A": None if p.total_current_cap is None else float(p.total_current_cap),
            "terminal": "theta(t_N) = theta_target, dtheta(t_N) = 0; start at rest at theta0",
            "joints": joints, "path_constraints": paths.describe()}
    return active, used
