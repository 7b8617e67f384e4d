#!/usr/bin/env python3
"""Benchmark: a drive stage's 2N plan (the grid check of ``grid_reference = "double"``,
:func:`kamambare.gait.grid.plan_double`) with main's model and with the secant model from the start.

It plans the stage's N plan once as the planner does (stage I of the packaged default: its adaptive
grid's N/2 plans, then N), then the 2N plan from it, once per mode:

* ``main``: the SQP's Gauss–Newton model until a step ≤ 1e-3 A (the packaged default's);
* ``secant``: the structured secant model from the first iteration
  (:func:`kamambare.gait.drive_solve.secant_from_start`).

With ``--tight`` each mode also runs without the acceptable stop (``ACCEPTABLE = (50, 1e-10)``, up to
``--cap`` iterations), to see where its iterates go: to a first-order KKT point, or still falling.
Per run it prints the SQP iterations, the line search's trial points per iteration (α = 1 first,
halved), the CPU time [s] (``time.process_time``, one BLAS thread), the Joule loss (the smooth model's,
the reported one) and the exact switching model's [J], and the SQP's stop.  Usage:

    python benchmarks/bench_double_plan.py [--stage I] [--modes main secant] [--tight] [--cap 1500]
"""

from __future__ import annotations

import argparse
import time
from contextlib import ExitStack


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stage", default="I")
    ap.add_argument("--modes", nargs="+", default=["main", "secant"], choices=("main", "secant"))
    ap.add_argument("--tight", action="store_true", help="also run each mode without the acceptable stop")
    ap.add_argument("--cap", type=int, default=1500, help="the iteration cap of the --tight runs")
    args = ap.parse_args()
    import kamambare.gait.drive_solve as ds
    import kamambare.optimise.banded_sqp as bsqp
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
    ctx, stage, start = stage_with_start(default_scenario(), args.stage)
    with single_thread_blas():
        t0 = time.process_time()
        if is_adaptive(ctx, stage):
            res, _, _, stage = plan_adaptive(ctx, stage, start)
        else:
            res = plan_coarse_first(ctx, stage, start)[0]  # type: ignore[index]
        print(f"{args.stage}: N = {res.N} plan {time.process_time() - t0:.1f} s CPU, {joule(res):.9f} J "
              f"(exact model {exact_joule(res):.9f} J)")
        print(f"{'mode':8s} {'stop rule':10s} {'k':>5s} {'trials/k':>8s} {'CPU [s]':>8s} {'E_J 2N [J]':>13s} "
              f"{'exact [J]':>13s} {'N→2N':>8s}  stop")
        runs = [(m, False) for m in args.modes] + ([(m, True) for m in args.modes] if args.tight else [])
        for mode, tight in runs:
            with ExitStack() as stack:
                stack.enter_context(ds.secant_from_start(mode == "secant"))
                saved = ds.ACCEPTABLE, ds.PROLONGED_MAX_ITERATIONS
                if tight:
                    ds.ACCEPTABLE = (50, 1e-10)
                    ds.prolonged_start.__defaults__ = (args.cap,)
                trials[0] = 0
                t0 = time.process_time()
                try:
                    fine = plan_double(ctx, stage, start, res)
                finally:
                    ds.ACCEPTABLE = saved[0]
                    ds.prolonged_start.__defaults__ = (saved[1],)
                cpu = time.process_time() - t0
            step = fine.energy_balance["drive_solve"]["continuation"][-1]
            k = sum(c["iterations"] for c in fine.energy_balance["drive_solve"]["continuation"])
            e2 = joule(fine)
            print(f"{mode:8s} {'tight' if tight else 'acceptable':10s} {k:5d} {trials[0] / max(k, 1):8.2f} {cpu:8.1f} "
                  f"{e2:13.9f} {exact_joule(fine):13.9f} {100 * (e2 - joule(res)) / e2:+7.3f}%  {step['stop']}")


if __name__ == "__main__":
    main()
