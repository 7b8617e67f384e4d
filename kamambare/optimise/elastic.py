"""The elastic mode of the banded SQP's subproblem (Fletcher's Sℓ1QP; SNOPT's elastic mode).

A linearisation's subproblem can be infeasible although the stage problem is not: far from a
solution the linearised rows (the gripper's clearance beside the position window, say) need not
meet.  The SQP then solves, instead of giving up, the ℓ1-elastic subproblem

    min_(d, s)  ½ dᵀ P d + qᵀ d + ν Σ_k s_k
    s.t.  A d = b  (the ZOH, terminal and via-point equalities: linear, met by every iterate),
          θ̌ − θ ≤ dθ ≤ θ̂ − θ  (the window: linear, kept hard, as SNOPT keeps its linear rows),
          h_l,r − s_k(r) ≤ G_r d ≤ h_u,r + s_k(r),   s ≥ 0,

every row r of G (current, voltage, the cap's sign patterns, the path rows) with a slack
s_k(r) ≥ 0 [its unit]: one a row, but one a sample for the cap's 2ⁿ sign patterns (the sample's
Σ_b |i_b| − cap is the largest of its patterns' excesses, and one slack a sample makes ν Σ s the
merit's own measure, not 2ⁿ times it).  ν is the ℓ1 merit's (f + ν · violation), so at the
elastic solution Σ s is the linearised violation and the objective the merit's model: the step
is a descent direction of the merit (its derivative along d is at most ∇fᵀd − ν (v − m(d)), v
the iterate's violation, m(d) the linearised one at d) and the line search goes on as before.

Where slacks remain (always, the first time: the subproblem was infeasible), ν is steered as by
Byrd, Nocedal and Waltz (2008, *Steering exact penalty methods*): the linearisation's least
violation m∞ is estimated by the elastic step at ν∞ = ν · 10^ELASTIC_RAISES (the feasibility
step), and ν is raised tenfold until its step predicts a fair share of the decrease the feasibility
step achieves — v − m(d) ≥ ε₁ (v − m∞) and the merit's model decrease
−(½ dᵀPd + qᵀd) + ν (v − m(d)) ≥ ε₂ ν (v − m∞) (:data:`ELASTIC_EPS1`, :data:`ELASTIC_EPS2`) —, the
feasibility step itself where no lower ν does.  The ν chosen is the merit's from then on.  Where
even the feasibility step reduces the violation by nothing (:data:`ELASTIC_STALL`) the iterate is
a stationary point of the violation: locally infeasible, the solve ends there as an infeasible
subproblem did before.

The slacks are per-sample variables (each belongs to its row's sample): the elastic QP has
O(N) more columns and rows, each coupled to one sample's block only, so its KKT stays sparse and
linear in N (no dense N × N; PIQP orders it).  It is solved by PIQP only (not made exact by
the KKT repairs: the mode is entered where the subproblem is infeasible, far from a solution,
where the SQP's later subproblems are feasible again and solved exactly as before).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .banded import INF
from .sparse_lu import matvec, writeable_indices

#: The elastic mode on (False: an infeasible subproblem ends the solve, as before).
ELASTIC = True
#: ν is raised by this factor ...
ELASTIC_RAISE = 10.0
#: ... at most this many times (ν∞ = ν · ELASTIC_RAISE^ELASTIC_RAISES: the feasibility step's)
ELASTIC_RAISES = 4
#: The steering's shares: a ν is kept where its step predicts at least ELASTIC_EPS1 of the feasibility
#: step's decrease of the violation and a decrease of the merit's model of at least ELASTIC_EPS2 ν times it.
ELASTIC_EPS1 = 0.1
ELASTIC_EPS2 = 0.05
#: The feasibility step predicts a decrease of the violation of at most this × (1 + v): locally
#: infeasible (a stationary point of the violation), the solve ends.
ELASTIC_STALL = 1e-10


@dataclass
class ElasticStep:
    """The elastic subproblem's solution: the step d (3nN,), G's multipliers μ_G (one a row of G,
    PIQP's sign: μ > 0 on an upper bound), the variable bounds' μ_x (3nN,), the penalty ν it was
    solved with, the linearised violation at the iterate v and at d, m(d) (the merit's ℓ1
    measure, each row in its unit), the slacks' sum, whether it is stalled (the feasibility step's
    v − m(d) ≤ ELASTIC_STALL (1 + v): locally infeasible) and ½ dᵀPd + qᵀd."""

    d: np.ndarray
    mg: np.ndarray
    mx: np.ndarray
    nu: float
    v0: float
    v_d: float
    slack: float
    stalled: bool
    model: float = 0.0  # ½ dᵀPd + qᵀd: the loss's model change

    def merit_decrease(self) -> float:
        """q_ν(0) − q_ν(d): the decrease of the merit's model −(½ dᵀPd + qᵀd) + ν (v − m(d))."""
        return -self.model + self.nu * self.reduction

    @property
    def reduction(self) -> float:
        """v − m(d): the violation's decrease the linearisation predicts for the full step."""
        return self.v0 - self.v_d


