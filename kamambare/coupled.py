"""The safeguarded solver: SQP on the coupled stage problem, and the stage planner.

Coupled problem (all the stage's independent joints at once; w_b = U_b/K_m [A]):

    min_W  Σ_b Σ_j i_bj(W)²            (Joule loss = R_a Δt · this)
    i_b(W) = w_b + (r/K_m) τ_b(θ(W), θ̇(W), θ̈(W))       (the whole trajectory)
    s.t.   per joint: terminal / via-point equalities and the position window (linear in w_b),
           |i_bj(W)| ≤ I_max,b,   |R_a i_bj + K_b θ̇_m,bj| ≤ V_max            (nonlinear),
           optionally Σ_b |i_bj| ≤ cap at every sample (auxiliary s_bj ≥ |i_bj|, Σ_b s_bj ≤ cap).

Each SQP step is one ProxSuite QP over all joints: the currents linearised with
the load's exact first derivatives (∂i/∂W = I + (r/K_m) ∂τ/∂W, time-local through
the motor maps), and the Hessian of the Lagrangian
2 Jᵢᵀ Jᵢ + (r/K_m) Σ_bj λ_bj ∇²τ_bj, λ = 2i + the current rows' multipliers
(second derivatives of τ by central differences of the exact first ones),
regularised to be positive definite.  A backtracking line search on the ℓ1
merit f + ν·violation makes it globally safeguarded.  Every iterate satisfies
the linear constraints exactly.  Unlike the thesis's fixed point (an
equilibrium of per-joint problems), this is a KKT point of the coupled problem.

:func:`solve_stage` is the planner's entry: "fixed-point", "coupled" or "auto"
(fixed point first; the coupled method when it does not converge), and
:func:`plan_with_tf_rule` adds the t_f rule for dependent joints (§6.5).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Callable, Literal

import numpy as np
from proxsuite import proxqp

from .errors import InfeasibleError, InputError, LimitsError, NotConvergedError
from .fixed_point import (
    StageSolution, assemble_solution, iterate, observed_ratio, stage_energy, trajectory_from_w,
)
from .loads import StageLoad
from .motor import invert_motor
from .params import MotorParams
from .qp import JointQPMatrices, StageProblem, build_stage_qps

Method = Literal["auto", "fixed-point", "coupled"]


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
    viol: float  # ℓ1 violation of the nonlinear constraints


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
        self.th_min = np.array([mm.spec.theta_min for mm in mats])
        self.th_max = np.array([mm.spec.theta_max for mm in mats])

    # --- evaluation ---------------------------------------------------------
    def evaluate(self, W: np.ndarray) -> CoupledState:
        th, dth, ddth = trajectory_from_w(self.mats, W)
        tau = self.load.torques(th[1:], dth[1:], ddth)
        i = W + self.kr * tau
        V = self.Ra * i + self.Kb * dth[1:] / self.p.r
        return CoupledState(W, th, dth, ddth, tau, i, V, float((i**2).sum()), self.violation(i, V, th[1:]))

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
        D = self.load.derivatives(s.th[1:], s.dth[1:], s.ddth)
        Dq, Dv, Da = D
        J = np.zeros((n * N, n * N))
        for b, mm in enumerate(self.mats):
            for a in range(n):
                J[a * N:(a + 1) * N, b * N:(b + 1) * N] = (
                    Dq[:, a, b, None] * mm.Sth + Dv[:, a, b, None] * mm.Sdth + Da[:, a, b, None] * mm.Sddth
                )
        return J, D

    def second_order(self, s: CoupledState, weights: np.ndarray) -> np.ndarray:
        """Σ_bj weights_bj ∇²_x τ_bj (nN, nN), from the load's per-sample Hessians."""
        N, n = self.N, self.n
        wh = getattr(self.load, "weighted_hessian", None)
        if wh is None:
            return np.zeros((n * N, n * N))
        Hloc = wh(s.th[1:], s.dth[1:], s.ddth, weights)  # (N, 3n, 3n)
        S = [[mm.Sth for mm in self.mats], [mm.Sdth for mm in self.mats], [mm.Sddth for mm in self.mats]]
        out = np.zeros((n * N, n * N))
        for a in range(n):
            for b in range(n):
                blk = np.zeros((N, N))
                for p in range(3):
                    for q in range(3):
                        h = Hloc[:, p * n + a, q * n + b]
                        if np.any(h):
                            blk += S[p][a].T @ (h[:, None] * S[q][b])
                out[a * N:(a + 1) * N, b * N:(b + 1) * N] = blk
        return 0.5 * (out + out.T)

    # --- one SQP subproblem -------------------------------------------------
    def _rows(self, s: CoupledState, Ji: np.ndarray):
        """All inequality rows of the linearised problem in d: (C, l, u, range) per group."""
        N, n = self.N, self.n
        x = s.W.T.reshape(-1)  # joint-major
        ivec = s.i.T.reshape(-1)
        Vvec = s.V.T.reshape(-1)
        Imax = np.repeat(self.Imax, N)
        groups = [
            (self.Swin, self.win_lo - self.Swin @ x, self.win_hi - self.Swin @ x, self.win_hi - self.win_lo),
            (Ji, -Imax - ivec, Imax - ivec, 2 * Imax),
            (self.Ra * Ji + self.Kb * self.Km * self.Gm, -self.Vmax - Vvec, self.Vmax - Vvec,
             np.full(n * N, 2 * self.Vmax)),
        ]
        return groups

    def subproblem(self, s: CoupledState, B: np.ndarray, Ji: np.ndarray, keep: list[np.ndarray],
                   z_guess: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
        """Solve the QP for the step d with the screened rows ``keep`` (one mask per group).

        Returns (d, y, z_full, status); z_full has one entry per row of every group
        (zero on rows left out), then the cap rows' multipliers when a cap is set.
        """
        N, n = self.N, self.n
        nN = n * N
        ivec = s.i.T.reshape(-1)
        grad = 2.0 * Ji.T @ ivec
        groups = self._rows(s, Ji)
        rows = [g[0][k] for g, k in zip(groups, keep)]
        lo = [g[1][k] for g, k in zip(groups, keep)]
        hi = [g[2][k] for g, k in zip(groups, keep)]
        nv = nN
        H = B
        A = self.Aeq
        beq = self.beq - self.Aeq @ s.W.T.reshape(-1)
        if self.cap is not None:
            nv = 2 * nN
            H = np.zeros((nv, nv))
            H[:nN, :nN] = B
            H[nN:, nN:] = 1e-9 * np.eye(nN)
            grad = np.concatenate([grad, np.zeros(nN)])
            A = np.hstack([self.Aeq, np.zeros((self.Aeq.shape[0], nN))])
            rows = [np.hstack([r_, np.zeros((r_.shape[0], nN))]) for r_ in rows]
            eye = np.eye(nN)
            rows.append(np.hstack([Ji, -eye]))  # i + Ji d − s ≤ 0
            lo.append(np.full(nN, -1e20)); hi.append(-ivec)
            rows.append(np.hstack([Ji, eye]))  # i + Ji d + s ≥ 0
            lo.append(-ivec); hi.append(np.full(nN, 1e20))
            Ssum = np.zeros((N, nv))
            for b in range(n):
                Ssum[:, nN + b * N: nN + (b + 1) * N] = np.eye(N)
            rows.append(Ssum)
            lo.append(np.zeros(N)); hi.append(np.full(N, self.cap))
        C = np.vstack(rows) if rows else np.zeros((0, nv))
        l = np.concatenate(lo) if lo else np.zeros(0)
        u = np.concatenate(hi) if hi else np.zeros(0)
        zfull = np.zeros(3 * nN + (2 * nN + N if self.cap is not None else 0))
        if z_guess is not None:
            zg = np.concatenate([z_guess[gi * nN:(gi + 1) * nN][k] for gi, k in enumerate(keep)]
                                + [z_guess[3 * nN:]])
            guess = _kkt_active(H, grad, A, beq, C, l, u, zg > 0, zg < 0)
            if guess is not None:  # the previous active set still solves the QP: exact, no ProxSuite
                x_sol, zs = guess
                self.qp_shortcuts += 1
                return x_sol[:nN], np.zeros(0), self._scatter(zs, keep, zfull), "PROXQP_SOLVED"
        qp = proxqp.dense.QP(nv, A.shape[0], C.shape[0])
        qp.settings.eps_abs = 1e-11
        qp.settings.eps_rel = 0.0
        qp.settings.max_iter = 20_000
        qp.settings.initial_guess = proxqp.InitialGuess.EQUALITY_CONSTRAINED_INITIAL_GUESS
        qp.init(H, grad, A, beq, C, l, u)
        qp.solve()
        res = qp.results
        status = str(res.info.status).split(".")[-1]
        x_sol, zs = res.x.copy(), res.z.copy()
        if status == "PROXQP_SOLVED":
            x_sol, zs = _polish(H, grad, A, beq, C, l, u, x_sol, res.y, zs)
        return x_sol[:nN], res.y.copy(), self._scatter(zs, keep, zfull), status

    def _scatter(self, zs: np.ndarray, keep: list[np.ndarray], zfull: np.ndarray) -> np.ndarray:
        nN = self.n * self.N
        pos = 0
        for gi, k in enumerate(keep):
            cnt = int(k.sum())
            zfull[gi * nN:(gi + 1) * nN][k] = zs[pos:pos + cnt]
            pos += cnt
        zfull[3 * nN:] = zs[pos:]
        return zfull

    def weights_from(self, s: CoupledState, z: np.ndarray) -> np.ndarray:
        """λ (N, n) multiplying ∇²i in the Lagrangian: 2i + z_current + R_a z_voltage (+ caps)."""
        N, n = self.N, self.n
        nN = n * N
        zc = z[nN:2 * nN]
        zv = z[2 * nN:3 * nN]
        lam = zc + self.Ra * zv
        if self.cap is not None:
            lam = lam + z[3 * nN:4 * nN] + z[4 * nN:5 * nN]
        return 2.0 * s.i + lam.reshape(n, N).T

    def lagrangian_hessian(self, s: CoupledState, Ji: np.ndarray, weights: np.ndarray) -> np.ndarray:
        """The exact Hessian of the Lagrangian, made positive definite for the QP.

        First B + ρ AᵀA (A the linear equalities: this leaves the QP's solution
        unchanged, since A d is fixed); if the Hessian is not positive definite on
        the equalities' null space, negative eigenvalues are flipped (|λ|).
        """
        B = 2.0 * Ji.T @ Ji + self.kr * self.second_order(s, weights)
        B = 0.5 * (B + B.T)
        if self._AtA is None:
            self._AtA = self.Aeq.T @ self.Aeq
        scale = float(np.abs(np.diag(B)).max()) or 1.0
        rho = 10.0 * scale / (float(np.abs(np.diag(self._AtA)).max()) or 1.0)
        for _ in range(3):
            Baug = B + rho * self._AtA
            try:
                np.linalg.cholesky(Baug)
                return Baug
            except np.linalg.LinAlgError:
                rho *= 100.0
        lam, Q = np.linalg.eigh(B)
        lam = np.maximum(np.abs(lam), 1e-8 * np.abs(lam).max())
        return (Q * lam) @ Q.T

    def solve(self, W0: np.ndarray, tol: float = 1e-10, max_iterations: int = 60,
              screen: float = 0.2) -> tuple[CoupledState, list[float], bool, str]:
        """SQP from W0; returns (state, step history, converged, reason).

        Row screening: an inequality row enters the QP when its slack is below
        ``screen`` times its range, or once it has entered, or when a trial
        step violates it (the QP is then solved again with it).
        """
        N, n = self.N, self.n
        nN = n * N
        s = self.evaluate(W0)
        history: list[float] = []
        z = None
        nu = 10.0
        keep = [np.zeros(nN, bool) for _ in range(3)]
        for it in range(max_iterations):
            Jt, _ = self.tau_jacobian(s)
            Ji = np.eye(nN) + self.kr * Jt
            weights = 2.0 * s.i if z is None else self.weights_from(s, z)
            B = self.lagrangian_hessian(s, Ji, weights)
            groups = self._rows(s, Ji)
            for gi, (_, lo, hi, rng) in enumerate(groups):
                keep[gi] |= (np.minimum(-lo, hi) < screen * rng)
            for _attempt in range(4):
                d, y, znew, status = self.subproblem(s, B, Ji, keep, z_guess=z)
                if status != "PROXQP_SOLVED":
                    return s, history, False, f"QP subproblem {status}"
                # rows left out but violated by the linearised step: add them, solve again
                added = False
                for gi, (Cg, lo, hi, _) in enumerate(groups):
                    val = Cg @ d
                    bad = ~keep[gi] & ((val < lo - 1e-12) | (val > hi + 1e-12))
                    if bad.any():
                        keep[gi] |= bad
                        added = True
                if not added:
                    break
            z = znew
            nu = max(nu, 2.0 * float(np.abs(z).max()) + 1.0)
            D = d.reshape(n, N).T
            ivec = s.i.T.reshape(-1)
            gd = float(2.0 * ivec @ (Ji @ d))
            dphi = gd - nu * s.viol
            phi0 = s.f + nu * s.viol
            # step measured by what it does: on the currents [A] and the angles [rad]
            step = max(float(np.abs(Ji @ d).max()), float(np.abs(self.Swin @ d).max()))
            history.append(step)
            if self.verbose:
                print(f"SQP {it}: f={s.f:.12g} viol={s.viol:.3g} step={step:.3g} |d|={np.abs(D).max():.3g} "
                      f"gd={gd:.3g} rows={[int(k.sum()) for k in keep]}")
            if step <= tol and s.viol <= 1e-9:
                return s, history, True, "converged"
            if step <= 1e3 * tol and abs(gd) <= 1e-14 * (1 + s.f) and s.viol <= 1e-9:
                return s, history, True, "converged (step at the QP's round-off, no predicted decrease)"
            alpha = 1.0
            for _ in range(30):
                trial = self.evaluate(s.W + alpha * D)
                if trial.f + nu * trial.viol <= phi0 + 1e-4 * alpha * min(dphi, 0.0):
                    break
                alpha *= 0.5
            else:
                if s.viol <= 1e-9 and abs(gd) <= 1e-13 * (1 + s.f):
                    return s, history, True, "converged (no further decrease along the step)"
                return s, history, False, "line search failed"
            s = trial
        return s, history, False, "max_iterations"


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


def _polish(H, g, A, b, C, l, u, x, y, z, tol: float = 1e-9):  # type: ignore[no-untyped-def]
    """Exact KKT solve on ProxSuite's active set; returns (x, z), the input if inconsistent."""
    val = C @ x
    scale = 1.0 + float(np.abs(z).max()) if z.size else 1.0
    upper = (u - val <= tol) | (z > 1e-9 * scale)
    lower = ((val - l <= tol) | (z < -1e-9 * scale)) & ~upper
    out = _kkt_active(H, g, A, b, C, l, u, upper, lower)
    return out if out is not None else (x, z)


def solve_coupled(problem: StageProblem, load: StageLoad, W0: np.ndarray | None = None,
                  tol: float = 1e-10, max_iterations: int = 60,
                  mats: list[JointQPMatrices] | None = None) -> StageSolution:
    """The coupled optimum of a stage by safeguarded SQP (from W0, default the T = 0 QPs)."""
    t0 = time.perf_counter()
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
    sol = assemble_solution(problem, mats, state.W, load, iterations=len(history),
                            residual_history=history, converged=converged, method="coupled-sqp")
    sol.coupled_energy = sol.energy
    sol.notes.append(f"coupled SQP: {reason}")
    sol.t_proc_s = time.perf_counter() - t0
    return sol


def solve_stage(problem: StageProblem, load: StageLoad, method: Method = "auto", xi: float = 1e-7,
                max_iterations: int = 100, certify: bool = True, compare: bool = False,
                certificate_samples: int = 0) -> StageSolution:
    """Plan one stage.  method: "fixed-point" (the thesis's loop), "coupled" (SQP), or
    "auto": fixed point first, the coupled SQP if it does not converge.  With
    ``compare`` the coupled method also runs (from the fixed point) when the fixed
    point converged, and both energies are reported.  A stage that no method
    solves raises NotConvergedError naming it.
    """
    from .fixed_point import solve_fixed_point

    if method not in ("auto", "fixed-point", "coupled"):
        raise InputError(f"unknown method {method!r}", stage=problem.name)
    t0 = time.perf_counter()
    fp: StageSolution | None = None
    fp_error: LimitsError | None = None
    if method in ("auto", "fixed-point"):
        try:
            fp = solve_fixed_point(problem, load, xi=xi, max_iterations=max_iterations, certify=certify,
                                   certificate_samples=certificate_samples)
        except LimitsError as e:  # a QP met a T^k it cannot serve: the iteration failed
            if method == "fixed-point":
                raise
            fp_error = e
        if fp is not None and fp.converged and not compare:
            return fp
        if method == "fixed-point":
            assert fp is not None
            raise NotConvergedError(
                f"fixed point did not converge ({fp.fixed_point_info.get('reason')}) after {fp.iterations} "
                f"iterations; last residual {fp.residual_history[-1]:.3g} N m > ξ = {xi:g}; "
                f"α = {fp.lipschitz_bound:.3g}, ρ = {fp.spectral_radius:.3g}",
                stage=problem.name, method="fixed-point",
            )
    W0 = fp.w if (fp is not None and fp.converged) else None
    co = solve_coupled(problem, load, W0=W0)
    if not co.converged:
        if fp is not None and fp.converged:
            fp.notes.append("coupled SQP did not converge: " + co.notes[-1])
            return fp
        if fp_error is not None and not co.converged:
            raise fp_error
        raise NotConvergedError(
            "neither the fixed point nor the coupled SQP converged (" + co.notes[-1] + ")",
            stage=problem.name,
        )
    if fp is not None:
        co.fixed_point_energy = fp.energy
        co.lipschitz_bound = fp.lipschitz_bound
        co.spectral_radius = fp.spectral_radius
        co.lipschitz_sampled_max = fp.lipschitz_sampled_max
        co.observed_ratio = fp.observed_ratio
        co.fixed_point_info = {"converged": fp.converged, "iterations": fp.iterations,
                               "reason": fp.fixed_point_info.get("reason"),
                               "residual_history": fp.residual_history}
        if fp.converged:
            co.notes.append(f"fixed point converged in {fp.iterations} iterations; "
                            f"energies: fixed point {fp.energy.joule_J:.6g} J, coupled {co.energy.joule_J:.6g} J")
        else:
            co.notes.append(f"fixed point {fp.fixed_point_info.get('reason')} after {fp.iterations} iterations")
    co.t_proc_s = time.perf_counter() - t0
    return co
