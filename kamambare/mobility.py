"""Mobility of the platform on gripping legs (SPEC §3), on the free-flyer Pinocchio model.

A grounded leg's gripper is a constraint on the robot's velocity v (nv = 22):

* ``contact="weld"``: link 5 welded to the surface, 6 rows: the gripper frame's
  twist in its LOCAL frame, J_G v = 0;
* ``contact="point_axis"``: the point A_l fixed (3 rows, LOCAL_WORLD_ALIGNED
  linear velocity of frame ``leg{l}_A``) and link 5's axis kept normal to the
  surface (2 rows: the gripper's angular velocity about its local y and z; the
  spin about its own axis x_G is free).

Stack the rows of the grounded legs into J_c (m x nv).  Its nullspace N is the
set of instantaneous motions compatible with the grips; the platform's degrees
of freedom are the rank of N's projection on the six base coordinates
(v[:6], the platform twist).  Legs in the air add null directions that do not
move the platform, and so does q4 of a point-axis grip (it spins the gripper
about the constrained axis).

:func:`platform_mobility` returns the rank of J_c, its singular values, the
platform DoF and a basis of the platform motions (6 x dof, in the base's LOCAL
frame, [v; ω] as Pinocchio orders them).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import pinocchio as pin

from .errors import InputError
from .model import leg_index

Contact = Literal["weld", "point_axis"]
#: Relative tolerance on singular values for ranks.
RANK_TOL = 1e-9


@dataclass(frozen=True)
class Mobility:
    grounded: tuple[int, ...]
    contact: str
    n_constraints: int
    rank: int  # rank of the stacked constraint Jacobian
    singular_values: np.ndarray  # of J_c, descending
    nullity: int  # nv - rank
    platform_dof: int  # rank of the nullspace's projection on v[:6]
    platform_singular_values: np.ndarray  # of that projection (orthonormal nullspace basis)
    platform_motions: np.ndarray  # (6, platform_dof) orthonormal basis of the platform twists

    @property
    def rank_deficiency(self) -> int:
        """Rows lost against full row rank (a constraint singularity when > 0)."""
        return self.n_constraints - self.rank


def constraint_jacobian(
    model: pin.Model, q, grounded=(1, 3), contact: Contact = "weld", data: pin.Data | None = None
) -> np.ndarray:
    """Stacked gripper-constraint Jacobian J_c (m x nv) of the grounded legs at q."""
    q = np.asarray(q, dtype=float)
    if q.shape != (model.nq,):
        raise InputError(f"configuration must have shape ({model.nq},), got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise InputError("configuration contains NaN or inf")
    if contact not in ("weld", "point_axis"):
        raise InputError(f"contact must be 'weld' or 'point_axis', got {contact!r}")
    if len(set(grounded)) != len(tuple(grounded)):
        raise InputError(f"grounded legs repeat: {tuple(grounded)}")
    data = model.createData() if data is None else data
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    rows = []
    for leg in grounded:
        idx = leg_index(model, leg)
        JG = pin.getFrameJacobian(model, data, idx.frame_gripper, pin.ReferenceFrame.LOCAL)
        if contact == "weld":
            rows.append(JG)
        else:
            JA = pin.getFrameJacobian(model, data, idx.frame_A, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            rows.append(JA[:3])
            rows.append(JG[4:6])  # ω_y, ω_z of the gripper: its axis x_G keeps its direction
    return np.vstack(rows) if rows else np.zeros((0, model.nv))


def platform_mobility(
    model: pin.Model, q, grounded=(1, 3), contact: Contact = "weld", tol: float = RANK_TOL
) -> Mobility:
    """Rank of the gripper constraints and the platform's DoF at q (free-flyer model)."""
    grounded = tuple(grounded)
    Jc = constraint_jacobian(model, q, grounded, contact)
    m, nv = Jc.shape
    if m == 0:
        s = np.zeros(0)
        rank = 0
        N = np.eye(nv)
    else:
        U, s, Vt = np.linalg.svd(Jc)
        rank = int(np.sum(s > tol * s[0]))
        N = Vt[rank:].T  # orthonormal nullspace basis (nv x (nv - rank))
    proj = N[:6]
    if proj.shape[1]:
        Up, sp, _ = np.linalg.svd(proj, full_matrices=False)
        dof = int(np.sum(sp > tol))
        motions = Up[:, :dof]
    else:
        sp = np.zeros(0)
        dof = 0
        motions = np.zeros((6, 0))
    return Mobility(grounded, contact, m, rank, s, nv - rank, dof, sp, motions)
