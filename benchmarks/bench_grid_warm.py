#!/usr/bin/env python3
"""Benchmark: the grid check's N/2 plans of the default cycle, cold (from the QPs at T⁰, as before)
and warm-started from the N plan (:func:`kamambare.gait.grid.coarse_warm_start`).

Per stage it plans the stage at its default N once, then its N/2 plan ``--runs`` times each way
(alternating cold, warm), and prints the SQP iterations, the median CPU time of the N/2 plan
[s] (``time.process_time``, one process, one BLAS thread), and both N/2 Joule losses with their
relative difference.  Usage:

    python benchmarks/bench_grid_warm.py [--runs 3] [--stage NAME] [--drive]
"""

from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import replace
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--stage", action="append", default=None)
    ap.add_argument("--drive", action="store_true",
                    help="the RS-540 / 70103 drive model (default: the ideal drive of examples/ideal-cycle.toml); its N/2 plans start cold")
    args = ap.parse_args()
    from kamambare.gait.grid import coarse_warm_start, joule
    from kamambare.gait.planner import build_walk, stage_with_start
    from kamambare.gait.scenario import load_scenario
    from kamambare.gait.stage import warm_started
    from kamambare.optimise.threads import single_thread_blas

    # the ideal cycle (the packaged default before the drive became it: uniform grids, the ideal drive)
    sc = load_scenario(Path(__file__).resolve().parents[1] / "examples" / "ideal-cycle.toml")
    sc = replace(sc, optimizer=replace(sc.optimizer, grid_check=False))
    if args.drive:
        from kamambare.mechanics.drive import DriveParams

        sc = replace(sc, drive=DriveParams())
    names = args.stage or [s.spec.name for s in build_walk(sc)]
    print(f"{'stage':12s} {'N':>4s} {'k cold':>6s} {'k warm':>6s} {'CPU cold[s]':>11s} {'CPU warm[s]':>11s} "
          f"{'E_J cold [J]':>18s} {'E_J warm [J]':>18s} {'rel diff':>9s}")
    tot = [0.0, 0.0]
    with single_thread_blas():
        for name in names:
            ctx, stage, start = stage_with_start(sc, name)
            res, _ = stage.plan(ctx, start)
            half = replace(ctx, scenario=replace(ctx.scenario, optimizer=replace(ctx.scenario.optimizer,
                                                                                  N_scale=0.5)))
            warm = coarse_warm_start(res, ctx.motor.K_m)
            out = {}
            for _ in range(args.runs):
                for label, ws in (("cold", None), ("warm", warm)):
                    t0 = time.process_time()
                    with warm_started(ws):
                        other, _ = stage.plan(half, start)
                    out.setdefault(label, []).append((time.process_time() - t0, other))
            (tc, c), (tw, w) = [(statistics.median(t for t, _ in out[k]), out[k][-1][1]) for k in ("cold", "warm")]
            tot[0] += tc
            tot[1] += tw
            ec, ew = joule(c), joule(w)
            print(f"{name:12s} {c.N:4d} {c.iterations:6d} {w.iterations:6d} {tc:11.3f} {tw:11.3f} "
                  f"{ec:18.12f} {ew:18.12f} {abs(ew - ec) / ec:9.1e}")
    print(f"{'total':12s} {'':4s} {'':6s} {'':6s} {tot[0]:11.3f} {tot[1]:11.3f}")


if __name__ == "__main__":
    main()
