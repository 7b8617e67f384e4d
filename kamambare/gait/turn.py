"""Turning on two diagonal grippers: the stances of a pair at a yaw relative to its grips.

Why two grippers can turn the platform (checked in ``tests/gait/test_turn.py`` against the
closure solved by Pinocchio's forward kinematics).  With link 5 normal to the surface and
the platform level, a gripping leg l imposes one condition on the platform pose,
(ρ_l − L2)² + (h − L4 − L5)² = L3² (SPEC §3), ρ_l = |A_l − D_l| the distance in the
surface plane from its grip A_l to its hip axis D_l = P + R(ψ) d_l.  The legs are alike,
so a pair (1, 3) or (2, 4) holds a level platform wherever ρ_1 = ρ_3; with the grips at
M ± a and the hips at P ± R(ψ) d (d = D_1 − P at yaw 0, the platform point-symmetric
about P) that reads

    (M − P) · (a − R(ψ) d) = 0,

one condition on (x, y, ψ), h then following from ρ: the two-gripper mobility (2, SPEC §3)
is (the offset s of P from M, the yaw ψ).  At ψ = 0 (a ∥ d) it is the walk's stance family,
P = M + s u across the diagonal; at a yaw ψ P sits at M + s n(ψ), n(ψ) the unit normal to
a − R(ψ) d.  So a pair turns the platform by carrying P round M on a circle of radius |s|:
the direction of P − M fixes ψ, |P − M| = |s| stays clear of the singular symmetric
stance (s = 0, where P = M for every ψ and the branches cross).  As |ψ| grows ρ grows (the
hips swing away from the grips) and the body lowers, until the closure or a joint range
ends it: measured at s = 0.02 m, |ψ| ≤ 0.45 rad with the body 0.077 m lower than at ψ = 0.

:class:`TurnStances` continues the closure (platform x, y independent, the chain of
:mod:`kamambare.mechanics.closed_chain`) from the walk's stance at offset s and yaw 0 along
that circle, in the pair's own frame (its grips where the stance family puts them), and
measures how far a pair can turn (:meth:`TurnStances.reach`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from ..errors import ClosureError, JointLimitError, SingularityError, UnreachableError
from ..mechanics.closed_chain import SupportChain
from ..robot.model import leg_index

#: Step [rad] of the yaw continuation (and the resolution of the measured reach).
YAW_STEP = 0.01
#: Largest yaw [rad] the reach search tries (the closure ends well before: 0.45 rad at s = 0.02 m).
YAW_SEARCH_MAX = 1.2


def platform_yaw(q: np.ndarray) -> float:
    """The platform's yaw ψ [rad] about the surface normal (z) from its quaternion in q (23,)."""
    R = pin.Quaternion(q[6], q[3], q[4], q[5]).normalized().toRotationMatrix()
    return math.atan2(R[1, 0], R[0, 0])


def rot2(psi: float) -> np.ndarray:
    """R(ψ) (2, 2), the rotation of the surface plane by ψ [rad]."""
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s], [s, c]])


