"""One joint's minimum-Joule-loss QP in banded form: the states are variables.

The condensed QP of :mod:`kamambare.optimise.qp` eliminates the motor's states, so its
matrices are dense N × N (lower-triangular Toeplitz maps F, G).  Here they stay variables
and the ZOH recursion (5.24)–(5.28) is an equality per sample, so every matrix is
block-banded and a factorisation costs O(N).  Per sample j = 1..N the variables are,
joint side and interleaved (index 3(j−1) + 0, 1, 2),

    z_j = [w_j, θ_j, θ̇_j]          w = u / K_m [A], θ [rad], θ̇ [rad/s]

and the problem of one joint (the same as the condensed one, same optimum):

    min_z  Σ_j ω_j (w_j + c_j)²                     c = r τ / K_m [A], ω_j = Δt_j / (t_f / N)
    s.t.   x_j = A_d x_(j−1) + r K_m B_d w_j        x = [θ, θ̇], x_0 = [θ_0, 0]   (ZOH; A_d, B_d
                                                    of interval j on a graded grid, ω_j ≠ 1 there)
           θ_N = θ̃,  t_f θ̇_N = 0,  θ_k = θ_k (via-points)                       (5.31)
           −I_max − c ≤ w ≤ I_max − c                                             (5.32)
           −V_max − R_a c ≤ R_a w + (K_b / r) θ̇ ≤ V_max − R_a c                   (5.33)
           θ̌ ≤ θ ≤ θ̂                                                              (5.34)

(A_d acts on the joint-side state as on the motor-side one: θ = r θ_m is a scaling.)
Joint-side θ̈(t_j⁻) = (r K_m w_j − B_m θ̇_j) / J_m is local in the sample.

Solving (:class:`BandedJointQP`): the matrices do not depend on T, only the linear
term and the bounds do.  A solve first tries the previous solve's active set: one
sparse KKT solve (the factor is kept per active set, so when the set has not changed
it is two triangular solves), accepted when the point is feasible and its multipliers
have the right signs — it is then the QP's unique optimum, exact to round-off.  Else
PIQP (an interior-point method whose sparse LDLᵀ is linear in N on this structure;
measured the fastest of what installs from PyPI, see docs/speed.md)
solves it, and the result is polished by the same exact KKT solve on PIQP's active set.

What a stage builds once and what an active set costs: the ZOH rows' CSC is written directly
(:func:`dynamics_rows`), a joint's A as COO triplets (its CSC, PIQP's and the coupled SQP's, at its
first use); the KKT matrix of an active set is [P Aᵀ; A 0]'s CSC with the active rows put in place
(:meth:`BandedJointQP.kkt_matrix`, no COO conversion), and the stage's joints share one store of
factors: two joints whose equality rows sit on the same samples (the swing's q1 and q3: terminal
rows only) have the same KKT matrix on the same active set, so one SuperLU factor serves both.
Each is tested equal, array for array, to the straightforward assembly
(``tests/optimise/test_banded_assembly.py``): SuperLU is given the same matrices, and the fixed
point's iterates are those of the code before, bit for bit.
"""

from __future__ import annotations

import functools
import threading
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..errors import LimitsError
from ..mechanics.motor import zoh, zoh_intervals
from .qp import JointSpec, StageProblem
from .sparse_lu import sparse_lu

#: Activity tolerance [A, V, rad] to read an active set from an interior-point solution.
ACTIVE_TOL = 1e-7
#: Primal tolerance [A, V, rad] and relative multiplier-sign tolerance of an exact KKT point of a
#: per-joint QP (the coupled SQP's own feasibility test is :data:`banded_sqp.FEAS_TOL`, a row measure).
KKT_POINT_TOL = 1e-9
INF = 1e30
#: KKT factorisations kept per joint: a store (:func:`shared_store`, shared by the stages of one
#: structure in a process, or a stage's own above SHARED_STORE_MAX_NZ) keeps the last FACTORS_KEPT × n
#: active sets' factors across those stages' joints (two joints with their equality rows on the same
#: samples have the same KKT matrix on the same active set), plus the K0 patterns.
FACTORS_KEPT = 8


