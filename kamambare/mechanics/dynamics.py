"""Dynamics of a leg in the air (a swing leg), thesis §4.5 and (5.16).

A swinging leg hangs from the platform, which the grounded legs hold still.
Its joint-side torques follow the Newton–Euler recursion (4.1)–(4.4),
(4.19)–(4.25), which is Pinocchio's RNEA on the one-leg fixed-base model
:func:`kamambare.robot.model.build_leg_model`:

    τ = M(θ) θ̈ + C(θ, θ̇) θ̇ + G(θ)          (configuration-space form, 5.16)
      [+ τ_f(θ̇)]                              (friction (4.26), off by default)

with τ_f,j = β_j sgn(θ̇_j) + γ_j θ̇_j per joint (Coulomb β [N m], viscous
γ [N m s/rad]).  Every torque here is **joint side** [N m]; angles [rad],
rates [rad/s], accelerations [rad/s²].  The motor side (τ_m = r τ + ...) is
the optimiser's business.

Gravity is a parameter (the robot climbs walls and trees): the world gravity
g_w [m/s²] and the platform's attitude R_wp (world ← platform) give the leg
model's gravity R_wpᵀ g_w, the world gravity expressed in the platform frame
(the fixed base of the leg model).  Each object owns a private copy of the
model with that gravity and its own ``Data`` workspace; shared models are never
mutated.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from ..errors import InputError
from ..robot.model import build_leg_model
from ..robot.params import JOINTS_PER_LEG, LEGS, joint_name
from . import loads
from .loads import LoadSeries  # (defined beside DependentSeries; re-exported here)

STANDARD_GRAVITY = (0.0, 0.0, -9.81)


def as_vector(x: object, n: int, what: str, **context: object) -> np.ndarray:
    """``x`` as a finite float vector of shape (n,), else :class:`InputError`."""
    try:
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{what} must be numeric, got {x!r}", **context) from exc
    if arr.shape != (n,):
        arr = arr.reshape(-1) if arr.size == n else arr
        if arr.shape != (n,):
            raise InputError(f"{what} must have shape ({n},), got {np.shape(x)}", **context)
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{what} has non-finite entries: {arr}", **context)
    return arr


def as_matrix(x: object, shape: tuple[int, ...], what: str, **context: object) -> np.ndarray:
    """``x`` as a finite float array; ``shape`` may hold -1 for a free length."""
    try:
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{what} must be numeric", **context) from exc
    ok = arr.ndim == len(shape) and all(s in (-1, d) for s, d in zip(shape, arr.shape))
    if not ok:
        raise InputError(f"{what} must have shape {shape} (-1 = any), got {arr.shape}", **context)
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{what} has non-finite entries", **context)
    return arr


def rotation_matrix(R: object, what: str = "platform_rotation") -> np.ndarray:
    """Check that ``R`` is a proper rotation (RᵀR = I, det R = 1) to 1e-9."""
    R = as_matrix(R, (3, 3), what)
    if not (np.allclose(R.T @ R, np.eye(3), atol=1e-9) and abs(np.linalg.det(R) - 1.0) < 1e-9):
        raise InputError(f"{what} is not a rotation matrix (RᵀR ≠ I or det ≠ 1): {R.tolist()}")
    return R


@dataclass(frozen=True)
class JointFriction:
    """Coulomb + viscous joint friction (4.26), joint side.

    τ_f,j = β_j sgn(θ̇_j) + γ_j θ̇_j, with β [N m] and γ [N m s/rad] per joint
    (arrays of the length of the joint vector, or scalars broadcast).  sgn(0) = 0.
    The derivative reported by :meth:`dtau_dv` is γ (the Coulomb step has no
    classical derivative; it is omitted, which is what a Lipschitz bound of the
    smooth part needs).
    """

    coulomb: np.ndarray | float = 0.0  # β [N m]
    viscous: np.ndarray | float = 0.0  # γ [N m s/rad]

    def __post_init__(self) -> None:
        for name in ("coulomb", "viscous"):
            val = np.asarray(getattr(self, name), dtype=float)
            if not np.all(np.isfinite(val)) or np.any(val < 0):
                raise InputError(f"friction {name} must be finite and ≥ 0, got {val}")
            object.__setattr__(self, name, val)

    def torque(self, dq: np.ndarray) -> np.ndarray:
        """τ_f(θ̇) [N m], same shape as ``dq`` (broadcast over leading axes)."""
        return self.coulomb * np.sign(dq) + self.viscous * dq

    def dtau_dv(self, n: int) -> np.ndarray:
        """∂τ_f/∂θ̇ away from θ̇ = 0: diag(γ), shape (n, n)."""
        return np.diag(np.broadcast_to(self.viscous, (n,)).astype(float))


class SwingLegDynamics:
    """Inverse dynamics of leg ``leg`` in the air, the platform held still.

    Build once per stage; every call reuses the private ``Data`` workspace.
    :meth:`torques_batch` and :meth:`load` evaluate all samples at once (the vectorised RNEA and its
    closed-form derivatives) from ``loads.BATCH_TORQUES_MIN_N`` / ``loads.BATCH_DERIVATIVES_MIN_N``
    samples on, the swing load's measured crossovers (read at each call: one switch for both).

    Parameters
    ----------
    leg: 1..4.
    gravity_world: world gravity [m/s²], default (0, 0, −9.81); any direction.
    platform_rotation: R_wp (3×3), the platform's attitude in the world; the leg
        model's gravity is R_wpᵀ g_w.
    friction: :class:`JointFriction` or None (off, the default; the thesis's
        results leave friction out).
    model: an optional one-leg model to copy (default ``build_leg_model(leg)``).
    """

    nv = JOINTS_PER_LEG

    def __init__(
        self,
        leg: int,
        gravity_world: object = STANDARD_GRAVITY,
        platform_rotation: object = None,
        friction: JointFriction | None = None,
        model: pin.Model | None = None,
    ) -> None:
        if leg not in LEGS:
            raise InputError(f"leg must be one of {LEGS}, got {leg!r}")
        self.leg = leg
        g_w = as_vector(gravity_world, 3, "gravity_world", leg=leg)
        R = np.eye(3) if platform_rotation is None else rotation_matrix(platform_rotation)
        self.gravity_world = g_w
        self.platform_rotation = R
        self.gravity_platform = R.T @ g_w
        base = build_leg_model(leg) if model is None else model
        if base.nv != self.nv:
            raise InputError(f"leg model must have nv = {self.nv}, got {base.nv}", leg=leg)
        self.model = pin.Model(base)  # private copy: the gravity below is ours only
        self.model.gravity = pin.Motion(self.gravity_platform, np.zeros(3))
        self.data = self.model.createData()
        self.friction = friction
        self.joint_names = tuple(joint_name(leg, i) for i in range(1, JOINTS_PER_LEG + 1))
        self._dfric_dv = friction.dtau_dv(self.nv) if friction is not None else None
        self._batch_obj: object = False  # built at its first use (False: not yet)

    @property
    def _batch(self):  # type: ignore[no-untyped-def]
        """All samples at once (:mod:`kamambare.mechanics.rnea_batch`), or None (joints it lacks)."""
        if self._batch_obj is False:
            from .rnea_batch import AnalyticRnea, supports

            self._batch_obj = AnalyticRnea(self.model) if supports(self.model) else None
        return self._batch_obj

    # -- checks -------------------------------------------------------------
    def _vec(self, x: object, what: str) -> np.ndarray:
        return as_vector(x, self.nv, what, leg=self.leg)

    # -- torques --------------------------------------------------------------
    def torques(self, q: object, v: object, a: object) -> np.ndarray:
        """τ = RNEA(θ, θ̇, θ̈) [+ τ_f(θ̇)], shape (4,), joint side [N m]."""
        q, v, a = self._vec(q, "q"), self._vec(v, "v"), self._vec(a, "a")
        tau = pin.rnea(self.model, self.data, q, v, a).copy()
        if self.friction is not None:
            tau += self.friction.torque(v)
        return tau

    def torques_batch(self, Q: object, V: object, A: object) -> np.ndarray:
        """Row-wise :meth:`torques` of (N, 4) arrays → (N, 4) [N m]."""
        Q = as_matrix(Q, (-1, self.nv), "Q", leg=self.leg)
        V = as_matrix(V, Q.shape, "V", leg=self.leg)
        A = as_matrix(A, Q.shape, "A", leg=self.leg)
        if Q.shape[0] >= loads.BATCH_TORQUES_MIN_N and self._batch is not None:
            out = self._batch.torques(Q, V, A)
        else:
            out = np.empty_like(Q)
            m, d = self.model, self.data
            for k in range(Q.shape[0]):
                out[k] = pin.rnea(m, d, Q[k], V[k], A[k])
        if self.friction is not None:
            out += self.friction.torque(V)
        return out

    def derivatives(self, q: object, v: object, a: object) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact (∂τ/∂θ, ∂τ/∂θ̇, ∂τ/∂θ̈), each (4, 4), from computeRNEADerivatives.

        ∂τ/∂θ̈ = M(θ).  With friction on, ∂τ/∂θ̇ also holds diag(γ).
        """
        q, v, a = self._vec(q, "q"), self._vec(v, "v"), self._vec(a, "a")
        dq, dv, da = pin.computeRNEADerivatives(self.model, self.data, q, v, a)
        dq, dv, da = np.array(dq), np.array(dv), np.array(da)
        da = loads.mirror_upper(da)  # Pinocchio fills the upper triangle
        if self._dfric_dv is not None:
            dv = dv + self._dfric_dv
        return dq, dv, da

    # -- configuration-space form (5.16) ----------------------------------------
    def mass_matrix(self, q: object) -> np.ndarray:
        """M(θ) (4, 4) [kg m²], symmetric, by CRBA."""
        q = self._vec(q, "q")
        M = pin.crba(self.model, self.data, q)
        return loads.mirror_upper(M)

    def nonlinear_effects(self, q: object, v: object) -> np.ndarray:
        """h(θ, θ̇) = C(θ, θ̇) θ̇ + G(θ) (4,) [N m] (friction not included)."""
        q, v = self._vec(q, "q"), self._vec(v, "v")
        return pin.nonLinearEffects(self.model, self.data, q, v).copy()

    def gravity_torques(self, q: object) -> np.ndarray:
        """G(θ) (4,) [N m]: the static torques that hold the leg against gravity."""
        q = self._vec(q, "q")
        return pin.computeGeneralizedGravity(self.model, self.data, q).copy()

    # -- the optimiser's load interface -----------------------------------------
    def load(
        self,
        theta: object,
        dtheta: object,
        ddtheta: object,
        joints: tuple[int, ...] = (0, 1, 2, 3),
        q_fixed: object = None,
    ) -> LoadSeries:
        """Load torques of the moving joints along samples t_1..t_N.

        joints: indices (0 = q1 … 3 = q4) of the leg's joints that move; theta,
        dtheta, ddtheta are (N, len(joints)).  The other joints stay at
        ``q_fixed`` (4,) (default zeros) with zero rate and acceleration; their
        holding torques are not returned.  Returns a :class:`LoadSeries`
        (τ (N, n) [N m] and its exact derivatives (N, n, n)).
        """
        joints = tuple(int(j) for j in joints)
        if not joints or len(set(joints)) != len(joints) or any(j not in range(self.nv) for j in joints):
            raise InputError(f"joints must be distinct indices in 0..3, got {joints}", leg=self.leg)
        n = len(joints)
        th = as_matrix(theta, (-1, n), "theta", leg=self.leg)
        dth = as_matrix(dtheta, th.shape, "dtheta", leg=self.leg)
        ddth = as_matrix(ddtheta, th.shape, "ddtheta", leg=self.leg)
        base = np.zeros(self.nv) if q_fixed is None else self._vec(q_fixed, "q_fixed")
        N = th.shape[0]
        idx = np.array(joints)
        if N >= loads.BATCH_DERIVATIVES_MIN_N and self._batch is not None:
            Q, V, A = np.tile(base, (N, 1)), np.zeros((N, self.nv)), np.zeros((N, self.nv))
            Q[:, idx], V[:, idx], A[:, idx] = th, dth, ddth
            t, Dq, Dv, Da = self._batch.derivatives(Q, V, A, joints)
            tau = t[:, idx]
            if self.friction is not None:
                tau = tau + self.friction.torque(V)[:, idx]
                Dv = Dv + self._dfric_dv[:, idx][None]
            Da = loads.mirror_upper(Da[:, idx])  # as Pinocchio's M below (RneaLoad's mirroring)
            return LoadSeries(tau, np.ascontiguousarray(Dq[:, idx]), np.ascontiguousarray(Dv[:, idx]), Da)
        q, v, a = base.copy(), np.zeros(self.nv), np.zeros(self.nv)
        tau = np.empty((N, n))
        dq_, dv_, da_ = (np.empty((N, n, n)) for _ in range(3))
        for k in range(N):
            q[idx], v[idx], a[idx] = th[k], dth[k], ddth[k]
            dq, dv, da = self.derivatives(q, v, a)  # also leaves data.tau = RNEA
            t = self.data.tau[idx]
            if self.friction is not None:
                t = t + self.friction.torque(v)[idx]
            tau[k] = t
            dq_[k], dv_[k], da_[k] = dq[np.ix_(idx, idx)], dv[np.ix_(idx, idx)], da[np.ix_(idx, idx)]
        return LoadSeries(tau, dq_, dv_, da_)


def measurements() -> None:  # pragma: no cover - prints figures (python -m kamambare.mechanics.dynamics)
    """Print timings of the swing-leg calls (N = 100 samples) and the static
    torques at the symmetric stance's leg pose."""
    import time

    d = SwingLegDynamics(2)
    rng = np.random.default_rng(0)
    Q, V, A = rng.normal(size=(3, 100, 4))
    t0 = time.perf_counter()
    for _ in range(10):
        d.torques_batch(Q, V, A)
    t1 = time.perf_counter()
    for _ in range(10):
        d.load(Q[:, :3], V[:, :3], A[:, :3], joints=(0, 1, 2))
    t2 = time.perf_counter()
    print(f"torques_batch N=100: {(t1 - t0) / 10 * 1e3:.2f} ms; load (3 joints, exact derivatives) "
          f"N=100: {(t2 - t1) / 10 * 1e3:.2f} ms")
    q = np.array([0.0, 0.5, -2.07, 0.0])
    print(f"holding torques G(q) of a leg at q = {q.tolist()}: {np.round(d.gravity_torques(q), 4)} N m "
          f"(joint side)")


if __name__ == "__main__":  # pragma: no cover
    measurements()
