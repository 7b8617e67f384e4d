"""A second-order test of a stage's KKT point, and an escape along negative curvature.

A first-order method with a Gauss–Newton model (the support stages' banded SQP: a closed chain's load
has no Hessian the SQP uses) stops where the KKT conditions hold; that point may be a saddle.  The
test: the Lagrangian's exact Hessian ∇²L (objective and the current / voltage rows' multipliers) reduced
to the face of the constraints held there — the equalities, the held bounds (their entries fixed) and
the held inequality rows (their linearisations) — and its smallest eigenvalues:

* small faces (``DENSE_MAX`` free entries or fewer): a dense null-space basis Z and ``eigh`` of Zᵀ P Z;
* larger ones: Lanczos (``scipy.sparse.linalg.eigsh``, smallest algebraic) on the operator
  x ↦ Π P Π x + σ (x − Π x), Π the orthogonal projector onto the face (one sparse factorisation of
  C Cᵀ, C the face's rows: full row rank, as the stage's equalities are), σ above P's spectrum so that
  the complement's eigenvalues are out of the way: no dense N × N matrix.

The second-order sufficient condition (strict complementarity assumed, as the face is the held set)
is a positive smallest eigenvalue; a negative one λ with eigenvector v (on the face: the equalities and
held rows unchanged to first order) is a direction of decrease ½ t² λ.  The escape (:func:`escape`)
steps along ±v with a line search on the SQP's merit f + ν·violation and restarts the planner's banded
SQP there (its curvature ∇²L's exact one of the test, at the saddle, held: :func:`restart`; after
:data:`JUMP_AFTER` iterations the held window arc it is releasing a sample an iteration is released at once
by translating its front, :func:`front_jump`), then tests the new point again.

Only the ideal drive's support stages have the exact Hessian (``SupportLoad.weighted_hessian_exact``):
see :func:`kamambare.gait.support.SupportStage.plan` for where the test is run.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sl
import scipy.sparse as sp
import scipy.sparse.linalg as spla

#: Free entries of the face up to which the reduced Hessian is formed densely (face_basis + eigh).
DENSE_MAX = 600
#: A negative eigenvalue is a saddle's when below −NEGATIVE_TOL · (1 + the reduced Hessian's scale).
NEGATIVE_TOL = 1e-6
#: Rounds of escape (step, restart, test again) at most.
MAX_ROUNDS = 3
#: The escape's first trial step along the unit (2-norm) eigenvector [the SQP's variables: A, rad, rad/s].
STEP0 = 3e-2
#: The restart's iteration cap (stage I of the ideal cycle: 100 iterations at N = 100, 111 at N = 200).
RESTART_MAX_ITERATIONS = 400


#: Free entries up to which a Lanczos that does not converge is replaced by the dense path.
DENSE_FALLBACK_MAX = 1500
#: Lanczos restarts (ARPACK's maxiter) before the test gives up and says so.
LANCZOS_MAXITER = 3000


class SecondOrderFailure(RuntimeError):
    """The test could not be carried out (a numerical failure): the stage keeps its point and says why."""


@dataclass
class ReducedSpectrum:
    """The smallest eigenvalues of ∇²L on the held face (``values`` ascending; ``vectors`` the
    eigenvectors in the full variable space, unit 2-norm, one a column)."""

    values: np.ndarray
    vectors: np.ndarray
    face_dim: int
    held_bounds: int
    held_rows: int
    method: str  # "dense" | "lanczos"
    scale: float = 1.0

    @property
    def smallest(self) -> float:
        return float(self.values[0]) if self.values.size else float("inf")

    @property
    def saddle(self) -> bool:
        return self.values.size > 0 and self.smallest < -NEGATIVE_TOL * (1.0 + self.scale)


def face_basis(C: np.ndarray) -> np.ndarray:
    """An orthonormal basis (columns) of C's null space {d : C d = 0}, C dense (m × f): the last f − r
    columns of Q in the pivoted QR Cᵀ Π = Q R, r the numerical rank (|R_kk| > max(m, f) ε |R_00|, the
    rank test of scipy's ``null_space`` with R's diagonal for the singular values).  The same space as
    ``null_space``'s (its SVD: 2.5–4 × the CPU, stage I's faces at N = 100 / 200, 404 × 424 / 790 × 1020)."""
    m, f = C.shape
    Q, R, _ = sl.qr(C.T, mode="full", pivoting=True)
    d = np.abs(np.diag(R))
    r = int(np.count_nonzero(d > max(m, f) * np.finfo(float).eps * d[0])) if d.size and d[0] > 0 else 0
    return Q[:, r:]


def reduced_spectrum(P, C, fixed: np.ndarray, k: int = 2, dense_max: int = DENSE_MAX,
                     method: str | None = None) -> ReducedSpectrum:
    """The ``k`` smallest eigenvalues of the symmetric P (nz × nz) on {d : C d = 0, d[fixed] = 0}.

    ``C`` (m × nz, sparse or dense): the face's rows (the equalities and the held inequality rows),
    full row rank on the free entries; ``fixed``: boolean (nz,) or indices of the held bounds.
    ``method``: "dense" | "lanczos" | None (dense up to ``dense_max`` free entries)."""
    P = sp.csc_matrix(P)
    nz = P.shape[0]
    mask = np.zeros(nz, bool)
    mask[np.asarray(fixed)] = True
    free = np.flatnonzero(~mask)
    C = sp.csr_matrix(C)
    Cf = C[:, free]
    keep = np.flatnonzero(np.abs(Cf).sum(axis=1).A1 > 0)  # rows that only touch fixed entries drop out
    Cf = Cf[keep]
    Pf = P[free][:, free]
    Pf = 0.5 * (Pf + Pf.T)
    scale = float(np.abs(Pf.diagonal()).max()) if free.size else 1.0
    if method is None:
        method = "dense" if free.size <= dense_max else "lanczos"
    if method == "dense":
        Z = face_basis(Cf.toarray()) if Cf.shape[0] else np.eye(free.size)
        dim = Z.shape[1]
        if dim == 0:
            return ReducedSpectrum(np.empty(0), np.empty((nz, 0)), 0, int(mask.sum()), int(C.shape[0]), method, scale)
        ev, V = np.linalg.eigh(Z.T @ (Pf @ Z))
        ev, V = ev[:k], Z @ V[:, :k]
    elif method == "lanczos":
        dim = free.size - Cf.shape[0]
        if dim <= 0:
            return ReducedSpectrum(np.empty(0), np.empty((nz, 0)), 0, int(mask.sum()), int(C.shape[0]), method, scale)
        M = sp.csc_matrix(Cf @ Cf.T)
        # (a tiny ridge: rows that the fixed entries made dependent project as the least-squares ones)
        CCt = spla.splu((M + 1e-12 * (float(abs(M.diagonal()).max()) or 1.0) * sp.eye(M.shape[0])).tocsc()) \
            if Cf.shape[0] else None
        CfT = Cf.T.tocsr()

        def project(x: np.ndarray) -> np.ndarray:
            return x if CCt is None else x - CfT @ CCt.solve(Cf @ x)

        # σ above the spectrum of Pf (Gershgorin): the complement's eigenvalues σ stay out of the smallest
        sigma = float(np.abs(Pf).sum(axis=1).max()) + 1.0

        def mv(x: np.ndarray) -> np.ndarray:
            x = np.asarray(x).reshape(-1)
            px = project(x)
            return project(Pf @ px) + sigma * (x - px)

        op = spla.LinearOperator((free.size, free.size), matvec=mv, dtype=float)
        kk = min(k, dim)
        v0 = project(np.random.default_rng(0).standard_normal(free.size))
        try:
            ev, V = spla.eigsh(op, k=kk, which="SA", tol=1e-9, v0=v0, ncv=min(free.size, max(4 * kk + 1, 40)),
                               maxiter=LANCZOS_MAXITER)
        except spla.ArpackNoConvergence as exc:
            if free.size <= DENSE_FALLBACK_MAX:  # (dense: seconds at these sizes, but it does not fail)
                return reduced_spectrum(P, C, fixed, k=k, method="dense")
            raise SecondOrderFailure(f"Lanczos did not converge in {LANCZOS_MAXITER} restarts "
                                     f"({len(exc.eigenvalues)} of {kk} eigenvalues)") from None
        order = np.argsort(ev)
        ev, V = ev[order], V[:, order]
        V = np.column_stack([project(V[:, c]) for c in range(V.shape[1])])
        V /= np.linalg.norm(V, axis=0, keepdims=True)
    else:
        raise ValueError(f"unknown method {method!r} (dense | lanczos)")
    full = np.zeros((nz, V.shape[1]))
    full[free] = V
    return ReducedSpectrum(np.asarray(ev, float), full, int(dim), int(mask.sum()), int(C.shape[0]), method, scale)


# --------------------------------------------------------------------------- the banded SQP's stages


@dataclass
class SecondOrderReport:
    """What the test found and what the escape did (on the stage's results: notes and fields)."""

    mode: str
    rounds: list[dict] = field(default_factory=list)  # each: smallest, second, face_dim, held, method
    verdict: str = ""  # "minimum" | "saddle: escaped" | "saddle: kept" | "not checked"
    loss_before_J: float | None = None
    loss_after_J: float | None = None
    restart_iterations: list[int] = field(default_factory=list)
    why: str = ""

    def as_dict(self) -> dict:
        return {"mode": self.mode, "verdict": self.verdict, "rounds": self.rounds,
                "loss_before_J": self.loss_before_J, "loss_after_J": self.loss_after_J,
                "restart_iterations": self.restart_iterations, "why": self.why}

    def note(self) -> str:
        r0 = self.rounds[0] if self.rounds else None
        head = (f"smallest reduced eigenvalue {r0['smallest']:.3g} on a {r0['face_dim']}-dimensional face "
                f"({r0['held_bounds']} bounds, {r0['held_rows']} rows held; {r0['method']})") if r0 else ""
        if self.verdict == "minimum":
            return f"second-order: minimum ({head}{'; ' + self.why if self.why else ''})"
        if self.verdict == "saddle: escaped":
            last = self.rounds[-1]
            return (f"saddle: escaped, loss {self.loss_before_J:.9g} → {self.loss_after_J:.9g} J "
                    f"({(self.loss_after_J - self.loss_before_J) / self.loss_before_J:+.3e}; the first point's "
                    f"{head}; restarts {self.restart_iterations} iterations; the point reported: smallest "
                    f"eigenvalue {last['smallest']:.3g} on its {last['face_dim']}-dimensional face)")
        if self.verdict == "saddle":
            why = self.why or 'second_order = "check"'
            return f"second-order: saddle, not escaped ({why}; {head})"
        return f"second-order: {self.verdict} ({head}{'; ' if head and self.why else ''}{self.why})"


class _Multipliers(Exception):
    """Raised by :class:`_Recording` once the first subproblem is solved (no line search after it)."""


class _Recording:
    """Mixin: keep the first subproblem's multipliers (μ_G, μ_x) and stop the SQP there."""

    last_mg = None
    last_mx = None

    def subproblem(self, *a, **k):  # type: ignore[no-untyped-def]
        out = super().subproblem(*a, **k)  # type: ignore[misc]
        if out[3] == "SOLVED":
            self.last_mg, self.last_mx = out[1], out[2]
        raise _Multipliers


def lagrangian_hessian(sqp, s, mg: np.ndarray, load) -> sp.csc_matrix:  # type: ignore[no-untyped-def]
    """∇²L (nz × nz) at the state s with the multipliers μ_G of the current / voltage rows: the
    residuals' Gauss–Newton term 2 Jᵣᵀ ω Jᵣ plus the exact curvature of the independent torques
    (weighted by 2 ω i + μ) and of the dependent motors' currents (2 ω i_d), plus the path rows'."""
    H = load.weighted_hessian_exact(s.TH, s.DTH, s.ddth, sqp.kr * sqp.weights_from(s, mg), step=1e-5,
                                    dependent_weights=None if s.idep is None else 2.0 * sqp._wt(s.idep),
                                    motor=sqp.p.motor, r=sqp.p.r)
    sqp.exact_curvature = sqp.T.T @ H @ sqp.T  # (the per-sample blocks: the escape's restart may hold them)
    return _with_gauss_newton(sqp, s, mg, sqp.exact_curvature)


def _with_gauss_newton(sqp, s, mg: np.ndarray, curvature: np.ndarray) -> sp.csc_matrix:  # type: ignore[no-untyped-def]
    """∇²L in the SQP's Hessian pattern: the residuals' Gauss–Newton term 2 Jᵣᵀ ω Jᵣ at s plus the
    per-sample ``curvature`` (N, 3n, 3n) plus the path rows' Σ μ ∇²g in the θ entries."""
    Jl = sqp.local_jacobian(s)
    Jd = sqp.dependent_jacobian(s)
    Jr = Jl if Jd is None else np.concatenate([Jl, Jd], axis=1)
    Bl = 2.0 * (Jr.transpose(0, 2, 1) @ sqp._wt(Jr)) + curvature
    if sqp.paths:
        n, N = sqp.n, sqp.N
        th_loc = 3 * np.arange(n) + 1
        Bl[np.ix_(np.arange(N), th_loc, th_loc)] += sqp.paths.curvature(s.TH, mg[2 * n * N + sqp._n_cap:])
    return sqp.B_pattern.csc(Bl)


def fd_lagrangian_hessian(sqp, s, mg: np.ndarray, eps: float = 1e-5) -> sp.csc_matrix:  # type: ignore[no-untyped-def]
    """∇²L as :func:`lagrangian_hessian` for any load the banded SQP takes (the drive's smooth load too):
    the curvature term by central differences of the exact first derivatives Jₗᵀ λ + J_dᵀ c (λ = the
    current rows' weights at s, c = 2 ω i_d at s, both held fixed) in each of the 3n local coordinates,
    perturbed in every sample at once (the load is per sample: the blocks are independent), ``eps`` in
    the SQP's variables [A, rad, rad/s]: 6n derivative evaluations of the stage."""
    N, n = sqp.N, sqp.n
    lam = sqp.weights_from(s, mg)
    c = None if s.idep is None else 2.0 * sqp._wt(s.idep)

    def grad(st):  # type: ignore[no-untyped-def]
        g = np.einsum("jak,ja->jk", sqp.local_jacobian(st), lam)
        Jd = sqp.dependent_jacobian(st)
        if Jd is not None and c is not None:
            g = g + np.einsum("jdk,jd->jk", Jd, c)
        return g

    C = np.zeros((N, 3 * n, 3 * n))
    for k in range(3 * n):
        b, part = divmod(k, 3)
        out = []
        for sg in (1.0, -1.0):
            Z = [s.W.copy(), s.TH.copy(), s.DTH.copy()]
            Z[part][:, b] += sg * eps
            out.append(grad(sqp.evaluate(*Z, derivatives=True)))
        C[:, :, k] = (out[0] - out[1]) / (2.0 * eps)
    C = 0.5 * (C + C.transpose(0, 2, 1))
    return _with_gauss_newton(sqp, s, mg, C)


def test_point(problem, load, stage, W: np.ndarray, k: int = 2, hessian: str = "exact"):  # type: ignore[no-untyped-def]
    """The second-order test at the stage's point W (N, n) [A]: returns (spectrum, sqp, state, ν).
    The multipliers are the subproblem's at W (one SQP iteration from W: at a KKT point its step is 0).
    ``hessian``: "exact" (:func:`lagrangian_hessian`, the support load's ``weighted_hessian_exact``) or
    "fd" (:func:`fd_lagrangian_hessian`: any load, e.g. the drive's)."""
    from .banded_sqp import BandedSQP

    class Rec(_Recording, BandedSQP):
        pass

    th, dth, _ = stage.trajectory(W)
    sqp = Rec(problem, load, stage)
    s = sqp.evaluate(W, th[1:], dth[1:], derivatives=True)
    try:
        sqp.solve(W, th[1:], dth[1:], max_iterations=1)
    except _Multipliers:
        pass
    mg, mx = sqp.last_mg, sqp.last_mx
    if mg is None:
        raise SecondOrderFailure("the second-order test's subproblem at the point was not solved")
    P = lagrangian_hessian(sqp, s, mg, load) if hessian == "exact" else fd_lagrangian_hessian(sqp, s, mg)
    rows = sqp.qp_data(s, sqp.local_jacobian(s), None)
    G = rows[3]
    held_rows = np.flatnonzero(mg != 0)
    C = sp.vstack([sqp.Aeq, G[held_rows]], format="csr") if held_rows.size else sp.csr_matrix(sqp.Aeq)
    spec = reduced_spectrum(P, C, np.flatnonzero(mx != 0), k=k)
    spec.held_rows = int(held_rows.size)
    nu = 2.0 * max(float(np.abs(mg).max()) if mg.size else 0.0, float(np.abs(mx).max()) if mx.size else 0.0) + 1.0
    return spec, sqp, s, nu


#: The restart's model (:func:`restart`): "exact-start" (∇²L's exact curvature at the escape point, held
#: for the whole restart, each sample's block projected on the PSD cone where the SQP's reduced-PD test
#: fails), "gauss-newton" (the planner's own model, the first version) or "secant" (its structured secant
#: from the first iteration).  Stage I of the ideal cycle, from the escape point (docs/speed.md, "Session 9:
#: escapefast"): N = 100 172 → 100 iterations, N = 200 201 → 111, the same point (10 digits of the loss).
RESTART_MODEL = "exact-start"


class _ExactLoad:
    """The support load with a ``weighted_hessian`` marker: the banded SQP then takes its curvature from
    :meth:`_ExactStartSQP.curvature` (not the secant / Gauss–Newton model); everything else forwarded."""

    def __init__(self, load) -> None:  # type: ignore[no-untyped-def]
        self._inner = load

    def __getattr__(self, name: str):  # type: ignore[no-untyped-def]
        return getattr(self._inner, name)

    def weighted_hessian(self, *a, **k):  # type: ignore[no-untyped-def]
        raise NotImplementedError("a marker: _ExactStartSQP.curvature computes the curvature")


def _exact_start_sqp():  # type: ignore[no-untyped-def]
    from .banded_sqp import BandedSQP

    class _ExactStartSQP(BandedSQP):
        """The banded SQP whose curvature term is ∇²L's exact one (:func:`lagrangian_hessian`'s: the
        independent torques' and the dependent motors' currents', 3n derivative calls) at its first
        iterate, held for every iteration (the Gauss–Newton term 2 Jᵣᵀ ω Jᵣ is the iterate's own); where
        the whole is not positive definite on the equalities' null space the SQP's own rule projects
        each sample's block on the PSD cone."""

        held_curvature = None
        #: the θ bounds each subproblem held (int8 signs, (N, n): +1 upper, −1 lower), one a subproblem
        #: solved, None where it was not solved exactly (PIQP's interior point: its multipliers' signs
        #: are no active set; :func:`_restart_with_jumps` reads the first exact one and the last)
        held_theta = None

        def subproblem(self, *a, **k):  # type: ignore[no-untyped-def]
            out = super().subproblem(*a, **k)
            if self.held_theta is not None and out[2] is not None:
                self.held_theta.append(np.sign(out[2][self.col[..., 1]]).astype(np.int8) if out[4] else None)
            return out

        def curvature(self, s, weights):  # type: ignore[no-untyped-def]
            if self.held_curvature is None:
                H = self.load._inner.weighted_hessian_exact(
                    s.TH, s.DTH, s.ddth, self.kr * weights, step=1e-5,
                    dependent_weights=None if s.idep is None else 2.0 * self._wt(s.idep),
                    motor=self.p.motor, r=self.p.r)
                self.held_curvature = self.T.T @ H @ self.T
            return self.held_curvature

    return _ExactStartSQP


def restart(problem, load, stage, W, TH, DTH, max_iterations: int = RESTART_MAX_ITERATIONS,  # type: ignore[no-untyped-def]
            model: str | None = None, curvature: np.ndarray | None = None):
    """The banded SQP from the escape point (W, TH, DTH); returns (state, history, converged, reason).

    ``curvature``: with "exact-start" and the jump, the first SQP's held curvature (:func:`_restart_with_jumps`).
    ``model`` (None: :data:`RESTART_MODEL`): "exact-start" — ∇²L's exact curvature at the escape point,
    held (:func:`_exact_start_sqp`); "gauss-newton" — the planner's own model (Gauss–Newton, the
    structured secant once near); "secant" — its secant from the first iteration.  Measured on stage I of
    the ideal cycle (docs/speed.md, "Session 9: escapefast"): the restart walks off the held window arcs a
    sample an iteration (177 → 92 bounds at N = 100); Gauss–Newton zig-zags along it (consecutive steps'
    cosines −0.2 to −0.9, 172 iterations at N = 100, 201 at N = 200), the secant from the start takes 175,
    the exact curvature held from the start does not (consecutive cosines +0.66; at N = 100 the path 2.8
    long against Gauss–Newton's 7.1 for the same displacement 0.34; 100 / 111 iterations), to the same
    point.  At N = 30 the two land on different minima (this model lower: 27.4323767 against 27.4539645 J,
    in 63 iterations against 17; both pass the test).  Recomputed at every iteration it took as many iterations (100) at
    3n derivative calls each (13 s); every 20 iterations 103.  Not kept either (session "saddle"): the
    exact Hessian convexified by a uniform shift (the SQP crawls), or taken indefinite (its line search
    fails at another saddle).

    With "exact-start" and :data:`JUMP_AFTER` > 0 (:func:`_restart_with_jumps`): that SQP is one run whose
    iterations JUMP_AFTER, JUMP_AFTER + JUMP_EVERY, … look for the front of a held arc it is releasing
    (:func:`BandedSQP.solve`'s ``on_iteration``); where one moved and the moved point (the front JUMP_MARGIN
    samples short of the arc's end, :func:`front_jump`) has the lower merit f + ν·violation, that run
    ends and an SQP starts afresh there (its held curvature the first SQP's: ``curvature`` where given,
    else the escape point's); the history is every run's.  Where no front moves the run goes on: the
    walk without the jump, bit for bit; where the SQP from a moved point does not converge, the walk from
    (W, TH, DTH) as without it, the history the failed runs' and the walk's.  Stage I of the ideal cycle
    (docs/speed.md, "Session 11: escape"): N = 100 100 → 36 iterations, N = 200 111 → 22, the same
    minimum (the loss to 1e-13)."""
    from .banded_sqp import BandedSQP

    model = RESTART_MODEL if model is None else model
    wasted: list[float] = []
    # (on a graded grid no translation is exact: the walk as it was, in one run)
    if model == "exact-start" and JUMP_AFTER and max_iterations > JUMP_AFTER and problem.uniform:
        out, wasted = _restart_with_jumps(problem, load, stage, W, TH, DTH, max_iterations, curvature)
        if out is not None:
            return out
        # (the SQP from a moved point did not converge: the walk from the escape point, as without the jump)
    if model == "exact-start":
        sqp = _exact_start_sqp()(problem, _ExactLoad(load), stage)
        s, hist, ok, why = sqp.solve(W, TH, DTH, max_iterations=max_iterations)
        if wasted:
            why += f" (the walk: the front jump's SQP stopped unconverged after {len(wasted)} iterations)"
        return s, wasted + hist, ok, why
    if model in ("gauss-newton", "secant"):
        sqp = BandedSQP(problem, load, stage)
        return sqp.solve(W, TH, DTH, max_iterations=max_iterations, secant_from_start=model == "secant")
    raise ValueError(f"unknown restart model {model!r} (exact-start | gauss-newton | secant)")


#: The front jump (:func:`front_jump`): looked for after this many iterations of the restart (0: off, the
#: walk).  Stage I of the ideal cycle (docs/speed.md, "Session 11: escape"): from 6 to 15 the restart lands
#: on the walk's minimum at N = 100 and N = 200 (10: 36 and 23 iterations against the walk's 100 and 111).
JUMP_AFTER = 10
#: ... and where no front had moved then, looked for again every this many iterations (the SQP continued).
JUMP_EVERY = 5
#: ... at most this many jumps in one restart.
JUMP_MAX = 2
#: ... the held samples of the arc left to the SQP (the jump moves the front to this many short of its end).
JUMP_MARGIN = 5
#: ... made only where the arc's end moved by at least this many samples over those iterations.
JUMP_MIN_MOVE = 5


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """The maximal runs [a, b] (inclusive) of True in the boolean vector ``mask``."""
    idx = np.flatnonzero(mask)
    if not idx.size:
        return []
    cut = np.flatnonzero(np.diff(idx) > 1)
    return list(zip(idx[np.r_[0, cut + 1]].tolist(), idx[np.r_[cut, idx.size - 1]].tolist()))


def front_jump(sqp, s, first: np.ndarray, last: np.ndarray, margin: int = JUMP_MARGIN,  # type: ignore[no-untyped-def]
               min_move: int = JUMP_MIN_MOVE):
    """The restart's walk moved on by translation: ((W, TH, DTH), what) or None.

    From the escape point the restart releases a held window arc (θ_b at its bound over samples
    [lo, hi], at rest: θ̇ = 0, w = 0) about one sample an iteration from one end — a travelling front
    between the bound and a rest plateau of the same joint inside the window, each sample of the arc
    bistable (the plateau a local minimum of the static loss, the bound another): a subproblem sees a
    held sample's release only beside the front.  ``first`` / ``last``: the θ bounds the first and the
    last subproblem held (signs, (N, n)).  The arc: the longest run of joint b's held bounds (one
    sign: a run is one bound held at consecutive samples) in ``last``, the one whose end moved most while
    its other end stayed within 2 samples — moved: the block between its run's end in ``first`` and its
    end in ``last``, every sample of it free in ``last``, ≥ ``min_move`` samples (a hole released inside
    the run, or a block with a held piece left in it, is no front).  The jump: the front and what lies behind it translated m = (arc length − ``margin``)
    samples along the arc, the m samples freed behind it filled with copies of the plateau's sample
    most at rest (the least |θ̇| + |w| [rad/s + A] in the plateau, the run of joint b's free samples
    next to the front, its samples not beside a held one), m held samples of the arc dropped: the ZOH recursion is the same at every
    sample of a uniform grid, so the translated piece meets it; where it joins the copies and the
    arc, the states (rest on both sides) meet it to the plateau's rest, and the start is projected
    onto the equalities A z = b (the least 2-norm correction, z in [A, rad, rad/s]: one sparse
    factorisation of A Aᵀ; None where A Aᵀ is singular).  Only joint b is moved."""
    N, n = sqp.N, sqp.n
    if not sqp.p.uniform:
        return None
    best = None
    for b in range(n):
        free = last[:, b] == 0
        for sg in (1, -1):  # (a run: one bound, held at consecutive samples)
            r0, r1 = _runs(first[:, b] == sg), _runs(last[:, b] == sg)
            if not r0 or not r1:
                continue
            lo1, hi1 = max(r1, key=lambda r: r[1] - r[0])
            # (the run of ``first`` that overlaps the arc now the most)
            lo0, hi0 = max(r0, key=lambda r: min(r[1], hi1) - max(r[0], lo1))
            if min(hi0, hi1) < max(lo0, lo1):
                continue
            # (the samples of that run released since at one end: a front leaves the whole block
            # between the run's old end and the arc's free behind it; a hole released inside the run,
            # which splits it, or a block with a held piece left in it, is no front)
            left = lo1 - lo0 if lo1 > lo0 and free[lo0:lo1].all() else 0
            right = hi0 - hi1 if hi0 > hi1 and free[hi1 + 1:hi0 + 1].all() else 0
            if left >= min_move and abs(hi1 - hi0) <= 2:
                cand = (left, b, lo1, hi1, "left")
            elif right >= min_move and abs(lo1 - lo0) <= 2:
                cand = (right, b, lo1, hi1, "right")
            else:
                continue
            if best is None or cand[0] > best[0]:
                best = cand
    if best is None:
        return None
    _, b, lo, hi, side = best
    m = hi - lo + 1 - margin
    if m <= 0:
        return None
    Z = np.stack([s.W[:, b], s.TH[:, b], s.DTH[:, b]], axis=1)  # (N, 3): [w, θ, θ̇] of joint b
    held = last[:, b] != 0
    # (the plateau: the run of joint b's free samples next to the front, not past a held sample)
    if side == "left":
        c = lo - 1
        while c >= 0 and not held[c]:
            c -= 1
        behind = range(max(c + 1, 1), lo - 1)
    else:
        c = hi + 1
        while c < N and not held[c]:
            c += 1
        behind = range(hi + 2, min(c, N - 1))
    rest = [j for j in behind if not held[j - 1:j + 2].any()]
    if not rest:
        return None
    a = min(rest, key=lambda j: abs(Z[j, 2]) + abs(Z[j, 0]))
    Zn = Z.copy()
    if side == "left":  # (the front moves towards hi: [a, hi − m] to [a + m, hi], copies of a in [a, a + m))
        Zn[a + m:hi + 1] = Z[a:hi - m + 1]
        Zn[a:a + m] = Z[a]
    else:  # (towards lo: [lo + m, a] to [lo, a − m], copies of a in (a − m, a])
        Zn[lo:a - m + 1] = Z[lo + m:a + 1]
        Zn[a - m + 1:a + 1] = Z[a]
    from .banded_sqp import stacked_z
    from .sparse_lu import sparse_lu

    W, TH, DTH = s.W.copy(), s.TH.copy(), s.DTH.copy()
    W[:, b], TH[:, b], DTH[:, b] = Zn[:, 0], Zn[:, 1], Zn[:, 2]
    z = stacked_z(W, TH, DTH)
    A = sp.csr_matrix(sqp.Aeq)
    r = sqp.beq - A @ z
    lu = sparse_lu(sp.csc_matrix(A @ A.T))
    if lu is None:  # (A A^T singular: dependent equalities, no least-norm correction by it)
        return None
    z = z + A.T @ lu.solve(r)
    W, TH, DTH = sqp.split(z)
    return (W, TH, DTH), (f"a front jump (joint {b}'s held arc [{lo}, {hi}] released {m} samples at once "
                          f"from its {'first' if side == 'left' else 'last'} end)")


def _restart_with_jumps(problem, load, stage, W, TH, DTH, max_iterations: int,  # type: ignore[no-untyped-def]
                        curvature: np.ndarray | None = None):
    """:func:`restart`'s "exact-start" SQP, one run (:meth:`BandedSQP.solve`) whose iterations JUMP_AFTER,
    JUMP_AFTER + JUMP_EVERY, … (``on_iteration``) look for a front (:func:`front_jump`, from the first
    exactly solved subproblem's held θ bounds of that SQP to its last, which must be exact too); where
    one moved and the moved point's merit f + ν·violation (ν the SQP's at that iterate) is below the
    iterate's, the run ends and an SQP starts afresh from the moved point (its curvature still the
    first SQP's: recomputed at the moved point it took as many iterations, 36 / 23 at N = 100 / 200,
    at 3n derivative calls more), at most JUMP_MAX times; the run after the last jump has no test.
    Where no front moves the run is the walk's, bit for bit.  Returns (:func:`restart`'s tuple, the
    history), the tuple None where an SQP from a moved point stopped unconverged (the caller then
    walks from the escape point; the history, of every run, is counted).  ``curvature`` (N, 3n, 3n):
    the held curvature of the first SQP, given — the second-order test's at the saddle
    (:func:`lagrangian_hessian`'s blocks, :func:`check_and_escape`), 0.03 from the escape point: the same
    landings and iteration counts on stage I at N = 30 / 100 / 200 as the escape point's own, one Hessian
    (3n derivative calls) fewer — or None (computed at the first iterate)."""
    cls = _exact_start_sqp()
    hist: list[float] = []
    jumps: list[str] = []
    state, held = (W, TH, DTH), curvature
    while True:
        sqp = cls(problem, _ExactLoad(load), stage)
        sqp.held_theta = []
        if held is not None:  # (the test's at the saddle, or the first SQP's: not computed again)
            sqp.held_curvature = held
        budget = max_iterations - len(hist)
        found: list = []

        def look(s, k, nu, sqp=sqp, budget=budget, found=found):  # type: ignore[no-untyped-def]
            if k < JUMP_AFTER or (k - JUMP_AFTER) % JUMP_EVERY or k >= budget:
                return False
            exact = [h for h in sqp.held_theta if h is not None]
            if len(exact) < 2 or sqp.held_theta[-1] is None:
                return False
            jump = front_jump(sqp, s, exact[0], sqp.held_theta[-1])
            if jump is None:
                return False
            # (evaluated on a shallow copy of the load: its warm start — the last configurations, which
            # the next evaluation continues from — left as the walk's, so a refused jump leaves the walk
            # bit for bit)
            load_, sqp.load = sqp.load, _ExactLoad(copy.copy(sqp.load._inner))
            try:
                tr = sqp.evaluate(*jump[0])
            finally:
                sqp.load = load_
            if not tr.f + nu * tr.viol < s.f + nu * s.viol:  # (the jump did not help: the walk goes on)
                return False
            found.append(jump)
            return True

        s1, h, ok, why = sqp.solve(*state, max_iterations=budget,
                                   on_iteration=look if len(jumps) < JUMP_MAX else None)
        hist += h
        held = sqp.held_curvature
        if found:
            state, what = found[0]
            jumps.append(f"{what} at iteration {len(hist)}")
            continue
        if jumps and not ok:
            return None, hist
        return (s1, hist, ok, why + "".join(f"; after {w}" for w in jumps)), hist


def escape_step(sqp, s, v: np.ndarray, lam: float, nu: float, t0: float = STEP0, halvings: int = 12):  # type: ignore[no-untyped-def]
    """Along ±v (unit, on the face) from s: the largest t = t0 2^-k whose better sign lowers the merit
    φ = f + ν·violation by at least a quarter of the model's ½ t² |λ| (both signs tried at each t).
    Returns (state, t·sign) or (None, 0.0)."""
    dW, dTH, dDTH = sqp.split(v)
    phi0 = s.f + nu * s.viol
    t = t0
    for _ in range(halvings):
        best = None
        for sg in (1.0, -1.0):
            tr = sqp.evaluate(s.W + sg * t * dW, s.TH + sg * t * dTH, s.DTH + sg * t * dDTH)
            phi = tr.f + nu * tr.viol
            if phi <= phi0 + 0.25 * 0.5 * t * t * lam and (best is None or phi < best[0]):
                best = (phi, tr, sg * t)
        if best is not None:
            return best[1], best[2]
        t *= 0.5
    return None, 0.0


def check_and_escape(problem, load, sol, mode: str, accept=None, max_rounds: int = MAX_ROUNDS,  # type: ignore[no-untyped-def]
                     stage=None, hessian: str = "exact", restart_model: str | None = None):
    """The second-order test of the banded SQP's solution ``sol`` of ``problem`` and, with
    ``mode = "escape"``, the escape: step along the negative curvature, restart (:func:`restart`), test
    again, at most ``max_rounds`` rounds.  ``accept(sol) -> str | None``: the caller's after-the-fact
    checks of a candidate (None: accepted; else the reason it is refused).  ``restart_model``: :func:`restart`'s
    ``model`` (None: :data:`RESTART_MODEL`).  Returns (solution, report):
    the lower point where it is a KKT point that passed, else ``sol`` itself."""
    from .banded import build_banded_stage
    from .solution import assemble_solution

    report = SecondOrderReport(mode=mode)
    if mode == "off":
        report.verdict = "not checked"
        return sol, report
    if stage is None:
        stage = build_banded_stage(problem)
    W = sol.u / problem.motor.K_m
    best = sol
    report.loss_before_J = float(sol.energy.joule_J)
    for _round in range(max_rounds + 1):
        try:
            spec, sqp, s, nu = test_point(problem, load, stage, W, hessian=hessian)
        except SecondOrderFailure as exc:
            report.why = str(exc)
            if best is sol:
                report.verdict = "not checked"
                return sol, report
            break
        report.rounds.append({"smallest": spec.smallest,
                              "second": float(spec.values[1]) if spec.values.size > 1 else None,
                              "face_dim": spec.face_dim, "held_bounds": spec.held_bounds,
                              "held_rows": spec.held_rows, "method": spec.method})
        if not spec.saddle:
            if best is sol:
                report.verdict = "minimum"
            break
        if mode != "escape":
            report.verdict = "saddle"
            return sol, report
        if _round == max_rounds:
            report.why = f"still a saddle after {max_rounds} rounds"
            break
        tr, _t = escape_step(sqp, s, spec.vectors[:, 0], spec.smallest, nu)
        if tr is None:
            report.why = "no decrease along the negative curvature (a line search of 12 halvings)"
            break
        s2, hist, ok, why = restart(problem, load, stage, tr.W, tr.TH, tr.DTH, model=restart_model,
                                    curvature=getattr(sqp, "exact_curvature", None))
        if not ok and (restart_model or RESTART_MODEL) != "gauss-newton":
            # (the held curvature is a model choice: where its SQP fails, the planner's own model)
            s2, hist2, ok, why2 = restart(problem, load, stage, tr.W, tr.TH, tr.DTH, model="gauss-newton")
            why, hist = f"{why2} (the Gauss–Newton restart: the held-curvature one stopped, {why})", hist + hist2
        report.restart_iterations.append(len(hist))
        if not ok:
            report.why = f"the restart did not converge ({why})"
            break
        cand = assemble_solution(problem, stage, s2.W, load, iterations=len(hist), residual_history=hist,
                                 converged=True, method=sol.method)
        if cand.energy.joule_J >= best.energy.joule_J:
            report.why = "the restart came back no lower"
            break
        cand.coupled_energy = cand.energy
        cand.fixed_point_energy = sol.fixed_point_energy
        cand.notes = list(sol.notes) + [f"second-order escape: restarted SQP {why}"]
        cand.fixed_point_info = dict(sol.fixed_point_info)
        # (§6.4's check at T⁰ = 0 belongs to the stage, not to the point: the same α, ρ)
        cand.lipschitz_bound, cand.lipschitz_sampled_max = sol.lipschitz_bound, sol.lipschitz_sampled_max
        cand.spectral_radius, cand.observed_ratio = sol.spectral_radius, sol.observed_ratio
        cand.t_proc_s = sol.t_proc_s
        refused = accept(cand) if accept is not None else None
        if refused is not None:
            report.why = f"the lower point refused: {refused}"
            break
        best, W = cand, s2.W
    if best is not sol:
        report.verdict = "saddle: escaped"
        report.loss_after_J = float(best.energy.joule_J)
    elif not report.verdict:
        report.verdict = "saddle: kept"
    return best, report
