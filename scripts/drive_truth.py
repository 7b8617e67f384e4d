"""A stage's Joule loss under the drive model against the continuous-time loss of the same plan.

    python scripts/drive_truth.py STAGE N [N ...] [--load-point midpoint|end] [--switch-nodes K] [--ideal]
                                  [--grid '[[0.9, 0.5], [0.1, 0.5]]']

Plans stage STAGE of the default scenario (from its planned start; every stage's N set to N) under
the RS-540 / 70103 drive (``--ideal``: the ideal drive) and prints the plan's Joule loss of its moving
motors, its change from the previous N, and the same plan's loss in continuous time: on every
interval the exact ZOH path of the independent joints from the interval's start (12 Gauss–Legendre
nodes), the stage's own load at each node (a support stage: the closure and the contact distribution
there, the dependent motors' currents from their motion at the node), the exact switching map of the
gearbox at each node's own speed, Σ ∫ R_a i(t)² dt.  The plan's model holds one current per interval;
the difference is its quadrature error (README, "The drive", *Where in the interval*).
``--grid``: the stage's time grid (JSON, kamambare.optimise.time_grid; default uniform): each interval's
nodes then span its own Δt_j.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import json

import numpy as np

import kamambare.gait.support as support_mod
import kamambare.gait.swing as swing_mod
from kamambare.gait.planner import stage_with_start
from kamambare.gait.scenario import default_scenario
from kamambare.mechanics.drive import DriveParams, drive_torque
from kamambare.mechanics.loads import dependent_currents
from kamambare.mechanics.motor import zoh, zoh_intervals
from kamambare.optimise.time_grid import TimeGrid


def continuous_joule(sol, problem, load, drive, nodes: int = 12) -> float:  # type: ignore[no-untyped-def]
    m, r, dt = problem.motor, problem.r, problem.step  # Δt, or (N,) Δt_j on a graded grid
    graded = np.ndim(dt) == 1
    xg, wg = np.polynomial.legendre.leggauss(nodes)
    th0, dth0 = sol.theta[:-1] / r, sol.dtheta[:-1] / r
    total = 0.0
    for x, wq in zip(xg, wg):
        w = 0.5 * dt * wq
        if graded:
            A, B = zoh_intervals(m, 0.5 * dt * (x + 1.0))
            A, B = A.transpose(1, 2, 0)[:, :, :, None], B.T[:, :, None]  # (2, 2, N, 1), (2, N, 1)
            w = w[:, None]
        else:
            A, B = zoh(m, 0.5 * dt * (x + 1.0))
        thm = A[0, 0] * th0 + A[0, 1] * dth0 + B[0] * sol.u
        dthm = A[1, 0] * th0 + A[1, 1] * dth0 + B[1] * sol.u
        ddthm = (sol.u - m.B_m * dthm) / m.J_m
        x3 = (r * thm, r * dthm, r * ddthm)
        wd = getattr(load, "with_dependent", None)
        tau, dep = wd(*x3) if wd is not None else (load.torques(*x3), None)
        i = (sol.u + r * drive_torque(tau, r * dthm, drive)[0]) / m.K_m
        total += m.R_a * float((w * i * i).sum())
        if dep is not None and sol.dependent_current is not None:
            idep = dependent_currents(replace(dep, tau=drive_torque(dep.tau, dep.dtheta, drive)[0]), m, r)[0]
            total += m.R_a * float((w * idep * idep).sum())
    return total


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("stage")
    ap.add_argument("N", nargs="+", type=int)
    ap.add_argument("--load-point", default="midpoint", choices=("midpoint", "end"))
    ap.add_argument("--switch-nodes", type=int, default=1)
    ap.add_argument("--ideal", action="store_true")
    ap.add_argument("--grid", default='"uniform"', help="the stage's time grid, JSON (kamambare.optimise.time_grid)")
    a = ap.parse_args()
    grid = TimeGrid.parse(json.loads(a.grid))
    drive = DriveParams.ideal() if a.ideal else DriveParams(load_point=a.load_point, switch_nodes=a.switch_nodes)
    base = replace(default_scenario(), drive=drive)
    grab: dict = {}
    for mod in (swing_mod, support_mod):
        real = mod._solve

        def spy(problem, load, ctx, real=real):  # type: ignore[no-untyped-def]
            sol = real(problem, load, ctx)
            grab.update(problem=problem, load=load, sol=sol)
            return sol
        mod._solve = spy
    prev = None
    for N in a.N:
        sc = replace(base, optimizer=replace(base.optimizer, N=N, N_swing=None, grid_check=False),
                     stages=tuple(replace(s, N=None, grid=grid) for s in base.stages))
        ctx, stage, start = stage_with_start(sc, a.stage)
        t0 = time.perf_counter()
        res, _ = stage.plan(ctx, start)
        plan = res.energy_balance["stage"]["joule_J"]
        truth = continuous_joule(grab["sol"], grab["problem"], grab["load"], drive)
        change = f"{100 * (plan - prev) / prev:+.2f} %" if prev else "—"
        print(f"{a.stage} N = {N}: plan {plan:.5f} J (change {change}), continuous time {truth:.5f} J, "
              f"plan − continuous {100 * (plan - truth) / truth:+.2f} %, converged {res.converged}, "
              f"{time.perf_counter() - t0:.1f} s", flush=True)
        prev = plan


if __name__ == "__main__":
    main()
