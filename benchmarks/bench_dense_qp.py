#!/usr/bin/env python3
"""Benchmark: why the dense reference SQP keeps its hand-written active-set QP.

    python benchmarks/bench_dense_qp.py

The dense (condensed) SQP of ``kamambare.optimise.coupled`` solves each subproblem first by
``_active_set_qp`` (exact KKT steps from the previous active set) and polishes ProxSuite's
steps near the solution (``_polish``).  This runs the swing of leg 2 (N = 100, with and
without the total-current cap, J_m = 1e-3 and 5e-6) with both, and with ProxSuite's dense
solver alone (those two replaced by no-ops), and prints for each: converged or not, the
iterations, the wall time and the energy's relative difference from the banded SQP.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from optimiser_swing import swing_problem  # noqa: E402

import kamambare.optimise.coupled as co  # noqa: E402
from kamambare.mechanics.loads import SwingLoad  # noqa: E402


def main() -> None:
    keep = (co._active_set_qp, co._polish)
    for mode in ("hand-written active set + ProxSuite", "ProxSuite dense alone"):
        if mode.startswith("ProxSuite"):
            co._active_set_qp = lambda *a, **k: None  # type: ignore[assignment]
            co._polish = lambda H, g, A, b, C, l, u, x, y, z, tol=1e-9: (x, z)  # type: ignore[assignment]
        else:
            co._active_set_qp, co._polish = keep
        for J_m in (1e-3, 5e-6):
            for cap in (None, 7.0):
                p = swing_problem(J_m=J_m, N=100, cap=cap)
                t0 = time.perf_counter()
                a = co._solve_coupled(p, SwingLoad(2), None, co.STEP_TOL, 60, None)
                t = time.perf_counter() - t0
                b = co.solve_coupled(p, SwingLoad(2))
                rel = (a.energy.joule_J - b.energy.joule_J) / b.energy.joule_J
                print(f"{mode:<36} J_m {J_m:g}, cap {cap}: converged {a.converged}, k = {a.iterations:>2}, "
                      f"{t:5.2f} s; energy − banded SQP's {rel:+.1e} relative ({a.notes[-1]})", flush=True)
    co._active_set_qp, co._polish = keep


if __name__ == "__main__":
    main()
