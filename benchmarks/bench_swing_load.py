#!/usr/bin/env python3
"""Benchmark: the swing load's CPU time per sample on its three paths.

    python benchmarks/bench_swing_load.py

For N = 100 … 10⁴, the median CPU time [µs a sample] of ``SwingLoad(2)``'s torques, derivatives and
weighted Hessian per sample through Pinocchio (``CLOSED_FORM`` off, ``BATCH_*_MIN_N`` thresholds
forced off), by the closed form of ``rnea_trig`` (``CLOSED_FORM`` on, thresholds off: the default
below them) and by the vectorised RNEA (thresholds forced on), one process: the same-run ratios are
what sets those thresholds.  The Hessian is timed after the derivatives at the same point, as the SQP
calls it (the closed form then reuses that pass's basis).
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np

from kamambare.mechanics import loads


def measurements(Ns: Sequence[int] = (100, 300, 1000, 3000, 10000), repeats: int = 5) -> None:
    """Print the swing load's CPU time per sample [µs], per-sample Pinocchio against vectorised,
    for torques, derivatives and the weighted Hessian (``python benchmarks/bench_swing_load.py``;
    medians of ``repeats``, one process: same-run ratios are the robust figures on a shared machine)."""
    load = loads.SwingLoad(2)
    rng = np.random.default_rng(0)
    names = ("BATCH_TORQUES_MIN_N", "BATCH_DERIVATIVES_MIN_N", "BATCH_HESSIAN_MIN_N")
    saved = [getattr(loads, k) for k in names]
    trig_saved = loads.CLOSED_FORM

    def cpu(f, *args, before=None, **kw):  # type: ignore[no-untyped-def]
        ts = []
        for _ in range(repeats):
            if before is not None:
                before()
            t0 = time.process_time()
            f(*args, **kw)
            ts.append(time.process_time() - t0)
        return float(np.median(ts)) / args[0].shape[0] * 1e6

    def forget():  # type: ignore[no-untyped-def]
        load._trig_point = None  # a fresh point for the closed form (no kept basis)

    try:
        for N in Ns:
            th = np.array([0.0, 0.6, -2.17]) + 0.5 * rng.normal(size=(N, 3))
            dth, ddth, w = rng.normal(size=(3, N, 3))
            row = []
            for thr, trig in ((10**12, False), (10**12, True), (0, False)):
                for k in names:
                    setattr(loads, k, thr)
                loads.CLOSED_FORM = trig
                D = load.derivatives(th, dth, ddth)
                x = (th, dth, ddth)
                row.append([cpu(load.torques, *x, before=forget), cpu(load.derivatives, *x, before=forget),
                            cpu(load.weighted_hessian, *x, w, base=D, before=lambda: load.derivatives(*x))])
            (a, b, c), (d, e, f), (x, y, z) = row
            print(f"N = {N:6d}: µs a sample, per-sample Pinocchio / closed form (rnea_trig) / vectorised: "
                  f"torques {a:.2f} / {d:.2f} / {x:.2f}, derivatives {b:.2f} / {e:.2f} / {y:.2f}, "
                  f"weighted Hessian {c:.2f} (forward differences) / {f:.2f} / {z:.2f} (both exact)", flush=True)
    finally:
        for k, v in zip(names, saved):
            setattr(loads, k, v)
        loads.CLOSED_FORM = trig_saved
    with open("/proc/loadavg") as fh:
        print(f"load average {fh.read().split()[0]} (shared machine: same-run ratios)")


if __name__ == "__main__":
    measurements()
