"""Velocity and acceleration kinematics of chapter 3, in their corrected forms.

Leg in the air (§3.3), our convention (eq. 2.20, frame leg{l}_E):

* :func:`leg_jacobian` J_A of (3.31)–(3.33): rows v_A (3, in leg{l}_E) and ψ̇_l = q̇4;
* :func:`leg_jacobian_dot` J̇_A of (3.39); :func:`leg_acceleration` (3.38).

Platform on grounded legs (§3.2), the thesis's angles θ (kinematics.thesis_angles):

* :func:`thesis_Jq_leg` J_q_l of (3.8), columns [θ̇4, θ̇3, θ̇2] (θ̇1 does not move E);
* :func:`thesis_Jq_leg_dot` J̇_q_l of (3.28);
* :func:`omega_F` Ω_F of (3.10), :func:`euler_rate_matrix` E of (3.5) and its
  derivative (the matrices of 3.25), :func:`platform_Jx` J_x = J_x1 J_x2 of
  (3.11)–(3.17), :func:`platform_Jx_dot` (3.27)–(3.30).

The relation is J_q q̇ = J_x ẋ (3.14) with ẋ = [v_P, φ̇, θ̇, ψ̇] (Euler rates)
or, with ``rates="twist"``, ẋ = [v_P, ω] (J_x2 = I).
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import InputError
from .kinematics import _vec
from .params import DEFAULT, LEG_ANGLES, LegGeometry


# --------------------------------------------------------------------------- leg in the air
def _leg_q(q) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.ndim not in (1, 2) or q.shape[-1] != 4:
        raise InputError(f"leg joint vector must have shape (4,) or (N, 4), got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise InputError("leg joint vector contains NaN or inf")
    return q


def leg_jacobian(q, geometry: LegGeometry = DEFAULT.geometry) -> np.ndarray:
    """J_A (3.33), corrected: [v_A (frame leg{l}_E); ψ̇_l] = J_A q̇.  (4,) → (4, 4); (N, 4) → (N, 4, 4)."""
    q = _leg_q(q)
    g = geometry
    q1, q2, q3 = q[..., 0], q[..., 1], q[..., 2]
    c1, s1 = np.cos(q1), np.sin(q1)
    c2, s2 = np.cos(q2), np.sin(q2)
    c23, s23 = np.cos(q2 + q3), np.sin(q2 + q3)
    radial = c23 * g.L4bar + c2 * g.L3 + g.L2
    Z = s23 * g.L4bar + s2 * g.L3  # -∂radial/∂q2
    X = c23 * g.L4bar + c2 * g.L3  # ∂z/∂q2
    J = np.zeros(q.shape[:-1] + (4, 4))
    J[..., 0, 0] = -s1 * radial
    J[..., 1, 0] = c1 * radial
    J[..., 0, 1] = -Z * c1
    J[..., 1, 1] = -Z * s1
    J[..., 2, 1] = X
    J[..., 0, 2] = -s23 * g.L4bar * c1
    J[..., 1, 2] = -s23 * g.L4bar * s1
    J[..., 2, 2] = c23 * g.L4bar
    J[..., 3, 3] = 1.0
    return J


def leg_jacobian_printed(q, geometry: LegGeometry = DEFAULT.geometry) -> np.ndarray:
    """(3.33) exactly as printed (for the errata tests only)."""
    q = _vec(q, 4, "leg joint vector")
    g = geometry
    c1, s1 = math.cos(q[0]), math.sin(q[0])
    c2, s2 = math.cos(q[1]), math.sin(q[1])
    c23, s23 = math.cos(q[1] + q[2]), math.sin(q[1] + q[2])
    radial = c23 * g.L4bar + c2 * g.L3 + g.L2
    return np.array(
        [
            [-s1 * radial, (-s23 * g.L4bar - s2 * g.L3) * c1, -s23 * g.L4bar, 0.0],
            [c1 * radial, (-s23 * g.L4bar - s2 * g.L3) * s1, -s23 * g.L4bar, 0.0],
            [0.0, c23 * g.L4bar - c2 * g.L3, c23 * g.L4bar, 0.0],
            [c23, 0.0, 0.0, 1.0],
        ]
    )


def leg_jacobian_det(q, geometry: LegGeometry = DEFAULT.geometry):
    """det J_A = -L3 L̄4 sin q3 (c23 L̄4 + c2 L3 + L2): zero on (3.34) or at sin q3 = 0 (not 3.35)."""
    q = _leg_q(q)
    g = geometry
    radial = np.cos(q[..., 1] + q[..., 2]) * g.L4bar + np.cos(q[..., 1]) * g.L3 + g.L2
    return -g.L3 * g.L4bar * np.sin(q[..., 2]) * radial


def leg_jacobian_dot(q, dq, geometry: LegGeometry = DEFAULT.geometry) -> np.ndarray:
    """J̇_A (3.39), corrected, (4, 4)."""
    q = _vec(q, 4, "leg joint vector")
    dq = _vec(dq, 4, "leg joint velocity")
    g = geometry
    q1, q2, q3 = q[:3]
    d1, d2, d3 = dq[:3]
    d23 = d2 + d3
    c1, s1 = math.cos(q1), math.sin(q1)
    c2, s2 = math.cos(q2), math.sin(q2)
    c23, s23 = math.cos(q2 + q3), math.sin(q2 + q3)
    radial = c23 * g.L4bar + c2 * g.L3 + g.L2
    dradial = -s23 * d23 * g.L4bar - s2 * d2 * g.L3
    Z = s23 * g.L4bar + s2 * g.L3
    dZ = c23 * d23 * g.L4bar + c2 * d2 * g.L3
    dX = dradial  # X = radial - L2
    Jd = np.zeros((4, 4))
    Jd[0, 0] = -c1 * d1 * radial - s1 * dradial
    Jd[1, 0] = -s1 * d1 * radial + c1 * dradial
    Jd[0, 1] = -dZ * c1 + Z * s1 * d1
    Jd[1, 1] = -dZ * s1 - Z * c1 * d1
    Jd[2, 1] = dX
    Jd[0, 2] = -c23 * d23 * g.L4bar * c1 + s23 * g.L4bar * s1 * d1
    Jd[1, 2] = -c23 * d23 * g.L4bar * s1 - s23 * g.L4bar * c1 * d1
    Jd[2, 2] = -s23 * d23 * g.L4bar
    return Jd


def leg_acceleration(q, dq, ddq, geometry: LegGeometry = DEFAULT.geometry) -> np.ndarray:
    """(3.38): [a_A (frame leg{l}_E); ψ̈_l] = J̇_A q̇ + J_A q̈."""
    ddq = _vec(ddq, 4, "leg joint acceleration")
    return leg_jacobian_dot(q, dq, geometry) @ np.asarray(dq, float) + leg_jacobian(q, geometry) @ ddq


# --------------------------------------------------------------------------- platform
def thesis_Jq_leg(theta, geometry: LegGeometry = DEFAULT.geometry) -> np.ndarray:
    """J_q_l of (3.8): v_E = J_q_l [θ̇4, θ̇3, θ̇2], thesis angles θ = [θ1..θ4]."""
    t = _vec(theta, 4, "thesis joint vector")
    g = geometry
    c3, s3 = math.cos(t[2]), math.sin(t[2])
    c4, s4 = math.cos(t[3]), math.sin(t[3])
    c23, s23 = math.cos(t[1] + t[2]), math.sin(t[1] + t[2])
    R = c23 * g.L2 + c3 * g.L3
    S = s23 * g.L2 + s3 * g.L3
    return np.array(
        [
            [-s4 * R, -c4 * S, -c4 * g.L2 * s23],
            [c4 * R, -s4 * S, -s4 * g.L2 * s23],
            [0.0, R, c23 * g.L2],
        ]
    )


def thesis_Jq_leg_det(theta, geometry: LegGeometry = DEFAULT.geometry) -> float:
    """(3.22): det J_q_l = -L2 L3 sθ2 (cθ23 L2 + cθ3 L3)."""
    t = _vec(theta, 4, "thesis joint vector")
    g = geometry
    return -g.L2 * g.L3 * math.sin(t[1]) * (math.cos(t[1] + t[2]) * g.L2 + math.cos(t[2]) * g.L3)


def thesis_Jq_leg_dot(theta, dtheta, geometry: LegGeometry = DEFAULT.geometry) -> np.ndarray:
    """J̇_q_l of (3.28), corrected (a13, a23 carry θ̇4; see errata)."""
    t = _vec(theta, 4, "thesis joint vector")
    dt = _vec(dtheta, 4, "thesis joint velocity")
    g = geometry
    c3, s3 = math.cos(t[2]), math.sin(t[2])
    c4, s4 = math.cos(t[3]), math.sin(t[3])
    c23, s23 = math.cos(t[1] + t[2]), math.sin(t[1] + t[2])
    d3, d4, d23 = dt[2], dt[3], dt[1] + dt[2]
    R = c23 * g.L2 + c3 * g.L3
    S = s23 * g.L2 + s3 * g.L3
    dR = -s23 * d23 * g.L2 - s3 * d3 * g.L3
    dS = c23 * d23 * g.L2 + c3 * d3 * g.L3
    return np.array(
        [
            [-c4 * d4 * R - s4 * dR, s4 * d4 * S - c4 * dS, s4 * d4 * g.L2 * s23 - c4 * g.L2 * c23 * d23],
            [-s4 * d4 * R + c4 * dR, -c4 * d4 * S - s4 * dS, -c4 * d4 * g.L2 * s23 - s4 * g.L2 * c23 * d23],
            [0.0, dR, -s23 * d23 * g.L2],
        ]
    )


def platform_Jq(thetas, geometry: LegGeometry = DEFAULT.geometry) -> np.ndarray:
    """J_q of (3.16): block diagonal of J_q_l over the given legs' θ (list of (4,))."""
    blocks = [thesis_Jq_leg(t, geometry) for t in thetas]
    n = len(blocks)
    J = np.zeros((3 * n, 3 * n))
    for k, b in enumerate(blocks):
        J[3 * k : 3 * k + 3, 3 * k : 3 * k + 3] = b
    return J


