"""The drive between the battery and a joint: H-bridge, motor, gearbox, joint friction.

Power path of one joint (joint side unless said otherwise; SI units)::

    battery --(H-bridge, η_bridge)--> armature V_a i_a --(motor)--> rotor --(gearbox)--> joint

The motor and the rotor are :mod:`kamambare.mechanics.motor`'s (i_a = (u + r τ_drive)/K_m,
V_a = R_a i_a + K_b θ̇_m).  This module decides τ_drive, the *joint-side equivalent of the
torque the rotor must put into the gearbox*, from the mechanical joint torque τ (the dynamics'
load) and the joint speed θ̇:

    τ_out = τ + τ_f(θ̇),     τ_f = β sgn(θ̇) + γ θ̇          (thesis (4.26), joint side)
    τ_drive = φ · τ_out,     φ = 1/η_fwd   driving  (τ_out θ̇ > 0: power flows to the joint)
                             φ = η_back    driven   (τ_out θ̇ < 0: the load back-drives the train)
                             φ = max(η_back, 0)  at rest (θ̇ = 0: a static hold)

so the rotor torque into the gearbox is r τ_drive [N m motor side].  η_back ≤ 0 is a self-locking
train: a static hold costs no current, and lowering a load needs the motor to drive it
(τ_drive has the sign of θ̇).  The ideal drive (η_fwd = η_back = 1, β = γ = 0) gives τ_drive = τ.

Where in the interval.  The model's current i_j is held over interval j = [t_(j−1), t_j) and
costed R_a i_j² Δt; the drive model takes τ and the switch at the interval's midpoint state
(``DriveParams.load_point``, :class:`MidpointLoad`: exact under the ZOH, local in the sample),
the midpoint rule.  At t_j (the thesis's sampling, "end") the rule is first order, and the drive's
optimum (hold cheaply, dash) makes its error large: a dash through a fast-changing load is costed
at the interval ends, and the interval that brings a dash to rest at t_j (θ̇(t_j) = 0) is costed
as a static hold.  Below, τ and θ̇ are the midpoint's.

Non-smoothness: a smooth model, its error reported.  sgn(θ̇) and the switch of φ with the sign
of the power are discontinuous.  A joint slower than ``rest_speed`` counts as at rest (the
gear train's static friction band: the exact model above with sgn θ̇ = 0 there).  The optimiser
sees a C² approximation (:func:`smooth_drive_torque`, :class:`SmoothDriveLoad`, exact
derivatives) that equals the exact model at rest and wherever |θ̇| ≥ ω, interpolates inside the
band |θ̇| < ω, and smooths |τ_out| at the scale ε = ``torque_scale_Nm``.  Inside the band the
smooth model is cheaper than the exact one (the transition from the hold's η_back to driving's
1/η_fwd), so a motion that creeps in the band is cheap to the optimiser and not to the robot:
the smoothing error is measured, not assumed.  :mod:`kamambare.gait.drive_solve` solves from the
ideal drive's optimum at ω = ``smoothing_start`` and halves ω until the exact model's Joule loss
for the optimiser's motion is within ``smoothing_tolerance`` of the smooth model's, down to
``smoothing_speed_rad_s`` at the least; the error is reported per stage.

The battery.  An H-bridge PWM drive of efficiency η_bridge takes from the battery
P_bat = P_el / η_bridge for a motor's electrical power P_el = V_a i_a > 0.  With regeneration off
(the default: a 719:1 plastic train hardly back-drives, and the bridge's body diodes dump what
comes back), P_el < 0 is lost, P_bat = 0; with it on, P_bat = η_bridge P_el.  The battery current
is Σ_motors P_bat / V_battery; its integral is the charge (not Σ |i_a| Δt, which is the charge
of a linear drive).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ..errors import InputError
from .dynamics import LoadSeries

# --------------------------------------------------------------------------- parameters

#: Per-mesh efficiency of a small plastic spur-gear stage on plain bearings (the usual
#: catalogue figure for such gearheads, 0.9 per stage; Tamiya publishes none).
MESH_EFFICIENCY = 0.9
#: Meshes of the Tamiya 70103 at 719:1.  Its three ratios 101, 269, 719 are 2 (8/3)^n for
#: n = 4, 5, 6 (to 0.2 %): one 2:1 stage and n stages of 8:3, so 719:1 has 7 meshes.
MESHES_719 = 7


#: ``DriveParams.load_point`` values (see there).
LOAD_POINTS = ("midpoint", "end")


def back_efficiency(forward_mesh: float, meshes: int) -> float:
    """Back-driving efficiency of ``meshes`` identical spur meshes of forward efficiency
    ``forward_mesh``: with a Coulomb friction angle per mesh, η_back = 2 − 1/η_fwd per mesh
    (the friction torque adds to the load in one direction and opposes it in the other)."""
    return (2.0 - 1.0 / forward_mesh) ** meshes


@dataclass(frozen=True)
class DriveParams:
    """``[drive]`` of the scenario: how the battery's power reaches the joint.

    efficiency_driving: η_fwd ∈ (0, 1], gearbox efficiency with power flowing motor → joint.
        Default 0.9⁷ = 0.478 (:data:`MESH_EFFICIENCY`, :data:`MESHES_719`).
    efficiency_driven: η_back ≤ 1, with power flowing joint → motor; ≤ 0 means self-locking.
        Default (2 − 1/0.9)⁷ = 0.438 (:func:`back_efficiency`).
    coulomb_Nm: β of (4.26) [N m] at the joint; viscous_Nms: γ [N m s/rad] at the joint.
        Default 0: the thesis gives no values; the gear train's load-proportional friction is
        in the efficiencies and the rotor's own in B_m (motor side).
    regeneration: credit negative electrical power to the battery (default False).
    bridge_efficiency: η_bridge ∈ (0, 1] of the H-bridge PWM drive.  Default 0.95: a MOSFET
        bridge carrying a few A has conduction and switching losses of a few per cent.
    rest_speed: [rad/s] joint side, below which the exact model counts a joint as at rest (a static
        hold).  Default 1e-3 rad/s: 0.72 rad/s (7 rpm) at the rotor, where a brushed motor is held by
        its cogging and brush friction; a joint at 1e-3 rad/s needs 17 min to turn 1 rad.
    torque_scale_Nm: ε [N m], the smoothing of |τ_out| (error ≤ (1/η_fwd − η_back) ε / 2).
    smoothing_start: the first smoothing speed ω [rad/s] the optimiser solves at, from the ideal
        drive's optimum.  Default 6.25e-3 rad/s: the widest band (of 0.025 / 2^k) at which a solve from
        the ideal optimum meets the smoothing tolerance on every stage of the default cycle at
        N = 100; at 0.025 rad/s stage I's motion is 9 % and the swings' 83–90 % off the exact model
        (they creep in the band), at 0.0125 rad/s stage I 9 % and four swings 5–10 %.  Starting
        wider only adds solves: the continuation's later ones reach the same losses to 0.1 % on the
        support stages (on two swing pairs 5–7 % lower: another local optimum of a non-convex problem).
    smoothing_speed_rad_s: the smallest ω [rad/s] the continuation goes to (ω halves from
        ``smoothing_start`` while the smoothing error exceeds ``smoothing_tolerance``).
        Default 3.125e-3 rad/s (one halving): the default cycle meets the tolerance at 6.25e-3 rad/s
        on every stage; a narrower band is costlier to the SQP (curvature ∝ 1/ω² in the band's
        concave part, where the dash's edge samples sit).  Must be ≥ ``rest_speed`` and ≤
        ``smoothing_start``.
    smoothing_tolerance: the largest |smooth − exact| / exact Joule loss of a stage's motion
        accepted [1].  Default 0.005: half the grid tolerance (1 %), so the smoothing is not the
        larger error of a reported figure.  A stage that does not meet it at
        ``smoothing_speed_rad_s`` is not converged (exit 4).
    solver_tol: the SQP's step tolerance for the drive's solves (1e-7 A: the currents to 0.1 µA;
        the smooth model's curvature near rest keeps the SQP from its default 1e-10).
    load_point: where in interval j = [t_(j−1), t_j) the drive model evaluates the load and its
        switch (the current i_j is held over the interval and costed R_a i_j² Δt).  "midpoint"
        (default): at the interval's midpoint state, exact under the ZOH and local in the sample
        (:func:`midpoint_matrix`, :class:`MidpointLoad`): the midpoint rule, second order in Δt, and
        the switch decided by the speed in the middle of the interval (the interval that brings a
        dash to rest at t_j moved all along it).  "end": at t_j, the thesis's sampling (kept for the
        comparison): a first-order rule whose error the drive's optimum makes large — it holds
        cheaply (η_back) and dashes (1/η_fwd), and a dash through a fast-changing load is costed at
        its interval ends: the default cycle's losses moved 2–4.8 % per doubling of N and swing
        II (l=2) at N = 100 was 11 % below its continuous-time loss (docs/drive-and-grid.md).
    switch_nodes: with "midpoint", the gearbox factor (and Coulomb sign) of interval j is averaged
        over this many Gauss–Legendre nodes of the interval, each at its own speed (exact under the
        ZOH for the independent joints, θ̇_d,mid + σ θ̈_d,mid for a closed chain's dependent ones),
        the load at the midpoint.  Default 1 (the midpoint's speed alone), chosen on the default
        cycle under the drive at its packaged N: with 1 every swing and III (l=2,4) is within the 1 %
        grid tolerance (0.02–0.85 %) and stage I is not (4.5 %); with 2, stage I is (0.59 %) and three
        swings are not (1.10–1.29 %); with 4 the swings' smoothing error exceeds its tolerance at
        6.25e-3 rad/s and their SQP stalls at 3.125e-3 (six stages not converged).  What more nodes
        buy: a joint that reverses inside an interval is part driving, part driven; at the midpoint
        alone its speed is ≈ 0 and the interval a cheap hold, and stage I's optimum puts its wind-up
        before the dash there (at N = 200 that interval costed 0.045 J against 0.32 J on its ZOH path).
    """

    efficiency_driving: float = MESH_EFFICIENCY ** MESHES_719
    efficiency_driven: float = back_efficiency(MESH_EFFICIENCY, MESHES_719)
    coulomb_Nm: float = 0.0
    viscous_Nms: float = 0.0
    regeneration: bool = False
    bridge_efficiency: float = 0.95
    rest_speed: float = 1e-3
    torque_scale_Nm: float = 1e-3
    smoothing_start: float = 0.00625
    smoothing_speed_rad_s: float = 0.003125
    smoothing_tolerance: float = 0.005
    solver_tol: float = 1e-7
    load_point: str = "midpoint"
    switch_nodes: int = 1

    def __post_init__(self) -> None:
        if not (isinstance(self.switch_nodes, (int, np.integer)) and not isinstance(self.switch_nodes, bool)
                and 1 <= self.switch_nodes <= 16):
            raise InputError(f"drive switch_nodes must be an integer in 1..16, got {self.switch_nodes!r}")
        if self.load_point not in LOAD_POINTS:
            raise InputError(f"drive load_point must be one of {', '.join(map(repr, LOAD_POINTS))}, "
                             f"got {self.load_point!r}")
        if not (np.isfinite(self.efficiency_driving) and 0.0 < self.efficiency_driving <= 1.0):
            raise InputError(f"drive efficiency_driving must be in (0, 1], got {self.efficiency_driving!r}")
        if not (np.isfinite(self.efficiency_driven) and self.efficiency_driven <= 1.0):
            raise InputError(f"drive efficiency_driven must be <= 1 (<= 0: self-locking), "
                             f"got {self.efficiency_driven!r}")
        for name in ("coulomb_Nm", "viscous_Nms"):
            val = getattr(self, name)
            if not (np.isfinite(val) and val >= 0.0):
                raise InputError(f"drive {name} must be >= 0, got {val!r}")
        if not (np.isfinite(self.bridge_efficiency) and 0.0 < self.bridge_efficiency <= 1.0):
            raise InputError(f"drive bridge_efficiency must be in (0, 1], got {self.bridge_efficiency!r}")
        if not (np.isfinite(self.rest_speed) and self.rest_speed > 0.0):
            raise InputError(f"drive rest_speed must be > 0, got {self.rest_speed!r}")
        for name in ("torque_scale_Nm", "smoothing_start", "smoothing_speed_rad_s", "smoothing_tolerance",
                     "solver_tol"):
            val = getattr(self, name)
            if not (np.isfinite(val) and val > 0.0):
                raise InputError(f"drive {name} must be > 0, got {val!r}")
        if not self.rest_speed <= self.smoothing_speed_rad_s <= self.smoothing_start:
            raise InputError(f"drive: rest_speed <= smoothing_speed_rad_s <= smoothing_start must hold, got "
                             f"{self.rest_speed!r}, {self.smoothing_speed_rad_s!r}, {self.smoothing_start!r}")

    @classmethod
    def ideal(cls) -> DriveParams:
        """The lossless drive of the thesis: no gearbox loss, no friction, regeneration
        credited through a lossless bridge."""
        return cls(efficiency_driving=1.0, efficiency_driven=1.0, coulomb_Nm=0.0, viscous_Nms=0.0,
                   regeneration=True, bridge_efficiency=1.0)

    @property
    def torque_is_ideal(self) -> bool:
        """τ_drive = τ exactly (the optimiser's load needs no wrapper)."""
        return (self.efficiency_driving == 1.0 and self.efficiency_driven == 1.0
                and self.coulomb_Nm == 0.0 and self.viscous_Nms == 0.0)

    @property
    def at_midpoints(self) -> bool:
        """The plan's moving joints' τ and currents are the intervals' midpoint values (the drive
        model with ``load_point = "midpoint"``; the ideal drive is the thesis's, sampled at t_j)."""
        return self.load_point == "midpoint" and not self.torque_is_ideal

    @property
    def self_locking(self) -> bool:
        return self.efficiency_driven <= 0.0


# --------------------------------------------------------------------------- the interval's midpoint


def midpoint_matrix(motor: Any, dt: float) -> np.ndarray:
    """(3, 3) M with [θ, θ̇, θ̈](t_j − Δt/2) = M [θ_j, θ̇_j, θ̈_j] for a joint under the ZOH (joint
    side; θ̈_j = θ̈(t_j⁻)).

    On the interval u_j is constant and J_m θ̈_m + B_m θ̇_m = u_j; backward from t_j by s, with
    λ = B_m/J_m and x = λ s: θ̈(t_j − s) = e^x θ̈_j, θ̇(t_j − s) = θ̇_j − s ((e^x − 1)/x) θ̈_j and
    θ(t_j − s) = θ_j − s θ̇_j + s² ((e^x − 1 − x)/x²) θ̈_j (B_m → 0: 1, 1 and 1/2).  Exact, linear
    and local in the sample: a load evaluated there keeps its per-sample blocks.  ``dt`` an (N,)
    array (a graded grid): (N, 3, 3), each interval's own."""
    if np.ndim(dt) == 1:
        return np.stack([midpoint_matrix(motor, float(d)) for d in np.asarray(dt, float)])
    dt = float(dt)
    if not (np.isfinite(dt) and dt > 0.0):
        raise InputError(f"time step must be positive and finite, got dt={dt!r}")
    h = 0.5 * dt
    x = float(motor.B_m) / float(motor.J_m) * h
    if x < 1e-4:  # the series of (e^x − 1)/x and (e^x − 1 − x)/x²
        k1, k2 = 1.0 + x / 2.0 + x * x / 6.0, 0.5 + x / 6.0 + x * x / 24.0
    else:
        k1, k2 = np.expm1(x) / x, (np.expm1(x) - x) / (x * x)
    return np.array([[1.0, -h, h * h * k2], [0.0, 1.0, -h * k1], [0.0, 0.0, np.exp(x)]])


class MidpointLoad:
    """The load ``inner`` evaluated at each interval's midpoint state x_mid = M x_j
    (:func:`midpoint_matrix`, per joint), with its derivatives, a closed chain's dependent series
    (the dependent joints at the midpoint: the closure at θ_mid, exact) and a weighted Hessian
    (when the inner load has one) carried back to x_j = [θ_j, θ̇_j, θ̈_j]: ∇_x = ∇_mid T,
    ∇²_x = Tᵀ ∇²_mid T with T = M ⊗ I_n."""

    def __init__(self, inner: Any, M: np.ndarray) -> None:
        self.inner = inner
        self.M = np.asarray(M, float)
        self.joint_names = tuple(inner.joint_names)
        n = len(self.joint_names)
        if self.M.ndim == 3:  # a graded grid: per sample (N, 3n, 3n)
            self.T = np.einsum("jab,cd->jacbd", self.M, np.eye(n)).reshape(self.M.shape[0], 3 * n, 3 * n)
        else:
            self.T = np.kron(self.M, np.eye(n))
        if hasattr(inner, "with_dependent"):
            self.with_dependent = self._with_dependent
        if hasattr(inner, "weighted_hessian"):
            self.weighted_hessian = self._weighted_hessian

    def state(self, theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray):  # type: ignore[no-untyped-def]
        M = self.M if self.M.ndim == 2 else self.M[:, :, :, None].transpose(1, 2, 0, 3)  # (3, 3, N, 1)
        th, dth, ddth = (np.asarray(a, float) for a in (theta, dtheta, ddtheta))
        return th + M[0, 1] * dth + M[0, 2] * ddth, dth + M[1, 2] * ddth, M[2, 2] * ddth

    def _carry(self, D: np.ndarray) -> np.ndarray:
        return D @ self.T

    def _dep(self, dep):  # type: ignore[no-untyped-def]
        if dep is None or dep.d_tau is None:
            return dep
        return replace(dep, d_tau=self._carry(dep.d_tau), d_dtheta=self._carry(dep.d_dtheta),
                       d_ddtheta=self._carry(dep.d_ddtheta))

    def torques(self, theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray) -> np.ndarray:
        return self.inner.torques(*self.state(theta, dtheta, ddtheta))

    def mechanical(self, theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray) -> np.ndarray:
        return mechanical_torques(self.inner, *self.state(theta, dtheta, ddtheta))

    def _with_dependent(self, theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray):  # type: ignore[no-untyped-def]
        tau, dep = self.inner.with_dependent(*self.state(theta, dtheta, ddtheta))
        return tau, self._dep(dep)

    def load(self, theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray) -> LoadSeries:
        x = self.state(theta, dtheta, ddtheta)
        both = getattr(self.inner, "load", None)
        s = both(*x) if both is not None else LoadSeries(self.inner.torques(*x), *self.inner.derivatives(*x))
        n = s.tau.shape[1]
        D = self._carry(np.concatenate([s.dtau_dq, s.dtau_dv, s.dtau_da], axis=2))
        return LoadSeries(s.tau, D[:, :, :n], D[:, :, n:2 * n], D[:, :, 2 * n:], self._dep(s.dependent))

    def derivatives(self, theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray):  # type: ignore[no-untyped-def]
        s = self.load(theta, dtheta, ddtheta)
        return s.dtau_dq, s.dtau_dv, s.dtau_da

    def _weighted_hessian(self, theta, dtheta, ddtheta, weights, base=None):  # type: ignore[no-untyped-def]
        """Tᵀ ∇²_mid T per sample (N, 3n, 3n): the inner load's weighted Hessian at the midpoint
        states carried back to x_j.  As two (batched) matrix products: the 3-operand ``einsum``
        before (no contraction order: N · (3n)⁴ products) took 20 ms a call at N = 800 (n = 3)
        against 0.4 ms, ≈ 0.36 s of the drive default's swing IV's 2N plan (18 calls); the same
        matrix to round-off (≈ 2e-16 of its largest entry; docs/speed.md, *Session 11: swing2n*)."""
        H = self.inner.weighted_hessian(*self.state(theta, dtheta, ddtheta), weights)
        Tt = np.swapaxes(self.T, -1, -2)
        return Tt @ H @ self.T


@functools.cache
def _gauss_legendre(K: int) -> tuple[np.ndarray, np.ndarray]:
    """numpy's K-point Gauss–Legendre nodes and weights on [−1, 1], computed once per K (read-only:
    :func:`interval_nodes` runs once per interval of a graded grid, and ``leggauss`` was ≈ 2.5 % of the
    drive cycle's stage I's time under cProfile)."""
    xg, wg = np.polynomial.legendre.leggauss(K)
    xg.setflags(write=False)
    wg.setflags(write=False)
    return xg, wg


def interval_nodes(motor: Any, dt: float, K: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """K Gauss–Legendre nodes of an interval of Δt [s]: (σ_k (K,) [s] from the midpoint, weights
    w_k (K,) summing to 1, m_k (K,) [s] with θ̇(t_mid + σ_k) = θ̇_j + m_k θ̈(t_j⁻) under the ZOH).
    With s_k = Δt/2 − σ_k before t_j: m_k = −s_k (e^x − 1)/x, x = λ s_k (:func:`midpoint_matrix`).
    ``dt`` an (N,) array (a graded grid): σ_k and m_k (K, N, 1), per interval."""
    if np.ndim(dt) == 1:  # (a graded grid has a few distinct Δt: each computed once, the same numbers)
        memo: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        parts = [memo[d] if d in memo else memo.setdefault(d, interval_nodes(motor, d, K))
                 for d in np.asarray(dt, float).tolist()]
        sig = np.stack([p[0] for p in parts], axis=1)[:, :, None]
        mm = np.stack([p[2] for p in parts], axis=1)[:, :, None]
        return sig, parts[0][1], mm
    xg, wg = _gauss_legendre(int(K))
    sigma = 0.5 * float(dt) * xg
    lam = float(motor.B_m) / float(motor.J_m)
    sk = 0.5 * float(dt) - sigma
    x = lam * sk
    k1 = np.where(x < 1e-4, 1.0 + x / 2.0 + x * x / 6.0, np.expm1(x) / np.where(x < 1e-4, 1.0, x))
    return sigma, 0.5 * wg, -sk * k1


class IntervalDriveLoad:
    """The optimiser's load under the drive with ``load_point = "midpoint"``: the mechanical load at
    each interval's midpoint state (:class:`MidpointLoad`) and the smooth τ_drive (or, with
    ``omega = None``, the exact switching map) averaged over ``drive.switch_nodes`` Gauss nodes of
    the interval, each at its own speed: τ̄_drive,j = Σ_k w_k τ_drive(τ_mid, v_k).  The independent
    joints' v_k = θ̇_j + m_k θ̈_j (exact under the ZOH, :func:`interval_nodes`); a closed chain's
    dependent joints' v_d,k = θ̇_d,mid + σ_k θ̈_d,mid.  Linear in the sample's own variables: the
    per-sample blocks stay.  Exact derivatives by the chain rule; the weighted Hessian (when the
    inner load has one) is the inner one carried to x_j plus the drive's own terms at each node."""

    def __init__(self, inner: Any, drive: DriveParams, omega: float | None, torque_scale: float, motor: Any,
                 dt: float, hessian: bool = True, drive_curvature: bool = False) -> None:
        self.inner = inner
        self.drive = drive
        self.omega = None if omega is None else float(omega)
        self.torque_scale = float(torque_scale)
        self.mid = MidpointLoad(inner, midpoint_matrix(motor, dt))
        self.sigma, self.w, self.m = interval_nodes(motor, dt, drive.switch_nodes)
        self.joint_names = tuple(inner.joint_names)
        if hasattr(inner, "with_dependent"):
            self.with_dependent = self._with_dependent
        if hessian:
            self.weighted_hessian = self._weighted_hessian
        elif drive_curvature and self.omega is not None:
            self.drive_curvature = self._drive_curvature

    # the map at one node: smooth (with derivatives) or exact (values)
    def _at(self, tau: np.ndarray, v: np.ndarray) -> SmoothDriveTorque:
        if self.omega is None:
            val = drive_torque(tau, v, self.drive)[0]
            z = np.zeros_like(val)
            return SmoothDriveTorque(val, z, z, z, z, z, z)
        return smooth_drive_torque(tau, v, self.drive, self.omega, self.torque_scale)

    def speeds(self, dtheta: np.ndarray, ddtheta: np.ndarray) -> np.ndarray:
        """(K, N, n) the independent joints' speeds at the nodes [rad/s]."""
        m = self.m[:, None, None] if self.m.ndim == 1 else self.m
        return np.asarray(dtheta, float)[None] + m * np.asarray(ddtheta, float)[None]

    def _mean(self, tau: np.ndarray, V: np.ndarray) -> list:
        return [self._at(tau, V[k]) for k in range(len(self.w))]

    def _dep(self, dep):  # type: ignore[no-untyped-def]
        """The dependent series (at the midpoint, derivatives in x_j) with τ_d → τ̄_drive,d."""
        if dep is None:
            return None
        ds = [self._at(dep.tau, dep.dtheta + sk * dep.ddtheta) for sk in self.sigma]
        value = sum(wk * d.value for wk, d in zip(self.w, ds))
        if dep.d_tau is None:
            return replace(dep, tau=value)
        d_tau = sum(wk * (d.d_tau[..., None] * dep.d_tau + d.d_dtheta[..., None]
                          * (dep.d_dtheta + (sk if np.ndim(sk) == 0 else sk[..., None]) * dep.d_ddtheta))
                    for wk, sk, d in zip(self.w, self.sigma, ds))
        return replace(dep, tau=value, d_tau=d_tau)

    def mechanical(self, theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray) -> np.ndarray:
        return self.mid.mechanical(theta, dtheta, ddtheta)

    def torques(self, theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray) -> np.ndarray:
        tau = self.mid.torques(theta, dtheta, ddtheta)
        return sum(wk * d.value for wk, d in zip(self.w, self._mean(tau, self.speeds(dtheta, ddtheta))))

    def _with_dependent(self, theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray):  # type: ignore[no-untyped-def]
        tau, dep = self.mid.with_dependent(theta, dtheta, ddtheta)
        value = sum(wk * d.value for wk, d in zip(self.w, self._mean(tau, self.speeds(dtheta, ddtheta))))
        return value, self._dep(dep)

    def load(self, theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray) -> LoadSeries:
        s = self.mid.load(theta, dtheta, ddtheta)
        ds = self._mean(s.tau, self.speeds(dtheta, ddtheta))
        value = sum(wk * d.value for wk, d in zip(self.w, ds))
        G = sum(wk * d.d_tau for wk, d in zip(self.w, ds))[:, :, None]
        gv = sum(wk * d.d_dtheta for wk, d in zip(self.w, ds))
        ga = sum(wk * mk * d.d_dtheta for wk, mk, d in zip(self.w, self.m, ds))
        Dv, Da = G * s.dtau_dv, G * s.dtau_da
        ar = np.arange(s.tau.shape[1])
        Dv[:, ar, ar] += gv
        Da[:, ar, ar] += ga
        return LoadSeries(value, G * s.dtau_dq, Dv, Da, self._dep(s.dependent))

    def derivatives(self, theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray):  # type: ignore[no-untyped-def]
        s = self.load(theta, dtheta, ddtheta)
        return s.dtau_dq, s.dtau_dv, s.dtau_da

    def _drive_curvature(self, theta, dtheta, ddtheta, weights, dep_weights=None):  # type: ignore[no-untyped-def]
        """The smooth drive map's own curvature, for a load without second derivatives (a closed chain,
        beside the SQP's secant): per sample (N, 3n, 3n) in x_j,
        Σ_a w_a Σ_k w_k [g_ττ,k ∇τ_a ∇τ_aᵀ + g_τv,k (∇τ_a ∇v_kᵀ + ∇v_k ∇τ_aᵀ) + g_vv,k ∇v_k ∇v_kᵀ]
        over the independent joints a (weights (N, n)) and, with ``dep_weights`` (N, m), a closed chain's
        dependent joints d the same with ∇τ_d and ∇v_d,k = ∇θ̇_d + σ_k ∇θ̈_d: the second derivatives of
        τ̄_drive(τ, v) in its two arguments with the mechanics' first derivatives (the mechanics' own
        second derivatives, ∇²τ and ∇²v_d, are left out: the secant's).  In the band |v| < ω
        g_vv ∝ 1/ω² (the smoothstep's curvature), what the secant learns only after a sample is in it."""
        s = self.mid.load(theta, dtheta, ddtheta)  # (a closed chain's load keeps its last evaluation: this one)
        V = self.speeds(dtheta, ddtheta)
        w = np.asarray(weights, float)
        N, n = s.tau.shape
        G = np.concatenate([s.dtau_dq, s.dtau_dv, s.dtau_da], axis=2)  # (N, n, 3n)
        H = np.zeros((N, 3 * n, 3 * n))

        def add(wk, d, Gt, Ev, wa):  # type: ignore[no-untyped-def]
            # Σ_a wa_a [g_ττ Gt_a Gt_aᵀ + g_τv (Gt_a Ev_aᵀ + Ev_a Gt_aᵀ) + g_vv Ev_a Ev_aᵀ] · w_k
            nonlocal H
            tt, tv, vv = wk * wa * d.d_tau_tau, wk * wa * d.d_tau_dtheta, wk * wa * d.d_dtheta_dtheta
            X = np.einsum("ja,jax,jay->jxy", tv, Gt, Ev)
            H = H + np.einsum("ja,jax,jay->jxy", tt, Gt, Gt) + X + X.transpose(0, 2, 1) \
                + np.einsum("ja,jax,jay->jxy", vv, Ev, Ev)

        for k, (wk, mk) in enumerate(zip(self.w, self.m)):
            E = np.zeros((N, n, 3 * n))  # ∇v_k,a: 1 at θ̇_a, m_k at θ̈_a
            ar = np.arange(n)
            E[:, ar, n + ar] = 1.0
            E[:, ar, 2 * n + ar] = np.reshape(mk, (-1, 1)) if np.ndim(mk) else mk
            add(wk, self._at(s.tau, V[k]), G, E, w)
        dep = s.dependent
        if dep_weights is not None and dep is not None and dep.d_tau is not None and len(dep.names):
            wd = np.asarray(dep_weights, float)
            for wk, sk in zip(self.w, self.sigma):
                sk3 = sk if np.ndim(sk) == 0 else np.reshape(sk, (-1, 1, 1))
                sk2 = sk if np.ndim(sk) == 0 else np.reshape(sk, (-1, 1))
                add(wk, self._at(dep.tau, dep.dtheta + sk2 * dep.ddtheta), dep.d_tau,
                    dep.d_dtheta + sk3 * dep.d_ddtheta, wd)
        return H

    def _weighted_hessian(self, theta, dtheta, ddtheta, weights, base=None):  # type: ignore[no-untyped-def]
        """Σ_a w_a Σ_k w_k [G_τ,k ∇²τ_a + g_τv,k (∇τ_a e_kᵀ + e_k ∇τ_aᵀ) + g_vv,k e_k e_kᵀ + g_ττ,k ∇τ_a ∇τ_aᵀ]
        per sample, e_k = ∇v_k (1 at θ̇_a, m_k at θ̈_a), ∇τ_a, ∇²τ_a in x_j (the inner load's at the
        midpoint carried back); without an inner Hessian its curvature is left out."""
        s = self.mid.load(theta, dtheta, ddtheta)
        ds = self._mean(s.tau, self.speeds(dtheta, ddtheta))
        w = np.asarray(weights, float)
        N, n = s.tau.shape
        G = sum(wk * d.d_tau for wk, d in zip(self.w, ds))
        inner_h = getattr(self.mid, "weighted_hessian", None)
        H = inner_h(theta, dtheta, ddtheta, w * G) if inner_h is not None else np.zeros((N, 3 * n, 3 * n))
        grad = np.concatenate([s.dtau_dq, s.dtau_dv, s.dtau_da], axis=2)
        for a in range(n):
            ga = grad[:, a, :]
            H += (w[:, a] * sum(wk * d.d_tau_tau[:, a] for wk, d in zip(self.w, ds)))[:, None, None] \
                * ga[:, :, None] * ga[:, None, :]
            for wk, mk, d in zip(self.w, self.m, ds):
                e = np.zeros((N, 3 * n))  # ∇v_k per sample (m_k per interval on a graded grid)
                e[:, n + a], e[:, 2 * n + a] = 1.0, np.broadcast_to(np.reshape(mk, -1), (N,))
                c = (wk * w[:, a] * d.d_tau_dtheta[:, a])[:, None, None]
                ge = ga[:, :, None] * e[:, None, :]
                H += c * (ge + ge.transpose(0, 2, 1))
                H += (wk * w[:, a] * d.d_dtheta_dtheta[:, a])[:, None, None] * (e[:, :, None] * e[:, None, :])
        return H


def at_load_point(inner: Any, drive: DriveParams, motor: Any, dt: float) -> Any:
    """``inner`` where the drive model evaluates it (``drive.load_point``): a :class:`MidpointLoad`
    for "midpoint", ``inner`` itself for "end"."""
    if drive.load_point == "end":
        return inner
    return MidpointLoad(inner, midpoint_matrix(motor, dt))


# --------------------------------------------------------------------------- the torque map


@dataclass(frozen=True)
class SignPattern:
    """Per sample t_1..t_N and joint (N, n): φ (the gearbox factor) and c ∈ {−1, 0, 1} (the
    Coulomb sign), the discrete choices of the drive model fixed for one solve."""

    phi: np.ndarray
    coulomb_sign: np.ndarray

    def same_as(self, other: SignPattern) -> bool:
        return (self.phi.shape == other.phi.shape and bool(np.array_equal(self.phi, other.phi))
                and bool(np.array_equal(self.coulomb_sign, other.coulomb_sign)))

    def differences(self, other: SignPattern) -> int:
        """How many (sample, joint) entries differ."""
        return int(np.sum((self.phi != other.phi) | (self.coulomb_sign != other.coulomb_sign)))


def sign_pattern(tau: np.ndarray, dtheta: np.ndarray, drive: DriveParams) -> SignPattern:
    """The pattern of the exact model at mechanical torques τ [N m] and speeds θ̇ [rad/s]
    (same shape): at rest (|θ̇| ≤ rest_speed) c = 0, φ = max(η_back, 0); moving, c = sgn θ̇ and
    φ = 1/η_fwd when τ_out θ̇ > 0 (driving), η_back otherwise (driven; τ_out = 0 gives 0 either way)."""
    tau = np.asarray(tau, float)
    dth = np.asarray(dtheta, float)
    moving = np.abs(dth) > drive.rest_speed
    c = np.where(moving, np.sign(dth), 0.0)
    tau_out = tau + drive.coulomb_Nm * c + drive.viscous_Nms * dth
    driving = moving & (tau_out * dth > 0.0)
    e0 = max(drive.efficiency_driven, 0.0)
    phi = np.where(driving, 1.0 / drive.efficiency_driving, np.where(moving, drive.efficiency_driven, e0))
    return SignPattern(phi, c)


def drive_torque(tau: np.ndarray, dtheta: np.ndarray, drive: DriveParams,
                 pattern: SignPattern | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(τ_drive, τ_f) [N m] joint side for mechanical τ [N m] and θ̇ [rad/s]: under ``pattern``
    (default: the exact model's own, :func:`sign_pattern`)
    τ_f = β c + γ θ̇ and τ_drive = φ (τ + τ_f)."""
    tau = np.asarray(tau, float)
    dth = np.asarray(dtheta, float)
    p = sign_pattern(tau, dth, drive) if pattern is None else pattern
    fr = drive.coulomb_Nm * p.coulomb_sign + drive.viscous_Nms * dth
    return p.phi * (tau + fr), fr


def holding_drive_torque(tau: np.ndarray, drive: DriveParams) -> np.ndarray:
    """τ_drive of a static hold (θ̇ = 0) [N m]: max(η_back, 0) τ.  Static Coulomb friction is
    not counted on to help (it may, by up to β; the hold is costed conservatively)."""
    return max(drive.efficiency_driven, 0.0) * np.asarray(tau, float)


def mechanical_torques(load: Any, theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray) -> np.ndarray:
    """The mechanical joint torques of ``load`` (a :class:`SmoothDriveLoad`'s inner ones) [N m]."""
    if isinstance(load, SmoothDriveLoad):
        return load.mechanical(theta, dtheta, ddtheta)
    return load.torques(theta, dtheta, ddtheta)


# --------------------------------------------------------------------------- battery


@dataclass(frozen=True)
class BatteryDraw:
    """What the battery delivers to a set of motors over a stage.

    energy_J: ∫ Σ P_bat dt [J]; charge_Ah: energy / V_battery / 3600 (the PWM drive's charge);
    bridge_loss_J: lost in the H-bridge; regeneration_lost_J: negative electrical energy
    dumped (regeneration off), 0 with it on; peak_current_A: max_j Σ_motors P_bat / V_battery.
    """

    energy_J: float
    charge_Ah: float
    bridge_loss_J: float
    regeneration_lost_J: float
    peak_current_A: float
    current_A: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))


def battery_draw(electrical_J: np.ndarray, dt: float | np.ndarray, drive: DriveParams,
                 battery_voltage: float) -> BatteryDraw:
    """From (N, m) per-interval electrical energies of m motors [J] (interval j: the energy
    delivered to the armature on [t_(j−1), t_j)), the battery's side through the H-bridge
    (``dt`` [s]: a scalar, or (N,) on a graded grid)."""
    e = np.asarray(electrical_J, float)
    if e.ndim == 1:
        e = e[:, None]
    eta = drive.bridge_efficiency
    pos = np.maximum(e, 0.0)
    neg = np.minimum(e, 0.0)
    if drive.regeneration:
        bat = pos / eta + neg * eta
        lost = 0.0
        bridge = float((pos / eta - pos).sum() + (-neg * (1.0 - eta)).sum())
    else:
        bat = pos / eta
        lost = float(-neg.sum())
        bridge = float((pos / eta - pos).sum())
    current = bat.sum(axis=1) / (np.asarray(dt) * battery_voltage) if e.shape[0] else np.zeros(0)
    energy = float(bat.sum())
    return BatteryDraw(energy_J=energy, charge_Ah=energy / battery_voltage / 3600.0, bridge_loss_J=bridge,
                       regeneration_lost_J=lost,
                       peak_current_A=float(current.max()) if current.size else 0.0, current_A=current)


# --------------------------------------------------------------------------- the smooth model


def _smoothstep(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """S(x) = 6x⁵ − 15x⁴ + 10x³ on [0, 1] (C² at both ends), 0 below, 1 above; with S' and S''."""
    xc = np.clip(x, 0.0, 1.0)
    inside = (x > 0.0) & (x < 1.0)
    S = xc**3 * (10.0 - 15.0 * xc + 6.0 * xc * xc)
    dS = np.where(inside, 30.0 * xc * xc * (1.0 - xc) ** 2, 0.0)
    ddS = np.where(inside, 60.0 * xc * (1.0 - xc) * (1.0 - 2.0 * xc), 0.0)
    return S, dS, ddS


@dataclass(frozen=True)
class SmoothDriveTorque:
    """The smooth τ_drive(τ, θ̇) and its partial derivatives, elementwise."""

    value: np.ndarray
    d_tau: np.ndarray
    d_dtheta: np.ndarray
    d_tau_tau: np.ndarray
    d_tau_dtheta: np.ndarray
    d_dtheta_dtheta: np.ndarray
    friction: np.ndarray


def smooth_drive_torque(tau: np.ndarray, dtheta: np.ndarray, drive: DriveParams, omega: float,
                        torque_scale: float) -> SmoothDriveTorque:
    """The smooth τ_drive the optimiser sees (C² in θ̇, C^∞ in τ), elementwise.

    The exact map is τ_drive = c₁ τ_out + c₂ |τ_out| sgn θ̇ with c₁ = (1/η_fwd + η_back)/2,
    c₂ = (1/η_fwd − η_back)/2 (φ = c₁ ± c₂ is 1/η_fwd driving, η_back driven) and
    τ_out = τ + β sgn θ̇ + γ θ̇.  Smoothed: sgn θ̇ → σ(θ̇/ω) = sgn(θ̇) S(|θ̇|/ω) (S the
    C² smoothstep 6x⁵ − 15x⁴ + 10x³, exact for |θ̇| ≥ ω [rad/s]: with the C¹ one, 3x² − 2x³, σ's
    second derivative jumps at θ̇ = 0 and the SQP chattered across it at the held samples) and |x| → A(x) = √(x² + ε²) − ε, ε = ``torque_scale``
    [N m] (|A(x) − |x|| ≤ ε).  So the two agree to c₂ ε + β/η_fwd... wherever |θ̇| ≥ ω, and a joint
    that pauses (θ̇ = 0) is costed at c₁ τ, the middle of its static range [η_back τ, τ/η_fwd]
    (how it arrived, driving or driven, decides where in it; the model cannot know)."""
    tau = np.asarray(tau, float)
    dth = np.asarray(dtheta, float)
    w, eps = float(omega), float(torque_scale)
    beta, gam = drive.coulomb_Nm, drive.viscous_Nms
    sg = np.sign(dth)
    Sa, dSa, ddSa = _smoothstep(np.abs(dth) / w)
    sig, dsig, ddsig = sg * Sa, dSa / w, sg * ddSa / (w * w)  # σ = sgn S(|θ̇|/ω), odd
    rho, drho, ddrho = Sa, sg * dSa / w, ddSa / (w * w)  # ρ = S(|θ̇|/ω), even
    fr = beta * sig + gam * dth
    df, ddf = beta * dsig + gam, beta * ddsig
    x = tau + fr
    root = np.sqrt(x * x + eps * eps)
    A, dA, ddA = root - eps, x / root, eps * eps / root**3
    e_f, e_b = 1.0 / drive.efficiency_driving, drive.efficiency_driven
    e0 = max(e_b, 0.0)
    c1, c2 = 0.5 * (e_f + e_b), 0.5 * (e_f - e_b)
    k = c1 - e0
    Gx = e0 + k * rho + c2 * dA * sig
    Gy = k * x * drho + c2 * A * dsig
    Gxx = c2 * ddA * sig
    Gxy = k * drho + c2 * dA * dsig
    Gyy = k * x * ddrho + c2 * A * ddsig
    return SmoothDriveTorque(value=e0 * x + k * x * rho + c2 * A * sig, d_tau=Gx, d_dtheta=Gx * df + Gy,
                             d_tau_tau=Gxx, d_tau_dtheta=Gxx * df + Gxy,
                             d_dtheta_dtheta=Gxx * df * df + 2.0 * Gxy * df + Gyy + Gx * ddf, friction=fr)


class SmoothDriveLoad:
    """A StageLoad handing the optimiser the smooth τ_drive (:func:`smooth_drive_torque`) of the
    wrapped load's τ; exact derivatives by the chain rule,
    ∂τ_drive/∂x = φ ∂τ/∂x + [x = θ̇_a] ∂τ_drive/∂θ̇_a."""

    def __init__(self, inner: Any, drive: DriveParams, omega: float, torque_scale: float) -> None:
        self.inner = inner
        self.drive = drive
        self.omega = float(omega)
        self.torque_scale = float(torque_scale)
        self.joint_names = tuple(inner.joint_names)
        if hasattr(inner, "with_dependent"):  # a closed chain: its dependent motors see the drive too
            self.with_dependent = self._with_dependent

    def _with_dependent(self, theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray):  # type: ignore[no-untyped-def]
        tau, dep = self.inner.with_dependent(theta, dtheta, ddtheta)
        return (smooth_drive_torque(tau, dtheta, self.drive, self.omega, self.torque_scale).value,
                self._drive_dependent(dep))

    def _drive_dependent(self, dep):  # type: ignore[no-untyped-def]
        """The dependent joints' series with τ_d replaced by their smooth τ_drive(τ_d, θ̇_d) and
        its derivatives by the chain rule (∂τ_drive/∂x = φ ∂τ_d/∂x + ∂τ_drive/∂θ̇_d ∂θ̇_d/∂x)."""
        if dep is None:
            return None
        d = smooth_drive_torque(dep.tau, dep.dtheta, self.drive, self.omega, self.torque_scale)
        if dep.d_tau is None:
            return replace(dep, tau=d.value)
        return replace(dep, tau=d.value,
                       d_tau=d.d_tau[..., None] * dep.d_tau + d.d_dtheta[..., None] * dep.d_dtheta)

    def mechanical(self, theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray) -> np.ndarray:
        return self.inner.torques(theta, dtheta, ddtheta)

    def torques(self, theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray) -> np.ndarray:
        return smooth_drive_torque(self.inner.torques(theta, dtheta, ddtheta), dtheta, self.drive, self.omega, self.torque_scale).value

    def _inner(self, theta, dtheta, ddtheta) -> LoadSeries:  # type: ignore[no-untyped-def]
        both = getattr(self.inner, "load", None)
        if both is not None:
            return both(theta, dtheta, ddtheta)
        return LoadSeries(self.inner.torques(theta, dtheta, ddtheta), *self.inner.derivatives(theta, dtheta, ddtheta))

    def load(self, theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray) -> LoadSeries:
        s = self._inner(theta, dtheta, ddtheta)
        d = smooth_drive_torque(s.tau, dtheta, self.drive, self.omega, self.torque_scale)
        phi = d.d_tau[:, :, None]
        Dv = phi * s.dtau_dv
        ar = np.arange(s.tau.shape[1])
        Dv[:, ar, ar] += d.d_dtheta
        return LoadSeries(d.value, phi * s.dtau_dq, Dv, phi * s.dtau_da, self._drive_dependent(s.dependent))

    def derivatives(self, theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray):  # type: ignore[no-untyped-def]
        s = self.load(theta, dtheta, ddtheta)
        return s.dtau_dq, s.dtau_dv, s.dtau_da


class _SmoothDriveLoadWithHessian(SmoothDriveLoad):
    #: the inner load's weighted Hessian method; absent, its curvature is left out (Gauss–Newton
    #: in the mechanics, exact in the drive's own switching terms)
    inner_hessian = "weighted_hessian"
    def weighted_hessian(self, theta, dtheta, ddtheta, weights, base=None):  # type: ignore[no-untyped-def]
        """Σ_a w_a [φ_a ∇²τ_a + g_τθ̇,a (∇τ_a e_aᵀ + e_a ∇τ_aᵀ) + g_θ̇θ̇,a e_a e_aᵀ] per sample
        (e_a: the θ̇_a coordinate; g_ττ = 0)."""
        s = self._inner(theta, dtheta, ddtheta)
        d = smooth_drive_torque(s.tau, dtheta, self.drive, self.omega, self.torque_scale)
        w = np.asarray(weights, float)
        inner_h = getattr(self.inner, self.inner_hessian, None)
        N, n = s.tau.shape
        H = inner_h(theta, dtheta, ddtheta, w * d.d_tau) if inner_h is not None else np.zeros((N, 3 * n, 3 * n))
        n = s.tau.shape[1]
        grad = np.concatenate([s.dtau_dq, s.dtau_dv, s.dtau_da], axis=2)
        for a in range(n):
            c = (w[:, a] * d.d_tau_dtheta[:, a])[:, None]
            H[:, :, n + a] += c * grad[:, a, :]
            H[:, n + a, :] += c * grad[:, a, :]
            H[:, n + a, n + a] += w[:, a] * d.d_dtheta_dtheta[:, a]
            H += (w[:, a] * d.d_tau_tau[:, a])[:, None, None] * grad[:, a, :, None] * grad[:, a, None, :]
        return H


def smooth_drive_load(inner: Any, drive: DriveParams, omega: float, torque_scale: float,
                      hessian: str = "drive", motor: Any = None, dt: float | None = None) -> Any:
    """The optimiser's load: :class:`SmoothDriveLoad` with a ``weighted_hessian`` made of the
    inner load's (when it has one) and the drive's own second-order terms; ``hessian = "none"``
    leaves it out (the SQP then uses its own secant); ``"secant+drive"`` (with ``motor`` and ``dt``, the
    midpoint load) leaves the weighted Hessian out too but gives the drive map's own curvature
    (``drive_curvature``, :class:`IntervalDriveLoad`), which the SQP adds beside its secant
    (:data:`kamambare.gait.drive_solve.DRIVE_CURVATURE`; at the samples, ``load_point = "end"``, it is
    "none"'s).  With ``motor`` and ``dt`` [s] given, it is
    evaluated where ``drive.load_point`` says (:func:`at_load_point`: the smooth drive at the
    interval's midpoint state, its switch on the midpoint speed); without, at the samples.  Where
    ``"secant+drive"`` cannot give the drive's curvature (``load_point = "end"``, or no ``motor``/``dt``)
    the load is "none"'s and says so in its ``hessian_note`` (absent otherwise)."""
    if motor is not None and dt is not None and drive.load_point == "midpoint":
        return IntervalDriveLoad(inner, drive, omega, torque_scale, motor, dt, hessian=hessian not in ("none", "secant+drive"),
                                 drive_curvature=hessian == "secant+drive")
    load = (SmoothDriveLoad(inner, drive, omega, torque_scale) if hessian in ("none", "secant+drive")
            else _SmoothDriveLoadWithHessian(inner, drive, omega, torque_scale))  # ("end": the secant alone)
    if hessian == "secant+drive":
        why = ("load_point = 'end'" if motor is not None and dt is not None
               else "no motor and dt given (the load at the samples)")
        load.hessian_note = (f"drive curvature ('secant+drive') not available with {why}: "
                             "the SQP's secant alone, as hessian = 'none'")
    return load
