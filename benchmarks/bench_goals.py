#!/usr/bin/env python3
"""Benchmark: the shipped goal examples planned end to end, against the default cycle repeated.

For each example (`kamambare scenario --example NAME`) and for the default scenario (the
thesis's cycle, fig. 6.2), runs `kamambare plan --no-plots --no-replay` in a fresh process and
prints: the surface, cycles and stages, the platform's displacement in the surface plane and
its distance from the goal, the cost of transport (Joule loss, moving + holding, per metre; and
the electrical energy per metre; for a turn, per radian of yaw), the walk's duration and mean speed, and the planning's wall
time (start-up included).  Repeating the default cycle keeps its J/m and mean speed (every cycle
is the same), so its row is what walking 1 m by today's cycle costs; the thesis's 0.0026 m/s is
printed beside.  An example that cannot be planned shows its exit code and message.  Usage:

    python benchmarks/bench_goals.py [NAME ...] [--jobs J]
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

THESIS_SPEED = 0.0026  # [m/s], §6.5


def plan(args: list[str], jobs: int | None) -> tuple[int, float, dict | None, str]:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out"
        cmd = [sys.executable, "-m", "kamambare.cli", "plan", "--out", str(out), "--no-plots", "--no-replay", *args]
        if jobs is not None:
            cmd += ["--jobs", str(jobs)]
        t0 = time.perf_counter()
        p = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        doc = json.loads((out / "results.json").read_text()) if (out / "results.json").exists() else None
        err = [ln for ln in p.stderr.splitlines() if "error:" in ln]
        return p.returncode, wall, doc, err[-1] if err else ""


def row(name: str, code: int, wall: float, doc: dict | None, msg: str) -> str:
    if doc is None:
        return f"{name:18s} exit {code}: {msg[:160]}"
    t = doc["totals"]
    d = t["platform_displacement_m"]
    planar = math.hypot(d[0], d[1])
    loss = t["joule_energy_J"] + t["holding_joule_energy_J"]
    gait = doc.get("gait")
    if gait:
        goal = gait["goal"]["displacement_m"]
        miss = math.hypot(d[0] - goal[0], d[1] - goal[1])
        surface, cycles = gait["surface"]["kind"], gait["cycles"]
    else:
        miss, surface, cycles = float("nan"), "floor (default)", 1
    if gait and abs(gait["goal"].get("yaw_rad", 0.0)) > 0:  # a turn: per radian of yaw, the miss in mrad
        q0, q1 = doc["stages"][0]["q"][0], doc["stages"][-1]["q"][-1]
        yaw = _yaw(q1) - _yaw(q0)
        miss = abs(yaw - gait["goal"]["yaw_rad"])
        return (f"{name:18s} {surface:22s} {cycles:3d} {len(doc['stages']):4d}  {yaw:7.4f} {miss * 1000:7.3f}  "
                f"{loss / abs(yaw):8.1f} {t['electrical_energy_J'] / abs(yaw):8.1f}  {t['cycle_time_s']:7.1f} "
                f"{abs(yaw) / t['cycle_time_s']:8.5f}  {wall:7.1f}   per rad: |d| is the yaw [rad], miss [mrad], "
                f"J/rad, rad/s; P moved {planar:.4f} m")
    return (f"{name:18s} {surface:22s} {cycles:3d} {len(doc['stages']):4d}  {planar:7.4f} {miss * 1000:7.3f}  "
            f"{loss / planar:8.1f} {t['electrical_energy_J'] / planar:8.1f}  {t['cycle_time_s']:7.1f} "
            f"{planar / t['cycle_time_s']:8.5f}  {wall:7.1f}")


def _yaw(q: list[float]) -> float:
    """The platform's yaw [rad] from q (23,): its quaternion (x, y, z, w) at q[3:7]."""
    x, y, z, w = q[3:7]
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def main() -> None:
    from kamambare.gait.examples import example_names

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", help="examples to plan (default: all)")
    ap.add_argument("--jobs", type=int, default=None)
    args = ap.parse_args()
    names = args.names or example_names()
    print(f"{'scenario':18s} {'surface':22s} {'cyc':>3s} {'stg':>4s}  {'|d| [m]':>7s} {'miss[mm]':>7s}  "
          f"{'J/m loss':>8s} {'J/m elec':>8s}  {'walk [s]':>7s} {'v [m/s]':>8s}  {'plan [s]':>7s}")
    print(row("default cycle", *plan([], args.jobs)))
    for name in names:
        text = subprocess.run([sys.executable, "-m", "kamambare.cli", "scenario", "--example", name],
                              capture_output=True, text=True, check=True).stdout
        with tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False) as f:
            f.write(text)
        try:
            print(row(name, *plan(["--scenario", f.name], args.jobs)), flush=True)
        finally:
            Path(f.name).unlink()
    print(f"thesis (§6.5): mean speed {THESIS_SPEED} m/s; the default cycle repeated keeps its own J/m and speed")


if __name__ == "__main__":
    main()
