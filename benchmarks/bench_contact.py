"""The support-stage load under each contact model, and stage I planned under each.

    python benchmarks/bench_contact.py [--repeats 5] [--no-stage]

Prints medians over the repeats (the machine is shared; CPU time, the steadier figure) of SupportLoad.torques and
SupportLoad.load (τ and the three derivatives) for N = 100 samples of the default
stage I's chain, warm cache, θ moved by 1e-3 rad between calls; then stage I of the
default walk planned under each model: wall time, method, iterations and its Joule loss.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

import numpy as np

from kamambare import gait
from kamambare.gait.planner import build_walk
from kamambare.gait.scenario import default_scenario
from kamambare.mechanics.closed_chain import SupportChain
from kamambare.mechanics.contact import ContactSpec
from kamambare.mechanics.support_load import SupportLoad
from kamambare.output.results import stage_energies

MODELS = (("weld", "least_norm_torque"), ("grasp", "least_norm_torque"), ("thesis", "least_norm_torque"),
          ("thesis", "least_force"))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--no-stage", action="store_true")
    args = ap.parse_args()
    sc = default_scenario()
    ctx = gait.WalkContext.from_scenario(sc)
    st = gait.initial_state(ctx)
    spec = sc.stages[0]
    n = 100
    t = np.linspace(1, n, n) / n
    for model, reading in MODELS:
        ind = ("leg1_q4", "leg3_q4") if model == "thesis" else ("leg1_q1", "leg3_q1")
        chain = SupportChain(ctx.model, spec.grounded, st.q, ind, stage=spec.name, gravity_world=ctx.gravity,
                             contact=ContactSpec(model=model, thesis_reading=reading), surface_normal=ctx.normal)
        load = SupportLoad(chain)
        th = chain.chart_values(st.q) + np.c_[0.02 * t ** 2, -0.015 * t ** 2]
        dth = np.c_[0.004 * t, -0.003 * t]
        ddth = np.c_[0.0004 + 0 * t, -0.0003 + 0 * t]
        load.load(th, dth, ddth)
        times = {"torques": [], "load": []}
        for r in range(args.repeats):
            th = th + 1e-3
            t0 = time.process_time()
            load.torques(th, dth, ddth)
            t1 = time.process_time()
            load.load(th, dth, ddth)
            t2 = time.process_time()
            times["torques"].append(t1 - t0)
            times["load"].append(t2 - t1)
        print(f"{model:6s} {reading:17s} N = {n}: torques {1e3 * statistics.median(times['torques']):7.1f} ms, "
              f"load (τ and derivatives) {1e3 * statistics.median(times['load']):7.1f} ms CPU")
    if args.no_stage:
        return
    for model, reading in MODELS:
        s2 = dataclasses.replace(sc, contact=ContactSpec(model=model, thesis_reading=reading))
        c2 = gait.WalkContext.from_scenario(s2)
        stage = build_walk(s2)[0]
        t0, c0 = time.perf_counter(), time.process_time()
        res, _ = stage.plan(c2, gait.initial_state(c2))
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        e = stage_energies(res, c2.motor)
        print(f"stage I under {model:6s} {reading:17s}: {wall:6.2f} s wall, {cpu:6.2f} s CPU, {res.method}, {res.iterations} iterations, "
              f"Joule {e['joule_energy_J']:.3f} J")


if __name__ == "__main__":
    main()
