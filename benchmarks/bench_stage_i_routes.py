#!/usr/bin/env python3
"""Benchmark: other routes through stage I's chain of drive solves (the packaged default's adaptive
levels 0 → 1 → 2, the N plan, the 2N plan), each against the planner's own route.

Session 11 (stagei) asked whether the chain can be cut without moving its figures.  Each variant runs
the whole chain as ``bench_double_plan.py --phases`` does (one process, one BLAS thread) and prints
per drive solve its SQP iterations and Joule loss, then the chain's CPU [s] and the relative change
of every figure the chain reports — the levels' records (``grid_adaptive.levels``), the N/2 plan
(``half_estimate``), the N plan and the 2N plan (``grid_error_estimate``) — against the first variant
run (give ``base`` first):

* ``base``: the planner's route (each level cold: its ideal-drive solve, then ω = 6.25e-3, 3.125e-3
  rad/s while the smoothing error exceeds the tolerance; the N plan from level 2's plan one speed wider,
  ``drive_solve.WARM_WIDER``; the 2N plan from the N plan);
* ``skip``: a level's continuation starts at the smoothing speed the previous level was accepted at
  (level 2 from its ideal optimum straight at 3.125e-3, without its 6.25e-3 solve);
* ``warm``: levels 1 and 2 start from the previous level's plan mapped onto the new grid (each new
  interval's current the mean of the old piecewise-constant one over it: the impulse kept), at the
  previous level's ω, without their ideal-drive solves;
* ``warm2``: level 2 alone so (levels 0 and 1 as the planner plans them: the same derived grid);
* ``narrow``: the N plan at level 2's ω (``WARM_WIDER = False``);
* ``capK``: the N plan's 6.25e-3 rad/s solve stopped after K SQP iterations (its iterate taken as the
  next speed's start; the planner's solve stops at the acceptable rule, after 38);
* ``loose3``: every drive solve at 6.25e-3 rad/s but level 0's (the ones whose smoothing error then
  exceeds the tolerance) stopped by the acceptable rule over 3 iterations instead of 10;
* ``notrial``: every drive solve's line search evaluates its full step without the load's
  derivatives (``trial_derivatives = False``, the 2N plan's rule) — the same iterates to round-off.

Usage::

    python benchmarks/bench_stage_i_routes.py [--variants base skip warm narrow cap28 cap20 loose3 notrial]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import time
from collections.abc import Iterator

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def _remap(res, grid, N: int, K_m: float) -> dict:  # type: ignore[no-untyped-def]
    """The plan ``res``'s currents w = u / K_m [A] on ``grid`` at N: each new interval's mean of the old
    piecewise-constant current (the cumulative impulse interpolated at the new nodes)."""
    import numpy as np

    t_old, t_new = res.times, grid.times(float(res.t_f), N)
    out = {}
    for js in res.joints:
        if js.role == "independent":
            C = np.concatenate([[0.0], np.cumsum(js.u / K_m * np.diff(t_old))])
            out[js.name] = np.diff(np.interp(t_new, t_old, C)) / np.diff(t_new)
    return out


@contextlib.contextmanager
def variant(name: str) -> Iterator[None]:  # type: ignore[no-untyped-def]
    """The variant's patches of the planner's modules, undone after."""
    import kamambare.gait.drive_solve as ds
    from kamambare.gait import grid as G
    from kamambare.gait.stage import WarmStart, warm_started

    saved = {"adaptive_grid": G.adaptive_grid, "solve": ds.solve_coupled_banded, "wider": ds.WARM_WIDER,
             "speeds": ds.continuation_speeds}
    real_solve, real_speeds = ds.solve_coupled_banded, ds.continuation_speeds
    if name in ("skip", "warm", "warm2"):
        def adaptive_grid(ctx, stage, start):  # type: ignore[no-untyped-def]
            N = G.stage_N(stage.spec, ctx.scenario.optimizer)
            half = G._scaled(ctx, 0.5)
            prev: list = [None]
            levels_done: list = []

            def plan(grid):  # type: ignore[no-untyped-def]
                p = prev[0]
                om = None if p is None else G._drive_omega(p)
                warm = None
                if name in ("warm", "warm2") and p is not None and (name == "warm" or len(levels_done) == 2):
                    warm = WarmStart(stage=p.name, t_f=float(p.t_f), W=_remap(p, grid, p.N, ctx.motor.K_m), drive_omega=om)
                if name == "skip" and om is not None:
                    ds.continuation_speeds = lambda d: [w for w in real_speeds(d) if w <= om * (1 + 1e-9)]
                try:
                    with warm_started(warm), G.reference_plan():
                        r = G._with_grid(stage, grid).plan(half, start)[0]
                finally:
                    ds.continuation_speeds = real_speeds
                prev[0] = r
                levels_done.append(r)
                return r

            grid, window, levels, accepted, res = G.refine_onset(plan, N)
            return G._with_grid(stage, grid), res, {"levels": levels, "accepted": accepted}

        G.adaptive_grid = adaptive_grid
    elif name == "narrow":
        ds.WARM_WIDER = False
    elif name.startswith("cap") or name == "loose3" or name == "notrial":
        seen = [0]

        def solve(problem, load, *a, **k):  # type: ignore[no-untyped-def]
            w = getattr(load, "omega", None)
            at_first = w is not None and abs(w - 6.25e-3) < 1e-12
            if name == "notrial":
                k["trial_derivatives"] = False
            elif name == "loose3" and at_first:
                seen[0] += 1
                if seen[0] > 1:  # (level 0's 6.25e-3 solve is its accepted one)
                    k["acceptable"] = (3, ds.ACCEPTABLE[1])
            elif name.startswith("cap") and at_first and problem.N == 200:
                k["max_iterations"] = int(name[3:])
            sol = real_solve(problem, load, *a, **k)
            if name.startswith("cap") and at_first and problem.N == 200:
                sol.converged = True  # (its iterate starts the next speed, as a converged solve's would)
            return sol

        ds.solve_coupled_banded = solve
    elif name != "base":
        raise SystemExit(f"unknown variant {name!r}")
    try:
        yield
    finally:
        G.adaptive_grid, ds.solve_coupled_banded, ds.WARM_WIDER = saved["adaptive_grid"], saved["solve"], saved["wider"]
        ds.continuation_speeds = saved["speeds"]


def figures(rows: list[dict]) -> dict[str, float]:
    """The chain's reported figures from the phases rows: each level's accepted (last) drive solve,
    the N plan's and the 2N plan's [J]."""
    out: dict[str, float] = {}
    for r in rows:
        if r["omega"] is not None:  # (a drive solve: the plan's last one is its figure)
            out[r["phase"]] = r["joule_J"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variants", nargs="+", default=["base", "skip", "warm", "narrow", "cap28", "cap20", "loose3", "notrial"])
    ap.add_argument("--stage", default="I")
    args = ap.parse_args()
    import bench_double_plan as B

    import kamambare.gait.planner  # noqa: F401  (imported before the first variant's clock starts)
    import kamambare.gait.scenario  # noqa: F401

    ref: dict[str, float] | None = None
    for name in args.variants:
        t0 = time.process_time()
        with variant(name):
            rows = B.phases(args.stage, out=lambda *a: None)
        cpu = time.process_time() - t0
        its = " ".join(("i" if r["omega"] is None else f"{r['omega']:.4g}") + f":{r['iterations']}" for r in rows)
        fig = figures(rows)
        print(f"{name:8s} CPU {cpu:6.2f} s, {sum(r['iterations'] for r in rows):4d} SQP iterations  [{its}]")
        for k, v in fig.items():
            change = "" if ref is None or k not in ref else f"  {(v - ref[k]) / ref[k]:+.2e}"
            print(f"    {k:22s} {v:.15g} J{change}")
        if ref is None:
            ref = fig


if __name__ == "__main__":
    main()
