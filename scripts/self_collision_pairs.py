"""The pairs of collision bodies that can meet, and their closest approach on a plan.

    python scripts/self_collision_pairs.py [OUT/results.json] [--top 15]

Lists the 120 pairs the planner checks (every pair of the URDF's 17 collision bodies but a body
and its parent) and, with a results.json, each pair's closest approach over every stage's motion
[m] with the stage and time (Coal's distances at every sample: slower than the planner's
collision test, which only asks whether two bodies meet).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from kamambare.mechanics.self_collision import SelfCollision
from kamambare.robot.model import build_robot_model


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", nargs="?")
    ap.add_argument("--top", type=int, default=15)
    a = ap.parse_args()
    sc = SelfCollision(build_robot_model())
    print(f"{len(sc.names)} collision bodies, {len(sc.pairs)} pairs checked")
    if not a.results:
        for p, q in sc.pairs:
            print(f"  {p} - {q}")
        return
    with open(a.results) as f:
        doc = json.load(f)
    best: dict[tuple[str, str], tuple[float, str, float]] = {}
    for s in doc["stages"]:
        Q = np.asarray(s["q"], float)
        for ap_ in sc.closest(Q):
            key = (ap_.first, ap_.second)
            if key not in best or ap_.distance_m < best[key][0]:
                best[key] = (ap_.distance_m, s["name"], ap_.sample * s["dt"])
    rows = sorted(best.items(), key=lambda kv: kv[1][0])
    print(f"closest {a.top} of {len(rows)} pairs over the plan:")
    for (p, q), (d, name, t) in rows[:a.top]:
        print(f"  {1000 * d:8.2f} mm  {p} - {q}  (stage {name}, t = {t:.3g} s)")


if __name__ == "__main__":
    main()
