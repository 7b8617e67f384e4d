"""Position kinematics of chapter 2: forward and inverse, leg and platform.

Two conventions meet here.

* **Ours** (eq. 2.20, the URDF): q = [q1, q2, q3, q4] of one leg, from the
  platform outwards.  In frame ``leg{l}_E`` (origin E_l, z normal to the
  platform, x radially away from P) the gripper point is eq. (2.20)::

      A = [(c23 L̄4 + c2 L3 + L2) c1, (c23 L̄4 + c2 L3 + L2) s1, s23 L̄4 + s2 L3]

  and the gripper frame (body frame of link 5, origin B, x along B → A) is
  R_EG = Rz(q1) Ry(-(q2 + q3)) Rx(q4).

* **The thesis's foot-to-platform chain** (table 2.1, eqs. 2.7 and 2.9), with
  angles θ = [θ1, θ2, θ3, θ4] (θ1 at E, θ4 at B) and Craig's modified DH
  T = Rz(θ4) Tz(L4) · Rx(π/2) Rz(θ3) · Tx(L3) Rz(θ2) · Rx(+π/2) Tx(L2) Rz(θ1) · Tx(L1).
  (Table 2.1 prints α = -π/2 on the θ1 row; only +π/2 reproduces the printed
  (2.7) and (2.9): see docs/errata.md.)

  The mapping, derived in the module's tests against Pinocchio's free-flyer
  model, for a grounded leg whose gripper is held as the thesis assumes
  (A_l R_B_l = I: link 5 perpendicular to the surface, the surface's normal
  +z of {O}, and the gripper's own yaw γ about that normal)::

      θ1 = q1,   θ2 = q2,   θ3 = q3 + π/2,   θ4 = q4 + γ,

      R_OG (our gripper frame) = Rz(γ) · [[0, 0, -1], [0, -1, 0], [-1, 0, 0]]
      R_OP (our platform frame) = R_P^thesis (2.7) · Ry(π) · Rz(-β_l)

  where β_l is the angle of E_l round the platform (params.LEG_ANGLES).  The
  thesis's platform frame is the DH frame of joint 1 moved to P: its z is
  *minus* the platform normal and its x points from E_l to P; our platform
  frame has z along the normal.  γ = 0 is the thesis's A R_B = I exactly.

Errors: shapes and NaNs raise :class:`~kamambare.errors.InputError`; targets
outside a workspace raise :class:`~kamambare.errors.UnreachableError` with the
leg, the target and the bound broken in the message.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import InputError, UnreachableError
from .params import DEFAULT, LEG_ANGLES, LegGeometry

TWO_PI = 2.0 * math.pi
#: Numerical slack on the workspace bounds [m] (targets exactly on a
#: boundary are reachable; round-off must not make them fail).
REACH_TOL = 1e-12

#: Our gripper frame in {O} for γ = 0 (x_G = -z_O: link 5 pointing into the surface).
R_OG0 = np.array([[0.0, 0.0, -1.0], [0.0, -1.0, 0.0], [-1.0, 0.0, 0.0]])


# --------------------------------------------------------------------------- helpers
def wrap(angle):
    """Wrap angles to (-π, π]."""
    a = np.mod(np.asarray(angle, dtype=float) + math.pi, TWO_PI) - math.pi
    a = np.where(a == -math.pi, math.pi, a)
    return a if a.ndim else float(a)


def _vec(x, n: int, what: str, leg: int | None = None) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{what} must be numeric, got {x!r}", leg=leg) from exc
    if a.shape != (n,):
        raise InputError(f"{what} must have shape ({n},), got shape {a.shape}", leg=leg)
    if not np.all(np.isfinite(a)):
        raise InputError(f"{what} contains NaN or inf: {np.array2string(a, precision=4)}", leg=leg)
    return a


def _scalar(x, what: str, leg: int | None = None) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{what} must be a real number, got {x!r}", leg=leg) from exc
    if not math.isfinite(v):
        raise InputError(f"{what} is {v}", leg=leg)
    return v


def _leg(leg) -> int:
    if leg not in LEG_ANGLES:
        raise InputError(f"leg must be one of {tuple(LEG_ANGLES)}, got {leg!r}")
    return int(leg)


def _fmt(v) -> str:
    return np.array2string(np.asarray(v, dtype=float), precision=4, separator=", ")


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# --------------------------------------------------------------------------- Euler Z-Y'-Z''
def euler_zyz_matrix(phi: float, theta: float, psi: float) -> np.ndarray:
    """R(Z', φ) R(Y', θ) R(Z'', ψ), eq. (2.10); the correct form of (2.11).

    (2.11) prints element (2,2) as -sφ cθ sψ + cφ sψ; it is -sφ cθ sψ + cφ cψ.
    """
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return np.array(
        [
            [cf * ct * cp - sf * sp, -cf * ct * sp - sf * cp, cf * st],
            [sf * ct * cp + cf * sp, -sf * ct * sp + cf * cp, sf * st],
            [-st * cp, st * sp, ct],
        ]
    )


#: |sin θ| below this is treated as the degenerate case θ = 0 or π.
EULER_DEGENERATE_TOL = 1e-12


def euler_zyz_angles(R) -> list[tuple[float, float, float]]:
    """Every (φ, θ, ψ) with euler_zyz_matrix(φ, θ, ψ) = R, eq. (2.12), angles in (-π, π].

    Regular case (sin θ ≠ 0): two branches, θ = ±arccos R33 (2.12 writes the
    second as 2π - arccos R33), paired as (φ, θ, ψ) and (φ + π, -θ, ψ + π).

    Degenerate cases (only a sum or difference is defined; one tuple returned,
    the documented choice φ = 0):

    * θ = 0:  R = Rz(φ + ψ); returns (0, 0, φ + ψ) with φ + ψ = atan2(R21, R11).
    * θ = π:  R = Rz(φ - ψ) Ry(π); returns (0, π, ψ) with ψ = atan2(R21, -R11)
      (= ψ - φ of any other representation).
    """
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3):
        raise InputError(f"rotation matrix must have shape (3, 3), got {R.shape}")
    if not np.all(np.isfinite(R)):
        raise InputError("rotation matrix contains NaN or inf")
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-9 or np.linalg.det(R) < 0:
        raise InputError("not a rotation matrix (RᵀR ≠ I or det R < 0)")
    c = min(1.0, max(-1.0, R[2, 2]))
    s = math.hypot(R[0, 2], R[1, 2])  # |sin θ|, better conditioned than sqrt(1 - c²)
    if s < EULER_DEGENERATE_TOL:
        if c > 0:
            return [(0.0, 0.0, float(wrap(math.atan2(R[1, 0], R[0, 0]))))]
        return [(0.0, math.pi, float(wrap(math.atan2(R[1, 0], -R[0, 0]))))]
    theta = math.atan2(s, c)
    phi = math.atan2(R[1, 2], R[0, 2])
    psi = math.atan2(R[2, 1], -R[2, 0])
    return [
        (float(wrap(phi)), float(theta), float(wrap(psi))),
        (float(wrap(phi + math.pi)), float(-theta), float(wrap(psi + math.pi))),
    ]


# --------------------------------------------------------------------------- leg in the air
def leg_fk(q, geometry: LegGeometry = DEFAULT.geometry) -> np.ndarray:
    """Gripper point A in frame leg{l}_E, eq. (2.20).  q: (4,) or (N, 4) → (3,) or (N, 3)."""
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (4,) or q.ndim > 2:
        raise InputError(f"leg joint vector must have shape (4,) or (N, 4), got {q.shape}")
    g = geometry
    q1, q2, q3 = q[..., 0], q[..., 1], q[..., 2]
    radial = np.cos(q2 + q3) * g.L4bar + np.cos(q2) * g.L3 + g.L2
    return np.stack(
        [radial * np.cos(q1), radial * np.sin(q1), np.sin(q2 + q3) * g.L4bar + np.sin(q2) * g.L3],
        axis=-1,
    )


def leg_gripper_rotation(q) -> np.ndarray:
    """Rotation of the gripper frame (link 5) in leg{l}_E: Rz(q1) Ry(-(q2+q3)) Rx(q4)."""
    q = _vec(q, 4, "leg joint vector")
    return rot_z(q[0]) @ rot_y(-(q[1] + q[2])) @ rot_x(q[3])


@dataclass(frozen=True)
class LegWorkspace:
    """The reach test of one leg's branch, the corrected (2.55).

    With ρ the signed radial distance of A from the q1 axis (ρ > 0 on the
    branch q1 = atan2(y, x), ρ < 0 on q1 + π) and d the distance of A from
    the q2 axis D in the leg's plane, d² = (ρ - L2)² + z²:

        (L̄4 - L3)² ≤ d² ≤ (L̄4 + L3)²      (printed reversed in 2.55)
    """

    rho: float
    d: float
    d_min: float
    d_max: float

    @property
    def reachable(self) -> bool:
        return self.d_min - REACH_TOL <= self.d <= self.d_max + REACH_TOL


def leg_workspace(A_E, leg: int = 1, geometry: LegGeometry = DEFAULT.geometry) -> list[LegWorkspace]:
    """The reach test (2.55), corrected, for both q1 branches of target A (frame leg{l}_E)."""
    leg = _leg(leg)
    A = _vec(A_E, 3, "target", leg)
    g = geometry
    rho = math.hypot(A[0], A[1])
    out = []
    for r in (rho, -rho):
        d = math.hypot(r - g.L2, A[2])
        out.append(LegWorkspace(r, d, abs(g.L4bar - g.L3), g.L4bar + g.L3))
    return out


def leg_in_workspace(A_E, leg: int = 1, geometry: LegGeometry = DEFAULT.geometry) -> bool:
    return any(w.reachable for w in leg_workspace(A_E, leg, geometry))


def leg_ik(A_E, psi: float = 0.0, leg: int = 1, geometry: LegGeometry = DEFAULT.geometry) -> np.ndarray:
    """Every real joint vector of leg ``leg`` reaching A (in frame leg{l}_E), eqs. (2.50)–(2.61).

    Returns an array (n, 4), n ∈ {1, 2, 4}: the branches q1 = atan2(y, x)
    (radial distance ρ = +√(x²+y²)) and q1 + π (ρ = -√(x²+y²)), each with
    elbow up and elbow down (q3 = ±arccos of the corrected 2.54; one branch
    when the elbow is straight or folded, |q3| < 1e-7 or within 1e-7 of π).  q4 = psi (ψ_l = θ4, it does not
    move A).  Angles wrapped to (-π, π].  Joint limits are not applied.

    On the q1 axis (x = y = 0) q1 is undefined; the documented choice is
    q1 = 0 (and π).

    Raises UnreachableError when no branch is real (the message names the leg,
    the target and the bound broken), InputError on bad shapes or NaN.
    """
    leg = _leg(leg)
    A = _vec(A_E, 3, "target", leg)
    psi = _scalar(psi, "psi", leg)
    g = geometry
    x, y, z = A
    base = math.atan2(y, x) if math.hypot(x, y) > 0.0 else 0.0
    sols: list[np.ndarray] = []
    for w, q1 in zip(leg_workspace(A, leg, g), (base, base + math.pi)):
        if not w.reachable:
            continue
        u = w.rho - g.L2  # in-plane horizontal distance from D
        c3 = (w.d**2 - g.L3**2 - g.L4bar**2) / (2.0 * g.L3 * g.L4bar)
        c3 = min(1.0, max(-1.0, c3))
        a3 = math.acos(c3)
        for q3 in ((a3, -a3) if a3 > 1e-7 and math.pi - a3 > 1e-7 else (a3,)):
            q2 = math.atan2(z, u) - math.atan2(g.L4bar * math.sin(q3), g.L3 + g.L4bar * math.cos(q3))
            sols.append(np.array([wrap(q1), wrap(q2), wrap(q3), wrap(psi)]))
    if not sols:
        w = leg_workspace(A, leg, g)[0]  # the ρ > 0 branch is the nearer one
        if w.d > w.d_max:
            bound = f"beyond the reach L3 + L̄4 = {w.d_max:.4g} m"
        else:
            bound = f"inside the dead zone |L̄4 - L3| = {w.d_min:.4g} m"
        raise UnreachableError(
            f"target {_fmt(A)} (frame leg{leg}_E) is {np.linalg.norm(A):.4g} m from E and "
            f"{w.d:.4g} m from D (the q2 axis), {bound}",
            leg=leg,
        )
    return np.array(sols)


# --------------------------------------------------------------------------- grounded leg, thesis's chain
def thesis_angles(q, gamma: float = 0.0) -> np.ndarray:
    """Our [q1..q4] → the thesis's [θ1..θ4] of (2.7)/(2.9) (see the module docstring)."""
    q = _vec(q, 4, "leg joint vector")
    return np.array([q[0], q[1], q[2] + math.pi / 2, q[3] + gamma])


