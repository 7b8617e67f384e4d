"""The coupled SQP of :mod:`kamambare.optimise.coupled` in banded form: states as variables.

The variables are those of :mod:`kamambare.optimise.banded`, for every joint of the stage:
z = [z_1 … z_n], z_b = [w_bj, θ_bj, θ̇_bj]_(j=1..N) (joint-major, interleaved per sample).
The ZOH recursion, the terminal rest and the via-points are linear equalities (met exactly by
every iterate: the steps keep them), the window is a box on the θ entries, and the currents

    i_aj(z) = w_aj + (r/K_m) τ_a(θ_j, θ̇_j, θ̈_j),   θ̈_j = (r K_m w_j − B_m θ̇_j) / J_m

depend on the variables of sample j only.  The objective counts every motor of the stage: for
a closed chain (a support stage) also the dependent joints' currents
i_dj = (J_m θ̈_dj / r + B_m θ̇_dj / r + r τ_dj) / K_m, each a function of the same sample's
x_j = [θ_j, θ̇_j, θ̈_j] through the closure (θ̇_d = N_d θ̇, θ̈_d = N_d θ̈ + a_d, τ_d from the
contact distribution): extra residual rows per sample, so f = ‖i‖² + ‖i_d‖², its gradient
2 Jᵢᵀ i + 2 J_dᵀ i_d and the Gauss–Newton term 2 (JᵢᵀJᵢ + J_dᵀJ_d) keep the band (the
constraint rows are the independent joints' only).  So, in the SQP subproblem

    min_d  ½ dᵀ B d + (2 Jᵢᵀ i)ᵀ d    s.t.  A d = 0,  −I_max − i ≤ Jᵢ d ≤ I_max − i,
           −V_max − V ≤ R_a Jᵢ d + (K_b/r) dθ̇ ≤ V_max − V,  θ̌ − θ ≤ dθ ≤ θ̂ − θ,
           (cap) Σ_b σ_b (i_bj + (Jᵢ d)_bj) ≤ cap  for the 2ⁿ sign patterns σ,

Jᵢ = ∂i/∂z is block-diagonal in time (n × 3n a sample) and the Hessian of the Lagrangian
B = 2 JᵢᵀJᵢ + (r/K_m) Σ λ ∇²τ is block-diagonal too (3n × 3n a sample): with the load's
per-sample Hessians (swing) or per-sample structured secant updates (the closed chain, whose
load has exact first derivatives only; the Lagrangian's curvature separates by sample, so the
partitioned update of Griewank and Toint is the natural one).  B is positive definite on the
equalities' null space (tested; else each block is made positive semi-definite).  Nothing of
size N × N exists: the subproblem is a sparse QP of 3nN variables with O(N) non-zeros.

It is solved exactly: first on the previous step's active set (one LU of the KKT matrix,
accepted when the point is feasible with multipliers of the right signs; it is then the QP's
unique solution), else by PIQP, polished by the same KKT solve on PIQP's active set (read by
z > s) and repaired (from N = 1000 on a swing, a long step is PIQP's point instead: :data:`FAR_STEP`).  PIQP is given the true subproblem (P indefinite, positive definite on the
equalities' null space: PIQP's proximal term on the equalities acts as an augmentation); where it
fails on that, the same QP as P + ρ AᵀA (positive definite; its solution is the true subproblem's)
where ρ is moderate, else the QP with each block made PSD.  The KKT
systems are solved by QDLDL on one fixed pattern a stage (:class:`QuasiDefiniteKKT`: every row
in the matrix, the inactive ones decoupled; refined, trusted at round-off only); else the KKT
matrix is factorised by SuperLU (COLAMD), where a repair that changes a few rows borders the last
factorisation (Schur complement, refined) instead of factorising again.  Each new iterate is first
tested for the KKT stop with the last subproblem's multipliers (:meth:`BandedSQP.kkt_error_held`),
before its Hessian and subproblem are computed.  PIQP is set up once per
stage and updated (the subproblems keep one sparsity pattern).  The constraint rows are assembled in one place,
:meth:`BandedSQP.qp_data` (the patterns of Jᵢ, P, G and P + ρ AᵀA fixed in ``__init__``, as :class:`CSCPattern`; the KKT matrix assembled in CSC directly, :meth:`BandedSQP.kkt_matrix`).
The globalisation (ℓ1 merit, backtracking) and the step rules are those of the dense SQP; this one
also stops at a first-order KKT point (:data:`KKT_TOL`) and, for a load without second derivatives,
chooses between Gauss–Newton and the secant-augmented model at each step near the solution
(:meth:`BandedSQP.choose_model`).
"""

from __future__ import annotations

import functools
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from types import SimpleNamespace

import numpy as np
import scipy.sparse as sp

from .. import progress
from ..mechanics.loads import StageLoad, dependent_currents
from .banded import (
    INF,
    SHARED_STORE_MAX_NZ,
    BandedStage,
    build_banded_stage,
    lru_fetch,
    read_only,
)
from .path_constraint import PathRows
from .qp import StageProblem
from .solution import StageSolution, assemble_solution, evaluate_load, trial_point
from .sparse_lu import (
    CSCPattern,
    QuasiDefiniteKKT,
    identity_fetch,
    identity_keep,
    matvec,
    rmatvec,
    sparse_lu,
    writeable_indices,
)

#: Both SQPs (this one and the dense reference of :mod:`kamambare.optimise.coupled`) stop when a step changes no current by more than this [A] and no angle by more
#: than this [rad] (with the nonlinear limits met to FEAS_TOL, below) ...
STEP_TOL = 1e-10
#: An iterate is feasible (for every stop test of both SQPs) where no row — a current [A], a voltage
#: [V], a θ window bound [rad], a cap row [A], a path row [its unit] — is violated by more than this:
#: the largest row violation (ℓ∞, as IPOPT's constr_viol_tol), each in its own unit.  The ℓ1 sum over
#: the rows stays in the merit f + ν viol (what the line search's theory needs) but is no feasibility
#: test: a tolerance on a sum tightens with N and with the held rows' count.  Before (main to session
#: 9), the sum ≤ 1e-9: III (l=2,4) of the packaged default at 2N = 400 held ≈ 700 θ bounds each met to
#: round-off (Σ 1.3e-9 – 7.7e-9 rad), so no stop could fire and its solves ended "line search failed".
#: (Stage I of the ideal cycle at N ≥ 7500 still ends so: there one held θ bound is itself past by
#: 1.3e-9 / 3.2e-9 rad (N = 7500 / 10⁴), which the KKT solves' relative trust test admits; with
#: HELD_ROW_TOL = 1e-10 it converges — docs/speed.md, *Session 9: feasscale*.)
FEAS_TOL = 1e-9
#: ... or when a step up to FLAT_STEP_FACTOR × STEP_TOL predicts no decrease of the loss
#: (|∇f·d| ≤ 1e-14 (1 + f)): the QP's round-off, where the step no longer shrinks.
FLAT_STEP_FACTOR = 1e3

#: ... or when the iterate is a first-order KKT point to this tolerance (:meth:`BandedSQP.kkt_error`:
#: the Lagrangian's gradient with the exact subproblem's multipliers, and the complementarity,
#: relative to 1 + ‖∇f‖∞; feasible to 1e-9).  SNOPT's default major optimality tolerance.  Measured
#: on the default cycle (grasp, N = 200): it stops stage I after 12 iterations instead of 15 and
#: III (l=2,4) after 9 instead of 11 (the loss within 1e-13 relative of the step rules' point).
KKT_TOL = 1e-6

#: Test each new iterate for the KKT stop with the last exact subproblem's multipliers before
#: its own curvature and subproblem are computed (:meth:`BandedSQP.kkt_error_held`; loads with
#: Hessians only).  Measured on the default cycle: every swing ends one iteration earlier (6 → 5,
#: 5 → 4) at the same point (energies to 1e-14); the last iteration was the load's Hessian
#: (3 derivative passes) and one subproblem.
HELD_KKT_TEST = True

#: The rungs f of the positive-definiteness test P + f ρ₀ AᵀA (ρ₀ = max diag P / max diag AᵀA).
LADDER = [0.0, 1e-2, 1.0, 1e2, 1e4, 1e6, 1e8, 1e10]
#: Primal-dual active-set repairs of PIQP's active set before PIQP's own point is taken, each
#: one sparse KKT solve.  With the active set read by :func:`piqp_active_set` 0–3 sufficed at
#: N = 1000 (swing); at N = 10⁴ 10–18 (the arcs' zig-zag ends: the repairs oscillate there, a
#: few samples an end, before they settle).  Measured on the swing at N = 10⁴: 8 → 7 SQP
#: iterations (2 exact steps), 16 → 6 (4 exact), in less CPU time (21 against 25 s).
ACTIVE_SET_STEPS = 16
#: PIQP is given the true subproblem as P + f ρ₀ AᵀA (:meth:`BandedSQP.augmented`) up to this rung
#: f of LADDER; above it each sample's block made positive semi-definite (a convexified QP, whose
#: active set the KKT repairs then start from).  Measured on the swing: f = 1e6 took PIQP 28
#: iterations at N = 1000 (20 at f ≤ 1); f = 1e8, needed at N = 10⁴, did not converge in 200
#: (dual residual stuck at 5e2: the augmented matrix's conditioning).
AUGMENT_MAX = 1e6
#: ... and above it the true P itself, indefinite but positive definite on the equalities' null
#: space (PIQP's proximal term on the equalities, ½‖A d − b‖²/δ, acts as the augmentation a
#: PSD P would need); the convexified QP (each sample's block made PSD) only where PIQP fails on it.
#: Measured on the swing, J_m = 5e-6: at N = 5000 and 10⁴ the rung is f = 1e8 from the second
#: subproblem on; with the convexified QP its active set was 1657 / 3301 rows from the true
#: one's, 16 repairs did not settle and PIQP's convexified point was taken (2 of 5 steps, 45 / 56
#: repairs); with the true P 4 of 4 steps exact, 15 / 28 repairs, 61 / 68 PIQP iterations.
#: P + 1e6 ρ₀ AᵀA (the largest rung PIQP took, not positive definite there) was tried: PIQP
#: reached its 200 iterations at N = 10⁴ (296 in all, twice the time): not kept.
TRUE_P_ABOVE_MAX = True
#: PIQP is given the true P at every rung (before the augmented P + f ρ₀ AᵀA, f ≤ AUGMENT_MAX),
#: the augmented form only where it fails on that (the switch of this choice, always on, is gone).
#: Measured on the swing (J_m = 5e-6): the same repairs, steps and optima at N = 100 / 300 / 10³ /
#: 3000 in 43 → 41 / 81 → 49 / 122 → 79 / 61 → 61 PIQP iterations (the augmented matrix's
#: conditioning costs PIQP iterations); its multipliers are less accurate (1e-4 of their scale off
#: the exact ones' at N = 10³, the augmented form's 2e-5), which matters only where the repairs
#: fail and PIQP's point is taken.
#: PIQP's absolute tolerance on the subproblems (its point only gives the active set, which the
#: KKT solves then make exact, or the step when they fail).  Measured on the swing (J_m = 5e-6):
#: 1e-10 → 1e-12 took the repairs 10 → 7 / 15 → 9 / 28 → 19 at N = 10³ / 5000 / 10⁴ (its z > s
#: reading of the window arcs' zig-zag ends is sharper) for 106 → 121 / 61 → 65 / 68 → 73 PIQP
#: iterations; 1e-13: 10 repairs at 10⁴ for 99 iterations (no gain); 1e-14 is not reached (200
#: iterations a solve, then the whole QP's PIQP: the SQP failed at N = 10⁴).
PIQP_EPS = 1e-12
#: ... and where PIQP does not reach PIQP_EPS it is run again to this (the tolerance before).
PIQP_EPS_ACCEPT = 1e-10
#: PIQP's iteration limit on a subproblem at PIQP_EPS_ACCEPT (the retry) ...
PIQP_MAX_ITER = 200
#: ... and on its first attempt at PIQP_EPS.  PIQP is an interior-point method: the retry starts
#: afresh, so its point does not depend on where the first attempt stopped.  Measured (session 11,
#: stagei): of the packaged default's 384 first attempts (``--jobs 1``) the 378 that reached 1e-12
#: took ≤ 23 iterations (the ideal cycle's 127: ≤ 16; README: 20–24 at N = 10⁴), the 6 that did not
#: (stage I at N = 100, 200: a stall at ≈ 1e-11) ran to the limit, 200, before the retry reached
#: 1e-10 in ≈ 13 — 1200 of the chain's ≈ 2300 PIQP iterations.  At 50 the same points, bit for bit.
PIQP_FIRST_MAX_ITER = 50
#: A stage's PIQP solvers are handed, at :meth:`BandedSQP.release`, to the next stage of its structure
#: (the stage's shared store, :func:`kamambare.optimise.banded.shared_store`: the same equalities' pattern),
#: at most PIQP_SPARES of each, which updates them with every datum (P, q, A, b, G, the bounds) instead of
#: setting one up: PIQP's symbolic analysis once a structure in a process, not once a stage (session 10's
#: slsqp100, docs/speed.md: setup ≈ 1.0 ms against an update's 0.46 at N = 100; with A in the update PIQP's
#: points are a fresh solver's to the bit, without it 1.3e-15 off: its Ruiz scaling of A is redone).
#: False: each stage sets up its own (the reference, tested equal to the bit).
PIQP_REUSE = True
PIQP_SPARES = 2
#: PIQP is first given the subproblem without G's rows (currents, voltages, the cap, the path
#: constraints: on the swings they hold at few samples or none), its point taken for the whole QP's
#: when it meets them all to RELAXED_TOL [A, V, rad] (:meth:`BandedSQP.piqp_relaxed`), else PIQP
#: on the whole QP as before.  Measured on the swing's subproblems: PIQP 7.5 → 4 ms at N = 100,
#: 130–160 → 63–87 ms at N = 10³ (the same iterations ± 2).
RELAXED_PIQP = True
RELAXED_TOL = 1e-9
#: ... and the relaxed QP carries, beside the equalities and the θ bounds, the rows of G its points
#: violated earlier (a working set of G's rows, kept by the BandedSQP object: its later solves too): where
#: its point violates rows outside it, PIQP is given the whole QP as before and those rows join the
#: set for the next subproblems (so at most one relaxed and one whole solve a PIQP call, as before;
#: a second relaxed solve with the grown set was tried: on the swing with I_max = 0.3 A, whose held
#: current rows move, it failed too, 2 relaxed solves wasted a solve).  Its point meeting every row
#: of G, it is the whole QP's solution as before (a relaxation whose solution is feasible for the
#: whole QP).  The drive default's swings IV at 2N = 800 (the grid check's 2N plan): one row of G
#: binds there, the clearance row at t_(N−1) (its multiplier grows ∝ N², *Session 10: swing1s*), so
#: before every relaxed point violated it (by 1.8e-5 m) and each PIQP call was a relaxed solve
#: (≈ 20 iterations, 0.04 s) thrown away and the whole QP's (12 000 rows of G, the 6 400 cap rows
#: among them: ≈ 22 iterations, 0.14 s); with the row carried, one relaxed solve from the second
#: subproblem on: 15 whole-QP solves → 1 (docs/speed.md, *Session 11: swing2n*).  The KKT repairs
#: then make the step exact on the same active set as before: the same steps to the bit there and
#: in the default's and the ideal example's results.json (tests/optimise/test_relaxed_rows.py).
#: Under the large-N rules a far step is PIQP's point itself (FAR_STEP), which is the relaxed QP's
#: now: there the iterates move at round-off (the ideal cycle's swing II (l=2) at N = 3000: 6 → 5
#: iterations, its loss 2.1e-13 relative).  False: the relaxed QP without G's rows, as before.
RELAXED_ROWS = True
#: ... while it holds at most this many rows (else the whole QP, as before)
RELAXED_ROWS_MAX = 64
#: A KKT point whose only violations are of rows it holds (a held bound passed by the solve's
#: own round-off, ≤ 1e-8 relative by the trust test) is the primal-dual update's fixed point and
#: accepted (:meth:`BandedSQP._kkt_point`).  Before, such a "repair" returned the same active set
#: until the budget was spent: measured on support stage I (grasp, J_m = 5e-6) at N = 4000 a held
#: θ bound passed by 1.2e-10–1.9e-10 rad (the tolerance 1e-10) made 3 subproblems spend 16
#: repairs each, no change, and take PIQP's point; at N = 10⁴ every one of the 12 (192 repairs,
#: 0 exact steps).
HELD_ROUNDOFF = True
#: Where positive, a refined KKT solve (QDLDL, or bordered on the last LU) is trusted only where it
#: meets every held row of G and every held bound (currents [A], voltages [V], the cap, θ [rad]) to
#: this, absolute — the feasibility tolerance of :meth:`BandedSQP._kkt_point` — else SuperLU afresh
#: (not regularised); a solve's own value is :attr:`BandedSQP.held_row_tol` (``held_row_tol`` of
#: :func:`solve_coupled_banded`).  The relative test alone (1e-8 of the largest held value) lets a held
#: row be missed by far more, and HELD_ROUNDOFF then accepts the point: the step keeps the violation,
#: which the ℓ1 merit's model (gd − ν viol) assumes it removes.  Stage I of the packaged default (the
#: drive), its N = 200 plan warm from the N = 100 plan at ω = 6.25e-3 rad/s: QDLDL met a held θ bound to
#: 4.9e-9 rad only (the secant blocks, up to 2.7e5, make the regularisation LDL_DELTA max|diag P| large)
#: and the SQP stopped "line search failed" after 129 iterations; with 1e-10 it ends accepted — the
#: drive asks it there (:data:`kamambare.gait.drive_solve.WARM_WIDER`).  0 by default (the relative test
#: only: main's iterates) because for every solve it moves the drive's figures, which stop by the
#: "acceptable" rule of a crawl and follow the solves' round-off: stage I's cold path ends at 9.474461 J
#: instead of 9.470357 J (+4.3e-4; its N/2 plans' SQPs take 87/21 iterations instead of 88/20), with
#: the wider warm start at 9.473871 J (+3.7e-4).  1e-9 gave the same as 1e-10; up to 50 more QDLDL
#: refinement steps before SuperLU (tried) still missed the bound in 15–39 solves a plan.  The ideal
#: example is unchanged with it for every solve (every number of results.json but timings).
HELD_ROW_TOL = 0.0
#: Where a full step of an exactly solved subproblem leaves a θ bound past by more than FEAS_TOL, the
#: KKT solve that made it missed a row (θ is linear in the variables, so the subproblem's exact
#: solution meets every θ bound): :attr:`BandedSQP.held_row_tol` is then this value for the rest of
#: the solve (counted in ``held_row_retries``), so that a trusted solve meets its held rows.  Such a
#: miss leaves a violation the ℓ1 merit's model counts as removed, and the steps stall on it.  Only
#: solves that show the miss change.  The ideal cycle's support stage I at N = 7500 and 10⁴ stopped
#: "line search failed" so (a held θ bound past by 1.3e-9 / 3.2e-9 rad, the steps stalled at 1.4e-6;
#: docs/speed.md, *Session 9: feasscale*).  0 turns it off.
HELD_ROW_RETRY_TOL = 1e-10
#: A KKT point of a subproblem is taken as its solution where it meets every row it does not hold —
#: G's rows and the variable bounds — to this, absolute (:meth:`BandedSQP._kkt_point`).
KKT_ROW_TOL = 1e-10
#: The unheld variable bounds (the θ window [rad]) to this instead of KKT_ROW_TOL, for the rest of a
#: solve, once a full step of an exactly solved subproblem was rejected by the line search and had
#: raised the θ bounds' ℓ1 violation (under the large-N rules, :func:`large_n_rules_apply`; counted
#: in ``bound_tol_switches``).  θ is linear in the variables,
#: so the subproblem's solution meets its θ bounds to the round-off of th_max − θ (held bounds were
#: met to ≤ 3e-14 rad at N = 5000).  Before, 1e-10 throughout: the ideal cycle's swing II (l=2) at
#: N ≥ 3000 (not 2500) ran to its iteration cap at a feasible point, the step 7.39e-5 at every
#: iteration (N = 5000; 7.21e-5 at 3000, 7.52e-5 at 10⁴): the warm active set's KKT point passed
#: three unheld θ bounds of the third joint by 2e-11 – 4.5e-11 rad (samples 4503, 4507, 4511 at
#: N = 5000: a window arc's zig-zag end) and was taken as the QP's solution; its step raised the ℓ1
#: violation by 9e-12 rad, which the merit weighs by ν = 4.4e4 (4e-7: ν is twice the largest
#: multiplier, 1.66e4) against the loss's decrease at α = 1, 1.6e-7, so the full step was
#: rejected, α = 2⁻¹⁶ accepted, and the same subproblem (the same active set, the same step) came
#: back at every iteration.  With the switch those bounds are held, the next full step is taken and
#: the SQP converges in 6 iterations (the first-order KKT error 2.3e-10 at N = 5000; docs/speed.md,
#: *Session 10: stall*).  From the first subproblem on (tried) it cost the bench swing at N = 3000
#: 53 repairs instead of 12 (d's own round-off flags bounds) and, at the drive default's N, moved its
#: stage I (the acceptable stop follows the round-off: 24 → 25 SQP iterations).
BOUND_KKT_TOL = 1e-12
#: Where the repairs return to an active set already seen in this subproblem, PIQP's point is
#: taken at once: the update is deterministic, so it would go round the same cycle until the
#: budget is spent and then take that very point (the same step, bit for bit).  Measured on
#: support stage I (grasp, J_m = 5e-6) at N = 10⁴: 5 of 12 subproblems cycled at one sample
#: (9312: two θ bounds released for multipliers of −0.4 and −0.8 (4e-3 – 9e-3 of the largest),
#: violated by 4e-10 rad when free), 16 repairs each.  Holding both sets' rows instead (and
#: accepting such multipliers) was tried: that set cycles as well, with those multipliers.
STOP_ON_CYCLE = True
#: ... and beyond WARM_STEPS, up to WARM_STEPS_MAX in all, while every repair so far changed at most
#: WARM_CHANGE_MAX × nN rows (nN: the θ bounds' count) and none more than the one before (closing
#: in on this subproblem's active set).  Traced on the swing (J_m = 5e-6, changes per repair of the
#: warm set, 16 allowed): N = 100, the third subproblem 6, 4, exact (two more repairs instead of PIQP
#: and its repairs), the second 44, 27, 15, 11, 18, … (far: PIQP after 2 as before); N = 10³, the
#: fourth 7, 3, 3, 1, 1, exact, the others 480, 237, … and 279, 95, … (PIQP after 2); N = 10⁴: 3292,
#: 140, 86, 89, … and 49, 82, … (PIQP after 2: the same as WARM_STEPS alone), the last 3, exact.
WARM_STEPS_MAX = 16
WARM_CHANGE_MAX = 0.03
#: The repairs of the previous step's active set after its first solve are provisional: their
#: QDLDL solves refined this many steps (the verdict — a row violated by 1e-10, a multiplier of
#: the wrong sign — read from a solve the trust test, 1e-8 relative, still checks), and a set that
#: passes is solved again with the SQP's own refinement, whose KKT point is the step (checked
#: again: where it fails, the repairs go on from it) — the step the SQP's own solve of that set
#: gives, to the bit (the same factorisation, the same refinement).  As the grid continuation's
#: provisional repairs (:data:`kamambare.optimise.continuation.HINT_REFINE_STEPS`).  Measured on
#: the drive default's swing IV at 2N = 800 (the grid check's 2N plan: 85 of its 118 KKT solves
#: are such repairs, most of them before the subproblem goes to PIQP all the same): docs/speed.md,
#: *Session 11: swing2n*.  None: every repair refined as the SQP's own solves (before).
WARM_PROVISIONAL_REFINE: int | None = 1
#: ... from this many samples: below, the swings' warm repairs that pass do so within 1–3 (the leg-2
#: swing at N = 100 … 400: one solve more a solve with them provisional, none fewer), where the
#: passing set's second solve costs more than the provisional ones save
WARM_PROVISIONAL_MIN_N = 500
#: A subproblem whose PIQP point is a step of at least this size (the SQP's measure, max ‖Δi‖∞ [A],
#: ‖Δθ‖∞ [rad], linearised) takes PIQP's point, without the KKT solves and repairs that make it exact,
#: where LDL_WITHOUT_G applies (N ≥ 1000, a load with ``exact_hessian`` — RneaLoad's closed form, the
#: swings', what was measured —, the step rules) and PIQP's point is of this QP (the true P or
#: P + ρ AᵀA, not the convexified fallback: :meth:`BandedSQP.subproblem`).  One threshold for A and
#: rad, as the SQP's step rule (STEP_TOL) has: it is that measure's, and on the swing both are of
#: order 1 at full scale (I_max 2.8 A, joint travel ≈ 1 rad).  Such a step is far from the
#: solution: its error (PIQP_EPS, 1e-12) is ≪ the linearisation's own, O(step²), so the SQP's
#: convergence (an inexact Newton step with a forcing term ≪ 1) and its end, which the exact KKT steps
#: near the solution decide, are the same.  Traced on the swing at N = 10⁴ (steps 0.69, 0.20, 0.020,
#: 1.9e-4 A / rad): the first subproblem took 10 repairs to exactness, the second 2 warm and 3; with
#: the exactness of PIQP's set checked first (one KKT solve) 6 QDLDL factorisations in all, without 4
#: (N = 10³: 11, 7).  0: off.
FAR_STEP = 0.05
#: FAR_STEP below LDL_WITHOUT_G_MIN_N too, for the same loads and stops (``exact_hessian``, the step
#: rules: :func:`far_rules_apply`), with two changes where it applies there (:meth:`BandedSQP.subproblem`):
#: PIQP is asked for its point at PIQP_EPS_FAR first — a far step's error need only be ≪ its own
#: linearisation's, O(step²) ≥ FAR_STEP² = 2.5e-3 —, and asked again at PIQP_EPS (the same solve as
#: without it) where that point is not a far step; and the active set read from a far point
#: (:func:`piqp_active_set`) is the next subproblem's warm start, which its KKT repairs check as any
#: (at N ≥ 1000 the next goes to PIQP at once, as tuned there).  Session 12 (slsqp2), the swing of
#: bench_stage (N = 100, J_m = 5e-6, steps 0.69, 0.20, 0.017, 1.2e-4): its first two subproblems'
#: steps, exact by a KKT solve on PIQP's set before, are PIQP's points at 1e-6 (15 + 13 → 12 + 10
#: PIQP iterations, 7 → 5 KKT solves), the third starts from the second's set as before; the same
#: iterations and stop, the Joule loss 6e-15 relative off.  Not for a solve whose optimum starts the
#: drive's continuation (:func:`exact_steps`, kamambare.gait.drive_solve): that continuation follows its
#: start's round-off to another local minimum (measured on the packaged default: IV (l=3)'s ideal plan
#: 1.5e-14 off moved its drive solve at N = 200 from 0.24494 to 0.24274 J, the reported N = 400 plan
#: 0.59 % — as LDL_WITHOUT_G's AMD order moved it 7e-3 in session 9).  False: FAR_STEP from N = 1000
#: only (before).
SMALL_N_FAR = True
_EXACT_STEPS: ContextVar[bool] = ContextVar("kamambare_exact_steps", default=False)


