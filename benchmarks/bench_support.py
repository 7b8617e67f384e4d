"""Support-stage load: per-call timings and the default walk's stage I.

    python benchmarks/bench_support.py [--repeats 5] [--stage-repeats 3] [--no-stage]
        [--reference] [--stage-reference] [--hessian] [--evaluations]

Prints medians over the repeats (the machine is shared: medians, not minima):

* SupportLoad.torques / .derivatives for N = 100 samples of stage I's chain, on
  a warm cache with small (1e-3 rad) and large (0.2 rad) moves of θ, and cold
  (continuation from q_start); with --reference also the slow reference
  SupportChain.load (central differences through the chain), once.
* stage I's optimisation alone: the fixed point at J_m = 1e-3 (where it contracts; target
  ≤ 5 × 20 ms) and the coupled SQP at the default J_m = 5e-6 (target ≤ 5 × 200 ms);
* the whole support stage "I" of examples/ideal-cycle.toml planned via kamambare.gait:
  wall time, the method, its iterations and step history, the load's share
  (calls and seconds in torques / derivatives).
* ``--hessian`` (alone): the support stages I and III (l=2,4) of the ideal cycle at N = 100, their
  coupled SQP (the banded one, from the T = 0 QPs) as the planner runs it (Gauss–Newton / the
  structured secant) against the same SQP given the closed chain's exact per-sample Hessian of the
  Lagrangian's second-order term — the independent torques' and the dependent motors' currents'
  (``SupportLoad.weighted_hessian_exact`` with ``dependent_weights``: 3n derivative calls a Hessian)
  — the first iteration Gauss–Newton (no multipliers yet); once with the SQP's reduced-PD test as
  it is (its P refused: each block made PSD) and once with the indefinite P taken as it is.
  Iterations, stop, loss, derivative calls and CPU; and the planned KKT point tested to second order
  (the reduced Hessian on the face the last subproblem held; where it is indefinite the SQP restarted
  from the point moved along its negative eigenvector). An experiment (docs/speed.md, "Session 9:
  support100"), not the planner's path.
* ``--evaluations`` (alone): the support load's calls of the packaged default's stage I chain, recorded
  as the planner makes them and replayed with the fast paths' reference switches (main's path) and as
  packaged, call by call alternately, outputs compared bit for bit (:func:`bench_evaluations`;
  docs/speed.md, "Session 10: supportload").
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from kamambare import gait
from kamambare.gait.scenario import parse_scenario

#: the scenario benchmarked: issue 13's cycle, the thesis's ideal drive (the packaged default's stage I
#: plans on an adaptive grid only the planner derives, which the direct stage solves below cannot take)
SCENARIO = Path(__file__).resolve().parents[1] / "examples" / "ideal-cycle.toml"



def posed_problem(sc, name: str):  # type: ignore[no-untyped-def]
    """Stage ``name``'s (problem, load) as the planner poses its first solve (SupportStage.posed_problem)."""
    from kamambare.gait.planner import stage_with_start

    ctx, stage, start = stage_with_start(sc, name)
    return stage.posed_problem(ctx, start)


def scenario_text() -> str:
    return SCENARIO.read_text(encoding="utf-8")


def default_scenario():  # type: ignore[no-untyped-def]
    return parse_scenario(scenario_text())
from kamambare.mechanics.closed_chain import SupportChain
from kamambare.mechanics.support_load import SupportLoad
from kamambare.optimise.threads import single_thread_blas


def quintic_path(chain: SupportChain, N: int, tf: float, delta) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # type: ignore[no-untyped-def]
    t = np.linspace(tf / N, tf, N) / tf
    S = 10 * t**3 - 15 * t**4 + 6 * t**5
    dS = (30 * t**2 - 60 * t**3 + 30 * t**4) / tf
    ddS = (60 * t - 180 * t**2 + 120 * t**3) / tf**2
    D = np.asarray(delta, float)
    return chain.chart_values(chain.q_start) + D * S[:, None], D * dS[:, None], D * ddS[:, None]


def timed(fn, repeats: int) -> str:  # type: ignore[no-untyped-def]
    """'wall / cpu' medians [ms] (the CPU time is the steadier figure on a shared machine)."""
    ts, cs = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        ts.append(time.perf_counter() - t0)
        cs.append(time.process_time() - c0)
    return f"{1e3 * statistics.median(ts):8.2f} / {1e3 * statistics.median(cs):8.2f}"


