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
    jacobian: np.ndarray  # (nN, nN)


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
    R[:N] = -2.0 * np.eye(N)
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
