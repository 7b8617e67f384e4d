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

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import pinocchio as pin

from ..errors import InputError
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


@dataclass(frozen=True)
class SecondOrder:
    """The second-order test at a constraint singularity with one lost row.

    At such a point the tangent cone of the closure manifold is {t ∈ null J_c :
    Q(t) = 0}, Q(t) = wᵀ J̇_c(t) t, w the lost row combination (left null vector).
    Q indefinite with one zero eigenvalue (null space of dimension 3) means two
    2-parameter branches of the manifold cross along the zero-eigenvalue line:
    a bifurcation, not a 3-parameter family.
    """

    Q: np.ndarray  # (k, k) symmetric form on the null-space basis
    eigenvalues: np.ndarray
    null_basis: np.ndarray  # (n_cols, k) over the columns ``cols``
    cols: tuple[int, ...]  # velocity indices: the base and the grounded legs' joints
    branch_tangents: np.ndarray  # (n_cols, 2) the two isotropic directions ± (k = 3, one zero eigenvalue)
    common_tangent: np.ndarray  # (n_cols,) the zero-eigenvalue direction


def second_order(model: pin.Model, q, grounded=(1, 3), contact: Contact = "weld", tol: float = RANK_TOL) -> SecondOrder:
    """Q on the constraint Jacobian's null space at a rank-deficient-by-one configuration."""
    grounded = tuple(grounded)
    q = np.asarray(q, dtype=float)
    cols = tuple(range(6)) + tuple(c for l in grounded for c in leg_index(model, l).idx_v)
    Jc = constraint_jacobian(model, q, grounded, contact)[:, list(cols)]
    U, s, Vt = np.linalg.svd(Jc)
    rank = int(np.sum(s > tol * s[0]))
    if Jc.shape[0] - rank != 1:
        raise InputError(f"second_order needs exactly one lost constraint row, got {Jc.shape[0] - rank}")
    N, w = Vt[rank:].T, U[:, rank]
    data = model.createData()

    def drift(t):
        v = np.zeros(model.nv)
        v[list(cols)] = t
        pin.forwardKinematics(model, data, q, v, np.zeros(model.nv))
        pin.updateFramePlacements(model, data)
        out = []
        for leg in grounded:
            idx = leg_index(model, leg)
            aG = pin.getFrameAcceleration(model, data, idx.frame_gripper, pin.ReferenceFrame.LOCAL).vector
            if contact == "weld":
                out.append(aG)
            else:
                aA = pin.getFrameClassicalAcceleration(model, data, idx.frame_A, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
                out.append(aA.linear)
                out.append(aG[4:6])
        return np.concatenate(out)

    k = N.shape[1]
    Q = np.array([[0.25 * (w @ drift(N[:, i] + N[:, j]) - w @ drift(N[:, i] - N[:, j])) for j in range(k)]
                  for i in range(k)])
    Q = 0.5 * (Q + Q.T)
    ev, E = np.linalg.eigh(Q)
    if k >= 3 and ev[0] < 0 < ev[-1]:
        a, b = math.sqrt(-ev[0]), math.sqrt(ev[-1])
        t1 = (b * E[:, 0] + a * E[:, -1]) / math.hypot(a, b)
        t2 = (b * E[:, 0] - a * E[:, -1]) / math.hypot(a, b)
        tangents = N @ np.stack([t1, t2], axis=1)
    else:
        tangents = np.zeros((len(cols), 0))
    common = N @ E[:, int(np.argmin(np.abs(ev)))]
    return SecondOrder(Q, ev, N, cols, tangents, common)
