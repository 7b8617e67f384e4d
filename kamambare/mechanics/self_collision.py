"""Self-collision: where two links of the robot can meet, from the URDF's collision geometry.

The collision bodies are the URDF's ``<collision>`` elements (``urdf/kamambare.urdf``: the
platform a 0.42 × 0.42 × 0.02 m box, each leg's link 2, 3, 4 and gripper a cylinder), built by
Pinocchio into a geometry model and measured by Coal (exact distance between convex shapes).
The pairs that can meet are all pairs of bodies but a body and its parent (joined at a joint,
they touch by construction): 17 bodies, 136 pairs, 16 adjacent, 120 checked
(``scripts/self_collision_pairs.py`` lists them and their closest approach on a plan).

:class:`SelfCollision` gives, for a series of configurations, the first sample where two bodies
meet (``contacts``: Coal's collision test at every sample, ≈10 μs a configuration for the 120
pairs) and, slower (a distance query per pair and sample), the closest approach of every pair
(``closest``; the script and the tests use it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from ..robot.model import URDF_PATH, _urdf_text


@dataclass(frozen=True)
class Approach:
    """The closest approach of a pair over a series: distance [m] (≤ 0: they meet), at sample k."""

    first: str
    second: str
    distance_m: float
    sample: int


class SelfCollision:
    """Distances between the robot's collision bodies (free-flyer model ``model``, nq = 23)."""

    def __init__(self, model: pin.Model, urdf_path=URDF_PATH) -> None:  # type: ignore[no-untyped-def]
        import coal  # noqa: F401  (Pinocchio's collision back end; a clear ImportError if absent)

        self.model = model
        self.data = model.createData()
        self.geom = pin.buildGeomFromUrdfString(model, _urdf_text(str(urdf_path)), pin.GeometryType.COLLISION)
        objs = list(self.geom.geometryObjects)
        for a in range(len(objs)):
            for b in range(a + 1, len(objs)):
                ja, jb = objs[a].parentJoint, objs[b].parentJoint
                if ja == jb or model.parents[ja] == jb or model.parents[jb] == ja:
                    continue  # the same body, or a body and its parent: joined at a joint
                self.geom.addCollisionPair(pin.CollisionPair(a, b))
        self.gdata = pin.GeometryData(self.geom)
        self.names = [go.name for go in objs]

    @property
    def pairs(self) -> list[tuple[str, str]]:
        return [(self.link(cp.first), self.link(cp.second)) for cp in self.geom.collisionPairs]

    def link(self, k: int) -> str:
        """The link name of collision body k (Pinocchio names them '<link>_0')."""
        name = self.names[k]
        return name.rsplit("_", 1)[0] if name.rsplit("_", 1)[-1].isdigit() else name

    def distances(self, q: np.ndarray) -> np.ndarray:
        """(pairs,) the distance [m] of every checked pair at configuration q (nq,)."""
        pin.computeDistances(self.model, self.data, self.geom, self.gdata, np.asarray(q, float))
        return np.array([r.min_distance for r in self.gdata.distanceResults])

    def contacts(self, Q: np.ndarray) -> tuple[int, list[tuple[str, str]]] | None:
        """(the first sample k of Q (K, nq) where bodies meet, the pairs that meet there), or None."""
        for k, q in enumerate(np.atleast_2d(Q)):
            pin.updateGeometryPlacements(self.model, self.data, self.geom, self.gdata, np.asarray(q, float))
            if pin.computeCollisions(self.geom, self.gdata, False):
                pairs = self.pairs
                return k, [pairs[p] for p, r in enumerate(self.gdata.collisionResults) if r.isCollision()]
        return None

    def leg_of(self, k: int) -> int | None:
        """The leg (1..4) collision body k belongs to, None for the platform."""
        name = self.names[k]
        return int(name[3]) if name.startswith("leg") else None

    def closest(self, Q: np.ndarray, moving_legs: tuple[int, ...] | None = None) -> list[Approach]:
        """Per pair the closest approach over the configurations Q (K, nq), closest first.

        ``moving_legs``: only the pairs with a body on one of these legs are measured at every
        sample (the others ride rigidly with the platform in a stage where only these legs'
        joints move: their distance is that of the first sample); None: every pair at every sample."""
        Q = np.atleast_2d(Q)
        pairs = list(self.geom.collisionPairs)
        if moving_legs is None:
            moving = np.ones(len(pairs), bool)
        else:
            moving = np.array([self.leg_of(cp.first) in moving_legs or self.leg_of(cp.second) in moving_legs
                               for cp in pairs])
        D0 = self.distances(Q[0])
        for p, on in enumerate(moving):
            self.gdata.activateCollisionPair(p) if on else self.gdata.deactivateCollisionPair(p)
        try:
            D = np.array([self.distances(q) for q in Q[1:]]) if len(Q) > 1 else np.empty((0, len(pairs)))
        finally:
            for p in range(len(pairs)):
                self.gdata.activateCollisionPair(p)
        D = np.vstack([D0[None, :], np.where(moving[None, :], D, D0[None, :])])
        k = np.argmin(D, axis=0)
        out = [Approach(*self.pairs[p], float(D[k[p], p]), int(k[p])) for p in range(D.shape[1])]
        return sorted(out, key=lambda a: a.distance_m)