@dataclass
class TurnStances:
    """The stances of a pair at offset s [m] and relative yaw ψ [rad], in the pair's frame
    (grips fixed where ``family.configuration(pair, s)`` has them; ψ = 0 is that stance).

    ``family`` is the walk's :class:`~kamambare.gait.generator.StanceFamily` (its
    ``model`` and ``configuration(pair, s)``)."""

    family: object
    _cache: dict = field(default_factory=dict, repr=False)

    def _frame(self, pair: tuple[int, int], s: float):  # type: ignore[no-untyped-def]
        """(q at ψ = 0, M, a, d, n₀): the grips' midpoint M and half-span a, the first leg's
        hip offset d = D − P at yaw 0, and the unit direction of P − M [m]."""
        model = self.family.model  # type: ignore[attr-defined]
        q0 = self.family.configuration(pair, s)  # type: ignore[attr-defined]
        data = model.createData()
        pin.framesForwardKinematics(model, data, q0)
        A = [data.oMf[leg_index(model, leg).frame_A].translation[:2].copy() for leg in pair]
        D = data.oMi[model.getJointId(f"leg{pair[0]}_q1")].translation[:2] - q0[:2]
        M, a = 0.5 * (A[0] + A[1]), 0.5 * (A[0] - A[1])
        w = q0[:2] - M
        return q0, M, a, D, w / np.linalg.norm(w)

    def centre(self, pair: tuple[int, int], s: float, psi: float) -> np.ndarray:
        """P (x, y) [m] at relative yaw ψ: M + |s| n(ψ), n ⊥ a − R(ψ) d, continuous from ψ = 0."""
        _, M, a, d, n0 = self._frame(pair, s)
        v = a - rot2(psi) @ d
        n = np.array([-v[1], v[0]]) / np.linalg.norm(v)
        return M + abs(s) * (n if n @ n0 >= 0 else -n)

    def _path(self, pair: tuple[int, int], s: float, psi: float, stage: str) -> list[np.ndarray]:
        q0 = self._frame(pair, s)[0]
        chain = SupportChain(self.family.model, pair, q0, ("platform_x", "platform_y"), stage=stage)  # type: ignore[attr-defined]
        steps = max(1, int(math.ceil(abs(psi) / YAW_STEP)))
        out, q = [q0], q0
        for k in range(1, steps + 1):
            q = chain.continue_to(q, self.centre(pair, s, psi * k / steps))
            out.append(q)
        return out

    def configuration(self, pair: tuple[int, int], s: float, psi: float, stage: str = "turn design") -> np.ndarray:
        """The stance (23,) of ``pair`` at offset s and relative yaw ψ [rad] (the platform's
        yaw in the pair's frame is ψ).  Raises UnreachableError past the closure or a range."""
        key = (tuple(pair), round(float(s), 12), round(float(psi), 12))
        if key not in self._cache:
            try:
                self._cache[key] = self._path(tuple(pair), float(s), float(psi), stage)[-1]  # type: ignore[arg-type]
            except (ClosureError, JointLimitError, SingularityError) as exc:
                raise UnreachableError(
                    f"legs {tuple(pair)} cannot turn the platform {psi:+.3f} rad about their grips at offset "
                    f"{s:.3f} m: {exc}", stage=stage) from exc
        return self._cache[key].copy()

    def reach(self, pair: tuple[int, int], s: float) -> float:
        """The largest |ψ| [rad] (to YAW_STEP) that ``pair`` at offset s reaches both ways
        on the closure within the joint ranges."""
        best = []
        for sign in (1.0, -1.0):
            lo = 0.0
            q0 = self._frame(pair, s)[0]
            chain = SupportChain(self.family.model, pair, q0, ("platform_x", "platform_y"),  # type: ignore[attr-defined]
                                 stage="turn reach")
            q = q0
            for psi in np.arange(YAW_STEP, YAW_SEARCH_MAX, YAW_STEP):
                try:
                    q = chain.continue_to(q, self.centre(pair, s, sign * psi))
                except (ClosureError, JointLimitError, SingularityError):
                    break
                lo = float(psi)
            best.append(lo)
        return min(best)

    def relative_grips(self, pair: tuple[int, int], s: float, psi: float) -> dict[int, np.ndarray]:
        """A_l − P [m] (3,) of the pair's legs in its stance at (s, ψ), the pair's frame."""
        model = self.family.model  # type: ignore[attr-defined]
        q = self.configuration(pair, s, psi)
        data = model.createData()
        pin.framesForwardKinematics(model, data, q)
        return {leg: data.oMf[leg_index(model, leg).frame_A].translation - q[:3] for leg in pair}

    def roll(self, pair: tuple[int, int], s: float, psi: float, leg: int) -> float:
        """q4 [rad] of ``leg`` in the stance at (s, ψ)."""
        q = self.configuration(pair, s, psi)
        return float(q[leg_index(self.family.model, leg).idx_q[3]])  # type: ignore[attr-defined]

    def height(self, pair: tuple[int, int], s: float, psi: float) -> float:
        """P's height [m] above the surface in the stance at (s, ψ)."""
        return float(-self.relative_grips(pair, s, psi)[pair[0]][2])
