#!/usr/bin/env python3
"""Benchmark: a drive stage's 2N plan (the grid check of ``grid_reference = "double"``,
:func:`kamambare.gait.grid.plan_double`) with Gauss–Newton first and with the secant model from the start.

Per mode it plans the stage's N plan as the planner does (stage I of the packaged default: its adaptive
grid's N/2 plans, then N), then the 2N plan from it:

* ``gauss_newton``: the SQP's Gauss–Newton model until a step ≤ 1e-3 A (the model before
  ``SECANT_FROM_START``; ``secant_from_start(False)``);
* ``secant``: the structured secant model from the first iteration (the packaged default,
  :data:`kamambare.gait.drive_solve.SECANT_FROM_START`; ``secant_from_start(True)``).

With ``--tight`` each mode also runs without the acceptable stop (``ACCEPTABLE = (50, 1e-10)``, up to
``--cap`` iterations per smoothing speed: :func:`tight_stop`), to see where its iterates go: to a first-order KKT point, or still falling.
Per run it prints the N plan's Joule loss and CPU time, and the 2N plan's SQP iterations, the line
search's trial points per iteration (α = 1 first, halved), its CPU time [s] (``time.process_time``, one
BLAS thread), its Joule loss (the smooth model's, the reported one) and the exact switching model's [J],
the change from N, and the SQP's stop ("not planned" where it did not converge).  Measured under load
(stage I): gauss_newton N 9.577392 J in 21.9 s CPU, 2N 317 iterations of 5.75 trial points in 86.1 s, 9.499580 J,
−0.819 %; secant N 9.470357 J in 24.5 s, 2N 20 iterations of 3.15 in 4.4 s, 9.469932 J, −0.004 %.  (Gauss–
Newton's 2N plan from the secant's N plan does not converge in 450 iterations, and its cold path fails.)
With the N plan from its N/2 plan one smoothing speed wider (``drive_solve.WARM_WIDER``; against the code
before in the same minutes, under load): secant N 9.467711 J in 13.5 s (was 9.470357 J in 17.4 s), 2N 16
iterations of 1.94 in 1.7 s (was 20 of 3.15 in 2.9 s), 9.467836 J, +0.001 %.
With ``--phases`` it instead prints where a stage's chain spends its time, plan by plan as the planner plans
it (the adaptive grid's N/2 levels, or the cold N/2 plan; the N plan; the 2N plan): per drive solve (each
smoothing speed ω, and the ideal-drive solve that starts a cold path) the SQP iterations, CPU [s], the load
evaluations without / with derivatives and their CPU, the local Jacobians' and the QP subproblems' CPU, PIQP
solves and iterations, the Joule loss and the SQP's stop (:func:`phases`; session 9, drivestage: stage I of
the packaged default ≈ 34 s CPU under load — levels 1.8 / 3.8 / 8.3 s, N plan 17.1 s (118 iterations at
6.25e-3 rad/s, 21 at 3.125e-3), 2N plan 3.4 s —, the support load ≈ 70 % of every solve).
Usage:

    python benchmarks/bench_double_plan.py [--stage I] [--modes gauss_newton secant] [--tight] [--cap 1500]
    python benchmarks/bench_double_plan.py --phases [--stage I] [--N 200] [--drive-curvature on|off]

The columns: ``k`` SQP iterations, ``evals`` / ``+der`` load evaluations without / with derivatives,
``load`` / ``jac`` / ``QPs`` their CPU and the subproblems', ``PIQP`` PIQP solves of the whole QP,
``rel`` relaxed PIQP solves whose point was taken / made (:data:`kamambare.optimise.banded_sqp.RELAXED_ROWS`),
``its`` PIQP's iterations in all, ``KKT`` QDLDL KKT solves, ``warm`` repairs of the previous step's active set.
Session 11 (swing2n), swing IV (l=1) under load: its 2N plan (N = 800, 18 SQP iterations) 5.19 s CPU, 15
whole-QP PIQP solves (each after a relaxed one whose point violated the clearance row at t_(N−1)), 630 PIQP
iterations → ≈ 2.5 s, 1 whole-QP solve and 11 relaxed ones carrying that row, the same iterates to the bit
(docs/speed.md, *Session 11: swing2n*).

``--drive-curvature on``: a support stage's drive solves give the SQP the smooth drive map's own curvature
beside its secant (:data:`kamambare.gait.drive_solve.DRIVE_CURVATURE`, on by default; session 10, drivecurv:
stage I's chain 29.1 → 17.1 s CPU under load, every level and the N plan at KKT points, its N plan
9.467711 → 9.470978 J).
"""