@contextmanager
def exact_steps() -> Iterator[None]:
    """Within the block the banded SQP's solves below N = 1000 keep every step exact (:data:`SMALL_N_FAR`
    off): the ideal optimum the drive's continuation starts from (kamambare.gait.drive_solve), the same
    floats as before SMALL_N_FAR."""
    token = _EXACT_STEPS.set(True)
    try:
        yield
    finally:
        _EXACT_STEPS.reset(token)


#: ... PIQP's tolerance (eps_abs) for a subproblem's first solve where SMALL_N_FAR applies: at 1e-6
#: the swing's two PIQP subproblems take 12 and 10 iterations (15 and 13 at PIQP_EPS; no fewer at any
#: looser tolerance: an interior point's last iterations are its quadratic tail), their points 3.7e-7
#: and 2.7e-7 off PIQP_EPS's, their z > s sets the same.  0: PIQP_EPS.
PIQP_EPS_FAR = 1e-6
#: Steps of iterative refinement of a bordered KKT solve (:meth:`BandedSQP._refine`).
REFINE_STEPS = 2
#: ... and of the previous step's active set before PIQP is called at all (the warm start).
WARM_STEPS = 2
#: ... except that below WARM_FAR_STOP_MAX_N samples a first repair that is already far (it changed
#: more than WARM_CHANGE_MAX × nN rows) goes to PIQP at once, without the second: on the ideal cycle
#: (every stage, N = 200) 6 subproblems had such a first repair and in all 6 the second was not exact
#: either (then PIQP, on the same data: the same step to the bit); on the swing of bench_stage (N = 100,
#: J_m = 5e-6) one KKT solve fewer a solve (8 → 7), the same W to the bit (tested).  Not from N = 1000
#: (the large-N swings' repairs were tuned with the two steps).  0: off.
WARM_FAR_STOP_MAX_N = 1000
#: The KKT solves by QDLDL on one fixed pattern per stage (:class:`QuasiDefiniteKKT`: every row
#: of G and every θ bound in the matrix, the inactive ones decoupled), refined against the
#: unregularised system and trusted at round-off only (else SuperLU).  False: SuperLU for every
#: active set, bordered where it can (the reference path, tested against this one).
KKT_LDL = True
#: The regularisation −δ on the multipliers' diagonal of the QDLDL matrix (relative to
#: max |diag P|): small enough that the refinement contracts fast (δ ‖K⁻¹‖ ≪ 1), large enough for
#: stable pivots.  Measured on the swing: at N = 10³ δ = 1e-9 (absolute) left the refinement at
#: 0.5 a step, 1e-11 converged in 2 steps to 2e-15, 1e-13 in 4 to 1e-9.
LDL_DELTA = 1e-11
#: Steps of iterative refinement of a QDLDL solve (each one solve with the same factors), stopped
#: at a residual of LDL_REFINE_TOL relative.  Measured on the swing: 1e-5 → 1e-10 → 1e-15 relative
#: (N = 100 … 1000), then it stalls at 1e-16 – 1e-15, which a stop at 1e-15 chased for 1–2 more
#: steps (the trust test asks for 1e-8).  Also stopping where a step no longer halved the residual
#: was tried: at N = 10⁴ the less refined steps took 66 repairs and 5 PIQP solves instead of 56 and
#: 4 (one solve not trusted): not kept.  3 steps were tried (the 4th and 5th stall at 3.5e-14
#: relative at N ≥ 5000: the same repairs and optima on the swing at N = 10³ / 5000 / 10⁴, 40 %
#: fewer solves), but the drive cycle's stage I (its SQP stopping by the "acceptable" rule) then
#: took 67 iterations instead of 61, its energy 3.4e-7 lower: not kept.
LDL_REFINE_STEPS = 5
LDL_REFINE_TOL = 1e-14
#: ... or, where LDL_WITHOUT_G applies (the same cases, for the same reason: the drive model's
#: continuation follows the solves' round-off), once the normwise backward error
#: ‖r‖∞ / (‖K‖∞ ‖x‖∞ + ‖rhs‖∞) (Rigal and Gaches 1967; the stop of Arioli, Demmel and Duff 1989)
#: is at most this (ε of float64): x is then the exact solution of a system within round-off of K,
#: which more steps do not improve.  Traced on the swing at N = 10⁴: the residual relative to the
#: right-hand side stalled at 1e-13 – 1e-11 (above LDL_REFINE_TOL) with a backward error of
#: 1e-17 after two steps (the multipliers' scale: ‖K‖∞ ‖x‖∞ ≫ ‖rhs‖∞), so every solve took its 5
#: steps; slow ones (backward error 2e-14 after 5) still take them.  0: off.
LDL_REFINE_BACKWARD = float(np.finfo(float).eps)
#: ... and the last step reduced the residual by less than this factor (stalled: where a step still
#: reduces it fourfold the system is converging, ill-conditioned, and the refinement goes on —
#: traced on the swing at N = 10³, a backward error of 1e-16 after one step whose multipliers were
#: then 2e-5 relative off SuperLU's, 4e-6 after the next).
LDL_REFINE_STALL = 0.25
#: For a load with exact second derivatives (``exact_hessian``: RneaLoad's closed form, a swing;
#: not finite-difference Hessians, on which it was not measured), QDLDL on the pattern without G's rows while
#: no row of G is held (the swings' currents and voltages never bind: every subproblem then), the
#: full pattern from the first active set that holds one (one more AMD ordering, once a stage).
#: Measured on the swing (J_m = 5e-6): the KKT matrix at N = 10⁴ 2.1 → 1.5 · 10⁵ rows, the SQP
#: 6.46 / 5.46 → 5.23 / 4.63 s CPU (two pairs, under load), the same steps and repairs, the Joule
#: loss to 3e-14 relative (the factors' round-off).  Not for a closed chain (its secant or
#: Gauss–Newton steps converge linearly) nor for a solve stopped by the "acceptable" rule (the drive
#: model's, whose stop and continuation follow the KKT solves' round-off): measured on the default
#: cycle (the drive) with it for every stage, stage I's energy moved by 8e-6 relative, swing
#: IV (l=3)'s by 7e-3; the ideal cycle's swings (the step rules' stop) 2e-16 – 2e-15.  And only from
#: LDL_WITHOUT_G_MIN_N samples, where it pays (swing, CPU, two pairs under load: N = 10³ 528 / 486 →
#: 479 / 437 ms, 3000 1.74 / 1.83 → 1.67 / 1.49 s; at N = 100 8 factorisations of ≈ 0.25 ms, nothing
#: to gain): the drive model's continuation follows its ideal start's round-off too — started from
#: the ideal swing solved this way (2e-16 off), swing IV (l=3) of the default cycle ended 7e-3 off
#: (4 SQP iterations instead of 9 at one speed) —, so the cycles at their N (≤ 400) are unchanged.
LDL_WITHOUT_G = True
LDL_WITHOUT_G_MIN_N = 1000


def far_rules_apply(load, acceptable) -> bool:  # type: ignore[no-untyped-def]
    """Whether a solve's load and stop are those the SQP's round-off shortcuts were measured on: a
    load with exact second derivatives (``exact_hessian``: RneaLoad's closed form, a swing) and the
    step rules' stop (``acceptable`` None) — :func:`large_n_rules_apply` at N ≥ LDL_WITHOUT_G_MIN_N,
    :data:`SMALL_N_FAR` below it."""
    return acceptable is None and getattr(load, "exact_hessian", False) is True


def large_n_rules_apply(N: int, load, acceptable) -> bool:  # type: ignore[no-untyped-def]
    """Whether the SQP's large-N rules apply to a solve (LDL_WITHOUT_G and with it the backward
    refinement and FAR_STEP; the grid continuation, :func:`kamambare.optimise.continuation.applies`):
    N ≥ LDL_WITHOUT_G_MIN_N, a load with exact second derivatives (``exact_hessian``), the step
    rules' stop (``acceptable`` None)."""
    return N >= LDL_WITHOUT_G_MIN_N and far_rules_apply(load, acceptable)


#: An active set that differs from the last factorised one (of the same subproblem) in at most
#: this many rows is solved by bordering that factorisation (:meth:`BandedSQP._kkt_solve`).
BORDER_MAX = 16


def sample_major_columns(N: int, n: int) -> np.ndarray:
    """(N, n, 3) int: the SQP's global column 3n j + 3b + k of sample j, joint b, component k of
    [w, θ, θ̇] (sample-major, so that the Hessian and P + ρ AᵀA are banded)."""
    j = np.arange(N)
    return 3 * n * j[:, None, None] + 3 * np.arange(n)[None, :, None] + np.arange(3)[None, None, :]


def stacked_z(W: np.ndarray, TH: np.ndarray, DTH: np.ndarray) -> np.ndarray:
    """The SQP's variables z (3nN,) of W, Θ, Θ̇ (N, n) [A, rad, rad/s]: column col[j, b, k] = 3n j + 3b + k
    (sample-major, :func:`sample_major_columns`) holds W, Θ, Θ̇ [j, b] for k = 0, 1, 2 — z as (N, n, 3) is
    their stack (:meth:`BandedSQP.split` is its inverse)."""
    return np.stack([W, TH, DTH], axis=2).reshape(-1)


def stage_equalities(As: list, N: int) -> sp.csc_matrix:
    """The stage's equalities block_diag(A_1 … A_n) with its columns in the SQP's order: global
    column 3n j + 3b + k for joint b's local column 3j + k (sample j, component k of
    [w, θ, θ̇]), the same matrix as ``sp.block_diag(As, format="csc")[:, perm]`` (tested) built
    by one gather: within a joint the local columns keep their order, so each global column is one
    joint's column, its rows shifted by the joint's row offset.  A joint's A not in canonical CSC
    (sorted, no duplicates) takes scipy's assembly."""
    n = len(As)
    As = [A if sp.isspmatrix_csc(A) else sp.csc_matrix(A) for A in As]
    if not all(A.has_canonical_format and A.shape[1] == 3 * N for A in As):
        j = np.arange(N)
        col = sample_major_columns(N, n)
        old = np.arange(n)[None, :, None] * 3 * N + 3 * j[:, None, None] + np.arange(3)[None, None, :]
        perm = np.empty(3 * n * N, int)
        perm[col.reshape(-1)] = old.reshape(-1)
        return sp.block_diag(As, format="csc")[:, perm].tocsc()
    r_off = np.cumsum([0] + [A.shape[0] for A in As])
    d_off = np.cumsum([0] + [A.indptr[-1] for A in As])
    lens = np.stack([np.diff(A.indptr).reshape(N, 3) for A in As], axis=1).reshape(-1)  # (j, b, k)
    starts = np.stack([A.indptr[:-1].reshape(N, 3) + d_off[b] for b, A in enumerate(As)], axis=1).reshape(-1)
    indptr = np.concatenate([[0], np.cumsum(lens)])
    src = np.repeat(starts - indptr[:-1], lens) + np.arange(int(indptr[-1]))
    indices = np.concatenate([A.indices[:A.indptr[-1]].astype(np.int64) + r_off[b] for b, A in enumerate(As)])[src]
    data = np.concatenate([A.data[:A.indptr[-1]] for A in As])[src]
    idx = np.int32 if max(int(r_off[-1]), 3 * n * N, data.size) < 2 ** 31 - 1 else np.int64
    M = sp.csc_matrix((data, indices.astype(idx), indptr.astype(idx)), shape=(int(r_off[-1]), 3 * n * N), copy=False)
    M.has_sorted_indices = True
    return M


#: The largest float (the refinement's "no step yet" size).
_FLOAT_MAX = float(np.finfo(float).max)


def _equalities_and_gram(stage: BandedStage, N: int) -> tuple:
    """(Aeq, AᵀA) of :class:`BandedSQP`: the stage's equalities in the SQP's column order
    (:func:`stage_equalities`) and their Gram matrix AᵀA (CSC); read-only (their data, indices and
    indptr flagged so, as :class:`CSCPattern`'s): the stages of one structure share them."""
    Aeq = stage_equalities([qp.A for qp in stage.qps], N)
    AtA = (Aeq.T @ Aeq).tocsc()
    for M in (Aeq, AtA):
        read_only((M.data, M.indices, M.indptr))
    return Aeq, AtA