def slack_of_rows(h_l: np.ndarray, h_u: np.ndarray, N: int, n: int, n_cap: int,
                  path_samples: np.ndarray) -> tuple[np.ndarray, int]:
    """(slack index of each row of G (−1: a row with no finite bound), number of slacks).

    G's rows: current (a, j) at a·N + j, voltage at nN + a·N + j, the cap's pattern k at 2nN + k·N + j
    (one slack a sample j for all its patterns), then the path rows (``path_samples``: their 0-based
    samples).  The slacks are numbered sample-major (sample, then G's row order): per-sample variables."""
    m = h_l.size
    nN = n * N
    r = np.arange(m)
    sample = np.empty(m, dtype=np.int64)
    sample[:2 * nN] = r[:2 * nN] % N
    sample[2 * nN:2 * nN + n_cap] = (r[2 * nN:2 * nN + n_cap] - 2 * nN) % N
    sample[2 * nN + n_cap:] = path_samples
    bounded = (h_l > -INF / 2) | (h_u < INF / 2)
    # a key per slack: the row itself, or (cap rows) the sample's shared one
    key = r.copy()
    cap = (r >= 2 * nN) & (r < 2 * nN + n_cap)
    key[cap] = m + sample[cap]
    rows = np.flatnonzero(bounded)
    # sample-major: order the slacks by (sample, key)
    order = np.lexsort((key[rows], sample[rows]))
    keys_sorted = key[rows][order]
    first = np.concatenate([[True], keys_sorted[1:] != keys_sorted[:-1]])
    ids_sorted = np.cumsum(first) - 1
    out = np.full(m, -1, dtype=np.int64)
    out[rows[order]] = ids_sorted
    return out, int(ids_sorted[-1] + 1) if rows.size else 0


def linearised_violation(data, d: np.ndarray, N: int, n: int, n_cap: int) -> float:  # type: ignore[no-untyped-def]
    """The merit's ℓ1 violation of the linearised rows at the step d: Σ over G's rows of their excess
    max(G_r d − h_u, h_l − G_r d, 0) (the cap: per sample, the largest of its patterns' excesses, as
    Σ_b |i_b| − cap), plus the variable bounds' (the window's).  At d = 0 the iterate's own violation
    (the SQP's ``viol``), each row in its unit."""
    G, h_l, h_u, x_l, x_u = data[3:]
    gv = matvec(G, d)
    ex = np.maximum(np.maximum(gv - h_u, h_l - gv), 0.0)
    nN = n * N
    cap = ex[2 * nN:2 * nN + n_cap]
    v = float(ex[:2 * nN].sum()) + float(ex[2 * nN + n_cap:].sum())
    if n_cap:
        v += float(cap.reshape(-1, N).max(axis=0).sum())
    v += float(np.maximum(np.maximum(d - x_u, x_l - d), 0.0).sum())
    return v


def elastic_data(data, Aeq, slack: np.ndarray, n_s: int, nu: float) -> tuple:  # type: ignore[no-untyped-def]
    """The elastic QP of ``data`` = (P, q, b, G, h_l, h_u, x_l, x_u) in PIQP's form over [d; s]:
    (P ⊕ 0, [q; ν 1], [A 0], b, G_e, h_l,e, h_u,e, [x_l; 0], [x_u; ∞]), G_e stacking each row with a
    finite lower bound as G_r d + s_k(r) ≥ h_l,r and each with a finite upper one as G_r d − s_k(r) ≤ h_u,r
    (a two-sided row twice).  Returns (the QP, the rows of G with a lower copy, those with an upper one)."""
    P, q, beq, G, h_l, h_u, x_l, x_u = data
    lo = np.flatnonzero(h_l > -INF / 2)
    up = np.flatnonzero(h_u < INF / 2)
    Gr = G.tocsr()
    S_lo = sp.csr_matrix((np.ones(lo.size), (np.arange(lo.size), slack[lo])), shape=(lo.size, n_s))
    S_up = sp.csr_matrix((-np.ones(up.size), (np.arange(up.size), slack[up])), shape=(up.size, n_s))
    G_e = sp.vstack([sp.hstack([Gr[lo], S_lo]), sp.hstack([Gr[up], S_up])], format="csc")
    h_le = np.concatenate([h_l[lo], np.full(up.size, -INF)])
    h_ue = np.concatenate([np.full(lo.size, INF), h_u[up]])
    P_e = sp.block_diag((P, sp.csc_matrix((n_s, n_s))), format="csc")
    q_e = np.concatenate([q, np.full(n_s, float(nu))])
    A_e = sp.hstack([Aeq, sp.csc_matrix((Aeq.shape[0], n_s))], format="csc")
    x_le = np.concatenate([x_l, np.zeros(n_s)])
    x_ue = np.concatenate([x_u, np.full(n_s, INF)])
    return (P_e, q_e, A_e, beq, G_e, h_le, h_ue, x_le, x_ue), lo, up