def our_angles(theta, gamma: float = 0.0) -> np.ndarray:
    """The thesis's [θ1..θ4] → our [q1..q4], angles wrapped to (-π, π]."""
    t = _vec(theta, 4, "thesis joint vector")
    return wrap(np.array([t[0], t[1], t[2] - math.pi / 2, t[3] - gamma]))


def gripper_rotation_grounded(gamma: float = 0.0) -> np.ndarray:
    """Our gripper frame in {O} for a grounded leg held as the thesis assumes, yaw γ."""
    return rot_z(gamma) @ R_OG0


def thesis_platform_rotation(theta) -> np.ndarray:
    """O R_P of eq. (2.7) (the thesis's platform frame) from θ = [θ1..θ4]."""
    t1, t2, t3, t4 = _vec(theta, 4, "thesis joint vector")
    c1, s1, c4, s4 = math.cos(t1), math.sin(t1), math.cos(t4), math.sin(t4)
    c23, s23 = math.cos(t2 + t3), math.sin(t2 + t3)
    return np.array(
        [
            [c4 * c23 * c1 + s4 * s1, -c4 * c23 * s1 + s4 * c1, c4 * s23],
            [s4 * c23 * c1 - c4 * s1, -s4 * c23 * s1 - c4 * c1, s4 * s23],
            [s23 * c1, -s23 * s1, -c23],
        ]
    )


