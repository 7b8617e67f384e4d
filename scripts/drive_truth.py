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
the difference is its quadrature error (docs/drive-and-grid.md, *Where in the interval*).
``--grid``: the stage's time grid (JSON, kamambare.optimise.time_grid; default uniform): each interval's
nodes then span its own Δt_j.  Also printed: the dash's onset (to place an onset window, docs/drive-and-grid.md,
*Stage I's grid convergence*) and every smoothing speed's solve; ``--omega``, ``--rest-speed``,
``--omega-min`` change the drive's continuation, ``--warm`` starts every drive solve from a ``--dump``.
``--prolong``: each N that doubles the one before is planned as the planner's 2N plan
(:func:`kamambare.gait.grid.plan_double`): from the previous plan prolonged onto the split grid (each
interval's current on both halves) at its accepted smoothing speed, instead of cold; e.g.
``drive_truth.py I 100 200 400 --prolong --grid '<stage I's derived grid>'`` plans 100 cold (the adaptive
grid's last level), 200 from it (the planner's N plan) and 400 from 200.  (The planner's own grid check is
this 2N plan under the packaged default, ``grid_reference = "double"``: ``scripts/grid_table.py`` prints it for
every stage from a results.json.  This script plans N cold unless ``--prolong`` chains it, so its N plans of the
swings can differ from the planner's, which start from N/2.)
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import numpy as np

import kamambare.gait.support as support_mod
import kamambare.gait.swing as swing_mod
from kamambare.gait.drive_solve import prolonged_start
from kamambare.gait.grid import fine_warm_start
from kamambare.gait.planner import stage_with_start
from kamambare.gait.scenario import default_scenario
from kamambare.gait.stage import warm_started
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
    ap.add_argument("--omega", type=float, default=None,
                    help="one smoothing speed ω [rad/s] (smoothing_start = smoothing_speed_rad_s = ω): compare at fixed ω")
    ap.add_argument("--rest-speed", type=float, default=None,
                    help="the exact model's rest band [rad/s] (DriveParams.rest_speed, default 1e-3)")
    ap.add_argument("--omega-min", type=float, default=None,
                    help="the continuation's smallest ω [rad/s] (DriveParams.smoothing_speed_rad_s)")
    ap.add_argument("--dump", default=None, help="write each plan's times, currents and speeds to DUMP_N<N>.npz")
    ap.add_argument("--warm", default=None,
                    help="a --dump .npz of the same stage on a nested grid: every drive solve starts from its currents "
                         "(merged by the mean of consecutive intervals, or repeated), to tell a local optimum from the grid")
    ap.add_argument("--prolong", action="store_true",
                    help="plan each N that doubles the previous one from that plan's prolongation (kamambare.gait.grid.plan_double)")
    a = ap.parse_args()
    if a.warm:
        import kamambare.gait.drive_solve as ds
        real_banded = ds.solve_coupled_banded
        fine_u = np.load(a.warm)["u"]  # the net rotor torques [N m]

        def warm_banded(problem, load, W0=None, **kw):  # type: ignore[no-untyped-def]
            n = np.shape(W0)[0]
            fine_w = fine_u / problem.motor.K_m  # w = u / K_m [A], as StageSolution.w
            f = fine_w.shape[0]
            W = fine_w.reshape(n, f // n, -1).mean(axis=1) if f >= n else np.repeat(fine_w, n // f, axis=0)
            print(f"    warm start: {f} -> {n} intervals", flush=True)
            return real_banded(problem, load, W0=W.reshape(np.shape(W0)), **kw)
        ds.solve_coupled_banded = warm_banded
    grid = TimeGrid.parse(json.loads(a.grid))
    fixed = {} if a.omega is None else {"smoothing_start": a.omega, "smoothing_speed_rad_s": a.omega}
    if a.rest_speed is not None:
        fixed["rest_speed"] = a.rest_speed
    if a.omega_min is not None:
        fixed["smoothing_speed_rad_s"] = a.omega_min
    drive = DriveParams.ideal() if a.ideal else DriveParams(load_point=a.load_point, switch_nodes=a.switch_nodes,
                                                            **fixed)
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
    prev_res = None
    for N in a.N:
        sc = replace(base, optimizer=replace(base.optimizer, N=N, N_swing=None, grid_check=False),
                     stages=tuple(replace(s, N=None, grid=grid) for s in base.stages))
        ctx, stage, start = stage_with_start(sc, a.stage)
        t0, c0 = time.perf_counter(), time.process_time()
        if a.prolong and prev_res is not None and N == 2 * prev_res.N:  # as kamambare.gait.grid.plan_double
            print(f"    from the N = {prev_res.N} plan prolonged", flush=True)
            with warm_started(fine_warm_start(prev_res, ctx.motor.K_m)), prolonged_start():
                res, _ = stage.plan(ctx, start)
        else:
            res, _ = stage.plan(ctx, start)
        cpu = time.process_time() - c0
        plan = res.energy_balance["stage"]["joule_J"]
        truth = continuous_joule(grab["sol"], grab["problem"], grab["load"], drive)
        change = f"{100 * (plan - prev) / prev:+.2f} %" if prev else "—"
        print(f"{a.stage} N = {N}: plan {plan:.5f} J (change {change}), continuous time {truth:.5f} J, "
              f"plan − continuous {100 * (plan - truth) / truth:+.2f} %, converged {res.converged}, "
              f"{time.perf_counter() - t0:.1f} s wall, {cpu:.1f} s CPU", flush=True)
        sol_, pr_ = grab["sol"], grab["problem"]
        t_ = np.concatenate([[0.0], np.cumsum(np.broadcast_to(np.asarray(pr_.step, float), (len(sol_.u),)))])
        sp_ = np.abs(sol_.dtheta).max(axis=1)  # the fastest independent joint [rad/s]
        jp = int(np.argmax(sp_))
        slow = np.where(sp_[:jp] < 0.02 * sp_[jp])[0]
        if len(slow):  # where the dash starts: the last sample below 2 % of the peak speed before the peak
            print(f"    dash onset ≈ {t_[slow[-1]]:.3f} s (the last sample below 2 % of the peak {sp_[jp]:.3g} rad/s "
                  f"at {t_[jp]:.3f} s), intervals there {np.diff(t_)[min(slow[-1], len(sol_.u) - 1)]:.4g} s", flush=True)
        info = getattr(grab["sol"], "drive_info", None)
        if info:
            for st in info["continuation"]:
                print(f"    ω = {st['omega_rad_s']:.4g} rad/s: {st['iterations']} iterations, converged "
                      f"{st['converged']}, smooth {st['joule_J']:.5f} J, exact {st['exact_model_joule_J']:.5f} J "
                      f"({100 * st['smoothing_relative_error']:.3f} %), {st['stop']}", flush=True)
        if a.dump:
            sol, pr = grab["sol"], grab["problem"]
            cur = sol.current if sol.dependent_current is None else np.hstack([sol.current, sol.dependent_current])
            dts = np.broadcast_to(np.asarray(pr.step, float), (len(sol.u),))
            np.savez(f"{a.dump}_N{N}.npz", dts=dts, current=cur, theta=sol.theta, dtheta=sol.dtheta,
                     u=sol.u, plan=plan, truth=truth, R_a=pr.motor.R_a)
        prev, prev_res = plan, res


if __name__ == "__main__":
    main()
