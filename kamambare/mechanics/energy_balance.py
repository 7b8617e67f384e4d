"""The energy balance of one joint's drive over a stage, exact for the discrete model.

The discrete model (:mod:`kamambare.mechanics.motor`): on interval j = [t_(j−1), t_j) the net
rotor torque u_j is constant (zero-order hold) and the armature current i_j = (u_j + r τ_drive,j)
/K_m is the one sampled at t_j (the cost Σ R_a i_j² Δt treats it as constant on the interval);
the rotor follows the exact ZOH solution of J_m θ̈_m + B_m θ̇_m = u_j.  Then, per interval
(Δθ_m,j = θ_m(t_j) − θ_m(t_(j−1)), Δθ_j = r Δθ_m,j joint side):

    E_el,j = ∫ V_a i_j dt = R_a i_j² Δt + K_b i_j Δθ_m,j                    (V_a = R_a i + K_b θ̇_m)
    K_m i_j Δθ_m,j = u_j Δθ_m,j + τ_drive,j Δθ_j
    u_j Δθ_m,j = ½ J_m (θ̇_m(t_j)² − θ̇_m(t_(j−1))²) + B_m ∫ θ̇_m² dt        (exact on the ZOH path)
    τ_drive,j Δθ_j = τ_j Δθ_j + τ_f,j Δθ_j + (τ_drive,j − τ_j − τ_f,j) Δθ_j

so, summed over the stage,

    E_el = Joule + joint work + Δ(rotor kinetic) + rotor viscous + joint friction + gearbox loss
           + (K_b − K_m) Σ i_j Δθ_m,j                                       (0 when K_b = K_m)

exactly.  The quadrature that makes it exact is the one above: the *interval* energy
R_a i_j² Δt + K_b i_j Δθ_m,j (the interval-mean voltage times i_j), not V_a(t_j) i_j Δt; the
difference Σ (V_a(t_j) i_j Δt − E_el,j) = K_b Σ i_j (θ̇_m(t_j) Δt − Δθ_m,j) is a grid error
(it vanishes as Δt → 0) and is reported as ``sampled_minus_exact_J``.  The rotor's viscous
term is computed independently of u (Gauss–Legendre on the ZOH solution re-integrated from
each interval's start), so the balance checks the plan's states against its controls.

For a dependent joint of a support stage the motion comes from the closure, not from a ZOH
input, and the rotor identity holds only to the grid's accuracy: its residual is reported.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ..robot.params import MotorParams
from .drive import DriveParams, interval_nodes, sign_pattern
from .motor import zoh, zoh_intervals

#: Gauss–Legendre nodes per sub-interval for ∫ θ̇_m² dt on the ZOH path (exact to rounding for
#: sub-intervals up to one rotor time constant J_m/B_m long).
GAUSS_NODES = 8


@dataclass(frozen=True)
class JointEnergy:
    """One joint's energy figures over a stage [J] (see the module text for each term)."""

    electrical_J: float
    joule_J: float
    joint_work_J: float
    rotor_kinetic_J: float
    rotor_viscous_J: float
    joint_friction_J: float
    gearbox_loss_J: float
    conversion_mismatch_J: float
    residual_J: float
    sampled_minus_exact_J: float

    def as_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in asdict(self).items()}

    @property
    def relative_residual(self) -> float:
        scale = max(abs(self.electrical_J), self.joule_J, abs(self.joint_work_J), 1e-300)
        return abs(self.residual_J) / scale


def _grid_sum(x: np.ndarray, dt: float | np.ndarray) -> float:
    """Σ_j x_j Δt_j: x.sum() Δt on a uniform grid (dt a scalar), Σ x_j Δt_j on a graded one."""
    return float(x.sum() * dt) if np.ndim(dt) == 0 else float((x * dt).sum())


def interval_electrical(current: np.ndarray, theta: np.ndarray, motor: MotorParams, r: float,
                        dt: float | np.ndarray) -> np.ndarray:
    """(N,) electrical energy per interval [J]: R_a i_j² Δt + K_b i_j Δθ_m,j.

    current (N,) [A] at t_1..t_N; theta (N+1,) joint side [rad] at t_0..t_N; dt [s] a scalar
    (uniform grid) or (N,) (a graded grid, :mod:`kamambare.optimise.time_grid`)."""
    i = np.asarray(current, float)
    dth_m = np.diff(np.asarray(theta, float)) / r
    return motor.R_a * i * i * dt + motor.K_b * i * dth_m


def zoh_viscous_loss(theta_m0: np.ndarray, dtheta_m0: np.ndarray, u: np.ndarray, motor: MotorParams,
                     dt: float) -> float:
    """B_m Σ_j ∫ θ̇_m² dt [J] on the exact ZOH path from each interval's start state
    (θ_m, θ̇_m)(t_(j−1)) under u_j: composite Gauss–Legendre, sub-intervals ≤ J_m/B_m."""
    if motor.B_m == 0.0:
        return 0.0
    if np.ndim(dt) == 1:
        return _graded_viscous_loss(theta_m0, dtheta_m0, u, motor, np.asarray(dt, float))
    T = motor.J_m / motor.B_m
    m = max(1, int(np.ceil(dt / T)))
    h = dt / m
    xg, wg = np.polynomial.legendre.leggauss(GAUSS_NODES)
    nodes = np.concatenate([k * h + 0.5 * h * (xg + 1.0) for k in range(m)])
    weights = np.tile(0.5 * h * wg, m)
    total = 0.0
    x0 = np.vstack([theta_m0, dtheta_m0])  # (2, N)
    for s, w in zip(nodes, weights):
        A, B = zoh(motor, float(s))
        speed = A[1] @ x0 + B[1] * u
        total += w * float(np.sum(speed * speed))
    return motor.B_m * total