def bench_calls(repeats: int, reference: bool) -> None:
    sc = default_scenario()
    ctx = gait.WalkContext.from_scenario(sc)
    st = gait.initial_state(ctx)
    spec = sc.stages[0]
    chain = SupportChain(ctx.model, spec.grounded, st.q, ("leg1_q1", "leg3_q1"), stage=spec.name,
                         gravity_world=ctx.gravity)
    N = 100
    th, dth, ddth = quintic_path(chain, N, float(spec.t_f), [-0.05, 0.06])
    load = SupportLoad(chain)
    load.torques(th, dth, ddth)
    rng = np.random.default_rng(0)
    bump = np.sin(np.linspace(0, np.pi, N))[:, None] * np.array([1.0, -0.75])

    def moved(size: float):  # type: ignore[no-untyped-def]
        state = {"sign": 1.0}

        def call() -> None:
            state["sign"] = -state["sign"]
            load.torques(th + state["sign"] * size * bump + 1e-6 * rng.standard_normal(th.shape), dth, ddth)
        return call

    print(f"SupportLoad, stage I chain, N = {N} (median of {repeats}; wall / CPU):")
    with single_thread_blas():
        print(f"  torques, same theta (cache hit)        {timed(lambda: load.torques(th, dth, ddth), repeats)} ms")
        print(f"  torques, theta moved by 1e-3 rad       {timed(moved(1e-3), repeats)} ms")
        print(f"  torques, theta moved by 0.2 rad        {timed(moved(0.2), repeats)} ms")
        load.torques(th, dth, ddth)
        print(f"  derivatives, same theta                {timed(lambda: load.derivatives(th, dth, ddth), repeats)} ms")

        def cold() -> None:
            load.clear_cache()
            load.torques(th, dth, ddth)
        print(f"  torques, cold (continuation)           {timed(cold, max(1, repeats // 2))} ms")
        if reference:
            t0 = time.perf_counter()
            ref = load.reference_load(th, dth, ddth)
            t1 = time.perf_counter()
            ref_t = load.reference_load(th, dth, ddth, with_derivatives=False)
            t2 = time.perf_counter()
            fast = load.load(th, dth, ddth)
            print(f"  reference SupportChain.load: torques {1e3 * (t2 - t1):8.1f} ms, with FD derivatives "
                  f"{1e3 * (t1 - t0):8.1f} ms (once)")
            print(f"  agreement: |tau| {np.abs(fast.tau - ref_t.tau).max():.2e} N m; derivatives rel. "
                  + ", ".join(f"{nm} {np.abs(a - b).max() / np.abs(b).max():.1e}" for nm, a, b in
                              zip(("d/dth", "d/ddth", "d/dddth"), (fast.dtau_dq, fast.dtau_dv, fast.dtau_da),
                                  (ref.dtau_dq, ref.dtau_dv, ref.dtau_da))))


class ReferenceSupportLoad:
    """The load as it was before the fast path: SupportChain.load (continuation
    from q_start, central differences through the whole chain) for everything."""

    def __init__(self, chain: SupportChain) -> None:
        self.chain = chain
        self.joint_names = tuple(chain.independent)

    def torques(self, theta, dtheta, ddtheta):  # type: ignore[no-untyped-def]
        return self.chain.load(theta, dtheta, ddtheta, with_derivatives=False).tau

    def derivatives(self, theta, dtheta, ddtheta):  # type: ignore[no-untyped-def]
        s = self.chain.load(theta, dtheta, ddtheta, with_derivatives=True)
        return s.dtau_dq, s.dtau_dv, s.dtau_da


