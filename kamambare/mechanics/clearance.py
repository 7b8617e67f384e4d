"""The clearance of a swinging gripper above the surface, and its exact Jacobian.

For the gripper point A_l of leg l, with the platform at its configuration q (the swing's
platform is still) and the surface the plane {x : n·(x − p_s) = 0} (unit normal n, world):

    h(q) = n · (p_A(q) − p_s)                       [m]
    ∂h/∂θ_b = n · J_A(q)[:, b]                      [m/rad]

with J_A the translational rows of A's frame Jacobian in LOCAL_WORLD_ALIGNED (world axes,
origin at A), restricted to the leg's joints.  The leg is a serial chain of revolute joints, so
with ω_b the world axis of joint b and J_A[:, b] = ω_b × (p_A − o_b),

    ∂²h/∂θ_a∂θ_b = n · (ω_a × J_A[:, b])            (a proximal to b or a = b; symmetric)

(rotating joint a turns ω_b, o_b and p_A about ω_a; the Jacobi identity folds the two terms into
one).  As a constraint of a swing, h(θ(t_j)) ≥ h_req(t_j) at every sample j = 1..N−1
(:func:`required_height`) is nonlinear in the joint angles; :class:`Clearance` evaluates the whole
grid at once (h (N,), ∂h/∂θ (N, n), ∂²h/∂θ² (N, n, n)) and :class:`ClearancePath` is the row
block the coupled SQPs impose (:mod:`kamambare.optimise.path_constraint`).

The grid is evaluated as one batch: the leg's chain from the still platform to A, taken from the
Pinocchio model once (each joint's placement in its parent, its axis, A's placement in the last
joint; the platform's pose at q_ref), is composed for all samples at once with numpy (Rodrigues'
rotations), where a loop of Pinocchio's whole-robot kinematics per sample cost ≈ 20 µs a sample
(every frame of the robot updated).  The per-sample Pinocchio evaluation is kept as
``reference_height`` / ``reference_jacobian`` / ``reference_hessian`` (the tests compare them).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import pinocchio as pin

from ..errors import InputError
from ..robot.model import leg_index

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
#: the clearance ramp's shapes (``[clearance] ramp``; :func:`required_height`), the default first
RAMP_SHAPES = ("quadratic", "linear")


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
        self._chain()

    def _chain(self) -> None:
        """The leg's chain as constants: the platform's world pose (at q_ref), per joint of the leg
        (q1..q4, chain order) its placement in its parent, its unit axis (in its own frame) and
        whether it moves (else held at q_ref), and A's placement in the last joint."""
        m, d = self.model, self.data
        ids = list(self.idx.joint_ids)
        fA = m.frames[self.idx.frame_A]
        # the chain from the platform to A must be exactly the leg's joints, in order
        up, j = [], int(fA.parentJoint)
        while j != 0 and j not in (m.parents[ids[0]],):
            up.append(j)
            j = int(m.parents[j])
        if list(reversed(up)) != ids:
            raise InputError(f"leg {self.idx.leg}: the chain to its frame A is not its joints q1..q4")
        pin.forwardKinematics(m, d, self.q_ref)
        pin.computeJointJacobians(m, d, self.q_ref)
        base = d.oMi[int(m.parents[ids[0]])]
        self._R0, self._p0 = base.rotation.copy(), base.translation.copy()
        self._P = [(m.jointPlacements[i].rotation.copy(), m.jointPlacements[i].translation.copy()) for i in ids]
        self._axis = []
        for i in ids:
            Jl = pin.getJointJacobian(m, d, i, pin.ReferenceFrame.LOCAL)[:, m.joints[i].idx_v]
            if m.joints[i].nv != 1 or np.abs(Jl[:3]).max() > 1e-12 or abs(np.linalg.norm(Jl[3:]) - 1.0) > 1e-12:
                raise InputError(f"leg {self.idx.leg}: joint {m.names[i]} is not a revolute joint")
            self._axis.append(Jl[3:].copy())
        self._moving = {k: c for c, k in enumerate(self.joints)}  # leg joint k → column
        self._held = [float(self.q_ref[m.joints[i].idx_q]) for i in ids]
        self._FA = (fA.placement.rotation.copy(), fA.placement.translation.copy())

    def _kinematics(self, th: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For (N, n) angles: p_A (N, 3) and the moving joints' world axes ω and origins o (N, n, 3)."""
        N = th.shape[0]
        R = np.broadcast_to(self._R0, (N, 3, 3))
        p = np.broadcast_to(self._p0, (N, 3))
        omega = np.empty((N, len(self.joints), 3))
        origin = np.empty((N, len(self.joints), 3))
        for k, ((Pr, Pt), a) in enumerate(zip(self._P, self._axis)):
            p = p + R @ Pt
            R = R @ Pr
            c = self._moving.get(k)
            ang = th[:, c] if c is not None else np.full(N, self._held[k])
            if c is not None:
                omega[:, c] = R @ a
                origin[:, c] = p
            K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
            s_, c_ = np.sin(ang)[:, None, None], np.cos(ang)[:, None, None]
            R = R @ (np.eye(3) + s_ * K + (1.0 - c_) * (K @ K))  # Rodrigues: exp(θ [a]×)
        pA = p + R @ self._FA[1]
        return pA, omega, origin

    def _q(self, theta_j: np.ndarray) -> np.ndarray:
        q = self.q_ref.copy()
        q[self._iq] = theta_j
        return q

    def height(self, theta: np.ndarray) -> np.ndarray:
        """(N,) h [m] for (N, n) joint angles [rad]."""
        th = np.atleast_2d(np.asarray(theta, float))
        pA = self._kinematics(th)[0]
        return (pA - self.point) @ self.normal

    def jacobian(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(h (N,), ∂h/∂θ (N, n)) [m, m/rad]: ∂h/∂θ_b = n · (ω_b × (p_A − o_b))."""
        th = np.atleast_2d(np.asarray(theta, float))
        pA, omega, origin = self._kinematics(th)
        JA = np.cross(omega, pA[:, None, :] - origin)  # (N, n, 3): A's velocity per unit θ̇_b
        return (pA - self.point) @ self.normal, JA @ self.normal

    def hessian(self, theta: np.ndarray) -> np.ndarray:
        """(N, n, n) ∂²h/∂θ² [m/rad²], exact (see the module docstring)."""
        th = np.atleast_2d(np.asarray(theta, float))
        pA, omega, origin = self._kinematics(th)
        JA = np.cross(omega, pA[:, None, :] - origin)
        n = th.shape[1]
        H = np.empty((th.shape[0], n, n))
        for a in range(n):
            for b in range(a, n):
                pa, pb = (a, b) if self.joints[a] <= self.joints[b] else (b, a)
                H[:, a, b] = H[:, b, a] = np.cross(omega[:, pa], JA[:, pb]) @ self.normal
        return H

    def reference_height(self, theta: np.ndarray) -> np.ndarray:
        """:meth:`height` by Pinocchio's whole-robot forward kinematics, sample by sample."""
        th = np.atleast_2d(np.asarray(theta, float))
        out = np.empty(th.shape[0])
        for j, row in enumerate(th):
            pin.framesForwardKinematics(self.model, self.data, self._q(row))
            out[j] = self.normal @ (self.data.oMf[self.idx.frame_A].translation - self.point)
        return out

    def reference_jacobian(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`jacobian` by Pinocchio's frame Jacobian, sample by sample."""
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

    def reference_hessian(self, theta: np.ndarray) -> np.ndarray:
        """:meth:`hessian` from Pinocchio's frame Jacobian, sample by sample."""
        th = np.atleast_2d(np.asarray(theta, float))
        n = th.shape[1]
        H = np.empty((th.shape[0], n, n))
        # the leg's joints in chain order (q1 at the platform ... q4): the proximal one of a pair
        order = [self.idx.idx_v.index(v) for v in self._iv]
        for j, row in enumerate(th):
            pin.computeJointJacobians(self.model, self.data, self._q(row))
            pin.updateFramePlacements(self.model, self.data)
            J6 = pin.getFrameJacobian(self.model, self.data, self.idx.frame_A, _LWA)
            lin, ang = J6[:3, self._iv], J6[3:, self._iv]
            for a in range(n):
                for b in range(n):
                    pa, pb = (a, b) if order[a] <= order[b] else (b, a)
                    H[j, a, b] = self.normal @ np.cross(ang[:, pa], lin[:, pb])
        return H


def required_height(N: int, h_min: float, ramp_fraction: float, h_start: float, h_end: float,
                    s: np.ndarray | None = None, shape: str = "quadratic") -> np.ndarray:
    """(N,) the clearance the gripper must keep at t_1..t_N [m]; −inf at t_N (the target fixes it).

    With t_r = ramp_fraction·t_f and h⁺ = max(h, 0) the height at an end,

        quadratic (the default):  h_req = min(h_min, h₀⁺ + h_min (t/t_r)², h_f⁺ + h_min ((t_f − t)/t_r)²)
        linear:                   h_req = min(h_min, h₀⁺ + h_min t/t_r,    h_f⁺ + h_min (t_f − t)/t_r)

    h_min over the swing, reached from a grip (h = 0) in t_r and left in t_r before the next grip.
    A ramp in time, not a step at t_1, so that the constraint converges with the grid (a step
    would ask h_min one Δt after leaving the grip).  ``s``: t_j / t_f at t_1..t_N (a graded grid's,
    :mod:`kamambare.optimise.time_grid`; None: the uniform j / N).

    Why quadratic: a swing leaves and reaches its grips at rest, so within τ of a grip the gripper's
    height is ≈ a τ²/2 (a its normal acceleration there).  The quadratic ramp is met with
    a ≥ 2 h_min / t_r², the same on every grid.  The linear ramp asks at t_(N−1) (τ = Δt) for
    a ≈ 2 h_min / (t_r Δt) = 2 h_min N / (ramp_fraction t_f²), unbounded in N: its continuous-time
    problem has no solution (h ≥ h_min τ / t_r with h = ḣ = 0 at the grip needs an infinite
    acceleration), that row's multiplier grows ∝ N² (swing II (l=2) of the ideal cycle: −1.6e5 at
    N = 10⁴, docs/speed.md, *Session 10: swing1s*; the row holds there from N ≈ 2000, and at
    N = 3000 its stall is tests/optimise/test_large_n_swing.py's case), so its energies stop
    converging with the grid where it holds.  ``"linear"`` (``[clearance] ramp``) is kept to compare
    with plans made before."""
    if shape not in RAMP_SHAPES:
        raise InputError(f"clearance ramp must be \"quadratic\" or \"linear\", got {shape!r}")
    s = np.arange(1, N + 1) / N if s is None else np.asarray(s, float)
    r = max(float(ramp_fraction), 1e-300)
    up, down = s / r, (1.0 - s) / r
    if shape == "quadratic":
        up, down = up * up, down * down
    h = np.minimum.reduce([np.full(N, h_min), max(h_start, 0.0) + h_min * up,
                           max(h_end, 0.0) + h_min * down])
    h[-1] = -np.inf
    return h


class ClearancePath:
    """The clearance as a path constraint of a stage problem: h(θ_j) ≥ lower_j at t_1..t_N.

    ``columns``: the problem joints (indices into ``StageProblem.joints``) that move the
    gripper, in the order of :class:`Clearance`'s ``joints``.  ``ramp``: how ``lower`` was made
    (``[clearance]``'s ``height_m``, ``ramp_fraction``, ``ramp``: :func:`required_height`), recorded
    in results.json beside it; None where the rows were given directly."""

    name = "clearance"

    def __init__(self, clearance: Clearance, columns: Sequence[int], lower: np.ndarray, leg: int,
                 ramp: dict | None = None) -> None:
        self.clearance = clearance
        self.columns = tuple(int(c) for c in columns)
        self.lower = np.asarray(lower, float)
        self.leg = int(leg)
        self.ramp = None if ramp is None else dict(ramp)

    def values(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(g (N,), ∂g/∂θ (N, k)) for the columns' angles θ (N, k)."""
        return self.clearance.jacobian(theta)

    def hessians(self, theta: np.ndarray) -> np.ndarray:
        return self.clearance.hessian(theta)

    def describe(self) -> dict:
        rows = np.isfinite(self.lower)
        return {"kind": "clearance", "leg": self.leg, "frame": f"leg{self.leg}_A",
                "function": "n . (p_A(theta_j) - p_surface) >= lower_j [m]",
                "samples": [int(k) for k in np.flatnonzero(rows) + 1],
                "lower_m": [float(v) for v in self.lower[rows]],
                **({} if self.ramp is None else {"ramp": self.ramp})}
