#!/usr/bin/env python3
"""Benchmark: time and peak memory of one stage against N (the banded formulation).

    python benchmarks/bench_growth.py [--N 1000 2000 5000 10000] [--repeats 3] [--cases ...] [--contact weld]

Cases (each N in a fresh process, so that its peak RSS is its own):

* swing-fp: the swing of leg 2 (3 joints, via-point), the thesis's fixed point at J_m = 1e-3
  (where it contracts), ξ = 1e-7, certificate off;
* swing-sqp: the same swing by the coupled SQP at the default J_m = 5e-6 (from N = 1000 by the grid
  continuation of kamambare/optimise/continuation.py: the stage first solved at N / 10, its levels printed,
  with what the fine level's first subproblem did from the coarse active set prolonged: its KKT repairs and
  their outcome, "exact" — no PIQP there — or "far" / "budget" / "cycle" — PIQP then);
* support-fp / support-sqp: stage I of the default walk (the closed chain's load, the
  problem as the planner poses it, at N samples, on the uniform grid) by the fixed point (J_m = 1e-3) and the
  coupled SQP (J_m = 5e-6);
* swing-cert: the §6.4 check and the certificate alone (ρ by ARPACK on the operator, α exact
  up to 3000 columns, estimated above).

Prints per case and N the median wall and CPU time over ``--repeats`` (the machine is shared:
CPU time is the robust figure), the iterations, the Joule loss and the process's peak RSS, and
for the SQP the counters of its run (exact steps, active-set repairs, PIQP solves and iterations,
KKT factorisations (QDLDL, SuperLU): what grows with N, outer iterations or the work per iteration); then the
growth exponents (wall, CPU) of the time between the smallest and the largest N (target ≤ 1.2
between 10³ and 10⁴) and the slope of the peak RSS [kB per sample].
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import statistics
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

R = 1.0 / 719.0
CASES = ("swing-fp", "swing-sqp", "support-fp", "support-sqp", "swing-cert")


def swing(J_m: float, N: int):  # type: ignore[no-untyped-def]
    from kamambare.optimise.qp import JointSpec, StageProblem
    from kamambare.robot.params import MotorParams

    specs = (
        JointSpec("leg2_q1", 0.0, 0.3, -0.78, 0.59, 2.8),
        JointSpec("leg2_q2", 0.6, 0.6, -0.3, 1.4, 2.8, ((N // 2, 0.9),)),
        JointSpec("leg2_q3", -2.17, -2.17, -2.8, -0.5, 2.8),
    )
    return StageProblem("II (l=2)", specs, N, 60.0, MotorParams(J_m=J_m), R, V_max=12.0)


def support(J_m: str, N: int, contact: str | None = None):  # type: ignore[no-untyped-def]
    """Stage I's problem and load as the planner builds them (captured), at N samples
    (``contact``: the ``[contact] model`` to use instead of the scenario's)."""
    import kamambare.gait.stage as stage_mod
    from kamambare import gait
    from kamambare.gait.scenario import default_scenario_text, parse_scenario

    captured = {}

    def capture(problem, load, **kw):  # type: ignore[no-untyped-def]
        captured["args"] = (problem, load)
        raise StopIteration

    real = stage_mod.solve_stage
    stage_mod.solve_stage = capture
    try:
        import re

        text = default_scenario_text().replace("J_m = 5.0e-6", f"J_m = {J_m}")
        # (the default stage I's grid = "adaptive" is derived by the planner from its N/2 plan, which
        # this capture does not run: the stage at N on the uniform grid, as before that default)
        text = re.sub(r'(?m)^grid = "adaptive"', 'grid = "uniform"', text)
        if contact is not None:
            text = re.sub(r'(?m)^model = "[a-z]+"', f'model = "{contact}"', text, count=1)
        sc = parse_scenario(text)
        ctx = gait.WalkContext.from_scenario(sc)
        try:
            gait.build_walk(sc)[0].plan(ctx, gait.initial_state(ctx))
        except StopIteration:
            pass
    finally:
        stage_mod.solve_stage = real
    problem, load = captured["args"]
    return replace(problem, N=N), load


def one(case: str, N: int, repeats: int, contact: str | None = None) -> dict:
    from kamambare.mechanics.loads import SwingLoad
    from kamambare.optimise.coupled import solve_coupled
    from kamambare.optimise.fixed_point import solve_fixed_point, start_check
    from kamambare.optimise.threads import single_thread_blas

    if case.startswith("swing"):
        problem, load = swing(1e-3 if case == "swing-fp" else 5e-6, N), SwingLoad(2)
    else:
        problem, load = support("1.0e-3" if case == "support-fp" else "5.0e-6", N, contact)
    if case.endswith("fp"):
        def run():  # type: ignore[no-untyped-def]
            return solve_fixed_point(problem, load, certify=False)
    elif case.endswith("sqp"):
        def run():  # type: ignore[no-untyped-def]
            return solve_coupled(problem, load)
    else:
        def run():  # type: ignore[no-untyped-def]
            return start_check(problem, load)
    walls, cpus = [], []
    out = None
    with single_thread_blas():
        for _ in range(repeats):
            t0, c0 = time.perf_counter(), time.process_time()
            out = run()
            walls.append(time.perf_counter() - t0)
            cpus.append(time.process_time() - c0)
    rss_kB = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    info = {"case": case, "N": N, "median_s": statistics.median(walls), "walls": walls,
            "median_cpu_s": statistics.median(cpus), "rss_kB": rss_kB}
    if hasattr(out, "energy"):
        info.update(iterations=out.iterations, converged=out.converged, joule=out.energy.joule_J,
                    stats=out.fixed_point_info.get("sqp_stats"))
        cont = out.fixed_point_info.get("continuation")
        if cont:  # (the grid continuation's coarse solves, nested: kamambare/optimise/continuation.py)
            levels = []
            while cont:
                st = cont.get("coarse_stats") or {}
                levels.append({"N": cont["N_coarse"], "iterations": cont["coarse_iterations"], "hint": cont.get("hint"),
                               "N_fine": cont["N_coarse"] * cont["factor"],
                               "piqp": st.get("piqp_solves", 0) + st.get("piqp_relaxed_solves", 0),
                               "kkt_ldl": st.get("kkt_ldl", 0), "wall_s": cont["coarse_t_proc_s"]})
                cont = cont.get("coarse_continuation")
            info["continuation"] = levels
    else:
        info.update(rho=out.spectral_radius, alpha=out.frobenius)
    return info


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--N", type=int, nargs="+", default=[1000, 2000, 5000, 10000])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=CASES)
    ap.add_argument("--contact", default=None,
                    help="[contact] model for the support cases (e.g. weld: its load is cheap, so the time is the solver's)")
    ap.add_argument("--one", nargs=2, metavar=("CASE", "N"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(one(args.one[0], int(args.one[1]), args.repeats, args.contact)))
        return
    for case in args.cases:
        rows = []
        for N in args.N:
            p = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--one", case, str(N),
                                "--repeats", str(args.repeats),
                                *([] if args.contact is None else ["--contact", args.contact])],
                               check=False, capture_output=True, text=True)
            if p.returncode != 0:
                print(f"{case} N = {N}: failed\n{p.stderr[-1500:]}")
                break
            r = json.loads(p.stdout.strip().splitlines()[-1])
            rows.append(r)
            extra = (f"k = {r['iterations']:>3}, converged {r['converged']}, Joule {r['joule']:.15g} J"
                     if "joule" in r else f"rho {r['rho']:.4g}, alpha {r['alpha']:.4g}")
            print(f"{case:<12} N = {N:>6}: {r['median_s']:8.3f} s wall, {r['median_cpu_s']:8.3f} s CPU "
                  f"(medians of {len(r['walls'])}), peak RSS {r['rss_kB'] / 1024:7.1f} MiB, {extra}", flush=True)
            if r.get("stats"):
                st = r["stats"]
                print(f"{'':<12}   per SQP run: {st['exact_steps']} exact steps of {r['iterations']} "
                      f"({st['shortcuts']} warm), "
                      f"{st['repairs']} active-set repairs ({st.get('warm_repairs', 0)} of the last step's set), "
                      f"{st['piqp_solves']} PIQP solves of the whole QP and "
                      f"{st.get('piqp_relaxed_solves', 0)} without G's rows ({st.get('piqp_relaxed_used', 0)} taken) "
                      f"({st['piqp_iterations']} PIQP iterations, {st.get('piqp_fallbacks', 0)} convexified "
                      f"after a failed augmented solve), {st['kkt_factorisations']} KKT LUs, "
                      f"{st['kkt_bordered']} bordered solves, {st.get('kkt_ldl', 0)} QDLDL solves "
                      f"({st.get('kkt_ldl_rejected', 0)} not trusted: SuperLU then), "
                      f"{st.get('kkt_refinements', 0)} refinement steps "
                      f"({st.get('kkt_refine_backward_stops', 0)} refinements stopped at round-off), "
                      f"{st.get('far_piqp_points', 0)} long steps taken as PIQP's point, "
                      f"{st.get('held_roundoff', 0)} accepted at a held row's round-off, "
                      f"{st.get('cycles', 0)} repair cycles, {st.get('piqp_retries', 0)} PIQP runs again at 1e-10",
                      flush=True)
            for lv in r.get("continuation", []):
                h = lv.get("hint")
                hint = (f"; N = {lv['N_fine']}'s first subproblem from its active set prolonged: {h['repairs']} "
                        f"KKT repairs, {h['outcome']}" if h else "")
                print(f"{'':<12}   started from the stage at N = {lv['N']} (grid continuation): {lv['iterations']} SQP "
                      f"iterations there, {lv['piqp']} PIQP solves, {lv['kkt_ldl']} QDLDL solves, "
                      f"{lv['wall_s']:.3f} s wall (in the figures above){hint}", flush=True)
        if len(rows) >= 2:
            a, b = rows[0], rows[-1]
            p_t = math.log(b["median_s"] / a["median_s"]) / math.log(b["N"] / a["N"])
            p_c = math.log(b["median_cpu_s"] / a["median_cpu_s"]) / math.log(b["N"] / a["N"])
            slope = (b["rss_kB"] - a["rss_kB"]) / (b["N"] - a["N"])
            print(f"{case:<12} load average {os.getloadavg()[0]:.2f} (shared machine: same-run ratios)")
            print(f"{case:<12} growth exponent of the time, N = {a['N']} → {b['N']}: wall {p_t:.2f}, CPU {p_c:.2f} "
                  f"(target ≤ 1.2); "
                  f"peak RSS slope {slope:.2f} kB per sample\n", flush=True)


if __name__ == "__main__":
    main()
