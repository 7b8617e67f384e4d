"""How a gripping leg passes load to the surface: the contact model of a support stage.

Three models (``[contact] model`` in the scenario):

``"weld"``
    A 6D weld of link 5 at A with a free wrench; the torques are the minimum-norm
    distribution (4.13) over all four joints of each gripping leg
    (:meth:`SupportChain._distribute <kamambare.mechanics.closed_chain.SupportChain._distribute>`).
    Kept for comparison: it hands most of the weight to the grippers for free
    (≈ 50 N squeeze, ≈ 20 N m bending at rest).

``"thesis"``
    The thesis's own load path (ch. 3–4), :class:`~kamambare.mechanics.distribution.ThesisDistribution`.

``"grasp"`` (default)
    The 6D weld with a *bounded* gripper wrench, the torques the minimum of
    Σ R_a i² over all motors of the stage: :class:`~kamambare.mechanics.distribution.GraspDistribution`.

The wrench λ_l = (f, m) is the surface's wrench on link 5 at A_l, in the frame
``leg{l}_A`` (LOCAL, Pinocchio's convention, moment about A_l).  With n the
outward surface normal expressed in that frame and t₁, t₂ an orthonormal pair
across it, the grasp's bounds are (:func:`wrench_rows`)

    −pull ≤ nᵀf ≤ push                         (normal force: push positive)
    ±t_iᵀf − μ nᵀf ≤ μ · clamp, i = 1, 2       (friction, a linearised pyramid:
                                                 4 facets inscribed in the cone
                                                 |f_t| ≤ μ (clamp + nᵀf) along t₁, t₂)
    |t_iᵀm| ≤ bending,  |nᵀm| ≤ torsion        (the two bending moments, the torsion)

The defaults come from :class:`~kamambare.robot.params.GripperEstimate` (an
estimate from the gripper's assumed motor and geometry: the thesis gives none).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..robot.params import GRIPPER

CONTACT_MODELS = ("grasp", "thesis", "weld")
THESIS_READINGS = ("least_norm_torque", "least_force")

_DEFAULT = GRIPPER.bounds()

#: Names of the wrench rows of :func:`wrench_rows`, in order (for messages and results).
ROW_NAMES = ("normal force", "friction +t1", "friction -t1", "friction +t2", "friction -t2",
             "bending moment about t1", "bending moment about t2", "torsion")


@dataclass(frozen=True)
class ContactSpec:
    """``[contact]``: the model and, for ``"grasp"``, the gripper's wrench bounds.

    mu: friction coefficient; normal_pull_N / normal_push_N [N]: the largest pull off
    / push into the surface; clamp_N [N]: the normal pressure of the closed claw that
    the friction pyramid counts on; bending_Nm, torsion_Nm [N m].
    thesis_reading: how (4.13)'s pseudo-inverse resolves the squeeze between two
    gripping legs ("least_norm_torque", the text's own; "least_force", no internal
    force at E — for comparison, see docs/errata.md).
    tracking_margin: the fraction of every wrench bound the planner leaves to the joint
    loops — the plan keeps each row within (1 − margin) of its bound; the gripper's own
    bounds (the fields above, what ``wrench_bounds`` records and the simulation check
    tests) are unchanged.  Why: a plan at its bound is on it at every sample (the
    bending bound binds in every stage), and the feedback torques of the tracking
    loops move the wrench off the plan's — replayed through constrained dynamics
    (``kamambare simulate``) the default plan planned to the bound reached 1.030 of it
    (III (l=2,4), first sample) and 1.014 (stage I's dash); with 3 % left, ≤ 1.000.
    """

    model: Literal["grasp", "thesis", "weld"] = "grasp"
    mu: float = _DEFAULT["mu"]
    normal_pull_N: float = _DEFAULT["normal_pull_N"]
    normal_push_N: float = _DEFAULT["normal_push_N"]
    clamp_N: float = _DEFAULT["clamp_N"]
    bending_Nm: float = _DEFAULT["bending_Nm"]
    torsion_Nm: float = _DEFAULT["torsion_Nm"]
    thesis_reading: Literal["least_norm_torque", "least_force"] = "least_norm_torque"
    tracking_margin: float = 0.03

    def bounds_dict(self) -> dict:
        """The bounds as written to results.json (``wrench_bounds``)."""
        return {"mu": self.mu, "normal_pull_N": self.normal_pull_N, "normal_push_N": self.normal_push_N,
                "clamp_N": self.clamp_N, "bending_Nm": self.bending_Nm, "torsion_Nm": self.torsion_Nm,
                "friction": "linearised pyramid, 4 facets inscribed in the cone",
                "tracking_margin": self.tracking_margin}


def world_wrenches(lam: np.ndarray, grip_rotations, grounded) -> dict:
    """{"leg<l>": (K, 6)} the surface's wrench on each gripper, force [N] and moment
    about A [N m] in the world frame, from λ (K, 6g) in the frames A (ᵒR_A of the grips)."""
    lam = np.asarray(lam, float)
    out = {}
    for c, (leg, R) in enumerate(zip(grounded, grip_rotations)):
        w = lam[:, 6 * c:6 * c + 6]
        out[f"leg{leg}"] = np.hstack([w[:, :3] @ np.asarray(R).T, w[:, 3:] @ np.asarray(R).T])
    return out


def normal_basis(R_A: np.ndarray, normal_world: np.ndarray) -> np.ndarray:
    """(3 × 3) rows n, t₁, t₂ in the frame A (rotation R_A = ᵒR_A): n the outward
    surface normal, t₁ the frame axis most across it projected, t₂ = n × t₁."""
    n = R_A.T @ (np.asarray(normal_world, float) / np.linalg.norm(normal_world))
    k = int(np.argmin(np.abs(n)))
    e = np.zeros(3)
    e[k] = 1.0
    t1 = e - (e @ n) * n
    t1 /= np.linalg.norm(t1)
    return np.vstack([n, t1, np.cross(n, t1)])


def wrench_rows(spec: ContactSpec, basis: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(C (8 × 6), lo (8,), hi (8,)): lo ≤ C λ ≤ hi is the bound the planner keeps on one
    gripper's wrench λ = (f, m) in its frame A (rows :data:`ROW_NAMES`): the gripper's
    bounds scaled by (1 − ``spec.tracking_margin``)."""
    n, t1, t2 = basis
    z = np.zeros(3)
    mu = spec.mu
    C = np.array([
        np.r_[n, z],
        np.r_[t1 - mu * n, z], np.r_[-t1 - mu * n, z],
        np.r_[t2 - mu * n, z], np.r_[-t2 - mu * n, z],
        np.r_[z, t1], np.r_[z, t2], np.r_[z, n],
    ])
    big = np.inf
    fr = mu * spec.clamp_N
    lo = np.array([-spec.normal_pull_N, -big, -big, -big, -big, -spec.bending_Nm, -spec.bending_Nm,
                   -spec.torsion_Nm])
    hi = np.array([spec.normal_push_N, fr, fr, fr, fr, spec.bending_Nm, spec.bending_Nm, spec.torsion_Nm])
    keep = 1.0 - spec.tracking_margin  # the loops' share (ContactSpec.tracking_margin)
    return C, keep * lo, keep * hi
