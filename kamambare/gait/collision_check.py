"""The self-collision check of a planned stage (``[clearance] self_collision``, default on).

Every configuration of the stage's motion (t_0..t_N) is tested with Coal on the URDF's
collision geometry (:mod:`kamambare.mechanics.self_collision`: the 120 pairs of bodies that can
meet).  Two bodies that meet are an error naming the stage, the links and the time (exit 3,
as a limit no t_f meets: a longer t_f moves along the same path)."""

from __future__ import annotations

from ..errors import InfeasibleError
from ..mechanics.self_collision import SelfCollision
from ..optimise.stage_result import StageResult

_CHECKERS: dict[int, SelfCollision] = {}


def checker(model) -> SelfCollision:  # type: ignore[no-untyped-def]
    """One collision model per robot model (built once per process)."""
    key = id(model)
    if key not in _CHECKERS:
        _CHECKERS[key] = SelfCollision(model)
    return _CHECKERS[key]


def check_self_collision(ctx, res: StageResult) -> None:  # type: ignore[no-untyped-def]
    """Raise InfeasibleError when two links meet during ``res``; record what was checked."""
    if not ctx.scenario.clearance.self_collision or res.q is None:
        return
    sc = checker(ctx.model)
    hit = sc.contacts(res.q)
    if res.constraints is not None:
        res.constraints["self_collision"] = {"pairs_checked": len(sc.pairs), "samples": len(res.q),
                                             "geometry": "URDF <collision> (Coal)", "contact": hit is not None}
    if hit is not None:
        k, pairs = hit
        links = "; ".join(f"{a} and {b}" for a, b in pairs)
        raise InfeasibleError(f"self-collision: {links} meet at t = {(k * res.dt if res.uniform else res.times[k]):.4g} s (sample {k} of {res.N})",
                              stage=res.name)
