#!/usr/bin/env python3
"""Benchmark: the whole default cycle, `kamambare plan --no-plots --no-replay`, start-up included.

Prints the wall time of each run (a fresh process each time, as a user runs it), the median, where
the time went (medians over the runs, from the command's ``KAMAMBARE_TIMING=1`` line: the
interpreter's start and the command line's own import before ``main``, the planner's modules'
import, the build — scenario, model, start states —, the stages' planning on the worker processes,
the writing of results.json and scenario.toml), the per-stage processing times of the last run, and
the thesis's figure (56.99 s in MATLAB R2008b on a Core Duo T6400) as a ratio, beside the issue's
targets (≤ 1 s for the process, ≤ 0.3 s planning).  Usage:

    python benchmarks/bench_cycle.py [--runs 5] [--jobs J] [--contact grasp|weld|thesis] [--scenario FILE]
                                     [--N N] [--no-grid-check] [--against TREE]

``--jobs`` is passed to ``kamambare plan`` (default: its own, the CPUs available).  ``--contact``
plans the packaged scenario with ``[contact] model`` replaced (the weld's support load is cheap, so
its cycle time is what the stage solvers and the start-up cost on their own); each run also prints
the process's start-up (``kamambare --version``, the same imports minus the planner's).  Each run's
CPU time (user + system of the process and its workers) is printed beside its wall time: on a
shared machine it moves less with the load than the wall time does.  ``--against TREE`` runs the
same command from another checkout (its ``.venv``) alternately with this one, in the same minutes,
and prints both sets of medians (an A/B pair per run; the order alternates).  ``--scenario`` plans
that file.  ``--N 100 --no-grid-check`` plans it (or the packaged one) with ``[optimizer] N = 100``, no
stage's own N and ``grid_check = false``: issue 13's N = 100 cycle (``--scenario
examples/ideal-cycle.toml --N 100 --no-grid-check``).

The packaged default plans with the RS-540 / 70103 drive (an empty ``[drive]``, stage I on its adaptive
onset window, IV at N = 400: ≈ 6-8x the ideal cycle's CPU time); issue 13's speed targets were set and
measured on the thesis's ideal drive: ``--scenario examples/ideal-cycle.toml`` plans that cycle (the
packaged default before the drive, README "Speed").  The drive measured is printed, from results.json's
``drive``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


#: the CPU parts of the command's timing line (its own process's, then its worker processes')
CPU_PARTS = ("import_cpu", "build_cpu", "plan_cpu", "write_cpu", "main_cpu", "workers_cpu")


def drive_name(drive: dict) -> str:
    """Which drive a results.json's ``drive`` (kamambare.mechanics.drive.DriveParams's fields) is."""
    from kamambare.mechanics.drive import DriveParams

    ideal = DriveParams.ideal()
    if all(drive.get(k) == getattr(ideal, k) for k in ("efficiency_driving", "efficiency_driven", "coulomb_Nm",
                                                       "viscous_Nms", "regeneration", "bridge_efficiency")):
        return "the thesis's ideal drive ([drive] ideal = true)"
    if all(drive.get(k) == v for k, v in dataclasses.asdict(DriveParams()).items() if k in drive):
        return "the RS-540 / 70103 drive (the packaged default's; the ideal cycle: --scenario examples/ideal-cycle.toml)"
    return "a drive model of the scenario's own [drive] values"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--jobs", type=int, default=None)
    ap.add_argument("--contact", default=None, help="[contact] model to plan with (default: the scenario's)")
    ap.add_argument("--scenario", default=None, help="scenario file to plan (default: the packaged one)")
    ap.add_argument("--N", type=int, default=None, help="[optimizer] N to plan with (every stage's own N removed)")
    ap.add_argument("--no-grid-check", action="store_true", help="plan with [optimizer] grid_check = false")
    ap.add_argument("--against", default=None, metavar="TREE",
                    help="another checkout to run alternately with this one (its .venv/bin/python)")
    args = ap.parse_args()
    extra = [] if args.jobs is None else ["--jobs", str(args.jobs)]
    scen_dir = tempfile.TemporaryDirectory()
    edit = args.contact is not None or args.N is not None or args.no_grid_check
    if args.scenario is not None and not edit:
        extra += ["--scenario", str(Path(args.scenario).resolve())]
    if edit:
        from kamambare.gait.scenario import default_scenario_text

        text = Path(args.scenario).read_text() if args.scenario is not None else default_scenario_text()
        new = text
        if args.contact is not None:
            new = re.sub(r'(?m)^model = "[a-z]+"', f'model = "{args.contact}"', new, count=1)
            if new == text and f'model = "{args.contact}"' not in text:
                raise SystemExit("could not set [contact] model in the packaged scenario")
        if args.N is not None:  # the [optimizer] N (the first N = line, in [optimizer]); the stages' own go
            head, sep, tail = new.partition("[[stages]]")
            head, n_set = re.subn(r"(?m)^N = \d+", f"N = {args.N}", head, count=1)
            if not n_set:
                raise SystemExit("could not set [optimizer] N in the scenario")
            new = head + sep + re.sub(r"(?m)^N = \d+.*$", "", tail)
        if args.no_grid_check:
            new, g_set = re.subn(r"(?m)^grid_check = true", "grid_check = false", new, count=1)
            if not g_set and not re.search(r"(?m)^grid_check = false", new):
                raise SystemExit("could not set [optimizer] grid_check = false in the scenario")
        scen = Path(scen_dir.name) / "scenario.toml"
        scen.write_text(new)
        extra += ["--scenario", str(scen)]
    imports = []
    here = Path(__file__).resolve().parents[1]
    # as the setup scripts leave it: the package's bytecode compiled (an editable install does not,
    # and with PYTHONDONTWRITEBYTECODE every start would compile it again)
    subprocess.run([sys.executable, "-m", "compileall", "-q", str(here / "kamambare")], check=True)
    other = None
    if args.against is not None:
        tree = Path(args.against).resolve()
        other = {"python": str(tree / ".venv" / "bin" / "python"), "cwd": str(tree), "walls": [], "cpus": [],
                 "plans": [], "parts": {}}
        subprocess.run([other["python"], "-m", "compileall", "-q", str(tree / "kamambare")], check=True)
    walls = []
    cpus = []
    parts: dict[str, list[float]] = {}
    plans = []
    doc = None

    def timing_parts(p: subprocess.CompletedProcess, wall: float) -> dict[str, float]:
        """The KAMAMBARE_TIMING=1 line's parts, and the start-up (the wall outside main)."""
        line = next((ln for ln in p.stderr.splitlines() if "timing: " in ln), "")
        got = {k: float(v) for k, v in re.findall(r"(\w+) ([0-9.]+) s", line.split("timing: ", 1)[-1])}
        if "main" in got:
            got["start-up"] = wall - got["main"]  # the interpreter, the command line's import, the exit
        return got

    def other_once() -> None:
        assert other is not None
        w, c, p, d = plan_once(other["python"], other["cwd"])
        other["walls"].append(w), other["cpus"].append(c), other["plans"].append(d["totals"]["planning_wall_s"])
        for part, secs in timing_parts(p, w).items():
            other["parts"].setdefault(part, []).append(secs)

    def plan_once(python: str, cwd: str | None) -> tuple[float, float, subprocess.CompletedProcess, dict]:
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "out"
            r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            t0 = time.perf_counter()
            p = subprocess.run([python, "-m", "kamambare.cli", "plan", "--no-plots", "--no-replay",
                                "--out", str(out), *extra], capture_output=True, text=True, cwd=cwd,
                               env={**os.environ, "KAMAMBARE_TIMING": "1"})
            wall = time.perf_counter() - t0
            r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            if p.returncode != 0:
                print(p.stderr[-2000:])
                raise SystemExit(f"plan failed with exit {p.returncode}")
            cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
            return wall, cpu, p, json.loads((out / "results.json").read_text())

    for k in range(args.runs):
        if k == 0:
            print("planning " + (args.scenario or "the packaged default scenario (the RS-540 / 70103 drive)")
                  + (f", N = {args.N}" if args.N is not None else "") + (", no grid check" if args.no_grid_check else ""),
                  flush=True)
        if other is not None and k % 2 == 1:  # the other tree first every second run
            other_once()
        wall, cpu, p, doc = plan_once(sys.executable, None)
        if other is not None and k % 2 == 0:
            other_once()
        walls.append(wall)
        cpus.append(cpu)
        for part, secs in timing_parts(p, wall).items():
            parts.setdefault(part, []).append(secs)
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "kamambare.cli", "--version"], capture_output=True, check=True)
        imports.append(time.perf_counter() - t0)
        t = doc["totals"]
        plans.append(t["planning_wall_s"])
        print(f"run {k + 1}: {wall:.2f} s wall (start-up included), CPU {cpu:.2f} s; planning "
              f"{t['planning_wall_s']:.2f} s wall on {t['planning_jobs']} process(es)"
              + ("" if other is None else f"   [{args.against}: {other['walls'][-1]:.2f} s wall, CPU "
                                          f"{other['cpus'][-1]:.2f} s]"), flush=True)
    assert doc is not None
    med = statistics.median(walls)
    contact = args.contact or "the scenario's"
    print(f"contact model: {contact}; drive: {drive_name(doc['drive'])}; load average {os.getloadavg()[0]:.2f} "
          "(the machine may be shared)")
    print(f"median of {len(walls)} runs: {med:.2f} s, worst {max(walls):.2f} s, CPU {statistics.median(cpus):.2f} s   "
          f"(target ≤ 1 s); the thesis's 56.99 s per cycle in MATLAB is {56.99 / med:.0f}× this")
    if other is not None:
        print(f"{args.against}, alternately in the same minutes: median {statistics.median(other['walls']):.2f} s wall, "
              f"CPU {statistics.median(other['cpus']):.2f} s, planning {statistics.median(other['plans']):.2f} s "
              f"(this tree: {med:.2f} s, CPU {statistics.median(cpus):.2f} s, planning {statistics.median(plans):.2f} s)")
    if parts:
        names = [k for k in ("start-up", "import", "build", "plan", "write") if k in parts]
        print("where the time went (medians): " + ", ".join(f"{k} {statistics.median(parts[k]):.3f} s" for k in names)
              + "   (start-up: the interpreter and the command line's own import, to main, and the exit; "
              "import: the planner's modules; plan target ≤ 0.3 s)")
    if other is not None and other["parts"]:
        names = [k for k in ("start-up", "import", "build", "plan", "write") if k in other["parts"]]
        print(f"{args.against}, where its time went (medians): "
              + ", ".join(f"{k} {statistics.median(other['parts'][k]):.3f} s" for k in names))
    for label, got in (("this tree", parts), (args.against, other["parts"] if other is not None else {})):
        names = [k for k in CPU_PARTS if k in got]
        if names:  # (a tree whose timing line has no CPU parts prints none)
            print(f"{label}, CPU (medians; the command's process, then its workers): "
                  + ", ".join(f"{k.removesuffix('_cpu')} {statistics.median(got[k]):.3f} s" for k in names))
    print(f"planning (median, from results.json): {statistics.median(plans):.2f} s (target ≤ 0.3 s); the rest of the "
          f"process (start-up, imports, writing): {statistics.median([w - p for w, p in zip(walls, plans)]):.2f} s; "
          f"`kamambare --version` alone {statistics.median(imports):.2f} s")
    print("per stage (last run):")
    for s in doc["stages"]:
        print(f"  {s['name']:<12} {s['method']:<12} k = {s['iterations']:>3}  t_proc = {s['t_proc_s']:.3f} s")
    print(f"  total t_proc = {sum(s['t_proc_s'] for s in doc['stages']):.2f} s over the stages")


if __name__ == "__main__":
    main()