def thesis_BP(theta, geometry: LegGeometry = DEFAULT.geometry) -> np.ndarray:
    """O B_l P of eq. (2.9) from θ = [θ1..θ4]."""
    t1, t2, t3, t4 = _vec(theta, 4, "thesis joint vector")
    g = geometry
    c1, s1, c4, s4 = math.cos(t1), math.sin(t1), math.cos(t4), math.sin(t4)
    c23, s23, c3, s3 = math.cos(t2 + t3), math.sin(t2 + t3), math.cos(t3), math.sin(t3)
    inner = c23 * g.L2 + c3 * g.L3
    return np.array(
        [
            (c4 * c23 * c1 + s4 * s1) * g.L1 + c4 * inner,
            (s4 * c23 * c1 - c4 * s1) * g.L1 + s4 * inner,
            s23 * c1 * g.L1 + s23 * g.L2 + s3 * g.L3 + g.L4,
        ]
    )


def thesis_dh_chain(theta, geometry: LegGeometry = DEFAULT.geometry, alpha1: float = math.pi / 2) -> np.ndarray:
    """B_l T_P from table 2.1 (Craig's modified DH), 4x4; ``alpha1`` is the θ1 row's α."""
    t1, t2, t3, t4 = _vec(theta, 4, "thesis joint vector")
    g = geometry

    def T(R=np.eye(3), p=(0.0, 0.0, 0.0)):
        M = np.eye(4)
        M[:3, :3] = R
        M[:3, 3] = p
        return M

    return (
        T(rot_z(t4)) @ T(p=(0, 0, g.L4))
        @ T(rot_x(math.pi / 2)) @ T(rot_z(t3))
        @ T(p=(g.L3, 0, 0)) @ T(rot_z(t2))
        @ T(rot_x(alpha1)) @ T(p=(g.L2, 0, 0)) @ T(rot_z(t1))
        @ T(p=(g.L1, 0, 0))
    )


