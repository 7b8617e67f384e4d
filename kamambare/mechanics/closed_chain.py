"""Support stages: the robot as a closed chain on its gripping legs (thesis §4.4, §6.3–6.4).

Closure constraints
-------------------
A grounded gripper holds its point A_l and keeps link 5 perpendicular to the
surface (§6.4 item 1; ᴬR_B = I in ch. 2).  Here that is a 6D weld of the frame
``leg{l}_A`` (on link 5, at A_l) at its *grip pose* G_l, the frame's placement
at the stage's start configuration q_start.  The residual of leg l is

    r_l(q) = log6(G_l⁻¹ · ᵒM_A,l(q)) ∈ R⁶      (linear [m], angular [rad], frame A_l)

and its Jacobian is  ∂r_l/∂v = Jlog6(G_l⁻¹ ᵒM_A,l) · J_A,l(q),  J_A,l the
LOCAL frame Jacobian (6 × 22) of Pinocchio's free-flyer model; on the manifold
Jlog6 = I.  Stacked over the grounded legs: r(q) (6g,), J_c(q) (6g × 22).

Coordinates
-----------
Legs in the air are locked at q_start (their joints are not unknowns).  The
unknowns are the platform pose and the grounded legs' joints, described by the
chart w (6 + 4g) = [p (world position of P, m), δφ (local rotation, rad),
θ_grounded (rad)]: the free-flyer's tangent v has its linear part in the base
frame, v_lin = Rᵀ ṗ, so with T⁻¹ = diag(Rᵀ, I, I), v_active = T⁻¹ ẇ and the
chart Jacobian is K = J_c[:, active] T⁻¹.  Two (2 = the measured mobility of
two grounded legs) chart coordinates are independent: grounded joints by name
(``"leg3_q2"``) or the platform's world position (``"platform_x"``,
``"platform_y"``, ``"platform_z"``).  With K = [K_i K_d] (independent /
dependent columns):

* positions: Newton on r with the dependents only, K_d δw_d = −r (least squares
  when K_d is ill conditioned), continued from the previous sample with a
  first-order predictor (the branch closest to the previous state, §6.3),
  tolerance 1e-12 on ‖r‖∞, bounded iterations;
* velocities: ẇ_d = −K_d⁻¹ K_i ẇ_i, i.e. v = N(q) ẇ_i;
* accelerations: J_c a + J̇_c v = 0 with a = T⁻¹ ẅ + a₀, a₀ = d(T⁻¹)/dt ẇ
  (base linear part −ω × v_lin): K ẅ = −γ, γ = the LOCAL spatial acceleration
  of the constraint frames computed by Pinocchio with a = a₀ (= J_c a₀ + J̇_c v).

Inverse dynamics (virtual work, (4.8)–(4.13))
---------------------------------------------
On the free-flyer model M(q) a + h(q, v) = Sᵀ τ + J_cᵀ λ, τ (16,) joint side
[N m], λ (6g,) the grippers' wrenches on link 5 [N, N m] in the frames A_l
(LOCAL).  Locked legs' rows give their holding torques τ = (M a + h)_j (J_c has
no column there).  The grounded legs' actuation is redundant: with
B = (M a + h)_active, N an orthonormal basis of ker J_c[:, active] (SVD), the
equation is solvable iff N_gᵀ τ_g = Nᵀ B (N_g the rows of N at the grounded
joints); the distribution minimises τ_gᵀ W τ_g subject to it, exactly:

    τ_g = W⁻¹ C ᵀ (C W⁻¹ Cᵀ)⁻¹ d,   C = N_gᵀ, d = Nᵀ B,

W = I: the minimum-norm torque (4.13); W = diag(R_a r_j² / K_m²): the minimum
Joule loss Σ R_a (r_j τ_j / K_m)² (motor current i = r τ / K_m, r = 1/n joint/
motor).  Then λ solves J_c,activeᵀ λ = B − S_activeᵀ τ (consistent by
construction; the residual is returned).

All errors are the project's: :class:`ClosureError` (off the manifold, Newton
found no closure), :class:`JointLimitError`, :class:`SingularityError` (with the
condition number of K_d), :class:`InputError`; each names the stage and leg.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np
import pinocchio as pin

from ..errors import ClosureError, InputError, JointLimitError, SingularityError, UnreachableError
from ..robot.model import JOINT_NAMES, build_robot_model, leg_index
from ..robot.params import DEFAULT, LEGS, RobotParams
from .contact import ContactSpec
from .distribution import e_dual_actions, e_wrenches, make_distribution
from .dynamics import STANDARD_GRAVITY, JointFriction, LoadSeries, as_matrix, as_vector

PLATFORM_COORDS = {"platform_x": 0, "platform_y": 1, "platform_z": 2}

#: Residual below which a configuration counts as on the manifold when it is
#: *checked* (the solver itself iterates to ``tol`` = 1e-12).
CHECK_TOL = 1e-9

#: How far past its URDF range [rad] a joint may be before :meth:`SupportChain.check_limits`
#: refuses it.  A plan whose window is the URDF range holds that bound only to its KKT solve's
#: round-off: a lift of III (l=1) under the drive at N = 800 (its 2N plan, from the N = 400
#: plan's prolongation) ends 3.0e-12 rad past leg1_q3's lower limit, which the earlier 1e-12
#: refused with a JointLimitError ("-2.967060 rad is past its lower limit -2.967060 rad").
#: 1e-9 rad is 10³ below any mechanical meaning and the planner's own continuity tolerance.
LIMIT_TOL = 1e-9


def symmetric_stance(q2: float = 0.5, q3: float = -2.07, model: pin.Model | None = None) -> np.ndarray:
    """The symmetric stance of SPEC §3: platform at the origin, level; all legs
    q1 = q4 = 0, q2, q3 given [rad] (grippers ≈ 0.663 m from P along the
    diagonals, ≈ 0.256 m below the platform)."""
    model = build_robot_model() if model is None else model
    q = pin.neutral(model)
    for leg in LEGS:
        idx = leg_index(model, leg).idx_q
        q[idx[1]], q[idx[2]] = q2, q3
    return q


@dataclass
class TorqueSolution:
    """Closed-chain inverse dynamics at one sample.

    tau: (16,) joint-side torques [N m] in JOINT_NAMES order (grounded legs: the
    chosen distribution; legs in the air: their holding torques).
    lam: (6g,) gripper wrenches [N; N m] on link 5 in frames leg{l}_A, legs in
    ``grounded`` order.  residual: ‖M a + h − Sᵀτ − J_cᵀλ‖∞ [N, N m].
    """

    tau: np.ndarray
    lam: np.ndarray
    residual: float


@dataclass
class SupportTrajectory:
    """A sampled support stage: q (N, 23), v (N, 22), a (N, 22), tau (N, 16)
    [N m], lam (N, 6g), cond (N,) condition number of K_d at each sample."""

    q: np.ndarray
    v: np.ndarray
    a: np.ndarray
    tau: np.ndarray
    lam: np.ndarray
    cond: np.ndarray


def joule_weights(params: RobotParams = DEFAULT, n: int = 16) -> np.ndarray:
    """Per-joint weights R_a r² / K_m² [Ω/(N m)²·... = W/(N m)²] of the Joule loss
    R_a i² with i = r τ / K_m, for n identical motors and gearboxes."""
    m, r = params.motor, params.gearbox.r
    return np.full(n, m.R_a * r * r / (m.K_m * m.K_m))


class SupportChain:
    """The closed chain of one support stage.  Build once per stage.

    Parameters
    ----------
    model: the free-flyer model (default :func:`build_robot_model`); copied.
    grounded: the gripping legs (≥ 1, distinct, in 1..4).
    q_start: (23,) the start configuration; it fixes the grip poses and the
        locked legs' joints.
    independent: chart coordinates held as inputs (joint names of grounded legs
        or ``platform_x/y/z``); their number must equal the mobility 6 + 4g − 6g
        (2 for two grounded legs).  May be empty for g ≥ 3 (the count gives none; three
        level grips in fact keep one, J_c rank 17 of 18: tests/mechanics/test_three_grips.py).
    stage: a name for the messages.
    gravity_world: [m/s²], default (0, 0, −9.81).
    tol, max_iter: Newton tolerance on ‖r‖∞ and iteration bound.
    cond_max: K_d condition number beyond which velocities / accelerations raise
        :class:`SingularityError`.
    weights: optional per-joint weights (16,) for ``distribution="weighted"``;
        ``"min_joule"`` uses :func:`joule_weights`.
    friction: optional :class:`JointFriction` over the 16 joints (4.26), off by
        default; when on, the equation reads M a + h + Sᵀτ_f(θ̇) = Sᵀτ + J_cᵀλ
        (the motors supply the friction torque too).
    """

    def __init__(
        self,
        model: pin.Model | None = None,
        grounded: Sequence[int] = (1, 3),
        q_start: object = None,
        independent: Sequence[str] = ("leg1_q1", "leg3_q1"),
        stage: str = "support",
        gravity_world: object = STANDARD_GRAVITY,
        tol: float = 1e-12,
        max_iter: int = 30,
        cond_max: float = 1e8,
        params: RobotParams = DEFAULT,
        weights: object = None,
        friction: JointFriction | None = None,
        contact: object = None,
        surface_normal: object = None,
    ) -> None:
        self.stage = stage
        self.friction = friction
        base = build_robot_model() if model is None else model
        self.model = pin.Model(base)
        self.model.gravity = pin.Motion(as_vector(gravity_world, 3, "gravity_world", stage=stage), np.zeros(3))
        self.data = self.model.createData()
        grounded = tuple(int(g) for g in grounded)
        if not grounded or len(set(grounded)) != len(grounded) or any(g not in LEGS for g in grounded):
            raise InputError(f"grounded legs must be distinct legs in {LEGS}, got {grounded}", stage=stage)
        self.grounded = grounded
        self.legs = {leg: leg_index(self.model, leg) for leg in LEGS}
        self.tol, self.max_iter, self.cond_max = float(tol), int(max_iter), float(cond_max)
        self.max_step = 0.25  # [rad or m] per Newton iteration
        self.last_iterations = 0  # Newton iterations of the last solve()
        self.params = params
        if q_start is None:
            raise InputError("q_start (23,) is required", stage=stage)
        q0 = as_vector(q_start, self.model.nq, "q_start", stage=stage).copy()
        q0[3:7] /= np.linalg.norm(q0[3:7])
        self.q_start = q0
        # active velocity / configuration coordinates
        self.idx_v_joints = np.array([i for g in grounded for i in self.legs[g].idx_v])
        self.idx_q_joints = np.array([i for g in grounded for i in self.legs[g].idx_q])
        self.active_v = np.r_[np.arange(6), self.idx_v_joints]
        self.n_act = len(self.active_v)
        self.n_con = 6 * len(grounded)
        self.mobility = self.n_act - self.n_con
        self.chart_names = ("platform_x", "platform_y", "platform_z", "platform_rx", "platform_ry",
                            "platform_rz") + tuple(JOINT_NAMES[i - 6] for i in self.idx_v_joints)
        self.frames = [self.legs[g].frame_A for g in grounded]
        pin.framesForwardKinematics(self.model, self.data, q0)
        self.grip = [self.data.oMf[f].copy() for f in self.frames]
        self.grip_inv = [G.inverse() for G in self.grip]
        self.set_independent(independent)
        # torque distribution weights (16,)
        self.weights = None if weights is None else as_vector(weights, 16, "weights", stage=stage)
        self._joule = joule_weights(params)
        self.check_limits(q0)
        # the contact model (mechanics.contact): None or "weld" keeps the minimum-norm
        # distribution below; "thesis" / "grasp" hand b = M a + h to mechanics.distribution
        self.contact = ContactSpec(model="weld") if contact is None else contact
        self.surface_normal = None if surface_normal is None else as_vector(surface_normal, 3, "surface_normal")
        self.contact_distribution = make_distribution(self, self.contact)
        self._e_wrenches, self._e_dual_actions = e_wrenches, e_dual_actions
        self.last_distribution_info: dict = {}

    # -- independent coordinates ---------------------------------------------------
    def set_independent(self, independent: Sequence[str]) -> None:
        """Choose the independent chart coordinates (names)."""
        independent = tuple(independent)
        if len(independent) != max(self.mobility, 0):
            raise InputError(
                f"{len(independent)} independent coordinates given {independent}, but grounded legs "
                f"{self.grounded} leave {self.mobility} (= 6 + 4·{len(self.grounded)} − 6·{len(self.grounded)})",
                stage=self.stage)
        idx = []
        for name in independent:
            if name not in self.chart_names[:3] and name not in self.chart_names[6:]:
                raise InputError(
                    f"independent coordinate {name!r} is neither a grounded leg's joint nor "
                    f"platform_x/y/z; choose among {self.chart_names[:3] + self.chart_names[6:]}",
                    stage=self.stage)
            idx.append(self.chart_names.index(name))
        if len(set(idx)) != len(idx):
            raise InputError(f"independent coordinates repeat: {independent}", stage=self.stage)
        self.independent = independent
        self.ind = np.array(idx, dtype=int)
        self.dep = np.array([i for i in range(self.n_act) if i not in idx], dtype=int)

    def chart_values(self, q: np.ndarray, names: Sequence[str] | None = None) -> np.ndarray:
        """The values of chart coordinates (default: the independent ones) at q."""
        out = []
        for name in (self.independent if names is None else names):
            if name in PLATFORM_COORDS:
                out.append(q[PLATFORM_COORDS[name]])
            else:
                out.append(q[7 + JOINT_NAMES.index(name)])
        return np.array(out)

    def _set_chart(self, q: np.ndarray, idx: np.ndarray, values: np.ndarray) -> None:
        for i, val in zip(idx, values):
            if i < 3:
                q[i] = val
            elif i < 6:
                raise InputError("platform rotation is not a settable coordinate", stage=self.stage)
            else:
                q[self.idx_q_joints[i - 6]] = val

    def _step(self, q: np.ndarray, dw: np.ndarray) -> np.ndarray:
        """q ⊕ δw in the chart: p += δp, R ← R exp(δφ), θ_g += δθ."""
        q = q.copy()
        q[0:3] += dw[0:3]
        if np.any(dw[3:6]):
            R = pin.Quaternion(q[6], q[3], q[4], q[5]).toRotationMatrix() @ pin.exp3(dw[3:6])
            q[3:7] = pin.Quaternion(R).coeffs()
        q[self.idx_q_joints] += dw[6:]
        return q

    # -- kinematics --------------------------------------------------------------
    def _rot(self, q: np.ndarray) -> np.ndarray:
        return pin.Quaternion(q[6], q[3], q[4], q[5]).normalized().toRotationMatrix()

    def residual(self, q: object) -> np.ndarray:
        """r(q) (6g,): log6 of each grounded gripper frame's error [m; rad]."""
        q = as_vector(q, self.model.nq, "q", stage=self.stage)
        pin.framesForwardKinematics(self.model, self.data, q)
        return np.concatenate([pin.log6(Gi * self.data.oMf[f]).vector
                               for Gi, f in zip(self.grip_inv, self.frames)])

    def constraint_jacobian(self, q: np.ndarray, exact: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """(r(q) (6g,), J_c(q) (6g × 22)): LOCAL frame Jacobians of leg{l}_A,
        premultiplied by Jlog6 of the frame error when ``exact``."""
        m, d = self.model, self.data
        pin.computeJointJacobians(m, d, q)
        pin.updateFramePlacements(m, d)
        r = np.empty(self.n_con)
        J = np.empty((self.n_con, m.nv))
        for k, (Gi, f) in enumerate(zip(self.grip_inv, self.frames)):
            err = Gi * d.oMf[f]
            r[6 * k:6 * k + 6] = pin.log6(err).vector
            Jf = pin.getFrameJacobian(m, d, f, pin.ReferenceFrame.LOCAL)
            J[6 * k:6 * k + 6] = pin.Jlog6(err) @ Jf if exact else Jf
        return r, J

    def _chart_jacobian(self, q: np.ndarray, J: np.ndarray) -> np.ndarray:
        K = J[:, self.active_v].copy()
        K[:, 0:3] = K[:, 0:3] @ self._rot(q).T  # v_lin = Rᵀ ṗ
        return K

    def _to_v(self, q: np.ndarray, wdot: np.ndarray) -> np.ndarray:
        v = np.zeros(self.model.nv)
        v[0:3] = self._rot(q).T @ wdot[0:3]
        v[3:6] = wdot[3:6]
        v[self.idx_v_joints] = wdot[6:]
        return v

    def dependent_condition(self, q: np.ndarray, independent: Sequence[str] | None = None) -> float:
        """cond₂ of the dependent block K_d at q (∞ when rank deficient)."""
        _, J = self.constraint_jacobian(q)
        K = self._chart_jacobian(q, J)
        if independent is None:
            dep = self.dep
        else:
            ind = [self.chart_names.index(n) for n in independent]
            dep = [i for i in range(self.n_act) if i not in ind]
        s = np.linalg.svd(K[:, dep], compute_uv=False)
        return float(s[0] / s[-1]) if s[-1] > 0 else float("inf")

    # -- checks ---------------------------------------------------------------------
    def check_limits(self, q: np.ndarray) -> None:
        """Raise JointLimitError if a joint of any leg is outside its URDF range."""
        lo, hi = self.model.lowerPositionLimit, self.model.upperPositionLimit
        for leg, li in self.legs.items():
            for i, iq in enumerate(li.idx_q):
                if q[iq] < lo[iq] - LIMIT_TOL or q[iq] > hi[iq] + LIMIT_TOL:
                    side, bound = ("lower", lo[iq]) if q[iq] < lo[iq] else ("upper", hi[iq])
                    raise JointLimitError(
                        f"joint {JOINT_NAMES[iq - 7]} = {q[iq]:.6f} rad is past its {side} limit "
                        f"{bound:.6f} rad", stage=self.stage, leg=leg, joint=JOINT_NAMES[iq - 7])

    def check_limits_series(self, Q: np.ndarray) -> None:
        """:meth:`check_limits` for K configurations (K, nq) at once: the first one past a limit
        raises the same JointLimitError (what a per-sample loop raises first)."""
        if not hasattr(self, "_lim_q"):
            iq = np.array([iq for li in self.legs.values() for iq in li.idx_q], dtype=int)
            self._lim_q = (iq, self.model.lowerPositionLimit[iq] - LIMIT_TOL,
                           self.model.upperPositionLimit[iq] + LIMIT_TOL)
        iq, lo, hi = self._lim_q
        qs = np.asarray(Q)[:, iq]
        bad = np.flatnonzero(np.any((qs < lo) | (qs > hi), axis=1))
        if bad.size:
            self.check_limits(np.asarray(Q)[bad[0]])

    def check_closure(self, q: object, tol: float = CHECK_TOL) -> None:
        """Raise ClosureError if some grounded gripper is off its grip pose by more than tol."""
        self._check_residual(self.residual(q), tol)

    def _check_residual(self, r: np.ndarray, tol: float = CHECK_TOL) -> None:
        for k, leg in enumerate(self.grounded):
            rl = r[6 * k:6 * k + 6]
            if np.max(np.abs(rl)) > tol:
                raise ClosureError(
                    f"gripper frame leg{leg}_A off its grip pose: point error {np.linalg.norm(rl[:3]):.3e} m, "
                    f"link-5 orientation error {np.linalg.norm(rl[3:]):.3e} rad (tolerance {tol:g})",
                    stage=self.stage, leg=leg)

    # -- positions -------------------------------------------------------------------
    def solve(self, values: object, q_guess: object = None, check_limits: bool = True) -> np.ndarray:
        """The configuration q (23,) on the closure manifold with the independent
        coordinates at ``values`` [rad or m], by Newton from ``q_guess`` (default
        q_start).  Raises ClosureError when Newton finds no closure within
        max_iter, JointLimitError past a joint range."""
        values = as_vector(values, len(self.ind), "independent values", stage=self.stage)
        q = (self.q_start if q_guess is None else as_vector(q_guess, self.model.nq, "q_guess",
                                                            stage=self.stage)).copy()
        self._set_chart(q, self.ind, values)
        for it in range(self.max_iter + 1):
            r, J = self.constraint_jacobian(q)
            err = np.max(np.abs(r))
            if err <= self.tol:
                self.last_iterations = it
                break
            K = self._chart_jacobian(q, J)
            dw = np.zeros(self.n_act)
            dw[self.dep] = np.linalg.lstsq(K[:, self.dep], -r, rcond=None)[0]
            big = np.max(np.abs(dw))
            if big > self.max_step:  # a bounded step: Newton far from a solution must not fly off
                dw *= self.max_step / big
            q = self._step(q, dw)
        else:
            worst = int(np.argmax(np.abs(r)) // 6)
            target = dict(zip(self.independent, np.round(values, 6).tolist()))
            raise ClosureError(
                f"no closure configuration for {target}: Newton stopped after {self.max_iter} iterations "
                f"at residual {err:.3e} (tolerance {self.tol:g}), worst at gripper leg{self.grounded[worst]}_A",
                stage=self.stage, leg=self.grounded[worst])
        if check_limits:
            self.check_limits(q)
        return q

    def _predict(self, q: np.ndarray, values_new: np.ndarray) -> np.ndarray:
        """First-order predictor along the manifold from q (the continuation)."""
        _, J = self.constraint_jacobian(q)
        K = self._chart_jacobian(q, J)
        dwi = values_new - self.chart_values(q)
        dw = np.zeros(self.n_act)
        dw[self.ind] = dwi
        dw[self.dep] = -np.linalg.lstsq(K[:, self.dep], K[:, self.ind] @ dwi, rcond=None)[0]
        return self._step(q, dw)

    def continue_to(self, q_prev: np.ndarray, values: np.ndarray, max_correction: float = 0.05,
                    depth: int = 0) -> np.ndarray:
        """One continuation step from a solved q_prev to the independent ``values``.

        Predictor (tangent) + Newton corrector; the branch closest to the
        previous state (§6.3) is kept by refusing a corrector that moves any
        chart coordinate by more than ``max_correction`` [rad or m] from the
        prediction, or fails: the step is then halved (up to 2⁸ sub-steps).
        """
        try:
            q_pred = self._predict(q_prev, values)
            q = self.solve(values, q_pred)
            if np.max(np.abs(pin.difference(self.model, q_pred, q))) <= max_correction:
                return q
            failure: Exception = ClosureError(
                f"corrector left the branch of the previous sample (moved > {max_correction} from the "
                f"prediction)", stage=self.stage)
        except (ClosureError, SingularityError) as exc:
            failure = exc
        if depth >= 8:
            raise failure
        mid = 0.5 * (self.chart_values(q_prev) + values)
        q_mid = self.continue_to(q_prev, mid, max_correction, depth + 1)
        return self.continue_to(q_mid, values, max_correction, depth + 1)

    def solve_path(self, values: object, q_guess: object = None) -> np.ndarray:
        """Continuation over samples (N, n_ind) → configurations (N, 23)."""
        vals = as_matrix(values, (-1, len(self.ind)), "independent values", stage=self.stage)
        Q = np.empty((vals.shape[0], self.model.nq))
        q = self.q_start if q_guess is None else as_vector(q_guess, self.model.nq, "q_guess")
        for k, val in enumerate(vals):
            q = self.continue_to(q, val)
            Q[k] = q
        return Q

    # -- velocities / accelerations ---------------------------------------------------
    def _dependent_solve(self, q: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, float]:
        Kd = K[:, self.dep]
        s = np.linalg.svd(Kd, compute_uv=False)
        cond = float(s[0] / s[-1]) if s[-1] > 0 else float("inf")
        if cond > self.cond_max:
            raise SingularityError(
                f"dependent block of the constraint Jacobian is singular: cond = {cond:.3e} > {self.cond_max:.1e} "
                f"with independent {self.independent}; choose other independent coordinates",
                stage=self.stage, legs=self.grounded)
        return Kd, cond

    def tangent(self, q: np.ndarray) -> tuple[np.ndarray, float]:
        """(N (22 × n_ind), cond K_d): v = N ẇ_i on the manifold at q."""
        q = as_vector(q, self.model.nq, "q", stage=self.stage)
        r, J = self.constraint_jacobian(q)
        self._check_residual(r)
        K = self._chart_jacobian(q, J)
        Kd, cond = self._dependent_solve(q, K)
        n = len(self.ind)
        Wn = np.zeros((self.n_act, n))
        Wn[self.ind, np.arange(n)] = 1.0
        Wn[self.dep] = -np.linalg.solve(Kd, K[:, self.ind])
        Nv = np.stack([self._to_v(q, Wn[:, j]) for j in range(n)], axis=1) if n else np.zeros((self.model.nv, 0))
        return Nv, cond

    def velocity(self, q: np.ndarray, wdot_ind: object) -> np.ndarray:
        """v (22,) from the independent coordinates' rates [rad/s or m/s]."""
        wdot_ind = as_vector(wdot_ind, len(self.ind), "independent rates", stage=self.stage)
        Nv, _ = self.tangent(q)
        return Nv @ wdot_ind

    def acceleration(self, q: np.ndarray, v: np.ndarray, wddot_ind: object) -> np.ndarray:
        """a (22,) with J_c a + J̇_c v = 0 and the independent coordinates'
        second derivatives ``wddot_ind`` [rad/s² or m/s²]."""
        wddot_ind = as_vector(wddot_ind, len(self.ind), "independent accelerations", stage=self.stage)
        q = as_vector(q, self.model.nq, "q", stage=self.stage)
        v = as_vector(v, self.model.nv, "v", stage=self.stage)
        m, d = self.model, self.data
        a0 = np.zeros(m.nv)
        a0[0:3] = -np.cross(v[3:6], v[0:3])  # d(Rᵀ)/dt ṗ = −ω × v_lin
        pin.forwardKinematics(m, d, q, v, a0)
        pin.updateFramePlacements(m, d)
        gamma = np.concatenate([pin.getFrameAcceleration(m, d, f, pin.ReferenceFrame.LOCAL).vector
                                for f in self.frames])
        r, J = self.constraint_jacobian(q)
        self._check_residual(r)
        K = self._chart_jacobian(q, J)
        Kd, _ = self._dependent_solve(q, K)
        wdd = np.zeros(self.n_act)
        wdd[self.ind] = wddot_ind
        wdd[self.dep] = -np.linalg.solve(Kd, K[:, self.ind] @ wddot_ind + gamma)
        return self._to_v(q, wdd) + a0

    # -- inverse dynamics ---------------------------------------------------------------
    def _weights(self, distribution: str) -> np.ndarray:
        if distribution == "min_norm":
            return np.ones(16)
        if distribution == "min_joule":
            return self._joule
        if distribution == "weighted":
            if self.weights is None:
                raise InputError("distribution 'weighted' needs weights (16,)", stage=self.stage)
            return self.weights
        raise InputError(f"unknown torque distribution {distribution!r}; use min_norm, min_joule or weighted",
                         stage=self.stage)

    def inverse_dynamics(self, q: object, v: object, a: object, distribution: str = "min_norm") -> TorqueSolution:
        """τ (16,) and λ (6g,) with M a + h = Sᵀτ + J_cᵀλ (see the module text).

        The grounded legs' torques minimise τ_gᵀ W τ_g exactly (W = I for
        ``min_norm`` (4.13); R_a r²/K_m² for ``min_joule``); legs in the air
        carry their holding torques.  The kernel of J_c is taken by SVD, so a
        rank-deficient J_c (the symmetric stance) is handled.
        """
        m, d = self.model, self.data
        q = as_vector(q, m.nq, "q", stage=self.stage)
        v = as_vector(v, m.nv, "v", stage=self.stage)
        a = as_vector(a, m.nv, "a", stage=self.stage)
        W = self._weights(distribution)
        self.check_limits(q)
        b = pin.rnea(m, d, q, v, a).copy()  # M a + h
        if self.friction is not None:  # (4.26): the motors also overcome joint friction
            b[6:] += self.friction.torque(v[6:])
        FE = self._e_wrench_now()
        r, J = self.constraint_jacobian(q)
        self._check_residual(r)
        tau, lam, res = self._distribute(J, W, b[None, :], FE)
        return TorqueSolution(tau[0], lam[0], res)

    def _e_wrench_now(self) -> np.ndarray | None:
        """(1, g, 6) the wrenches through the grounded legs' joints q1 after an rnea
        call (the thesis's load path needs them), else None."""
        dist = self.contact_distribution
        if dist is None or not dist.needs_e_wrench:
            return None
        return self._e_wrenches(self.model, self.data, dist.layout)[None]

    def _distribute(self, J: np.ndarray, W: np.ndarray, B: np.ndarray, FE: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray, float]:
        """τ (K, 16), λ (K, 6g) and the worst residual for K right-hand sides B = M a + h
        (K, nv) at one configuration (J = J_c there): the distribution is linear in b, so
        its matrices are built once for all of them.  Under the "thesis" / "grasp"
        contact models the distribution is mechanics.distribution's (FE: (K, g, 6) the
        wrenches through joints q1 for the thesis; ``data`` must hold the configuration)."""
        dist = self.contact_distribution
        if dist is not None:
            XE = self._e_dual_actions(self.model, self.data, dist.layout) if dist.needs_e_wrench else None
            out = dist.solve(J, B, FE, XE)
            self.last_distribution_info = out.info
            return out.tau, out.lam, out.residual
        m = self.model
        Ja = J[:, self.active_v]  # (6g × n_act)
        U, s, Vt = np.linalg.svd(Ja)
        rank = int(np.sum(s > 1e-10 * s[0]))
        Nk = Vt[rank:].T  # kernel basis (n_act × k)
        jg = np.arange(6, self.n_act)  # grounded joints inside the active set
        Ba = B[:, self.active_v]
        K = B.shape[0]
        tau = np.zeros((K, 16))
        locked = [i for i in range(6, m.nv) if i not in set(self.idx_v_joints)]
        tau[:, np.array(locked, dtype=int) - 6] = B[:, locked]
        tau_g = np.zeros((K, len(jg)))
        if Nk.shape[1]:
            C = Nk[jg].T  # (k × n_g)
            Wg = W[self.idx_v_joints - 6]
            Winv_Ct = C.T / Wg[:, None]
            G = C @ Winv_Ct
            tau_g = np.linalg.solve(G, (Ba @ Nk).T).T @ Winv_Ct.T
        tau[:, self.idx_v_joints - 6] = tau_g
        rhs = Ba.copy()
        rhs[:, 6:] -= tau_g
        lam = np.linalg.lstsq(Ja.T, rhs.T, rcond=None)[0].T
        res = B.copy()
        res[:, 6:] -= tau
        res -= lam @ J
        return tau, lam, float(np.max(np.abs(res)))

    def holding_torques(self, swing_leg: int, q_swing: object, v_swing: object, a_swing: object,
                        q: object = None, distribution: str = "min_norm") -> TorqueSolution:
        """Static holding torques while leg ``swing_leg`` (not grounded) swings:
        the platform and grounded legs still at ``q`` (default q_start), the
        swing leg at (q, v, a)_swing (4,) each.  Returns the same TorqueSolution
        (τ of the swing leg equals its own RNEA)."""
        if swing_leg in self.grounded or swing_leg not in LEGS:
            raise InputError(f"swing leg {swing_leg} must be a leg in the air (grounded {self.grounded})",
                             stage=self.stage, leg=swing_leg)
        li = self.legs[swing_leg]
        qq = (self.q_start if q is None else as_vector(q, self.model.nq, "q", stage=self.stage)).copy()
        qq[list(li.idx_q)] = as_vector(q_swing, 4, "q_swing", stage=self.stage, leg=swing_leg)
        self.check_limits(qq)
        self.check_closure(qq)
        v = np.zeros(self.model.nv)
        a = np.zeros(self.model.nv)
        v[list(li.idx_v)] = as_vector(v_swing, 4, "v_swing", stage=self.stage, leg=swing_leg)
        a[list(li.idx_v)] = as_vector(a_swing, 4, "a_swing", stage=self.stage, leg=swing_leg)
        return self.inverse_dynamics(qq, v, a, distribution)

    def holding_torque_series(self, swing_leg: int, q_swing: object, v_swing: object, a_swing: object,
                              distribution: str = "min_norm") -> tuple[np.ndarray, float]:
        """:meth:`holding_torques` at K samples (q, v, a of the swing leg: (K, 4) each), the
        platform and the grounded legs at q_start: τ (K, 16) [N m] and the worst residual of
        the equations of motion.  Nothing but the swing leg moves, so J_c and the
        distribution are the same at every sample: built once, RNEA per sample."""
        if swing_leg in self.grounded or swing_leg not in LEGS:
            raise InputError(f"swing leg {swing_leg} must be a leg in the air (grounded {self.grounded})",
                             stage=self.stage, leg=swing_leg)
        li = self.legs[swing_leg]
        Qs = as_matrix(q_swing, (-1, 4), "q_swing", stage=self.stage)
        Vs = as_matrix(v_swing, Qs.shape, "v_swing", stage=self.stage)
        As = as_matrix(a_swing, Qs.shape, "a_swing", stage=self.stage)
        m, d = self.model, self.data
        qq = self.q_start.copy()
        self.check_closure(qq)
        r, J = self.constraint_jacobian(qq)
        iq, iv = list(li.idx_q), list(li.idx_v)
        v = np.zeros(m.nv)
        a = np.zeros(m.nv)
        B = np.empty((Qs.shape[0], m.nv))
        FE = None
        Qall = np.repeat(qq[None], Qs.shape[0], axis=0)
        Qall[:, iq] = Qs
        self.check_limits_series(Qall)
        for k in range(Qs.shape[0]):
            qq[iq] = Qs[k]
            v[iv], a[iv] = Vs[k], As[k]
            B[k] = pin.rnea(m, d, qq, v, a)
            fe = self._e_wrench_now()
            if fe is not None:
                FE = np.empty((Qs.shape[0],) + fe.shape[1:]) if FE is None else FE
                FE[k] = fe[0]
        if self.friction is not None:
            V = np.zeros((Qs.shape[0], m.nv - 6))
            V[:, np.array(iv) - 6] = Vs
            B[:, 6:] += np.array([self.friction.torque(vk) for vk in V])
        tau, lam, res = self._distribute(J, self._weights(distribution), B, FE)
        self.last_holding_lam = lam
        return tau, res

    def holding_torque_series_legs(self, swing_legs: Sequence[int], q_swing: object, v_swing: object,
                                   a_swing: object, distribution: str = "min_norm") -> tuple[np.ndarray, float]:
        """:meth:`holding_torque_series` with several legs in the air moving at once (two
        swings at the same time, as the thesis's stages II and IV): q, v, a of the swing
        legs (K, 4·len(swing_legs)) each, in the order of ``swing_legs``; the platform and the
        grounded legs at q_start.  τ (K, 16) [N m] and the worst residual."""
        legs = tuple(int(g) for g in swing_legs)
        for leg in legs:
            if leg in self.grounded or leg not in LEGS:
                raise InputError(f"swing leg {leg} must be a leg in the air (grounded {self.grounded})",
                                 stage=self.stage, leg=leg)
        n = 4 * len(legs)
        Qs = as_matrix(q_swing, (-1, n), "q_swing", stage=self.stage)
        Vs = as_matrix(v_swing, Qs.shape, "v_swing", stage=self.stage)
        As = as_matrix(a_swing, Qs.shape, "a_swing", stage=self.stage)
        m, d = self.model, self.data
        qq = self.q_start.copy()
        self.check_closure(qq)
        r, J = self.constraint_jacobian(qq)
        iq = [i for leg in legs for i in self.legs[leg].idx_q]
        iv = [i for leg in legs for i in self.legs[leg].idx_v]
        v = np.zeros(m.nv)
        a = np.zeros(m.nv)
        B = np.empty((Qs.shape[0], m.nv))
        Qall = np.repeat(qq[None], Qs.shape[0], axis=0)
        Qall[:, iq] = Qs
        self.check_limits_series(Qall)
        for k in range(Qs.shape[0]):
            qq[iq] = Qs[k]
            v[iv], a[iv] = Vs[k], As[k]
            B[k] = pin.rnea(m, d, qq, v, a)
        if self.friction is not None:
            V = np.zeros((Qs.shape[0], m.nv - 6))
            V[:, np.array(iv) - 6] = Vs
            B[:, 6:] += np.array([self.friction.torque(vk) for vk in V])
        tau, _, res = self._distribute(J, self._weights(distribution), B)
        return tau, res

    # -- trajectories: the optimiser's interface ----------------------------------------
    def trajectory(self, theta: object, dtheta: object, ddtheta: object, q_guess: object = None,
                   distribution: str = "min_norm") -> SupportTrajectory:
        """Samples of the independent coordinates (N, n) [and rates, accelerations]
        → full q, v, a, the torques of all 16 joints and λ, by continuation."""
        n = len(self.ind)
        th = as_matrix(theta, (-1, n), "theta", stage=self.stage)
        dth = as_matrix(dtheta, th.shape, "dtheta", stage=self.stage)
        ddth = as_matrix(ddtheta, th.shape, "ddtheta", stage=self.stage)
        N = th.shape[0]
        Q = np.empty((N, self.model.nq))
        V = np.empty((N, self.model.nv))
        A = np.empty((N, self.model.nv))
        T = np.empty((N, 16))
        L = np.empty((N, self.n_con))
        cond = np.empty(N)
        q = self.q_start if q_guess is None else as_vector(q_guess, self.model.nq, "q_guess")
        for k in range(N):
            q = self.continue_to(q, th[k])
            Nv, cond[k] = self.tangent(q)
            v = Nv @ dth[k]
            a = self.acceleration(q, v, ddth[k])
            sol = self.inverse_dynamics(q, v, a, distribution)
            Q[k], V[k], A[k], T[k], L[k] = q, v, a, sol.tau, sol.lam
        return SupportTrajectory(Q, V, A, T, L, cond)

    def independent_torque_columns(self) -> np.ndarray:
        """Indices into τ (16,) of the independent joints (platform coordinates excluded)."""
        return np.array([JOINT_NAMES.index(n) for n in self.independent if n not in PLATFORM_COORDS], dtype=int)

    def load(self, theta: object, dtheta: object, ddtheta: object, distribution: str = "min_norm",
             h: float = 1e-6, with_derivatives: bool = True) -> LoadSeries:
        """The independent joints' load torques τ (N, n) [N m] and per-sample
        derivatives ∂τ/∂(θ, θ̇, θ̈) (N, n, n) by central differences of the
        whole closed-chain map (step h; O(h²) accurate).  Needs joint-named
        independent coordinates."""
        cols = self.independent_torque_columns()
        if len(cols) != len(self.ind):
            raise InputError("load() needs joint independents, not platform coordinates", stage=self.stage)
        traj = self.trajectory(theta, dtheta, ddtheta, distribution=distribution)
        n, N = len(cols), traj.q.shape[0]
        tau = traj.tau[:, cols]
        derivs = [np.zeros((N, n, n)) for _ in range(3)]
        if with_derivatives:
            th = np.asarray(theta, float)
            dth = np.asarray(dtheta, float)
            ddth = np.asarray(ddtheta, float)
            for k in range(N):
                q0 = traj.q[k]
                for j in range(n):
                    e = np.zeros(n)
                    e[j] = h
                    for which, D in enumerate(derivs):
                        out = []
                        for sgn in (1.0, -1.0):
                            x = [th[k].copy(), dth[k].copy(), ddth[k].copy()]
                            x[which] = x[which] + sgn * e
                            q = self.solve(x[0], q0) if which == 0 else q0
                            v = self.velocity(q, x[1])
                            a = self.acceleration(q, v, x[2])
                            out.append(self.inverse_dynamics(q, v, a, distribution).tau[cols])
                        D[k, :, j] = (out[0] - out[1]) / (2 * h)
        return LoadSeries(tau, *derivs)

    # -- choice of the independent coordinates ---------------------------------------
    def rank_independent(self, configurations: Iterable[np.ndarray],
                         candidates: Iterable[Sequence[str]] | None = None) -> list[tuple[tuple[str, ...], float]]:
        """Rank candidate independent sets by the worst cond(K_d) over the given
        configurations (best first).  Default candidates: all pairs (all
        ``mobility``-subsets) of the grounded legs' joints."""
        configs = [as_vector(c, self.model.nq, "configuration", stage=self.stage) for c in configurations]
        if candidates is None:
            candidates = itertools.combinations(self.chart_names[6:], self.mobility)
        candidates = [tuple(c) for c in candidates]
        Ks = []
        for q in configs:
            _, J = self.constraint_jacobian(q)
            Ks.append(self._chart_jacobian(q, J))
        out = []
        for cand in candidates:
            ind = [self.chart_names.index(n) for n in cand]
            dep = [i for i in range(self.n_act) if i not in ind]
            worst = 0.0
            for K in Ks:
                s = np.linalg.svd(K[:, dep], compute_uv=False)
                worst = max(worst, float(s[0] / s[-1]) if s[-1] > 0 else float("inf"))
            out.append((cand, worst))
        out.sort(key=lambda t: t[1])
        return out


def solve_platform_displacement(
    grounded: Sequence[int],
    q_start: object,
    displacement: object,
    steps: int = 40,
    model: pin.Model | None = None,
    stage: str = "support",
    gravity_world: object = STANDARD_GRAVITY,
) -> np.ndarray:
    """The end configuration (23,) of a support stage that moves the platform
    centre P horizontally by ``displacement`` = (Δx, Δy) [m] in the world, the
    grounded legs' grips fixed; the platform height and tilt follow from the
    closure.  Straight-line continuation in ``steps`` steps.

    Raises UnreachableError (naming the target and how far it got) when the
    closure has no solution along the way or a joint range is left.
    """
    dxy = as_vector(displacement, 2, "displacement", stage=stage)
    chain = SupportChain(model, grounded, q_start, ("platform_x", "platform_y"), stage=stage,
                         gravity_world=gravity_world)
    p0 = chain.q_start[:2].copy()
    q = chain.q_start
    reached = 0.0
    for s in np.linspace(0.0, 1.0, int(steps) + 1)[1:]:
        target = p0 + s * dxy
        try:
            q = chain.continue_to(q, target)
        except (ClosureError, JointLimitError) as exc:
            raise UnreachableError(
                f"platform displacement {dxy.tolist()} m from grounded legs {tuple(grounded)} is out of reach: "
                f"the closure holds up to {reached:.4f} of the way ({reached * np.linalg.norm(dxy):.4f} m); "
                f"then {exc}", stage=stage, target=dxy.tolist()) from exc
        reached = s
    return q


def measurements() -> None:  # pragma: no cover - prints figures (python -m kamambare.mechanics.closed_chain)
    """Print the measured mobility facts, the conditioning of candidate
    independent pairs along an across-diagonal stage, and timings."""
    import time

    q0 = symmetric_stance()
    across = np.array([1.0, 1.0]) / np.sqrt(2.0)
    along = np.array([1.0, -1.0]) / np.sqrt(2.0)
    chain = SupportChain(None, (1, 3), q0, ("leg1_q1", "leg3_q1"), stage="I")
    _, J = chain.constraint_jacobian(q0)
    s = np.linalg.svd(J[:, chain.active_v], compute_uv=False)
    print(f"symmetric stance (q2=0.5, q3=-2.07): singular values of J_c (12x14): min {s[-1]:.3e}, "
          f"next {s[-2]:.3e}, max {s[0]:.3e}")
    qs = symmetric_stance(0.5, -0.5 - np.pi / 2)
    s2 = np.linalg.svd(SupportChain(None, (1, 3), qs, ("leg1_q1", "leg3_q1")).constraint_jacobian(qs)[1][
        :, chain.active_v], compute_uv=False)
    print(f"  with link 5 exactly vertical (q3 = -0.5 - pi/2): min singular value {s2[-1]:.3e} (rank 11)")
    for name, direction in (("across", across), ("along", along)):
        for dist in (0.02, 0.05, 0.10, 0.14, 0.16, 0.17):
            try:
                q = solve_platform_displacement((1, 3), q0, dist * direction, steps=max(2, int(dist / 0.004)))
            except UnreachableError as exc:
                print(f"{name:6s} {dist:.2f} m: unreachable ({exc.message[:120]}...)")
                break
            R = pin.Quaternion(q[6], q[3], q[4], q[5]).toRotationMatrix()
            tilt = np.degrees(np.arccos(np.clip(R[2, 2], -1.0, 1.0)))
            print(f"{name:6s} {dist:.2f} m: rise {q[2] - q0[2]:+.4f} m, tilt {tilt:.3f} deg, "
                  f"leg1 q = {np.round(q[7:11], 3)}, leg3 q = {np.round(q[15:19], 3)}")
    ds = [0.0, 0.001, 0.01, 0.05, 0.10, 0.14, 0.16]
    cfg = [q0] + [solve_platform_displacement((1, 3), q0, d * across, steps=max(2, int(d / 0.004)))
                  for d in ds[1:]]
    cands = list(itertools.combinations(chain.chart_names[6:], 2)) + [("platform_x", "platform_y")]
    rows = sorted(((max(c := [chain.dependent_condition(q, cand) for q in cfg]), cand, c) for cand in cands),
                  key=lambda r: r[0])
    print("cond(K_d) along the across-diagonal stage at displacement [m]:", ds)
    for worst, cand, conds in rows:
        print(f"  {str(cand):30s} " + " ".join(f"{x:9.3g}" for x in conds))
    N, tf = 100, 40.0
    t = np.linspace(tf / N, tf, N) / tf
    S = 10 * t**3 - 15 * t**4 + 6 * t**5
    dS = (30 * t**2 - 60 * t**3 + 30 * t**4) / tf
    ddS = (60 * t - 180 * t**2 + 120 * t**3) / tf**2
    D = np.array([-0.3, 0.3])
    its = []
    q = q0
    for k in range(1, N + 1):
        q = chain.continue_to(q, D * (10 * (k / N) ** 3 - 15 * (k / N) ** 4 + 6 * (k / N) ** 5))
        its.append(chain.last_iterations)
    print(f"Newton iterations per sample (N={N}, predictor + corrector): mean {np.mean(its):.2f}, max {max(its)}")
    t0 = time.perf_counter()
    tr = chain.trajectory(D * S[:, None], D * dS[:, None], D * ddS[:, None])
    t1 = time.perf_counter()
    load = chain.load(D * S[:, None], D * dS[:, None], D * ddS[:, None])
    t2 = time.perf_counter()
    print(f"trajectory N={N}: {t1 - t0:.3f} s; load with FD derivatives: {t2 - t1:.3f} s; "
          f"platform end {np.round(tr.q[-1, :3], 4)}; max |tau| per joint "
          f"{np.round(np.abs(tr.tau).max(axis=0), 3)}")
    print(f"  cond(K_d) over the samples: {tr.cond.min():.3g} .. {tr.cond.max():.3g}; "
          f"max |dtau/dtheta| {np.abs(load.dtau_dq).max():.3g} N m/rad")
    rest = chain.inverse_dynamics(q0, np.zeros(22), np.zeros(22))
    print(f"at rest on the symmetric stance: tau = {np.round(rest.tau, 4)}")
    print(f"  grip forces (leg1, leg3) [N]: {np.round(rest.lam[:3], 3)}, {np.round(rest.lam[6:9], 3)}")


if __name__ == "__main__":  # pragma: no cover
    measurements()