def _graded_viscous_loss(theta_m0: np.ndarray, dtheta_m0: np.ndarray, u: np.ndarray, motor: MotorParams,
                         dts: np.ndarray) -> float:
    """:func:`zoh_viscous_loss` on a graded grid: the same composite rule in each interval (its
    sub-intervals ≤ J_m/B_m), the ZOH from the interval's start by :func:`zoh_intervals`."""
    T = motor.J_m / motor.B_m
    m = max(1, int(np.ceil(float(dts.max()) / T)))
    xg, wg = np.polynomial.legendre.leggauss(GAUSS_NODES)
    total = 0.0
    for k in range(m):
        for x, w in zip(xg, wg):
            frac = (k + 0.5 * (x + 1.0)) / m
            A, B = zoh_intervals(motor, frac * dts)
            speed = A[:, 1, 0] * theta_m0 + A[:, 1, 1] * dtheta_m0 + B[:, 1] * u
            total += float(np.sum(0.5 * (dts / m) * w * speed * speed))
    return motor.B_m * total


def joint_energy(theta: np.ndarray, dtheta: np.ndarray, u: np.ndarray, tau: np.ndarray,
                 current: np.ndarray, voltage: np.ndarray, motor: MotorParams, r: float, dt: float,
                 drive: DriveParams, zoh_path: bool = True) -> JointEnergy:
    """The balance of one joint (joint-side θ, θ̇ (N+1,) [rad, rad/s]; motor-side u (N,) [N m];
    mechanical joint torque τ (N,) [N m]; i_a, V_a (N,) [A, V] sampled at t_1..t_N).

    The drive's torque is read from the currents, τ_drive = (K_m i − u)/r (what the motor put
    into the gearbox); the joint friction τ_f from the exact model's sign pattern at the
    motion; the gearbox loss is the rest, (τ_drive − τ − τ_f) Δθ.

    ``zoh_path``: the joint's motion is the ZOH solution of u (an independent joint): the rotor's
    viscous loss is integrated on it; else (a dependent joint) by the rectangle rule."""
    th = np.asarray(theta, float)
    dth = np.asarray(dtheta, float)
    u = np.asarray(u, float)
    tau = np.asarray(tau, float)
    i = np.asarray(current, float)
    dth_m = dth / r
    d_theta = np.diff(th)
    d_theta_m = d_theta / r
    e_int = interval_electrical(i, th, motor, r, dt)
    electrical = float(e_int.sum())
    joule = float(motor.R_a * (i * i).sum() * dt) if np.ndim(dt) == 0 else float(motor.R_a * (i * i * dt).sum())
    tau_drive = (motor.K_m * i - u) / r
    if drive.at_midpoints:
        # the drive model's joint friction: averaged over the interval's nodes at their own speeds
        # θ̇_j + m_k θ̈(t_j⁻), θ̈(t_j⁻) = r (u_j − B_m θ̇_m(t_j)) / J_m (kamambare.mechanics.drive.interval_nodes)
        _, wk, mk = interval_nodes(motor, dt, drive.switch_nodes)
        ddth = r * (u - motor.B_m * dth_m[1:]) / motor.J_m
        fr = np.zeros_like(tau)
        for w_, m_ in zip(wk, mk):
            v = dth[1:] + (m_ if np.ndim(m_) == 0 else np.reshape(m_, -1)) * ddth
            fr += w_ * (drive.coulomb_Nm * sign_pattern(tau, v, drive).coulomb_sign + drive.viscous_Nms * v)
    else:
        pat = sign_pattern(tau, dth[1:], drive)
        fr = drive.coulomb_Nm * pat.coulomb_sign + drive.viscous_Nms * dth[1:]
    work = float((tau * d_theta).sum())
    friction = float((fr * d_theta).sum())
    gear = float(((tau_drive - tau - fr) * d_theta).sum())
    kinetic = 0.5 * motor.J_m * float(dth_m[-1] ** 2 - dth_m[0] ** 2)
    if zoh_path:
        viscous = zoh_viscous_loss(th[:-1] / r, dth_m[:-1], u, motor, dt)
    else:
        viscous = float(motor.B_m * (dth_m[1:] ** 2).sum() * dt) if np.ndim(dt) == 0 else \
            float(motor.B_m * _grid_sum(dth_m[1:] ** 2, dt))
    mismatch = float((motor.K_b - motor.K_m) * (i * d_theta_m).sum())
    residual = electrical - (joule + work + kinetic + viscous + friction + gear + mismatch)
    sampled = _grid_sum(np.asarray(voltage, float) * i, dt)
    return JointEnergy(electrical_J=electrical, joule_J=joule, joint_work_J=work, rotor_kinetic_J=kinetic,
                       rotor_viscous_J=viscous, joint_friction_J=friction, gearbox_loss_J=gear,
                       conversion_mismatch_J=mismatch, residual_J=residual,
                       sampled_minus_exact_J=sampled - electrical)


def sum_energies(items: list[JointEnergy]) -> dict[str, float]:
    """Term-by-term sums over joints [J] (the stage's balance)."""
    out: dict[str, float] = {}
    for e in items:
        for k, v in e.as_dict().items():
            out[k] = out.get(k, 0.0) + v
    return out