def bench_stage(repeats: int, reference: bool = False) -> None:
    sc = default_scenario()
    cls = ReferenceSupportLoad if reference else SupportLoad
    saved = gait.support.SupportLoad
    gait.support.SupportLoad = cls  # type: ignore[misc,assignment]
    stats: list[dict] = []
    for _ in range(repeats):
        ctx = gait.WalkContext.from_scenario(sc)
        state = gait.initial_state(ctx)
        stage = gait.build_walk(sc)[0]
        acc = {"torques": [0, 0.0], "derivatives": [0, 0.0]}
        orig = {name: getattr(cls, name) for name in acc}

        def wrap(name):  # type: ignore[no-untyped-def]
            def f(self, *a, **k):  # type: ignore[no-untyped-def]
                t0 = time.process_time()
                try:
                    return orig[name](self, *a, **k)
                finally:
                    acc[name][0] += 1
                    acc[name][1] += time.process_time() - t0
            return f
        for name in acc:
            setattr(cls, name, wrap(name))
        try:
            t0, c0 = time.perf_counter(), time.process_time()
            res, _ = stage.plan(ctx, state)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        finally:
            for name, fn in orig.items():
                setattr(cls, name, fn)
        stats.append({"wall": wall, "cpu": cpu, "res": res, "acc": acc})
    gait.support.SupportLoad = saved  # type: ignore[misc]
    walls = [s["wall"] for s in stats]
    res = stats[0]["res"]
    print(f"\nstage {res.name} of the default walk (gait SupportStage.plan) with {cls.__name__}, {repeats} runs:")
    cpus = [s["cpu"] for s in stats]
    print(f"  wall: median {statistics.median(walls):.3f} s (runs: {', '.join(f'{w:.2f}' for w in walls)}); "
          f"CPU: median {statistics.median(cpus):.3f} s")
    tl = statistics.median(s["acc"]["torques"][1] + s["acc"]["derivatives"][1] for s in stats)
    a = stats[0]["acc"]
    print(f"  in the load (CPU): median {tl:.3f} s  (torques {a['torques'][0]} calls, derivatives "
          f"{a['derivatives'][0]} calls)")
    print(f"  method {res.method}, iterations {res.iterations}, converged {res.converged}, "
          f"Joule {res.coupled_joule_energy_J}")
    print("  step history: " + " ".join(f"{x:.2g}" for x in res.residual_history))
    for note in res.notes:
        print(f"  note: {note}")


def bench_methods(repeats: int) -> None:
    """The issue's support-stage figures: stage I's optimisation alone (problem and load as the
    planner builds them), by the fixed point where it contracts (J_m = 1e-3; target 5 × 20 ms)
    and by the coupled SQP where it does not (the default J_m = 5e-6; target 5 × 200 ms)."""
    import kamambare.gait.support as G  # the support stage calls the name _solve it imported from gait.stage
    from kamambare.optimise.fixed_point import solve_fixed_point
    from kamambare.optimise.method import solve_stage

    captured = {}

    def capture(problem, load, ctx):  # type: ignore[no-untyped-def]
        captured["args"] = (problem, load)
        raise StopIteration

    original = G._solve
    G._solve = capture
    try:
        for J_m in ("1.0e-3", "5.0e-6"):
            sc = parse_scenario(scenario_text().replace("J_m = 5.0e-6", f"J_m = {J_m}"))
            ctx = gait.WalkContext.from_scenario(sc)
            try:
                gait.build_walk(sc)[0].plan(ctx, gait.initial_state(ctx))
            except StopIteration:
                pass
            problem, load = captured["args"]
            if J_m == "1.0e-3":
                walls = []
                for _ in range(repeats):
                    t0 = time.perf_counter()
                    fp = solve_fixed_point(problem, load, xi=1e-7, max_iterations=60, certify=False)
                    walls.append(time.perf_counter() - t0)
                print(f"\nstage I, fixed point (J_m = 1e-3): converged={fp.converged} in {fp.iterations} iterations, "
                      f"median {1e3 * statistics.median(walls):.1f} ms, best {1e3 * min(walls):.1f} ms "
                      f"(target <= 100 ms = 5 x 20 ms); Joule {fp.energy.joule_J:.6f} J")
            else:
                walls = []
                for _ in range(repeats):
                    t0 = time.perf_counter()
                    co = solve_stage(problem, load)  # auto, as the planner: the precondition, then the SQP
                    walls.append(time.perf_counter() - t0)
                print(f"stage I, auto (J_m = 5e-6): {co.notes[-1]}; coupled SQP from the T = 0 QPs: "
                      f"converged={co.converged} in {co.iterations} iterations, median "
                      f"{statistics.median(walls):.3f} s, best {min(walls):.3f} s, the check included "
                      f"(target <= 1 s = 5 x 200 ms); Joule {co.energy.joule_J:.8f} J")
    finally:
        G._solve = original