from __future__ import annotations

import argparse
import contextlib
import time
from collections.abc import Iterator


@contextlib.contextmanager
def tight_stop(cap: int) -> Iterator[None]:
    """Within the block the drive's solves run without the acceptable stop (``ACCEPTABLE = (50, 1e-10)``)
    and the 2N plan's warm solves up to ``cap`` iterations per smoothing speed: ``plan_double`` calls
    ``kamambare.gait.grid.prolonged_start()`` (its own name for it), which is replaced by
    ``prolonged_start(cap)`` (setting the context manager's ``__defaults__``, as before, had no effect:
    the cap stayed PROLONGED_MAX_ITERATIONS)."""
    import kamambare.gait.drive_solve as ds
    from kamambare.gait import grid

    saved = ds.ACCEPTABLE, grid.prolonged_start
    ds.ACCEPTABLE = (50, 1e-10)
    grid.prolonged_start = lambda: ds.prolonged_start(cap)
    try:
        yield
    finally:
        ds.ACCEPTABLE, grid.prolonged_start = saved


def phases(name: str, N: int | None = None, out=print) -> list[dict]:  # type: ignore[no-untyped-def]
    """The per-phase breakdown of ``--phases`` for stage ``name`` of the packaged default (its ``[optimizer]``
    N scaled to ``N`` where given): the rows it prints, one a solve, as dicts (for the tests)."""
    from dataclasses import replace

    import kamambare.gait.drive_solve as ds
    import kamambare.optimise.banded_sqp as bsqp
    from kamambare.gait import grid as G
    from kamambare.gait.planner import stage_with_start
    from kamambare.gait.scenario import default_scenario
    from kamambare.optimise.threads import single_thread_blas

    rows: list[dict] = []
    phase = ["?"]
    acc = {"eval": 0, "eval_d": 0, "t_eval": 0.0, "t_jac": 0.0, "t_sub": 0.0}
    patches: list[tuple[object, str, object]] = []

    def patch(obj: object, attr: str, wrap) -> None:  # type: ignore[no-untyped-def]
        real = getattr(obj, attr)
        patches.append((obj, attr, real))
        setattr(obj, attr, wrap(real))

    def timed(key: str, count: str | None = None):  # type: ignore[no-untyped-def]
        def wrap(real):  # type: ignore[no-untyped-def]
            def inner(self, *a, **k):  # type: ignore[no-untyped-def]
                t0 = time.process_time()
                try:
                    return real(self, *a, **k)
                finally:
                    acc[key] += time.process_time() - t0
                    if count is not None:
                        acc[count if not k.get("derivatives") else count + "_d"] += 1
            return inner
        return wrap

    def solve_wrap(real, label: str = ""):  # type: ignore[no-untyped-def]
        def inner(problem, load, *a, **k):  # type: ignore[no-untyped-def]
            before, t0 = dict(acc), time.process_time()
            sol = real(problem, load, *a, **k)
            st = sol.fixed_point_info.get("sqp_stats", {})
            rows.append({"phase": phase[0] + label, "N": problem.N, "omega": getattr(load, "omega", None),
                         "iterations": int(sol.iterations), "cpu_s": time.process_time() - t0,
                         **{key: acc[key] - before[key] for key in acc},
                         "piqp": st.get("piqp_solves"), "piqp_iterations": st.get("piqp_iterations"),
                         "piqp_relaxed": st.get("piqp_relaxed_solves"), "piqp_relaxed_used": st.get("piqp_relaxed_used"),
                         "kkt": st.get("kkt_ldl"), "warm_repairs": st.get("warm_repairs"),
                         "joule_J": float(sol.energy.joule_J), "stop": sol.notes[-1] if sol.notes else ""})
            return sol
        return inner

    patch(ds, "solve_coupled_banded", solve_wrap)
    # (the ideal-drive solve: kamambare.optimise.coupled imports the banded SQP's at its call)
    patch(bsqp, "solve_coupled_banded", lambda real: solve_wrap(real, " (ideal drive)"))
    patch(bsqp.BandedSQP, "evaluate", timed("t_eval", "eval"))
    patch(bsqp.BandedSQP, "local_jacobian", timed("t_jac"))
    patch(bsqp.BandedSQP, "subproblem", timed("t_sub"))

    def refine_wrap(real):  # type: ignore[no-untyped-def]
        def inner(plan, N, *a, **k):  # type: ignore[no-untyped-def]
            level = [0]

            def plan2(grid):  # type: ignore[no-untyped-def]
                phase[0] = f"adaptive level {level[0]}"
                level[0] += 1
                return plan(grid)
            return real(plan2, N, *a, **k)
        return inner

    patch(G, "refine_onset", refine_wrap)
    try:
        sc = default_scenario()
        if N is not None:
            sc = replace(sc, optimizer=replace(sc.optimizer, N_scale=N / sc.optimizer.N))
        ctx, stage, start = stage_with_start(sc, name)
        totals: dict[str, float] = {}
        with single_thread_blas():
            t0 = time.process_time()
            if G.is_adaptive(ctx, stage):
                stage, other, _ = G.adaptive_grid(ctx, stage, start)
                totals["adaptive grid (N/2 plans)"] = time.process_time() - t0
            else:
                phase[0] = "N/2 plan"
                with G.warm_started(None), G.reference_plan():
                    other, _ = stage.plan(G._scaled(ctx, 0.5), start)
                totals["N/2 plan"] = time.process_time() - t0
            phase[0] = "N plan"
            t0 = time.process_time()
            with G.warm_started(G.fine_warm_start(other, ctx.motor.K_m)), ds.from_coarser():
                res, _ = stage.plan(ctx, start)
            totals["N plan"] = time.process_time() - t0
            phase[0] = "2N plan"
            t0 = time.process_time()
            G.plan_double(ctx, stage, start, res)
            totals["2N plan"] = time.process_time() - t0
    finally:
        for obj, attr, real in reversed(patches):
            setattr(obj, attr, real)
    out(f"{'phase':30s} {'N':>4s} {'ω [rad/s]':>9s} {'k':>4s} {'CPU':>6s} {'evals':>5s} {'+der':>5s} {'load':>6s} "
        f"{'jac':>5s} {'QPs':>5s} {'PIQP':>4s} {'rel':>7s} {'its':>5s} {'KKT':>4s} {'warm':>4s} {'E_J [J]':>10s}  stop")

    def cell(v):  # type: ignore[no-untyped-def]
        return "" if v is None else v

    for r in rows:
        w = "ideal" if r["omega"] is None else f"{r['omega']:.4g}"
        rel = "" if r["piqp_relaxed"] is None else f"{r['piqp_relaxed_used']}/{r['piqp_relaxed']}"
        out(f"{r['phase']:30s} {r['N']:4d} {w:>9s} {r['iterations']:4d} {r['cpu_s']:6.2f} {r['eval']:5d} {r['eval_d']:5d} "
            f"{r['t_eval']:6.2f} {r['t_jac']:5.2f} {r['t_sub']:5.2f} {cell(r['piqp']):>4} {rel:>7s} "
            f"{cell(r['piqp_iterations']):>5} {cell(r['kkt']):>4} {cell(r['warm_repairs']):>4} {r['joule_J']:10.6f}  {r['stop'][:60]}")
    out("CPU [s] by plan: " + ", ".join(f"{k} {v:.2f}" for k, v in totals.items()) + f"; in all {sum(totals.values()):.2f}")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stage", default="I")
    ap.add_argument("--modes", nargs="+", default=["gauss_newton", "secant"], choices=("gauss_newton", "secant"))
    ap.add_argument("--tight", action="store_true", help="also run each mode without the acceptable stop")
    ap.add_argument("--cap", type=int, default=1500, help="the iteration cap of the --tight runs")
    ap.add_argument("--phases", action="store_true", help="print where the stage's chain spends its time instead")
    ap.add_argument("--N", type=int, default=None, help="with --phases: the [optimizer] N to scale the stage's N by")
    ap.add_argument("--drive-curvature", choices=("on", "off"), default=None,
                    help="a support stage's drive solves with the drive map's curvature beside the secant "
                         "(drive_solve.DRIVE_CURVATURE; default: the module's)")
    args = ap.parse_args()
    if args.drive_curvature is not None:
        import kamambare.gait.drive_solve as ds

        ds.DRIVE_CURVATURE = args.drive_curvature == "on"
    if args.phases:
        phases(args.stage, args.N)
        return
    import kamambare.gait.drive_solve as ds
    import kamambare.optimise.banded_sqp as bsqp
    from kamambare.errors import NotConvergedError
    from kamambare.gait.grid import (
        exact_joule,
        is_adaptive,
        joule,
        plan_adaptive,
        plan_coarse_first,
        plan_double,
    )
    from kamambare.gait.planner import stage_with_start
    from kamambare.gait.scenario import default_scenario
    from kamambare.optimise.threads import single_thread_blas

    trials = [0]
    real_trial = bsqp.trial_point

    def counted(*a, **k):  # type: ignore[no-untyped-def]
        trials[0] += 1
        return real_trial(*a, **k)

    bsqp.trial_point = counted
    ctx0, stage0, start = stage_with_start(default_scenario(), args.stage)
    print(f"{'mode':12s} {'stop rule':10s} {'E_J N [J]':>11s} {'CPU N':>6s} {'k 2N':>5s} {'trials/k':>8s} "
          f"{'CPU 2N':>7s} {'E_J 2N [J]':>11s} {'exact 2N':>11s} {'N→2N':>8s}  stop")
    runs = [(m, False) for m in args.modes] + ([(m, True) for m in args.modes] if args.tight else [])
    with single_thread_blas():
        for mode, tight in runs:
            with ds.secant_from_start(mode == "secant"):
                ctx, stage = ctx0, stage0
                t0 = time.process_time()
                if is_adaptive(ctx, stage):
                    res, _, _, stage = plan_adaptive(ctx, stage, start)
                else:
                    res = plan_coarse_first(ctx, stage, start)[0]  # type: ignore[index]
                cpu_n = time.process_time() - t0
                trials[0] = 0
                t0 = time.process_time()
                try:
                    with tight_stop(args.cap) if tight else contextlib.nullcontext():
                        fine = plan_double(ctx, stage, start, res)
                except NotConvergedError as exc:
                    fine, why = None, str(exc)
                cpu = time.process_time() - t0
            head = f"{mode:12s} {'tight' if tight else 'acceptable':10s} {joule(res):11.6f} {cpu_n:6.1f}"
            if fine is None:
                print(f"{head} {'':5s} {'':8s} {cpu:7.1f} {'not planned':>11s} {'':11s} {'':8s}  {why}")
                continue
            cont = fine.energy_balance["drive_solve"]["continuation"]
            k = sum(c["iterations"] for c in cont)
            e2 = joule(fine)
            print(f"{head} {k:5d} {trials[0] / max(k, 1):8.2f} {cpu:7.1f} {e2:11.6f} {exact_joule(fine):11.6f} "
                  f"{100 * (e2 - joule(res)) / e2:+7.3f}%  {cont[-1]['stop']}")


if __name__ == "__main__":
    main()
