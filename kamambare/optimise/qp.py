"""One joint's minimum-Joule-loss QP (thesis (5.29)–(5.37)), built once per stage.

Decision variable.  The thesis optimises U = [u_1..u_N], the net rotor torque
[N m].  For conditioning we optimise w = U / K_m [A] (the "net current"), so
that the armature current is  i = w + c  with  c = r T / K_m  (T the joint-side
load torques at t_1..t_N, r = joint/motor).  The problem of one joint is

    min_w  Σ_j ω_j (w_j + c_j)²        (= Joule loss / (R_a Δt) − const; ω_j = Δt_j / (t_f / N),
                                       1 on the uniform grid, :mod:`kamambare.optimise.time_grid`)
    s.t.   θ(t_N) = θ̃,  t_f θ̇(t_N) = 0,  θ(t_k) = θ_k (via-points)       (5.31)
           −I_max − c ≤ w ≤ I_max − c                                     (5.32)
           −V_max ≤ R_a (w + c) + K_b θ̇_m ≤ V_max   at t_1..t_N           (5.33)
           θ̌ ≤ θ(t_j) ≤ θ̂   at t_1..t_N                                  (5.34)

with θ = r θ_m = r (K_m F w + f x_0), θ̇_m = K_m G w + g x_0 (see
:mod:`kamambare.mechanics.motor`).  Angles, windows and targets are joint side [rad];
position rows are written joint side so all rows are O(1).  The matrices do not
depend on T; only the linear term and the bounds do.  :func:`build_joint_qp`
returns the matrices (:class:`JointQPMatrices`); :class:`JointQP` owns a
ProxSuite dense solver built once, updated with the T-dependent vectors and
warm-started from the previous solution.

The thesis's cost (5.30) with Q = 2R_a/K_m² I, H = 2R_a r/K_m² I, S = ... is
this objective times R_a/K_m² (it omits Δt, which only scales the cost).  Its
cross term sign matches i = (u + r τ)/K_m (5.12), not the printed (5.23).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError, JointLimitError, LimitsError
from ..mechanics.motor import MotorMaps, build_motor_maps
from ..robot.params import MotorParams
from .time_grid import UNIFORM, TimeGrid

#: Activity tolerance (in the rows' units: A, V, rad) used to read the active set.
ACTIVE_TOL = 1e-7


@dataclass(frozen=True)
class JointSpec:
    """One independent joint of a stage (joint side, SI).

    name: e.g. "leg2_q1".  theta0: start angle [rad] (the motion starts at rest).
    theta_target: θ̃ at t_f [rad].  theta_min / theta_max: window θ̌, θ̂ [rad].
    I_max: armature current bound [A].  via_points: ((k, θ_k), ...) with k a
    grid index 1..N−1 (time t_k = k Δt) and θ_k the joint angle there [rad].
    """

    name: str
    theta0: float
    theta_target: float
    theta_min: float
    theta_max: float
    I_max: float
    via_points: tuple[tuple[int, float], ...] = ()


@dataclass(frozen=True)
class StageProblem:
    """What one stage asks: per-joint specs, grid, motor and limits.

    total_current_cap: optional bound on Σ_joints |i_a(t_j)| [A] at every sample
    (the thesis's 14 A per stage / 7 A per swinging leg of §6.5).
    V_max: voltage bound [V]; None means motor.V_max.
    path_constraints: nonlinear rows g(θ_j) ≥ lower_j at the samples
    (:mod:`kamambare.optimise.path_constraint`; the gripper's clearance in a swing); the coupled
    SQPs impose them, the per-joint QPs of the fixed point cannot.
    """

    name: str
    joints: tuple[JointSpec, ...]
    N: int
    t_f: float
    motor: MotorParams
    r: float
    V_max: float | None = None
    total_current_cap: float | None = None
    path_constraints: tuple = ()
    #: the time grid (:mod:`kamambare.optimise.time_grid`): uniform, or graded in pieces
    grid: TimeGrid = UNIFORM

    @property
    def uniform(self) -> bool:
        return self.grid.uniform

    @property
    def dt(self) -> float:
        """Δt = t_f / N [s] of a uniform grid; a graded grid has no one Δt (use :attr:`dts`)."""
        if not self.grid.uniform:
            raise ValueError(f"stage {self.name!r} has a graded time grid: use dts, not dt")
        return self.t_f / self.N

    @property
    def dts(self) -> np.ndarray:
        """Δt_j [s], j = 1..N."""
        return self.grid.dts(self.t_f, self.N)

    @property
    def step(self) -> float | np.ndarray:
        """What the grid's users take: the scalar Δt of a uniform grid (the computations as they
        were), the (N,) Δt_j of a graded one."""
        return self.dt if self.grid.uniform else self.dts

    @property
    def weights(self) -> np.ndarray | None:
        """Δt_j / (t_f / N) (N,), the cost's weights; None on the uniform grid (no weights)."""
        return None if self.grid.uniform else self.dts / (self.t_f / self.N)

    @property
    def times(self) -> np.ndarray:
        """t_0..t_N [s]."""
        return self.grid.times(self.t_f, self.N)

    @property
    def vmax(self) -> float:
        return self.motor.V_max if self.V_max is None else float(self.V_max)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)

    def validate(self) -> None:
        """Raise InputError / JointLimitError for malformed or out-of-window requests."""
        if not (isinstance(self.N, (int, np.integer)) and self.N >= 2):
            raise InputError(f"N must be an integer >= 2, got {self.N!r}", stage=self.name)
        if not (np.isfinite(self.t_f) and self.t_f > 0):
            raise InputError(f"t_f must be positive, got {self.t_f!r}", stage=self.name)
        if not self.joints:
            raise InputError("a stage needs at least one independent joint", stage=self.name)
        self.grid.check(self.N, stage=self.name)
        if self.total_current_cap is not None and not self.total_current_cap > 0:
            raise InputError(f"total current cap must be > 0, got {self.total_current_cap}", stage=self.name)
        for js in self.joints:
            vals = (js.theta0, js.theta_target, js.theta_min, js.theta_max, js.I_max)
            if not all(np.isfinite(v) for v in vals):
                raise InputError("joint spec has a non-finite value", stage=self.name, joint=js.name)
            if not js.theta_min < js.theta_max:
                raise InputError(
                    f"empty window [{js.theta_min}, {js.theta_max}] rad", stage=self.name, joint=js.name
                )
            if not js.I_max > 0:
                raise InputError(f"I_max must be > 0, got {js.I_max}", stage=self.name, joint=js.name)
            for label, value in (("start", js.theta0), ("target", js.theta_target)):
                if not js.theta_min <= value <= js.theta_max:
                    raise JointLimitError(
                        f"{label} {value:.6g} rad outside the window "
                        f"[{js.theta_min:.6g}, {js.theta_max:.6g}] rad",
                        stage=self.name, joint=js.name, limit="position window",
                    )
            for k, value in js.via_points:
                if not (isinstance(k, (int, np.integer)) and 1 <= k <= self.N - 1):
                    raise InputError(f"via-point index {k!r} not in 1..{self.N - 1}", stage=self.name, joint=js.name)
                if not js.theta_min <= value <= js.theta_max:
                    raise JointLimitError(
                        f"via-point {value:.6g} rad at t={self.times[k]:.6g} s outside the window "
                        f"[{js.theta_min:.6g}, {js.theta_max:.6g}] rad",
                        stage=self.name, joint=js.name, limit="position window",
                    )