def _piqp_solve(solver, eps: float, eps_accept: float, max_iter: int) -> tuple[str, int]:  # type: ignore[no-untyped-def]
    """PIQP's status on the elastic QP (to ``eps``, else again to ``eps_accept``) and its iterations."""
    solver.settings.eps_abs, solver.settings.eps_rel, solver.settings.max_iter = eps, 0.0, max_iter
    status = str(solver.solve()).split(".")[-1]
    its = int(solver.result.info.iter)
    if status != "PIQP_SOLVED" and eps_accept > eps:
        solver.settings.eps_abs = eps_accept
        status = str(solver.solve()).split(".")[-1]
        its += int(solver.result.info.iter)
    return status, its


def solve_elastic(data, Aeq, N: int, n: int, n_cap: int, path_samples: np.ndarray, nu: float,  # type: ignore[no-untyped-def]
                  eps: float = 1e-12, eps_accept: float = 1e-10, max_iter: int = 200,
                  raises: int = ELASTIC_RAISES, counters: dict | None = None) -> ElasticStep | None:
    """The elastic subproblem of ``data`` (the banded SQP's subproblem, in the form PIQP is given)
    from the merit's ν, steered (the module's rule; ``raises`` = 0: at ν only); None where PIQP does
    not solve it (the window and the equalities themselves inconsistent, or PIQP's failure).
    ``counters`` (a dict): "solves", "raises" (the chosen ν's tenfold raises), "piqp_iterations" are added to."""
    import piqp

    nz = data[1].size
    slack, n_s = slack_of_rows(data[4], data[5], N, n, n_cap, path_samples)
    v0 = linearised_violation(data, np.zeros(nz), N, n, n_cap)
    qp, lo, up = elastic_data(data, Aeq, slack, n_s, nu)
    solver = piqp.SparseSolver()
    solver.settings.verbose = False
    solver.setup(*(writeable_indices(a) for a in qp))
    counters = {} if counters is None else counters

    def at(nu_k: float) -> ElasticStep | None:
        if nu_k != nu:
            solver.update(c=np.concatenate([data[1], np.full(n_s, float(nu_k))]))
        status, its = _piqp_solve(solver, eps, eps_accept, max_iter)
        counters["solves"] = counters.get("solves", 0) + 1
        counters["piqp_iterations"] = counters.get("piqp_iterations", 0) + its
        if status != "PIQP_SOLVED":
            return None
        r = solver.result
        d = r.x[:nz].copy()
        mg = np.zeros(data[3].shape[0])
        mg[up] += r.z_u[lo.size:]
        mg[lo] -= r.z_l[:lo.size]
        mx = (r.z_bu - r.z_bl)[:nz].copy()
        v_d = linearised_violation(data, d, N, n, n_cap)
        model = 0.5 * float(d @ matvec(data[0], d)) + float(data[1] @ d)
        return ElasticStep(d, mg, mx, float(nu_k), v0, v_d, float(r.x[nz:].sum()), False, model)

    step = at(nu)
    if step is None or step.v_d <= 0.0 or raises <= 0:
        return step  # (no slack left: the linearisation met; or no steering asked)
    top = at(nu * ELASTIC_RAISE ** raises)  # the feasibility step: the linearisation's least violation
    if top is None:
        return step
    target = top.reduction
    if target <= ELASTIC_STALL * (1.0 + v0):
        top.stalled = True  # (no step reduces the violation: locally infeasible)
        return top

    def fair(st: ElasticStep) -> bool:
        return st.reduction >= ELASTIC_EPS1 * target and st.merit_decrease() >= ELASTIC_EPS2 * st.nu * target

    chosen = top
    for k in range(raises):  # (ν, 10ν, …: the first that is fair, else the feasibility step)
        st = step if k == 0 else at(nu * ELASTIC_RAISE ** k)
        if st is None:
            break
        if fair(st):
            chosen = st
            break
    counters["raises"] = counters.get("raises", 0) + int(round(np.log(chosen.nu / nu) / np.log(ELASTIC_RAISE)))
    return chosen