class _SQPPatterns:
    """The index maps and fixed CSC patterns of :class:`BandedSQP` for N samples, n joints, m_cap
    cap sign patterns (0: no cap) and AᵀA's pattern, shared by every stage of that structure in a
    process (:func:`sqp_patterns`): read-only (every array, the index maps' and the CSC patterns',
    is flagged so; PIQP, which takes index arrays as writeable, is given copies:
    :func:`sparse_lu.writeable_indices`)."""

    def __init__(self, N: int, n: int, m_cap: int, AtA) -> None:  # type: ignore[no-untyped-def]
        nz = 3 * n * N
        # index maps: global column of (sample j, joint b, component k), sample-major so that the
        # Hessian (and P + ρ AᵀA) is banded; row of (joint a, sample j), joint-major
        j = np.arange(N)
        self.col = sample_major_columns(N, n)
        self.row = np.arange(n)[None, :] * N + j[:, None]  # (N, n)
        # the sparsity of the per-sample blocks: Jᵢ (n × 3n) and B (3n × 3n)
        cl = self.col.reshape(N, 3 * n)
        self.J_rows = np.broadcast_to(self.row[:, :, None], (N, n, 3 * n)).reshape(-1)
        self.J_cols = np.broadcast_to(cl[:, None, :], (N, n, 3 * n)).reshape(-1)
        self.B_rows = np.broadcast_to(cl[:, :, None], (N, 3 * n, 3 * n)).reshape(-1)
        self.B_cols = np.broadcast_to(cl[:, None, :], (N, 3 * n, 3 * n)).reshape(-1)
        # their CSC forms, computed once (qp_data assembles every iteration's matrices from them)
        self.J_pattern = CSCPattern(self.J_rows, self.J_cols, (n * N, nz))
        self.B_pattern = CSCPattern(self.B_rows, self.B_cols, (nz, nz))
        # P + ρ AᵀA (augmented): P's CSC entries, then AᵀA's (in its COO order: its CSC order)
        a_cols = np.repeat(np.arange(nz), np.diff(AtA.indptr))
        self.aug_pattern = CSCPattern(np.concatenate([self.B_pattern.row, AtA.indices]),
                                      np.concatenate([self.B_pattern.col, a_cols]), (nz, nz))
        # P's lower band in LAPACK's storage (reduced_pd; bandwidth 6n, Fortran order): the flat
        # position of each CSC entry of B's pattern on or below the diagonal
        bp = self.B_pattern
        self.B_low = bp.row >= bp.col
        if int((bp.row[self.B_low] - bp.col[self.B_low]).max(initial=0)) > 6 * n:  # (3n − 1 by construction)
            raise RuntimeError(f"internal error: the Hessian's pattern reaches below its lower band (bandwidth {6 * n})")
        self.B_band_flat = bp.col[self.B_low] * (6 * n + 1) + (bp.row[self.B_low] - bp.col[self.B_low])  # (Fortran order)
        # the pattern of G (qp_data): current rows, voltage rows (Jᵢ's and θ̇'s), the cap's rows
        dth_cols = self.col[:, :, 2].T.reshape(-1)  # joint-major (a, j) → column of θ̇_aj
        g_rows = [self.J_rows, n * N + self.J_rows, n * N + np.arange(n * N)]
        g_cols = [self.J_cols, self.J_cols, dth_cols]
        n_g = 2 * n * N
        if m_cap:
            rr = 2 * n * N + np.arange(m_cap)[:, None, None, None] * N + j[None, :, None, None]
            g_rows.append(np.broadcast_to(rr, (m_cap, N, n, 3 * n)).reshape(-1))
            g_cols.append(np.broadcast_to(cl[None, :, None, :], (m_cap, N, n, 3 * n)).reshape(-1))
            n_g += m_cap * N
        self.G_index = (np.concatenate(g_rows), np.concatenate(g_cols))
        self.G_shape = (n_g, nz)
        self.G_pattern = CSCPattern(*self.G_index, self.G_shape)
        self.bound_cols = np.sort(self.col[:, :, 1].reshape(-1))  # the θ columns (the bounds' in QDLDL's pattern)
        self.signs = np.array([[1.0 if (k >> bb) & 1 else -1.0 for bb in range(n)] for k in range(2 ** n)])
        for a in (self.col, self.row, self.J_rows, self.J_cols, self.B_rows, self.B_cols, self.B_low,
                  self.B_band_flat, *self.G_index, self.bound_cols, self.signs):
            a.flags.writeable = False


#: :class:`_SQPPatterns` kept in a process (:func:`sqp_patterns`): up to this many, each of at most
#: SQP_PATTERNS_MAX_NZ variables (3nN; above, a stage's patterns are its own: the large-N swings).
SQP_PATTERNS_CACHE = 8
SQP_PATTERNS_MAX_NZ = SHARED_STORE_MAX_NZ  # (the shared stores' bound: one number, banded's)
_sqp_patterns: dict[tuple, _SQPPatterns] = {}
#: The last look-ups of :func:`sqp_patterns` with a read-only AᵀA (a structure's shared one), by
#: (N, n, m_cap) and its index arrays' identities: (those arrays — held, so that no other array takes
#: their ids —, the bytes key, the patterns); an entry whose patterns have left ``_sqp_patterns`` is
#: not used.  At most SQP_PATTERNS_CACHE entries.
_sqp_patterns_by_identity: dict[tuple, tuple] = {}
SQP_PATTERNS_STATS = {"built": 0, "reused": 0}
#: held for every look-up, insertion and eviction of ``_sqp_patterns`` and update of its counters
_sqp_patterns_lock = threading.Lock()


def sqp_patterns(N: int, n: int, m_cap: int, AtA) -> _SQPPatterns:  # type: ignore[no-untyped-def]
    """The :class:`_SQPPatterns` of this structure: kept in this process for equal (N, n, m_cap) and
    AᵀA pattern (compared in full), else built (and kept while 3nN ≤ SQP_PATTERNS_MAX_NZ, the last
    SQP_PATTERNS_CACHE of them).  The stages of one structure in a process share them: the plan's
    mirrored swings, a stage solved again from another start, the drive model's continuation."""
    if 3 * n * N > SQP_PATTERNS_MAX_NZ:
        built = _SQPPatterns(N, n, m_cap, AtA)
        with _sqp_patterns_lock:
            SQP_PATTERNS_STATS["built"] += 1
        return built
    frozen = not (AtA.indptr.flags.writeable or AtA.indices.flags.writeable)
    given = (AtA.indptr, AtA.indices)
    ident = (int(N), int(n), int(m_cap), id(AtA.indptr), id(AtA.indices)) if frozen else None
    if frozen:  # (a structure's shared, read-only AᵀA asked for again: found by identity, as sparse_lu.kkt_structure)
        with _sqp_patterns_lock:
            found = identity_fetch(_sqp_patterns_by_identity, ident, given, _sqp_patterns)
            if found is not None:
                SQP_PATTERNS_STATS["reused"] += 1
                return found
    key = (int(N), int(n), int(m_cap), np.asarray(AtA.indptr, np.int64).tobytes(),
           np.asarray(AtA.indices, np.int64).tobytes())
    hit = lru_fetch(_sqp_patterns, key, _sqp_patterns_lock, lambda: _SQPPatterns(N, n, m_cap, AtA),
                     SQP_PATTERNS_CACHE, SQP_PATTERNS_STATS)
    if frozen:
        with _sqp_patterns_lock:
            identity_keep(_sqp_patterns_by_identity, ident, given, key, hit, SQP_PATTERNS_CACHE)
    return hit


def largest_row_violation(i: np.ndarray, V: np.ndarray, th: np.ndarray | None, Imax, Vmax, th_min, th_max,  # type: ignore[no-untyped-def]
                          cap=None) -> float:
    """max(0, the largest excess of |i| over I_max [A], |V| over V_max [V], θ beyond its window [rad]
    (th None: not tested), Σ_b |i_b| over the cap [A]): the ℓ∞ measure of both SQPs' feasibility
    tests (:data:`FEAS_TOL`), whose ℓ1 sum is their merit's violation."""
    rows = [np.abs(i) - Imax, np.abs(V) - Vmax]
    if th is not None:
        rows += [th_min - th, th - th_max]
    if cap is not None:
        rows.append(np.abs(i).sum(axis=1) - cap)
    return max([0.0] + [float(r.max()) for r in rows if r.size])


class BandedState:
    """Everything evaluated at one iterate: W, θ, θ̇ (N, n) variables; θ̈, τ, i, V (N, n).
    ``idep`` (N, m): the dependent motors' currents of a closed chain (in f), ``Jdep`` their
    ∂i/∂x (N, m, 3n) when evaluated with the derivatives."""

    def __init__(self, W, TH, DTH, ddth, tau, i, V, f, viol, D, idep=None, Jdep=None) -> None:  # type: ignore[no-untyped-def]
        self.W, self.TH, self.DTH, self.ddth, self.tau = W, TH, DTH, ddth, tau
        self.i, self.V, self.f, self.viol, self.D = i, V, f, viol, D  # viol: ℓ1 (the merit's)
        self.viol_max = viol  # the largest row violation (the feasibility tests'; set by evaluate)
        self.theta_viol_max = 0.0  # the largest θ-bound violation [rad] (theta_violation_max; set by evaluate)
        self.idep, self.Jdep = idep, Jdep
        self.paths: list = []  # the path constraints' (g, ∂g/∂θ) at this iterate


def _sym_blocks_psd(B: np.ndarray, none_if_psd: bool = False) -> np.ndarray | None:
    """Each symmetric (3n × 3n) block projected on the positive semi-definite cone (its negative
    eigenvalues set to 0: the nearest such matrix in the Frobenius norm, Higham 1988); blocks
    already PSD (to 10⁻¹² ‖B_j‖_F) are kept as they are.  Measured on the swing at N = 1000:
    11 SQP iterations, against 17 with the negative eigenvalues flipped (|λ|)."""
    B = 0.5 * (B + B.transpose(0, 2, 1))
    lam, V = np.linalg.eigh(B)
    eps = 1e-12 * np.linalg.norm(B, axis=(1, 2))[:, None]
    bad = (lam < -eps).any(axis=1)
    if not bad.any():
        return None if none_if_psd else B
    out = B.copy()
    out[bad] = np.einsum("jik,jk,jlk->jil", V[bad], np.maximum(lam[bad], 0.0), V[bad])
    return out


