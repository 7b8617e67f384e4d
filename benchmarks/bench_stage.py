"""Benchmark of one swing stage (leg 2 of Kamambaré, 3 joints): prints its figures.

    python benchmarks/bench_stage.py [--quick] [--repeats K]

1. the thesis's fixed point where it contracts (J_m = 1e-3 kg m²), N = 100, ξ = 1e-7;
2. the safeguarded coupled SQP where it does not (J_m = 5e-6, the default), and on case 1;
3. the same coupled problem as one generic NLP (scipy SLSQP over the discretised controls,
   exact gradients), energies side by side with the fixed point's;
4. the stage at N = 100 … 1600 with the fitted growth exponent of the time (N = 10³ … 10⁴ and
   peak memory: benchmarks/bench_growth.py).

The project's solvers run in the banded formulation (the default); SLSQP works on the
condensed variables w (3N), with the exact gradients from the dense reference.  ``--slsqp-N``
also runs the SLSQP comparison at a larger N (e.g. 1000; it is dense: slow), and
``--slsqp-time-limit S`` stops each SLSQP run at its first iteration past S seconds and prints
what it reached (its energy, violation and iterations; the ratio then a lower bound).
Times are the median over ``--repeats`` runs (the machine is shared), wall clock; [1] and [2]'s
also in CPU time (``time.process_time``).  [2]'s coupled SQP at J_m = 5e-6 is also timed with the
per-process pattern caches emptied before each solve (the first stage of its structure in a process).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # small dense matrices: one thread is fastest

import numpy as np  # noqa: E402
from scipy.optimize import minimize  # noqa: E402

from kamambare.mechanics.loads import SwingLoad  # noqa: E402
from kamambare.optimise.coupled import CoupledSQP, solve_coupled  # noqa: E402
from kamambare.optimise.fixed_point import solve_fixed_point  # noqa: E402
from kamambare.optimise.qp import JointSpec, StageProblem, build_stage_qps  # noqa: E402
from kamambare.optimise.threads import single_thread_blas  # noqa: E402
from kamambare.robot.params import MotorParams  # noqa: E402

R = 1.0 / 719.0


def swing(J_m: float, N: int = 100, t_f: float = 60.0) -> StageProblem:
    """Leg 2 from the grounded stance (q1 0, q2 0.6, q3 −2.17) to q1 = 0.3, lifting via q2 = 0.9 at t_f/2."""
    specs = (
        JointSpec("leg2_q1", 0.0, 0.3, -0.78, 0.59, 2.8),
        JointSpec("leg2_q2", 0.6, 0.6, -0.3, 1.4, 2.8, ((N // 2, 0.9),)),
        JointSpec("leg2_q3", -2.17, -2.17, -2.8, -0.5, 2.8),
    )
    return StageProblem("II (l=2)", specs, N, t_f, MotorParams(J_m=J_m), R, V_max=12.0)


def _forget_patterns() -> bool:
    """Empty the per-process caches of the stages' structures (banded_sqp.sqp_patterns,
    sparse_lu.kkt_structure, banded.shared_store: the T = 0 QPs' KKT factors, the SQP's equalities and
    A Aᵀ's LU), so that the next solve builds them as the first stage of its structure in a process
    does (a plan's later stages of that structure find them: README, Speed)."""
    from kamambare.optimise import banded, banded_sqp, sparse_lu

    banded_sqp._sqp_patterns.clear()
    sparse_lu._kkt_structures.clear()
    banded.clear_shared_stores()
    return True


#: The last best_time's median CPU time [s] (``time.process_time``: the figure that holds on a shared machine).
LAST_CPU = [0.0]


def best_time(fn, repeats: int):  # type: ignore[no-untyped-def]
    """(result, median wall time [s]) over ``repeats`` runs; their median CPU time in ``LAST_CPU[0]``."""
    out, ts, cs = None, [], []
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
        cs.append(time.process_time() - c0)
    LAST_CPU[0] = float(np.median(cs))
    return out, float(np.median(ts))


def slsqp(problem: StageProblem, load: SwingLoad, W0: np.ndarray, maxiter: int = 500,  # type: ignore[no-untyped-def]
          exact: bool = True, time_limit: float | None = None):
    """The coupled problem as a generic NLP: scipy SLSQP over all joints' w = u/K_m.

    Constraints: linear equalities (terminal, via-points); window rows; |i| ≤ I_max and
    |V| ≤ V_max.  ``exact``: with the exact gradients and constraint Jacobians (the
    strongest baseline we can give it); else as a user without this method would call
    it, scipy's default finite-difference derivatives everywhere.
    """
    mats, _ = build_stage_qps(problem)
    sqp = CoupledSQP(problem, load, mats)
    N, n = problem.N, len(mats)
    scale = problem.motor.R_a * problem.dt
    cache: dict = {}

    def state(x):  # type: ignore[no-untyped-def]
        key = x.tobytes()
        if key not in cache:
            cache.clear()
            s = sqp.evaluate(x.reshape(n, N).T)
            if exact:
                Jt, _ = sqp.tau_jacobian(s)
                cache[key] = (s, np.eye(n * N) + sqp.kr * Jt)
            else:
                cache[key] = (s, None)
        return cache[key]

    def f(x):  # type: ignore[no-untyped-def]
        return scale * state(x)[0].f

    def g(x):  # type: ignore[no-untyped-def]
        s, Ji = state(x)
        return scale * 2.0 * Ji.T @ s.i.T.reshape(-1)

    Imax = np.repeat(sqp.Imax, N)

    def ineq(x):  # type: ignore[no-untyped-def]
        s, _ = state(x)
        i = s.i.T.reshape(-1)
        V = s.V.T.reshape(-1)
        th = sqp.Swin @ x
        return np.concatenate([Imax - i, Imax + i, sqp.Vmax - V, sqp.Vmax + V,
                               th - sqp.win_lo, sqp.win_hi - th])

    def ineq_jac(x):  # type: ignore[no-untyped-def]
        _, Ji = state(x)
        JV = sqp.Ra * Ji + sqp.Kb * sqp.Km * sqp.Gm
        return np.vstack([-Ji, Ji, -JV, JV, sqp.Swin, -sqp.Swin])

    if exact:
        cons = [
            {"type": "eq", "fun": lambda x: sqp.Aeq @ x - sqp.beq, "jac": lambda x: sqp.Aeq},
            {"type": "ineq", "fun": ineq, "jac": ineq_jac},
        ]
    else:
        cons = [{"type": "eq", "fun": lambda x: sqp.Aeq @ x - sqp.beq}, {"type": "ineq", "fun": ineq}]
    x0 = W0.T.reshape(-1)
    last: dict = {"x": x0, "nit": 0}

    def stop_after_limit(intermediate_result):  # type: ignore[no-untyped-def]
        last["x"], last["nit"] = intermediate_result.x.copy(), last["nit"] + 1
        if time_limit is not None and time.perf_counter() - t0 > time_limit:
            raise StopIteration

    t0, c0 = time.perf_counter(), time.process_time()
    with single_thread_blas():
        res = minimize(f, x0, jac=g if exact else None, constraints=cons, method="SLSQP",
                       options={"maxiter": maxiter, "ftol": 1e-14}, callback=stop_after_limit)
    elapsed = time.perf_counter() - t0
    res.cpu_s = time.process_time() - c0  # (CPU: the ratio that holds on a shared machine)
    if time_limit is not None and elapsed > time_limit and res.nit <= last["nit"]:
        res.status, res.message = 99, f"time limit {time_limit:g} s (stopped after iteration {last['nit']})"
        res.x, res.fun, res.nit = last["x"], f(last["x"]), last["nit"]
    viol = max(0.0, float(-ineq(res.x).min()), float(np.abs(sqp.Aeq @ res.x - sqp.beq).max()))
    return float(res.fun), elapsed, res, viol


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="skip SLSQP and N > 400")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--slsqp-N", type=int, nargs="*", default=[], help="also compare with SLSQP at these N")
    ap.add_argument("--slsqp-time-limit", type=float, default=None,
                    help="stop each SLSQP run at its first iteration past this many seconds (reported as reached)")
    args = ap.parse_args()
    load = SwingLoad(2)
    print("kamambare bench_stage: swing of leg 2, 3 joints, t_f = 60 s, xi = 1e-7, I_max 2.8 A, V_max 12 V")

    # 1. fixed point where it contracts
    p1 = swing(1e-3)
    fp, t_fp = best_time(lambda: solve_fixed_point(p1, load, certify=False), args.repeats)
    c_fp = LAST_CPU[0]
    cert, t_cert = best_time(lambda: solve_fixed_point(p1, load, certify=True, certificate_samples=4), 1)
    print(f"[1] fixed point, J_m = 1e-3, N = 100: converged={fp.converged} in {fp.iterations} iterations, "
          f"{1e3 * t_fp:.1f} ms wall, {1e3 * c_fp:.1f} ms CPU (target <= 10 ms); Joule {fp.energy.joule_J:.6f} J")
    print(f"    certificate: alpha (Frobenius) = {cert.lipschitz_bound:.4f} (max over 4 samples "
          f"{cert.lipschitz_sampled_max:.4f}), spectral radius = {cert.spectral_radius:.4f}, "
          f"observed ratio = {cert.observed_ratio:.4f}; with it {1e3 * t_cert:.1f} ms")

    # 2. coupled SQP
    co1, t_co1 = best_time(lambda: solve_coupled(p1, load, W0=fp.w), args.repeats)
    c_co1 = LAST_CPU[0]
    print(f"[2] coupled SQP, J_m = 1e-3 (from the fixed point): converged={co1.converged} in {co1.iterations} "
          f"iterations, {1e3 * t_co1:.1f} ms; Joule {co1.energy.joule_J:.6f} J "
          f"({100 * (1 - co1.energy.joule_J / fp.energy.joule_J):.2f} % below the fixed point)")
    p2 = swing(5e-6)
    fp2 = solve_fixed_point(p2, load, certify=True)
    co2, t_co2 = best_time(lambda: solve_coupled(p2, load), args.repeats)
    c_co2 = LAST_CPU[0]
    _, t_cold = best_time(lambda: solve_coupled(p2, load) if _forget_patterns() else None, args.repeats)
    c_cold = LAST_CPU[0]
    print(f"    fixed point, J_m = 5e-6: converged={fp2.converged} ({fp2.fixed_point_info['reason']} after "
          f"{fp2.iterations} it.), alpha = {fp2.lipschitz_bound:.3g}, rho = {fp2.spectral_radius:.3g}")
    print(f"    coupled SQP, J_m = 5e-6 (from the T = 0 QPs): converged={co2.converged} in {co2.iterations} "
          f"iterations, {1e3 * t_co2:.1f} ms wall, {1e3 * c_co2:.1f} ms CPU (target <= 30 ms); Joule {co2.energy.joule_J:.6f} J")
    print(f"    (the first solve of its structure in a process, its patterns and QDLDL's symbolic analysis built: "
          f"{1e3 * t_cold:.1f} ms wall, {1e3 * c_cold:.1f} ms CPU)")

    # 3. generic NLP
    if not args.quick:
        # the SQP's CPU time both ways: with its structure's patterns kept from an earlier solve in
        # the process (warm: a plan's later stages of a structure) and built for it (cold: the
        # first stage of its structure in a process, the caches emptied before each solve)
        best_time(lambda: solve_coupled(p1, load, W0=fp.w) if _forget_patterns() else None, args.repeats)
        c_cold1 = LAST_CPU[0]
        extra = []
        for N_s in args.slsqp_N:
            pS = swing(5e-6, N=N_s)
            # (one solve, the caches emptied first: its warm and cold time are the same one)
            coS, t_coS = best_time(lambda: solve_coupled(pS, load) if _forget_patterns() else None, 1)  # noqa: B023 (called at once)
            extra.append((f"J_m = 5e-6, N = {N_s}", pS, coS, None, t_coS, LAST_CPU[0], LAST_CPU[0]))
        for label, p, co, fpe, t_proj, c_proj, c_proj_cold in (
                ("J_m = 1e-3", p1, co1, fp.energy.joule_J, t_co1, c_co1, c_cold1),
                ("J_m = 5e-6", p2, co2, None, t_co2, c_co2, c_cold), *extra):
            mats, qps = build_stage_qps(p)
            W0 = np.column_stack([q.solve(np.zeros(p.N)).w for q in qps])
            fp_txt = f"{fpe:.6f} J" if fpe is not None else "n/a (does not converge)"
            hows = ((True, "exact gradients"), (False, "scipy's default finite differences")) if p.N <= 100 \
                else ((True, "exact gradients"),)
            for exact, how in hows:
                E, t_nlp, res, viol = slsqp(p, load, W0, exact=exact, time_limit=args.slsqp_time_limit)
                rel = (E - co.energy.joule_J) / co.energy.joule_J
                print(f"[3] SLSQP {label}, {how}: {res.nit} it., {t_nlp:.2f} s, status {res.status} ({res.message}), "
                      f"max violation {viol:.1e}; Joule SLSQP {E:.8f} J | coupled SQP {co.energy.joule_J:.8f} J | "
                      f"fixed point {fp_txt}; SLSQP − SQP = {rel:+.2e} relative; project "
                      f"{'at least ' if res.status == 99 else ''}{t_nlp / t_proj:.0f}× faster "
                      f"(wall; CPU {res.cpu_s:.2f} s against {1e3 * c_proj:.1f} ms with the patterns kept: "
                      f"{res.cpu_s / c_proj:.0f}×, against {1e3 * c_proj_cold:.1f} ms with them built (cold): "
                      f"{res.cpu_s / c_proj_cold:.0f}×)"
                      f"{' (SLSQP stopped unfinished, not at equal energy)' if res.status == 99 else ''}",
                      flush=True)

    # 4. scaling in N
    Ns = [100, 200, 400] if args.quick else [100, 200, 400, 800, 1600]
    N_coupled_max = Ns[-1]  # banded: both methods at every N
    times_fp, times_co = [], []
    for N in Ns:
        pN = swing(1e-3, N=N)
        sN, tN = best_time(lambda: solve_fixed_point(pN, load, certify=False), max(1, args.repeats // 2))
        times_fp.append(tN)
        line = (f"[4] N = {N:5d}: fixed point (J_m 1e-3) {1e3 * tN:9.1f} ms, {sN.iterations} it., "
                f"Joule {sN.energy.joule_J:.6f} J")
        if N <= N_coupled_max:
            pM = swing(5e-6, N=N)
            cM, tM = best_time(lambda: solve_coupled(pM, load), 1)
            times_co.append(tM)
            line += (f" | coupled (J_m 5e-6) {1e3 * tM:9.1f} ms, {cM.iterations} it., "
                     f"converged={cM.converged}, Joule {cM.energy.joule_J:.6f} J")
        print(line, flush=True)
    k_fp = np.polyfit(np.log(Ns), np.log(times_fp), 1)[0]
    k_co = np.polyfit(np.log(Ns[:len(times_co)]), np.log(times_co), 1)[0]
    print(f"[4] fitted growth: fixed point time ~ N^{k_fp:.2f} (N = {Ns[0]}..{Ns[-1]}), coupled SQP time ~ N^{k_co:.2f} "
          f"(N = {Ns[0]}..{Ns[len(times_co) - 1]})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
