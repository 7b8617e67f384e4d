"""Grid continuation for the banded coupled SQP at large N: the stage first solved on a coarser grid.

A cold start of the SQP (:func:`kamambare.optimise.banded_sqp.solve_coupled_banded` from the
T = 0 QPs) takes 4 iterations on the swing at N = 10³ … 10⁴; the first steps are long (0.69 and
0.20 A / rad at N = 10⁴) and each is one PIQP solve on the whole grid (an interior point: ≈ 24
iterations whatever the start).  The solution of the same stage on a grid c times coarser is a
start within the discretisation error of the fine optimum (a first step of 0.012 A at N = 10⁴ from
N = 10³), from which the fine SQP converges in one step (its next iterate passes the KKT test
with that step's multipliers, :data:`kamambare.optimise.banded_sqp.HELD_KKT_TEST`).

The coarse problem (:func:`coarse_problem`) is the same stage sampled at every c-th node: the
same joints, limits, t_f and time grid at N / c samples, the via-points' indices divided by c,
each path constraint's lower bounds taken at the coarse nodes (fine sample c j's bound for coarse
sample j: the fine samples in between are bounded only on the fine grid, whose SQP decides).  The
largest bound over each coarse interval (the bound on every fine sample the coarse one stands for)
was tried and not kept: on swing II (l=2) of the ideal cycle at N = 1000 the clearance's bound
falls linearly to the grip (8e-5 m a sample) and has no row at the grip itself, so the last coarse
sample got the bound 7.2e-4 m of fine sample 991 at the grip, where the gripper is on the surface:
the coarse subproblem was infeasible (PIQP primal infeasible, the clearance binding) and the
stage fell back to its cold start (the same energy, the continuation lost).  It exists where every via-point
and every boundary of a graded grid's pieces lies on a coarse node (else no continuation).  Its
net-torque currents W (ZOH: piecewise constant on the coarse intervals) are prolonged by
repeating each one c times (:func:`prolong`): the fine ZOH recursion under that W passes through
the coarse trajectory's states at the coarse nodes exactly (the ZOH is the exact sampling of the
motor's linear dynamics), so the start meets the fine grid's equalities (terminal rest,
via-points) to round-off, as the SQP requires (its steps keep the equalities).

The fine SQP then decides the optimum: the same problem, the same stop tests and certificate
(the KKT test, :data:`kamambare.optimise.banded_sqp.KKT_TOL`); only the start differs, so the point
it returns is a KKT point of the stage within that tolerance, not the cold start's to the bit
(measured below).  Where the coarse solve or the fine one from the prolonged start does not
converge, or the coarse solve fails numerically (:data:`COARSE_FAILURES`), the fine SQP is run from
the cold start as without continuation (said in the notes).  The coarse solve is itself a
continued one where its N allows (:func:`applies`).

Measured on the swing of ``benchmarks/bench_growth.py`` (J_m = 5e-6) at N = 10⁴ from N = 10³:
the fine SQP takes 1 step (0.012 A) instead of 4 and 1 PIQP solve instead of 3, the T = 0 QPs are
not solved at N = 10⁴, and the Joule loss is the cold start's (main's) to 4.8e-12 relative
(0.34774697581969805 J against 0.34774697581803754 J), W to ≈ 7.5e-7 A — not the same point but
two KKT points of the same stage within the SQP's tolerance (KKT error 3.1e-7 against the cold
start's 1.7e-9, both ≤ KKT_TOL = 1e-6).
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np

from ..errors import InputError, KamambareError
from .qp import StageProblem

#: Grid continuation where the SQP starts cold and the large-N rules of
#: :mod:`kamambare.optimise.banded_sqp` apply (:func:`~kamambare.optimise.banded_sqp.large_n_rules_apply`,
#: the test that switches ``LDL_WITHOUT_G`` on: N ≥ ``LDL_WITHOUT_G_MIN_N``, a load with exact second
#: derivatives — the swings' closed form —, the step rules' stop, not the drive's "acceptable" one,
#: whose continuation follows the solves' round-off).  False: off.
CONTINUATION = True
#: The coarsening factors tried, first that applies (N divisible, via-points and grid pieces on
#: the coarse nodes, the coarse N ≥ COARSE_MIN_N).  10: the coarse solve is ≈ 1/10 of a cold fine
#: one; its first fine step (0.012 A at N = 10⁴) is short enough to end the fine SQP in one step.
FACTORS = (10, 8, 5, 4)
COARSE_MIN_N = 100


#: What a coarse solve may raise for which the fine SQP is run from its cold start instead (said in
#: its notes): the project's own errors (the limits refuse the coarse grid, its SQP does not
#: converge) and numerical failures (a singular or non-finite system: LinAlgError, ValueError,
#: FloatingPointError).  Anything else (KeyboardInterrupt, SystemExit, a RuntimeError: an internal
#: error) propagates.
COARSE_FAILURES = (KamambareError, np.linalg.LinAlgError, ValueError, FloatingPointError)


def coarse_problem(problem: StageProblem, c: int) -> StageProblem | None:
    """The stage sampled at every c-th node (N / c samples), or None where that grid does not
    carry it: N not divisible by c, a via-point or a graded grid's piece boundary off the coarse
    nodes, a path constraint whose lower bounds cannot be re-sampled."""
    N = problem.N
    if c < 2 or N % c:
        return None
    Nc = N // c
    joints = []
    for js in problem.joints:
        if any(k % c for k, _ in js.via_points):
            return None
        joints.append(dataclasses.replace(js, via_points=tuple((k // c, v) for k, v in js.via_points)))
    if not problem.uniform:
        try:
            problem.grid.check(Nc)
        except InputError:
            return None
        # the coarse nodes are every c-th fine node (the pieces' boundaries on coarse nodes)
        if not np.allclose(problem.grid.nodes_fraction(N)[::c], problem.grid.nodes_fraction(Nc), rtol=0, atol=1e-14):
            return None
    paths = []
    for pc in problem.path_constraints:
        lower = np.asarray(pc.lower, float)
        if lower.shape != (N,):
            return None
        # coarse sample j (1-based) is fine sample c j: its bound is that sample's (the samples in
        # between are not bounded on the coarse grid; the fine SQP bounds every one of them)
        low_c = lower[c - 1::c].copy()
        if dataclasses.is_dataclass(pc) and not isinstance(pc, type):
            try:
                paths.append(dataclasses.replace(pc, lower=low_c))
            except TypeError:
                return None
        else:
            q = copy.copy(pc)
            try:
                q.lower = low_c
            except AttributeError:
                return None
            paths.append(q)
    return dataclasses.replace(problem, N=Nc, joints=tuple(joints), path_constraints=tuple(paths))


def prolong(W_coarse: np.ndarray, c: int) -> np.ndarray:
    """The coarse grid's W (N / c, n) [A] on the fine grid (N, n): each interval's value held over
    its c fine intervals (the same ZOH input, so the same trajectory at the coarse nodes)."""
    return np.repeat(np.asarray(W_coarse, float), c, axis=0)


#: The fine grid's first subproblem starts from the coarse solution's last active set prolonged
#: (:func:`prolong_active`), repaired by primal-dual active-set steps (each one QDLDL solve on the
#: stage's fixed pattern) up to this many times before PIQP is called as without it
#: (:func:`repairs_from`).  0: off (PIQP on the first fine subproblem, as before session 10).
HINT_REPAIRS = 32
#: ... the repairs' QDLDL solves refined this many steps while the set is still changing (a set's
#: verdict — rows violated by more than 1e-10, multipliers of the wrong sign — read from a solve
#: that is then checked at round-off anyway, :meth:`BandedSQP._kkt_residual_ok`); the set that
#: passes is solved again with the SQP's own refinement (LDL_REFINE_STEPS), whose KKT point is the step.
HINT_REFINE_STEPS = 1
#: ... and given up (PIQP then) after a first repair that changed more rows than this fraction of nN
#: (the number of θ bounds, used as the scale): the rows counted are every changed one, G's and every
#: variable bound's (w, θ, θ̇) together.  A start that far from the fine subproblem's set is a long
#: step, which PIQP's point serves (FAR_STEP).  Measured on the swing: N = 10⁴ from 10³, 146 rows
#: changed against nN = 30 000 (0.5 %), exact after 16 repairs; N = 10³ from 100, 617 against 3000
#: (21 %), 32 repairs not exact (5, 5, 5, … rows a repair).
HINT_FAR = 0.03


def prolong_active(active: tuple[np.ndarray, np.ndarray], N_coarse: int, n: int, c: int,
                   per_sample_g: int) -> tuple[np.ndarray, np.ndarray]:
    """The coarse grid's active set (signed int8 masks: G's rows, the SQP's variables' bounds) on the
    fine grid (c N_coarse samples): a bound of fine sample s is held where the coarse samples on both
    ends of its coarse interval hold it on the same side (the coarse sample itself at a coarse node; the
    first interval's left end is the start, where nothing is held).  The variables are
    [w, θ, θ̇] of each joint, sample-major (column 3n j + 3b + k); G's first ``per_sample_g`` N rows are
    blocks of N rows, one a sample (currents, voltages per joint, the cap's sign patterns: row
    k N + j), prolonged alike, returned alone (``per_sample_g`` c N_coarse rows): G's other rows (the
    path constraints') start free (:func:`repairs_from` appends them), and the repairs hold those
    that are violated."""
    ag_c, ax_c = (np.asarray(a, np.int8) for a in active)
    Nc = N_coarse

    def fine(blocks: np.ndarray) -> np.ndarray:  # (Nc, m) → (N, m)
        prev = np.vstack([np.zeros((1, blocks.shape[1]), np.int8), blocks[:-1]])
        out = np.repeat(np.where(prev == blocks, blocks, 0), c, axis=0)
        out[c - 1::c] = blocks
        return out

    ax = fine(ax_c.reshape(Nc, 3 * n)).reshape(-1)
    k = per_sample_g
    if ag_c.size < k * Nc:
        raise ValueError(f"a coarse active set of {ag_c.size} rows of G for {k} rows a sample at N = {Nc}")
    ag = fine(ag_c[:k * Nc].reshape(k, Nc).T).T.reshape(-1)
    return ag, ax


def repairs_from(active: tuple[np.ndarray, np.ndarray], steps: int = HINT_REPAIRS):  # type: ignore[no-untyped-def]
    """:attr:`BandedSQP.first_active`'s hook: from ``active`` (the prolonged coarse set), primal-dual
    active-set repairs (:meth:`BandedSQP.kkt`, ``repair=True``: hold the violated rows, release the
    wrong-signed ones) up to ``steps``, provisional ones refined HINT_REFINE_STEPS, until a set's KKT
    point passes; that set solved again with the SQP's refinement and returned with its KKT point
    (the subproblem's unique solution: the same step PIQP and its repairs find), or None — a cycle,
    a singular system, the budget spent — and the subproblem goes to PIQP as without it.  The hook
    records what it did in its ``record`` dict (repairs, the outcome)."""
    record: dict = {"repairs": 0, "changes": [], "outcome": None}

    def hook(sqp, data):  # type: ignore[no-untyped-def]
        ag = np.zeros(data[3].shape[0], np.int8)  # (G's rows past the prolonged ones: the path rows, free)
        ag[:active[0].size] = active[0][:ag.size]
        act = (ag, active[1])
        seen = set()
        provisional = HINT_REFINE_STEPS < sqp.ldl_refine_steps
        for i in range(steps + 1):  # (the start set, then up to ``steps`` repaired ones, each solved)
            # (a provisional solve's refinement: its fixed steps, without the backward-error stop's ‖K‖∞;
            # the set that passes is solved with the SQP's own, BandedSQP.kkt_provisional)
            out = (sqp.kkt_provisional(data, act, HINT_REFINE_STEPS, refine_backward=False) if provisional
                   else sqp.kkt(data, act, repair=True))
            if out is None:
                record["outcome"] = "singular"
                return None
            if out[3] is None:
                record["outcome"] = "exact"
                return act, out
            if i == steps:  # (the last allowed repair's set solved, not exact: the budget is spent)
                break
            key = act[0].tobytes() + act[1].tobytes()
            seen.add(key)
            changed = int(np.count_nonzero(out[3][0] != act[0]) + np.count_nonzero(out[3][1] != act[1]))
            record["changes"].append(changed)
            act = out[3]
            record["repairs"] += 1
            # (far: the first repair's changed rows, G's and all the bounds', against HINT_FAR · nN)
            if record["repairs"] == 1 and changed > HINT_FAR * sqp.n * sqp.N:
                record["outcome"] = "far"
                return None
            if act[0].tobytes() + act[1].tobytes() in seen:
                record["outcome"] = "cycle"
                return None
        record["outcome"] = "budget"
        return None

    hook.record = record  # type: ignore[attr-defined]
    return hook


def prolonged_repairs(active: tuple[np.ndarray, np.ndarray], N_coarse: int, c: int,
                      steps: int = HINT_REPAIRS):  # type: ignore[no-untyped-def]
    """:func:`repairs_from` on the coarse active set ``active`` prolonged (:func:`prolong_active`) to the
    fine SQP the hook is given: G's rows a sample read from that SQP's own G pattern (``G_shape``: its
    currents, voltages and cap's sign patterns, :class:`~kamambare.optimise.banded_sqp._SQPPatterns`),
    not a copy of its layout.  Where the coarse set does not fit that layout (a fine grid other than
    c N_coarse samples, G's rows not a whole number a sample, too few coarse rows) the hook is off:
    None (PIQP, as without it), its record's outcome "layout" with a note saying why."""
    record: dict = {"repairs": 0, "changes": [], "outcome": None}

    def hook(sqp, data):  # type: ignore[no-untyped-def]
        k, rest = divmod(int(sqp.G_shape[0]), int(sqp.N))
        try:
            if rest or sqp.N != c * N_coarse:
                raise ValueError(f"the fine SQP's G of {sqp.G_shape[0]} rows at N = {sqp.N} is not "
                                 f"per-sample blocks on {c} × {N_coarse} samples")
            fine = prolong_active(active, N_coarse, sqp.n, c, k)
        except ValueError as e:
            record["outcome"] = "layout"
            record["note"] = f"grid continuation: the coarse active set not used ({e}); the first subproblem is PIQP's"
            return None
        inner = repairs_from(fine, steps)
        try:
            return inner(sqp, data)
        finally:
            record.update(inner.record)

    hook.record = record  # type: ignore[attr-defined]
    return hook


def coarsening(problem: StageProblem) -> tuple[int, StageProblem] | None:
    """(c, the coarse problem) for the first of FACTORS that applies, or None."""
    for c in FACTORS:
        if problem.N // c < COARSE_MIN_N:
            continue
        pc = coarse_problem(problem, c)
        if pc is not None:
            return c, pc
    return None


def solve_continued(problem: StageProblem, load, stage, solve, **kw):  # type: ignore[no-untyped-def]
    """The stage solved by ``solve`` (:func:`kamambare.optimise.banded_sqp.solve_coupled_banded`)
    from its coarse grid's solution prolonged: (the fine solution, or None where it did not
    converge from there, or no coarse grid carries the stage; the continuation's record, a dict,
    or None).  ``kw``: the fine solve's options, the coarse solve's too."""
    cp = coarsening(problem)
    if cp is None:
        return None, None
    c, pc = cp
    try:
        coarse = solve(pc, load, continuation=True, **kw)
    except COARSE_FAILURES as e:  # (a coarse grid the limits refuse, a singular system there: the fine one decides, from its cold start)
        return None, {"N_coarse": pc.N, "factor": c, "coarse_converged": False, "coarse_notes": [f"{type(e).__name__}: {e}"]}
    info = {"N_coarse": pc.N, "factor": c, "coarse_converged": bool(coarse.converged),
            "coarse_iterations": int(coarse.iterations), "coarse_t_proc_s": float(coarse.t_proc_s),
            "coarse_notes": list(coarse.notes), "coarse_stats": coarse.fixed_point_info.get("sqp_stats"),
            "coarse_continuation": coarse.fixed_point_info.get("continuation")}
    if not coarse.converged:
        return None, info
    hook = None
    act = coarse.fixed_point_info.get("active_set")
    if HINT_REPAIRS > 0 and act is not None:
        act = tuple(np.frombuffer(a, np.int8) for a in act)  # (the masks as bytes: solve_coupled_banded)
        hook = prolonged_repairs(act, pc.N, c)  # (prolonged on the fine SQP's own layout of G)
    fine = solve(problem, load, W0=prolong(coarse.w, c), stage=stage, continuation=False,
                 rung_hint=coarse.fixed_point_info.get("rung"), first_active=hook, **kw)
    if hook is not None:
        info["hint"] = dict(hook.record)
        if "note" in hook.record:
            fine.notes.append(hook.record["note"])
    info["converged"] = bool(fine.converged)
    if not fine.converged:
        info["notes"] = list(fine.notes)
        return None, info
    fine.notes.append(f"grid continuation: started from the stage solved at N = {pc.N} (every {c}th node, "
                      f"{coarse.iterations} SQP iterations there), its W held over the {c} fine intervals of each")
    fine.fixed_point_info["continuation"] = info
    return fine, info
