"""The clearance of a swinging gripper above the surface, and its exact Jacobian.

For the gripper point A_l of leg l, with the platform at its configuration q (the swing's
platform is still) and the surface the plane {x : n·(x − p_s) = 0} (unit normal n, world):

    h(q) = n · (p_A(q) − p_s)                       [m]
    ∂h/∂θ_b = n · J_A(q)[:, b]                      [m/rad]

with J_A the translational rows of A's frame Jacobian in LOCAL_WORLD_ALIGNED (world axes,
origin at A), restricted to the leg's joints.  As a constraint of a swing, h(θ(t_j)) ≥ h_min at
every sample j = 1..N−1 is nonlinear in the joint angles; :class:`Clearance` evaluates the
whole grid at once (h (N,), ∂h/∂θ (N, n)) for an SQP that imposes it.  It is not wired into the
coupled SQP yet (the solver files are being rewritten): today a swing bounds q2 from below
instead (``SwingStage._clearance_window``) and checks the planned path afterwards.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import pinocchio as pin

from ..errors import InputError
from ..robot.model import leg_index

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


class Clearance:
    """h(θ) and ∂h/∂θ of leg ``leg``'s gripper over a grid of the leg's joint angles.

    model: the robot model; q_ref (nq,): the configuration whose other coordinates are held;
    joints: the moving joints as indices 0..3 into the leg's q1..q4; normal, point: the surface."""

    def __init__(self, model: pin.Model, q_ref: np.ndarray, leg: int, joints: Sequence[int],
                 normal: np.ndarray, point: np.ndarray) -> None:
        self.model = model
        self.data = model.createData()
        self.idx = leg_index(model, leg)
        self.joints = tuple(int(k) for k in joints)
        if not self.joints or any(k not in range(4) for k in self.joints):
            raise InputError(f"clearance joints must be indices 0..3 of the leg's q1..q4, got {joints!r}")
        self.q_ref = np.asarray(q_ref, float).copy()
        n = np.asarray(normal, float)
        self.normal = n / np.linalg.norm(n)
        self.point = np.asarray(point, float)
        self._iq = [self.idx.idx_q[k] for k in self.joints]
        self._iv = [self.idx.idx_v[k] for k in self.joints]

    def _q(self, theta_j: np.ndarray) -> np.ndarray:
        q = self.q_ref.copy()
        q[self._iq] = theta_j
        return q

    def height(self, theta: np.ndarray) -> np.ndarray:
        """(N,) h [m] for (N, n) joint angles [rad]."""
        th = np.atleast_2d(np.asarray(theta, float))
        out = np.empty(th.shape[0])
        for j, row in enumerate(th):
            pin.framesForwardKinematics(self.model, self.data, self._q(row))
            out[j] = self.normal @ (self.data.oMf[self.idx.frame_A].translation - self.point)
        return out

    def jacobian(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(h (N,), ∂h/∂θ (N, n)) [m, m/rad]."""
        th = np.atleast_2d(np.asarray(theta, float))
        h = np.empty(th.shape[0])
        J = np.empty(th.shape)
        for j, row in enumerate(th):
            q = self._q(row)
            pin.computeJointJacobians(self.model, self.data, q)
            pin.updateFramePlacements(self.model, self.data)
            h[j] = self.normal @ (self.data.oMf[self.idx.frame_A].translation - self.point)
            JA = pin.getFrameJacobian(self.model, self.data, self.idx.frame_A, _LWA)[:3]
            J[j] = self.normal @ JA[:, self._iv]
        return h, J
