"""The convergence certificate of the outer loop (thesis (5.72)–(5.75)).

f : T ↦ T' is the composition  T → (each joint's QP) → U → (ZOH motor) → θ, θ̇, θ̈
→ (dynamics) → T'.  With the QP's active set fixed, its solution is affine in T:
the KKT system  [H Eᵀ; E 0] [w; λ] = [−2c; e(c)],  c = r T / K_m, where E
stacks the equalities and the active inequality rows and e(c) their bounds
(box rows: ±I_max − c; voltage rows: ±V_max − R_a c; position rows: constant),
so  ∂w/∂T = (r/K_m) · first N rows of K⁻¹ [−2 I; ∂e/∂c].
Then θ_b = S_θ,b w_b + s, θ̇_b = S_θ̇,b w_b + s, θ̈_b = S_θ̈,b w_b + s (joint side),
and τ'_a(t_j) depends on sample j only, so

    ∂T'_a/∂T_b = diag(∂τ_a/∂θ_b) S_θ,b D_b + diag(∂τ_a/∂θ̇_b) S_θ̇,b D_b
               + diag(∂τ_a/∂θ̈_b) S_θ̈,b D_b,          D_b = ∂w_b/∂T_b,

with the dynamics' derivatives exact from ``pin.computeRNEADerivatives`` (via
the load).  Stacking is joint-major as (5.38): index b·N + (j−1).

Reported: ‖𝔍_f‖_F (the thesis's α of (5.75), an upper bound on the Lipschitz
constant in the 2-norm), the spectral radius ρ(𝔍_f) (the asymptotic
contraction factor; the iteration converges locally iff ρ < 1), and the
largest α over sampled points around the solution.  α ≥ 1 is reported, not
hidden; α ≥ 1 with ρ < 1 is common (the Frobenius bound is loose).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..mechanics.loads import StageLoad
from .qp import JointQP, JointQPMatrices, QPSolution, active_masks
from .solution import trajectory_from_w


def spectral_radius(J: np.ndarray) -> float:
    """ρ(J) = max |eigenvalue| of a square matrix: ARPACK's largest-modulus
    eigenvalue (a few matrix–vector products, about 10× faster than all
    eigenvalues at nN = 300), all eigenvalues when ARPACK does not converge or
    the matrix is too small for it.  ARPACK starts from a fixed vector, so the
    figure does not depend on the process that computes it."""
    n = J.shape[0]
    if n > 8:
        from scipy.sparse.linalg import ArpackNoConvergence, eigs

        v0 = np.random.default_rng(0).standard_normal(n)
        try:
            return float(np.abs(eigs(J, k=1, which="LM", tol=1e-10, v0=v0, return_eigenvectors=False)).max())
        except ArpackNoConvergence:
            pass
    return float(np.abs(np.linalg.eigvals(J)).max())


@dataclass(frozen=True)
class StartCheck:
    """§6.4's precondition, checked before the loop runs: 𝔍_f at the first iterate T⁰.

    ρ ≥ 1 there means the map expands around its starting point (its iterates
    move away along the eigenvector of ρ), so the loop is not run; ρ < 1 means
    it contracts locally there (the run then decides, and is certified again at
    its last iterate).
    """

    frobenius: float  # α = ‖𝔍_f(T⁰)‖_F
    spectral_radius: float  # ρ(𝔍_f(T⁰))
    W0: np.ndarray  # (N, n) [A] the QPs' solutions at T⁰: the loop's first iterate

    @property
    def contracting(self) -> bool:
        return self.spectral_radius < 1.0

    def describe(self) -> str:
        verdict = "< 1: it contracts there" if self.contracting else "≥ 1: the map expands at its start"
        return (f"§6.4 precondition at T⁰ = 0: ρ(𝔍_f) = {self.spectral_radius:.3g} {verdict} "
                f"(α = ‖𝔍_f‖_F = {self.frobenius:.3g})")


def check_at_start(mats: list[JointQPMatrices], qps: list[JointQP], load: StageLoad,
                   T0: np.ndarray) -> StartCheck:
    """α and ρ of 𝔍_f at the first iterate T0 (the QPs are solved there)."""
    sols = [qp.solve(T0[:, b]) for b, qp in enumerate(qps)]
    J = map_jacobian(mats, sols, T0, load)
    return StartCheck(float(np.linalg.norm(J, "fro")), spectral_radius(J), np.column_stack([s.w for s in sols]))


@dataclass(frozen=True)
class Certificate:
    frobenius: float  # α = ‖𝔍_f‖_F at the solution
    spectral_radius: float  # ρ(𝔍_f) at the solution
    spectral_norm: float  # ‖𝔍_f‖_2 at the solution
    frobenius_sampled_max: float  # max α over the sampled points (nan if none)
    jacobian: np.ndarray  # (nN, nN); the banded path keeps a BandedMapJacobian (an operator)
    frobenius_exact: bool = True  # False: α estimated (Hutchinson), see FROBENIUS_EXACT_MAX


def qp_sensitivity(mats: JointQPMatrices, c: np.ndarray, sol: QPSolution) -> np.ndarray:
    """∂w/∂T (N, N) of one joint's QP with its active set held fixed."""
    N = mats.N
    lower, upper = active_masks(mats, c, sol.w, sol.z)
    act = np.flatnonzero(lower | upper)
    Cf = mats.all_rows()
    E = np.vstack([mats.A, Cf[act]])
    m = E.shape[0]
    K = np.zeros((N + m, N + m))
    K[:N, :N] = mats.H
    K[:N, N:] = E.T
    K[N:, :N] = E
    # ∂(rhs)/∂c
    R = np.zeros((N + m, N))
    R[:N] = -np.diag(mats.linear(np.ones(N)))  # −2 I; −2 diag(ω) on a graded grid
    n_eq = mats.A.shape[0]
    for row, i in enumerate(act):
        if i < N:  # voltage row of sample i
            R[N + n_eq + row, i] = -mats.maps.motor.R_a
        elif i >= 2 * N:  # box row (current) of sample i − 2N
            R[N + n_eq + row, i - 2 * N] = -1.0
    dsol = np.linalg.lstsq(K, R, rcond=None)[0]
    return dsol[:N] * (mats.maps.r / mats.maps.motor.K_m)