def bench_hessian() -> None:
    """``--hessian``: the module text's experiment (what an exact support Hessian would buy)."""
    import re

    from kamambare.optimise import banded_sqp as B
    from kamambare.optimise.banded import build_banded_stage

    text = scenario_text()
    head, sep, tail = text.partition("[[stages]]")
    text = re.sub(r"(?m)^N = \d+", "N = 100", head, count=1) + sep + re.sub(r"(?m)^N = \d+.*$", "", tail)
    text = re.sub(r"(?m)^grid_check = true", "grid_check = false", text, count=1)
    sc = parse_scenario(text)

    def capture(name: str):  # type: ignore[no-untyped-def]
        return posed_problem(sc, name)

    class WithHessian:
        """The support load with a ``weighted_hessian`` (so that the SQP takes the curvature path)."""

        def __init__(self, load) -> None:  # type: ignore[no-untyped-def]
            self._load = load

        def __getattr__(self, name):  # type: ignore[no-untyped-def]
            return getattr(self._load, name)

        def weighted_hessian(self, *a, **k):  # type: ignore[no-untyped-def]
            raise AssertionError("the experiment's SQP calls weighted_hessian_exact itself")

    class ExactSQP(B.BandedSQP):
        take_indefinite = False
        hessians = 0

        def curvature(self, s, weights):  # type: ignore[no-untyped-def]
            self.hessians += 1
            if self.hessians == 1:  # (no multipliers yet: Gauss–Newton, as the planner's first step)
                return np.zeros((self.N, 3 * self.n, 3 * self.n))
            H = self.load._load.weighted_hessian_exact(
                s.TH, s.DTH, s.ddth, self.kr * weights, step=1e-5,
                dependent_weights=2.0 * self._wt(s.idep), motor=self.p.motor, r=self.p.r)
            return self.T.T @ H @ self.T

        def reduced_pd(self, P) -> bool:  # type: ignore[no-untyped-def]
            return True if self.take_indefinite else super().reduced_pd(P)

    def second_order(problem, load, stage, sqp, s) -> None:  # type: ignore[no-untyped-def]
        """The planner's KKT point tested to second order: the exact Hessian of the Lagrangian on the
        face the last subproblem held (the equalities and the held bounds; dense, N = 100), and where it
        has a negative eigenvalue the SQP restarted from the point moved along it (feasible: on the face)."""
        import scipy.linalg as sl

        from kamambare.optimise.solution import assemble_solution

        H = load.weighted_hessian_exact(s.TH, s.DTH, s.ddth, sqp.kr * sqp.weights_from(s, sqp.last_mg), step=1e-5,
                                        dependent_weights=2.0 * sqp._wt(s.idep), motor=problem.motor, r=problem.r)
        Jr = np.concatenate([sqp.local_jacobian(s), sqp.dependent_jacobian(s)], axis=1)
        P = sqp.B_pattern.csc(2.0 * (Jr.transpose(0, 2, 1) @ sqp._wt(Jr)) + sqp.T.T @ H @ sqp.T).toarray()
        held = np.flatnonzero(sqp.last_mx != 0)
        E = np.zeros((held.size, P.shape[0]))
        E[np.arange(held.size), held] = 1.0
        Z = sl.null_space(np.vstack([sqp.Aeq.toarray(), E]))
        ev, V = np.linalg.eigh(Z.T @ (0.5 * (P + P.T)) @ Z)
        print(f"      second order: {held.size} bounds held, face of dimension {Z.shape[1]}, smallest eigenvalues of "
              f"the reduced Hessian {', '.join(f'{e:.3g}' for e in ev[:3])}")
        if ev[0] >= 0:
            return
        dW, dTH, dDTH = sqp.split(Z @ V[:, 0])
        t = 3e-3
        for sg in (1.0, -1.0):
            tr = sqp.evaluate(s.W + sg * t * dW, s.TH + sg * t * dTH, s.DTH + sg * t * dDTH)
            print(f"      along its eigenvector, ±{t:g}: f − f* = {tr.f - s.f:.3e} (model ½t²λ = {0.5 * t * t * ev[0]:.3e}), "
                  f"violation {tr.viol:.1e}")
        again = B.BandedSQP(problem, load, stage)
        s2, h2, ok2, why2 = again.solve(s.W + t * dW, s.TH + t * dTH, s.DTH + t * dDTH, max_iterations=400)
        e1 = assemble_solution(problem, stage, s.W, load, iterations=1, residual_history=[0.0], converged=True,
                               method="coupled-sqp").energy
        e2 = assemble_solution(problem, stage, s2.W, load, iterations=1, residual_history=[0.0], converged=True,
                               method="coupled-sqp").energy
        print(f"      restarted there: {len(h2)} iterations, {'converged' if ok2 else 'NOT converged'} ({why2}); "
              f"Joule {e1.joule_J:.9g} → {e2.joule_J:.9g} J ({(e2.joule_J - e1.joule_J) / e1.joule_J:+.3e}), "
              f"electrical {e1.net_electrical_J:.9g} → {e2.net_electrical_J:.9g} J")

    class Recording(B.BandedSQP):
        def subproblem(self, *a, **k):  # type: ignore[no-untyped-def]
            out = super().subproblem(*a, **k)
            self.last_mg, self.last_mx = out[1], out[2]
            return out

    print("support stages of the ideal cycle at N = 100: the banded SQP as planned against an exact support Hessian")
    with single_thread_blas():
        for name in ("I", "III (l=2,4)"):
            problem, load = capture(name)
            stage = build_banded_stage(problem)
            N, n = problem.N, len(problem.joints)
            W0 = np.column_stack([q.w for q in stage.solve_all(np.zeros((N, n)))])
            th, dth, _ = stage.trajectory(W0)
            for label in ("as planned (Gauss-Newton / secant)", "exact Hessian, the reduced-PD test as is",
                          "exact Hessian, indefinite P taken"):
                exact = label.startswith("exact")
                ld = WithHessian(load) if exact else load
                sqp = (ExactSQP if exact else Recording)(problem, ld, stage)
                sqp.take_indefinite = label.endswith("taken")
                calls0 = load.stats["calls"]
                c0 = time.process_time()
                state, hist, ok, why = sqp.solve(W0, th[1:], dth[1:], max_iterations=60)
                cpu = time.process_time() - c0
                print(f"  {name:12s} {label:42s} {len(hist):2d} iterations, {'converged' if ok else 'NOT converged'} "
                      f"({why}), f = {state.f:.15g}, {load.stats['calls'] - calls0} load calls, CPU {cpu:.3f} s")
                print("      steps " + " ".join(f"{x:.2g}" for x in hist))
                if not exact:
                    second_order(problem, load, stage, sqp, state)


