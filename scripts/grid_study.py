"""The grid study: a stage's Joule loss against the number of intervals N.

    python scripts/grid_study.py [--stages I "II (l=2)" "III (l=1)"] [--N 100 200 400 800] [--drive]
                                 [--grid '[[0.9, 0.5], [0.1, 0.5]]'] [--out docs/figures/grid_study.png]

Plans each named stage of the default scenario (from its planned start) at each N (the stages' own N
and N_swing set to it), prints the Joule loss, its change from the previous N and
the energy balance's grid term (Σ V_a(t_j) i_j Δt minus the exact interval energy), and draws the
Joule loss relative to its value at the largest N against N (one axis for stages whose losses
differ by 100×).  A stage that does not converge at some N is reported and left out there.
``--drive`` uses the RS-540 / Tamiya 70103 drive model instead of the ideal drive; ``--grid`` plans the
named stages on that graded time grid (JSON, kamambare.optimise.time_grid; default uniform).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

from kamambare.errors import KamambareError
from kamambare.gait.planner import stage_with_start
from kamambare.gait.scenario import load_scenario
from kamambare.mechanics.drive import DriveParams
from kamambare.optimise.time_grid import TimeGrid


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stages", nargs="+", default=["I", "II (l=2)", "III (l=1)"])
    ap.add_argument("--N", nargs="+", type=int, default=[100, 200, 400, 800])
    ap.add_argument("--drive", action="store_true")
    ap.add_argument("--out", default="docs/figures/grid_study.png")
    ap.add_argument("--grid", default='"uniform"', help="the named stages' time grid, JSON")
    a = ap.parse_args()
    grid = TimeGrid.parse(json.loads(a.grid))
    # the ideal cycle (examples/ideal-cycle.toml: the packaged default before the drive became it)
    base = load_scenario(Path(__file__).resolve().parents[1] / "examples" / "ideal-cycle.toml")
    if a.drive:
        base = replace(base, drive=DriveParams())
    curves = {}
    for name in a.stages:
        pts = []
        for N in a.N:
            sc = replace(base, optimizer=replace(base.optimizer, N=N, N_swing=None, grid_check=False),
                         stages=tuple(replace(s, N=None, grid=grid if s.name in a.stages else s.grid)
                                      for s in base.stages))  # every stage at this N
            ctx, stage, st = stage_with_start(sc, name)
            t0 = time.perf_counter()
            try:
                res, _ = stage.plan(ctx, st)
            except KamambareError as exc:
                print(f"{name:12s} N = {N:4d}: not planned ({exc})", flush=True)
                continue
            e = res.energy_balance["stage"]
            pts.append((N, e["joule_J"]))
            prev = pts[-2][1] if len(pts) > 1 else float("nan")
            print(f"{name:12s} N = {N:4d}: Joule {e['joule_J']:.5f} J (change {100 * (e['joule_J'] - prev) / prev:+.2f} %), "
                  f"grid term of the balance {e['sampled_minus_exact_J']:+.4f} J, {time.perf_counter() - t0:.1f} s",
                  flush=True)
        curves[name] = pts
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for name, pts in curves.items():
        if not pts:
            continue
        ref = pts[-1][1]
        ax.plot([p[0] for p in pts], [100 * (p[1] / ref - 1) for p in pts], "o-",
                label=f"stage {name} ({ref:.4g} J at N = {pts[-1][0]})")
    ax.axhspan(-1, 1, color="0.9", zorder=0, label="±1 %")
    ax.set_xscale("log", base=2)
    ax.set_xlabel("N (intervals)")
    ax.set_ylabel("Joule loss of the moving motors, % from the finest N")
    ax.set_title("Grid study (" + ("drive model" if a.drive else "ideal drive") + ")")
    ax.legend()
    fig.tight_layout()
    fig.savefig(a.out, dpi=120)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
