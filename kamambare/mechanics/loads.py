"""The load interface between the optimiser and the robot's dynamics.

A stage's load maps the independent joints' motion to their joint-side load
torques τ (the τ of (5.6), (5.16)), sample by sample on the grid t_1..t_N:

    τ_j = τ(θ(t_j), θ̇(t_j), θ̈(t_j⁻))        (time-local)

Arrays are (N, n): row j−1 is sample t_j, column b is the stage's b-th
independent joint (``joint_names`` order).  Angles [rad], speeds [rad/s],
accelerations [rad/s²], torques [N m], all joint side.

* :class:`StageLoad` is the protocol the optimiser needs.
* :class:`FiniteDifferenceDerivatives` gives ``derivatives`` (and the weighted
  second derivatives the coupled solver uses) for loads that only compute
  torques (e.g. support stages), by central differences, time-locally.
* :class:`RneaLoad` is a leg (any URDF tree) on a fixed base: where the model allows it (revolute
  joints: a swing leg) through the closed form of :mod:`kamambare.mechanics.rnea_trig` (M and g
  as exact trigonometric polynomials identified from Pinocchio and checked against ``pin.rnea``;
  τ, exact derivatives and the exact weighted Hessian, all samples at once, ``CLOSED_FORM``);
  else through Pinocchio's RNEA with exact first derivatives from ``pin.computeRNEADerivatives``,
  or, from ``BATCH_*_MIN_N`` samples on, the vectorised RNEA of :mod:`kamambare.mechanics.rnea_batch`;
  :func:`SwingLoad` builds it for a Kamambaré leg.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
import pinocchio as pin

from ..errors import InputError
from ..robot.model import build_leg_model

#: Standard gravity [m/s²].
G0 = 9.81

#: Sample counts from which :class:`RneaLoad` evaluates all samples at once
#: (:mod:`kamambare.mechanics.rnea_batch`) instead of one Pinocchio call a sample: where the
#: vectorised pass was measured faster on the swing leg (``python benchmarks/bench_swing_load.py``,
#: CPU µs a sample, per-sample / vectorised, under load, ranges of 3 runs: torques 1.8–3.1 / 3.8–8.3
#: at N = 100, 1.5–2.8 / 0.7–1.2 at 10³, 1.5–2.5 / 0.6–0.7 at 10⁴; derivatives 4.0–6.1 / 5.6–8.5 at
#: 10³, 4.5–5.6 / 3.6–5.9 at 3·10³, 4.1–5.7 / 2.8–3.7 at 10⁴; the weighted Hessian, forward
#: differences of Pinocchio's derivatives / exact, 15–19 / 21–29 at 10³, 15–19 / 14–21 at 3·10³,
#: 14–19 / 13–17 at 10⁴).  0 forces the vectorised path, a huge value the per-sample one.
BATCH_TORQUES_MIN_N = 300
BATCH_DERIVATIVES_MIN_N = 2000
BATCH_HESSIAN_MIN_N = 4000

#: Where the model allows it, :class:`RneaLoad` evaluates its active joints at every N by the closed
#: form of :mod:`kamambare.mechanics.rnea_trig` (M and g as exact trigonometric polynomials read off
#: Pinocchio once and checked against ``pin.rnea``; τ, its derivatives and the exact weighted Hessian
#: in a fixed number of numpy operations), the BATCH_* paths above only where it does not (a model the
#: check refuses) or with this False.  Measured (``python benchmarks/bench_swing_load.py``, CPU µs a
#: sample, Pinocchio per sample / closed form / vectorised, one run under load, load average 6; the
#: derivatives at a fresh point, the Hessian after the same point's derivatives, as the SQP calls
#: them): torques 1.7 / 0.58 / 4.5 at N = 100, 1.6 / 0.34 / 0.43 at 10⁴; derivatives 4.4 / 1.3 / 22
#: at 100, 4.8 / 1.5 / 3.6 at 10³, 4.3 / 3.2 / 2.5 at 10⁴ (the only figure where it is not the
#: fastest); the Hessian 20 / 1.3 / 52 at 100, 15 / 2.0 / 10 at 10⁴; derivatives and Hessian
#: together, an SQP iteration's load, faster at every N (in the SQP at N = 10⁴, one process, both
#: ways: the load 0.50–0.53 s against 0.73–0.79 s of ≈ 5 s).
CLOSED_FORM = True


def mirror_upper(M: np.ndarray) -> np.ndarray:
    """(…, n, n) symmetric from its upper triangle: M_ij for i ≤ j, M_ji for i > j (Pinocchio fills
    only the upper triangle of the mass matrix M = ∂τ/∂θ̈; the strict lower one is left stale)."""
    return np.where(np.triu(np.ones(M.shape[-2:], bool)), M, np.swapaxes(M, -1, -2))


@runtime_checkable
class StageLoad(Protocol):
    """What the optimiser needs from a stage's dynamics (joint side, SI)."""

    joint_names: tuple[str, ...]

    def torques(self, theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray) -> np.ndarray:
        """(N, n) load torques at t_1..t_N for (N, n) θ, θ̇, θ̈ at the same samples."""
        ...

    def derivatives(
        self, theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per-sample (N, n, n) ∂τ/∂θ, ∂τ/∂θ̇, ∂τ/∂θ̈ (entry [j, a, b] = ∂τ_a/∂x_b at t_j)."""
        ...


@dataclass(frozen=True)
class LoadSeries:
    """Load torques of chosen joints along a sampled trajectory (joint side).

    tau: (N, n) [N m].  dtau_dq, dtau_dv, dtau_da: (N, n, n), the exact
    partial derivatives of tau_j(t_k) with respect to the chosen joints'
    θ, θ̇, θ̈ at the same sample (the others held).
    """

    tau: np.ndarray
    dtau_dq: np.ndarray
    dtau_dv: np.ndarray
    dtau_da: np.ndarray
    #: a closed chain's dependent joints along the same samples, with their derivatives
    #: (:class:`DependentSeries`); None for a load without them
    dependent: object = None


@dataclass(frozen=True)
class DependentSeries:
    """The dependent joints of a closed chain along the samples t_1..t_N (joint side).

    A support stage's optimiser drives its independent joints; the others (the grounded legs'
    remaining joints) follow through the closure, and their motors carry what the contact
    distribution gives them.  Their currents count in the stage's loss as much as the
    independent ones', so the load hands them to the optimiser: per sample j the dependent
    joints' load torque τ_d [N m], speed θ̇_d [rad/s] and acceleration θ̈_d [rad/s²], all
    (N, m), functions of the independent joints' x_j = [θ_j, θ̇_j, θ̈_j] at the same sample
    (θ̇_d = N_d θ̇, θ̈_d = N_d θ̈ + a_d,d through the closure's tangent N and drift a_d).
    ``d_tau``, ``d_dtheta``, ``d_ddtheta``: (N, m, 3n) their derivatives with respect to x_j
    (columns θ, θ̇, θ̈ of the independent joints, in ``joint_names`` order); None when not asked.
    The motor current of a dependent joint follows from these by
    :func:`kamambare.mechanics.motor.invert_motor`.
    """

    names: tuple[str, ...]
    tau: np.ndarray
    dtheta: np.ndarray
    ddtheta: np.ndarray
    d_tau: np.ndarray | None = None
    d_dtheta: np.ndarray | None = None
    d_ddtheta: np.ndarray | None = None


def dependent_currents(dep: DependentSeries, motor, r: float  # type: ignore[no-untyped-def]
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """The dependent motors' armature current and voltage (N, m) [A, V] and ∂i/∂x (N, m, 3n).

    :func:`kamambare.mechanics.motor.invert_motor` for the dependent joints' motion:
    i_d = (J_m θ̈_d / r + B_m θ̇_d / r + r τ_d) / K_m, V_d = R_a i_d + K_b θ̇_d / r; linear in
    (τ_d, θ̇_d, θ̈_d), so ∂i_d/∂x follows from the series' own derivatives (None without them)."""
    from .motor import invert_motor

    ms = invert_motor(motor, r, dep.dtheta, dep.ddtheta, dep.tau)
    if dep.d_tau is None:
        return ms.current, ms.voltage, None
    Km = motor.K_m
    di = (motor.J_m / (r * Km)) * dep.d_ddtheta + (motor.B_m / (r * Km)) * dep.d_dtheta + (r / Km) * dep.d_tau
    return ms.current, ms.voltage, di


def _as_samples(x: np.ndarray, n: int, what: str) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.ndim != 2 or x.shape[1] != n:
        raise InputError(f"{what} must be (N, {n}), got shape {x.shape}")
    if not np.isfinite(x).all():
        raise InputError(f"{what} has non-finite entries")
    return x


class FiniteDifferenceDerivatives:
    """Mixin: time-local central-difference derivatives from ``torques`` alone.

    Because τ_j depends on sample j only, perturbing column b of θ at every
    sample at once gives ∂τ_j/∂θ_jb for all j: 2·3n torque evaluations.
    """

    fd_step: float = 1e-6

    def derivatives(self, theta, dtheta, ddtheta):  # type: ignore[no-untyped-def]
        x = [np.asarray(theta, float), np.asarray(dtheta, float), np.asarray(ddtheta, float)]
        N, n = x[0].shape
        out = []
        for p in range(3):
            D = np.empty((N, n, n))
            for b in range(n):
                h = self.fd_step * (1.0 + np.abs(x[p][:, b]).max())
                xp = [y.copy() for y in x]
                xm = [y.copy() for y in x]
                xp[p][:, b] += h
                xm[p][:, b] -= h
                D[:, :, b] = (self.torques(*xp) - self.torques(*xm)) / (2 * h)
            out.append(D)
        return tuple(out)

    def weighted_hessian(self, theta, dtheta, ddtheta, weights, step: float = 1e-5):  # type: ignore[no-untyped-def]
        """Per-sample (N, 3n, 3n) Hessian of Σ_a weights[j,a] τ_a(x_j), x_j = [θ_j, θ̇_j, θ̈_j].

        Central differences of the exact (or FD) first derivatives; symmetrised.
        """
        x = [np.asarray(theta, float), np.asarray(dtheta, float), np.asarray(ddtheta, float)]
        wts = np.asarray(weights, float)
        N, n = x[0].shape
        Hs = np.empty((N, 3 * n, 3 * n))
        for p in range(3):
            for b in range(n):
                h = step * (1.0 + np.abs(x[p][:, b]).max())
                xp = [y.copy() for y in x]
                xm = [y.copy() for y in x]
                xp[p][:, b] += h
                xm[p][:, b] -= h
                dp = self.derivatives(*xp)
                dm = self.derivatives(*xm)
                col = p * n + b
                for s in range(3):
                    # gradient of Σ_a w_a τ_a wrt x_s: Σ_a w_a ∂τ_a/∂x_s
                    gp = np.einsum("ja,jab->jb", wts, dp[s])
                    gm = np.einsum("ja,jab->jb", wts, dm[s])
                    Hs[:, s * n:(s + 1) * n, col] = (gp - gm) / (2 * h)
        return 0.5 * (Hs + Hs.transpose(0, 2, 1))


class RneaLoad(FiniteDifferenceDerivatives):
    """Load of chosen revolute joints of a fixed-base Pinocchio model, via RNEA.

    The active joints move; every other joint is locked at ``q_ref`` (zero
    speed and acceleration).  τ = RNEA(q, q̇, q̈)[active] with gravity
    ``gravity`` [m/s²] given in the base frame (default −9.81 ẑ).  Exact
    derivatives: ``pin.computeRNEADerivatives`` (∂τ/∂θ̈ is the mass matrix,
    symmetrised from Pinocchio's upper triangle).  ``full_torques`` also
    gives the locked joints' holding torques (always by Pinocchio).  ``torques``, ``derivatives``
    and ``weighted_hessian`` of the active joints: by the closed form of ``rnea_trig`` at any N
    where the model passes its check (``CLOSED_FORM``; measured against Pinocchio's on four legs,
    joint sets and gravities: ≤ 5.4e-15 of each quantity's scale, the tests asking 1e-12 for τ and
    1e-11 for the derivatives, tests/mechanics/test_rnea_trig.py; the Hessian exact); else they switch to all samples at once (``rnea_batch``, on the model with the
    locked joints merged into their bodies) from ``BATCH_TORQUES_MIN_N``,
    ``BATCH_DERIVATIVES_MIN_N`` and ``BATCH_HESSIAN_MIN_N`` samples, where every joint is revolute.
    """

    def __init__(
        self,
        model: pin.Model,
        joint_names: Sequence[str],
        q_ref: np.ndarray | None = None,
        gravity: np.ndarray | None = None,
    ) -> None:
        self.model = model.copy() if hasattr(model, "copy") else model
        if gravity is not None:
            g = np.asarray(gravity, dtype=float).reshape(3)
            self.model.gravity = pin.Motion(g, np.zeros(3))
        self.data = self.model.createData()
        self.joint_names = tuple(joint_names)
        self.idx_q = []
        self.idx_v = []
        for name in self.joint_names:
            if not self.model.existJointName(name):
                raise InputError(f"model has no joint {name!r}")
            j = self.model.joints[self.model.getJointId(name)]
            if j.nq != 1 or j.nv != 1:
                raise InputError(f"joint {name!r} is not a 1-DoF joint (nq={j.nq}, nv={j.nv})")
            self.idx_q.append(j.idx_q)
            self.idx_v.append(j.idx_v)
        self.idx_q = np.array(self.idx_q)
        self.idx_v = np.array(self.idx_v)
        self.q_ref = pin.neutral(self.model) if q_ref is None else np.asarray(q_ref, float).copy()
        if self.q_ref.shape != (self.model.nq,):
            raise InputError(f"q_ref must have shape ({self.model.nq},), got {self.q_ref.shape}")
        self._batch_built = False  # the vectorised evaluator, built at its first use (≈ 1.3 ms)
        self._trig_built = False  # the closed form (rnea_trig), built at its first use (≈ 5 ms)
        self._trig_point: tuple | None = None  # (θ, its M and g derivatives): the last point's

    def __getstate__(self):  # type: ignore[no-untyped-def]
        """Pickled without the kept point (its basis: ≈ 1.5 kB a sample, only a cache)."""
        state = self.__dict__.copy()
        state["_trig_point"] = None
        return state

    def _build_trig(self):  # type: ignore[no-untyped-def]
        """:class:`rnea_trig.TrigDynamics` of the active joints (the others locked at ``q_ref``), or
        None where the model is not one it represents exactly (its check against ``pin.rnea``)."""
        from .rnea_trig import TrigDynamics

        model = self.model
        data = model.createData()
        iq, iv = self.idx_q, self.idx_v
        ids = {model.getJointId(nm) for nm in self.joint_names}
        rooted = []
        for nm in self.joint_names:
            j, up = model.parents[model.getJointId(nm)], False
            while j > 0:
                up = up or j in ids
                j = model.parents[j]
            rooted.append(not up)

        def full(q):  # type: ignore[no-untyped-def]
            Q = self.q_ref.copy()
            Q[iq] = q
            return Q

        sub = np.ix_(iv, iv)

        def mass(q):  # type: ignore[no-untyped-def]
            return mirror_upper(pin.crba(model, data, full(q)))[sub]  # (crba fills its upper triangle)

        def gravity(q):  # type: ignore[no-untyped-def]
            return pin.computeGeneralizedGravity(model, data, full(q))[iv].copy()

        def rnea(q, v, a):  # type: ignore[no-untyped-def]
            V = np.zeros(model.nv)
            A = np.zeros(model.nv)
            V[iv], A[iv] = v, a
            return pin.rnea(model, data, full(q), V, A)[iv].copy()

        try:
            return TrigDynamics(self.n, mass, gravity, rnea, tuple(rooted))
        except ValueError:
            return None

    @property
    def exact_hessian(self) -> bool:
        """Whether ``weighted_hessian`` is the closed form's exact one (``CLOSED_FORM`` and the model
        passed its check): what the banded SQP's round-off shortcuts for N ≥ 1000 were measured on
        (the swing; :data:`kamambare.optimise.banded_sqp.FAR_STEP`, the refinement's backward-error
        stop), so they apply only where this is True — not to the finite-difference Hessians
        (:class:`FiniteDifferenceDerivatives`, this class without the closed form) nor to the drive's."""
        return self._use_trig() is not None

    def _use_trig(self):  # type: ignore[no-untyped-def]
        """The closed form where it applies (``CLOSED_FORM`` and the model passed its check), else None."""
        if not CLOSED_FORM:
            return None
        if not self._trig_built:
            self._trig = self._build_trig()
            self._trig_built = True
        return self._trig

    def _trig_parts(self, trig, th):  # type: ignore[no-untyped-def]
        """M's derivatives to the third and g's to the second at θ (they depend on θ only): the last
        point's kept, so that the Hessian at the point whose derivatives were just taken (the SQP's
        iterate) costs only its contractions."""
        last = self._trig_point
        if last is not None and last[0].shape == th.shape and np.array_equal(last[0], th):
            return last[1]
        parts = trig.parts(th, 2)
        self._trig_point = (th.copy(), parts)
        return parts

    def _build_batch(self):  # type: ignore[no-untyped-def]
        """The vectorised evaluator of the active joints' load, or (None, None, None).

        The locked joints are merged into their bodies (``pin.buildReducedModel`` at ``q_ref``:
        a locked joint is a rigid attachment), so the batch model has the active joints only;
        it is used where every joint of it is revolute (:func:`rnea_batch.supports`)."""
        from .rnea_batch import AnalyticRnea, supports

        active = set(self.joint_names)
        lock = [j for j in range(1, self.model.njoints) if self.model.names[j] not in active]
        red = pin.buildReducedModel(self.model, lock, self.q_ref) if lock else pin.Model(self.model)
        if not supports(red) or red.nv != self.n:
            return None, None, None
        idx = np.array([red.joints[red.getJointId(nm)].idx_q for nm in self.joint_names])
        cols = tuple(int(red.joints[red.getJointId(nm)].idx_v) for nm in self.joint_names)
        return AnalyticRnea(red, gravity=np.array(self.model.gravity.linear)), idx, cols

    def _batch_states(self, theta, dtheta, ddtheta):  # type: ignore[no-untyped-def]
        """θ, θ̇, θ̈ (N, n) in the batch model's joint order (checked as ``_configurations``)."""
        out = []
        for x in self._checked(theta, dtheta, ddtheta):
            y = np.empty_like(x)
            y[:, self._batch_q] = x
            out.append(y)
        return out

    def _use_batch(self, N: int, threshold: int) -> bool:
        if N < threshold:
            return False
        if not self._batch_built:
            self._batch, self._batch_q, self._batch_cols = self._build_batch()
            self._batch_built = True
        return self._batch is not None

    @property
    def n(self) -> int:
        return len(self.joint_names)

    def _configurations(self, theta, dtheta, ddtheta):  # type: ignore[no-untyped-def]
        th, dth, ddth = self._checked(theta, dtheta, ddtheta)
        N = th.shape[0]
        Q = np.tile(self.q_ref, (N, 1))
        V = np.zeros((N, self.model.nv))
        A = np.zeros((N, self.model.nv))
        Q[:, self.idx_q] = th
        V[:, self.idx_v] = dth
        A[:, self.idx_v] = ddth
        return Q, V, A

    def full_torques(self, theta, dtheta, ddtheta) -> np.ndarray:  # type: ignore[no-untyped-def]
        """(N, nv) torques of all joints (locked ones: the holding torque).

        A loop of ``pin.rnea``, not ``pin.rneaInParallel`` (one call, ≈ 0.1 against ≈ 0.3 ms at
        N = 100, the same to the bit): that call sets the process's OpenMP thread count
        (``omp_set_num_threads``) for every later user of Pinocchio in it, and its saving did not
        show in a whole SQP solve (≈ 3 ms of ≈ 78, within the noise)."""
        Q, V, A = self._configurations(theta, dtheta, ddtheta)
        out = np.empty((Q.shape[0], self.model.nv))
        model, data = self.model, self.data
        for j in range(Q.shape[0]):
            out[j] = pin.rnea(model, data, Q[j], V[j], A[j])
        return out

    def torques(self, theta, dtheta, ddtheta) -> np.ndarray:  # type: ignore[no-untyped-def]
        """(N, n) torques of the active joints: the closed form (``CLOSED_FORM``); else per-sample
        ``pin.rnea`` below ``BATCH_TORQUES_MIN_N`` samples, the vectorised RNEA from there (the
        closed form measured ≤ 1.3e-15 of the scale from Pinocchio's, the tests asking 1e-12 of
        every path)."""
        trig = self._use_trig()
        if trig is not None:
            th, dth, ddth = self._checked(theta, dtheta, ddtheta)
            return trig.torques(th, dth, ddth)
        if self._use_batch(np.shape(theta)[0], BATCH_TORQUES_MIN_N):
            Q, V, A = self._batch_states(theta, dtheta, ddtheta)
            return self._batch.torques(Q, V, A)[:, list(self._batch_cols)]
        return self.full_torques(theta, dtheta, ddtheta)[:, self.idx_v]

    def full_derivatives(self, theta, dtheta, ddtheta):  # type: ignore[no-untyped-def]
        """(N, nv, nv) ∂τ/∂q, ∂τ/∂v, ∂τ/∂a of all joints (M symmetrised)."""
        Q, V, A = self._configurations(theta, dtheta, ddtheta)
        N, nv = Q.shape[0], self.model.nv
        Dq = np.empty((N, nv, nv))
        Dv = np.empty((N, nv, nv))
        Da = np.empty((N, nv, nv))
        model, data = self.model, self.data
        # Pinocchio returns views of data.dtau_dq, data.dtau_dv and data.M (overwritten by the next
        # sample's call): the tuple assignment copies them.  Iterating the rows and assigning the
        # tuple at once halved this loop's Python overhead (≈ 8 → 4.5 µs a sample, swing, N = 100)
        rnea_d = pin.computeRNEADerivatives
        for j, (q, v, a) in enumerate(zip(Q, V, A)):
            Dq[j], Dv[j], Da[j] = rnea_d(model, data, q, v, a)
        return Dq, Dv, mirror_upper(Da)

    def derivatives(self, theta, dtheta, ddtheta):  # type: ignore[no-untyped-def]
        """Exact (N, n, n) ∂τ/∂θ, ∂τ/∂θ̇, ∂τ/∂θ̈ of the active joints: the closed form of
        ``rnea_trig`` (``CLOSED_FORM``; the basis at θ kept for the same point's Hessian); else
        ``computeRNEADerivatives`` a sample below ``BATCH_DERIVATIVES_MIN_N``, the vectorised
        closed form from there."""
        trig = self._use_trig()
        if trig is not None:
            th, dth, ddth = self._checked(theta, dtheta, ddtheta)
            _, Dq, Dv, M, _ = trig.derivatives(th, dth, ddth, parts=self._trig_parts(trig, th))
            return Dq, Dv, M  # (M is computed afresh from the kept parts: no copy needed)
        if self._use_batch(np.shape(theta)[0], BATCH_DERIVATIVES_MIN_N):
            Q, V, A = self._batch_states(theta, dtheta, ddtheta)
            c = list(self._batch_cols)
            _, Dq, Dv, Da = self._batch.derivatives(Q, V, A, self._batch_cols)
            M = mirror_upper(Da[:, c])  # (as below)
            return np.ascontiguousarray(Dq[:, c]), np.ascontiguousarray(Dv[:, c]), M
        iv = self.idx_v
        return tuple(D[:, iv][:, :, iv] for D in self.full_derivatives(theta, dtheta, ddtheta))

    def load(self, theta, dtheta, ddtheta):  # type: ignore[no-untyped-def]
        """τ and its derivatives in one pass (:class:`kamambare.mechanics.dynamics.LoadSeries`): with the
        closed form (``CLOSED_FORM``) one basis at θ for both — ``rnea_trig``'s derivatives give τ with
        them, the floats of :meth:`torques` (the same products of the same basis values: tested) — and
        that basis kept for the same point's Hessian; else :meth:`torques` and :meth:`derivatives`.
        The SQPs evaluate the line search's first trial so (``evaluate_load``): the full step is
        nearly always taken, and its derivatives are then the next iteration's, without a second
        pass over the samples (on the swing at N = 100, one ``torques`` call of ≈ 0.1–0.2 ms an
        iteration fewer)."""
        trig = self._use_trig()
        if trig is not None:
            th, dth, ddth = self._checked(theta, dtheta, ddtheta)
            tau, Dq, Dv, M, _ = trig.derivatives(th, dth, ddth, parts=self._trig_parts(trig, th))
            return LoadSeries(tau, Dq, Dv, M)
        return LoadSeries(self.torques(theta, dtheta, ddtheta), *self.derivatives(theta, dtheta, ddtheta))

    def _checked(self, theta, dtheta, ddtheta):  # type: ignore[no-untyped-def]
        """θ, θ̇, θ̈ as (N, n) float arrays, checked (InputError on a wrong shape or a non-finite entry)."""
        return (_as_samples(theta, self.n, "theta"), _as_samples(dtheta, self.n, "dtheta"),
                _as_samples(ddtheta, self.n, "ddtheta"))

    def weighted_hessian(self, theta, dtheta, ddtheta, weights, base=None,  # type: ignore[no-untyped-def]
                         step: float = 1.5e-8):
        """Per-sample (N, 3n, 3n) Hessian of φ = Σ_a w_a τ_a(θ, θ̇, θ̈).

        With the closed form (``CLOSED_FORM``, where the model passes its check) exact: the basis's
        θ-derivatives contracted with tables of M's, g's and the Christoffel symbols' coefficients
        (:meth:`rnea_trig.TrigDynamics.hessian`; ``step`` and ``base`` not used).  Else:
        τ = M(θ) θ̈ + h(θ, θ̇) + g(θ) with h = C(θ, θ̇) θ̇ a quadratic form in θ̇, so
        ∂²φ/∂θ̈² = ∂²φ/∂θ̈∂θ̇ = 0 and every other block follows from ∂τ/∂θ, ∂τ/∂θ̇ and M
        (Pinocchio's exact first derivatives) at θ + h_b e_b: forward differences in θ only,
        n derivative passes (step h_b ≈ √ε·(1 + |θ_b|); ``base`` = the derivatives at the point,
        if known).  The θ̇θ̇ block is the Christoffel form of those same differences of M,
        ∂²φ/∂θ̇_b∂θ̇_c = Σ_a w_a (∂M_ab/∂θ_c + ∂M_ac/∂θ_b − ∂M_bc/∂θ_a) (h_a = Σ Γ_abc θ̇_b θ̇_c,
        Γ_abc = ½(∂_c M_ab + ∂_b M_ac − ∂_a M_bc): exact for any rigid-body tree without
        velocity-dependent forces, which RNEA's is), in place of n more passes perturbing θ̇;
        the θ–θ̇ and θ̈ blocks by symmetry.  The θ̇-perturbed passes this replaces gave the
        same Hessian to the differences' O(h) (``tests/optimise/test_coupled.py``).
        From ``BATCH_HESSIAN_MIN_N`` samples on the θ columns are exact instead: ∂/∂θ_c of the
        vectorised closed-form derivatives by complex step (``rnea_batch``), the rest as above
        (``step`` and ``base`` are then not used).
        """
        x = [np.asarray(theta, float), np.asarray(dtheta, float), np.asarray(ddtheta, float)]
        wts = np.asarray(weights, float)
        N, n = x[0].shape
        trig = self._use_trig()
        if trig is not None:  # exact, from the closed form's basis at the point
            th, dth, ddth = self._checked(*x)
            if wts.shape != th.shape:
                raise InputError(f"weights must be {th.shape}, got {wts.shape}")
            return trig.hessian(th, dth, ddth, wts, parts=self._trig_parts(trig, th))
        Hs = np.zeros((N, 3 * n, 3 * n))
        if self._use_batch(N, BATCH_HESSIAN_MIN_N):
            # exact: ∂/∂θ_c of the closed-form derivatives by complex step (no subtraction)
            Q, V, A = self._batch_states(*x)
            c = list(self._batch_cols)
            d2, _ = self._batch.dtheta_derivatives(Q, V, A, self._batch_cols)
            for s_ in range(3):
                Hs[:, s_ * n:(s_ + 1) * n, :n] = np.einsum("ja,cjab->jbc", wts, d2[1 + s_][:, :, c])
            dM = d2[3][:, :, c].transpose(1, 0, 2, 3)  # dM[:, c] = ∂M/∂θ_c
            return self._finish_hessian(Hs, wts, dM, n)
        d0 = self.derivatives(*x) if base is None else base
        g0 = [np.einsum("ja,jab->jb", wts, d0[s_]) for s_ in range(3)]
        dM = np.empty((N, n, n, n))  # dM[:, c] = ∂M/∂θ_c (active block)
        for b in range(n):
            h = step * (1.0 + np.abs(x[0][:, b]).max())
            th_p = x[0].copy()
            th_p[:, b] += h
            dp = self.derivatives(th_p, x[1], x[2])
            for s_ in range(3):
                Hs[:, s_ * n:(s_ + 1) * n, b] = (np.einsum("ja,jab->jb", wts, dp[s_]) - g0[s_]) / h
            dM[:, b] = (dp[2] - d0[2]) / h
        return self._finish_hessian(Hs, wts, dM, n)

    @staticmethod
    def _finish_hessian(Hs, wts, dM, n):  # type: ignore[no-untyped-def]
        """Fill the θ̇θ̇ block (Christoffel form of dM[:, c] = ∂M/∂θ_c) and the rest by symmetry
        into Hs, whose θ columns (rows θ, θ̇, θ̈) hold ∂(λᵀ ∂τ/∂x)/∂θ_c."""
        # θ̇θ̇: Σ_a w_a (∂_c M_ab + ∂_b M_ac − ∂_a M_bc)
        T1 = np.einsum("ja,jcab->jbc", wts, dM)  # Σ_a w_a ∂_c M_ab
        T3 = np.einsum("ja,jabc->jbc", wts, dM)  # Σ_a w_a ∂_a M_bc
        Hvv = T1 + T1.transpose(0, 2, 1) - T3
        Hs[:, n:2 * n, n:2 * n] = 0.5 * (Hvv + Hvv.transpose(0, 2, 1))  # (a no-op when M's are mirrored)
        Hs[:, :n, n:2 * n] = Hs[:, n:2 * n, :n].transpose(0, 2, 1)  # θ–θ̇ from the θ columns
        # θ̈ columns from symmetry: H[x, a] = H[a, x]
        Hs[:, :2 * n, 2 * n:] = Hs[:, 2 * n:, :2 * n].transpose(0, 2, 1)
        Hs[:, 2 * n:, 2 * n:] = 0.0
        Hs[:, :n, :n] = 0.5 * (Hs[:, :n, :n] + Hs[:, :n, :n].transpose(0, 2, 1))
        return Hs


def SwingLoad(
    leg: int,
    active: Sequence[str] = ("q1", "q2", "q3"),
    locked: dict[str, float] | None = None,
    gravity: np.ndarray | None = None,
) -> RneaLoad:
    """The load of Kamambaré leg ``leg`` swinging on a fixed platform.

    active: the moving joints by short name ("q1".."q4"); locked: angles [rad]
    of the others (default q4 = 0); gravity [m/s²] in the platform frame
    (default −9.81 along the platform normal: the robot on a floor; a wall
    climb passes the tilted vector).
    """
    model = build_leg_model(leg)
    locked = {"q4": 0.0} if locked is None else dict(locked)
    q_ref = pin.neutral(model)
    for short, value in locked.items():
        name = f"leg{leg}_{short}"
        if not model.existJointName(name):
            raise InputError(f"leg {leg} has no joint {short!r}")
        q_ref[model.joints[model.getJointId(name)].idx_q] = value
    names = [f"leg{leg}_{s}" for s in active]
    for s in active:
        if s in locked:
            raise InputError(f"joint {s} of leg {leg} cannot be both active and locked")
    return RneaLoad(model, names, q_ref=q_ref, gravity=gravity)