@dataclass(frozen=True)
class JointQPMatrices:
    """The T-independent data of one joint's QP (see the module docstring).

    Equalities A w = b; inequalities l(c) ≤ C w ≤ u(c) with C = [voltage rows
    (N); position rows (N)]; box l_box(c) ≤ w ≤ u_box(c) (the current).
    Bounds are affine in c = r T / K_m: l = l0 + Lc c, etc. (Lc = −R_a on the
    voltage rows, 0 on the position rows; −1 on the box).
    """

    spec: JointSpec
    maps: MotorMaps
    H: np.ndarray  # (N, N) = 2 I
    A: np.ndarray  # (n_eq, N)
    b: np.ndarray  # (n_eq,)
    C: np.ndarray  # (2N, N)
    l0: np.ndarray  # (2N,)
    u0: np.ndarray  # (2N,)
    Lc: np.ndarray  # (2N,) coefficient of c in both l and u
    Sth: np.ndarray  # (N, N) joint θ(t_1..t_N) = Sth w + sth
    sth: np.ndarray
    Sdth: np.ndarray  # joint θ̇ = Sdth w + sdth
    sdth: np.ndarray
    Sddth: np.ndarray  # joint θ̈(t_j⁻) = Sddth w + sddth
    sddth: np.ndarray
    V_max: float
    weights: np.ndarray | None = None  # Δt_j / (t_f / N) of a graded grid (H = 2 diag(weights)); None uniform

    @property
    def N(self) -> int:
        return self.maps.N

    def linear(self, c: np.ndarray) -> np.ndarray:
        """The cost's linear term: 2c (uniform), 2 ω c (graded: the cost Σ ω_j (w_j + c_j)²)."""
        return 2.0 * c if self.weights is None else 2.0 * self.weights * c

    def c_of(self, tau: np.ndarray) -> np.ndarray:
        """c = r τ / K_m [A] for joint-side torques τ (N,)."""
        return self.maps.r * np.asarray(tau, dtype=float) / self.maps.motor.K_m

    def bounds(self, c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(l, u, l_box, u_box) for the given c."""
        l = self.l0 + self.Lc * np.concatenate([c, np.zeros_like(c)])
        u = self.u0 + self.Lc * np.concatenate([c, np.zeros_like(c)])
        I = self.spec.I_max
        return l, u, -I - c, I - c

    def all_rows(self) -> np.ndarray:
        """The inequality rows stacked with the box: (3N, N) = [C; I]."""
        return np.vstack([self.C, np.eye(self.N)])


def build_joint_qp(spec: JointSpec, maps: MotorMaps, V_max: float) -> JointQPMatrices:
    """Build the matrices of one joint's QP from its spec and its motor maps."""
    N = maps.N
    m = maps.motor
    r, Km = maps.r, m.K_m
    x0 = np.array([spec.theta0 / r, 0.0])
    Sth = r * Km * maps.F
    sth = r * (maps.f @ x0)
    Sdth = r * Km * maps.G
    sdth = r * (maps.g @ x0)
    Sddth = r * Km * maps.Acc
    sddth = r * (maps.acc @ x0)
    rows = [Sth[N - 1], maps.t_f * Sdth[N - 1]]
    rhs = [spec.theta_target - sth[N - 1], -maps.t_f * sdth[N - 1]]
    for k, value in spec.via_points:
        rows.append(Sth[k - 1])
        rhs.append(value - sth[k - 1])
    A = np.array(rows)
    b = np.array(rhs)
    Cv = m.R_a * np.eye(N) + m.K_b * Km * maps.G
    vel_term = m.K_b * (maps.g @ x0)
    C = np.vstack([Cv, Sth])
    l0 = np.concatenate([-V_max - vel_term, spec.theta_min - sth])
    u0 = np.concatenate([V_max - vel_term, spec.theta_max - sth])
    Lc = np.concatenate([-m.R_a * np.ones(N), np.zeros(N)])
    weights = None if maps.dts is None else maps.dts / maps.dt
    H = 2.0 * np.eye(N) if weights is None else 2.0 * np.diag(weights)
    return JointQPMatrices(spec, maps, H, A, b, C, l0, u0, Lc,
                           Sth, sth, Sdth, sdth, Sddth, sddth, float(V_max), weights)


@dataclass
class QPSolution:
    """One solve: w (N,) [A], multipliers y (eq), z (inequalities then box), status."""

    w: np.ndarray
    y: np.ndarray
    z: np.ndarray
    status: str
    iterations: int
    polished: bool = False

    def u(self, K_m: float) -> np.ndarray:
        return K_m * self.w


class JointQP:
    """A ProxSuite dense QP of one joint, initialised once and re-solved for new T.

    ``solve(tau)`` updates only g and the bounds (they depend on T) and warm
    starts from the last solution.  After ProxSuite, the solution is polished
    by solving the KKT system of the identified active set exactly (so the
    equalities hold to round-off); if the polish is not consistent (a
    multiplier of the wrong sign or a violated row) the ProxSuite point is kept.
    """

    def __init__(self, mats: JointQPMatrices, stage: str = "", eps_abs: float = 1e-10,
                 max_iter: int = 1_000) -> None:
        from proxsuite import proxqp  # the condensed reference only: not imported on the banded path
        self.mats = mats
        self.stage = stage
        N = mats.N
        self._qp = proxqp.dense.QP(N, mats.A.shape[0], mats.C.shape[0], True)
        self._qp.settings.eps_abs = eps_abs
        self._qp.settings.eps_rel = 0.0
        self._qp.settings.max_iter = max_iter
        self._max_iter = max_iter
        self._initialised = False
        self._last: QPSolution | None = None

    def solve(self, tau: np.ndarray, polish: bool = True) -> QPSolution:
        from proxsuite import proxqp  # the condensed reference only: not imported on the banded path
        mats = self.mats
        c = mats.c_of(tau)
        g = mats.linear(c)
        l, u, lb, ub = mats.bounds(c)
        qp = self._qp
        if not self._initialised:
            qp.settings.initial_guess = proxqp.InitialGuess.EQUALITY_CONSTRAINED_INITIAL_GUESS
            qp.init(mats.H, g, mats.A, mats.b, mats.C, l, u, lb, ub)
            qp.solve()
            self._initialised = True
        else:
            qp.update(g=g, l=l, u=u, l_box=lb, u_box=ub)
            # The solver still holds the previous (unpolished) primal-dual point.
            qp.settings.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            qp.solve()
        res = qp.results
        status = str(res.info.status).split(".")[-1]
        if status == "PROXQP_MAX_ITER_REACHED" and res.info.pri_res < 1e-6:
            # slow but (nearly) primal feasible: one longer cold solve before calling it infeasible
            qp.settings.max_iter = 10 * self._max_iter
            qp.settings.initial_guess = proxqp.InitialGuess.EQUALITY_CONSTRAINED_INITIAL_GUESS
            qp.solve()
            qp.settings.max_iter = self._max_iter
            res = qp.results
            status = str(res.info.status).split(".")[-1]
        sol = QPSolution(res.x.copy(), res.y.copy(), res.z.copy(), status, int(res.info.iter))
        if status not in ("PROXQP_SOLVED",):
            # An infeasible or unsolved QP: find which limit binds and say so.
            self._initialised = False
            raise diagnose_infeasible(mats, c, self.stage)
        if polish:
            pol = polish_active_set(mats, c, sol)
            if pol is not None:
                sol = pol
        self._last = sol
        return sol


def enforce_equalities(mats: JointQPMatrices, w: np.ndarray) -> np.ndarray:
    """w moved the least (in the 2-norm) onto A w = b: the terminal rest and via-point
    conditions exact to round-off where a solver left them within its tolerance
    (ProxSuite's ε_abs = 1e-10).  A stage then ends exactly where the next one starts."""
    r = mats.A @ w - mats.b
    if not np.any(r):
        return w
    return w - mats.A.T @ np.linalg.solve(mats.A @ mats.A.T, r)


def active_masks(mats: JointQPMatrices, c: np.ndarray, w: np.ndarray, z: np.ndarray,
                 tol: float = ACTIVE_TOL) -> tuple[np.ndarray, np.ndarray]:
    """Boolean masks (lower-active, upper-active) over the 3N rows [C; I]."""
    l, u, lb, ub = mats.bounds(c)
    lo = np.concatenate([l, lb])
    hi = np.concatenate([u, ub])
    val = mats.all_rows() @ w
    scale = 1.0 + np.abs(z).max() if z.size else 1.0
    lower = (val - lo <= tol) | (z < -1e-9 * scale)
    upper = (hi - val <= tol) | (z > 1e-9 * scale)
    both = lower & upper
    lower &= ~both | (z < 0)
    upper &= ~both | (z >= 0)
    return lower, upper


def kkt_solve(mats: JointQPMatrices, c: np.ndarray, lower: np.ndarray, upper: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Solve the equality-constrained QP with the given rows held at their bounds.

    Returns (w, y, z) with H w + 2c + Aᵀ y + Cfullᵀ z = 0 (ProxSuite's sign
    convention: z > 0 on an upper-active row, z < 0 on a lower-active one).
    """
    N = mats.N
    l, u, lb, ub = mats.bounds(c)
    lo = np.concatenate([l, lb])
    hi = np.concatenate([u, ub])
    Cf = mats.all_rows()
    act = np.flatnonzero(lower | upper)
    E = np.vstack([mats.A, Cf[act]])
    e = np.concatenate([mats.b, np.where(upper[act], hi[act], lo[act])])
    m = E.shape[0]
    K = np.zeros((N + m, N + m))
    K[:N, :N] = mats.H
    K[:N, N:] = E.T
    K[N:, :N] = E
    rhs = np.concatenate([-mats.linear(c), e])
    sol = np.linalg.lstsq(K, rhs, rcond=None)[0] if m > N else np.linalg.solve(K, rhs)
    w = sol[:N]
    lam = sol[N:]
    y = lam[: mats.A.shape[0]]
    z = np.zeros(Cf.shape[0])
    z[act] = lam[mats.A.shape[0]:]
    return w, y, z


def polish_active_set(mats: JointQPMatrices, c: np.ndarray, sol: QPSolution) -> QPSolution | None:
    """Exact KKT solve on ProxSuite's active set; None if it is not consistent."""
    lower, upper = active_masks(mats, c, sol.w, sol.z)
    if int((lower | upper).sum()) + mats.A.shape[0] > mats.N:
        return None
    try:
        w, y, z = kkt_solve(mats, c, lower, upper)
    except np.linalg.LinAlgError:
        return None
    l, u, lb, ub = mats.bounds(c)
    lo = np.concatenate([l, lb])
    hi = np.concatenate([u, ub])
    val = mats.all_rows() @ w
    feas = np.all(val >= lo - 1e-9) and np.all(val <= hi + 1e-9)
    signs = np.all(z[lower] <= 1e-9) and np.all(z[upper] >= -1e-9)
    if not (feas and signs):
        return None
    return QPSolution(w, y, z, sol.status, sol.iterations, polished=True)


def _feasible(mats: JointQPMatrices, c: np.ndarray, drop: tuple[str, ...]) -> bool:
    """Is the joint's QP feasible with the limit groups ``drop`` removed?"""
    from proxsuite import proxqp  # the condensed reference only: not imported on the banded path
    N = mats.N
    l, u, lb, ub = mats.bounds(c)
    big = 1e12
    l, u, lb, ub = l.copy(), u.copy(), lb.copy(), ub.copy()
    if "current" in drop:
        lb[:], ub[:] = -big, big
    if "voltage" in drop:
        l[:N], u[:N] = -big, big
    if "position window" in drop:
        l[N:], u[N:] = -big, big
    qp = proxqp.dense.QP(N, mats.A.shape[0], mats.C.shape[0], True)
    qp.settings.eps_abs = 1e-9
    qp.settings.eps_rel = 0.0
    qp.settings.max_iter = 1_000
    qp.init(mats.H, mats.linear(c), mats.A, mats.b, mats.C, l, u, lb, ub)
    qp.solve()
    return str(qp.results.info.status).endswith("PROXQP_SOLVED")


LIMIT_GROUPS = ("current", "voltage", "position window")


def diagnose_infeasible(mats: JointQPMatrices, c: np.ndarray, stage: str) -> LimitsError:
    """A LimitsError naming the stage, the joint and the binding limit(s).

    The binding limit is the group (current, voltage, position window) whose
    removal alone restores feasibility; if none does, the pair that does
    ("current and voltage" means both bind together); else all three.
    """
    js = mats.spec
    binding = [g for g in LIMIT_GROUPS if _feasible(mats, c, (g,))]
    if binding:
        limit = " or ".join(binding)
    else:
        pairs = [(a, b) for k, a in enumerate(LIMIT_GROUPS) for b in LIMIT_GROUPS[k + 1:]
                 if _feasible(mats, c, (a, b))]
        limit = " or ".join(f"{a} and {b}" for a, b in pairs) if pairs else "current and voltage and position window"
    bounds = f"I_max {js.I_max} A, V_max {mats.V_max:.4g} V, " \
             f"window [{js.theta_min:.4g}, {js.theta_max:.4g}] rad"
    return LimitsError(
        f"no motion to target {js.theta_target:.6g} rad in t_f={mats.maps.t_f:.6g} s meets the "
        f"{limit} limit ({bounds})",
        stage=stage or None, joint=js.name, limit=limit,
    )


def build_stage_qps(problem: StageProblem) -> tuple[list[JointQPMatrices], list[JointQP]]:
    """Validate the problem and build each joint's QP once (maps shared per motor)."""
    problem.validate()
    maps = build_motor_maps(problem.motor, problem.r, problem.N, problem.step)
    mats = [build_joint_qp(js, maps, problem.vmax) for js in problem.joints]
    return mats, [JointQP(m, stage=problem.name) for m in mats]