def platform_fk(
    leg: int,
    q,
    grip_point,
    gamma: float = 0.0,
    geometry: LegGeometry = DEFAULT.geometry,
) -> tuple[np.ndarray, np.ndarray]:
    """Platform pose (P in {O}, our R_OP) from a grounded leg, eqs. (2.8)–(2.9) and (2.7).

    ``q`` are the leg's joint angles in our convention, ``grip_point`` O_A_l,
    ``gamma`` the gripper's yaw (0: A R_B = I).  O P = O A + L5 z + O B P.
    """
    leg = _leg(leg)
    q = _vec(q, 4, "leg joint vector", leg)
    A = _vec(grip_point, 3, "grip point", leg)
    gamma = _scalar(gamma, "gamma", leg)
    th = thesis_angles(q, gamma)
    P = A + np.array([0.0, 0.0, geometry.L5]) + thesis_BP(th, geometry)
    R = thesis_platform_rotation(th) @ rot_y(math.pi) @ rot_z(-LEG_ANGLES[leg])
    return P, R


@dataclass(frozen=True)
class PlatformWorkspace:
    """The platform's reach from one grounded leg, (2.38)–(2.39) as they should read.

    With (x, y, z) = O P - O C_l (C_l = A_l + (L5 + L4) z, the q3 axis),
    ρ² = x² + y² + z² and L̄2 = cψ L1 + L2 (ψ = ψ_P = θ1):

        (L3 - |L̄2|)² + s²ψ L1²  ≤  ρ²  ≤  (L3 + |L̄2|)² + s²ψ L1²

    which for L̄2 ≥ 0 expands to the printed (L3 ∓ L2)² ± 2 L1 cψ (L3 ∓ L2) + L1²
    *with L2 in place of the printed L̄2*; for cψ < -L2/L1 (L̄2 < 0) the printed
    pair swaps roles.  Besides, (2.31) x² + y² ≥ s²ψ L1² is needed.
    """

    rho2: float
    lower: float
    upper: float

    @property
    def reachable(self) -> bool:
        return self.lower - REACH_TOL <= self.rho2 <= self.upper + REACH_TOL