def skew(v) -> np.ndarray:
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def omega_F(upsilon) -> np.ndarray:
    """Ω_F of (3.10): ω × Υ = Ω_F ω, i.e. Ω_F = -[Υ]×."""
    return -skew(_vec(upsilon, 3, "Υ"))


def euler_rate_matrix(phi: float, theta: float) -> np.ndarray:
    """E of (3.5): ω = E [φ̇, θ̇, ψ̇] for R = Rz(φ) Ry(θ) Rz(ψ)."""
    cf, sf, ct, st = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta)
    return np.array([[0.0, -sf, st * cf], [0.0, cf, st * sf], [1.0, 0.0, ct]])


def euler_rate_matrix_dot(phi: float, theta: float, dphi: float, dtheta: float) -> np.ndarray:
    """Ė, the second matrix of (3.25), corrected: ω̇ = E ẍ + Ė ẋ."""
    cf, sf, ct, st = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta)
    return np.array(
        [
            [0.0, -cf * dphi, ct * cf * dtheta - st * sf * dphi],
            [0.0, -sf * dphi, ct * sf * dtheta + st * cf * dphi],
            [0.0, 0.0, -st * dtheta],
        ]
    )


def euler_rate_matrix_dot_printed(phi, theta, psi, dphi, dtheta, dpsi) -> np.ndarray:
    """The second matrix of (3.25) as printed (errata tests only)."""
    cf, sf, ct, st = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return np.array(
        [
            [0.0, -cf * dphi, dtheta * ct - dpsi * sp],
            [0.0, sf * dphi, dtheta * ct - dpsi * cp],
            [0.0, 0.0, -dtheta * st],
        ]
    )


