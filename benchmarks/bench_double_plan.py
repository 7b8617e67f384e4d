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
Usage:

    python benchmarks/bench_double_plan.py [--stage I] [--modes gauss_newton secant] [--tight] [--cap 1500]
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stage", default="I")
    ap.add_argument("--modes", nargs="+", default=["gauss_newton", "secant"], choices=("gauss_newton", "secant"))
    ap.add_argument("--tight", action="store_true", help="also run each mode without the acceptable stop")
    ap.add_argument("--cap", type=int, default=1500, help="the iteration cap of the --tight runs")
    args = ap.parse_args()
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