def platform_workspace(P, psi_P: float, grip_point, geometry: LegGeometry = DEFAULT.geometry) -> PlatformWorkspace:
    g = geometry
    P = _vec(P, 3, "platform position")
    A = _vec(grip_point, 3, "grip point")
    psi = _scalar(psi_P, "psi_P")
    d = P - A - np.array([0.0, 0.0, g.L5 + g.L4])
    s, c = math.sin(psi), math.cos(psi)
    L2b = abs(c * g.L1 + g.L2)
    return PlatformWorkspace(
        float(d @ d),
        (g.L3 - L2b) ** 2 + (s * g.L1) ** 2,
        (g.L3 + L2b) ** 2 + (s * g.L1) ** 2,
    )


def platform_ik(
    leg: int,
    P,
    psi_P: float,
    grip_point,
    gamma: float = 0.0,
    geometry: LegGeometry = DEFAULT.geometry,
) -> np.ndarray:
    """Every real joint vector (our convention) of a grounded leg putting P at ``P``, (2.21)–(2.49).

    Inputs as in §2.3.1: the platform centre O P, ψ_P (= θ1, the text's closing
    remark; the platform's Z-Y'-Z'' ψ equals θ1 or θ1 + π, (2.14)), the grip
    point O A_l and the gripper yaw γ.  With (x, y, z) = O P - O C_l and
    L̄2 = cψ L1 + L2:

      (x, y) = Rz(θ4) (r, -sψ L1),  r = c23 L̄2 + c3 L3  → r = ±√(x² + y² - s²ψ L1²)
      (r, z) is a planar two-link arm with links L3 (angle θ3) and L̄2 (θ2 + θ3).

    Four branches at most: the sign of r (two θ4) times elbow up/down (θ2 = ±arccos
    of 2.37).  Returns (n, 4) in our convention, angles wrapped to (-π, π].

    When E is straight above C and sin ψ_P = 0 (x = y = 0: the inverse
    singularity of fig. 3.3) θ4 does not move P and is undefined: the
    documented choice is θ4 = atan2(0, 0) = 0.  Straight or folded elbows
    (|θ2| < 1e-7 or within 1e-7 of π) return one elbow branch.
    """
    leg = _leg(leg)
    P = _vec(P, 3, "platform position", leg)
    A = _vec(grip_point, 3, "grip point", leg)
    psi = _scalar(psi_P, "psi_P", leg)
    gamma = _scalar(gamma, "gamma", leg)
    g = geometry
    x, y, z = P - A - np.array([0.0, 0.0, g.L5 + g.L4])
    s, c = math.sin(psi), math.cos(psi)
    L2b = c * g.L1 + g.L2
    h2 = x * x + y * y - (s * g.L1) ** 2
    ws = platform_workspace(P, psi, A, g)
    if h2 < -REACH_TOL or not ws.reachable:
        if h2 < -REACH_TOL:
            bound = (f"its horizontal distance from C, {math.hypot(x, y):.4g} m, is below "
                     f"|sin ψ_P| L1 = {abs(s) * g.L1:.4g} m (2.31)")
        elif ws.rho2 > ws.upper:
            bound = f"beyond the reach √(upper bound of 2.38) = {math.sqrt(ws.upper):.4g} m"
        else:
            bound = f"inside the dead zone √(lower bound of 2.39) = {math.sqrt(max(ws.lower, 0.0)):.4g} m"
        raise UnreachableError(
            f"platform target P = {_fmt(P)} with ψ_P = {psi:.4g} is {math.sqrt(ws.rho2):.4g} m from "
            f"C (the q3 axis above grip point {_fmt(A)}), {bound}",
            leg=leg,
        )
    h = math.sqrt(max(h2, 0.0))
    sols = []
    for r in ((h, -h) if h > 1e-12 else (h,)):
        # x = y = 0 (E above C, sin ψ = 0): θ4 undefined, documented choice 0
        t4 = math.atan2(y, x) - math.atan2(-s * g.L1, r) if math.hypot(x, y) > 1e-12 else 0.0
        c2 = (r * r + z * z - g.L3**2 - L2b**2) / (2.0 * g.L3 * L2b)
        if abs(c2) > 1.0 + 1e-9:
            continue
        a2 = math.acos(min(1.0, max(-1.0, c2)))
        for t2 in ((a2, -a2) if a2 > 1e-7 and math.pi - a2 > 1e-7 else (a2,)):
            t3 = math.atan2(z, r) - math.atan2(L2b * math.sin(t2), g.L3 + L2b * math.cos(t2))
            sols.append(our_angles([psi, t2, t3, t4], gamma))
    if not sols:  # pragma: no cover - excluded by the workspace test above
        raise UnreachableError(f"platform target P = {_fmt(P)} has no real solution", leg=leg)
    return np.array(sols)