def upsilon(leg: int, R_OP, geometry: LegGeometry = DEFAULT.geometry) -> np.ndarray:
    """Υ_l = O R_P · P E_l (our platform frame, E_l at L1 along angle β_l)."""
    b = LEG_ANGLES[leg]
    return np.asarray(R_OP, float) @ np.array([geometry.L1 * math.cos(b), geometry.L1 * math.sin(b), 0.0])


def platform_Jx1(legs, R_OP, geometry: LegGeometry = DEFAULT.geometry) -> np.ndarray:
    """J_x1 of (3.17): rows [I, Ω_F_l] for each leg, (3n, 6)."""
    return np.vstack([np.hstack([np.eye(3), omega_F(upsilon(l, R_OP, geometry))]) for l in legs])


def platform_Jx2(phi: float, theta: float) -> np.ndarray:
    """J_x2 (3.13) as it should read: blockdiag(I3, E(φ, θ))."""
    J = np.eye(6)
    J[3:, 3:] = euler_rate_matrix(phi, theta)
    return J


def platform_Jx(legs, R_OP, euler=None, rates: str = "euler", geometry: LegGeometry = DEFAULT.geometry) -> np.ndarray:
    """J_x = J_x1 J_x2 (3.15).  ``euler`` = (φ, θ, ψ) of R_OP (default: first branch of 2.12)."""
    J1 = platform_Jx1(legs, R_OP, geometry)
    if rates == "twist":
        return J1
    if rates != "euler":
        raise InputError(f"rates must be 'euler' or 'twist', got {rates!r}")
    if euler is None:
        from .kinematics import euler_zyz_angles

        euler = euler_zyz_angles(R_OP)[0]
    return J1 @ platform_Jx2(euler[0], euler[1])


def platform_Jx_dot(legs, R_OP, omega, euler=None, euler_rates=None, rates: str = "euler",
                    geometry: LegGeometry = DEFAULT.geometry) -> np.ndarray:
    """J̇_x = J̇_x1 J_x2 + J_x1 J̇_x2 (3.27), with Ω̇_F = -[ω × Υ]× (3.29)."""
    omega = _vec(omega, 3, "ω")
    J1d = np.vstack(
        [np.hstack([np.zeros((3, 3)), omega_F(np.cross(omega, upsilon(l, R_OP, geometry)))]) for l in legs]
    )
    if rates == "twist":
        return J1d
    from .kinematics import euler_zyz_angles

    if euler is None:
        euler = euler_zyz_angles(R_OP)[0]
    E = euler_rate_matrix(euler[0], euler[1])
    if euler_rates is None:
        euler_rates = np.linalg.solve(E, omega)
    J2 = platform_Jx2(euler[0], euler[1])
    J2d = np.zeros((6, 6))
    J2d[3:, 3:] = euler_rate_matrix_dot(euler[0], euler[1], euler_rates[0], euler_rates[1])
    return J1d @ J2 + platform_Jx1(legs, R_OP, geometry) @ J2d
