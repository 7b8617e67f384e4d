#!/usr/bin/env python3
"""Benchmark: a design sweep on Dask against a serial loop of the same plans, on this machine.

The sweep is ``examples/sweep-gear.toml`` (200 plans of the default cycle: gear ratio × I_max of
the swings × t_f of the first swing), run as a user runs it: ``kamambare sweep`` in a fresh
process (a LocalCluster sized to the machine, start-up and plots included).  The serial loop
plans the same points one after the other in one process (``plan_cycle`` on one process, the
same function a Dask worker runs); ``--serial-every K`` plans every K-th point only (the rate,
plans per second, is what is compared; the points' costs vary, so the sample is spread over the
whole grid;
choose K coprime with the last axis's length: with K = 10 on the example's 10 swing durations every
sampled point has the same t_f).  Prints both rates, the speed-up, the statuses and the largest difference between a
serial row and the sweep's row of the same point (0: the same numbers).  Usage:

    python benchmarks/bench_sweep.py [--sweep FILE] [--out DIR] [--serial-every K] [--workers W]
    python benchmarks/bench_sweep.py --serial-from DIR [--serial-every K]

``--serial-from DIR`` skips the sweep: it plans every K-th point that has a row in DIR (an
interrupted sweep's, say) serially and compares with those rows (their ``planning_s`` was measured
on the sweep's workers).

The machine may be shared: the load average before and after is printed with the figures.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sweep", default=str(ROOT / "examples" / "sweep-gear.toml"))
    ap.add_argument("--out", default=None, help="keep the sweep's output here (default: a temporary directory)")
    ap.add_argument("--serial-every", type=int, default=1, metavar="K")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--serial-from", default=None, metavar="DIR")
    args = ap.parse_args()
    if args.serial_from:
        serial_from(Path(args.serial_from), args.serial_every)
        return

    from kamambare.parallel import available_cpus
    from kamambare.sweep.engine import local_worker_count
    from kamambare.sweep.point import FIGURES, PointTask, plan_point
    from kamambare.sweep.spec import expand, load_sweep
    from kamambare.sweep.table import read_table

    spec = load_sweep(args.sweep)
    points = [p for p, _ in expand(spec)]
    tmp = tempfile.TemporaryDirectory()
    out = Path(args.out) if args.out else Path(tmp.name) / "out"
    cpus = available_cpus()
    workers = args.workers or local_worker_count()
    print(f"sweep {args.sweep}: {len(points)} points; {cpus} CPUs available, {workers} Dask workers; "
          f"load average {os.getloadavg()[0]:.2f} before")

    cmd = [sys.executable, "-m", "kamambare.cli", "sweep", args.sweep, "--out", str(out)]
    if args.workers:
        cmd += ["--workers", str(args.workers)]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    wall_sweep = time.perf_counter() - t0
    rows = {r["point"]: r for r in read_table(out / "sweep.parquet")}
    statuses = {s: sum(1 for r in rows.values() if r["status"] == s) for s in ("ok", "infeasible", "not-converged", "error")}
    print(f"sweep:  {len(rows)} plans in {wall_sweep:.1f} s = {len(rows) / wall_sweep:.3f} plans/s  "
          f"(statuses {statuses}; load average {os.getloadavg()[0]:.2f})")

    sample = points[:: args.serial_every]
    t0 = time.perf_counter()
    serial = [plan_point(PointTask(p.index, p.point_id, p.scenario_text, f"point {p.index}"))[0] for p in sample]
    wall_serial = time.perf_counter() - t0
    print(f"serial: {len(serial)} plans in {wall_serial:.1f} s = {len(serial) / wall_serial:.3f} plans/s  "
          f"(every {args.serial_every}. point; load average {os.getloadavg()[0]:.2f})")
    print(f"speed-up: {(len(rows) / wall_sweep) / (len(serial) / wall_serial):.2f}x on {cpus} CPUs")

    diff = 0.0
    for r in serial:
        s = rows[r["point"]]
        assert r["status"] == s["status"], (r["point"], r["status"], s["status"])
        for name, kind in FIGURES:
            if kind == "f" and r.get(name) is not None:
                diff = max(diff, abs(r[name] - s[name]) / max(abs(r[name]), 1e-300))
    print(f"largest relative difference serial vs sweep over the figures: {diff:.3g}")
    print(f"sweep output: {out}" if args.out else "")


def serial_from(out: Path, every: int) -> None:
    from kamambare.sweep.point import PointTask, plan_point
    from kamambare.sweep.table import read_table

    rows = sorted(read_table(out / "sweep.parquet"), key=lambda r: r["point"])
    sample = rows[::every]
    print(f"{len(rows)} rows in {out}; planning every {every}. serially; load average {os.getloadavg()[0]:.2f}")
    t0 = time.perf_counter()
    worst = 0.0
    for r in sample:
        text = (out / "scenarios" / f"{r['point']:05d}.toml").read_text()
        row, _ = plan_point(PointTask(r["point"], r["point_id"], text, "serial"))
        assert row["status"] == r["status"], (r["point"], row["status"], r["status"])
        if row.get("electrical_energy_J") is not None:
            worst = max(worst, abs(row["electrical_energy_J"] - r["electrical_energy_J"]) / abs(r["electrical_energy_J"]))
    wall = time.perf_counter() - t0
    on_workers = sum(r["planning_s"] for r in sample)
    print(f"serial: {len(sample)} plans in {wall:.1f} s = {len(sample) / wall:.3f} plans/s "
          f"(the same plans took {on_workers:.1f} s on the sweep's workers); load average {os.getloadavg()[0]:.2f}")
    print(f"largest relative difference of the electrical energy serial vs sweep: {worst:.3g}")


if __name__ == "__main__":
    main()