class BandedSQP:
    """The coupled stage problem on the banded stage (built once per stage)."""

    def __init__(self, problem: StageProblem, load: StageLoad, stage: BandedStage) -> None:
        self.p, self.load, self.stage = problem, load, stage
        N, n = problem.N, len(problem.joints)
        self.N, self.n = N, n
        m = problem.motor
        self.kr = problem.r / m.K_m
        self.Ra = m.R_a
        dyn = stage.dyn
        self.rho_w, self.beta = dyn.rKm_over_J_m, dyn.B_m_over_J_m
        self.Kb_r = dyn.Kb_over_r
        self.Imax = np.array([js.I_max for js in problem.joints])
        self.Vmax = problem.vmax
        self.cap = problem.total_current_cap
        self.th_min = np.array([js.theta_min for js in problem.joints])
        self.th_max = np.array([js.theta_max for js in problem.joints])
        self.nz = 3 * n * N
        self._eye_n = np.eye(n)[None]  # (local_jacobian's ∂w/∂w)
        # the equalities in the SQP's column order (sample-major: see _SQPPatterns), and AᵀA
        # (functions of the stage's structure: kept for the stages of that structure in a process,
        # BandedStage.kept — the same matrices, read-only)
        self.Aeq, self.AtA = stage.kept("sqp_equalities", lambda: _equalities_and_gram(stage, N))
        self.beq = np.concatenate([qp.b for qp in stage.qps])
        self.bw = 6 * n  # lower bandwidth of P + ρ AᵀA in this ordering
        self._rho_last = 0.0
        self._rho_used = 0.0  # f ρ₀ of the rung reduced_pd found (P + f ρ₀ AᵀA positive definite)
        self.rung_hint: float | None = None  # (grid continuation: the coarse grid's last rung, :meth:`_lowest_rung`)
        self._ab_AtA: np.ndarray | None = None
        self._csr_cache: tuple | None = None  # (G, G as CSR, P) of the subproblem being solved
        self._AAt_lu = None  # A Aᵀ's LU (kkt_error_held), at its first use
        # AᵀA's COO entries in its CSC order (what tocoo gives for a CSC matrix; augmented's rho · data)
        # (kept with the equalities: a function of them, read-only)
        self._AtA_coo = stage.kept("sqp_AtA_coo", lambda: read_only(
            (self.AtA.indices, np.repeat(np.arange(self.nz), np.diff(self.AtA.indptr)), self.AtA.data)))
        # the index maps and the CSC patterns of Jᵢ, P, P + ρ AᵀA and G: functions of N, n, the cap
        # and AᵀA's pattern only, built once for a structure in a process (sqp_patterns)
        pat = sqp_patterns(N, n, 2 ** n if problem.total_current_cap is not None else 0, self.AtA)
        self.col, self.row = pat.col, pat.row
        self.J_rows, self.J_cols, self.B_rows, self.B_cols = pat.J_rows, pat.J_cols, pat.B_rows, pat.B_cols
        self.J_pattern, self.B_pattern, self.aug_pattern = pat.J_pattern, pat.B_pattern, pat.aug_pattern
        self._B_low, self._B_band_flat = pat.B_low, pat.B_band_flat
        self.G_index, self.G_shape, self.G_pattern = pat.G_index, pat.G_shape, pat.G_pattern
        # x = [θ (n), θ̇ (n), θ̈ (n)] = T z_loc, z_loc = [w_b, θ_b, θ̇_b]_b  (the load's Hessian basis)
        T = np.zeros((3 * n, 3 * n))
        for b in range(n):
            T[b, 3 * b + 1] = 1.0
            T[n + b, 3 * b + 2] = 1.0
            T[2 * n + b, 3 * b] = self.rho_w
            T[2 * n + b, 3 * b + 2] = -self.beta
        self.T = T
        self.patterns = pat.signs
        # θ columns an equality fixes (terminal sample, via-points): a window bound there is
        # implied by the equality (or contradicts it) and never held, or the KKT matrix is
        # singular where a target lies on its window's edge (the per-joint QPs' th_free)
        self.x_fixed = stage.kept("sqp_x_fixed", lambda: read_only((np.array(
            [self.col[j, b, 1] for b, qp in enumerate(stage.qps) for j in np.flatnonzero(~qp.th_free)], dtype=int),))[0])
        self._last_active: tuple | None = None
        self.binding: str | None = None
        #: (grid continuation) a hook for the first subproblem, ``hook(self, data)`` → (active set, the
        #: KKT point :meth:`kkt` returned on it) or None (then the subproblem as without it): the
        #: fine grid's active set found from the coarse one's (:func:`kamambare.optimise.continuation.repairs_from`)
        self.first_active = None
        #: the QDLDL solves' refinement steps (LDL_REFINE_STEPS; the continuation's provisional repairs pass fewer to kkt)
        self.ldl_refine_steps = LDL_REFINE_STEPS
        self.shortcuts = 0
        self.warm_repairs = 0  # repairs of the previous step's active set (before PIQP, or instead of it)
        self.exact_steps = 0  # subproblems solved exactly (a KKT point on an active set)
        self.piqp_solves = 0
        self.piqp_relaxed_solves = 0  # PIQP solves of the subproblem without G's rows ...
        self.piqp_relaxed_used = 0  # ... whose point met every row of G (the whole QP's PIQP then skipped)
        self._piqp_relaxed_solver = None
        self._piqp_relaxed_pattern: tuple = ()
        self._relaxed_rows = np.zeros(0, dtype=np.int64)  # (RELAXED_ROWS: G's rows the relaxed QP carries)
        self.piqp_updates = 0  # ... of which on the first one's setup (PIQP's update)
        self._piqp_solver = None
        self._piqp_pattern: tuple = ()
        self.piqp_reused = 0  # PIQP solvers taken from an earlier stage of this structure (updated, not set up)
        self.piqp_fallbacks = 0  # augmented subproblems PIQP did not solve, solved convexified
        self.piqp_iterations = 0  # PIQP's interior-point iterations, summed over its solves
        self.piqp_retries = 0  # ... solves that did not reach PIQP_EPS, run again to PIQP_EPS_ACCEPT
        self.piqp_first_capped = 0  # ... of which the first attempt stopped at PIQP_FIRST_MAX_ITER iterations
        self.repairs = 0  # primal-dual active-set repairs (KKT solves that changed the active set)
        self.held_roundoff = 0  # KKT points accepted whose held rows only are past their bounds (round-off)
        self.cycles = 0  # repair loops that returned to an active set seen (then PIQP's point taken)
        self.kkt_factorisations = 0  # sparse LU factorisations of a KKT matrix
        self.kkt_bordered = 0  # ... and solves bordered on the last one instead
        self.kkt_ldl = 0  # KKT solves by QDLDL on the stage's fixed pattern (trusted ones)
        self.kkt_ldl_rejected = 0  # ... refused or not at round-off after refinement (SuperLU then)
        self.kkt_held_inexact = 0  # refined solves refused for a held row missed by > held_row_tol
        self.held_row_tol = HELD_ROW_TOL  # [A, V, rad] (HELD_ROW_TOL; a caller's, solve_coupled_banded)
        self.held_row_retries = 0  # line searches failed at an infeasible point, re-solved (HELD_ROW_RETRY_TOL)
        self.elastic_steps = 0  # infeasible subproblems solved ℓ1-elastic instead (:meth:`elastic`)
        self.elastic_counters: dict = {}  # ... their PIQP solves, raises of ν, PIQP iterations
        self.elastic_entry = None  # ... the first one's data (its diagnosis where the solve ends unconverged)
        self._ldl: QuasiDefiniteKKT | None = None
        self._ldl_free: QuasiDefiniteKKT | None = None  # (LDL_WITHOUT_G: the pattern without G's rows)
        self._ldl_with_g = False  # a row of G was held in this stage: the pattern with them from then on
        self._ldl_free_ok = False  # (LDL_WITHOUT_G applies: set by solve)
        # the columns with bounds in the QDLDL pattern: every θ entry
        self._bound_cols = pat.bound_cols
        self.kkt_refinements = 0  # steps of iterative refinement of the KKT solves
        self.kkt_refine_backward_stops = 0  # ... refinements stopped at a backward error of round-off
        self.far_piqp_points = 0  # long steps taken as PIQP's point, not repaired (FAR_STEP)
        self._far_piqp_ok = False  # (FAR_STEP applies: set by solve)
        self._far_small = False  # (SMALL_N_FAR applies: set by solve)
        #: (SMALL_N_FAR: while a subproblem expected far is solved, x ↦ whether PIQP's point x is a far step —
        #: :meth:`_piqp_status` then solves at PIQP_EPS_FAR first; None: at PIQP_EPS only)
        self._far_probe = None
        self.piqp_tight_again = 0  # PIQP asked again at PIQP_EPS: its point at PIQP_EPS_FAR not a far step
        #: whether the next subproblem is expected to be a far step where it has no warm start (SMALL_N_FAR:
        #: PIQP at PIQP_EPS_FAR first) — a cold start's first (the T = 0 QPs' point: solve_coupled_banded)
        self.expect_far = False
        self._bound_kkt_tol = KKT_ROW_TOL  # (_kkt_point's tolerance on unheld θ bounds [rad]: set by solve, BOUND_KKT_TOL)
        self.bound_tol_switches = 0  # solves switched to BOUND_KKT_TOL (a rejected full step raised the θ violation)
        self._refine_backward = False  # (LDL_REFINE_BACKWARD applies: set by solve)
        self._knorm_cache: tuple | None = None  # (P, its part of K's row sums, G, |G|) of _kkt_norm
        self._aeq_abs: tuple | None = None  # (|Aeq|'s column sums, its largest row sum)
        self._kkt_op = None  # the last KKT solve's operator (right-hand side → solution)
        self._refined: tuple | None = None  # (sol, rhs − K sol) of the last refined solve
        self._kkt_base: dict | None = None
        self._kkt_kind = "fresh"  # the last KKT solve: "fresh" (SuperLU), "bordered" (on its last LU) or "ldl"
        self._near = False
        #: the curvature model of a load without second derivatives near the solution (adaptive,
        #: :meth:`choose_model`): "gauss-newton" or "secant"; ``models``: the choice after each step
        self.model = "secant"
        self.models: list[str] = []
        # path constraints (kamambare.optimise.path_constraint): rows after current, voltage, cap
        self.paths = PathRows(problem.path_constraints, N, n, problem.name)
        self._n_cap = (self.patterns.shape[0] * N) if self.cap is not None else 0
        # --- the graded time grid (kamambare.optimise.time_grid): the cost Σ_j ω_j i_j², ω_j = Δt_j / (t_f / N).
        # On the uniform grid there are no weights and _wt returns its argument (the same floats as before).
        self._omega = None if problem.uniform else problem.weights[:, None]

    @functools.cached_property
    def _Aeq_coo(self) -> tuple:
        """Aeq's COO entries, at the first use: for :meth:`kkt_matrix_coo` only (the tested
        reference; no production path calls either)."""
        Ac = self.Aeq.tocoo()
        return (Ac.row, Ac.col, Ac.data)

    @functools.cached_property
    def _Aeq_csr(self):  # type: ignore[no-untyped-def]
        """Aeq as CSR, sorted (kkt_matrix: the SuperLU path's KKT matrices), at the first use."""
        Ar = self.Aeq.tocsr()
        Ar.sort_indices()
        return Ar

    def _wt(self, x: np.ndarray) -> np.ndarray:
        """x (N, ...) times the cost's weight of each sample (the identity on the uniform grid)."""
        if self._omega is None:
            return x
        return x * self._omega.reshape((self.N,) + (1,) * (np.ndim(x) - 1))

    # --- evaluation ---------------------------------------------------------------------
    def evaluate(self, W: np.ndarray, TH: np.ndarray, DTH: np.ndarray, derivatives: bool = False) -> BandedState:
        """The iterate; f = Σ i² over every motor of the stage: the independent joints' currents
        and, for a closed chain, the dependent joints' (each a function of the sample's
        x = [θ, θ̇, θ̈] through the closure and its own rotor: rows per sample, the band kept)."""
        ddth = self.rho_w * W - self.beta * DTH
        tau, D, dep = evaluate_load(self.load, TH, DTH, ddth, derivatives)
        i = W + self.kr * tau
        V = self.Ra * i + self.Kb_r * DTH
        f = float(self._wt(i ** 2).sum())
        idep = Jdep = None
        if dep is not None and len(dep.names):
            idep, _, Jdep = dependent_currents(dep, self.p.motor, self.p.r)
            f += float(self._wt(idep ** 2).sum())
        viol, viol_max, th_viol = self._violations(i, V, TH)
        pv = self.paths.evaluate(TH) if self.paths else []
        if pv:
            viol += self.paths.violation(pv)
            viol_max = max(viol_max, self.paths.violation_max(pv))
        s = BandedState(W, TH, DTH, ddth, tau, i, V, f, viol, D, idep, Jdep)
        s.viol_max = viol_max
        s.theta_viol_max = th_viol
        s.paths = pv
        return s

    def dependent_jacobian(self, s: BandedState) -> np.ndarray | None:
        """∂i_dep/∂z_loc (N, m, 3n) per sample (x = T z_loc), or None without dependent motors."""
        if s.idep is None:
            return None
        if s.Jdep is None:  # a trial point evaluated without derivatives
            _, D, dep = evaluate_load(self.load, s.TH, s.DTH, s.ddth, True)
            s.D = D if s.D is None else s.D
            s.Jdep = dependent_currents(dep, self.p.motor, self.p.r)[2]
        return np.einsum("jdx,xk->jdk", s.Jdep, self.T)

    def with_dependent_gradient(self, data, s: BandedState, Jd: np.ndarray | None):  # type: ignore[no-untyped-def]
        """The subproblem's data with the dependent motors' share 2 Jdᵀ i_dep added to q."""
        if Jd is None:
            return data
        g = 2.0 * np.einsum("jdk,jd->jk", Jd, self._wt(s.idep))  # (N, 3n) per sample, z_loc order
        q = data[1].copy()
        q[self.col.reshape(self.N, 3 * self.n)] += g
        return (data[0], q, *data[2:])

    def violation(self, i: np.ndarray, V: np.ndarray, th: np.ndarray) -> float:
        v = np.maximum(np.abs(i) - self.Imax, 0).sum() + np.maximum(np.abs(V) - self.Vmax, 0).sum()
        v += self.theta_violation_sum(th)
        if self.cap is not None:
            v += np.maximum(np.abs(i).sum(axis=1) - self.cap, 0).sum()
        return float(v)

    def _violations(self, i: np.ndarray, V: np.ndarray, th: np.ndarray) -> tuple[float, float, float]:
        """(:meth:`violation`, :meth:`violation_max`, :meth:`theta_violation_max`) of one iterate, from
        one set of the rows' excesses (|i| − I_max, |V| − V_max, θ_min − θ, θ − θ_max, the cap's): the
        same floats as the three calls (the same sums in the same order, and the largest of the same
        arrays), for :meth:`evaluate`, which needs them at every trial point."""
        ai = np.abs(i)
        ri, rv, lo, hi = ai - self.Imax, np.abs(V) - self.Vmax, self.th_min - th, th - self.th_max
        v = np.maximum(ri, 0).sum() + np.maximum(rv, 0).sum()
        v += float(np.maximum(lo, 0).sum() + np.maximum(hi, 0).sum())
        rows = [ri, rv, lo, hi]
        if self.cap is not None:
            rc = ai.sum(axis=1) - self.cap
            v += np.maximum(rc, 0).sum()
            rows.append(rc)
        tops = [float(r.max()) if r.size else None for r in rows]
        th_viol = float(max(tops[2], tops[3], 0.0)) if lo.size else 0.0
        return float(v), max([0.0] + [t for t in tops if t is not None]), th_viol

    def violation_max(self, i: np.ndarray, V: np.ndarray, th: np.ndarray) -> float:
        """The largest violation of one row of :meth:`violation` (ℓ∞, each row in its own unit: A,
        V, rad), the feasibility tests' measure (:data:`FEAS_TOL`); 0 where every row is met."""
        return largest_row_violation(i, V, th, self.Imax, self.Vmax, self.th_min, self.th_max, self.cap)

    def local_jacobian(self, s: BandedState) -> np.ndarray:
        """∂i_a/∂z_loc (N, n, 3n) per sample."""
        if s.D is None:
            s.D = self.load.derivatives(s.TH, s.DTH, s.ddth)
        Dq, Dv, Da = s.D
        N, n = self.N, self.n
        J = np.empty((N, n, n, 3))
        J[..., 0] = self.kr * self.rho_w * Da + self._eye_n
        J[..., 1] = self.kr * Dq
        J[..., 2] = self.kr * (Dv - self.beta * Da)
        return J.reshape(N, n, 3 * n)

    def curvature(self, s: BandedState, weights: np.ndarray) -> np.ndarray:
        """(r/K_m) Σ_a λ_aj ∇²τ_aj per sample in z_loc (N, 3n, 3n); zero without the load's Hessians."""
        wh = getattr(self.load, "weighted_hessian", None)
        if wh is None:
            return np.zeros((self.N, 3 * self.n, 3 * self.n))
        try:
            H = wh(s.TH, s.DTH, s.ddth, weights, base=s.D)
        except TypeError:
            H = wh(s.TH, s.DTH, s.ddth, weights)
        return self.kr * (self.T.T @ H @ self.T)  # Tᵀ H_j T per sample (batched matmul)

    def drive_curvature(self, s: BandedState, wr: np.ndarray) -> np.ndarray | None:
        """The drive map's own curvature (r/K_m) Σ w ∇²τ_drive per sample in z_loc (N, 3n, 3n), for a
        load without second derivatives that has it (``load.drive_curvature``: the smooth drive of a
        closed chain, kamambare.mechanics.drive.IntervalDriveLoad), with ``wr`` (N, n + m) the
        residuals' weights (independent, then dependent motors); None without it (the secant alone)."""
        dc = getattr(self.load, "drive_curvature", None)
        if dc is None:
            return None
        n = self.n
        H = dc(s.TH, s.DTH, s.ddth, wr[:, :n], wr[:, n:] if wr.shape[1] > n else None)
        return self.kr * (self.T.T @ H @ self.T)

    # --- one subproblem -------------------------------------------------------------------
    def qp_data(self, s: BandedState, Jl: np.ndarray, Bl: np.ndarray):  # type: ignore[no-untyped-def]
        N, n = self.N, self.n
        Ji = self.J_pattern.csc(Jl)
        P = self.B_pattern.csc(Bl) if Bl is not None else None  # (None: the rows and gradient only)
        ivec = s.i.T.reshape(-1)
        Vvec = s.V.T.reshape(-1)
        q = 2.0 * rmatvec(Ji, ivec if self._omega is None else self._wt(s.i).T.reshape(-1))
        Imax, (thc, th_lo, th_hi), kb = self._qp_consts()
        h_l = [-Imax - ivec, -self.Vmax - Vvec]
        h_u = [Imax - ivec, self.Vmax - Vvec]
        # G = [Jᵢ; R_a Jᵢ + (K_b/r) E_θ̇; the cap's rows], one COO of a fixed pattern (explicit
        # zeros kept), so that every subproblem of the stage has the same sparsity: PIQP updates
        data = [Jl.reshape(-1), self.Ra * Jl.reshape(-1), kb]
        if self.cap is not None:
            Pm = self.patterns
            m = Pm.shape[0]
            # row (k, j) = Σ_b σ_kb (row (b, j) of Jᵢ): duplicates summed by the conversion
            data.append((Pm[:, None, :, None] * Jl[None]).reshape(-1))
            h_l.append(np.full(m * N, -INF))
            h_u.append(self.cap - (Pm @ s.i.T).reshape(-1))
        G = self.G_pattern.csc(np.concatenate(data))
        if self.paths:  # lower − g ≤ ∂g/∂θ_j dθ_j (the path constraints' block)
            Jp = self.paths.jacobian_theta(s.paths)
            jr = self.paths.sample_of_row()
            rr = np.repeat(np.arange(self.paths.size), n)
            cc = self.col[jr][:, :, 1].reshape(-1)
            G = sp.vstack([G, sp.csc_matrix((Jp.reshape(-1), (rr, cc)), shape=(self.paths.size, self.nz))],
                          format="csc")
            h_l.append(-self.paths.slack(s.paths))
            h_u.append(np.full(self.paths.size, INF))
        x_l = np.full(self.nz, -INF)
        x_u = np.full(self.nz, INF)
        TH = s.TH.T.reshape(-1)
        x_l[thc] = th_lo - TH
        x_u[thc] = th_hi - TH
        z_now = self.z_of(s)
        beq = self.beq - matvec(self.Aeq, z_now)
        return P, q, beq, G, np.concatenate(h_l), np.concatenate(h_u), x_l, x_u

    def _qp_consts(self):  # type: ignore[no-untyped-def]
        """qp_data's arrays that are the stage's, not the iterate's (built at its first call): I_max
        per row (joint-major), the θ columns with their window bounds, and K_b/r per voltage row."""
        c = self.__dict__.get("_qp_consts_kept")
        if c is None:
            N = self.N
            c = self._qp_consts_kept = (np.repeat(self.Imax, N),
                                        (self.col[:, :, 1].T.reshape(-1), np.repeat(self.th_min, N),
                                         np.repeat(self.th_max, N)),
                                        np.full(self.n * N, self.Kb_r))
        return c

    def reduced_pd(self, P) -> bool:  # type: ignore[no-untyped-def]
        """Is P positive definite on the equalities' null space?  Tested as the dense SQP does,
        by Cholesky factors of P + f ρ₀ AᵀA over a ladder of f (banded, O(N): LAPACK pbtrf);
        some f works iff the answer is yes (Finsler), and the rung that worked last is tried first.
        The lower bands of P and of AᵀA are gathered once per call (AᵀA once per stage): a rung
        is one axpy into a buffer and one banded Cholesky factorisation (LAPACK's dpbtrf called
        directly, factorising the buffer in place: the factorisation ``cholesky_banded`` made, without
        its argument checks and copy — the same rungs pass and fail, tested; :meth:`_rung_ok`)."""
        ab_P = self._lower_band(P)
        scale = float(np.abs(ab_P[0]).max()) or 1.0  # (the band's first row: P's diagonal)
        if self._ab_AtA is None:  # (AᵀA's band and its largest diagonal entry: the structure's, kept with it)
            self._ab_AtA, self._AtA_diag_max = self.stage.kept("sqp_AtA_band", self._AtA_band)
        rho0 = scale / self._AtA_diag_max
        buf = np.empty_like(ab_P, order="F")
        start = LADDER.index(self._rho_last) if self._rho_last in LADDER else 0
        hint, self.rung_hint = self.rung_hint, None
        if hint is not None and start == 0 and hint in LADDER:  # (a continuation's first subproblem)
            return self._lowest_rung(ab_P, rho0, LADDER.index(hint), buf)
        for f in LADDER[start:] + LADDER[:start][::-1]:
            if not self._rung_ok(ab_P, rho0, f, buf):
                continue
            self._rho_last = f
            self._rho_used = f * rho0
            return True
        return False

    def _AtA_band(self) -> tuple[np.ndarray, float]:
        """(AᵀA's lower band (:meth:`_lower_band`, read-only), its largest diagonal entry, 1 where 0):
        :meth:`reduced_pd`'s, functions of the equalities only."""
        ab = self._lower_band(self.AtA)
        ab.flags.writeable = False
        return ab, float(np.abs(ab[0]).max()) or 1.0

    def _rung_ok(self, ab_P: np.ndarray, rho0: float, f: float, buf: np.ndarray) -> bool:
        """Has P + f ρ₀ AᵀA (lower bands ``ab_P`` and ``self._ab_AtA``) a Cholesky factor?  The
        rung test of :meth:`reduced_pd` and :meth:`_lowest_rung`: the sum written into ``buf``
        (Fortran order, ab_P's shape: the floats of ab_P + (f ρ₀) ab_AᵀA) and LAPACK's dpbtrf run
        on it in place (info > 0: not positive definite)."""
        from scipy.linalg.lapack import dpbtrf

        if f:
            np.multiply(self._ab_AtA, f * rho0, out=buf)
            buf += ab_P  # (the sum ab_P + (f ρ₀) ab_AtA of before: the same floats)
        else:
            buf[...] = ab_P
        return dpbtrf(buf, lower=1, overwrite_ab=1)[1] == 0

    def _lowest_rung(self, ab_P: np.ndarray, rho0: float, k: int, buf: np.ndarray) -> bool:
        """:meth:`reduced_pd` from the rung LADDER[k] (a hint: the coarse grid's last rung, grid
        continuation): the lowest rung whose P + f ρ₀ AᵀA has a Cholesky factor, found up from k where
        it fails and down from k where it holds — the rung the search from f = 0 of a first subproblem
        returns (P + f ρ₀ AᵀA is positive definite for every f above one that is: AᵀA is positive
        semi-definite), in 2 factorisations where that one takes up to 7 (N = 10⁴: f = 1e8, the 7th).
        Each rung by :meth:`_rung_ok` (``buf``: its work array)."""

        def ok(j: int) -> bool:
            return self._rung_ok(ab_P, rho0, LADDER[j], buf)

        if ok(k):
            while k > 0 and ok(k - 1):
                k -= 1
        else:
            k += 1
            while k < len(LADDER) and not ok(k):
                k += 1
            if k == len(LADDER):
                return False
        self._rho_last = LADDER[k]
        self._rho_used = LADDER[k] * rho0
        return True

    def augmented(self, data, rho: float):  # type: ignore[no-untyped-def]
        """The same QP as ``data`` with P + ρ AᵀA and q − ρ Aᵀb: on A d = b the objectives differ
        by the constant ρ‖b‖²/2 (ρ‖A d − b‖²/2 = 0), so the solution and every multiplier are the
        same, and for the ρ :meth:`reduced_pd` found the matrix is positive definite: a convex QP
        PIQP can solve — the true subproblem, not a convexified one.  The pattern is P's and AᵀA's
        union whatever ρ (explicit zeros kept), so that PIQP's update applies between iterations."""
        P, q, beq = data[:3]
        ar, ac, av = self._AtA_coo
        if self.B_pattern.holds(P):  # (every P of the SQP: the fixed pattern's CSC, no conversion)
            Pa = self.aug_pattern.csc(np.concatenate([P.data, rho * av]))
            qa = q - rho * rmatvec(self.Aeq, beq) if rho else q
            return (Pa, qa, *data[2:])
        Pc = P.tocoo()
        Pa = sp.csc_matrix((np.concatenate([Pc.data, rho * av]),
                            (np.concatenate([Pc.row, ar]), np.concatenate([Pc.col, ac]))), shape=P.shape)
        qa = q - rho * (self.Aeq.T @ beq) if rho else q
        return (Pa, qa, *data[2:])

    def _lower_band(self, M) -> np.ndarray:  # type: ignore[no-untyped-def]
        """The lower band of the symmetric sparse M in LAPACK's storage ((bw + 1) × nz, Fortran
        order: what dpbtrf factorises in place, no copy).  An entry below the band (row − column
        > bw) has no place there (its flat position would be the next column's slot): a
        RuntimeError (an internal error: the SQP's matrices are banded by construction)."""
        if self.B_pattern.holds(M):  # P of the fixed pattern: its entries' band positions known
            ab = np.zeros((self.bw + 1) * self.nz)
            ab[self._B_band_flat] = M.data[self._B_low]  # (B's pattern within the band: checked at its build)
            return ab.reshape(self.nz, self.bw + 1).T
        C = M.tocoo()
        low = C.row >= C.col
        below = (C.row[low] - C.col[low]) > self.bw
        if below.any():
            k = int(np.flatnonzero(below)[0])
            raise RuntimeError(f"internal error: the {M.shape[0]} × {M.shape[1]} matrix has an entry at "
                               f"({int(C.row[low][k])}, {int(C.col[low][k])}) below its lower band (bandwidth {self.bw}): "
                               f"{int(below.sum())} such entries")
        flat = C.col[low] * (self.bw + 1) + (C.row[low] - C.col[low])
        ab = np.bincount(flat, weights=C.data[low], minlength=(self.bw + 1) * self.nz)
        return ab.reshape(self.nz, self.bw + 1).T

    def z_of(self, s: BandedState) -> np.ndarray:
        """z (3nN,) of the iterate (:func:`stacked_z`)."""
        return stacked_z(s.W, s.TH, s.DTH)

    def split(self, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(dW, dΘ, dΘ̇) (N, n) of a step d (3nN,) (the inverse of :meth:`z_of`'s layout), as copies."""
        z = d.reshape(self.N, self.n, 3)
        return z[:, :, 0].copy(), z[:, :, 1].copy(), z[:, :, 2].copy()

    def kkt(self, data, active, repair: bool = False, refine_steps: int | None = None,  # type: ignore[no-untyped-def]
            refine_backward: bool | None = None):
        """Exact solution of the subproblem with the rows ``active`` (signed, for G then for the
        variable bounds) at their bounds; (d, μ_G, μ_x) when feasible with the right signs.
        With ``repair``: (d, μ_G, μ_x, None) then, else (d, μ_G, μ_x, the next active set)
        (violated rows held, wrong-signed ones released); None when the system is singular.
        ``refine_steps``, ``refine_backward``: a QDLDL solve's refinement (None: the SQP's own,
        ldl_refine_steps and its backward-error stop; the continuation's provisional repairs fewer)."""
        _, _, beq, _, h_l, h_u, x_l, x_u = data
        ag, ax = active
        if ax[self.x_fixed].any():
            ax = ax.copy()
            ax[self.x_fixed] = 0
        ig = np.flatnonzero(ag)
        ix = np.flatnonzero(ax)
        neq = self.Aeq.shape[0]
        if neq + ig.size + ix.size > self.nz:
            return None
        e = np.concatenate([beq, np.where(ag[ig] > 0, h_u[ig], h_l[ig]), np.where(ax[ix] > 0, x_u[ix], x_l[ix])])
        e_max = float(np.abs(e).max()) if e.size else 0.0  # (‖e‖∞: the refinement's scale and the round-off test's)
        for fresh in (False, True):
            sol = self._kkt_solve(data, ig, ix, ag, ax, e, fresh)
            if sol is None:
                if fresh:
                    return None
                continue
            bordered = self._kkt_kind != "fresh"  # (bordered on the last LU, or by QDLDL)
            ldl = self._kkt_kind == "ldl"
            if bordered:  # (a fresh LU's solve is accurate enough: measured, refining it changed no repair)
                sol = (self._refine(data, sol, ig, ix, e,
                                    self.ldl_refine_steps if refine_steps is None else refine_steps, LDL_REFINE_TOL,
                                    backward=self._refine_backward if refine_backward is None else refine_backward,
                                    e_max=e_max) if ldl
                       else self._refine(data, sol, ig, ix, e, e_max=e_max))
            if bordered and not self._kkt_residual_ok(data, sol, ig, ix, ag, ax, e_max=e_max):
                self.kkt_ldl_rejected += ldl
                continue  # (a bordered or QDLDL solve is trusted only at round-off: else SuperLU afresh)
            self.kkt_bordered += bordered and not ldl
            self.kkt_ldl += ldl
            return self._kkt_point(data, sol, ig, ix, ag, ax, repair, checked=bordered)
        return None

    def kkt_provisional(self, data, active, refine_steps: int, refine_backward: bool | None = None):  # type: ignore[no-untyped-def]
        """:meth:`kkt` with ``repair`` for a repair's verdict: its QDLDL solve refined ``refine_steps``
        (and ``refine_backward``) only — the rows it violates and the multipliers' signs read from a
        solve the round-off test still checks —, and where the set passes, solved again with the SQP's
        own refinement, whose KKT point is the step (checked again: where it fails, its next set is
        returned, as any repair's).  The warm repairs' (WARM_PROVISIONAL_REFINE) and the grid
        continuation's (:func:`kamambare.optimise.continuation.repairs_from`)."""
        out = self.kkt(data, active, repair=True, refine_steps=refine_steps, refine_backward=refine_backward)
        if out is not None and out[3] is None:
            out = self.kkt(data, active, repair=True)  # (the passing set: the SQP's own refinement)
        return out

    def _kkt_solve(self, data, ig, ix, ag, ax, e, fresh: bool):  # type: ignore[no-untyped-def]
        """[d; λ_eq; λ_G(ig); λ_x(ix)] of the KKT system on the active rows ig, ix, or None when
        singular.  A new active set is solved from the last factorised one of the same subproblem
        (the base) when they differ in at most BORDER_MAX rows: the rows added and removed border
        the base's KKT matrix, [K₀ U; Uᵀ 0] (an added row's column (E_rᵀ; 0), a removed row's
        (0; −e_r): its multiplier held at 0 and its equation freed), solved by the Schur
        complement UᵀK₀⁻¹U (k × k) with K₀'s LU factors: k triangular solves instead of a new
        sparse LU.  The repairs of an active set change a few rows each (measured on the swing
        at N = 1000: 135, 7, 3, 1, 1, … rows, the window's arcs growing by a sample a repair)."""
        P, q, _, G = data[:4]
        base = self._kkt_base
        self._kkt_kind = "fresh"
        if not fresh and KKT_LDL:
            sol = self._ldl_solve(data, ig, ix, e)
            if sol is not None:
                return sol
        if not fresh and base is not None and base["P"] is P and base["G"] is G:
            ig0, ix0 = base["ig"], base["ix"]
            addg, remg = np.setdiff1d(ig, ig0, assume_unique=True), np.setdiff1d(ig0, ig, assume_unique=True)
            addx, remx = np.setdiff1d(ix, ix0, assume_unique=True), np.setdiff1d(ix0, ix, assume_unique=True)
            k = addg.size + remg.size + addx.size + remx.size
            if k <= BORDER_MAX:
                self._kkt_kind = "bordered"
                return self._bordered(data, base, ig, ix, ag, ax, e, addg, remg, addx, remx)
        # K = [P Eᵀ; E 0], E = [Aeq; G's active rows; unit rows of the active bounds], as one COO
        if self._csr_cache is None or self._csr_cache[0] is not G or self._csr_cache[2] is not P:
            Gr = G.tocsr()
            Gr.sort_indices()
            self._csr_cache = (G, Gr, P)
        K = self.kkt_matrix(P, self._csr_cache[1], ig, ix)
        lu = sparse_lu(K)
        if lu is None:  # singular
            return None
        self.kkt_factorisations += 1
        self._kkt_op = lu.solve
        sol = lu.solve(np.concatenate([-q, e]))
        if not np.all(np.isfinite(sol)):
            return None
        self._kkt_base = {"P": P, "G": G, "ig": ig, "ix": ix, "lu": lu}
        return sol

    def _ldl_solve(self, data, ig: np.ndarray, ix: np.ndarray, e: np.ndarray) -> np.ndarray | None:
        """[d; λ_eq; λ_G(ig); λ_x(ix)] by QDLDL on the stage's fixed KKT pattern
        (:class:`QuasiDefiniteKKT`, built at the first subproblem, again if G's pattern changes),
        unrefined; None when it does not apply (P not of the stage's pattern, a bound outside
        the θ columns) or QDLDL refused: the caller then solves by SuperLU.  ``self._kkt_op`` is
        left as its operator (compressed right-hand side → compressed solution)."""
        P, q, _, G = data[:4]
        if not self.B_pattern.holds(P):
            return None
        if LDL_WITHOUT_G and self._ldl_free_ok and not ig.size and not self._ldl_with_g:
            # no row of G held (so far in this stage): the pattern without G's rows
            ldl = self._ldl_free
            if ldl is None:
                scale = float(np.abs(P.diagonal()).max()) or 1.0
                ldl = self._ldl_free = QuasiDefiniteKKT(
                    self.B_pattern.row, self.B_pattern.col, self.Aeq, np.zeros(self.nz + 1, G.indptr.dtype),
                    np.zeros(0, G.indices.dtype), 0, self._bound_cols, LDL_DELTA * scale)
            g_data = np.zeros(0)
        else:
            if ig.size:  # (a row of G held: the full pattern for the rest of the stage)
                self._ldl_with_g = True
            ldl = self._ldl
            if ldl is None or not ldl.matches(G.indptr, G.indices):
                scale = float(np.abs(P.diagonal()).max()) or 1.0
                # (G's index arrays as they are where read-only — a fixed pattern's, shared —, else copies)
                g_ptr, g_ind = (a if not a.flags.writeable else a.copy() for a in (G.indptr, G.indices))
                ldl = self._ldl = QuasiDefiniteKKT(self.B_pattern.row, self.B_pattern.col, self.Aeq, g_ptr,
                                                    g_ind, G.shape[0], self._bound_cols, LDL_DELTA * scale)
            g_data = G.data
        pos_x = ldl.bound_pos[ix]
        if (pos_x < 0).any():
            return None
        act_g = np.zeros(ldl.m_g, bool)
        act_g[ig] = True
        act_b = np.zeros(ldl.n_b, bool)
        act_b[pos_x] = True
        if not ldl.factor(P.data, g_data, act_g, act_b):
            self.kkt_ldl_rejected += 1
            return None
        nz, neq = self.nz, self.Aeq.shape[0]
        o_g, o_b = nz + neq, nz + neq + ldl.m_g
        # the compressed unknowns' places in QDLDL's: [d; λ_eq] first (the same places: copied as a
        # block), then the held rows of G and bounds (scattered and gathered)
        held = np.concatenate([o_g + ig, o_b + pos_x])
        size = ldl.size

        def op(rhs: np.ndarray) -> np.ndarray | None:
            full = np.zeros(size)
            full[:o_g] = rhs[:o_g]
            full[held] = rhs[o_g:]
            x = ldl.solve(full)
            out = np.empty(rhs.size)
            out[:o_g] = x[:o_g]
            out[o_g:] = x[held]
            return out if np.isfinite(out).all() else None

        self._kkt_op = op
        self._kkt_kind = "ldl"
        return op(np.concatenate([-q, e]))

    def kkt_matrix(self, P, Gr, ig: np.ndarray, ix: np.ndarray) -> sp.csc_matrix:  # type: ignore[no-untyped-def]
        """K = [P Eᵀ; E 0], E = [Aeq; G's rows ig; unit rows of the bounds ix] (Gr: G as CSR), in
        CSC assembled directly: K's first nz columns are P's columns followed by E's (E's entries
        sorted by column, one stable argsort), its last m columns are E's rows (CSR: already in
        order).  The same matrix as the COO assembly :meth:`kkt_matrix_coo` (tested), without
        its conversion's checks and sort of P's entries (the KKT matrix is formed for every
        factorisation: ≈ 10 a solve on the swing at N = 100)."""
        nz, neq = self.nz, self.Aeq.shape[0]
        Ar = self._Aeq_csr
        ig = np.asarray(ig, dtype=np.int64)
        ix = np.asarray(ix, dtype=np.int64)
        lens_g = (Gr.indptr[ig + 1] - Gr.indptr[ig]).astype(np.int64)
        n_g = int(lens_g.sum())
        pos = np.repeat(Gr.indptr[ig].astype(np.int64) - (np.cumsum(lens_g) - lens_g), lens_g) + np.arange(n_g)
        e_cols = np.concatenate([Ar.indices, Gr.indices[pos], ix]).astype(np.int64)
        e_vals = np.concatenate([Ar.data, Gr.data[pos], np.ones(ix.size)])
        e_len = np.concatenate([np.diff(Ar.indptr), lens_g, np.ones(ix.size, np.int64)])
        m = neq + ig.size + ix.size
        e_row = np.repeat(np.arange(m), e_len)
        # the first nz columns: P's column c, then E's entries of column c (rows nz + r, sorted)
        order = np.argsort(e_cols, kind="stable")
        cnt_e = np.bincount(e_cols, minlength=nz)
        cnt_p = np.diff(P.indptr).astype(np.int64)
        left_ptr = np.concatenate([[0], np.cumsum(cnt_p + cnt_e)])
        n_left = int(left_ptr[-1])
        ind = np.empty(n_left + e_cols.size, np.int64)
        dat = np.empty(n_left + e_cols.size)
        p_col = np.repeat(np.arange(nz), cnt_p)
        p_dst = left_ptr[p_col] + (np.arange(p_col.size) - P.indptr[p_col])
        ind[p_dst] = P.indices
        dat[p_dst] = P.data
        ec = e_cols[order]
        e_start = np.concatenate([[0], np.cumsum(cnt_e)])
        e_dst = left_ptr[ec] + cnt_p[ec] + (np.arange(ec.size) - e_start[ec])
        ind[e_dst] = nz + e_row[order]
        dat[e_dst] = e_vals[order]
        # the last m columns: E's rows
        ind[n_left:] = e_cols
        dat[n_left:] = e_vals
        indptr = np.concatenate([left_ptr, n_left + np.cumsum(e_len)])
        idx = np.int32 if ind.size < 2 ** 31 - 1 and nz + m < 2 ** 31 - 1 else np.int64
        K = sp.csc_matrix((dat, ind.astype(idx), indptr.astype(idx)), shape=(nz + m, nz + m), copy=False)
        K.has_sorted_indices = True
        return K

    def kkt_matrix_coo(self, P, Gr, ig: np.ndarray, ix: np.ndarray) -> sp.csc_matrix:  # type: ignore[no-untyped-def]
        """The KKT matrix of :meth:`kkt_matrix`, assembled straightforwardly (one COO): the tested
        reference (tests/optimise/test_fixed_pattern.py), kept for the tests only (no production
        path calls it)."""
        nz, neq = self.nz, self.Aeq.shape[0]
        m = neq + ig.size + ix.size
        Gs = Gr[ig].tocoo()
        Pc = P.tocoo()
        ar, ac, av = self._Aeq_coo
        er = np.concatenate([ar, neq + Gs.row, neq + ig.size + np.arange(ix.size)])
        ec = np.concatenate([ac, Gs.col, ix])
        ev = np.concatenate([av, Gs.data, np.ones(ix.size)])
        return sp.csc_matrix((np.concatenate([Pc.data, ev, ev]),
                              (np.concatenate([Pc.row, nz + er, ec]), np.concatenate([Pc.col, ec, nz + er]))),
                             shape=(nz + m, nz + m))

    def _bordered(self, data, base, ig, ix, ag, ax, e, addg, remg, addx, remx):  # type: ignore[no-untyped-def]
        """The bordered solve of :meth:`_kkt_solve` (None when its Schur complement is singular);
        ``self._kkt_op`` is left as the bordered operator (right-hand side → solution), for the
        refinement of :meth:`kkt`."""
        _, q, _, G = data[:4]
        nz, neq = self.nz, self.Aeq.shape[0]
        ig0, ix0, lu = base["ig"], base["ix"], base["lu"]
        n0 = nz + neq + ig0.size + ix0.size
        k = addg.size + remg.size + addx.size + remx.size
        # U's columns and K₀⁻¹ U's, kept on the base (a repair adds a few rows to the last)
        keys = ([("g", int(r)) for r in addg] + [("x", int(r)) for r in addx]
                + [("rg", int(r)) for r in remg] + [("rx", int(r)) for r in remx])
        # (U's columns sparse: a G row's entries or one ±1; K₀⁻¹U's dense, one solve per new key)
        cols, inv = base.setdefault("U", {}), base.setdefault("W", {})
        new = [key for key in keys if key not in cols]
        if new:
            Gr = self._csr_cache[1] if self._csr_cache is not None and self._csr_cache[0] is G else G.tocsr()
            Un = np.zeros((n0, len(new)))
            for c, (kind, r) in enumerate(new):
                if kind == "g":
                    row = Gr[r]
                    rows, vals = row.indices.copy(), row.data.copy()
                    if not rows.size:
                        rows, vals = np.array([r * 0]), np.zeros(1)
                elif kind == "x":
                    rows, vals = np.array([r]), np.ones(1)
                elif kind == "rg":
                    rows, vals = np.array([nz + neq + np.searchsorted(ig0, r)]), -np.ones(1)
                else:
                    rows, vals = np.array([nz + neq + ig0.size + np.searchsorted(ix0, r)]), -np.ones(1)
                Un[rows, c] = vals
                cols[new[c]] = (rows, vals)
            Wn = lu.solve(Un)
            for c, key in enumerate(new):
                inv[key] = Wn[:, c].copy()
        if k:
            R = np.concatenate([cols[key][0] for key in keys])
            V = np.concatenate([cols[key][1] for key in keys])
            starts = np.cumsum([0] + [cols[key][0].size for key in keys[:-1]])
            Wcols = [inv[key] for key in keys]
            # S = UᵀK₀⁻¹U (k × k): S[a, b] = Σ over U_a's entries of U_a · (K₀⁻¹U_b)
            S = np.add.reduceat(np.stack([w[R] for w in Wcols]) * V, starts, axis=1).T
        in_g = np.isin(ig, ig0, assume_unique=True)
        in_x = np.isin(ix, ix0, assume_unique=True)
        pos_g = nz + neq + np.searchsorted(ig0, ig[in_g])
        pos_x = nz + neq + ig0.size + np.searchsorted(ix0, ix[in_x])

        def op(rhs: np.ndarray) -> np.ndarray | None:
            """Solution [d; λ_eq; λ_G(ig); λ_x(ix)] of the bordered system for ``rhs`` in that order
            (a removed row's equation is freed: its value in the base's right-hand side is 0)."""
            r_g, r_x = rhs[nz + neq:nz + neq + ig.size], rhs[nz + neq + ig.size:]
            b0 = np.zeros(n0)
            b0[:nz + neq] = rhs[:nz + neq]
            b0[pos_g], b0[pos_x] = r_g[in_g], r_x[in_x]
            b1 = np.concatenate([r_g[~in_g], r_x[~in_x], np.zeros(remg.size + remx.size)])  # (addg, addx sorted)
            y0 = lu.solve(b0)
            if k:
                try:
                    t = np.linalg.solve(S, np.add.reduceat(V * y0[R], starts) - b1)
                except np.linalg.LinAlgError:
                    return None
                y = y0.copy()
                for c, w in enumerate(Wcols):
                    y -= t[c] * w
            else:
                y, t = y0, np.zeros(0)
            if not (np.all(np.isfinite(y)) and np.all(np.isfinite(t))):
                return None
            lam_g = np.empty(ig.size)
            lam_g[in_g] = y[pos_g]
            lam_g[~in_g] = t[:addg.size]
            lam_x = np.empty(ix.size)
            lam_x[in_x] = y[pos_x]
            lam_x[~in_x] = t[addg.size:addg.size + addx.size]
            return np.concatenate([y[:nz + neq], lam_g, lam_x])

        self._kkt_op = op
        return op(np.concatenate([-q, e]))

    def _kkt_residual(self, data, sol, ig, ix, e) -> np.ndarray:  # type: ignore[no-untyped-def]
        """rhs − K sol of the KKT system on the rows ig, ix (K = [P Eᵀ; E 0], rhs = [−q; e]),
        by sparse products (no K is formed), written into one array: the floats of
        :meth:`_kkt_residual_reference` (the same operations on the same operands, tested), without
        its concatenations (≈ 22 residuals a swing solve at N = 100)."""
        P, q, _, G = data[:4]
        nz, neq = self.nz, self.Aeq.shape[0]
        d, lam_eq = sol[:nz], sol[nz:nz + neq]
        ni = ig.size
        lg, lx = sol[nz + neq:nz + neq + ni], sol[nz + neq + ni:]
        out = np.empty(sol.size)
        r_d, r_e = out[:nz], out[nz:]
        np.negative(q, out=r_d)
        r_d -= matvec(P, d)  # ((−q) − P d) − Aᵀλ_eq, as the reference's −q − P d − Aᵀλ_eq
        r_d -= rmatvec(self.Aeq, lam_eq)
        if ni:
            mg = np.zeros(G.shape[0])
            mg[ig] = lg
            r_d -= rmatvec(G, mg)
            np.subtract(e[neq:neq + ni], matvec(G, d)[ig], out=r_e[neq:neq + ni])
        r_d[ix] -= lx
        np.subtract(e[:neq], matvec(self.Aeq, d), out=r_e[:neq])
        np.subtract(e[neq + ni:], d[ix], out=r_e[neq + ni:])
        return out

    def _kkt_residual_reference(self, data, sol, ig, ix, e) -> np.ndarray:  # type: ignore[no-untyped-def]
        """:meth:`_kkt_residual` assembled by concatenation (the form before session 11): the tested
        reference, kept for the tests only (no production path calls it)."""
        P, q, _, G = data[:4]
        nz, neq = self.nz, self.Aeq.shape[0]
        d, lam_eq = sol[:nz], sol[nz:nz + neq]
        lg, lx = sol[nz + neq:nz + neq + ig.size], sol[nz + neq + ig.size:]
        r_d = -q - matvec(P, d) - rmatvec(self.Aeq, lam_eq)
        if ig.size:  # (no row of G held: Gᵀμ_G = 0 and no G d rows, the two products skipped; the same floats)
            mg = np.zeros(G.shape[0])
            mg[ig] = lg
            r_d -= rmatvec(G, mg)
            g_held = matvec(G, d)[ig]
        else:
            g_held = np.zeros(0)
        r_d[ix] -= lx
        return np.concatenate([r_d, e - np.concatenate([matvec(self.Aeq, d), g_held, d[ix]])])

    def _refine(self, data, sol, ig, ix, e, steps: int = REFINE_STEPS,  # type: ignore[no-untyped-def]
                tol: float = 1e-15, backward: bool = False, e_max: float | None = None):
        """Iterative refinement of a KKT solve (REFINE_STEPS at most: sol += K⁻¹ (rhs − K sol)
        with the same factors, fresh or bordered).  Measured on the swing at N = 10⁴: SuperLU's
        solve leaves a residual of 1e-6 relative for a random right-hand side (4e-7 at N = 10³)
        and the first correction moves d by up to 1e-8 (2e-12 at N = 10³): more than the 1e-10
        the feasibility tests of :meth:`_kkt_point` resolve, and the bordered solves of many rows
        failed the round-off test of :meth:`_kkt_residual_ok` and were factorised afresh.
        ``backward``: also stop at a normwise backward error of LDL_REFINE_BACKWARD (:meth:`_kkt_norm`).
        ``e_max``: ‖e‖∞ (0 for an empty e), where the caller has it."""
        op = self._kkt_op
        if e_max is None:
            e_max = float(np.abs(e).max()) if e.size else 0.0
        b_norm = max(self._q_max(data[1]), e_max)  # ‖rhs‖∞
        rhs_scale = 1.0 + b_norm
        backward = backward and LDL_REFINE_BACKWARD > 0
        if backward:  # (the normwise backward error's denominator: ‖K‖∞ and ‖rhs‖∞)
            k_norm = self._kkt_norm(data, ig, ix)
        r = None
        last = _FLOAT_MAX  # (the unrefined solve: no step yet, not stalled unless LDL_REFINE_STALL = 0)
        for _ in range(steps):
            r = self._kkt_residual(data, sol, ig, ix, e)
            size = float(np.abs(r).max())
            if size <= tol * rhs_scale:
                break
            if backward and size > LDL_REFINE_STALL * last \
                    and size <= LDL_REFINE_BACKWARD * (k_norm * float(np.abs(sol).max()) + b_norm):
                self.kkt_refine_backward_stops += 1
                break
            last = size
            dsol = op(r)
            if dsol is None:
                break
            sol = sol + dsol
            r = None
            self.kkt_refinements += 1
        # the returned solution's residual, for the round-off test (:meth:`_kkt_residual_ok`)
        self._refined = (sol, r if r is not None else self._kkt_residual(data, sol, ig, ix, e))
        return sol

    def _q_max(self, q: np.ndarray) -> float:
        """‖q‖∞ of a subproblem's gradient, kept for the last q (one subproblem's KKT solves and
        their refinements ask for it at every solve)."""
        kept = self.__dict__.get("_q_max_kept")
        if kept is None or kept[0] is not q:
            kept = self._q_max_kept = (q, float(np.abs(q).max()))
        return kept[1]

    def _kkt_norm(self, data, ig: np.ndarray, ix: np.ndarray | None = None) -> float:  # type: ignore[no-untyped-def]
        """‖K‖∞ of the KKT matrix [P Eᵀ; E 0] on G's rows ``ig`` and the bounds ``ix`` (each held
        bound's unit entry in its own column's row, and its own row of sum 1), by absolute row
        sums: P's (symmetric: its column sums) once per P, Aeq's once per stage, G's held rows' and
        the bounds' per call.  Exact to round-off (no unit added to the other columns, no floor at
        1: the stop's denominator scales with K; floored only at the smallest normal float, for a
        K of zeros)."""
        P, G = data[0], data[3]
        cache = self._knorm_cache
        if cache is None or cache[0] is not P:
            if self._aeq_abs is None:
                Aa = abs(self.Aeq).tocsc()
                self._aeq_abs = (np.asarray(Aa.sum(axis=0)).ravel(), float(np.asarray(Aa.sum(axis=1)).max(initial=0.0)))
            p_cols = (self.B_pattern.col if self.B_pattern.holds(P)  # (the SQP's P: its entries' columns known)
                      else np.repeat(np.arange(P.shape[1]), np.diff(P.indptr)))
            top = np.bincount(p_cols, weights=np.abs(P.data), minlength=self.nz) + self._aeq_abs[0]
            cache = self._knorm_cache = (P, top, None, None)
        top, rows_max = cache[1], self._aeq_abs[1]
        if ig.size:
            if cache[2] is not G:
                Ga = G.copy()
                Ga.data = np.abs(Ga.data)
                cache = self._knorm_cache = (P, top, G, Ga)
            Ga = cache[3]
            mask = np.zeros(G.shape[0])
            mask[ig] = 1.0
            top = top + rmatvec(Ga, mask)
            rows_max = max(rows_max, float(np.bincount(Ga.indices, weights=Ga.data, minlength=G.shape[0])[ig].max()))
        if ix is not None and ix.size:  # (a held bound: 1 in its column's row, its own row's sum 1)
            top = top.copy() if top is cache[1] else top
            top[ix] += 1.0
            rows_max = max(rows_max, 1.0)
        return max(float(top.max()), rows_max, float(np.finfo(float).tiny))

    def _kkt_point(self, data, sol, ig, ix, ag, ax, repair: bool, checked: bool = False):  # type: ignore[no-untyped-def]
        """The checks of :meth:`kkt` on a solution ``sol`` of the KKT system (``checked``: its
        round-off test :meth:`_kkt_residual_ok` already passed)."""
        G, h_l, h_u, x_l, x_u = data[3:]
        d = sol[:self.nz]
        lam = sol[self.nz + self.Aeq.shape[0]:]
        mg = np.zeros(G.shape[0])
        mg[ig] = lam[:ig.size]
        mx = np.zeros(self.nz)
        mx[ix] = lam[ig.size:]
        gv = matvec(G, d)
        tol = KKT_ROW_TOL
        sc = 1e-9 * (1.0 + (float(np.abs(lam).max()) if lam.size else 0.0))
        tol_x = self._bound_kkt_tol  # (the θ bounds: linear rows; BOUND_KKT_TOL under the large-N rules)
        # whether any row fails, asked first on the held rows' multipliers only (μ is 0 off ig and ix,
        # and sc > 0: no sign fails there) and with the first failure ending the test; the full
        # masks only where the active set is repaired (the same masks, the same next set)
        lg, lx, sg, sx = lam[:ig.size], lam[ig.size:], ag[ig], ax[ix]
        if ((gv > h_u + tol).any() or (gv < h_l - tol).any() or (d > x_u + tol_x).any() or (d < x_l - tol_x).any()
                or ((sg > 0) & (lg < -sc)).any() or ((sg < 0) & (lg > sc)).any()
                or ((sx > 0) & (lx < -sc)).any() or ((sx < 0) & (lx > sc)).any()):
            bad = [gv > h_u + tol, gv < h_l - tol, d > x_u + tol_x, d < x_l - tol_x,
                   (ag > 0) & (mg < -sc), (ag < 0) & (mg > sc), (ax > 0) & (mx < -sc), (ax < 0) & (mx > sc)]
            ng = np.where(bad[4] | bad[5], 0, ag).astype(np.int8)
            nx = np.where(bad[6] | bad[7], 0, ax).astype(np.int8)
            ng[bad[0]], ng[bad[1]] = 1, -1
            nx[bad[2]], nx[bad[3]] = 1, -1
            if HELD_ROUNDOFF and np.array_equal(ng, ag) and np.array_equal(nx, ax):
                # the primal-dual update's fixed point: the only "violations" are of rows the
                # system holds (d past a held bound by the solve's own accuracy, which the
                # round-off test below bounds), so the update would return this very set
                self.held_roundoff += 1
            else:
                if not repair:
                    return None
                self.repairs += 1
                return d, mg, mx, (ng, nx)
        # the KKT residual must be at round-off (an ill-conditioned active set is not trusted)
        if not checked and not self._kkt_residual_ok(data, sol, ig, ix, ag, ax):
            return None
        return (d, mg, mx, None) if repair else (d, mg, mx)

    def _kkt_residual_ok(self, data, sol, ig, ix, ag, ax, e_max: float | None = None) -> bool:  # type: ignore[no-untyped-def]
        """Is ``sol`` a KKT point of its active set to round-off: stationarity (1e-8 relative to q)
        and the rows held (1e-8 relative to their values)?  (By the residual :meth:`_refine` left
        for ``sol`` when it was refined: rhs − K sol, the same two parts negated.)  ``e_max``: the
        held rows' right-hand side's ‖e‖∞ (e = [b_eq; the held rows' bounds]), where the caller has it."""
        P, q, beq, G, h_l, h_u, x_l, x_u = data
        nz, neq = self.nz, self.Aeq.shape[0]
        refined = self._refined
        if refined is not None and refined[0] is sol:
            r = refined[1]
            held = r[nz:]
            if not held.size:
                e_max = 0.0
            elif e_max is None:
                e_max = float(np.abs(np.concatenate([beq, np.where(ag[ig] > 0, h_u[ig], h_l[ig]),
                                                     np.where(ax[ix] > 0, x_u[ix], x_l[ix])])).max())
            tol_held = self.held_row_tol
            if tol_held > 0 and held.size > neq and float(np.abs(held[neq:]).max()) > tol_held:
                self.kkt_held_inexact += 1  # (a held bound or G row missed: not trusted, HELD_ROW_TOL)
                return False
            return not (float(np.abs(r[:nz]).max()) > 1e-8 * (1.0 + self._q_max(q))
                        or (held.size and float(np.abs(held).max()) > 1e-8 * (1.0 + e_max)))
        d = sol[:nz]
        mg = np.zeros(G.shape[0])
        mg[ig] = sol[nz + neq:nz + neq + ig.size]
        mx = np.zeros(nz)
        mx[ix] = sol[nz + neq + ig.size:]
        r = matvec(P, d) + q + rmatvec(self.Aeq, sol[nz:nz + neq]) + rmatvec(G, mg) + mx
        if float(np.abs(r).max()) > 1e-8 * (1.0 + float(np.abs(q).max())):
            return False
        e = np.concatenate([beq, np.where(ag[ig] > 0, h_u[ig], h_l[ig]), np.where(ax[ix] > 0, x_u[ix], x_l[ix])])
        held = np.concatenate([matvec(self.Aeq, d), matvec(G, d)[ig], d[ix]])
        return not (held.size and float(np.abs(held - e).max()) > 1e-8 * (1.0 + float(np.abs(e).max())))

    def piqp(self, data, drop: tuple[int, ...] = (), window: bool = True):  # type: ignore[no-untyped-def]
        P, q, beq, G, h_l, h_u, x_l, x_u = data
        h_l, h_u, x_l, x_u = h_l.copy(), h_u.copy(), x_l.copy(), x_u.copy()
        N, n = self.N, self.n
        for gi in drop:  # 0 current, 1 voltage, 2 cap rows
            sl = slice(gi * n * N, (gi + 1) * n * N) if gi < 2 else slice(2 * n * N, 2 * n * N + self._n_cap)
            h_l[sl], h_u[sl] = -INF, INF
        if not window:
            x_l[:], x_u[:] = -INF, INF
        # the subproblems of one stage keep their sparsity (per-sample blocks, the same rows):
        # PIQP's setup (its symbolic analysis) is done once and later ones are updates
        main = not drop and window  # (the diagnosis's variants: a solver of their own each)
        solver = self._piqp_setup_or_update("_piqp", (P.indptr, P.indices, G.indptr, G.indices),
                                            lambda: (P, q, self.Aeq, beq, G, h_l, h_u, x_l, x_u),
                                            {"P": P, "c": q, "b": beq, "G": G, "h_l": h_l, "h_u": h_u, "x_l": x_l, "x_u": x_u},
                                            keep=main)
        status = self._piqp_status(solver)
        self.piqp_solves += 1
        self.piqp_iterations += int(solver.result.info.iter)
        return solver.result, status

    def _piqp_setup_or_update(self, name: str, pattern: tuple, setup, update: dict, keep: bool = True,  # type: ignore[no-untyped-def]
                              counted: bool = True):
        """The PIQP solver ``self.<name>_solver``, updated with ``update`` (keyword arguments of
        PIQP's ``update``) where its pattern (``pattern``: index arrays) is the one it was set up
        for (the subproblems of one stage keep their sparsity: PIQP's symbolic analysis is done
        once, later ones are updates; ``counted`` in ``piqp_updates``), else a new one set up with
        ``setup()`` (the arguments of its ``setup``, built only then) and kept there when ``keep``."""
        import piqp

        solver = getattr(self, name + "_solver") if keep else None
        if solver is not None and all(np.array_equal(a, b) for a, b in zip(pattern, getattr(self, name + "_pattern"))):
            solver.update(**{k: writeable_indices(v) for k, v in update.items()})
            self.piqp_updates += counted
            return solver
        if keep and solver is None and PIQP_REUSE:
            spare = self._take_piqp_spare(name, pattern)
            if spare is not None:  # (an earlier stage's solver of this structure: every datum updated, A too)
                _piqp_settings(spare)  # (this solve's settings, as a new solver's)
                spare.update(A=writeable_indices(self.Aeq), **{k: writeable_indices(v) for k, v in update.items()})
                self.piqp_reused += 1
                setattr(self, name + "_solver", spare)
                setattr(self, name + "_pattern", tuple(a.copy() for a in pattern))
                return spare
        solver = piqp.SparseSolver()
        _piqp_settings(solver)
        solver.setup(*(writeable_indices(a) for a in setup()))
        if keep:
            setattr(self, name + "_solver", solver)
            setattr(self, name + "_pattern", tuple(a.copy() for a in pattern))
        return solver

    def _piqp_status(self, solver) -> str:  # type: ignore[no-untyped-def]
        """PIQP's status after its solve at PIQP_EPS (at most PIQP_FIRST_MAX_ITER iterations); where that
        is not reached, solved again at PIQP_EPS_ACCEPT (the tolerance of the rounds before; at most
        PIQP_MAX_ITER), counted, its iterations too."""
        probe = self._far_probe
        if probe is not None:  # (SMALL_N_FAR: PIQP_EPS_FAR first, kept where its point is a far step)
            solver.settings.eps_abs, solver.settings.max_iter = PIQP_EPS_FAR, PIQP_FIRST_MAX_ITER
            try:
                status = str(solver.solve()).split(".")[-1]
            finally:
                solver.settings.eps_abs = PIQP_EPS
            if status == "PIQP_SOLVED" and probe(solver.result.x):
                return status
            # not a far step: solved again at PIQP_EPS by the same solver, its data untouched — the solve
            # made without SMALL_N_FAR to the bit (PIQP starts every solve afresh; an update, even with
            # the same data, rescales its stored matrices: 1e-15 off)
            self.piqp_tight_again += 1
            self.piqp_iterations += int(solver.result.info.iter)
        retry = PIQP_EPS < PIQP_EPS_ACCEPT
        solver.settings.max_iter = PIQP_FIRST_MAX_ITER if retry else PIQP_MAX_ITER
        status = str(solver.solve()).split(".")[-1]
        if status != "PIQP_SOLVED" and retry:
            self.piqp_retries += 1
            self.piqp_first_capped += int(solver.result.info.iter) >= PIQP_FIRST_MAX_ITER
            self.piqp_iterations += int(solver.result.info.iter)
            solver.settings.eps_abs, solver.settings.max_iter = PIQP_EPS_ACCEPT, PIQP_MAX_ITER
            try:
                status = str(solver.solve()).split(".")[-1]
            finally:
                solver.settings.eps_abs = PIQP_EPS
        return status

    def piqp_relaxed(self, data):  # type: ignore[no-untyped-def]
        """PIQP on the QP ``data`` without G's rows (the equalities and the θ bounds only; its own
        solver, set up once a stage and updated), as a result of the whole QP when its point meets
        every row of G (to RELAXED_TOL): then it is the whole QP's solution (the relaxed QP's
        feasible set holds the whole one's, and P is positive definite: one optimum), with G's
        multipliers 0.  (result, status); status "relaxed point violates G" otherwise.
        With :data:`RELAXED_ROWS` the relaxed QP also carries the rows of G in its working set
        (``_relaxed_rows``: those an earlier relaxed point of this BandedSQP violated, their
        multipliers PIQP's); the rows a point violates join it for the next subproblems."""
        P, q, beq, G, h_l, h_u, x_l, x_u = data
        rows = self._relaxed_rows
        Gs = G[rows] if rows.size else sp.csc_matrix((0, self.nz))
        solver = self._piqp_setup_or_update(
            "_piqp_relaxed", (P.indptr, P.indices, Gs.indptr, Gs.indices, np.array([rows.size])),
            lambda: (P, q, self.Aeq, beq, Gs, h_l[rows], h_u[rows], x_l, x_u),
            {"P": P, "c": q, "b": beq, "x_l": x_l, "x_u": x_u,
             **({"G": Gs, "h_l": h_l[rows], "h_u": h_u[rows]} if rows.size else {})}, counted=False)
        status = self._piqp_status(solver)
        self.piqp_relaxed_solves += 1
        self.piqp_iterations += int(solver.result.info.iter)
        if status != "PIQP_SOLVED":
            return None, status
        r = solver.result
        gv = matvec(G, r.x)
        bad = (gv > h_u + RELAXED_TOL) | (gv < h_l - RELAXED_TOL)
        if bad.any():
            grown = np.union1d(rows, np.flatnonzero(bad))
            if RELAXED_ROWS and grown.size <= RELAXED_ROWS_MAX:
                self._relaxed_rows = grown  # (for this BandedSQP's later subproblems, its later solves too)
            return None, "relaxed point violates G"
        self.piqp_relaxed_used += 1
        z_u, z_l = np.zeros(G.shape[0]), np.zeros(G.shape[0])
        if rows.size:
            z_u[rows], z_l[rows] = r.z_u, r.z_l
        # PIQP's result for the whole QP: G's rows outside the working set inactive, their
        # multipliers 0 (a namespace, not a class statement a call: ≈ 30 µs)
        return SimpleNamespace(x=r.x, z_u=z_u, z_l=z_l, z_bu=r.z_bu, z_bl=r.z_bl), status

    def subproblem(self, data, data_piqp, fallback=None, piqp_same_qp: bool = True,  # type: ignore[no-untyped-def]
                   fallback_same_qp: bool = True):
        """(d, μ_G, μ_x, status, exact).

        ``data`` holds the Lagrangian's Hessian (positive definite on the equalities' null
        space, not necessarily in full), ``data_piqp`` the same QP in the form PIQP is given
        (the true P, or P + ρ AᵀA, positive definite: :meth:`augmented`), ``fallback`` the form
        tried where PIQP fails on it.  ``piqp_same_qp`` / ``fallback_same_qp``: whether that form
        has ``data``'s solution (the true P, or P + ρ AᵀA); False for the convexified QP (each
        sample's block made PSD: another QP, its point 1.5e-3 to 5.6e-2 away on the swing), whose
        point :data:`FAR_STEP` must not take for ``data``'s (the KKT repairs from its active set
        then decide, as without FAR_STEP).  The step is the exact
        KKT point of ``data`` on the previous active set when that point passes the tests
        (feasible, multipliers' signs: then it is the QP's unique solution); else on PIQP's
        active set (:func:`piqp_active_set`), repaired by primal-dual active-set steps (hold the
        violated rows, release those whose multiplier has the wrong sign), each one sparse KKT
        solve; when that fails, PIQP's own point (the same QP's solution, to PIQP's tolerance).

        Until this round PIQP was given each sample's block made positive semi-definite (a
        convexified QP: its solution 1.5e-3 to 5.6e-2 away from the true one on the swing at
        N = 1000 when a block was indefinite), and its active set was read with fixed thresholds
        (slack ≤ 1e-8 or multiplier > 1e-7 relative): at N = 10⁴ a third of the rows it called
        active had the wrong sign, the repairs then crept along the window's arcs a sample at a
        time and no step was exact (0 of 11): the fallback, the convexified point, made the SQP
        converge linearly."""
        # the step this subproblem is expected to be (SMALL_N_FAR's first try at PIQP_EPS_FAR): the warm
        # start's first KKT point's, below; without one, far only at a cold start's first subproblem
        expect_far, self.expect_far = self.expect_far, False
        if self._last_active is None and self.first_active is not None:  # (grid continuation's hint, once)
            hook, self.first_active = self.first_active, None
            found = hook(self, data)
            if found is not None:
                self.exact_steps += 1
                self._last_active = found[0]
                return (*found[1][:3], "SOLVED", True)
        if self._last_active is not None:
            active = self._last_active
            changed_last, far = None, False
            seen = {_active_key(active)}
            for k in range(max(WARM_STEPS, WARM_STEPS_MAX)):
                provisional = k > 0 and WARM_PROVISIONAL_REFINE is not None and self.N >= WARM_PROVISIONAL_MIN_N
                out = (self.kkt_provisional(data, active, WARM_PROVISIONAL_REFINE) if provisional
                       else self.kkt(data, active, repair=True))
                if out is None:
                    break
                if out[3] is None:
                    self.shortcuts += 1
                    self.exact_steps += 1
                    self._last_active = active
                    return (*out[:3], "SOLVED", True)
                if k == 0 and self._far_small:  # (measured on the swing: 0.23 / 0.0185 against the steps' 0.20 / 0.019)
                    expect_far = self._step_size(data, out[0]) >= FAR_STEP
                changed = int(np.count_nonzero(out[3][0] != active[0]) + np.count_nonzero(out[3][1] != active[1]))
                active = out[3]
                self.warm_repairs += 1
                if STOP_ON_CYCLE and _active_key(active) in seen:  # (A → B → A: not closing in; PIQP)
                    self.cycles += 1
                    break
                seen.add(_active_key(active))
                far = far or changed > WARM_CHANGE_MAX * self.n * self.N or (
                    changed_last is not None and changed > changed_last)
                if far and (k + 1 >= WARM_STEPS or self.N < WARM_FAR_STOP_MAX_N):
                    break  # (far from this subproblem's active set, or not closing in: PIQP)
                changed_last = changed
        if callable(data_piqp):
            data_piqp = data_piqp()
        # (SMALL_N_FAR: each PIQP solve of this subproblem's own QP at PIQP_EPS_FAR first, kept where its
        # point is a far step, else solved again at PIQP_EPS: _piqp_status)
        loose = expect_far and self._far_small and self._far_piqp_ok and 0 < PIQP_EPS_FAR < FAR_STEP ** 2
        try:
            res, status, same_qp = self._piqp_point(data, data_piqp, fallback, piqp_same_qp, fallback_same_qp, loose)
        finally:
            self._far_probe = None
        far = status == "PIQP_SOLVED" and same_qp and self._far_piqp_ok and self._step_size(data, res.x) >= FAR_STEP
        if status != "PIQP_SOLVED":
            self._last_active = None
            return None, None, None, status, False
        if far:
            # a long step: PIQP's point (the QP's solution to PIQP_EPS, PIQP_EPS_FAR under SMALL_N_FAR),
            # without the KKT solves and repairs that would make it exact, which this step does not need;
            # below N = 1000 its active set is the next subproblem's warm start (SMALL_N_FAR)
            self.far_piqp_points += 1
            self._last_active = piqp_active_set(res, data) if self._far_small else None
            return res.x.copy(), res.z_u - res.z_l, res.z_bu - res.z_bl, "SOLVED", False
        active = piqp_active_set(res, data)
        seen: set = set()
        for _ in range(ACTIVE_SET_STEPS):
            out = self.kkt(data, active, repair=True)
            if out is None:
                break
            if out[3] is None:  # the KKT point passed: the QP's solution
                self.exact_steps += 1
                self._last_active = active
                return (*out[:3], "SOLVED", True)
            seen.add(_active_key(active))
            active = out[3]
            if STOP_ON_CYCLE and _active_key(active) in seen:
                # the update returned to a set it has been at: deterministic, it would go round
                # the same cycle to the end of the budget and PIQP's point be taken; taken now
                self.cycles += 1
                break
        self._last_active = None
        return res.x.copy(), res.z_u - res.z_l, res.z_bu - res.z_bl, "SOLVED", False

    def _piqp_point(self, data, data_piqp, fallback, piqp_same_qp: bool, fallback_same_qp: bool,  # type: ignore[no-untyped-def]
                    loose: bool = False):
        """(PIQP's result, its status, whether it is a point of the subproblem's own QP ``data``) for the
        form ``data_piqp`` — relaxed first (:meth:`piqp_relaxed`), the whole QP where that fails or its
        point violates a row of G —, then ``fallback()`` where PIQP fails on it (:meth:`subproblem`).
        ``loose``: each solve of a form that is ``data``'s QP at PIQP_EPS_FAR first (:data:`SMALL_N_FAR`)."""

        def probe(same: bool):  # type: ignore[no-untyped-def]
            return (lambda x: self._step_size(data, x) >= FAR_STEP) if loose and same else None

        self._far_probe = probe(piqp_same_qp)
        res, status = self.piqp_relaxed(data_piqp) if RELAXED_PIQP else (None, "")
        if status != "PIQP_SOLVED":  # (or its point violates a row of G: the QP with them)
            res, status = self.piqp(data_piqp)
        same_qp = piqp_same_qp  # (whether res is a point of data's QP: what FAR_STEP may take)
        if status != "PIQP_SOLVED" and fallback is not None:  # (the augmented P too ill-conditioned)
            self.piqp_fallbacks += 1
            self._far_probe = probe(fallback_same_qp)
            res, status = self.piqp(fallback())
            same_qp = fallback_same_qp
        return res, status, same_qp

    def _step_size(self, data, d: np.ndarray) -> float:  # type: ignore[no-untyped-def]
        """The SQP's step measure of a subproblem's step d (:meth:`solve`'s ``step``, linearised):
        max(‖Jᵢ d‖∞ [A], ‖dθ‖∞ [rad]), Jᵢ being G's first nN rows."""
        G = data[3]
        di = matvec(G, d)[:self.n * self.N]
        return max(float(np.abs(di).max()), float(np.abs(d[self._bound_cols]).max()))

    def release(self) -> None:
        """Hand the QDLDL solvers of this stage's KKT patterns to their patterns' next users
        (:meth:`QuasiDefiniteKKT.release`: their AMD orderings and symbolic analyses); this object
        factorises afresh if it solves again."""
        for ldl in (self._ldl, self._ldl_free):
            if ldl is not None:
                ldl.release()
        if PIQP_REUSE and self.stage.store is not None:  # (PIQP's solvers: PIQP_REUSE)
            pool, lock = self._piqp_pool()
            for name in ("_piqp", "_piqp_relaxed"):
                solver = getattr(self, name + "_solver")
                if solver is not None:
                    with lock:
                        kept = pool.setdefault(name, [])
                        if len(kept) < PIQP_SPARES:
                            kept.append((getattr(self, name + "_pattern"), solver))
                    setattr(self, name + "_solver", None)
                    setattr(self, name + "_pattern", ())

    def _piqp_pool(self) -> tuple:
        """(the released PIQP solvers of this stage's structure, by solver name: lists of (pattern,
        solver); the structure's lock), kept in the stage's shared store (:meth:`BandedStage.kept`)."""
        return self.stage.kept("piqp_spares", dict), self.stage.store["lock"]

    def _take_piqp_spare(self, name: str, pattern: tuple):  # type: ignore[no-untyped-def]
        """A released PIQP solver ``name`` of this structure set up for ``pattern`` (removed from the
        pool: two stages solving at once in two threads never share one), or None."""
        if self.stage.store is None:
            return None
        pool, lock = self._piqp_pool()
        with lock:
            kept = pool.get(name, [])
            for k, (pat, solver) in enumerate(kept):
                if len(pat) == len(pattern) and all(np.array_equal(a, b) for a, b in zip(pattern, pat)):
                    del kept[k]
                    return solver
        return None

    def theta_violation_max(self, th: np.ndarray) -> float:
        """The largest θ-bound violation [rad] of ``th`` (N, n)."""
        return float(max(np.max(self.th_min - th), np.max(th - self.th_max), 0.0))

    def theta_violation_sum(self, th: np.ndarray) -> float:
        """The θ bounds' ℓ1 violation [rad] of ``th`` (N, n) (their part of :meth:`violation`)."""
        return float(np.maximum(self.th_min - th, 0).sum() + np.maximum(th - self.th_max, 0).sum())

    def _retry_held_rows(self) -> bool:
        """Switch the KKT solves' held-row test on (:data:`HELD_ROW_RETRY_TOL`) for the rest of the
        solve, once; whether it did."""
        if HELD_ROW_RETRY_TOL <= 0 or self.held_row_retries or 0.0 < self.held_row_tol <= HELD_ROW_RETRY_TOL:
            return False
        self.held_row_tol = HELD_ROW_RETRY_TOL
        self.held_row_retries += 1
        return True

    def stats(self) -> dict:
        """The counters of the last :meth:`solve` (for benchmarks and tests)."""
        return {"exact_steps": self.exact_steps,
                "shortcuts": self.shortcuts, "warm_repairs": self.warm_repairs, "repairs": self.repairs, "piqp_solves": self.piqp_solves,
                "piqp_relaxed_solves": self.piqp_relaxed_solves, "piqp_relaxed_used": self.piqp_relaxed_used,
                "piqp_iterations": self.piqp_iterations, "piqp_retries": self.piqp_retries, "piqp_first_capped": self.piqp_first_capped, "piqp_fallbacks": self.piqp_fallbacks, "kkt_factorisations": self.kkt_factorisations,
                "kkt_bordered": self.kkt_bordered, "kkt_ldl": self.kkt_ldl, "kkt_ldl_rejected": self.kkt_ldl_rejected,
                "kkt_held_inexact": self.kkt_held_inexact,
                "held_row_retries": self.held_row_retries, "bound_tol_switches": self.bound_tol_switches,
                "kkt_refinements": self.kkt_refinements, "kkt_refine_backward_stops": self.kkt_refine_backward_stops,
                "far_piqp_points": self.far_piqp_points, "piqp_tight_again": self.piqp_tight_again,
                "held_roundoff": self.held_roundoff, "cycles": self.cycles,
                "secant_models": self.models.count("secant"), "gauss_newton_models": self.models.count("gauss-newton"),
                "elastic_steps": self.elastic_steps, "elastic_solves": self.elastic_counters.get("solves", 0),
                "elastic_raises": self.elastic_counters.get("raises", 0),
                "elastic_piqp_iterations": self.elastic_counters.get("piqp_iterations", 0)}

    def elastic(self, status: str, nu: float, data, *forms):  # type: ignore[no-untyped-def]
        """The step of the ℓ1-elastic subproblem where the subproblem ``data`` is primal infeasible
        (:func:`kamambare.optimise.elastic.solve_elastic`, from the merit's ν), for the first of ``forms``
        (the callables that give the QP in PIQP's form: the true P, then P + ρ AᵀA or the convexified one;
        None skipped) that PIQP solves; None where the mode is off (:data:`kamambare.optimise.elastic.ELASTIC`),
        the status is another failure, or no form is solved.  Counted (``elastic_steps``, ``elastic_counters``)."""
        from . import elastic as el

        if not el.ELASTIC or status != "PIQP_PRIMAL_INFEASIBLE":
            return None
        if self.elastic_entry is None:
            self.elastic_entry = data
        for form in forms:
            if form is None:
                continue
            step = el.solve_elastic(form(), self.Aeq, self.N, self.n, self._n_cap, self.paths.sample_of_row(), nu,
                                    eps=PIQP_EPS, eps_accept=PIQP_EPS_ACCEPT, max_iter=PIQP_MAX_ITER,
                                    counters=self.elastic_counters)
            if step is not None:
                self.elastic_steps += 1
                return step
        return None

    def weights_from(self, s: BandedState, mg: np.ndarray) -> np.ndarray:
        """λ (N, n) multiplying ∇²i: 2i + current-row μ + R_a · voltage-row μ (+ cap patterns)."""
        N, n = self.N, self.n
        lam = mg[:n * N] + self.Ra * mg[n * N:2 * n * N]
        if self.cap is not None:
            m = self.patterns.shape[0]
            lam = lam + (self.patterns.T @ mg[2 * n * N:2 * n * N + m * N].reshape(m, N)).reshape(-1)
        return 2.0 * self._wt(s.i) + lam.reshape(n, N).T

    def diagnose(self, data) -> str:  # type: ignore[no-untyped-def]
        names = ["current", "voltage"] + (["total current cap"] if self.cap is not None else [])
        found = [nm for gi, nm in enumerate(names) if self.piqp(data, drop=(gi,))[1] == "PIQP_SOLVED"]
        if self.piqp(data, window=False)[1] == "PIQP_SOLVED":
            found.insert(0, "position window")
        if self.paths:
            P, q, beq, G, h_l, h_u, x_l, x_u = data
            h_l = h_l.copy()
            h_l[2 * self.n * self.N + self._n_cap:] = -INF
            if self.piqp((P, q, beq, G, h_l, h_u, x_l, x_u))[1] == "PIQP_SOLVED":
                found.append("clearance")
        return " or ".join(found) if found else "all limits together"

    def choose_model(self, s: BandedState, trial: BandedState, mg: np.ndarray, Jr: np.ndarray, ir: np.ndarray,
                     dz: np.ndarray, di: np.ndarray, alpha: float, S2: np.ndarray,
                     known: np.ndarray | None = None) -> str:
        """The curvature model of the next step, for a load without second derivatives: the one
        that predicted this step's actual change of the Lagrangian better (the adaptive choice of
        NL2SOL: Dennis, Gay and Welsch 1981, §5, between the Gauss–Newton model and the one
        augmented by the structured secant S ≈ Σ w ∇²r).

        The Lagrangian's nonlinear part with this step's multipliers held: L(z) = Σ i² + Σ i_dep²
        + Σ λ'_aj i_aj(z), λ' = the current rows' multipliers (+ R_a × the voltage rows', + the
        cap's patterns: those rows are affine in i; the equalities and the window are linear and
        leave no curvature).  For the step α d: the Gauss–Newton model predicts
        α ∇Lᵀd + α² Σ_j ‖J_r,j d_j‖² (½ dᵀ 2JᵀJ d), the secant model that + ½ α² Σ_j d_jᵀ S_j d_j.
        Measured on the default cycle's support stages (grasp, N = 200): the secant model alone
        made the steps stall and grow again below ≈ 1e-5 A (stage I 18 iterations, III (l=2,4) 18),
        Gauss–Newton alone converged linearly at ≈ 0.3 and 0.2 a step (15 and 11); its loss at
        the optimum is the same to 1e-14 relative."""
        lam = self.weights_from(s, mg) - 2.0 * self._wt(s.i)  # (N, n): the affine rows' multipliers on i
        n = self.n
        actual = (trial.f - s.f) + float((lam * (trial.i - s.i)).sum())
        grad = float(2.0 * self._wt(ir * di).sum()) + float((lam * di[:, :n]).sum())
        gn = alpha * grad + alpha ** 2 * float(self._wt(di ** 2).sum())
        if known is not None:  # (the drive's own curvature, in both models: drive_curvature)
            gn += 0.5 * alpha ** 2 * float(np.einsum("ji,jik,jk->", dz, known, dz))
        sec = gn + 0.5 * alpha ** 2 * float(np.einsum("ji,jik,jk->", dz, S2, dz))
        return "secant" if abs(actual - sec) < abs(actual - gn) else "gauss-newton"

    def kkt_error(self, data, d: np.ndarray, mg: np.ndarray, mx: np.ndarray) -> float:  # type: ignore[no-untyped-def]
        """The first-order KKT error of the iterate the subproblem ``data`` was built at, with that
        subproblem's multipliers (valid when it was solved exactly: then their signs are right):
        max(‖∇f + Aᵀλ + Gᵀμ_G + μ_x‖∞, max_r |μ_r| s_r) / (1 + ‖∇f‖∞), s_r the row's slack at the
        iterate (the side its multiplier holds).  The subproblem's stationarity
        P d + ∇f + Aᵀλ + Gᵀμ_G + μ_x = 0 makes the first term ‖P d‖∞ — whatever P approximates:
        the gradient and the constraints' Jacobian are the iterate's own, so a small value is a
        KKT point of the stage problem, not a short step."""
        P, q, _, _, h_l, h_u, x_l, x_u = data
        stat = float(np.abs(matvec(P, d)).max()) if d.size else 0.0
        return max(stat, _complementarity(mg, mx, h_l, h_u, x_l, x_u)) / (1.0 + float(np.abs(q).max()))

    def with_hessian(self, rows, Bl: np.ndarray):  # type: ignore[no-untyped-def]
        """The subproblem: :meth:`qp_data`'s rows and gradient (built without P) with P from
        the per-sample blocks ``Bl`` (N, 3n, 3n)."""
        return (self.B_pattern.csc(Bl), *rows[1:])

    def kkt_error_held(self, rows, mg: np.ndarray, mx: np.ndarray) -> float:  # type: ignore[no-untyped-def]
        """The first-order KKT error of :meth:`kkt_error` at the iterate ``rows`` was built at
        (:meth:`qp_data` without P: the gradient q, the rows G and the slacks), with the multipliers
        μ_G, μ_x of the last subproblem (solved exactly: their signs right) and the equalities'
        λ the least-squares one, min ‖q + Gᵀμ_G + μ_x + Aᵀλ‖₂ (A Aᵀ factorised once a stage: the
        equalities are linear and independent).  Any multipliers of the right signs make a valid
        certificate; near the solution the last subproblem's are within O(‖d‖²) of the new one's."""
        _, q, _, G, h_l, h_u, x_l, x_u = rows
        if mg.size != G.shape[0]:
            return np.inf
        r = q + rmatvec(G, mg) + mx
        if self._AAt_lu is None:  # (A Aᵀ's LU: the structure's, BandedStage.kept)
            self._AAt_lu = self.stage.kept("sqp_AAt_lu", lambda: sparse_lu((self.Aeq @ self.Aeq.T).tocsc()))
            if self._AAt_lu is None:
                return np.inf
        lam = self._AAt_lu.solve(-matvec(self.Aeq, r))
        stat = float(np.abs(r + rmatvec(self.Aeq, lam)).max()) if r.size else 0.0
        return max(stat, _complementarity(mg, mx, h_l, h_u, x_l, x_u)) / (1.0 + float(np.abs(q).max()))

    # --- the iteration ----------------------------------------------------------------------
    def solve(self, W0: np.ndarray, TH0: np.ndarray, DTH0: np.ndarray, tol: float = STEP_TOL,
              max_iterations: int = 60, acceptable: tuple[int, float] | None = None,
              kkt_tol: float = KKT_TOL, trial_derivatives: bool = True, secant_from_start: bool = False,
              on_iteration=None) -> tuple[BandedState, list[float], bool, str]:
        """``on_iteration(s, k, nu) -> bool`` (None: not called): after each iteration's accepted step, with
        the new iterate ``s``, the iterations so far ``k`` and the merit's penalty ν [J/unit violation]; True
        ends the solve there, (s, history, False, "stopped by on_iteration") — a caller's test inside one
        run (the second-order restart's front jump, :func:`kamambare.optimise.second_order.restart`), the
        SQP's path untouched until it stops.  ``kkt_tol``: the first-order KKT test (:meth:`kkt_error`; off with tol = 0, the step rules' "off",
        or kkt_tol = 0).  ``acceptable = (K, ε)``: also stop, feasible, when the loss f fell by less than K ε f over
        the last K iterations (IPOPT's "acceptable" point; used by the drive model's solves, whose
        band makes the last digits crawl).  None (the default): the step rules only.
        ``trial_derivatives``: the line search's first trial (α = 1) is evaluated with the load's
        derivatives, kept for the next iteration where it is accepted (the default); False: only where
        the last iteration's full step was accepted (not at the first), else without them, the accepted
        point's computed at the next iteration (:meth:`local_jacobian`) — the same iterates where the
        full step is rejected, one load evaluation's derivatives fewer per such iteration (opt-in: the
        drive's 2N plan, whose full steps are rejected, kamambare.gait.drive_solve.prolonged_start).
        ``secant_from_start``: for a load without second derivatives (a closed chain), the structured
        secant model (:meth:`choose_model`) from the first iteration instead of from the first step
        ≤ 1e-3 A (the default, False: Gauss–Newton until then).  Opt-in, for the drive's solves
        (:data:`kamambare.gait.drive_solve.SECANT_FROM_START`, whose text has the measurements): a
        Hessian choice; the KKT points and the stop tests are the same, so under the step rules it
        reaches the same point (tests/optimise/test_sqp_model.py: stage I at N = 100, 2.6e-16 relative),
        but under ``acceptable`` the stop is where the iterates crawl, and that point moves with them
        (stage I's 2N plan under the drive: 9.49958 → 9.48179 J)."""
        N, n = self.N, self.n
        self._ldl_free_ok = large_n_rules_apply(N, self.load, acceptable)
        self._refine_backward = self._ldl_free_ok
        self._far_small = (SMALL_N_FAR and not _EXACT_STEPS.get() and not self._ldl_free_ok
                           and far_rules_apply(self.load, acceptable))
        self._far_piqp_ok = FAR_STEP > 0 and (self._ldl_free_ok or self._far_small)
        self._bound_kkt_tol = KKT_ROW_TOL  # (_kkt_point's tolerance on unheld θ bounds; BOUND_KKT_TOL after a stall's sign, below)
        s = self.evaluate(W0, TH0, DTH0, derivatives=True)
        history: list[float] = []
        losses: list[float] = []
        nu = 10.0
        mg = None
        secant = getattr(self.load, "weighted_hessian", None) is None
        S2 = np.zeros((N, 3 * n, 3 * n)) if secant else None
        if secant and secant_from_start:
            self._near = True
        last = None  # (z_loc (N, 3n), Jl, i) of the last iterate
        held = None  # (μ_G, μ_x) of the last subproblem when it was solved exactly
        full_accepted = False  # whether the last iteration took its full step (α = 1)
        for _it in range(max_iterations):
            Jl = self.local_jacobian(s)
            Jd = self.dependent_jacobian(s)
            rows = self.with_dependent_gradient(self.qp_data(s, Jl, None), s, Jd)  # (P = None: set below)
            if HELD_KKT_TEST and held is not None and not secant and tol > 0 and kkt_tol > 0 and s.viol_max <= FEAS_TOL:
                # the new iterate tested with the last subproblem's multipliers, before its own
                # curvature and subproblem (SNOPT's test after the line search): passed, it ends the
                # SQP one subproblem earlier at the same point.  Only with the load's Hessians (the
                # steps converge superlinearly, the multipliers with them): under the secant /
                # Gauss–Newton model of a closed chain (linear convergence) it stopped stage I of
                # the default cycle 2 iterations earlier, its electrical energy 1.3e-7 off
                err = self.kkt_error_held(rows, *held)
                if err <= kkt_tol:
                    return s, history, True, (f"converged (first-order KKT error {err:.1e} ≤ {kkt_tol:.0e}, "
                                              "the last subproblem's multipliers)")
            weights = 2.0 * self._wt(s.i) if mg is None else self.weights_from(s, mg)
            # the objective's residuals: every motor's current (independent, then dependent)
            Jr = Jl if Jd is None else np.concatenate([Jl, Jd], axis=1)
            ir = s.i if Jd is None else np.concatenate([s.i, s.idep], axis=1)
            wr = weights if Jd is None else np.concatenate([weights, 2.0 * self._wt(s.idep)], axis=1)
            zl = np.concatenate([s.W[:, :, None], s.TH[:, :, None], s.DTH[:, :, None]], axis=2).reshape(N, 3 * n)
            if secant:
                known = self.drive_curvature(s, wr)  # (None: the secant alone)
                if last is not None:
                    S2 = _secant_update_blocks(S2, zl - last[0], Jr, last[1], wr, self._wt(ir - last[2]), known)
                last = (zl, Jr, ir)
                curv = S2 if (self._near and self.model == "secant") else np.zeros_like(S2)
                if known is not None:
                    curv = curv + known
            else:  # (the dependent rows' own curvature is left out here: Gauss–Newton in them)
                curv = self.curvature(s, weights)
            Bl = 2.0 * (Jr.transpose(0, 2, 1) @ self._wt(Jr)) + curv
            if self.paths and mg is not None:  # Σ μ ∇²g of the path constraints, in the θ entries
                th_loc = 3 * np.arange(n) + 1
                Bl[np.ix_(np.arange(N), th_loc, th_loc)] += self.paths.curvature(
                    s.TH, mg[2 * n * N + self._n_cap:])
            data = self.with_hessian(rows, Bl)
            pd = self.reduced_pd(data[0])

            def convexified(data=data, Bl=Bl):  # type: ignore[no-untyped-def]
                Bc = _sym_blocks_psd(Bl, none_if_psd=True)  # each sample's block made PSD
                if Bc is None:
                    return self.augmented(data, 0.0)
                Pc = self.B_pattern.csc(Bc)
                return self.augmented((Pc, *data[1:]), 0.0)

            if not pd:  # not convex on the null space either: every block flipped, for the KKT solves too
                self._rho_last = 0.0
                Bl = _sym_blocks_psd(Bl)
                data = self.with_hessian(rows, Bl)

            def data_c(data=data):  # type: ignore[no-untyped-def]  # (only when PIQP is needed)
                return self.augmented(data, 0.0)  # the true P, in the augmented pattern (PIQP's update)

            fallback = None  # the form PIQP is given where it fails on data_c
            piqp_same, fallback_same = True, True  # (whether those forms have data's solution: FAR_STEP)
            if pd and self._rho_last <= AUGMENT_MAX:
                if self._rho_used > 0.0:
                    def fallback(data=data, rho=self._rho_used):  # type: ignore[no-untyped-def]
                        return self.augmented(data, rho)  # the same QP, its P positive definite
            elif pd and TRUE_P_ABOVE_MAX:  # (ρ too large for PIQP: the true P itself, indefinite)
                fallback, fallback_same = convexified, False
            elif pd:  # (the convexified QP: before this round, tested against)
                data_c, piqp_same = convexified, False
            d, mg_new, mx, status, exact = self.subproblem(data, data_c, fallback, piqp_same, fallback_same)
            elastic_step = None
            if status != "SOLVED":  # (infeasible: the ℓ1-elastic subproblem, kamambare.optimise.elastic)
                elastic_step = self.elastic(status, nu, data, data_c, fallback)
                if elastic_step is None or elastic_step.stalled:
                    self.binding = self.diagnose(data)
                    return s, history, False, f"QP subproblem {status} (binding: {self.binding})" + (
                        "" if elastic_step is None else "; elastic mode: the violation cannot be reduced (locally infeasible)")
                d, mg_new, mx, exact = elastic_step.d, elastic_step.mg, elastic_step.mx, False
                nu = max(nu, elastic_step.nu)
            mg = mg_new
            held = (mg, mx) if exact else None
            nu = max(nu, 2.0 * max(float(np.abs(mg).max()) if mg.size else 0.0, float(np.abs(mx).max())) + 1.0)
            dW, dTH, dDTH = self.split(d)
            dz = d.reshape(N, 3 * n, 1)  # (per sample [w, θ, θ̇] by joint: z's own layout, z_of)
            di = (Jr @ dz)[:, :, 0]
            gd = float(2.0 * self._wt(ir * di).sum())
            # (the merit's model: the subproblem's step removes the linearised violation; an elastic one
            # by its predicted decrease v − m(d) only)
            dphi = gd - nu * (s.viol if elastic_step is None else elastic_step.reduction)
            phi0 = s.f + nu * s.viol
            step = max(float(np.abs(di).max()), float(np.abs(dTH).max()))
            history.append(step)
            progress.solver_step(self.p.name, "coupled-sqp", len(history), step)
            if step <= 1e-3:
                self._near = True
            if step <= tol and s.viol_max <= FEAS_TOL:
                return s, history, True, "converged"
            if exact and tol > 0 and s.viol_max <= FEAS_TOL:
                err = self.kkt_error(data, d, mg, mx)
                if err <= kkt_tol:
                    return s, history, True, f"converged (first-order KKT error {err:.1e} ≤ {kkt_tol:.0e})"
            if step <= FLAT_STEP_FACTOR * tol and abs(gd) <= 1e-14 * (1 + s.f) and s.viol_max <= FEAS_TOL:
                return s, history, True, "converged (step at the QP's round-off, no predicted decrease)"
            losses.append(s.f)
            if acceptable is not None and len(losses) > acceptable[0] and s.viol_max <= FEAS_TOL \
                    and losses[-1 - acceptable[0]] - s.f <= acceptable[0] * acceptable[1] * s.f:
                return s, history, True, (f"converged (acceptable: the loss fell by less than {acceptable[1]:.0e} "
                                          f"relative per iteration over the last {acceptable[0]} iterations)")
            alpha = 1.0
            for k_ls in range(30):
                trial = trial_point(self.evaluate, s.W + alpha * dW, s.TH + alpha * dTH, s.DTH + alpha * dDTH,
                                    derivatives=(k_ls == 0 and (trial_derivatives or full_accepted)))
                if k_ls == 0:  # (the full step of an exact subproblem raised the θ bounds' ℓ1 violation;
                    # asked only where the switch below can act: under the large-N rules)
                    theta_grew = exact and self._ldl_free_ok and trial is not None and \
                        self.theta_violation_sum(trial.TH) > self.theta_violation_sum(s.TH)
                if trial is not None and trial.f + nu * trial.viol <= phi0 + 1e-4 * alpha * min(dphi, 0.0):
                    break
                if trial is not None and s.viol_max <= FEAS_TOL and abs(gd) <= 1e-13 * (1 + s.f):
                    # the full step rejected where the predicted decrease is at round-off: the
                    # Armijo test asks for less than 1e-17 (1 + f), below φ's own round-off, so no
                    # α decides it — the verdict the 30 halvings reached, without their 29 load
                    # evaluations (9 s of 32 on stage I at N = 10⁴, every one rejected)
                    return s, history, True, "converged (no further decrease along the step)"
                alpha *= 0.5
            else:
                if s.viol_max <= FEAS_TOL and abs(gd) <= 1e-13 * (1 + s.f):
                    return s, history, True, "converged (no further decrease along the step)"
                return s, history, False, "line search failed"
            full_accepted = alpha == 1.0
            if not full_accepted and theta_grew and self._ldl_free_ok and self._bound_kkt_tol > BOUND_KKT_TOL:
                self._bound_kkt_tol = BOUND_KKT_TOL  # (for the rest of the solve: unheld θ bounds met to round-off)
                self.bound_tol_switches += 1
            if full_accepted and exact and HELD_ROW_RETRY_TOL > 0 and trial.theta_viol_max > FEAS_TOL:
                self._retry_held_rows()  # (θ is linear: an exact step meets every θ bound; this one missed one)
            if secant and self._near:
                self.model = self.choose_model(s, trial, mg, Jr, ir, dz[:, :, 0], di, alpha, S2, known=known)
                self.models.append(self.model)
            s = trial
            if on_iteration is not None and on_iteration(s, len(history), nu):
                return s, history, False, "stopped by on_iteration"
        return s, history, False, "max_iterations"


def _piqp_settings(solver) -> None:  # type: ignore[no-untyped-def]
    """The SQP's settings of a PIQP solver (PIQP_EPS, no relative tolerance, PIQP_MAX_ITER iterations — each
    solve sets its own limit, :meth:`BandedSQP._piqp_status` —, quiet)."""
    st = solver.settings
    st.eps_abs, st.eps_rel, st.max_iter, st.verbose = PIQP_EPS, 0.0, PIQP_MAX_ITER, False


def piqp_active_set(res, data):  # type: ignore[no-untyped-def]
    """The active set (signed, for G's rows then the variable bounds) read from PIQP's interior
    point ``res`` of the QP ``data``: a bound is active where its multiplier exceeds its slack
    (z > s, the indicator of El-Bakry, Tapia and Zhang: at an interior point z s ≈ μ, so z/s → ∞
    on the active rows and → 0 on the inactive ones).  Fixed thresholds on either alone
    (slack ≤ 1e-8, or multiplier > 1e-7 relative) called active, at N = 1000, rows of slack
    1e-9–1e-8 that the QP's solution leaves free (the window's arcs end in a zig-zag of held and
    free samples): 14–23 repairs from that guess against 0–3 from this one."""
    _, _, _, G, h_l, h_u, x_l, x_u = data
    gv = matvec(G, res.x)
    up = (res.z_u > h_u - gv) & (h_u < INF / 2)
    lo = (res.z_l > gv - h_l) & (h_l > -INF / 2) & ~up
    xu = (res.z_bu > x_u - res.x) & (x_u < INF / 2)
    xl = (res.z_bl > res.x - x_l) & (x_l > -INF / 2) & ~xu
    return up.astype(np.int8) - lo.astype(np.int8), xu.astype(np.int8) - xl.astype(np.int8)


def _active_key(active: tuple[np.ndarray, np.ndarray]) -> bytes:
    """An active set (G's rows held, θ bounds held: two boolean masks) as a key, to see a return."""
    return active[0].tobytes() + active[1].tobytes()


def _complementarity(mg: np.ndarray, mx: np.ndarray, h_l: np.ndarray, h_u: np.ndarray, x_l: np.ndarray,
                     x_u: np.ndarray) -> float:
    """max_r |μ_r| s_r over the rows with a multiplier (G's, then the variable bounds), s_r the
    row's slack at the iterate on the side its multiplier's sign holds (0 without any)."""
    comp = 0.0
    for mu, lo, hi in ((mg, h_l, h_u), (mx, x_l, x_u)):
        at = np.flatnonzero(mu)  # (the held rows only: the products and largest of the same numbers)
        if at.size:
            m = mu[at]
            comp = max(comp, float(np.abs(m * np.where(m > 0, hi[at], -lo[at])).max()))
    return comp


#: A sample's block of the structured secant update (:func:`_secant_update_blocks`) is updated only
#: where yᵀs > SECANT_MIN_COS |y| |s| (else kept): the update divides by yᵀs and (yᵀs)², so a pair
#: (s, y) near orthogonal makes the block's norm grow like |y| / (|s| cos∠(s, y)).  Main's threshold
#: (1e-14, kept: raising it moves the support stages' iterates and figures).  Measured on stage I of
#: the packaged default (its N = 200 plan warm-started from its N/2 plan, the secant from the start):
#: the 6th update at sample 6 had cos = 4.2e-5 (the others 1e-3 … 1e-1) and took that block from
#: 6.6e4 to 3.8e9 (eigenvalues −7.8 … 5.5e9), the QP's P with it; PIQP then reached its 200
#: iterations at 1e-12 and at 1e-10 (it solves that QP at 1e-8 in 19), the augmented fallback did
#: not converge either, and the SQP stopped "QP subproblem PIQP_MAX_ITER_REACHED" (the planner's cold
#: path after it).  With 1e-4 (or 1e-3) the warm solve reaches a first-order KKT point (error
#: 5.8e-7 after 38 iterations; 9.9e-7 after 47), 9.521138 J, whose smoothing error 0.517 % exceeds
#: the default's 0.5 % at its smallest ω, so the cold path runs all the same and finds 9.4704 J (a
#: lower optimum; :mod:`kamambare.gait.drive_solve`): no gain in time, and the figures of the whole
#: chain move (its N/2 plans too: its N plan 9.470357 → 9.470336 J at 1e-3, → 9.473871 J at 1e-4),
#: hence not the default.
SECANT_MIN_COS = 1e-14


def _secant_update_blocks(S: np.ndarray, step: np.ndarray, Jl: np.ndarray, Jl_last: np.ndarray, w: np.ndarray,
                          di: np.ndarray, known: np.ndarray | None = None) -> np.ndarray:
    """The structured secant update of :func:`kamambare.optimise.coupled._secant_update`, applied
    to each sample's block (the curvature Σ_a w_a ∇²i_a separates by sample).  step, S: per
    sample (N, 3n) and (N, 3n, 3n); Jl (N, n, 3n); w, di (N, n).  ``known`` (N, 3n, 3n): a part of
    that curvature computed exactly at the new point (:meth:`BandedSQP.drive_curvature`); S then
    learns the rest, its secant condition S s = y# − known s (Dennis, Martínez and Tapia's structured
    update with a known part)."""
    ys_ = np.einsum("jai,ja->ji", Jl - Jl_last, w)
    y = ys_ + 2.0 * np.einsum("jai,ja->ji", Jl_last, di)  # (the whole Hessian's: the known part in it)
    if known is not None:
        ys_ = ys_ - np.einsum("jik,jk->ji", known, step)
    ys = (y * step).sum(axis=1)
    ok = ys > SECANT_MIN_COS * np.linalg.norm(y, axis=1) * np.linalg.norm(step, axis=1)
    ok &= np.linalg.norm(step, axis=1) > 0
    if not ok.any():
        return S
    Ss = np.einsum("jik,jk->ji", S, step)
    sSs = (step * Ss).sum(axis=1)
    sys_ = np.abs((step * ys_).sum(axis=1))
    tau = np.where(sSs != 0.0, np.minimum(1.0, sys_ / np.where(sSs != 0.0, np.abs(sSs), 1.0)), 1.0)
    r = ys_ - tau[:, None] * Ss
    ysafe = np.where(ok, ys, 1.0)
    upd = tau[:, None, None] * S + (np.einsum("ji,jk->jik", r, y) + np.einsum("ji,jk->jik", y, r)) / ysafe[:, None, None] \
        - ((r * step).sum(axis=1) / ysafe ** 2)[:, None, None] * np.einsum("ji,jk->jik", y, y)
    return np.where(ok[:, None, None], upd, S)


def continuation_applies(problem: StageProblem, load, acceptable) -> bool:  # type: ignore[no-untyped-def]
    """Whether a cold start of this stage's banded SQP is replaced by the grid continuation
    (:mod:`kamambare.optimise.continuation`): where its CONTINUATION is on and the SQP's large-N
    rules apply (:func:`large_n_rules_apply`).  (Here, not there: continuation imports nothing of
    this module, which calls it.)"""
    from . import continuation as cont

    return cont.CONTINUATION and large_n_rules_apply(problem.N, load, acceptable)


def solve_coupled_banded(problem: StageProblem, load: StageLoad, W0: np.ndarray | None = None,
                         tol: float = STEP_TOL, max_iterations: int = 60,
                         stage: BandedStage | None = None,
                         acceptable: tuple[int, float] | None = None, trial_derivatives: bool = True,
                         secant_from_start: bool = False, held_row_tol: float | None = None,
                         continuation: bool | None = None, rung_hint: float | None = None,
                         first_active=None) -> StageSolution:
    """The coupled optimum of a stage by the banded SQP (from W0, default the T = 0 QPs);
    ``acceptable``, ``trial_derivatives``, ``secant_from_start``: see :meth:`BandedSQP.solve`;
    ``held_row_tol``: :attr:`BandedSQP.held_row_tol` [A, V, rad] (None: :data:`HELD_ROW_TOL`).
    ``continuation``: whether the start is a cold one (None: where W0 is None; True: W0 is the
    T = 0 QPs' solution, a caller's cold start), which at large N is replaced by the stage's
    solution on a coarser grid (:mod:`kamambare.optimise.continuation`; the cold start where that
    does not converge).  ``rung_hint``: :attr:`BandedSQP.rung_hint` (the continuation's: its coarse
    solve's last rung of the definiteness test, ``fixed_point_info["rung"]``).  ``first_active``:
    :attr:`BandedSQP.first_active` (the continuation's hook); the last subproblem's active set is
    returned in ``fixed_point_info["active_set"]`` (G's rows, the variable bounds: signed int8 masks as
    bytes; None where the last step was not an exact KKT solve)."""
    t0 = time.perf_counter()
    if stage is None:
        stage = build_banded_stage(problem)
    from . import continuation as cont

    cold = W0 is None if continuation is None else bool(continuation)  # (from the T = 0 QPs)
    if cold and continuation_applies(problem, load, acceptable):
        opts = {"tol": tol, "max_iterations": max_iterations, "acceptable": acceptable,
                "trial_derivatives": trial_derivatives, "secant_from_start": secant_from_start, "held_row_tol": held_row_tol}
        fine, info = cont.solve_continued(problem, load, stage, solve_coupled_banded, **opts)
        if fine is not None:
            fine.t_proc_s = time.perf_counter() - t0
            return fine
        if info is not None:  # (tried: the cold start after it, said so below)
            reason = (info.get("notes") or info["coarse_notes"] or ["?"])[-1]
            where = "from its prolonged start" if info["coarse_converged"] else f"at N = {info['N_coarse']}"
            cont_note = f"grid continuation from N = {info['N_coarse']} did not converge {where} ({reason}): from the cold start"
        else:
            cont_note = None
    else:
        cont_note = None
    N, n = problem.N, len(problem.joints)
    if W0 is None:
        W0 = np.column_stack([s.w for s in stage.solve_all(np.zeros((N, n)))])
    W0 = np.asarray(W0, float)
    th, dth, _ = stage.trajectory(W0)
    sqp = BandedSQP(problem, load, stage)
    if held_row_tol is not None:
        sqp.held_row_tol = float(held_row_tol)
    sqp.rung_hint = rung_hint
    sqp.first_active = first_active
    sqp.expect_far = cold  # (SMALL_N_FAR: a cold start's first step is far — the swing's 0.69)
    state, history, converged, reason = sqp.solve(W0, th[1:], dth[1:], tol=tol, max_iterations=max_iterations,
                                                  acceptable=acceptable, trial_derivatives=trial_derivatives,
                                                  secant_from_start=secant_from_start)
    if not converged and sqp.binding is None and sqp.elastic_entry is not None:
        # (the elastic mode did not lead to a solution: the first infeasible subproblem's binding limit,
        # as without the mode — the t_f rule lengthens t_f on it; diagnosed before the solvers are released)
        sqp.binding = sqp.diagnose(sqp.elastic_entry)
    sqp.release()
    sol = assemble_solution(problem, stage, state.W, load, iterations=len(history),
                            residual_history=history, converged=converged, method="coupled-sqp")
    sol.coupled_energy = sol.energy
    sol.notes.append(f"coupled SQP: {reason}")
    sol.fixed_point_info["coupled_binding"] = sqp.binding
    sol.fixed_point_info["sqp_stats"] = sqp.stats()
    sol.fixed_point_info["rung"] = sqp._rho_last
    sol.fixed_point_info["piqp_reused"] = sqp.piqp_reused  # (not in sqp_stats: a warm and a cold solve's are equal)
    sol.fixed_point_info["active_set"] = (None if sqp._last_active is None else  # (bytes: the info dict compares by ==)
                                          tuple(np.asarray(a, np.int8).tobytes() for a in sqp._last_active))
    if sqp.elastic_steps:
        sol.notes.append(f"elastic mode: {sqp.elastic_steps} infeasible subproblem(s) solved ℓ1-elastic "
                         f"({sqp.elastic_counters.get('raises', 0)} raise(s) of the merit's ν)")
    if cont_note is not None:
        sol.notes.append(cont_note)
    sol.t_proc_s = time.perf_counter() - t0
    return sol
