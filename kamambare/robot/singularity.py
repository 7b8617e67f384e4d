"""Singularities of chapter 3: classification and a distance-to-singularity measure.

* Platform on grounded legs (§3.2, Gosselin–Angeles): J_q q̇ = J_x ẋ (3.14).
  *Inverse* singularity: J_q loses rank (det J_q = 0, 3.21–3.24, figs. 3.2–3.3);
  *direct*: J_x loses rank beyond its generic deficiency; *combined*: both.

  J_x1 (3.17) stacks [I, Ω_F_l]; with two grounded legs it is 6x6 and
  det(Ω_Fj - Ω_Fk) = 0 *always* (a 3x3 skew matrix is singular): the E points
  alone never fix the rotation about the line E_j E_k.  That deficiency is
  generic (rank 5 at every configuration), so "direct" here means a rank below
  the generic rank (5 for two legs, 6 for three or more legs whose E are not
  collinear, 3 for one leg).  With ``rates="euler"`` the Euler-rate block J_x2
  adds the representation singularity sin θ_P = 0 (§3.2.2, fig. 3.4), reported
  separately as ``euler_singular``.

* Leg in the air (§3.3): det J_A = -L3 L̄4 sin q3 (c23 L̄4 + c2 L3 + L2)
  (:func:`kamambare.robot.jacobians.leg_jacobian_det`): *interior* when the radial
  distance of A from the q1 axis vanishes (3.34, figs. 3.5–3.6), *boundary*
  when sin q3 = 0 (stretched or folded, figs. 3.7–3.9; the printed 3.35 is wrong).

Measures (vectorised over samples, shape (..., m, n)): the smallest singular
value and the condition number σ_max / σ_min.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ..errors import InputError
from .jacobians import leg_jacobian, platform_Jq, platform_Jx, thesis_Jq_leg
from .kinematics import euler_zyz_angles
from .params import DEFAULT, LegGeometry

#: Relative tolerance on singular values (σ / scale) under which a rank is lost.
SINGULAR_TOL = 1e-9


def singular_values(J) -> np.ndarray:
    """Singular values, descending, of J (..., m, n) → (..., min(m, n))."""
    J = np.asarray(J, dtype=float)
    if J.ndim < 2:
        raise InputError(f"a Jacobian needs at least 2 dimensions, got shape {J.shape}")
    if not np.all(np.isfinite(J)):
        raise InputError("Jacobian contains NaN or inf")
    return np.linalg.svd(J, compute_uv=False)


@dataclass(frozen=True)
class SingularityMeasure:
    sigma_min: np.ndarray  # (...,)
    condition: np.ndarray  # (...,) σ_max / σ_min, inf at a singularity


def measure(J) -> SingularityMeasure:
    """Smallest singular value and condition number of J (..., m, n), vectorised."""
    s = singular_values(J)
    smin, smax = s[..., -1], s[..., 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        cond = np.where(smin > 0, smax / np.where(smin > 0, smin, 1.0), np.inf)
    return SingularityMeasure(smin, cond)


# --------------------------------------------------------------------------- leg in the air
LegKind = Literal["regular", "interior", "boundary", "interior+boundary"]


@dataclass(frozen=True)
class LegSingularity:
    kind: LegKind
    det: float
    sigma_min: float
    condition: float
    radial: float  # c23 L̄4 + c2 L3 + L2 (3.34)
    sin_q3: float


def classify_leg(q, geometry: LegGeometry = DEFAULT.geometry, tol: float = SINGULAR_TOL) -> LegSingularity:
    """Classify a leg-in-the-air configuration (our convention) by J_A's position block."""
    q = np.asarray(q, dtype=float)
    if q.shape != (4,):
        raise InputError(f"leg joint vector must have shape (4,), got {q.shape}")
    g = geometry
    J = leg_jacobian(q, g)[:3, :3]
    m = measure(J)
    radial = float(np.cos(q[1] + q[2]) * g.L4bar + np.cos(q[1]) * g.L3 + g.L2)
    s3 = float(np.sin(q[2]))
    scale = g.L3 + g.L4bar
    interior = abs(radial) < tol * scale
    boundary = abs(s3) < tol
    kind = "interior+boundary" if interior and boundary else "interior" if interior else (
        "boundary" if boundary else "regular")
    return LegSingularity(kind, float(np.linalg.det(J)), float(m.sigma_min), float(m.condition), radial, s3)