def map_jacobian(mats: list[JointQPMatrices], sols: list[QPSolution], T: np.ndarray,
                 load: StageLoad) -> np.ndarray:
    """𝔍_f at T (the QP solutions ``sols`` must be those for T), joint-major (nN, nN)."""

    N, n = T.shape
    W = np.column_stack([s.w for s in sols])
    th, dth, ddth = trajectory_from_w(mats, W)
    Dq, Dv, Da = load.derivatives(th[1:], dth[1:], ddth)
    J = np.zeros((n * N, n * N))
    for b, m in enumerate(mats):
        D = qp_sensitivity(m, m.c_of(T[:, b]), sols[b])
        St, Sv, Sa = m.Sth @ D, m.Sdth @ D, m.Sddth @ D
        for a in range(n):
            J[a * N:(a + 1) * N, b * N:(b + 1) * N] = (
                Dq[:, a, b, None] * St + Dv[:, a, b, None] * Sv + Da[:, a, b, None] * Sa
            )
    return J


def certify_stage(mats: list[JointQPMatrices], qps: list[JointQP], load: StageLoad, T: np.ndarray,
                  samples: int = 0, radius: float | None = None, seed: int = 0) -> Certificate:
    """α, ρ and ‖·‖₂ of 𝔍_f at T, and the largest α over ``samples`` points T + δ.

    δ is uniform in the ∞-ball of ``radius`` [N m] (default 1 % of max|T|, at
    least 1e-3 N m).  The QPs are re-solved at each point (warm started).
    """
    sols = [qp.solve(T[:, b]) for b, qp in enumerate(qps)]
    J = map_jacobian(mats, sols, T, load)
    fro = float(np.linalg.norm(J, "fro"))
    rho = spectral_radius(J)
    two = float(np.linalg.norm(J, 2))
    sampled = float("nan")
    if samples > 0:
        rng = np.random.default_rng(seed)
        rad = radius if radius is not None else max(1e-2 * float(np.abs(T).max()), 1e-3)
        vals = [fro]
        for _ in range(samples):
            Tp = T + rng.uniform(-rad, rad, size=T.shape)
            sp = [qp.solve(Tp[:, b]) for b, qp in enumerate(qps)]
            vals.append(float(np.linalg.norm(map_jacobian(mats, sp, Tp, load), "fro")))
        sampled = max(vals)
        for b, qp in enumerate(qps):  # leave the solvers at T
            qp.solve(T[:, b])
    return Certificate(fro, rho, two, sampled, J)


# --- the banded formulation: 𝔍_f as an operator (no nN × nN matrix) -------------------------