def bench_second_order(N: int, mode: str = "escape", restart_model: str | None = None,
                       jump_after: int | None = None) -> None:
    """``--second-order``: the planner's second-order test and escape
    (:func:`kamambare.optimise.second_order.check_and_escape`) on the ideal cycle's support stages I and
    III (l=2,4) at N, as the planner poses them (the stage's after-the-fact checks not run here).
    ``restart_model``: the escape's restart model (:func:`kamambare.optimise.second_order.restart`; None: the default).
    ``jump_after``: :data:`kamambare.optimise.second_order.JUMP_AFTER` for this run (None: the default; 0: the
    restart's walk without the front jump, the restart of before session 11)."""
    import re

    from kamambare.optimise import second_order as SO
    from kamambare.optimise.banded_sqp import solve_coupled_banded
    from kamambare.optimise.second_order import check_and_escape

    if jump_after is not None:
        SO.JUMP_AFTER = jump_after

    text = scenario_text()
    head, sep, tail = text.partition("[[stages]]")
    text = re.sub(r"(?m)^N = \d+", f"N = {N}", head, count=1) + sep + re.sub(r"(?m)^N = \d+.*$", "", tail)
    text = re.sub(r"(?m)^grid_check = true", "grid_check = false", text, count=1)
    text = re.sub(r"(?m)^\[optimizer\].*$", "[optimizer]\nsecond_order = \"off\"", text, count=1)
    sc = parse_scenario(text)

    def capture(name: str):  # type: ignore[no-untyped-def]
        return posed_problem(sc, name)

    print(f"support stages of the ideal cycle at N = {N}: second-order test ({mode}; restart model "
          f"{restart_model or 'default'}; front jump after {SO.JUMP_AFTER or 'never'} iterations)")
    with single_thread_blas():
        for name in ("I", "III (l=2,4)"):
            problem, load = capture(name)
            c0 = time.process_time()
            sol = solve_coupled_banded(problem, load)
            c1 = time.process_time()
            best, rep = check_and_escape(problem, load, sol, mode, restart_model=restart_model)
            c2 = time.process_time()
            print(f"  {name:12s} SQP {sol.iterations} iterations, CPU {c1 - c0:.3f} s; second order CPU {c2 - c1:.3f} s")
            print(f"      {rep.note()}")
            for k, r in enumerate(rep.rounds):
                print(f"      round {k}: smallest {r['smallest']:.4g}, next {r['second']}, face {r['face_dim']}, "
                      f"{r['held_bounds']} bounds / {r['held_rows']} rows held ({r['method']})")
            print(f"      Joule {sol.energy.joule_J:.9g} -> {best.energy.joule_J:.9g} J, electrical "
                  f"{sol.energy.net_electrical_J:.9g} -> {best.energy.net_electrical_J:.9g} J")


