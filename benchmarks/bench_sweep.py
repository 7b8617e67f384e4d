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
    python benchmarks/bench_sweep.py --reuse-ab [--rounds R] [--sweep FILE] [--axes-head N1,N2,...] [--workers W]

``--serial-from DIR`` skips the sweep: it plans every K-th point that has a row in DIR (an
interrupted sweep's, say) serially and compares with those rows (their ``planning_s`` was measured
on the sweep's workers).

``--reuse-ab`` compares the sweep with the stage memo (the default: points that pose a stage the
same problem plan it once, ``kamambare.gait.stage_memo``) and without (``--no-reuse``), alternating
the two ``R`` times in the same minutes: wall seconds of each run, the CPU seconds of the plans on
the workers (the rows' ``planning_cpu_s``: a shared machine's load inflates wall times, not these)
and of the whole run (RUSAGE_CHILDREN: the command and every process it reaped, the Dask workers
included; run with --no-plots), the stages reused, and whether the two tables are the same in every
column but the timings (they must be, bit for bit).  ``--axes-head N1,N2,...`` keeps the first N_i
values of the sweep file's i-th axis (a subset of a big sweep, with the same base), written to a
temporary sweep file.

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
    ap.add_argument("--reuse-ab", action="store_true", help="the sweep with and without the stage memo")
    ap.add_argument("--rounds", type=int, default=1, metavar="R")
    ap.add_argument("--axes-head", default=None, metavar="N1,N2,...")
    args = ap.parse_args()
    if args.serial_from:
        serial_from(Path(args.serial_from), args.serial_every)
        return
    if args.reuse_ab:
        reuse_ab(Path(args.sweep), args.axes_head, args.rounds, args.workers)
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


def _head_of_axes(sweep: Path, heads: str, out: Path) -> Path:
    """The sweep file with only the first N_i values of its i-th axis (ranges expanded), its base made absolute."""
    import tomllib

    import tomli_w

    from kamambare.sweep.spec import load_sweep

    spec = load_sweep(sweep)
    doc = tomllib.loads(sweep.read_text())
    n = [int(x) for x in heads.split(",")]
    if len(n) != len(spec.axes):
        raise SystemExit(f"--axes-head: {len(spec.axes)} axes in {sweep}, {len(n)} counts given")
    doc["axes"] = {a.key: list(a.values[:k]) for a, k in zip(spec.axes, n)}
    if doc.get("base"):
        doc["base"] = str((sweep.resolve().parent / doc["base"]).resolve())
    out.write_text(tomli_w.dumps(doc))
    return out


def _run_sweep(sweep: Path, out: Path, workers: int | None, reuse: bool) -> tuple[float, float]:
    """Wall and CPU seconds of ``kamambare sweep`` (the command and every process it reaped)."""
    import resource

    cmd = [sys.executable, "-m", "kamambare.cli", "sweep", str(sweep), "--out", str(out), "--no-plots"]
    if workers:
        cmd += ["--workers", str(workers)]
    if not reuse:
        cmd += ["--no-reuse"]
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)


def reuse_ab(sweep: Path, heads: str | None, rounds: int, workers: int | None) -> None:
    from kamambare.sweep.table import read_table

    tmp = Path(tempfile.mkdtemp(prefix="bench-sweep-reuse-"))
    if heads:
        sweep = _head_of_axes(sweep, heads, tmp / "subset.toml")
        print(f"subset of the axes (first {heads} values):\n{sweep.read_text()}")
    skip = {"planning_s", "worker", "reused_stages", "planning_cpu_s"}
    tables: dict[bool, list] = {}
    for k in range(rounds):
        for reuse in ((True, False) if k % 2 == 0 else (False, True)):
            out = tmp / f"out-{k}-{'on' if reuse else 'off'}"
            load = os.getloadavg()[0]
            wall, cpu = _run_sweep(sweep, out, workers, reuse)
            rows = read_table(out / "sweep.parquet")
            statuses = {s: sum(1 for r in rows if r["status"] == s) for s in ("ok", "infeasible", "not-converged", "error")}
            reused = sum(r["reused_stages"] or 0 for r in rows)
            print(f"round {k} memo {'on ' if reuse else 'off'}: {len(rows)} points, wall {wall:.1f} s, "
                  f"planning CPU {sum(r['planning_cpu_s'] for r in rows):.1f} s on the workers "
                  f"({cpu:.1f} s CPU in all: the command and every process it reaped, the workers included), "
                  f"{reused} stages reused, planning_s summed {sum(r['planning_s'] for r in rows):.1f} s; "
                  f"{statuses}; load average {load:.2f} before", flush=True)
            plan = [{c: v for c, v in r.items() if c not in skip} for r in rows]
            if reuse in tables:
                assert tables[reuse] == plan, "the same sweep gave other rows"
            tables[reuse] = plan
    print(f"rows with the memo == rows without, every column but the timings: {tables[True] == tables[False]}")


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