# --------------------------------------------------------------------------- stance helper
def grounded_leg_ik(
    leg: int,
    platform_position,
    platform_rotation,
    surface_height: float = 0.0,
    geometry: LegGeometry = DEFAULT.geometry,
) -> np.ndarray:
    """Joint vectors [q1, q2, q3, 0] putting A on the plane z = surface_height with link 5 along -z.

    Used to build genuine stances (grippers on a plane, link 5 normal to it) for a
    given platform pose.  q1 makes the leg's plane contain the vertical
    (two solutions, q1 and q1 + π), q2 + q3 points link 4 down, q2 sets the
    height (two solutions).  q4 (the yaw γ of a weld) is left 0.  Returns (n, 4).
    """
    leg = _leg(leg)
    Pp = _vec(platform_position, 3, "platform position", leg)
    R = np.asarray(platform_rotation, dtype=float)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise InputError("platform rotation must be a finite (3, 3) matrix", leg=leg)
    g = geometry
    beta = LEG_ANGLES[leg]
    R_OE = R @ rot_z(beta)
    E = Pp + R @ np.array([g.L1 * math.cos(beta), g.L1 * math.sin(beta), 0.0])
    zE = R_OE.T @ np.array([0.0, 0.0, 1.0])  # world vertical in leg{l}_E
    base = math.atan2(zE[1], zE[0]) if math.hypot(zE[0], zE[1]) > 1e-12 else 0.0
    sols = []
    for q1 in (base, base + math.pi):
        d_hat = R_OE @ np.array([math.cos(q1), math.sin(q1), 0.0])  # E → D
        n_hat = R_OE @ np.array([0.0, 0.0, 1.0])  # platform normal
        # elevation (towards n_hat) of world "down" in the leg's plane
        down = np.array([0.0, 0.0, -1.0])
        phi_down = math.atan2(down @ n_hat, down @ d_hat)
        # link 3 at angle q2 from d_hat (towards n_hat); its world height rate:
        # height of A = E_z + L2 d_z + L3 (cos q2 d_z + sin q2 n_z) - L̄4  (link 4+5 vertical)
        a, b = d_hat[2], n_hat[2]
        rhs = (surface_height - E[2] - g.L2 * a + g.L4bar) / g.L3
        amp = math.hypot(a, b)
        if amp < 1e-12 or abs(rhs) > amp + 1e-12:
            continue
        ang = math.atan2(b, a)
        acs = math.acos(min(1.0, max(-1.0, rhs / amp)))
        for q2 in (ang + acs, ang - acs):
            q3 = phi_down - q2
            sols.append(wrap(np.array([q1, q2, q3, 0.0])))
    if not sols:
        raise UnreachableError(
            f"no leg configuration puts A on the plane z = {surface_height:.4g} m with link 5 normal "
            f"from E = {_fmt(E)}",
            leg=leg,
        )
    return np.array(sols)
