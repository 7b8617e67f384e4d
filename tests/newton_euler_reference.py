"""An independent Newton–Euler recursion for one Kamambaré leg (tests only).

Written from the thesis's (4.1)–(4.4), (4.19)–(4.25) (Craig's form), with numpy
and the link parameters of :mod:`kamambare.robot.params` only: no Pinocchio algorithm,
no URDF.  The leg's geometry is restated here from the thesis (fig. 2.2,
eq. 2.20): E_l at L1 from P in direction ``LEG_ANGLES[l]``, frame {1} (link 2)
turns about the platform normal z by q1 at E; {2} (link 3) is at D = E + L2 x1
and turns by q2 about −y1 (q2 > 0 lifts); {3} (link 4) at C = D + L3 x2 turns by
q3 about −y2; {4} (link 5, the gripper) at B = C + L4 x3 turns by q4 about x3.
Each link's mass is concentrated at its midpoint on its x axis, with an
isotropic inertia I·1₃ about it (table 6.2; see kamambare.robot.params.RobotMasses).

Conventions: every vector of link i is expressed in frame {i}; the base {0} is
the platform frame, held still, so ω_0 = ω̇_0 = 0 and gravity enters as
v̇_0 = −g_0 (§4.2.2), g_0 the gravity in the platform frame.

Corrections applied with respect to the printed equations (see the report):
(4.20) prints ω × (I ω̇) as the gyroscopic term; Euler's equation is ω × (I ω).
(4.19) writes f* = m v̇_c while the list of symbols defines f* = −m v̇_c; the
recursion needs the force that produces the motion, F = m v̇_c (Craig).
"""

from __future__ import annotations

import math

import numpy as np

from kamambare.robot.params import DEFAULT, LEG_ANGLES


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rot_axis(axis: np.ndarray, a: float) -> np.ndarray:
    """Rodrigues: rotation by angle a about the unit axis."""
    k = axis / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(a) * K + (1 - math.cos(a)) * K @ K


AXES = (np.array([0.0, 0.0, 1.0]), np.array([0.0, -1.0, 0.0]), np.array([0.0, -1.0, 0.0]),
        np.array([1.0, 0.0, 0.0]))


def leg_parameters(leg: int, params=DEFAULT):
    """(origins ⁱ⁻¹O_i in frame i−1, fixed rotations, axes, masses, CoMs, inertias)."""
    g, m = params.geometry, params.masses
    ang = LEG_ANGLES[leg]
    origins = [np.array([g.L1 * math.cos(ang), g.L1 * math.sin(ang), 0.0]),
               np.array([g.L2, 0.0, 0.0]), np.array([g.L3, 0.0, 0.0]), np.array([g.L4, 0.0, 0.0])]
    fixed = [_rz(ang), np.eye(3), np.eye(3), np.eye(3)]
    lengths = [g.L2, g.L3, g.L4, g.L5]
    bodies = [m.link2, m.link3, m.link4, m.link5]
    masses = [b.mass for b in bodies]
    coms = [np.array([L / 2, 0.0, 0.0]) for L in lengths]
    inertias = [b.moment * np.eye(3) for b in bodies]
    return origins, fixed, AXES, masses, coms, inertias


def newton_euler_torques(leg: int, q, dq, ddq, gravity_platform=(0.0, 0.0, -9.81), params=DEFAULT,
                         printed_euler: bool = False):
    """Joint torques τ (4,) [N m] of the leg in the air by (4.1)–(4.25).

    ``printed_euler=True`` uses (4.20) as printed, ω × (I ω̇), to show the erratum."""
    q, dq, ddq = (np.asarray(x, dtype=float) for x in (q, dq, ddq))
    origins, fixed, axes, masses, coms, inertias = leg_parameters(leg, params)
    n = 4
    # outward: (4.1), (4.2), (4.4), CoM acceleration, (4.19), (4.20)
    w = np.zeros(3)
    dw = np.zeros(3)
    dv = -np.asarray(gravity_platform, dtype=float)  # v̇_0 = −g
    R_prev_i = []  # ⁱ⁻¹R_i
    F, Nm = [], []
    for i in range(n):
        R = fixed[i] @ _rot_axis(axes[i], q[i])  # ⁱ⁻¹R_i
        Rt = R.T
        P = origins[i]
        Z = axes[i]
        dv_new = Rt @ (np.cross(dw, P) + np.cross(w, np.cross(w, P)) + dv)  # (4.4)
        w_new = Rt @ w + dq[i] * Z  # (4.1)
        dw_new = Rt @ dw + ddq[i] * Z + np.cross(Rt @ w, dq[i] * Z)  # (4.2)
        w, dw, dv = w_new, dw_new, dv_new
        c = coms[i]
        dvc = np.cross(dw, c) + np.cross(w, np.cross(w, c)) + dv
        F.append(masses[i] * dvc)  # (4.19)
        I = inertias[i]
        gyro = np.cross(w, I @ dw) if printed_euler else np.cross(w, I @ w)
        Nm.append(I @ dw + gyro)  # (4.20), gyroscopic term corrected
        R_prev_i.append(R)
    # inward: (4.21)-(4.25), free end (4.23)-(4.24)
    f = np.zeros(3)
    nn = np.zeros(3)
    tau = np.zeros(n)
    for i in reversed(range(n)):
        if i + 1 < n:
            R_next = R_prev_i[i + 1]  # ⁱR_{i+1}
            P_next = origins[i + 1]
        else:
            R_next, P_next = np.eye(3), np.zeros(3)
        f_out = R_next @ f
        nn = Nm[i] + R_next @ nn + np.cross(coms[i], F[i]) + np.cross(P_next, f_out)  # (4.22)
        f = f_out + F[i]  # (4.21)
        tau[i] = nn @ axes[i]  # (4.25)
    return tau


def gripper_point(leg: int, q, params=DEFAULT) -> np.ndarray:
    """A_l in the platform frame by the same chain (for a consistency check)."""
    origins, fixed, axes, *_ = leg_parameters(leg, params)
    R = np.eye(3)
    p = np.zeros(3)
    for i in range(4):
        p = p + R @ origins[i]
        R = R @ fixed[i] @ _rot_axis(axes[i], q[i])
    return p + R @ np.array([params.geometry.L5, 0.0, 0.0])