#: Up to this many columns (n·N) ‖𝔍_f‖_F is computed exactly, column block by column block
#: (time O(N²), memory O(N)); above, by Hutchinson's estimator with FROBENIUS_PROBES
#: Rademacher probes (seed 0), and the solution's notes say so.
FROBENIUS_EXACT_MAX = 3000
FROBENIUS_PROBES = 64


class BandedMapJacobian:
    """𝔍_f at T as products: v ↦ 𝔍_f v in O(nN), through each joint's KKT factor on its active set.

    With the active set held, [dz; dλ] = K⁻¹ [−dq; de], dq = 2 dc on the w entries,
    de = −R_a dc on active voltage rows, −dc on active current rows, dc = (r/K_m) dT_b; then
    dθ, dθ̇ are entries of dz, dθ̈ = (r K_m dw − B_m dθ̇)/J_m, and
    (𝔍_f v)_a = Σ_b diag(∂τ_a/∂θ_b) dθ_b + diag(∂τ_a/∂θ̇_b) dθ̇_b + diag(∂τ_a/∂θ̈_b) dθ̈_b.
    """

    def __init__(self, stage, sols, load: StageLoad) -> None:  # type: ignore[no-untyped-def]
        self.stage = stage
        self.N = stage.problem.N
        self.n = len(sols)
        # the motion of the QPs' w by the ZOH recursion, θ̈ = (r K_m / J_m) w − (B_m / J_m) θ̇, as the
        # coupled SQP evaluates its start: bit for bit the point the SQP started from the check's W0
        # evaluates first, which a load that keeps its last evaluation (the support load) then hands
        # over instead of computing again (the QPs' own states, ``trajectory_of``, agree to round-off)
        W = np.column_stack([s.w for s in sols])
        th, dth, ddth = stage.trajectory(W)
        self.D = load.derivatives(th[1:], dth[1:], ddth)
        self.factors = []
        for qp, s in zip(stage.qps, sols):
            av, aw, at = s.active
            key = (av.astype(np.int8).tobytes(), aw.astype(np.int8).tobytes(), at.astype(np.int8).tobytes())
            f = qp._factor(key)
            if f is None or f[0] is None:
                raise np.linalg.LinAlgError(f"joint {qp.spec.name}: its active set gives a singular KKT system")
            self.factors.append((qp, f))
        p = stage.problem
        self.k = p.r / p.motor.K_m
        self.shape = (self.n * self.N, self.n * self.N)

    def _joint_response(self, b: int, dT: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(dθ, dθ̇, dθ̈) (N, m) of joint b for load perturbations dT (N, m)."""
        qp, (lu, iv, iw, it) = self.factors[b]
        N = self.N
        dc = self.k * dT
        m = dc.shape[1]
        rhs = np.zeros((3 * N + qp.n_eq + iv.size + iw.size + it.size, m))
        rhs[0:3 * N:3] = -qp.dyn.linear(dc)  # −2 dc; −2 ω dc on a graded grid
        o = 3 * N + qp.n_eq
        rhs[o:o + iv.size] = -qp.dyn.R_a * dc[iv]
        o += iv.size
        rhs[o:o + iw.size] = -dc[iw]
        dz = lu.solve(rhs)
        dyn = qp.dyn
        dw, dth, ddth = dz[0:3 * N:3], dz[1:3 * N:3], dz[2:3 * N:3]
        return dth, ddth, dyn.rKm_over_J_m * dw - dyn.B_m_over_J_m * ddth

    def matvec(self, v: np.ndarray) -> np.ndarray:
        N, n = self.N, self.n
        V = np.asarray(v, float).reshape(n, N)
        X = np.empty((3, N, n))
        for b in range(n):
            r = self._joint_response(b, V[b][:, None])
            for p_ in range(3):
                X[p_, :, b] = r[p_][:, 0]
        Dq, Dv, Da = self.D
        out = np.einsum("jab,jb->ja", Dq, X[0]) + np.einsum("jab,jb->ja", Dv, X[1]) \
            + np.einsum("jab,jb->ja", Da, X[2])
        return out.T.reshape(-1)

    def frobenius(self, chunk: int = 64) -> tuple[float, bool]:
        """(‖𝔍_f‖_F, exact?): exact by column blocks up to FROBENIUS_EXACT_MAX columns."""
        N, n = self.N, self.n
        Dq, Dv, Da = self.D
        if n * N <= FROBENIUS_EXACT_MAX:
            # two joints whose KKT factor is the same object (the banded stage shares one between
            # joints of the same equality rows and active set) have the same response to the same
            # columns (it depends on the joint only through its factor and the stage's dynamics):
            # solved once per column block. The blocks are the outer loop, so only one block's
            # responses (one per distinct factor, N × chunk each) are alive at a time: memory O(N);
            # each (b, k0, a) term is kept and summed afterwards in the (b, k0, a) order, the
            # figure bit for bit the joint-outermost loop's
            starts = range(0, N, chunk)
            terms = np.empty((n, len(starts), n))
            responses: dict = {}
            for i, k0 in enumerate(starts):
                responses.clear()  # the last block's responses: dropped before this one's
                cols = np.arange(k0, min(N, k0 + chunk))
                for b in range(n):
                    f = self.factors[b][1]
                    got = responses.get(id(f))
                    if got is None:
                        E = np.zeros((N, cols.size))
                        E[cols, np.arange(cols.size)] = 1.0
                        got = responses[id(f)] = self._joint_response(b, E)
                    dth, ddth, dacc = got
                    for a in range(n):
                        blk = Dq[:, a, b, None] * dth + Dv[:, a, b, None] * ddth + Da[:, a, b, None] * dacc
                        terms[b, i, a] = float((blk * blk).sum())
            responses.clear()
            total = 0.0
            for t in terms.reshape(-1).tolist():  # C order: b, then k0, then a
                total += t
            return float(np.sqrt(total)), True
        rng = np.random.default_rng(0)
        acc = 0.0
        for _ in range(FROBENIUS_PROBES):
            v = rng.choice((-1.0, 1.0), size=n * N)
            acc += float(np.square(self.matvec(v)).sum())
        return float(np.sqrt(acc / FROBENIUS_PROBES)), False

    def dense(self) -> np.ndarray:
        """The whole matrix (for tests at small N only)."""
        return np.column_stack([self.matvec(e) for e in np.eye(self.shape[0])])


def spectral_radius_operator(Jop: BandedMapJacobian) -> float:
    """ρ(𝔍_f) by ARPACK on the operator (fixed start vector); dense below 9 columns."""
    from scipy.sparse.linalg import ArpackNoConvergence, LinearOperator, eigs

    n = Jop.shape[0]
    if n <= 8:
        return float(np.abs(np.linalg.eigvals(Jop.dense())).max())
    op = LinearOperator(Jop.shape, matvec=Jop.matvec, dtype=float)
    v0 = np.random.default_rng(0).standard_normal(n)
    try:
        return float(np.abs(eigs(op, k=1, which="LM", tol=1e-10, v0=v0, return_eigenvectors=False)).max())
    except ArpackNoConvergence as e:
        vals = getattr(e, "eigenvalues", np.array([]))
        return float(np.abs(vals).max()) if np.size(vals) else float("nan")


def check_at_start_banded(stage, load: StageLoad, T0: np.ndarray) -> StartCheck:  # type: ignore[no-untyped-def]
    """§6.4's precondition on the banded QPs (same figures as :func:`check_at_start`)."""
    sols = stage.solve_all(T0)
    J = BandedMapJacobian(stage, sols, load)
    fro, _ = J.frobenius()
    return StartCheck(fro, spectral_radius_operator(J), np.column_stack([s.w for s in sols]))


def certify_banded(stage, load: StageLoad, T: np.ndarray, samples: int = 0,  # type: ignore[no-untyped-def]
                   radius: float | None = None, seed: int = 0) -> Certificate:
    """:func:`certify_stage` on the banded QPs; ``jacobian`` is the operator, ‖·‖₂ is not computed
    (nan: it needs 𝔍_fᵀ products and is reported nowhere)."""
    sols = stage.solve_all(T)
    J = BandedMapJacobian(stage, sols, load)
    fro, exact = J.frobenius()
    rho = spectral_radius_operator(J)
    sampled = float("nan")
    if samples > 0:
        rng = np.random.default_rng(seed)
        rad = radius if radius is not None else max(1e-2 * float(np.abs(T).max()), 1e-3)
        vals = [fro]
        for _ in range(samples):
            Tp = T + rng.uniform(-rad, rad, size=T.shape)
            vals.append(BandedMapJacobian(stage, stage.solve_all(Tp), load).frobenius()[0])
        sampled = max(vals)
        stage.solve_all(T)
    return Certificate(fro, rho, float("nan"), sampled, J, exact)  # type: ignore[arg-type]