def leg_singularity_measure(q_samples, geometry: LegGeometry = DEFAULT.geometry) -> SingularityMeasure:
    """σ_min and condition number of J_A's position block along samples q (N, 4)."""
    q = np.asarray(q_samples, dtype=float)
    if q.ndim != 2 or q.shape[1] != 4:
        raise InputError(f"leg samples must have shape (N, 4), got {q.shape}")
    return measure(leg_jacobian(q, geometry)[:, :3, :3])


# --------------------------------------------------------------------------- platform
PlatformKind = Literal["regular", "inverse", "direct", "combined"]


@dataclass(frozen=True)
class PlatformSingularity:
    kind: PlatformKind
    det_Jq: float
    sigma_Jq: np.ndarray
    sigma_Jx: np.ndarray
    rank_Jx: int
    generic_rank_Jx: int
    euler_singular: bool
    legs_inverse: tuple[int, ...] = field(default_factory=tuple)


def _generic_rank(n_legs: int) -> int:
    if n_legs == 1:
        return 3
    if n_legs == 2:
        return 5
    return 6


def classify_platform(
    thetas: dict[int, np.ndarray],
    R_OP,
    rates: Literal["twist", "euler"] = "twist",
    geometry: LegGeometry = DEFAULT.geometry,
    tol: float = SINGULAR_TOL,
) -> PlatformSingularity:
    """Classify a platform configuration on the grounded legs ``thetas`` {leg: θ (thesis angles)}.

    ``R_OP`` is the platform rotation (ours).  ``rates="euler"`` also checks the
    Euler-rate block (θ_P = 0, π), reported in ``euler_singular`` and counted as
    direct.
    """
    if not thetas:
        raise InputError("no grounded legs given")
    legs = tuple(sorted(thetas))
    Jq = platform_Jq([thetas[l] for l in legs], geometry)
    sq = singular_values(Jq)
    legs_inv = tuple(
        l for l in legs if singular_values(thesis_Jq_leg(thetas[l], geometry))[-1] < tol * geometry.L3
    )
    inverse = bool(legs_inv)
    Jx = platform_Jx(legs, R_OP, rates="twist", geometry=geometry)
    sx = singular_values(Jx)
    rank = int(np.sum(sx > tol * sx[0]))
    generic = _generic_rank(len(legs))
    euler_sing = False
    if rates == "euler":
        e = euler_zyz_angles(R_OP)[0]
        euler_sing = abs(np.sin(e[1])) < tol
    direct = rank < generic or euler_sing
    kind = "combined" if inverse and direct else "inverse" if inverse else "direct" if direct else "regular"
    return PlatformSingularity(kind, float(np.prod([np.linalg.det(thesis_Jq_leg(thetas[l], geometry)) for l in legs])),
                               sq, sx, rank, generic, euler_sing, legs_inv)


def platform_Jq_measure(theta_samples, geometry: LegGeometry = DEFAULT.geometry) -> SingularityMeasure:
    """σ_min / condition of each grounded leg's J_q_l along samples θ (N, n_legs, 4) → (N, n_legs)."""
    t = np.asarray(theta_samples, dtype=float)
    if t.ndim != 3 or t.shape[2] != 4:
        raise InputError(f"samples must have shape (N, n_legs, 4), got {t.shape}")
    g = geometry
    c3, s3 = np.cos(t[..., 2]), np.sin(t[..., 2])
    c4, s4 = np.cos(t[..., 3]), np.sin(t[..., 3])
    c23, s23 = np.cos(t[..., 1] + t[..., 2]), np.sin(t[..., 1] + t[..., 2])
    R = c23 * g.L2 + c3 * g.L3
    S = s23 * g.L2 + s3 * g.L3
    J = np.zeros(t.shape[:2] + (3, 3))
    J[..., 0, 0], J[..., 0, 1], J[..., 0, 2] = -s4 * R, -c4 * S, -c4 * g.L2 * s23
    J[..., 1, 0], J[..., 1, 1], J[..., 1, 2] = c4 * R, -s4 * S, -s4 * g.L2 * s23
    J[..., 2, 1], J[..., 2, 2] = R, c23 * g.L2
    return measure(J)