@dataclass(frozen=True)
class JointDynamics:
    """The ZOH step on the joint-side state x = [θ, θ̇]: x_j = A x_(j−1) + b w_j (b = r K_m B_d)."""

    A: np.ndarray  # (2, 2); (N, 2, 2) on a graded grid (interval j's ZOH)
    b: np.ndarray  # (2,) [rad/A, rad/(s A)]; (N, 2) on a graded grid
    B_m_over_J_m: float  # [1/s]
    rKm_over_J_m: float  # [rad/(s² A)]
    Kb_over_r: float  # [V s/rad] joint side
    R_a: float
    #: the cost's weights Δt_j / (t_f / N) on a graded grid (None: uniform, no weights)
    weights: np.ndarray | None = None

    def cost_diag(self, N: int) -> np.ndarray:
        """The Hessian's diagonal on the w entries: 2 (uniform) or 2 ω_j."""
        return np.full(N, 2.0) if self.weights is None else 2.0 * self.weights

    def linear(self, c: np.ndarray) -> np.ndarray:
        """The cost's linear term on w: 2c (uniform) or 2 ω c."""
        if self.weights is None:
            return 2.0 * c
        return 2.0 * self.weights.reshape((-1,) + (1,) * (np.ndim(c) - 1)) * c

    def simulate(self, w: np.ndarray, theta0: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """θ, θ̇ at t_0..t_N and θ̈(t_j⁻) at t_1..t_N (joint side) under w (N,) [A], from rest.

        The recursion itself (O(N), exact), in Python floats: the same IEEE operations as on
        numpy's scalars, in the same order, without their per-operation dispatch."""
        N = w.shape[0]
        ts = [0.0] * (N + 1)
        vs = [0.0] * (N + 1)
        t, v = float(theta0), 0.0
        ts[0] = t
        if self.A.ndim == 3:  # a graded grid: each interval its own ZOH
            for j, ((a11, a12), (a21, a22)), (b1, b2), wj in zip(range(1, N + 1), self.A.tolist(),
                                                                 self.b.tolist(), w.tolist()):
                t, v = a11 * t + a12 * v + b1 * wj, a21 * t + a22 * v + b2 * wj
                ts[j] = t
                vs[j] = v
        else:
            (a11, a12), (a21, a22) = self.A.tolist()
            b1, b2 = self.b.tolist()
            for j, wj in enumerate(w.tolist(), 1):
                t, v = a11 * t + a12 * v + b1 * wj, a21 * t + a22 * v + b2 * wj
                ts[j] = t
                vs[j] = v
        th = np.array(ts)
        dth = np.array(vs)
        ddth = self.rKm_over_J_m * w - self.B_m_over_J_m * dth[1:]
        return th, dth, ddth


def joint_dynamics(problem: StageProblem) -> JointDynamics:
    m = problem.motor
    r = problem.r
    if problem.uniform:
        return _uniform_dynamics(m, float(problem.dt), float(r))
    A_d, B_d = zoh_intervals(m, problem.dts)
    return JointDynamics(A_d, r * m.K_m * B_d, m.B_m / m.J_m, r * m.K_m / m.J_m, m.K_b / r, m.R_a,
                         weights=problem.weights)


@functools.lru_cache(maxsize=16)
def _uniform_dynamics(m, dt: float, r: float) -> JointDynamics:  # type: ignore[no-untyped-def]
    """:func:`joint_dynamics` on a uniform grid: a function of the motor (a frozen dataclass: its
    numbers are the key), the step dt [s] and the ratio r, computed once for them in a process (the
    stages of a plan share a few: ≈ 50 µs a stage build at N = 100); its arrays read-only."""
    A_d, B_d = zoh(m, dt)
    dyn = JointDynamics(A_d.copy(), r * m.K_m * B_d, m.B_m / m.J_m, r * m.K_m / m.J_m, m.K_b / r, m.R_a)
    read_only((dyn.A, dyn.b))
    return dyn


def dynamics_rows(dyn: JointDynamics, N: int) -> tuple[sp.csc_matrix, np.ndarray]:
    """The 2N ZOH equalities on the interleaved z (3N,): rows x_j − A x_(j−1) − b w_j = [A x_0]_(j=1).

    Returns the matrix and the coefficient matrix of x_0 in the right side (2N, 2).  Its CSC is
    written directly, column by column (:func:`dynamics_rows_coo`'s canonical arrays, tested equal):
    w_j's column holds rows 2j, 2j+1 (−b); θ_j's and θ̇_j's their own row (1) and, below it, rows
    2j+2, 2j+3 (−A of interval j+1, A's zeros kept as entries)."""
    graded = dyn.A.ndim == 3
    j = np.arange(N)
    R = np.empty((N, 3, 3), np.int32)
    V = np.zeros((N, 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 0, 2] = 2 * j, 2 * j + 1, 0
    R[:, 1, 0], R[:, 2, 0] = 2 * j, 2 * j + 1
    R[:, 1:, 1] = (2 * j + 2)[:, None]
    R[:, 1:, 2] = (2 * j + 3)[:, None]
    V[:, 0, 0] = -(dyn.b[:, 0] if graded else dyn.b[0])
    V[:, 0, 1] = -(dyn.b[:, 1] if graded else dyn.b[1])
    V[:, 1:, 0] = 1.0
    An = dyn.A[1:] if graded else dyn.A[None]  # interval j+1's A acts on x_j
    V[:-1, 1, 1], V[:-1, 1, 2] = -An[:, 0, 0], -An[:, 1, 0]
    V[:-1, 2, 1], V[:-1, 2, 2] = -An[:, 0, 1], -An[:, 1, 1]
    keep = np.ones((N, 3, 3), bool)
    keep[:, 0, 2] = False
    keep[-1, 1:, 1:] = False
    indptr = np.zeros(3 * N + 1, np.int32)
    np.cumsum(keep.sum(axis=2).reshape(-1), out=indptr[1:])
    M = sp.csc_matrix((V[keep], R[keep], indptr), shape=(2 * N, 3 * N))
    X0 = np.zeros((2 * N, 2))
    X0[0:2] = dyn.A[0] if graded else dyn.A
    return M, X0


def dynamics_rows_coo(dyn: JointDynamics, N: int) -> tuple[sp.csc_matrix, np.ndarray]:
    """:func:`dynamics_rows` built as one COO: the tested reference, kept for the tests only
    (tests/optimise/test_banded_assembly.py; no production path calls it)."""
    rows, cols, vals = [], [], []
    j = np.arange(N)
    graded = dyn.A.ndim == 3
    for k in range(2):
        a_t = dyn.A[1:, k, 0] if graded else np.full(N - 1, dyn.A[k, 0])  # interval j's A acts on x_(j−1)
        a_v = dyn.A[1:, k, 1] if graded else np.full(N - 1, dyn.A[k, 1])
        bk = dyn.b[:, k] if graded else np.full(N, dyn.b[k])
        r_ = 2 * j + k
        rows += [r_, r_]
        cols += [3 * j + 1 + k, 3 * j]
        vals += [np.ones(N), -bk]
        rr = r_[1:]
        rows += [rr, rr]
        cols += [3 * (j[1:] - 1) + 1, 3 * (j[1:] - 1) + 2]
        vals += [-a_t, -a_v]
    M = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(2 * N, 3 * N))
    X0 = np.zeros((2 * N, 2))
    X0[0:2] = dyn.A[0] if graded else dyn.A
    return M, X0


def _kkt_coo(pdiag_w: np.ndarray, E: tuple, m: int) -> sp.csc_matrix:
    """[P Eᵀ; E 0] from E's COO triplets (m rows on the 3N z columns), P = diag on the w columns."""
    n3 = 3 * pdiag_w.size
    er, ec, ev = E
    rows = np.concatenate([np.arange(0, n3, 3), n3 + er, ec])
    cols = np.concatenate([np.arange(0, n3, 3), ec, n3 + er])
    vals = np.concatenate([pdiag_w, ev, ev])
    return sp.csc_matrix((vals, (rows, cols)), shape=(n3 + m, n3 + m))


def _append_rows(k0: tuple, n3: int, xr: np.ndarray, xc: np.ndarray, xv: np.ndarray):  # type: ignore[no-untyped-def]
    """The canonical CSC arrays (indptr, indices, data) of the symmetric KKT matrix k0 = (indptr,
    indices, data, each entry's column) bordered by new last rows and columns: row r (0, 1, …) has
    the entries xv at the z columns xc (< n3).  In a z column the new entries' rows are below every
    row of k0, so they go at the column's end (by row); the new columns are the rows' own entries
    (xr ascending and, within a row, xc ascending, as the callers give them)."""
    indptr0, indices0, data0, col0 = k0
    n0 = indptr0.size - 1
    m_x = int(xr[-1]) + 1
    o = np.lexsort((xr, xc))  # the z columns' new entries by column, then row
    xs = xc[o]
    add = np.zeros(n0 + 1, np.intp)
    np.cumsum(np.bincount(xc, minlength=n3), out=add[1:n3 + 1])
    add[n3 + 1:] = add[n3]
    nnz0, nx = data0.size, xr.size
    data = np.empty(nnz0 + 2 * nx)
    indices = np.empty(nnz0 + 2 * nx, indices0.dtype)
    pos0 = np.arange(nnz0) + add[col0]
    data[pos0] = data0
    indices[pos0] = indices0
    posx = indptr0[xs + 1] + np.arange(nx)
    data[posx] = xv[o]
    indices[posx] = n0 + xr[o]
    data[nnz0 + nx:] = xv
    indices[nnz0 + nx:] = xc
    indptr = np.empty(n0 + m_x + 1, indptr0.dtype)
    indptr[:n0 + 1] = indptr0 + add
    np.cumsum(np.bincount(xr, minlength=m_x), out=indptr[n0 + 1:])
    indptr[n0 + 1:] += indptr[n0]
    return indptr, indices, data


def _coo_of(M: sp.csc_matrix) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rows, cols, values) of a CSC matrix in its own order (``M.tocoo()``'s, explicit zeros kept)."""
    return (M.indices.copy(), np.repeat(np.arange(M.shape[1], dtype=M.indices.dtype), np.diff(M.indptr)),
            M.data.copy())


@dataclass
class BandedSolution:
    """One solve: z (3N,) interleaved, w/θ/θ̇ views, multipliers of the equalities (y) and
    of the inequality groups (z_v voltage, z_w current box, z_th window box; > 0 upper
    active, < 0 lower active), the active set (−1, 0, +1 per row), status, exact flag."""

    z: np.ndarray
    y: np.ndarray
    z_v: np.ndarray
    z_w: np.ndarray
    z_th: np.ndarray
    active: tuple[np.ndarray, np.ndarray, np.ndarray]
    status: str
    iterations: int
    polished: bool = False

    @property
    def w(self) -> np.ndarray:
        return self.z[0::3]

    @property
    def theta(self) -> np.ndarray:
        return self.z[1::3]

    @property
    def dtheta(self) -> np.ndarray:
        return self.z[2::3]


@dataclass
class BandedJointQP:
    """One joint's banded QP (built once per stage; re-solved for each T)."""

    spec: JointSpec
    problem: StageProblem
    dyn: JointDynamics
    stage: str = ""
    eps_abs: float = 1e-10
    max_iter: int = 200
    _last_active: tuple | None = field(default=None, repr=False)
    _piqp: object = field(default=None, repr=False)
    kkt_shortcuts: int = 0
    piqp_solves: int = 0
    rows: tuple | None = field(default=None, repr=False)  # dynamics_rows(dyn, N) (+ COO), shared by the stage's joints
    #: the KKT factors by (equality samples, active set), shared by the stage's joints (:class:`BandedStage`)
    factor_cache: dict | None = field(default=None, repr=False)
    #: held for every insertion into and eviction from ``factor_cache`` (its store's lock: the stages of
    #: one structure in a process share the store, and a Dask worker's threads may solve two at once)
    factor_lock: Any = field(default_factory=threading.Lock, repr=False)
    factors_kept: int = FACTORS_KEPT
    _plans: dict = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        N = self.problem.N
        # the first solve tries "no inequality active" (one KKT solve) before PIQP
        self._last_active = (np.zeros(N, np.int8), np.zeros(N, np.int8), np.zeros(N, np.int8))
        js = self.spec
        rows = dynamics_rows(self.dyn, N) if self.rows is None else self.rows
        Md, X0 = rows[0], rows[1]
        # the ZOH rows' COO triplets (Md's CSC order, explicit zeros kept), shared by the stage's joints
        Mcoo = rows[2] if len(rows) > 2 else _coo_of(Md)
        x0 = np.array([js.theta0, 0.0])
        extra_r, extra_c, extra_v, rhs_extra = [], [], [], []
        r_ = 0
        # terminal rest and via-points (5.31): θ_N = θ̃, t_f θ̇_N = 0, θ_k = value
        extra_r += [r_, r_ + 1]
        extra_c += [3 * (N - 1) + 1, 3 * (N - 1) + 2]
        extra_v += [1.0, self.problem.t_f]
        rhs_extra += [js.theta_target, 0.0]
        r_ += 2
        fixed = {N - 1}
        for k, value in js.via_points:
            extra_r.append(r_)
            extra_c.append(3 * (k - 1) + 1)
            extra_v.append(1.0)
            rhs_extra.append(value)
            fixed.add(k - 1)
            r_ += 1
        # A = [Md; E] as COO triplets: Md's entries, then E's rows below them (no entry twice); its
        # CSC (``A``, PIQP's and the coupled SQP's) is built from them at its first use
        self._A_coo = (np.concatenate([Mcoo[0], Md.shape[0] + np.asarray(extra_r, Mcoo[0].dtype)]),
                       np.concatenate([Mcoo[1], np.asarray(extra_c, Mcoo[1].dtype)]),
                       np.concatenate([Mcoo[2], extra_v]))
        self._A_shape = (Md.shape[0] + r_, 3 * N)
        self.b = np.concatenate([X0 @ x0, rhs_extra])
        self.n_eq = self._A_shape[0]
        # the KKT matrices of two joints whose equality rows sit on the same samples are equal
        # (the ZOH rows, the terminal rows' t_f and the cost are the stage's): their factors are shared
        self._eq_key = tuple(int(k) for k, _ in js.via_points)
        if self.factor_cache is None:
            self.factor_cache = {}
        # a window row at a sample an equality fixes cannot bind on its own: leave it out of active sets
        self.th_free = np.ones(N, bool)
        self.th_free[sorted(fixed)] = False

    @cached_property
    def A(self) -> sp.csc_matrix:
        """The equalities (2N ZOH rows, terminal rows, via-points) on z, CSC (canonical)."""
        r, c, v = self._A_coo
        return sp.csc_matrix((v, (r, c)), shape=self._A_shape)

    @cached_property
    def G(self) -> sp.csc_matrix:
        """The voltage rows R_a w_j + (K_b / r) θ̇_j, CSC (N, 3N)."""
        N = self.N
        j = np.arange(N)
        return sp.csc_matrix((np.concatenate([np.full(N, self.dyn.R_a), np.full(N, self.dyn.Kb_over_r)]),
                              (np.concatenate([j, j]), np.concatenate([3 * j, 3 * j + 2]))), shape=(N, 3 * N))

    @cached_property
    def P(self) -> sp.csc_matrix:
        """The cost's Hessian (diagonal on the w entries), CSC (3N, 3N)."""
        N = self.N
        pdiag = np.zeros(3 * N)
        pdiag[0::3] = self.dyn.cost_diag(N)
        nzd = np.flatnonzero(pdiag)  # (sp.diags(pdiag, format="csc") keeps these only: the same matrix)
        return sp.csc_matrix((pdiag[nzd], nzd, np.searchsorted(nzd, np.arange(3 * N + 1))), shape=(3 * N, 3 * N))

    @property
    def N(self) -> int:
        return self.problem.N

    # --- data depending on T -------------------------------------------------------------
    def c_of(self, tau: np.ndarray) -> np.ndarray:
        return self.problem.r * np.asarray(tau, float) / self.problem.motor.K_m

    def bounds(self, c: np.ndarray):  # type: ignore[no-untyped-def]
        """(q, h_l, h_u, x_l, x_u) of PIQP's form for c (N,)."""
        N, js, V, Ra = self.N, self.spec, self.problem.vmax, self.dyn.R_a
        q = np.zeros(3 * N)
        q[0::3] = self.dyn.linear(c)
        h_l = -V - Ra * c
        h_u = V - Ra * c
        x_l = np.full(3 * N, -INF)
        x_u = np.full(3 * N, INF)
        x_l[0::3] = -js.I_max - c
        x_u[0::3] = js.I_max - c
        x_l[1::3] = js.theta_min
        x_u[1::3] = js.theta_max
        return q, h_l, h_u, x_l, x_u

    # --- exact KKT solve on an active set --------------------------------------------------
    def _active_rows(self, iv: np.ndarray, iw: np.ndarray, it: np.ndarray):  # type: ignore[no-untyped-def]
        """The active rows' entries (row r counted from the first active row, column of z, value):
        voltage rows (iv, two entries each), then the unit rows of w_iw and of θ_it."""
        xr = np.concatenate([np.repeat(np.arange(iv.size), 2), iv.size + np.arange(iw.size + it.size)])
        xc = np.concatenate([np.stack([3 * iv, 3 * iv + 2], axis=1).reshape(-1), 3 * iw, 3 * it + 1])
        xv = np.concatenate([np.tile([self.dyn.R_a, self.dyn.Kb_over_r], iv.size), np.ones(iw.size + it.size)])
        return xr, xc, xv

    def kkt_matrix_coo(self, iv: np.ndarray, iw: np.ndarray, it: np.ndarray) -> sp.csc_matrix:
        """K = [P Eᵀ; E 0], E = [A; voltage rows iv; unit rows of w_iw and θ_it], built as one COO:
        the tested reference :meth:`kkt_matrix` is checked equal to, array for array, kept for the
        tests only (no production path calls it; it shares ``_active_rows`` with :meth:`kkt_matrix`,
        so the tests also check both against an assembly of their own)."""
        xr, xc, xv = self._active_rows(iv, iw, it)
        E = (np.concatenate([self._A_coo[0], self.n_eq + xr]), np.concatenate([self._A_coo[1], xc]),
             np.concatenate([self._A_coo[2], xv]))
        return _kkt_coo(self.dyn.cost_diag(self.N), E, self.n_eq + iv.size + iw.size + it.size)

    def _kkt0(self):  # type: ignore[no-untyped-def]
        """[P Aᵀ; A 0] (no inequality active) in canonical CSC, with each entry's column, kept in the
        shared factor store for the joints of these equality rows: the stage's [P A₀ᵀ; A₀ 0] (A₀ the
        ZOH and terminal rows, the same for every joint: one COO conversion a stage) with this
        joint's via-point rows — the last rows of A — put in place as :meth:`kkt_matrix` puts
        active rows."""
        k0 = self.factor_cache.get((self._eq_key, "K0"))
        if k0 is None:
            k00 = self.factor_cache.get(((), "K0"))
            if k00 is None:
                n_a0 = self._A_coo[0].size - len(self._eq_key)  # A₀'s entries: all but the via rows'
                K = _kkt_coo(self.dyn.cost_diag(self.N), tuple(x[:n_a0] for x in self._A_coo),
                             self.n_eq - len(self._eq_key))
                col = np.repeat(np.arange(K.shape[1], dtype=K.indices.dtype), np.diff(K.indptr))
                with self.factor_lock:
                    k00 = self.factor_cache.setdefault(((), "K0"), (K.indptr, K.indices, K.data, col))
            if not self._eq_key:
                return k00
            nv = len(self._eq_key)
            xc = 3 * (np.asarray(self._eq_key, np.intp) - 1) + 1
            indptr, indices, data = _append_rows(k00, 3 * self.N, np.arange(nv), xc, np.ones(nv))
            col = np.repeat(np.arange(indptr.size - 1, dtype=indices.dtype), np.diff(indptr))
            with self.factor_lock:
                k0 = self.factor_cache.setdefault((self._eq_key, "K0"), (indptr, indices, data, col))
        return k0

    def kkt_matrix(self, iv: np.ndarray, iw: np.ndarray, it: np.ndarray) -> sp.csc_matrix:
        """K = [P Eᵀ; E 0] on the active set (iv, iw, it): :meth:`kkt_matrix_coo`'s canonical CSC
        (the same arrays), from [P Aᵀ; A 0]'s CSC with the active rows' entries put in place
        (:func:`_append_rows`): no COO conversion and sort of the whole matrix per active set."""
        k0 = self._kkt0()
        n0 = 3 * self.N + self.n_eq
        if not (iv.size or iw.size or it.size):
            return sp.csc_matrix((k0[2], k0[1], k0[0]), shape=(n0, n0))
        xr, xc, xv = self._active_rows(iv, iw, it)
        indptr, indices, data = _append_rows(k0, 3 * self.N, xr, xc, xv)
        m = indptr.size - 1
        return sp.csc_matrix((data, indices, indptr), shape=(m, m))

    def _factor(self, key: tuple):  # type: ignore[no-untyped-def]
        cache = self.factor_cache
        ckey = (self._eq_key, key)
        f = cache.get(ckey)
        if f is None:
            av, aw, at = (np.frombuffer(k, dtype=np.int8) for k in key)
            N = self.N
            iv = np.flatnonzero(av)
            iw = np.flatnonzero(aw)
            it = np.flatnonzero(at)
            m = self.n_eq + iv.size + iw.size + it.size
            if m > 3 * N:
                return None
            K = self.kkt_matrix(iv, iw, it)
            lu = sparse_lu(K)  # None when singular: this active set does not define a point
            f = (lu, iv, iw, it)
            with self.factor_lock:  # (built outside it: another thread's factor of this set, if first, is kept)
                if ckey in cache:
                    return cache[ckey]
                if len(cache) >= self.factors_kept * max(1, len(self.problem.joints)) + 2:
                    for k in cache:  # the oldest factor goes (the K0 patterns stay)
                        if k[1] != "K0":
                            cache.pop(k)
                            break
                cache[ckey] = f
        return f

    def _plan(self, key: tuple, f: tuple):  # type: ignore[no-untyped-def]
        """What a KKT solve on the active set ``key`` (factor ``f``) needs beyond the factor and c:
        the right-hand side's part that does not depend on c (the equalities' b, the active rows'
        bounds), its slices and the active rows' signs, kept per joint for its last active sets
        (the factors themselves stay in the shared store, which alone bounds their memory)."""
        plan = self._plans.get(key)
        if plan is None:
            lu, iv, iw, it = f
            av, aw, at = (np.frombuffer(k, dtype=np.int8) for k in key)
            js, V = self.spec, self.problem.vmax
            n3 = 3 * self.N
            base = np.zeros(lu.shape[0])
            o = n3
            base[o:o + self.n_eq] = self.b
            o += self.n_eq
            sv = slice(o, o + iv.size)
            base[sv] = av[iv] * V
            o += iv.size
            sw = slice(o, o + iw.size)
            base[sw] = aw[iw] * js.I_max
            o += iw.size
            base[o:o + it.size] = np.where(at[it] > 0, js.theta_max, js.theta_min)
            sgn = np.concatenate([av[iv], aw[iw], at[it]])
            plan = (base, sv, sw, sgn)
            if len(self._plans) >= self.factors_kept:
                self._plans.pop(next(iter(self._plans)))
            self._plans[key] = plan
        return plan

    def kkt_point(self, c: np.ndarray, active) -> BandedSolution | None:  # type: ignore[no-untyped-def]
        """The exact KKT point with the rows of ``active`` at their bounds; None unless it is
        primal feasible with multipliers of the right sign (then it is the QP's optimum)."""
        av, aw, at = active
        key = (av.astype(np.int8, copy=False).tobytes(), aw.astype(np.int8, copy=False).tobytes(),
               at.astype(np.int8, copy=False).tobytes())
        f = self._factor(key)
        if f is None or f[0] is None:
            return None
        lu, iv, iw, it = f
        base, sv, sw, sgn = self._plan(key, f)
        dyn, js = self.dyn, self.spec
        N = self.problem.N
        n3 = 3 * N
        Ra = dyn.R_a
        rhs = base.copy()
        if dyn.weights is None:  # −2c, as −(2c) (the same floats)
            np.multiply(c, -2.0, out=rhs[0:n3:3])
        else:
            rhs[0:n3:3] = -dyn.linear(c)
        if iv.size:
            rhs[sv] -= Ra * c[iv]
        if iw.size:
            rhs[sw] -= c[iw]
        sol = lu.solve(rhs)
        z = sol[:n3]
        th = z[1::3]
        # primal feasibility of every row (one reduction a group, two for the window), in A, V, rad
        wc = z[0::3] + c
        worst = max(float(np.abs(wc).max()) - js.I_max,
                    float(np.abs(Ra * wc + dyn.Kb_over_r * z[2::3]).max()) - self.problem.vmax,
                    js.theta_min - float(th.min()), float(th.max()) - js.theta_max)
        if not worst <= KKT_POINT_TOL:  # (also False for NaN)
            return None
        lam = sol[n3:]
        n_eq = self.n_eq
        y = lam[:n_eq]
        z_v = np.zeros(N)
        z_w = np.zeros(N)
        z_th = np.zeros(N)
        if sgn.size:
            ineq = lam[n_eq:]
            o = n_eq
            z_v[iv] = lam[o:o + iv.size]
            o += iv.size
            z_w[iw] = lam[o:o + iw.size]
            o += iw.size
            z_th[it] = lam[o:o + it.size]
            # signs: z > 0 on an upper-active row, < 0 on a lower-active one
            if float((sgn * ineq).min()) < -KKT_POINT_TOL * (1.0 + float(np.abs(ineq).max())):
                return None
        return BandedSolution(z, y, z_v, z_w, z_th, (av.copy(), aw.copy(), at.copy()), "SOLVED", 0, polished=True)

    # --- PIQP ----------------------------------------------------------------------------
    def _piqp_solve(self, c: np.ndarray, drop: tuple[str, ...] = ()):  # type: ignore[no-untyped-def]
        import piqp

        q, h_l, h_u, x_l, x_u = self.bounds(c)
        if drop:
            if "current" in drop:
                x_l[0::3], x_u[0::3] = -INF, INF
            if "voltage" in drop:
                h_l[:], h_u[:] = -INF, INF
            if "position window" in drop:
                x_l[1::3], x_u[1::3] = -INF, INF
            solver = piqp.SparseSolver()
            _settings(solver, self.eps_abs, self.max_iter)
            solver.setup(self.P, q, self.A, self.b, self.G, h_l, h_u, x_l, x_u)
            return solver, solver.solve()
        if self._piqp is None:
            solver = piqp.SparseSolver()
            _settings(solver, self.eps_abs, self.max_iter)
            solver.setup(self.P, q, self.A, self.b, self.G, h_l, h_u, x_l, x_u)
            self._piqp = solver
        else:
            solver = self._piqp
            solver.update(c=q, h_l=h_l, h_u=h_u, x_l=x_l, x_u=x_u)
        self.piqp_solves += 1
        return solver, solver.solve()

    def active_from(self, c: np.ndarray, z: np.ndarray, zv: np.ndarray, zw: np.ndarray, zth: np.ndarray):  # type: ignore[no-untyped-def]
        """Active set (−1/0/+1 per row) read from an (interior-point) primal-dual point."""
        _, h_l, h_u, x_l, x_u = self.bounds(c)
        gv = self.G @ z

        def side(val, lo, hi, mult):  # type: ignore[no-untyped-def]
            scale = 1.0 + float(np.abs(mult).max()) if mult.size else 1.0
            up = (hi - val <= ACTIVE_TOL) | (mult > 1e-7 * scale)
            lo_ = ((val - lo <= ACTIVE_TOL) | (mult < -1e-7 * scale)) & ~up
            return up.astype(np.int8) - lo_.astype(np.int8)

        av = side(gv, h_l, h_u, zv)
        aw = side(z[0::3], x_l[0::3], x_u[0::3], zw)
        at = side(z[1::3], x_l[1::3], x_u[1::3], zth) * self.th_free
        return av, aw, at.astype(np.int8)

    def solve(self, tau: np.ndarray, polish: bool = True) -> BandedSolution:
        """The QP for joint-side loads τ (N,) [N m]: exact (see the module docstring).
        ``polish`` is accepted for the condensed QP's signature; the result is always exact
        when an active set is found, PIQP's own point otherwise."""
        c = self.c_of(tau)
        if self._last_active is not None:
            s = self.kkt_point(c, self._last_active)
            if s is not None:
                self.kkt_shortcuts += 1
                return s
        solver, status = self._piqp_solve(c)
        name = str(status).split(".")[-1]
        if name != "PIQP_SOLVED":
            self._last_active = None
            raise self.diagnose(c)
        res = solver.result
        zv = res.z_u - res.z_l
        zw = (res.z_bu - res.z_bl)[0::3]
        zth = (res.z_bu - res.z_bl)[1::3]
        active = self.active_from(c, res.x, zv, zw, zth)
        s = self.kkt_point(c, active)
        if s is None:
            s = BandedSolution(res.x.copy(), res.y.copy(), zv, zw, zth, active, "SOLVED", int(res.info.iter))
        else:
            s.iterations = int(res.info.iter)
        self._last_active = s.active if s.polished else None
        return s

    def diagnose(self, c: np.ndarray) -> LimitsError:
        """A LimitsError naming the stage, the joint and the binding limit group(s)."""
        from .qp import LIMIT_GROUPS

        def feasible(drop):  # type: ignore[no-untyped-def]
            _, st = self._piqp_solve(c, drop)
            return str(st).split(".")[-1] == "PIQP_SOLVED"

        js = self.spec
        binding = [g for g in LIMIT_GROUPS if feasible((g,))]
        if binding:
            limit = " or ".join(binding)
        else:
            pairs = [(a, b) for k, a in enumerate(LIMIT_GROUPS) for b in LIMIT_GROUPS[k + 1:] if feasible((a, b))]
            limit = " or ".join(f"{a} and {b}" for a, b in pairs) if pairs else \
                "current and voltage and position window"
        bounds = f"I_max {js.I_max} A, V_max {self.problem.vmax:.4g} V, " \
                 f"window [{js.theta_min:.4g}, {js.theta_max:.4g}] rad"
        return LimitsError(
            f"no motion to target {js.theta_target:.6g} rad in t_f={self.problem.t_f:.6g} s meets the "
            f"{limit} limit ({bounds})", stage=self.stage or None, joint=js.name, limit=limit)


def _settings(solver, eps_abs: float, max_iter: int) -> None:  # type: ignore[no-untyped-def]
    s = solver.settings
    s.eps_abs = eps_abs
    s.eps_rel = 0.0
    s.max_iter = max_iter
    s.verbose = False


@dataclass
class BandedStage:
    """A stage's banded QPs, one per joint (what :func:`build_banded_stage` returns).
    ``store``: the numeric objects that depend on the stage's structure only (:func:`shared_store`),
    shared by the stages of that structure in a process; None: the stage's own (large N)."""

    problem: StageProblem
    dyn: JointDynamics
    qps: list[BandedJointQP]
    store: dict | None = None

    def kept(self, name: str, build):  # type: ignore[no-untyped-def]
        """``build()``, computed once for the stages of this structure in a process (kept in
        :attr:`store` under ``name``, :func:`store_kept`): for what depends on the structure only
        (:func:`shared_store`'s key: the same matrices, so the same floats), e.g. the coupled SQP's
        equalities and their products.  Without a store, ``build()`` itself each call."""
        return build() if self.store is None else store_kept(self.store, name, build)

    def solve_all(self, T: np.ndarray) -> list[BandedSolution]:
        return [qp.solve(T[:, b]) for b, qp in enumerate(self.qps)]

    def trajectory(self, W: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """θ, θ̇ (N+1, n) and θ̈ (N, n) joint side from W (N, n) by the ZOH recursion."""
        N, n = W.shape
        th = np.empty((N + 1, n))
        dth = np.empty((N + 1, n))
        ddth = np.empty((N, n))
        for b, js in enumerate(self.problem.joints):
            th[:, b], dth[:, b], ddth[:, b] = self.dyn.simulate(W[:, b], js.theta0)
        return th, dth, ddth

    def trajectory_of(self, sols: list[BandedSolution], W: np.ndarray | None = None,
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The same from the QPs' own states (they meet the recursion to round-off): no loop over N.
        ``W`` (N, n), if given, is filled with the QPs' w."""
        N, n = self.problem.N, len(sols)
        th = np.empty((N + 1, n))
        dth = np.empty((N + 1, n))
        th[0] = [js.theta0 for js in self.problem.joints]
        dth[0] = 0.0
        if W is None:
            W = np.empty((N, n))
        for b, s in enumerate(sols):
            z = s.z
            W[:, b] = z[0::3]
            th[1:, b] = z[1::3]
            dth[1:, b] = z[2::3]
        ddth = self.dyn.rKm_over_J_m * W - self.dyn.B_m_over_J_m * dth[1:]
        return th, dth, ddth


#: Bytes per sample and joint of a banded stage solve, and per sample and joint pair (the
#: coupled SQP's per-sample 3n × 3n blocks, the load's per-sample derivatives).  Measured
#: (benchmarks/bench_growth.py, slope of the peak RSS between N = 10³ and 10⁴): the swing's
#: coupled SQP (n = 3) 44 kB a sample, its fixed point 12 kB; these constants give 108 kB for
#: n = 3, a margin of ≈ 2.4 over the largest.  With the bordered repairs (≤ 16 dense columns of
#: 17N doubles, and their solves, kept per factorisation) the SQP's slope measured 64 kB a sample
#: (swing and stage I under the weld): a margin of ≈ 1.7.
BYTES_PER_SAMPLE_JOINT = 24_000
BYTES_PER_SAMPLE_PAIR = 4_000


def estimated_bytes(N: int, n: int) -> int:
    """Estimated peak memory [B] of one stage's banded solve (linear in N)."""
    return int(N * (BYTES_PER_SAMPLE_JOINT * n + BYTES_PER_SAMPLE_PAIR * n * n))


def available_bytes() -> int | None:
    """MemAvailable of this machine [B] (None where /proc/meminfo does not exist)."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


def check_memory(problem: StageProblem, available: int | None = None) -> None:
    """Refuse, before anything is allocated, a stage whose banded solve would not fit in memory."""
    from ..errors import InputError

    need = estimated_bytes(problem.N, len(problem.joints))
    have = available_bytes() if available is None else available
    if have is not None and need > have:
        raise InputError(
            f"N = {problem.N} needs an estimated {need:,} B ({need / 2**30:.1f} GiB) for this stage's "
            f"{len(problem.joints)} joints, more than the {have / 2**30:.1f} GiB available; lower N",
            key="optimizer.N", stage=problem.name)


#: Stores of :func:`shared_store` kept in a process (the last SHARED_STORES_KEPT structures), for
#: stages of at most SHARED_STORE_MAX_NZ variables 3nN (above, a stage's factors are its own: the
#: large-N solves keep their memory as before).  banded_sqp's SQP_PATTERNS_MAX_NZ is this bound
#: (imported).  SHARED_STORE_STATS: the stores built and found again since the last
#: :func:`clear_shared_stores`.
SHARED_STORES_KEPT = 8
#: The ZOH rows (:func:`dynamics_rows`, with their COO triplets) of a stage kept in its store for the
#: next stage of its structure (read-only: the joints' QPs copy what they build from them), not built
#: again (functions of the store's key only: N and the ZOH step).  False: each stage builds its own
#: (the reference, tested equal).
KEEP_DYNAMICS_ROWS = True
SHARED_STORE_MAX_NZ = 6000
SHARED_STORE_STATS = {"built": 0, "reused": 0}
_shared_stores: dict[tuple, dict] = {}
_shared_lock = threading.Lock()


def structure_key(problem: StageProblem, dyn: JointDynamics) -> tuple:
    """What every KKT matrix of a stage's joint QPs and the coupled SQP's equalities are functions of:
    N, t_f (the terminal rows' t_f θ̇_N), the ZOH step (A, b, of each interval on a graded grid), the
    cost's weights, R_a and K_b/r (the voltage rows) and each joint's via-point samples, in order (the
    equality rows' places).  Not the targets, windows, bounds or loads: those are right-hand sides."""
    w = None if dyn.weights is None else np.asarray(dyn.weights, float).tobytes()
    return (int(problem.N), float(problem.t_f), float(dyn.R_a), float(dyn.Kb_over_r),
            np.asarray(dyn.A, float).shape, np.asarray(dyn.A, float).tobytes(), np.asarray(dyn.b, float).tobytes(), w,
            tuple(tuple(int(k) for k, _ in js.via_points) for js in problem.joints))


def shared_store(problem: StageProblem, dyn: JointDynamics) -> dict | None:
    """The store of the stages of this structure (:func:`structure_key`) in this process: ``factors``,
    the joint QPs' KKT factors by (equality samples, active set) — the factor of one matrix, computed
    once (SuperLU is deterministic: the same floats as a factorisation of its own) — and ``kept``
    (:meth:`BandedStage.kept`).  A plan's stages of one structure (its swings at one N and t_f, the
    fixed point's and the SQP's stages of one problem, a stage solved again) then factorise the
    T = 0 QPs' KKT matrix once.  None above SHARED_STORE_MAX_NZ variables."""
    if 3 * len(problem.joints) * problem.N > SHARED_STORE_MAX_NZ:
        return None
    return lru_fetch(_shared_stores, structure_key(problem, dyn), _shared_lock,
                     lambda: {"factors": {}, "kept": {}, "lock": threading.Lock()},
                     SHARED_STORES_KEPT, SHARED_STORE_STATS)


def lru_fetch(cache: dict, key, lock, build, capacity: int, stats: dict):  # type: ignore[no-untyped-def]
    """The value of a process-wide cache at ``key``, moved to its most recent end (``stats["reused"]``
    counted); else ``build()``'s, inserted, the least recent evicted beyond ``capacity``
    (``stats["built"]``).  All under ``lock``, the build too: two threads never build one key twice."""
    with lock:
        value = cache.pop(key, None)
        if value is None:
            value = build()
            stats["built"] += 1
            while len(cache) >= capacity:
                cache.pop(next(iter(cache)))
        else:
            stats["reused"] += 1
        cache[key] = value
    return value


def store_kept(store: dict, name: str, build):  # type: ignore[no-untyped-def]
    """``store["kept"][name]``, ``build()`` where absent (:func:`shared_store`'s stores; built outside
    the store's lock: two threads may build it, the first one's is kept).  The value is shared by the
    stages of the store's structure: read-only."""
    kept, lock = store["kept"], store["lock"]
    with lock:
        if name in kept:
            return kept[name]
    value = build()
    with lock:
        return kept.setdefault(name, value)


def read_only(arrays: tuple) -> tuple:
    """``arrays``, each flagged read-only (a value shared by the stages of one structure)."""
    for a in arrays:
        a.flags.writeable = False
    return arrays


def clear_shared_stores() -> None:
    """Empty the stores of :func:`shared_store` (the next stage of each structure builds its own) and
    reset SHARED_STORE_STATS."""
    with _shared_lock:
        _shared_stores.clear()
        SHARED_STORE_STATS.update(built=0, reused=0)


def build_banded_stage(problem: StageProblem) -> BandedStage:
    """Validate the problem, check its memory footprint, and build each joint's banded QP once."""
    problem.validate()
    check_memory(problem)
    dyn = joint_dynamics(problem)
    store = shared_store(problem, dyn)

    def build_rows() -> tuple:
        Md, X0 = dynamics_rows(dyn, problem.N)
        return Md, X0, _coo_of(Md)

    def shared_rows() -> tuple:  # (the store's: read-only, the joints' QPs copy what they build from them)
        rows = build_rows()
        read_only((rows[0].data, rows[0].indices, rows[0].indptr, rows[1], *rows[2]))
        return rows

    rows = (build_rows() if store is None or not KEEP_DYNAMICS_ROWS
            else store_kept(store, "dynamics_rows", shared_rows))
    cache: dict = {} if store is None else store["factors"]
    lock = threading.Lock() if store is None else store["lock"]
    return BandedStage(problem, dyn, [BandedJointQP(js, problem, dyn, stage=problem.name, rows=rows,
                                                    factor_cache=cache, factor_lock=lock)
                                      for js in problem.joints], store)