#: the reference switches of the support load's bit-for-bit fast paths (session 10, supportload):
#: (on the SupportLoad, on its contact distribution) — what ``--evaluations`` times the packaged load against
REFERENCE_SWITCHES = ({"reduced_kinematics": False, "lean_values": False}, {"predicted_windows": False})


def bench_evaluations(stage: str = "I") -> None:
    """``--evaluations``: the support load's evaluations as the planner makes them, before / after.

    Plans stage ``stage``'s chain of the packaged default (the drive, the adaptive grid's N/2 plans,
    the N and 2N plans: ``bench_double_plan.phases``) recording every call of each SupportLoad it
    builds (torques, with_dependent, load, trajectory, with their inputs), then replays each plan's
    calls on two fresh loads posed as the planner poses them — one with the fast paths' reference
    switches (:data:`REFERENCE_SWITCHES`: main's path), one as packaged — call by call alternately
    (the same minutes), checking every output array of the two equal bit for bit.  Prints per kind
    and N the median CPU a call of each and their ratio, and the totals."""
    import sys

    from kamambare.gait.planner import stage_with_start
    from kamambare.gait.scenario import default_scenario as packaged_default
    from kamambare.mechanics import support_load as SL

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import bench_double_plan

    calls: dict = {}
    order: list = []
    alive: list = []  # (the recorded loads kept alive: an id is a load's only while it lives)
    real = {nm: getattr(SL.SupportLoad, nm) for nm in ("torques", "with_dependent", "load", "trajectory")}

    def recording(nm):  # type: ignore[no-untyped-def]
        def inner(self, *a, **k):  # type: ignore[no-untyped-def]
            if id(self) not in calls:
                calls[id(self)] = []
                order.append(id(self))
                alive.append(self)
            calls[id(self)].append((nm, tuple(np.array(x, dtype=float) for x in a)))
            return real[nm](self, *a, **k)
        return inner

    for nm in real:
        setattr(SL.SupportLoad, nm, recording(nm))
    try:
        bench_double_plan.phases(stage)
    finally:
        for nm, fn in real.items():
            setattr(SL.SupportLoad, nm, fn)

    def arrays(out) -> list:  # type: ignore[no-untyped-def]
        if isinstance(out, np.ndarray):
            return [out]
        if isinstance(out, tuple):
            return [out[0], out[1].tau, out[1].dtheta, out[1].ddtheta]
        if hasattr(out, "dtau_dq"):
            d = out.dependent
            return [out.tau, out.dtau_dq, out.dtau_dv, out.dtau_da, d.tau, d.dtheta, d.ddtheta, d.d_tau,
                    d.d_dtheta, d.d_ddtheta]
        return [out.q, out.tau, out.lam]

    ctx, st, start = stage_with_start(packaged_default(), stage)
    times: dict = {}
    unequal = 0
    with single_thread_blas():
        for key in order:
            (_, ref), (_, fast) = st.posed_problem(ctx, start), st.posed_problem(ctx, start)
            for obj, switches in zip((ref, ref.contact), REFERENCE_SWITCHES):
                for k, v in switches.items():
                    setattr(obj, k, v)
            for i, (nm, a) in enumerate(calls[key]):
                got = {}
                handed = fast.stats["handed_over"]
                for who in (("ref", "fast") if i % 2 == 0 else ("fast", "ref")):
                    load = ref if who == "ref" else fast
                    c0 = time.process_time()
                    try:
                        out = getattr(load, nm)(*a)
                        got[who] = (time.process_time() - c0, arrays(out))
                    except Exception as e:  # (a trial outside the domain: the same error both ways)
                        got[who] = (time.process_time() - c0, [type(e).__name__])
                same = len(got["ref"][1]) == len(got["fast"][1]) and all(
                    (x == y) if isinstance(x, str) else np.array_equal(x, y) for x, y in zip(got["ref"][1], got["fast"][1]))
                unequal += not same
                kind = "values" if nm in ("torques", "with_dependent") else ("with derivatives" if nm == "load" else nm)
                if nm == "load" and fast.stats["handed_over"] > handed:  # (the last evaluation's, not computed)
                    kind = "handed over"
                times.setdefault((kind, a[0].shape[0]), []).append((got["ref"][0], got["fast"][0]))
    print(f"\nstage {stage}'s support-load calls replayed, reference switches (main's path) / as packaged, "
          f"CPU [ms] a call, medians:")
    tr = tf = 0.0
    for (kind, n), ts in sorted(times.items(), key=lambda x: (x[0][1], x[0][0])):
        t = np.array(ts)
        tr, tf = tr + t[:, 0].sum(), tf + t[:, 1].sum()
        print(f"  N = {n:4d} {kind:17s} {len(t):4d} calls: {1e3 * np.median(t[:, 0]):7.2f} / {1e3 * np.median(t[:, 1]):7.2f} "
              f"(ratio of the pairs' medians {np.median(t[:, 1] / np.maximum(t[:, 0], 1e-9)):.3f})")
    print(f"  all calls: {tr:.2f} / {tf:.2f} s CPU ({tf / tr:.3f}); outputs unequal (bit for bit) in {unequal} calls")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--stage-repeats", type=int, default=3)
    ap.add_argument("--no-stage", action="store_true")
    ap.add_argument("--methods-only", action="store_true", help="only the stage I method timings")
    ap.add_argument("--reference", action="store_true", help="also time the slow reference (≈ seconds)")
    ap.add_argument("--stage-reference", action="store_true",
                    help="also plan stage I once with the reference load (the 'before' figure, ≈ 1 min)")
    ap.add_argument("--second-order", choices=("escape", "check"), default=None,
                    help="only the planner's second-order test (and escape) on the support stages")
    ap.add_argument("--N", type=int, default=100, help="intervals for --second-order")
    ap.add_argument("--restart-model", choices=("exact-start", "gauss-newton", "secant"), default=None,
                    help="--second-order escape: the restart's model (default: second_order.RESTART_MODEL)")
    ap.add_argument("--jump-after", type=int, default=None,
                    help="--second-order escape: the restart's front jump after this many iterations "
                         "(default: second_order.JUMP_AFTER; 0: the walk without it)")
    ap.add_argument("--hessian", action="store_true", help="only the exact-Hessian experiment on the support stages")
    ap.add_argument("--evaluations", action="store_true",
                    help="only the support load's calls of the default's stage I chain, replayed: main's path / packaged")
    args = ap.parse_args()
    if args.evaluations:
        bench_evaluations()
        return
    if args.second_order:
        bench_second_order(args.N, args.second_order, args.restart_model, args.jump_after)
        return
    if args.hessian:
        bench_hessian()
        return
    if args.methods_only:
        with single_thread_blas():
            bench_methods(args.repeats)
        return
    bench_calls(args.repeats, args.reference)
    if not args.no_stage:
        bench_stage(args.stage_repeats)
        if args.stage_reference:
            bench_stage(1, reference=True)
    with single_thread_blas():
        bench_methods(args.repeats)


if __name__ == "__main__":
    main()
