"""The safeguarded solver: SQP on the coupled stage problem.

Coupled problem (all the stage's independent joints at once; w_b = U_b/K_m [A]):

    min_W  Σ_b Σ_j i_bj(W)² + Σ_d Σ_j i_dj(W)²     (Joule loss = R_a Δt · this)
    i_b(W) = w_b + (r/K_m) τ_b(θ(W), θ̇(W), θ̈(W))       (the whole trajectory)
    i_d: a closed chain's dependent motors (:class:`kamambare.mechanics.loads.DependentSeries`,
         :func:`kamambare.mechanics.loads.dependent_currents`): every motor of the stage counts
    s.t.   per joint: terminal / via-point equalities and the position window (linear in w_b),
           |i_bj(W)| ≤ I_max,b,   |R_a i_bj + K_b θ̇_m,bj| ≤ V_max            (nonlinear),
           optionally Σ_b |i_bj| ≤ cap at every sample (auxiliary s_bj ≥ |i_bj|, Σ_b s_bj ≤ cap).

Each SQP step is one QP over all joints (solved exactly by active-set steps from the
previous step's active set, ProxSuite when those fail): the currents linearised with
the load's exact first derivatives (∂i/∂W = I + (r/K_m) ∂τ/∂W, time-local through
the motor maps), and the Hessian of the Lagrangian
2 Jᵢᵀ Jᵢ + (r/K_m) Σ_bj λ_bj ∇²τ_bj, λ = 2i + the current rows' multipliers
(second derivatives of τ by forward differences of the exact first ones, in θ and θ̇ only: τ is linear in θ̈),
regularised to be positive definite.  A backtracking line search on the ℓ1
merit f + ν·violation makes it globally safeguarded.  Every iterate satisfies
the linear constraints exactly.  Unlike the thesis's fixed point (an
equilibrium of per-joint problems), this is a KKT point of the coupled problem.

The planner's choice between this and the thesis's loop is :mod:`kamambare.optimise.method`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .. import progress
from ..mechanics.loads import StageLoad, dependent_currents
from .path_constraint import PathRows
from .qp import JointQPMatrices, StageProblem, build_stage_qps, enforce_equalities
from .solution import (
    StageSolution,
    assemble_solution,
    evaluate_load,
    trajectory_from_w,
    trial_point,
)
from .threads import single_thread_blas

#: Up to this many variables (n·N) a stage the banded SQP does not solve is tried by the dense SQP.
DENSE_FALLBACK_MAX = 1200

# The stopping rules are shared with the banded SQP (defined there, the default path).
from .banded_sqp import FEAS_TOL, FLAT_STEP_FACTOR, STEP_TOL, largest_row_violation  # noqa: E402

#: The "range" [m] of a path-constraint row for the row screening (rows within 0.2 × this of their bound
#: enter the QP): the clearance's scale.
PATH_RANGE = 0.1

#: ProxSuite's iteration bounds for the dense subproblems: outer (augmented-Lagrangian) iterations,
#: and semi-smooth Newton steps within each.  Its defaults (10 000 × 1 500) do not bound a solve in
#: practice: on an ill-conditioned subproblem (nN = 200, cond(B) ≈ 3e12, met in the turn-90 example's
#: goal expansion) 2 000 × 1 500 ran for more than 10 min without converging.  The subproblems the test
#: suite solves take ≤ 25 outer and ≤ 3 652 Newton steps in all; a subproblem at the bound is reported
#: unsolved and ends the SQP (not converged), as any other failed subproblem does.
QP_MAX_ITER = 100
QP_MAX_ITER_IN = 500

#: ProxSuite's Ruiz equilibration for the SQP subproblems: off, the rows are already O(1)
#: (A, V, rad) and it measured about 25 % faster without.
PRECOND = False


def dense_qp(n: int, n_eq: int, n_in: int):  # type: ignore[no-untyped-def]
    """A ProxSuite dense QP for an SQP subproblem: ε_abs = 1e-11 (absolute only), started from the
    equality-constrained point, its iterations bounded by :data:`QP_MAX_ITER` × :data:`QP_MAX_ITER_IN`."""
    from proxsuite import proxqp

    qp = proxqp.dense.QP(n, n_eq, n_in)
    qp.settings.eps_abs = 1e-11
    qp.settings.eps_rel = 0.0
    qp.settings.max_iter = QP_MAX_ITER
    qp.settings.max_iter_in = QP_MAX_ITER_IN
    qp.settings.initial_guess = proxqp.InitialGuess.EQUALITY_CONSTRAINED_INITIAL_GUESS
    return qp


@dataclass
class CoupledState:
    """Everything evaluated at one iterate W (N, n)."""

    W: np.ndarray
    th: np.ndarray
    dth: np.ndarray
    ddth: np.ndarray
    tau: np.ndarray
    i: np.ndarray  # (N, n)
    V: np.ndarray  # (N, n)
    f: float  # Σ i²
    viol: float  # ℓ1 violation of the nonlinear constraints (the merit's)
    D: tuple | None = None  # (Dq, Dv, Da) at this iterate when the load gave them with τ
    idep: np.ndarray | None = None  # (N, m) a closed chain's dependent motors' currents (in f)
    Jdep: np.ndarray | None = None  # (N, m, 3n) their ∂i/∂x per sample, with the derivatives
    grad_dep: np.ndarray | None = None  # (nN,) 2 Jdᵀ i_dep (joint-major), set by the SQP step
    hess_dep: np.ndarray | None = None  # (nN, nN) 2 Jdᵀ Jd
    paths: list | None = None  # the path constraints' (g, ∂g/∂θ) at this iterate
    viol_max: float = np.inf  # the largest row violation (the feasibility tests': banded_sqp.FEAS_TOL)


class CoupledSQP:
    """The coupled stage problem and its SQP iteration (built once per stage)."""

    def __init__(self, problem: StageProblem, load: StageLoad, mats: list[JointQPMatrices]) -> None:
        self.p = problem
        self.load = load
        self.mats = mats
        self.N, self.n = problem.N, len(mats)
        m = problem.motor
        self.kr = problem.r / m.K_m
        self.Ra, self.Kb, self.Km = m.R_a, m.K_b, m.K_m
        self.Imax = np.array([mm.spec.I_max for mm in mats])
        self.Vmax = problem.vmax
        self.cap = problem.total_current_cap
        N, n = self.N, self.n
        nN = n * N
        # Linear structures (joint-major stacking: index b·N + j−1)
        self.Aeq = np.zeros((sum(mm.A.shape[0] for mm in mats), nN))
        self.beq = np.concatenate([mm.b for mm in mats])
        self.Swin = np.zeros((nN, nN))
        self.Gm = np.zeros((nN, nN))  # θ̇_m = Gm x + const (motor side)
        row = 0
        for b, mm in enumerate(mats):
            sl = slice(b * N, (b + 1) * N)
            k = mm.A.shape[0]
            self.Aeq[row:row + k, sl] = mm.A
            row += k
            self.Swin[sl, sl] = mm.Sth
            self.Gm[sl, sl] = mm.Sdth / problem.r
        self.win_lo = np.concatenate([mm.spec.theta_min - mm.sth for mm in mats])
        self.win_hi = np.concatenate([mm.spec.theta_max - mm.sth for mm in mats])
        self._AtA: np.ndarray | None = None
        self.verbose = False
        self.qp_shortcuts = 0
        self._S: np.ndarray | None = None
        self._qp = None
        self._qp_key: tuple | None = None
        self._rho_last = 0.0
        self._chol: tuple[np.ndarray, np.ndarray] | None = None  # (B, its Cholesky factor)
        self.structured = True  # use the F/G structure in second_order (same motor on every joint)
        self._last_exact = False  # the last subproblem's step is the QP's exact solution (active set)
        self._near = False  # the last step was small: try the previous active set, polish the QP
        self.binding: str | None = None
        n_ = self.n
        self._patterns = np.array([[1.0 if (k >> bb) & 1 else -1.0 for bb in range(n_)]
                                   for k in range(2 ** n_)])
        self.th_min = np.array([mm.spec.theta_min for mm in mats])
        self.th_max = np.array([mm.spec.theta_max for mm in mats])
        # path constraints (kamambare.optimise.path_constraint): the last row group
        self.paths = PathRows(problem.path_constraints, N, self.n, problem.name)

    # --- evaluation ---------------------------------------------------------
    def evaluate(self, W: np.ndarray, derivatives: bool = False) -> CoupledState:
        """The iterate W; with ``derivatives``, and a load that gives τ and its derivatives in
        one pass (``load.load``), those too (for the next SQP step: no second pass)."""
        th, dth, ddth = trajectory_from_w(self.mats, W)
        tau, D, dep = evaluate_load(self.load, th[1:], dth[1:], ddth, derivatives)
        i = W + self.kr * tau
        V = self.Ra * i + self.Kb * dth[1:] / self.p.r
        f = float((i**2).sum())
        idep = Jdep = None
        if dep is not None and len(dep.names):  # every motor of the stage counts (as the banded SQP)
            idep, _, Jdep = dependent_currents(dep, self.p.motor, self.p.r)
            f += float((idep**2).sum())
        viol = self.violation(i, V, th[1:])
        viol_max = largest_row_violation(i, V, th[1:], self.Imax, self.Vmax, self.th_min, self.th_max, self.cap)
        pv = self.paths.evaluate(th[1:]) if self.paths else None
        if pv:
            viol += self.paths.violation(pv)
            viol_max = max(viol_max, self.paths.violation_max(pv))
        return CoupledState(W, th, dth, ddth, tau, i, V, f, viol, D, idep, Jdep, paths=pv, viol_max=viol_max)

    def dependent_jacobian(self, s: CoupledState) -> np.ndarray | None:
        """∂i_dep/∂W (mN, nN) (dependent-joint-major rows, as Jᵢ's), or None."""
        if s.idep is None:
            return None
        if s.Jdep is None:
            _, D, dep = evaluate_load(self.load, s.th[1:], s.dth[1:], s.ddth, True)
            s.D = D if s.D is None else s.D
            s.Jdep = dependent_currents(dep, self.p.motor, self.p.r)[2]
        N, n = self.N, self.n
        m = s.idep.shape[1]
        J = np.zeros((m * N, n * N))
        Jx = s.Jdep
        for b, mm in enumerate(self.mats):
            for d in range(m):
                J[d * N:(d + 1) * N, b * N:(b + 1) * N] = (
                    Jx[:, d, b, None] * mm.Sth + Jx[:, d, n + b, None] * mm.Sdth + Jx[:, d, 2 * n + b, None] * mm.Sddth
                )
        return J

    def violation(self, i: np.ndarray, V: np.ndarray, th: np.ndarray | None = None) -> float:
        """ℓ1 violation [A, V, rad summed] of the current, voltage, cap and window bounds."""
        v = np.maximum(np.abs(i) - self.Imax, 0).sum() + np.maximum(np.abs(V) - self.Vmax, 0).sum()
        if th is not None:
            v += np.maximum(self.th_min - th, 0).sum() + np.maximum(th - self.th_max, 0).sum()
        if self.cap is not None:
            v += np.maximum(np.abs(i).sum(axis=1) - self.cap, 0).sum()
        return float(v)

    def tau_jacobian(self, s: CoupledState) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
        """∂τ/∂x (nN, nN) joint-major, and the local derivatives (Dq, Dv, Da)."""
        N, n = self.N, self.n
        D = s.D if s.D is not None else self.load.derivatives(s.th[1:], s.dth[1:], s.ddth)
        Dq, Dv, Da = D
        J = np.zeros((n * N, n * N))
        for b, mm in enumerate(self.mats):
            for a in range(n):
                J[a * N:(a + 1) * N, b * N:(b + 1) * N] = (
                    Dq[:, a, b, None] * mm.Sth + Dv[:, a, b, None] * mm.Sdth + Da[:, a, b, None] * mm.Sddth
                )
        return J, D

    def second_order(self, s: CoupledState, weights: np.ndarray, base=None) -> np.ndarray:  # type: ignore[no-untyped-def]
        """Σ_bj weights_bj ∇²_x τ_bj (nN, nN), from the load's per-sample Hessians.

        With x_j = [θ_j, θ̇_j, θ̈_j] = S_j W (S_j: 3n × nN, fixed), the sum is
        Σ_j S_jᵀ H_j S_j, computed as one product S_flatᵀ (H S).
        """
        N, n = self.N, self.n
        wh = getattr(self.load, "weighted_hessian", None)
        if wh is None:
            return np.zeros((n * N, n * N))
        try:
            Hloc = wh(s.th[1:], s.dth[1:], s.ddth, weights, base=base)  # (N, 3n, 3n)
        except TypeError:
            Hloc = wh(s.th[1:], s.dth[1:], s.ddth, weights)
        if self.structured and all(mm.maps is self.mats[0].maps for mm in self.mats):
            return self._second_order_structured(Hloc)
        if self._S is None:
            S = np.zeros((N, 3 * n, n * N))
            for b_, mm in enumerate(self.mats):
                for p_, M in enumerate((mm.Sth, mm.Sdth, mm.Sddth)):
                    S[:, p_ * n + b_, b_ * N:(b_ + 1) * N] = M
            self._S = S
        S = self._S
        HS = np.einsum("jpq,jqx->jpx", Hloc, S)
        out = S.reshape(-1, n * N).T @ HS.reshape(-1, n * N)
        return 0.5 * (out + out.T)

    def _second_order_structured(self, Hloc: np.ndarray) -> np.ndarray:
        """Σ_j S_jᵀ H_j S_j using S_θ = c F, S_θ̇ = c G, S_θ̈ = (c/J_m)(I − B_m G), c = r K_m.

        Every block is a sum of Xᵀ diag(h) Y over X, Y ∈ {F, G, I}: 4 dense
        products per block pair (a ≤ b) instead of one (nN × 3nN)·(3nN × nN).
        """
        N, n = self.N, self.n
        maps = self.mats[0].maps
        F, G = maps.F, maps.G
        c = maps.r * maps.motor.K_m
        cj = c / maps.motor.J_m
        Bm = maps.motor.B_m
        out = np.zeros((n * N, n * N))
        PT = np.hstack([F.T, G.T])  # [F; G]ᵀ
        Q = np.empty((2 * N, N))
        for a in range(n):
            for b in range(a, n):
                def h(p, q):  # type: ignore[no-untyped-def]
                    return Hloc[:, p * n + a, q * n + b]
                tt, tv, ta = h(0, 0), h(0, 1), h(0, 2)
                vt, vv, va = h(1, 0), h(1, 1), h(1, 2)
                at, av, aa = h(2, 0), h(2, 1), h(2, 2)
                hFF = c * c * tt
                hFG = c * c * tv - c * cj * Bm * ta
                hFI = c * cj * ta
                hGF = c * c * vt - cj * c * Bm * at
                hGG = c * c * vv - c * cj * Bm * (va + av) + cj * cj * Bm * Bm * aa
                hGI = c * cj * va - cj * cj * Bm * aa
                hIF = cj * c * at
                hIG = cj * c * av - cj * cj * Bm * aa
                hII = cj * cj * aa
                Q[:N] = hFF[:, None] * F + hFG[:, None] * G
                Q[N:] = hGF[:, None] * F + hGG[:, None] * G
                blk = PT @ Q  # Fᵀ(hFF F + hFG G) + Gᵀ(hGF F + hGG G) in one product
                blk += F.T * hFI[None, :] + G.T * hGI[None, :]
                blk += hIF[:, None] * F + hIG[:, None] * G
                blk[np.diag_indices(N)] += hII
                out[a * N:(a + 1) * N, b * N:(b + 1) * N] = blk
                if b != a:
                    out[b * N:(b + 1) * N, a * N:(a + 1) * N] = blk.T
        return 0.5 * (out + out.T)

    # --- one SQP subproblem -------------------------------------------------
    def _rows(self, s: CoupledState, Ji: np.ndarray):
        """The inequality rows of the linearised problem in d, by group: (C, l, u, range, to_i).

        to_i maps the group's multipliers z to the weights they put on the currents (for
        the Lagrangian's curvature: row = Σ coef · i_bj + linear terms, so z ↦ Cᵢᵀ z),
        joint-major (nN,); None where the rows hold no current.  Groups: position
        window, current, voltage and, with a total-current cap, the 2ⁿ sign patterns σ
        per sample: Σ_b σ_b i_bj ≤ cap (⇔ Σ_b |i_bj| ≤ cap).
        """
        N, n = self.N, self.n
        nN = n * N
        x = s.W.T.reshape(-1)  # joint-major
        ivec = s.i.T.reshape(-1)
        Vvec = s.V.T.reshape(-1)
        Imax = np.repeat(self.Imax, N)
        Ra = self.Ra
        groups = [
            (self.Swin, self.win_lo - self.Swin @ x, self.win_hi - self.Swin @ x, self.win_hi - self.win_lo, None),
            (Ji, -Imax - ivec, Imax - ivec, 2 * Imax, lambda z: z),
            (Ra * Ji + self.Kb * self.Km * self.Gm, -self.Vmax - Vvec, self.Vmax - Vvec,
             np.full(nN, 2 * self.Vmax), lambda z: Ra * z),
        ]
        if self.cap is not None:
            P = self._patterns  # (2^n, n)
            m = P.shape[0]
            # row (k, j) is Σ_b σ_kb · row (b, j) of Ji (no dense pattern matrix)
            rows = np.einsum("kb,bjx->kjx", P, Ji.reshape(n, N, nN)).reshape(m * N, nN)
            hi = self.cap - (P @ s.i.T).reshape(-1)
            groups.append((rows, np.full(m * N, -1e20), hi, np.full(m * N, 2 * self.cap),
                           lambda z: (P.T @ z.reshape(m, N)).reshape(-1)))
        if self.paths:  # lower − g ≤ ∂g/∂θ_j · Sθ_j d (the path constraints' block)
            Jp = self.paths.jacobian_theta(s.paths)
            jr = self.paths.sample_of_row()
            Cp = sum(Jp[:, b, None] * self.Swin[b * N + jr, :] for b in range(n))
            # screened as the other rows: a row enters within 0.2 × PATH_RANGE of its bound (or when
            # a step would break it); always in, 399 dense rows made the N = 400 swing 5× slower
            groups.append((Cp, -self.paths.slack(s.paths), np.full(self.paths.size, 1e20),
                           np.full(self.paths.size, PATH_RANGE), None))
        return groups

    def path_curvature(self, s: CoupledState, z: np.ndarray | None) -> np.ndarray | None:
        """Σ μ ∇²g of the path constraints in W (nN, nN), from the last group's multipliers."""
        if not self.paths or z is None:
            return None
        Hc = self.paths.curvature(s.th[1:], z[-self.paths.size:])  # (N, n, n)
        N, n = self.N, self.n
        out = np.zeros((n * N, n * N))
        for a in range(n):
            Sa = self.Swin[a * N:(a + 1) * N, a * N:(a + 1) * N]
            for b in range(n):
                if np.any(Hc[:, a, b]):
                    Sb = self.Swin[b * N:(b + 1) * N, b * N:(b + 1) * N]
                    out[a * N:(a + 1) * N, b * N:(b + 1) * N] = Sa.T @ (Hc[:, a, b, None] * Sb)
        return out

    def subproblem(self, s: CoupledState, B: np.ndarray, Ji: np.ndarray, keep: list[np.ndarray],
                   z_guess: np.ndarray | None = None, groups=None  # type: ignore[no-untyped-def]
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
        """Solve the QP for the step d with the screened rows ``keep`` (one mask per group):
        first by :func:`_active_set_qp` from the active set of ``z_guess`` (exact), else
        by ProxSuite (polished near the solution).

        Returns (d, y, z_full, status); z_full has one entry per row of every group
        (zero on rows left out).
        """
        from proxsuite import proxqp  # the condensed reference only: not imported on the banded path
        nN = self.n * self.N
        ivec = s.i.T.reshape(-1)
        grad = 2.0 * Ji.T @ ivec
        if s.grad_dep is not None:  # the dependent motors' share of the objective
            grad = grad + s.grad_dep
        if groups is None:
            groups = self._rows(s, Ji)
        C = np.vstack([g[0][k] for g, k in zip(groups, keep)])
        l = np.concatenate([g[1][k] for g, k in zip(groups, keep)])
        u = np.concatenate([g[2][k] for g, k in zip(groups, keep)])
        A = self.Aeq
        beq = self.beq - self.Aeq @ s.W.T.reshape(-1)
        sizes = [g[0].shape[0] for g in groups]
        zfull = np.zeros(sum(sizes))
        if z_guess is None:
            z_guess = np.zeros(zfull.size)  # first try: no inequality active
        if z_guess.size == zfull.size:
            offs = np.cumsum([0] + sizes)
            zg = np.concatenate([z_guess[offs[gi]:offs[gi + 1]][k] for gi, k in enumerate(keep)])
            # the previous active set, repaired by a few primal-dual active-set steps: when its
            # KKT point passes the QP's optimality tests, it is the QP's (unique) solution, exact
            chol = self._chol[1] if self._chol is not None and self._chol[0] is B else None
            guess = _active_set_qp(B, grad, A, beq, C, l, u, zg > 0, zg < 0, chol=chol)
            if guess is not None:
                self.qp_shortcuts += 1
                self._last_exact = True
                return guess[0], np.zeros(0), self._scatter(guess[1], keep, sizes), "PROXQP_SOLVED"
        self._last_exact = False
        key = tuple(np.flatnonzero(np.concatenate(keep)).tolist())
        if self._qp is not None and self._qp_key == key:
            # same rows as the last subproblem: update the data, warm start from its solution
            qp = self._qp
            qp.update(H=B, g=grad, A=A, b=beq, C=C, l=l, u=u)
            qp.settings.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            qp.solve()
        else:
            qp = dense_qp(nN, A.shape[0], C.shape[0])
            qp.init(B, grad, A, beq, C, l, u, PRECOND)
            qp.solve()
        res = qp.results
        if str(res.info.status).endswith("PROXQP_SOLVED"):
            self._qp, self._qp_key = qp, key
        else:
            self._qp, self._qp_key = None, None
        status = str(res.info.status).split(".")[-1]
        x_sol, zs = res.x.copy(), res.z.copy()
        if status == "PROXQP_SOLVED" and self._near:  # exact steps matter only near the solution
            x_sol, zs = _polish(B, grad, A, beq, C, l, u, x_sol, res.y, zs)
        return x_sol, res.y.copy(), self._scatter(zs, keep, sizes), status

    @staticmethod
    def _scatter(zs: np.ndarray, keep: list[np.ndarray], sizes: list[int]) -> np.ndarray:
        zfull = np.zeros(sum(sizes))
        pos = 0
        off = 0
        for k, size in zip(keep, sizes):
            cnt = int(k.sum())
            zfull[off:off + size][k] = zs[pos:pos + cnt]
            pos += cnt
            off += size
        return zfull

    def diagnose(self, s: CoupledState, B: np.ndarray, Ji: np.ndarray) -> str:
        """Which limit group, dropped alone, makes the linearised step feasible."""
        groups = self._rows(s, Ji)
        names = ["position window", "current", "voltage"] + (["total current cap"] if self.cap is not None else []) \
            + (["clearance"] if self.paths else [])
        found = []
        for gi, name in enumerate(names):
            keep = [np.ones(g[0].shape[0], bool) for g in groups]
            keep[gi][:] = False
            if self.subproblem(s, B, Ji, keep, groups=groups)[3] == "PROXQP_SOLVED":
                found.append(name)
        return " or ".join(found) if found else "all limits together"

    def weights_from(self, s: CoupledState, z: np.ndarray, groups) -> np.ndarray:  # type: ignore[no-untyped-def]
        """λ (N, n) multiplying ∇²i in the Lagrangian: 2i + Σ_rows z · (coefficient of i)."""
        lam = np.zeros(self.n * self.N)
        off = 0
        for g in groups:
            size = g[0].shape[0]
            to_i = g[4]
            if to_i is not None:
                lam += to_i(z[off:off + size])
            off += size
        return 2.0 * s.i + lam.reshape(self.n, self.N).T

    def lagrangian_hessian(self, s: CoupledState, Ji: np.ndarray, weights: np.ndarray,
                           base=None, second: np.ndarray | None = None,
                           extra: np.ndarray | None = None) -> np.ndarray:  # type: ignore[no-untyped-def]
        """The exact Hessian of the Lagrangian, made positive definite for the QP.

        ``second``, when given, replaces the second-order term (Σ λ ∇²i) by that
        matrix (a secant estimate, for loads that give no second derivatives).
        First B + ρ AᵀA (A the linear equalities: this leaves the QP's solution
        unchanged, since A d is fixed); if the Hessian is not positive definite on
        the equalities' null space, negative eigenvalues are flipped (|λ|).
        """
        curvature = self.kr * self.second_order(s, weights, base=base) if second is None else second
        B = 2.0 * Ji.T @ Ji + curvature
        if extra is not None:  # the path constraints' Σ μ ∇²g
            B = B + extra
        if s.hess_dep is not None:
            B = B + s.hess_dep
        B = 0.5 * (B + B.T)
        if self._AtA is None:
            self._AtA = self.Aeq.T @ self.Aeq
        scale = float(np.abs(np.diag(B)).max()) or 1.0
        rho0 = scale / (float(np.abs(np.diag(self._AtA)).max()) or 1.0)
        ladder = [0.0, 1e-4, 1e-2, 1.0, 1e2]
        # from the last factor that worked: any rung that makes B + f ρ AᵀA positive definite gives
        # the same QP solution (A d is fixed), so a lower one is not worth a failed factorisation
        start = ladder.index(self._rho_last) if self._rho_last in ladder else 0
        rungs = ladder[start:]
        top = None
        for k, f in enumerate(rungs):
            if top is not None and f == rungs[-1]:
                Baug, L = top
            else:
                Baug = B + f * rho0 * self._AtA if f else B
                try:
                    L = _cholesky(Baug)
                except np.linalg.LinAlgError:
                    if k == 0 and len(rungs) >= 3:
                        # B + f ρ AᵀA is positive definite for some rung iff it is for the top
                        # one (AᵀA ⪰ 0): test that first, skip the others when it fails
                        Btop = B + rungs[-1] * rho0 * self._AtA
                        try:
                            top = (Btop, _cholesky(Btop))
                        except np.linalg.LinAlgError:
                            break
                    continue
            self._rho_last = f
            self._chol = (Baug, L)  # its factor, for the QP subproblem
            return Baug
        self._rho_last = 0.0
        return _flip_negative_curvature(B)

    def solve(self, W0: np.ndarray, tol: float = STEP_TOL, max_iterations: int = 60,
              screen: float = 0.2) -> tuple[CoupledState, list[float], bool, str]:
        """SQP from W0; returns (state, step history, converged, reason).

        Row screening: an inequality row enters the QP when its slack is below
        ``screen`` times its range, or once it has entered, or when a trial
        step violates it (the QP is then solved again with it).
        """
        N, n = self.N, self.n
        nN = n * N
        s = self.evaluate(W0, derivatives=True)
        history: list[float] = []
        z = None
        nu = 10.0
        keep: list[np.ndarray] | None = None
        groups = None
        # A load without second derivatives (the closed chain's) gives Gauss–Newton steps, which
        # converge linearly (measured: ratio ≈ 0.23 per step on stage I); near the solution the
        # curvature term is then estimated by structured secant updates instead (Dennis, Gay and
        # Welsch's, of NL2SOL), from the gradients the iteration computes anyway.
        secant = getattr(self.load, "weighted_hessian", None) is None
        S2 = np.zeros((nN, nN)) if secant else None
        last: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # (x, Ji, i) of the last iterate
        for it in range(max_iterations):
            Jt, Dloc = self.tau_jacobian(s)
            Ji = np.eye(nN) + self.kr * Jt
            Jd = self.dependent_jacobian(s)
            weights = 2.0 * s.i if (z is None or groups is None) else self.weights_from(s, z, groups)
            x_now = s.W.T.reshape(-1)
            # the objective's residuals: every motor's current (independent, then dependent)
            Jr, ir, wr = Ji, s.i.T.reshape(-1), weights.T.reshape(-1)
            if Jd is not None:
                idv = s.idep.T.reshape(-1)
                Jr, ir, wr = np.vstack([Ji, Jd]), np.concatenate([ir, idv]), np.concatenate([wr, 2.0 * idv])
                s.grad_dep = 2.0 * Jd.T @ idv
                s.hess_dep = 2.0 * Jd.T @ Jd
            if secant and last is not None:
                S2 = _secant_update(S2, x_now - last[0], Jr, last[1], wr, ir - last[2])
            if secant:
                last = (x_now, Jr, ir)
            B = self.lagrangian_hessian(s, Ji, weights, base=Dloc,
                                        second=S2 if (secant and self._near) else None,
                                        extra=self.path_curvature(s, z))
            groups = self._rows(s, Ji)
            if keep is None:
                keep = [np.zeros(g[0].shape[0], bool) for g in groups]
            for gi, g in enumerate(groups):
                keep[gi] |= (np.minimum(-g[1], g[2]) < screen * g[3])
            z_try = z
            for _attempt in range(4):
                d, y, znew, status = self.subproblem(s, B, Ji, keep, z_guess=z_try, groups=groups)
                z_try = znew  # a retry starts from this attempt's active set
                if status == "PROXQP_MAX_ITER_REACHED":
                    # not a sign of infeasibility: the diagnosis (more such solves) would say nothing
                    return s, history, False, f"QP subproblem {status} (its bound: {QP_MAX_ITER} × {QP_MAX_ITER_IN})"
                if status != "PROXQP_SOLVED":
                    self.binding = self.diagnose(s, B, Ji)
                    return s, history, False, f"QP subproblem {status} (binding: {self.binding})"
                # rows left out but violated by the linearised step: add them, solve again
                added = False
                for gi, g in enumerate(groups):
                    val = g[0] @ d
                    bad = ~keep[gi] & ((val < g[1] - 1e-12) | (val > g[2] + 1e-12))
                    if bad.any():
                        keep[gi] |= bad
                        added = True
                if not added:
                    break
            z = znew
            nu = max(nu, 2.0 * float(np.abs(z).max()) + 1.0)
            D = d.reshape(n, N).T
            gd = float(2.0 * ir @ (Jr @ d))
            dphi = gd - nu * s.viol
            phi0 = s.f + nu * s.viol
            # step measured by what it does: on the currents [A] (every motor's) and the angles [rad]
            step = max(float(np.abs(Jr @ d).max()), float(np.abs(self.Swin @ d).max()))
            history.append(step)
            progress.solver_step(self.p.name, "coupled-sqp", len(history), step)
            if not self._near and step <= 1e-3 and self._last_exact:
                self._near = True  # close, and this step is already the QP's exact solution
            if not self._near and step <= 1e-3:
                # close: redo this step exactly (polished) before judging convergence
                self._near = True
                d, y, znew, status = self.subproblem(s, B, Ji, keep, z_guess=z, groups=groups)
                z = znew
                D = d.reshape(n, N).T
                gd = float(2.0 * ir @ (Jr @ d))
                dphi = gd - nu * s.viol
                step = max(float(np.abs(Jr @ d).max()), float(np.abs(self.Swin @ d).max()))
                history[-1] = step
            if self.verbose:
                print(f"SQP {it}: f={s.f:.12g} viol={s.viol:.3g} step={step:.3g} |d|={np.abs(D).max():.3g} "
                      f"gd={gd:.3g} rows={[int(k.sum()) for k in keep]}")
            if step <= tol and s.viol_max <= FEAS_TOL:
                return s, history, True, "converged"
            if step <= FLAT_STEP_FACTOR * tol and abs(gd) <= 1e-14 * (1 + s.f) and s.viol_max <= FEAS_TOL:
                return s, history, True, "converged (step at the QP's round-off, no predicted decrease)"
            alpha = 1.0
            for k_ls in range(30):
                # the full step is nearly always taken: evaluate it with the derivatives
                trial = trial_point(self.evaluate, s.W + alpha * D, derivatives=(k_ls == 0))
                if trial is not None and trial.f + nu * trial.viol <= phi0 + 1e-4 * alpha * min(dphi, 0.0):
                    break
                alpha *= 0.5
            else:
                if s.viol_max <= FEAS_TOL and abs(gd) <= 1e-13 * (1 + s.f):
                    return s, history, True, "converged (no further decrease along the step)"
                return s, history, False, "line search failed"
            s = trial
        return s, history, False, "max_iterations"


def _secant_update(S: np.ndarray, step: np.ndarray, Ji: np.ndarray, Ji_last: np.ndarray, w: np.ndarray,
                   di: np.ndarray) -> np.ndarray:
    """The structured secant update of the curvature term S ≈ Σ_k w_k ∇²i_k (Dennis, Gay and
    Welsch 1981, as in NL2SOL), for the Lagrangian gradient g(x) = Ji(x)ᵀ w.

    With s = x⁺ − x, y♯ = (Ji⁺ − Ji)ᵀ w (what the curvature term must reproduce: S⁺ s = y♯)
    and y = g(x⁺) − g(x) = y♯ + Jiᵀ (2 Δi) (the objective's weights are 2 i):
    S is first sized by τ = min(1, |sᵀy♯| / |sᵀ S s|), then
    S⁺ = τS + (r yᵀ + y rᵀ)/(yᵀs) − (rᵀs) y yᵀ/(yᵀs)², r = y♯ − τ S s.
    Skipped (S kept) when yᵀs ≤ 0.
    """
    ys_ = Ji.T @ w - Ji_last.T @ w
    y = ys_ + 2.0 * (Ji_last.T @ di)
    ys = float(y @ step)
    if not ys > 1e-14 * float(np.linalg.norm(y) * np.linalg.norm(step)):
        return S
    Ss = S @ step
    sSs = float(step @ Ss)
    tau = min(1.0, abs(float(step @ ys_)) / abs(sSs)) if sSs != 0.0 else 1.0
    r = ys_ - tau * Ss
    return tau * S + (np.outer(r, y) + np.outer(y, r)) / ys - float(r @ step) * np.outer(y, y) / ys**2


def _flip_negative_curvature(B: np.ndarray) -> np.ndarray:
    """B with each eigenvalue λ below ε = 10⁻⁸ ‖B‖_F replaced by max(|λ|, ε), the others kept:
    B + V diag(max(|λ|, ε) − λ) Vᵀ over those eigenpairs only (LAPACK's dsyevr on the
    selected range, about 3× faster than the whole decomposition at nN = 300)."""
    from scipy.linalg import eigh

    eps = 1e-8 * float(np.linalg.norm(B)) or 1e-300
    lam, V = eigh(B, subset_by_value=(-np.inf, eps), driver="evr", check_finite=False)
    if lam.size == 0:
        return B
    return B + (V * (np.maximum(np.abs(lam), eps) - lam)) @ V.T


def _kkt_active(H, g, A, b, C, l, u, upper, lower):  # type: ignore[no-untyped-def]
    """Solve the QP with rows ``upper``/``lower`` held at their bounds; (x, z) if it is
    the QP's solution (primal feasible, multipliers of the right sign), else None."""
    act = np.flatnonzero(upper | lower)
    E = np.vstack([A, C[act]])
    e = np.concatenate([b, np.where(upper[act], u[act], l[act])])
    n, m = H.shape[0], E.shape[0]
    if m > n:
        return None
    K = np.zeros((n + m, n + m))
    K[:n, :n] = H
    K[:n, n:] = E.T
    K[n:, :n] = E
    try:
        sol = np.linalg.solve(K, np.concatenate([-g, e]))
    except np.linalg.LinAlgError:
        return None
    xp = sol[:n]
    zp = np.zeros(C.shape[0])
    zp[act] = sol[n + A.shape[0]:]
    vp = C @ xp
    scale = 1.0 + float(np.abs(zp).max()) if zp.size else 1.0
    ok = (np.all(vp >= l - 1e-10) and np.all(vp <= u + 1e-10)
          and np.all(zp[upper] >= -1e-9 * scale) and np.all(zp[lower] <= 1e-9 * scale))
    return (xp, zp) if ok else None


def _cholesky(S: np.ndarray) -> np.ndarray:
    """Lower Cholesky factor of the symmetric S (LinAlgError when not positive definite):
    LAPACK's potrf through SciPy, about twice as fast here as numpy.linalg.cholesky."""
    from scipy.linalg import lapack

    L, info = lapack.dpotrf(S.T, lower=1, clean=1)  # S.T: S in Fortran order, no copy
    if info != 0:
        raise np.linalg.LinAlgError("not positive definite")
    return L


def _active_set_qp(H, g, A, b, C, l, u, upper, lower, max_steps: int = 60,  # type: ignore[no-untyped-def]
                   chol: np.ndarray | None = None):
    """The QP min ½xᵀHx + gᵀx, A x = b, l ≤ C x ≤ u (H positive definite) from a guess of
    its active set (``upper``/``lower``), by primal-dual active-set steps: solve with the
    guessed rows at their bounds, then hold the violated rows and release the rows whose
    multiplier has the wrong sign, until nothing changes.  Each step is a Schur-complement
    solve (H's Cholesky factor and the rows' products are computed once).  Returns (x, z)
    when the point passes the same tests as :func:`_kkt_active` (primal feasible, signs of
    the multipliers), i.e. it is the QP's solution; None (not converged, singular) otherwise.
    """
    from scipy.linalg import cho_factor, cho_solve, solve_triangular

    n, me = H.shape[0], A.shape[0]
    mc = C.shape[0]
    try:
        L = _cholesky(H) if chol is None else chol
    except np.linalg.LinAlgError:
        return None
    R = np.vstack([A, C])
    V = solve_triangular(L, R.T, lower=True, check_finite=False)  # L⁻¹ Rᵀ
    M = V.T @ V  # R H⁻¹ Rᵀ
    v0 = solve_triangular(L, g, lower=True, check_finite=False)
    x0 = -solve_triangular(L, v0, lower=True, trans="T", check_finite=False)  # −H⁻¹ g
    Rx0 = R @ x0
    upper = upper.copy()
    lower = lower & ~upper

    def kkt(idx, e):  # type: ignore[no-untyped-def]
        S = cho_factor(M[np.ix_(idx, idx)], lower=True, check_finite=False)
        lam = cho_solve(S, Rx0[idx] - e, check_finite=False)
        x = x0 - solve_triangular(L, V[:, idx] @ lam, lower=True, trans="T", check_finite=False)
        return x, lam, S

    def refined(x, lam, S, idx, e):  # type: ignore[no-untyped-def]
        """Iterative refinement on the full KKT system; the residuals must end within
        ProxSuite's own tolerance (eps_abs = 1e-11), else no answer."""
        Ri = R[idx]
        for k in range(3):
            rs = H @ x + g + Ri.T @ lam
            rp = Ri @ x - e
            res = max(float(np.abs(rs).max()), float(np.abs(rp).max()))
            if res <= 1e-13 or k == 2:
                break
            vr = solve_triangular(L, rs, lower=True, check_finite=False)
            wr = solve_triangular(L, vr, lower=True, trans="T", check_finite=False)
            dlam = cho_solve(S, rp - Ri @ wr, check_finite=False)
            lam = lam + dlam
            x = x - wr - solve_triangular(L, V[:, idx] @ dlam, lower=True, trans="T", check_finite=False)
        if not res <= 1e-11:
            raise np.linalg.LinAlgError("inaccurate")
        return x, lam

    seen: set = set()
    single = False
    for _ in range(max_steps):
        act = np.flatnonzero(upper | lower)
        if me + act.size > n:
            return None
        idx = np.concatenate([np.arange(me), me + act])
        e = np.concatenate([b, np.where(upper[act], u[act], l[act])])
        for polished in (False, True):
            try:
                x, lam, S = kkt(idx, e) if not polished else (*refined(x, lam, S, idx, e), S)  # noqa: F821 (bound by the polished=False pass before)
            except np.linalg.LinAlgError:
                return None
            if not np.all(np.isfinite(x)):
                return None
            z = np.zeros(mc)
            z[act] = lam[me:]
            vp = C @ x
            scale = 1.0 + float(np.abs(z).max()) if z.size else 1.0
            bad_u = upper & (z < -1e-9 * scale)
            bad_l = lower & (z > 1e-9 * scale)
            viol_u = ~upper & (vp > u + 1e-10)
            viol_l = ~lower & (vp < l - 1e-10)
            if bad_u.any() or bad_l.any() or viol_u.any() or viol_l.any():
                break
            if polished:  # the active set is found and its refined point passes the tests
                return x, z
        key = (upper.tobytes(), lower.tobytes())
        if key in seen:
            single = True  # the block steps cycle: from here one row at a time
        seen.add(key)
        if single:
            over = np.where(viol_u, vp - u, 0.0) + np.where(viol_l, l - vp, 0.0)
            if over.any():  # hold the most violated row
                k = int(np.argmax(over))
                upper[k] |= bool(viol_u[k])
                lower[k] |= bool(viol_l[k])
            else:  # release the row whose multiplier is most wrong
                k = int(np.argmax(np.abs(z) * (bad_u | bad_l)))
                upper[k] = lower[k] = False
        else:
            upper = (upper & ~bad_u) | viol_u
            lower = ((lower & ~bad_l) | viol_l) & ~upper
    return None


def _polish(H, g, A, b, C, l, u, x, y, z, tol: float = 1e-9):  # type: ignore[no-untyped-def]
    """Exact KKT solve on ProxSuite's active set; returns (x, z), the input if inconsistent."""
    val = C @ x
    scale = 1.0 + float(np.abs(z).max()) if z.size else 1.0
    upper = (u - val <= tol) | (z > 1e-9 * scale)
    lower = ((val - l <= tol) | (z < -1e-9 * scale)) & ~upper
    out = _kkt_active(H, g, A, b, C, l, u, upper, lower)
    return out if out is not None else (x, z)


def solve_coupled(problem: StageProblem, load: StageLoad, W0: np.ndarray | None = None,
                  tol: float = STEP_TOL, max_iterations: int = 60,
                  mats=None, formulation: str = "banded",  # type: ignore[no-untyped-def]
                  continuation: bool | None = None) -> StageSolution:
    """The coupled optimum of a stage by safeguarded SQP (from W0, default the T = 0 QPs).

    ``mats``: the stage's QPs when the caller has them — a
    :class:`kamambare.optimise.banded.BandedStage` (the banded SQP of
    :mod:`kamambare.optimise.banded_sqp`) or the condensed QPs' matrices (this module's dense
    SQP, the reference); without them the stage is built in ``formulation``.
    ``continuation``: the banded SQP's (:func:`kamambare.optimise.banded_sqp.solve_coupled_banded`):
    True where W0 is the T = 0 QPs' solution (a cold start, which the grid continuation may replace).
    """
    from .banded import BandedStage

    with single_thread_blas():
        if isinstance(mats, BandedStage) or (mats is None and formulation == "banded"):
            from .banded_sqp import solve_coupled_banded

            co = solve_coupled_banded(problem, load, W0, tol, max_iterations, stage=mats, continuation=continuation)
            if co.converged or co.fixed_point_info.get("coupled_binding") is not None \
                    or len(problem.joints) * problem.N > DENSE_FALLBACK_MAX or not problem.uniform:
                return co  # (the dense reference takes the uniform grid only)
            # a safety net where the dense reference is affordable: the banded SQP's line search
            # can fail where the dense one converges (seen once, in a sweep point at N = 100)
            ref = _solve_coupled(problem, load, W0, tol, max_iterations, None)
            if ref.converged:
                ref.notes.append(f"banded SQP did not converge ({co.notes[-1]}); solved by the dense reference")
                return ref
            return co
        if formulation not in ("banded", "dense"):
            from ..errors import InputError

            raise InputError(f"unknown formulation {formulation!r}", stage=problem.name)
        return _solve_coupled(problem, load, W0, tol, max_iterations, mats)


def _solve_coupled(problem: StageProblem, load: StageLoad, W0: np.ndarray | None, tol: float,
                   max_iterations: int, mats: list[JointQPMatrices] | None) -> StageSolution:
    t0 = time.perf_counter()
    if not problem.uniform:
        from ..errors import InputError

        raise InputError("the dense reference SQP (formulation = \"dense\") takes a uniform time grid only; "
                         "a graded grid is solved by the banded SQP", stage=problem.name, key="optimizer.formulation")
    if mats is None:
        mats, qps = build_stage_qps(problem)
    else:
        qps = None
    if W0 is None:
        if qps is None:
            _, qps = build_stage_qps(problem)
        W0 = np.column_stack([qp.solve(np.zeros(problem.N)).w for qp in qps])
    sqp = CoupledSQP(problem, load, mats)
    state, history, converged, reason = sqp.solve(np.asarray(W0, float), tol=tol,
                                                  max_iterations=max_iterations)
    W = np.column_stack([enforce_equalities(m, state.W[:, b]) for b, m in enumerate(mats)])
    sol = assemble_solution(problem, mats, W, load, iterations=len(history),
                            residual_history=history, converged=converged, method="coupled-sqp")
    sol.coupled_energy = sol.energy
    sol.notes.append(f"coupled SQP: {reason}")
    sol.fixed_point_info["coupled_binding"] = sqp.binding
    sol.t_proc_s = time.perf_counter() - t0
    return sol


