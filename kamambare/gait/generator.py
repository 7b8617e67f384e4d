"""The gait generator: a ``[goal]`` (a displacement of the platform on the surface) turned
into the stages that reach it, composed from four small builders (stroke, grip, lift and
the t_f choice), then planned by :func:`kamambare.gait.planner.plan_cycle` as any scenario.

The mobility it works within (SPEC §3, ``tests/robot/test_mobility.py``,
``tests/gait/test_walk_design.py``): on two diagonal grippers, link 5 normal to the
surface, the platform keeps two degrees of freedom: it translates *across* its gripping
diagonal, level, at yaw 0, its height an even function h(s) of its offset s from the
diagonal's line (the 1–3 line for legs 1, 3; the 2–4 line for legs 2, 4), and it turns
about the grips' midpoint (:mod:`kamambare.gait.turn`, used by :func:`compose_turn` for a
``goal.yaw``).  The closure ends at |s| ≈ 0.165 m; s = 0, the symmetric stance, is a
constraint singularity (J_c loses a rank there, cond ≈ 2.5/|s| for every choice of
independent joints) but the translation branch is smooth through it and the closure
continuation in the platform's x, y keeps to it, so a stroke moves P along u_X (u24 = the
unit vector from P towards leg 2 for the 1–3 pair, u13 towards leg 1 for the 2–4 pair)
from offset s to s′, |s|, |s′| in [offset_min, offset_max], through s = 0 when they
differ in sign (``goal.cross_symmetric``, default): up to ≈ 2 offset_max (0.295 m), where
the one-sided strokes made offset_max − offset_min (0.13 m).

The stance family (its knee, hence the body's height) is the thesis's 0.231 m where the
scenario's contact holds it, else the highest of STANCE_HEIGHTS whose stances the contact
holds at rest with a margin (:func:`choose_stance`): on a wall the grasp's bending bound
holds the thesis's stances only at |s| = 0.02 m, a 0.16 m body over the whole range.

A goal d = α u24 + β u13 (α = d·u24, β = d·u13: the two diagonals are orthogonal) is
met by alternating strokes on the two pairs, α shared among the 1–3 strokes and β among
the 2–4 strokes.  Between strokes the pair in the air lands where its stance has the same
height as the one that holds the platform (|s_Y| = |s_X|: h is even; the sign is free,
and is chosen to leave the next stroke the most room towards its goal), the holding pair
lifts (to the hover height, or higher when the next stroke lowers the body by more: lifted
legs ride locked, and must clear the surface by LIFT_CLEARANCE at the body's lowest) and the
next stroke starts.  Each stroke is
as long as the room and the remaining goal allow: fewer strokes is both less time and
less energy (each stroke costs four swings' holding loss and time).

The stages' durations are chosen by the objective (:func:`choose_t_f`): a representative
stage of each builder (the first full stroke, grip and lift) is planned for a ladder of
t_f; "energy" takes the t_f of least Joule loss (the moving motors' and the holding
ones': with the holding loss ∝ t_f and the moving loss growing as t_f shrinks, the
minimum is interior), "time" the shortest t_f the motor limits admit (the t_f rule of
figs. 6.22–6.23 from a short start).  Every stage still runs under the t_f rule.

Frames: the plan's world frame is the surface's own: z along the surface normal (out of
the surface), the surface at z = 0; gravity, given in this frame, says which surface it
is (:func:`surface_kind`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import lru_cache
from typing import Callable, Sequence

import numpy as np
import pinocchio as pin
from scipy.optimize import brentq

from .. import progress as _progress
from ..errors import InfeasibleError, KamambareError
from ..mechanics.closed_chain import solve_platform_displacement, symmetric_stance
from ..parallel import fork_map, worker_count
from ..robot.model import build_robot_model, leg_index
from ..robot.params import DEFAULT
from .context import GaitState, WalkContext, initial_state
from .scenario import Goal, Scenario, Start
from .scenario import Stage as StageSpec
from .support import SupportStage
from .swing import SwingStage
from .turn import TurnStances, platform_yaw, rot2
from .walk_design import U13, U24, _stance

Progress = Callable[[str], None]

PAIRS: tuple[tuple[int, int], tuple[int, int]] = ((1, 3), (2, 4))
#: The direction a stroke on each pair moves P in when its offset grows [unit, surface frame].
ACROSS = {(1, 3): U24, (2, 4): U13}
#: t_f ladder [s] the objective chooses from, as multiples of goal.t_f_min (then refined
#: by ×/÷ √2 around the best, never below t_f_min).
T_F_LADDER = (1.0, 2.0, 4.0, 8.0)
#: Durations [s] used to compose the stages before the t_f choice (and where it is fixed).
T_F_PLACEHOLDER = 8.0
#: Clearance [m] added to the lift height over the drop of the body the next stroke makes.
LIFT_CLEARANCE = 0.02
#: Below this [m] a stroke or a remaining goal counts as zero.
EPS = 1e-9


# --------------------------------------------------------------------------- the stance family


@dataclass
class StanceFamily:
    """The two-gripper stances of the walk: P level at yaw 0, its offset s [m] across the
    gripping diagonal (along ACROSS[pair] from the pair's grip line); the grips relative to
    P (surface frame), the legs' joints and P's height h(s) [m] above the surface.

    Each stance is the symmetric stance (knee ``q2``, link 5 normal) with P carried
    s·ACROSS[pair] on the pair's closure (:func:`solve_platform_displacement`)."""

    model: pin.Model
    q2: float
    _cache: dict = field(default_factory=dict, repr=False)

    def configuration(self, pair: tuple[int, int], s: float) -> np.ndarray:
        """The stance of ``pair`` at offset s [m], P at s·ACROSS[pair] from the origin (23,)."""
        key = (tuple(pair), round(float(s), 12))
        if key not in self._cache:
            q_sym = symmetric_stance(self.q2, -math.pi / 2 - self.q2, self.model)
            self._cache[key] = solve_platform_displacement(tuple(pair), q_sym, float(s) * ACROSS[tuple(pair)],
                                                           model=self.model, stage="stance design")
        return self._cache[key].copy()

    def _grip(self, q: np.ndarray, leg: int) -> np.ndarray:
        data = self.model.createData()
        pin.framesForwardKinematics(self.model, data, q)
        return data.oMf[leg_index(self.model, leg).frame_A].translation.copy()

    def height(self, s: float) -> float:
        """Height [m] of P above the surface at offset s (an even function of s; the same
        for both pairs: the robot is symmetric under a quarter turn)."""
        q = self.configuration((1, 3), abs(s))
        return float(q[2] - self._grip(q, 1)[2])

    def relative_grips(self, pair: tuple[int, int], s: float) -> dict[int, np.ndarray]:
        """A_l − P [m] for the legs of ``pair`` in its stance at offset s."""
        q = self.configuration(pair, s)
        return {leg: self._grip(q, leg) - q[:3] for leg in pair}

    def roll(self, pair: tuple[int, int], s: float, leg: int) -> float:
        """The gripper roll q4 [rad] of ``leg`` in the stance of ``pair`` at offset s."""
        q = self.configuration(pair, s)
        return float(q[leg_index(self.model, leg).idx_q[3]])


#: P's height [m] above the surface in the walk's stances at offset 0.02 m: the thesis's (§6.5).
THESIS_HEIGHT = 0.231
#: Stance heights [m] the generator tries, from the thesis's down, when the contact cannot hold
#: the thesis's stances on a surface: a lower body shortens the lever of the weight about the
#: grippers, the bending the grasp bounds (measured on the wall: at 0.231 m only |s| = 0.02 m
#: is held, at 0.17 m |s| ≤ 0.15 m).  Below 0.15 m the knee passes q3's range (−2.967 rad).
STANCE_HEIGHTS = (THESIS_HEIGHT, 0.21, 0.19, 0.17, 0.16, 0.15)
#: A stance counts as held when the contact holds it at rest under (1 + GRASP_MARGIN) × gravity:
#: room for the stage's own accelerations and the swinging legs (at 0 the wall's one-sided
#: strokes, held statically, were refused in planning by 0.012 N m).
GRASP_MARGIN = 0.1


@lru_cache(maxsize=8)
def _family_at(height: float) -> StanceFamily:
    """The stance family whose knee q2 puts P ``height`` [m] above the surface at offset 0.02 m."""
    model = build_robot_model()
    q2 = brentq(lambda x: _stance(model, x, 0.02)[1] - height, 0.3, 1.39, xtol=1e-14)
    return StanceFamily(model, q2)


def _family() -> StanceFamily:
    """The walk's stance family: the knee q2 that puts P at the thesis's 0.231 m (§6.5)
    at offset 0.02 m, as the default walk (walk_design) does."""
    return _family_at(THESIS_HEIGHT)


_family.cache_clear = _family_at.cache_clear  # type: ignore[attr-defined]


def stance_held(fam: StanceFamily, scenario: Scenario, pair: tuple[int, int], s: float,
                margin: float | None = None) -> str | None:
    """None when the scenario's contact holds ``pair``'s stance at offset s [m] at rest under
    (1 + margin) × gravity (the other legs as the family has them); else why not (the
    contact's error: which gripper, component and excess).  A stance past the closure or a
    joint range raises (that is the stance range's error, not the contact's)."""
    from ..mechanics.closed_chain import SupportChain

    margin = GRASP_MARGIN if margin is None else margin
    q = fam.configuration(pair, s)
    try:
        chain = SupportChain(fam.model, pair, q, ("platform_x", "platform_y"), stage="stance design",
                             gravity_world=(1.0 + margin) * np.asarray(scenario.gravity, float),
                             contact=scenario.contact, surface_normal=(0.0, 0.0, 1.0))
        chain.inverse_dynamics(q, np.zeros(fam.model.nv), np.zeros(fam.model.nv))
    except KamambareError as exc:
        return str(exc)
    return None


def _lift_refusal(height: float, hover: float) -> str | None:
    """Why a platform ``height`` [m] above the surface cannot lift a gripper ``hover`` [m]
    with link 5 normal (None when it can): :func:`lift_point`'s s2 = (hover − h + L̄4)/L3 and
    q3 = −π/2 − q2 must keep q3 within the URDF's range."""
    geo = DEFAULT.geometry
    s2 = (hover - height + geo.L4bar) / geo.L3
    model = build_robot_model()
    q3_min = float(model.lowerPositionLimit[leg_index(model, 1).idx_q[2]])
    if s2 >= 1.0 or -math.pi / 2 - math.asin(s2) < q3_min:
        return (f"a leg cannot lift {hover:g} m above the surface with link 5 normal from a {height:g} m body "
                f"(q3 would leave its range, lower limit {q3_min:.4f} rad)")
    return None


def choose_stance(scenario: Scenario, goal: Goal) -> tuple[StanceFamily, float, dict]:
    """The stance family and the largest |offset| [m] (≤ goal.offset_max) whose stances the
    scenario's contact holds (:func:`stance_held`, both pairs, both signs, at offset_min and
    every 0.03 m up): the highest of STANCE_HEIGHTS that holds the whole range, else the one
    that holds the widest.  Raises InfeasibleError, saying what fails and what can be held,
    when no height holds even offset_min."""
    omin, omax = goal.offset_min, goal.offset_max
    ladder = sorted({omin, *np.arange(omin, omax, 0.03)[1:].round(6).tolist(), omax})
    tried, best = [], None
    for h in STANCE_HEIGHTS:
        no_lift = _lift_refusal(h, goal.hover)
        if no_lift is not None:  # a body this low cannot lift a leg to the hover height (its swings fail)
            tried.append({"height_m": h, "knee_q2_rad": None, "held_offset_max_m": 0.0, "first_refusal": no_lift})
            continue
        fam = _family_at(h)
        held, why = omin - 1e-12, None
        for m in ladder:
            why = next((w for pair in PAIRS for sg in (1.0, -1.0)
                        if (w := stance_held(fam, scenario, pair, sg * m)) is not None), None)
            if why is not None:
                break
            held = m
        tried.append({"height_m": h, "knee_q2_rad": fam.q2, "held_offset_max_m": max(held, 0.0),
                      "first_refusal": why})
        if held >= omin and (best is None or held > best[1] + 1e-12):
            best = (fam, held, h)
        if held >= omax - 1e-12:
            break
    if best is None:
        raise InfeasibleError(
            f"the {scenario.contact.model} contact cannot hold a two-gripper stance on this surface at any body "
            f"height in {list(STANCE_HEIGHTS)} m, even at offset {omin:g} m with a {100 * GRASP_MARGIN:g} % margin "
            f"on gravity: at {STANCE_HEIGHTS[0]} m: {tried[0]['first_refusal']}; at {STANCE_HEIGHTS[-1]} m: "
            f"{tried[-1]['first_refusal']}; what can be held: stances on a gentler slope (or the weld contact's "
            "unbounded wrench, [contact] model = \"weld\")", key="goal")
    fam, held, h = best
    return fam, held, {"height_m": h, "offset_max_held_m": held, "margin_on_gravity": GRASP_MARGIN,
                       "tried": tried}


# --------------------------------------------------------------------------- builders


def stroke(name: str, pair: Sequence[int], target_xy: np.ndarray, t_f: float) -> StageSpec:
    """A support stage: ``pair`` carries P to ``target_xy`` [m] (surface frame)."""
    return StageSpec(name=name, kind="support", t_f=float(t_f), grounded=tuple(pair),
                     platform_target=(float(target_xy[0]), float(target_xy[1])))


def grip(name: str, leg: int, grounded: Sequence[int], point: np.ndarray, t_f: float,
         lift_height: float, roll: float | None = None, concurrent: bool = False) -> StageSpec:
    """A swing stage that lands ``leg`` on the surface at ``point`` [m] (z = 0), link 5 normal,
    its gripper turned to ``roll`` [rad] (q4; None: as it was)."""
    p = (float(point[0]), float(point[1]), 0.0)
    return StageSpec(name=name, kind="swing", t_f=float(t_f), grounded=tuple(grounded), leg=leg,
                     grip_target=p, lift_height=float(lift_height), gripper_roll=roll, concurrent=concurrent)


def lift_point(ctx: WalkContext, q: np.ndarray, leg: int, height: float) -> np.ndarray:
    """The gripper point ``height`` [m] above the surface, link 5 normal, q1 and q4 kept.

    With the platform level at height h above the surface, c23 = 0 (link 5 normal) and
    z_A − z_E = L3 s2 − L̄4 (eq. 2.20), so s2 = (height − h + L̄4)/L3.  (A gripper cannot
    rise straight up with link 5 normal: q2 alone sets both its reach and its height.)"""
    geo = DEFAULT.geometry
    h = ctx.height(q[:3])
    s2 = (height - h + geo.L4bar) / geo.L3
    if not -1.0 <= s2 <= 1.0:
        raise InfeasibleError(f"leg {leg} cannot lift {height:.3f} m above the surface with link 5 normal "
                              f"from a platform {h:.3f} m high", leg=leg)
    idx = list(leg_index(ctx.model, leg).idx_q)
    qq = q.copy()
    qq[idx[1]] = math.asin(s2)
    qq[idx[2]] = -math.pi / 2 - qq[idx[1]]
    return ctx.gripper_point(qq, leg)


def lift(name: str, leg: int, grounded: Sequence[int], ctx: WalkContext, q: np.ndarray, height: float,
         t_f: float, lift_height: float, concurrent: bool = False) -> StageSpec:
    """A swing stage that lifts ``leg`` off its grip to ``height`` [m] above the surface
    (``concurrent``: at the same time as the swing before it)."""
    p = lift_point(ctx, q, leg, height)
    return StageSpec(name=name, kind="swing", t_f=float(t_f), grounded=tuple(grounded), leg=leg,
                     grip_target=(float(p[0]), float(p[1]), float(p[2])), lift_height=float(lift_height),
                     concurrent=concurrent)


# --------------------------------------------------------------------------- surface


def surface_kind(gravity: Sequence[float]) -> dict:
    """Which surface gravity [m/s², surface frame] makes this: the angle between the
    surface's normal (+z) and "up" (−g), 0° a floor, 90° a wall, 180° a ceiling."""
    g = np.asarray(gravity, float)
    ng = float(np.linalg.norm(g))
    if ng == 0.0:
        return {"kind": "no gravity", "tilt_deg": None, "normal": [0.0, 0.0, 1.0], "gravity": g.tolist()}
    tilt = math.degrees(math.acos(max(-1.0, min(1.0, float(-g[2] / ng)))))
    kind = ("floor" if tilt < 1e-6 else "ceiling" if tilt > 180 - 1e-6 else "wall" if abs(tilt - 90) < 1e-6
            else f"incline of {tilt:.1f} deg" if tilt < 90 else f"overhang of {tilt:.1f} deg")
    up = -g[:2] / math.hypot(*g[:2]) if math.hypot(*g[:2]) > 1e-12 else None
    return {"kind": kind, "tilt_deg": tilt, "normal": [0.0, 0.0, 1.0], "gravity": g.tolist(),
            "uphill": None if up is None else up.tolist()}


# --------------------------------------------------------------------------- composing the walk


def _room(s: float, toward: float, omin: float, omax: float) -> tuple[float, float]:
    """The strokes Δ [m] a pair at offset s can make without crossing s = 0: [lo, hi]."""
    sign = 1.0 if s >= 0 else -1.0
    a, b = sign * omin - s, sign * omax - s
    return min(a, b), max(a, b)


#: Least difference [m] between |offset| at the two ends of a stroke through the symmetric
#: stance: a stroke symmetric about it is planned with a time profile symmetric about its
#: middle, whose middle sample then lies on s = 0 itself, where J_c loses a rank (cond → ∞,
#: measured ≈ 2.5/|s| near it for every choice of independent joints).
CROSS_ASYMMETRY = 0.005


def _stroke_end(s: float, toward: float, omin: float, omax: float, cross: bool) -> float:
    """Where [m] a stroke from offset s ends: as far towards ``toward`` (the pair's share of
    the goal still to go) as the stance range allows, at rest with omin ≤ |end| ≤ omax.
    With ``cross`` it may pass through the symmetric stance s = 0 (from −omax to +omax):
    the translation branch is smooth through it (P level, h even in s) and the closure
    continuation keeps to it with the platform x, y as the chart; only the point s = 0
    itself is singular, so a stroke never ends inside |s| < omin nor runs symmetric about 0
    (CROSS_ASYMMETRY)."""
    if abs(toward) <= EPS:
        return s
    if not cross:
        lo, hi = _room(s, toward, omin, omax)
        return s + float(np.clip(toward, lo, hi))
    e = float(np.clip(s + toward, -omax, omax))
    if abs(e) < omin:  # in the band round the symmetric stance: stop at its near edge
        e = math.copysign(omin, s)
    if s * e < 0 and abs(abs(e) - abs(s)) < CROSS_ASYMMETRY:
        e -= math.copysign(CROSS_ASYMMETRY, e)
    return e


def _start_offset(toward: float, omin: float, omax: float, cross: bool) -> float:
    """The first stance's offset [m] (the generator designs it): the one whose stroke covers
    the most of ``toward`` [m], exactly when it can.  Through the symmetric stance: from
    omin − toward (ending at +omin) when that is within the range, else from −omax; on one
    side (or a share under 2 omin): from ±omin outwards."""
    r, sg = abs(toward), (1.0 if toward >= 0 else -1.0)
    if cross and r >= 2 * omin:
        s0 = max(omin - r, -omax)
        if abs(abs(s0) - omin) < CROSS_ASYMMETRY:  # not symmetric about the crossing
            s0 = -(omin + CROSS_ASYMMETRY)
        return sg * s0
    return _best_sign(omin, toward, omin, omax) * omin


def _best_sign(m: float, toward: float, omin: float, omax: float, cross: bool = False) -> float:
    """The sign of a stance at magnitude m [m] that leaves the next stroke the most room
    in the direction of ``toward`` (its share of the goal still to go)."""
    if abs(toward) <= EPS:
        return 1.0
    if cross:  # the sign whose stroke goes farthest
        gain = {sg: abs(_stroke_end(sg * m, toward, omin, omax, True) - sg * m) for sg in (1.0, -1.0)}
        return 1.0 if gain[1.0] >= gain[-1.0] else -1.0
    up, down = omax - m, m - omin  # room to grow |s|, to shrink it
    plus = up if toward > 0 else down
    minus = down if toward > 0 else up
    return 1.0 if plus >= minus else -1.0


@dataclass
class Composition:
    """The stages a goal needs, with what the generator chose along the way."""

    start: Start
    stages: list[StageSpec]
    builders: list[str]  # "stroke" | "grip" | "lift", one per stage
    strokes: list[dict]
    grips: list[dict]
    lifts: list[dict]
    planned_displacement: np.ndarray
    half_cycles: int
    #: the platform's yaw [rad] at the end of the composed stages (a turn's; 0 for a walk)
    planned_yaw: float = 0.0
    #: what a turn chose and why (empty for a walk: gait_report states the walk's reasons)
    why: list = field(default_factory=list)
    #: a turn's stance: offset, reach, yaw per stroke (None for a walk)
    turn: dict | None = None


@dataclass
class _Composer:
    """A composition being built and the gait state its stages have reached so far (each added
    stage advanced by its own end state, so the next builder starts where it ends)."""

    ctx: WalkContext
    out: Composition
    state: GaitState

    @classmethod
    def at_start(cls, scenario: Scenario, p0: np.ndarray, grips0, rolls) -> _Composer:  # type: ignore[no-untyped-def]
        """Start at P = ``p0`` [m] with grips ``grips0`` (leg → point [m]) and rolls q4 [rad]."""
        start = Start(platform_position=tuple(float(x) for x in p0), platform_yaw=0.0,  # type: ignore[arg-type]
                      grips=tuple(tuple(float(x) for x in grips0[leg]) for leg in (1, 2, 3, 4)),  # type: ignore[arg-type]
                      rolls=rolls)  # type: ignore[arg-type]
        ctx = WalkContext.from_scenario(replace(scenario, start=start))
        out = Composition(start=start, stages=[], builders=[], strokes=[], grips=[], lifts=[],
                          planned_displacement=np.zeros(2), half_cycles=0)
        return cls(ctx, out, initial_state(ctx))

    def add(self, spec: StageSpec, builder: str) -> None:
        """Append ``spec`` (made by ``builder``) and advance the state to its end."""
        stage = SupportStage(spec) if spec.kind == "support" else SwingStage(spec)
        try:
            self.state = stage.end_state(self.ctx, self.state)
        except KamambareError as exc:
            raise exc.within(stage=spec.name)
        self.out.stages.append(spec)
        self.out.builders.append(builder)

    def lift_pair(self, k: int, X: Sequence[int], Y: Sequence[int], height: float, goal: Goal,
                  t_f_swing: float) -> None:
        """Lift the legs of pair ``X`` ``height`` [m] above the surface while ``Y`` grips (at once
        when ``goal.concurrent``; else one after the other, the second held by the first too)."""
        for i, leg in enumerate(X):
            name = f"{k:02d} lift (l={leg})"
            grounded = tuple(Y) if goal.concurrent else tuple(sorted(set(Y) | set(X[i + 1:])))
            self.add(lift(name, leg, grounded, self.ctx, self.state.q, height, t_f_swing, goal.lift_height,
                          concurrent=goal.concurrent and i == 1), "lift")
            self.out.lifts.append({"stage": name, "leg": leg, "height_m": height,
                                   "point": list(self.out.stages[-1].grip_target)})  # type: ignore[arg-type]


def compose(scenario: Scenario, goal: Goal, family: StanceFamily | None = None,
            t_f_support: float = T_F_PLACEHOLDER, t_f_swing: float = T_F_PLACEHOLDER) -> Composition:
    """Strokes, grips and lifts that carry P by ``goal.displacement`` (see the module text)."""
    fam = _family() if family is None else family
    if abs(goal.yaw) > 1e-9:
        if float(np.linalg.norm(goal.displacement)) > goal.tolerance:
            raise InfeasibleError(
                f"a goal that both turns (yaw {goal.yaw:g} rad) and translates ({list(goal.displacement)} m) is "
                "a motion this generator does not compose: its strokes either turn the platform about a pair's "
                "grips (in place, within goal.tolerance) or carry it across a diagonal at a fixed heading; what it "
                "can do: the turn as one goal (displacement = [0, 0]) and the translation as another (yaw = 0), "
                "the second started from where the first ends",
                key="goal.yaw")
        # P drifts round the circles by ≈ 0.45 × their radius per 90° (9.1 mm at 0.02 m): where that
        # misses goal.tolerance, turn on smaller circles (nearer the singular centre: cond ≈ 2.5/radius)
        radius, first = goal.offset_min, None
        while True:
            try:
                return compose_turn(scenario, replace(goal, offset_min=radius), fam, t_f_support, t_f_swing)
            except InfeasibleError as exc:
                first = first or exc
                if "from the start" not in str(exc) or radius / 2 < TURN_RADIUS_MIN:
                    raise first
                radius /= 2
    d = np.asarray(goal.displacement, float)
    omin, omax = goal.offset_min, goal.offset_max
    remaining = {(1, 3): float(d @ U24), (2, 4): float(d @ U13)}
    X, Y = PAIRS
    cross = goal.cross_symmetric
    s = _start_offset(remaining[X], omin, omax, cross)
    # the start stance: the 1–3 stance at offset s, P at goal.start; legs 2, 4 hover
    q_fam = fam.configuration(X, s)
    p0 = np.r_[np.asarray(goal.start, float), fam.height(s)]
    shift = p0 - q_fam[:3]
    grips0 = {leg: fam._grip(q_fam, leg) + shift for leg in (1, 2, 3, 4)}
    for leg in (1, 3):
        grips0[leg][2] = 0.0
    probe = replace(scenario, start=Start(platform_position=tuple(p0), platform_yaw=0.0,  # type: ignore[arg-type]
                                          grips=tuple(tuple(g) for g in (grips0[1], grips0[2], grips0[3],  # type: ignore[arg-type]
                                                                         grips0[4]))))
    ctx = WalkContext.from_scenario(probe)
    q_probe = q_fam.copy()
    q_probe[:3] = p0
    # legs 2, 4 ride the first stroke locked: clear of the surface at the body's lowest
    e0 = _stroke_end(s, remaining[X], omin, omax, cross)
    m_low = 0.0 if s * e0 < 0 else min(abs(s), abs(e0))
    hover0 = max(goal.hover, fam.height(abs(s)) - fam.height(m_low) + LIFT_CLEARANCE)
    for leg in (2, 4):
        grips0[leg] = lift_point(ctx, q_probe, leg, hover0)
    # the gripping legs start with their stance's roll q4 (as every landing does): a stroke
    # through the symmetric stance turns q4 by ≈0.8 rad, past its ±π/4 range from q4 = 0
    rolls = tuple((fam.roll(X, s, leg) or 0.0) if leg in X else 0.0 for leg in (1, 2, 3, 4))
    comp = _Composer.at_start(scenario, p0, grips0, rolls)
    ctx, out, add = comp.ctx, comp.out, comp.add
    p = p0[:2].copy()

    k = 0
    while True:
        k += 1
        delta = _stroke_end(s, remaining[X], omin, omax, cross) - s
        if abs(delta) > EPS:
            p_to = p + delta * ACROSS[X]
            name = f"{k:02d} stroke (l={X[0]},{X[1]})"
            add(stroke(name, X, p_to, t_f_support), "stroke")
            out.strokes.append({"stage": name, "legs": list(X), "offset_from_m": s, "offset_to_m": s + delta,
                                "length_m": abs(delta), "direction": (np.sign(delta) * ACROSS[X]).tolist(),
                                "platform_from": p.tolist(), "platform_to": p_to.tolist(),
                                "through_symmetric_stance": bool(s * (s + delta) < 0)})
            p, s = p_to, s + delta
            remaining[X] -= delta
            out.half_cycles += 1
        done = all(abs(r) <= EPS for r in remaining.values())
        m = abs(s)
        s_y = _best_sign(m, remaining[Y], omin, omax, cross) * m
        rel = fam.relative_grips(Y, s_y)
        holding = list(X)
        for i, leg in enumerate(Y):  # the pair in the air lands: its stance at offset s_y
            point = np.r_[p, 0.0] + rel[leg]
            point[2] = 0.0
            name = f"{k:02d} grip (l={leg})"
            both = goal.concurrent and i == 1  # with the other leg of its pair, held by X
            add(grip(name, leg, tuple(X if goal.concurrent else holding), point, t_f_swing, goal.lift_height,
                     fam.roll(Y, s_y, leg), concurrent=both), "grip")
            out.grips.append({"stage": name, "leg": leg, "point": point.tolist(), "stance_offset_m": s_y})
            holding.append(leg)
        if done:
            break
        if k > 400:
            raise InfeasibleError("the goal needs more than 400 strokes", key="goal.displacement")
        # the next stroke (on Y) lowers the body by h(m) − h(m'): the lifted legs ride it locked
        e_y = _stroke_end(s_y, remaining[Y], omin, omax, cross)
        m_next = 0.0 if s_y * e_y < 0 else min(abs(e_y), m)  # the lowest the body goes (h even, rising in |s|)
        drop = max(fam.height(m) - fam.height(m_next), 0.0)
        height = max(goal.hover, drop + LIFT_CLEARANCE)  # clear of the surface by LIFT_CLEARANCE at its lowest
        comp.lift_pair(k, X, Y, height, goal, t_f_swing)
        X, Y, s = Y, X, s_y
    out.planned_displacement = p - p0[:2]
    return out


# --------------------------------------------------------------------------- turning in place

#: Margin [rad] kept below the measured yaw reach of a pair (the closure and joint ranges
#: end at |ψ| = 0.45 rad at offset 0.02 m): the representative stroke's dependent joints
#: and the t_f rule's longer candidates then stay clear of where the continuation fails.
TURN_MARGIN = 0.05
#: Smallest radius [m] of P's circle round a pair's grips a turn may use to stay within
#: goal.tolerance of where it started (the dependent block's cond grows as 2.5/radius).
TURN_RADIUS_MIN = 0.004
#: Tolerance [rad] on the yaw a turn reaches (the composed stances meet it to round-off:
#: the yaw is the closure's, measured from the configuration after each stroke).
YAW_TOLERANCE = 1e-3


def compose_turn(scenario: Scenario, goal: Goal, family: StanceFamily | None = None,
                 t_f_support: float = T_F_PLACEHOLDER, t_f_swing: float = T_F_PLACEHOLDER) -> Composition:
    """Strokes, grips and lifts that turn the platform by ``goal.yaw`` in place.

    Each stroke is a support stage on one pair that carries P round the pair's grip
    midpoint at radius goal.offset_min, turning the platform from −ψ_m to +ψ_m relative
    to those grips (:mod:`kamambare.gait.turn`); ψ_m = |yaw| / (2n) with n the fewest
    strokes for which ψ_m is within the pair's measured reach less TURN_MARGIN.  The other
    pair then lands at the stance of relative yaw −ψ_m about the platform's new heading
    (the same height: h is even in ψ), the pair that turned lifts, and the next stroke
    turns on the pair that landed.  Of the two landing stances (offsets ±s, mirror images)
    the one whose stroke ends nearer the start is taken, so P's drift round the circles
    cancels as far as it can; it must end within goal.tolerance of the start."""
    fam = _family() if family is None else family
    turns = TurnStances(fam)
    X, Y = PAIRS
    s = goal.offset_min
    reach = turns.reach(X, s)
    cap = reach - TURN_MARGIN
    total = float(goal.yaw)
    if cap <= 0:
        raise InfeasibleError(f"legs {X} cannot turn the platform at offset {s:g} m (yaw reach {reach:.3f} rad); "
                              "what it can do: translate (goal.yaw = 0)", key="goal.offset_min")
    n = max(1, int(math.ceil(abs(total) / (2.0 * cap) - 1e-12)))
    sigma = 1.0 if total > 0 else -1.0
    psi_m = abs(total) / (2 * n)
    a, b = -sigma * psi_m, sigma * psi_m  # each stroke's relative yaw, from → to
    # body height along a stroke: lowest at relative yaw 0, the legs in the air ride it locked
    drop = max(turns.height(X, s, a) - fam.height(s), 0.0)
    height = max(goal.hover, drop + LIFT_CLEARANCE)  # clear of the surface by LIFT_CLEARANCE at its lowest
    # the start: pair X at (s, a) about its grips, the platform at goal.start and yaw 0
    q_c = turns.configuration(X, s, a)
    p0 = np.r_[np.asarray(goal.start, float), turns.height(X, s, a)]
    R0 = rot2(-a)  # the pair's frame → the world: the platform's yaw a goes to 0
    grips0 = {leg: np.r_[p0[:2] + R0 @ rel[:2], 0.0] for leg, rel in turns.relative_grips(X, s, a).items()}
    q_probe = q_c.copy()
    q_probe[:3], q_probe[3:7] = p0, [0.0, 0.0, 0.0, 1.0]
    for leg in Y:
        grips0[leg] = np.zeros(3)
    probe = replace(scenario, start=Start(platform_position=tuple(p0), platform_yaw=0.0,  # type: ignore[arg-type]
                                          grips=tuple(tuple(grips0[leg]) for leg in (1, 2, 3, 4))))  # type: ignore[arg-type]
    ctx = WalkContext.from_scenario(probe)
    for leg in Y:
        grips0[leg] = lift_point(ctx, q_probe, leg, height)
    # the gripping legs keep their stance's roll: the grasp's bending axes turn with q4, and
    # at q4 = 0 the first stroke's start needs more bending than the grasp allows (measured)
    rolls = tuple(float(q_c[leg_index(fam.model, leg).idx_q[3]]) if leg in X else 0.0 for leg in (1, 2, 3, 4))
    comp = _Composer.at_start(scenario, p0, grips0, rolls)
    ctx, out, add = comp.ctx, comp.out, comp.add

    s_x = s
    frame = R0  # the current stance's pair frame → world
    for k in range(1, n + 1):
        p_from = comp.state.q[:2].copy()
        yaw_from = platform_yaw(comp.state.q)
        p_to = p_from + frame @ (turns.centre(X, s_x, b) - turns.centre(X, s_x, a))
        name = f"{k:02d} turn (l={X[0]},{X[1]})"
        add(stroke(name, X, p_to, t_f_support), "stroke")
        yaw_to = platform_yaw(comp.state.q)
        out.strokes.append({"stage": name, "legs": list(X), "offset_from_m": s_x, "offset_to_m": s_x,
                            "length_m": float(np.linalg.norm(p_to - p_from)),
                            "direction": ((p_to - p_from) / max(np.linalg.norm(p_to - p_from), EPS)).tolist(),
                            "platform_from": p_from.tolist(), "platform_to": p_to.tolist(),
                            "yaw_from_rad": yaw_from, "yaw_to_rad": yaw_to, "turn_rad": yaw_to - yaw_from,
                            "relative_yaw_from_rad": a, "relative_yaw_to_rad": b})
        out.half_cycles += 1
        # the pair in the air lands at relative yaw a about the new heading: of ±s the one
        # whose own stroke (if any) ends nearer the start
        heading = rot2(yaw_to - a)
        p_now = comp.state.q[:2].copy()

        def miss(sy: float) -> float:
            return float(np.linalg.norm(p_now + heading @ (turns.centre(Y, sy, b) - turns.centre(Y, sy, a))
                                        - p0[:2]))
        s_y = s if k == n or miss(s) <= miss(-s) else -s
        rel = turns.relative_grips(Y, s_y, a)
        holding = list(X)
        for i, leg in enumerate(Y):
            point = np.r_[p_now + heading @ rel[leg][:2], 0.0]
            gname = f"{k:02d} grip (l={leg})"
            add(grip(gname, leg, tuple(X if goal.concurrent else holding), point, t_f_swing, goal.lift_height,
                     turns.roll(Y, s_y, a, leg), concurrent=goal.concurrent and i == 1), "grip")
            out.grips.append({"stage": gname, "leg": leg, "point": point.tolist(), "stance_offset_m": s_y,
                              "stance_relative_yaw_rad": a})
            holding.append(leg)
        if k == n:
            break
        comp.lift_pair(k, X, Y, height, goal, t_f_swing)
        X, Y, s_x, frame = Y, X, s_y, heading
    out.planned_displacement = comp.state.q[:2] - p0[:2]
    out.planned_yaw = platform_yaw(comp.state.q)
    miss_yaw = abs(math.remainder(out.planned_yaw - total, 2 * math.pi))
    miss_p = float(np.linalg.norm(out.planned_displacement - np.asarray(goal.displacement, float)))
    if miss_yaw > YAW_TOLERANCE or miss_p > goal.tolerance:
        raise InfeasibleError(
            f"the composed turn ends at yaw {out.planned_yaw:.4f} rad ({miss_yaw:.2e} rad from the goal, tolerance "
            f"{YAW_TOLERANCE:g}) with P {miss_p:.4f} m from the start (goal.tolerance {goal.tolerance:g} m): "
            "each stroke carries P round its pair's grips at radius goal.offset_min; what it can do: a larger "
            "goal.tolerance or a smaller goal.offset_min", key="goal.yaw")
    out.turn = {"offset_m": s, "yaw_reach_rad": reach, "margin_rad": TURN_MARGIN, "strokes": n,
                "yaw_per_stroke_rad": 2 * psi_m * sigma, "relative_yaw_from_rad": a, "relative_yaw_to_rad": b,
                "body_height_m": {"at_stroke_ends": turns.height(X, s, a), "mid_stroke": fam.height(s)},
                "yaw_tolerance_rad": YAW_TOLERANCE}
    out.why = [
        "two diagonal grippers hold a level platform wherever their legs' hip-to-grip distances are equal: P on a "
        "circle round the grips' midpoint, its direction fixing the yaw (kamambare/gait/turn.py); so each stroke "
        f"turns the platform by carrying P round that circle at radius {s:g} m (goal.offset_min), clear of the "
        "singular symmetric stance at its centre",
        f"a pair reaches |relative yaw| {reach:.2f} rad before the closure or a joint range ends (measured); "
        f"less a {TURN_MARGIN:g} rad margin that allows {2 * cap:.3f} rad per stroke, so {n} stroke(s) of "
        f"{2 * psi_m:.4f} rad, each from {a:+.4f} to {b:+.4f} rad about its grips",
        "after each stroke the other pair lands at the stance of relative yaw "
        f"{a:+.4f} rad about the new heading (the same body height), on the side whose stroke ends nearer the "
        "start, and the pair that turned lifts: "
        f"legs in the air clear the surface by the hover height plus the body's {drop:.3f} m drop mid-stroke",
        ("the two legs of a pair swing at once, held by the other pair" if goal.concurrent else
         "swings one leg at a time (goal.concurrent = false): the other three legs hold"),
    ]
    return out


# --------------------------------------------------------------------------- the t_f choice


def _stage_energy(res, motor) -> float:  # type: ignore[no-untyped-def]
    """Joule loss [J] of a planned stage: its moving motors' plus the holding ones'."""
    moving = sum(motor.R_a * res.integral(np.asarray(j.current) ** 2) for j in res.joints)  # Σ_j R_a i_j² Δt_j
    return moving + float(res.holding_joule_energy_J)


def _try(scenario: Scenario, spec: StageSpec, state: GaitState, t_f: float) -> dict:
    ctx = WalkContext.from_scenario(scenario)
    stage = SupportStage(replace(spec, t_f=t_f)) if spec.kind == "support" else SwingStage(replace(spec, t_f=t_f))
    try:
        res, _ = stage.plan(ctx, state)
    except KamambareError as exc:
        return {"t_f_s": t_f, "feasible": False, "reason": str(exc)}
    return {"t_f_s": t_f, "t_f_used_s": float(res.t_f), "energy_J": _stage_energy(res, ctx.motor),
            "converged": bool(res.converged), "feasible": bool(res.converged)}


def choose_t_f(scenario: Scenario, spec: StageSpec, state: GaitState, objective: str, t_f_min: float,
               jobs: int | None = None) -> dict:
    """The t_f [s] of ``spec`` (planned from ``state``) that the objective prefers, with the
    candidates tried: "energy" the least Joule loss over t_f_min × T_F_LADDER refined by
    ×/÷ √2 around its best (not below t_f_min); "time" the t_f the t_f rule reaches from
    t_f_min (the shortest that meets the motor limits, to ×1.25).  Raises InfeasibleError
    when no candidate plans."""
    def run(values: Sequence[float]) -> list[dict]:
        tasks: list = [lambda t=t: _try(scenario, spec, state, t) for t in values]
        if len(tasks) == 1 and worker_count(2, jobs) > 1:
            # a lone candidate still runs in a worker: planned here, the QP solver's OpenMP pool
            # (proxsuite's libgomp) would be live in this process when the planner forks its
            # workers, and libgomp is not fork-safe (seen: a worker spinning in GOMP_parallel
            # for minutes on a stage that plans in 3 s)
            tasks.append(lambda: None)
        return [r for _, r in fork_map(tasks, worker_count(len(tasks), jobs)) if r is not None]

    ladder = [t_f_min * x for x in T_F_LADDER]
    if objective == "time":
        tried = run([t_f_min])
        ok = [c for c in tried if c["feasible"]]
        if not ok:  # past the t_f rule's cap from the shortest start: walk up the ladder
            tried += run(ladder[1:])
            ok = [c for c in tried if c["feasible"]]
        best = min(ok, key=lambda c: c["t_f_used_s"]) if ok else None
        why = f"the shortest t_f the motor limits admit (the t_f rule from goal.t_f_min = {t_f_min:g} s)"
    else:
        tried = run(ladder)
        ok = [c for c in tried if c["feasible"]]
        if ok:
            b = min(ok, key=lambda c: c["energy_J"])["t_f_used_s"]
            tried += run([t for t in (b / math.sqrt(2.0), b * math.sqrt(2.0)) if t >= t_f_min * (1 - 1e-12)])
            ok = [c for c in tried if c["feasible"]]
        best = min(ok, key=lambda c: c["energy_J"]) if ok else None
        why = ("the least Joule loss (moving and holding) over the ladder, refined by ×/÷ √2 around its best, "
               f"not below goal.t_f_min = {t_f_min:g} s")
    if best is None:
        raise InfeasibleError(f"no duration in {[c['t_f_s'] for c in tried]} s plans this stage: "
                              f"{tried[-1].get('reason', 'not converged')}", stage=spec.name)
    return {"chosen_s": best["t_f_used_s"], "candidates": sorted(tried, key=lambda c: c["t_f_s"]), "reason": why}


# --------------------------------------------------------------------------- the whole goal


def expand_goal(scenario: Scenario, progress: Progress | None = None, jobs: int | None = None) -> Scenario:
    """The scenario with its ``[goal]`` turned into stages and a start stance (and the
    ``gait`` report of what was chosen and why); a scenario without a goal unchanged.

    Two legs swing at once where the stance allows: when a representative swing held by
    two legs cannot be planned (a grasp's bound, a motor limit), the walk is composed
    again with one leg at a time (three legs hold) and the report says why."""
    goal = scenario.goal
    if goal is None:
        return scenario
    try:
        return _expand(scenario, goal, progress, jobs)
    except InfeasibleError as exc:
        if not goal.concurrent:
            raise
        (progress or (lambda msg: None))(f"two legs at once cannot be held ({exc}); one leg at a time")
        out = _expand(scenario, replace(goal, concurrent=False), progress, jobs)
        out.gait["why"].append(f"two legs swinging at once was refused, so one leg at a time: {exc}")  # type: ignore[index]
        return out


def _expand(scenario: Scenario, goal: Goal, progress: Progress | None, jobs: int | None) -> Scenario:
    say = progress or (lambda msg: None)
    try:
        fam, held, holding = choose_stance(scenario, goal)
    except KamambareError as exc:
        raise exc.within(file=scenario.source)
    if held < goal.offset_max - 1e-12 or fam is not _family():
        say(f"stance {holding['height_m']:g} m high, |offset| up to {held:.3f} m: what the "
            f"{scenario.contact.model} contact holds on this surface")
    goal = replace(goal, offset_max=held) if held < goal.offset_max else goal
    fixed = goal.t_f_support is not None and goal.t_f_swing is not None
    t_sup = goal.t_f_support or T_F_PLACEHOLDER
    t_sw = goal.t_f_swing or T_F_PLACEHOLDER
    try:
        comp = compose(scenario, goal, fam, t_sup, t_sw)
    except KamambareError as exc:
        raise exc.within(file=scenario.source)
    say(f"goal {list(goal.displacement)} m: {len(comp.strokes)} strokes, {len(comp.stages)} stages")
    choice: dict[str, dict] = {}
    if not fixed:
        base = replace(scenario, start=comp.start, stages=tuple(comp.stages))
        ctx = WalkContext.from_scenario(base)
        state = initial_state(ctx)
        states = []
        for spec in comp.stages:  # start states, to plan the representatives from
            states.append(state)
            stage = SupportStage(spec) if spec.kind == "support" else SwingStage(spec)
            state = stage.end_state(ctx, state)
        for builder, given in (("stroke", goal.t_f_support), ("grip", goal.t_f_swing), ("lift", goal.t_f_swing)):
            ks = [k for k, b in enumerate(comp.builders) if b == builder]
            if not ks:
                continue
            if given is not None:
                choice[builder] = {"chosen_s": given, "candidates": [], "reason": "given (goal.t_f_*)"}
                continue
            if builder == "stroke":  # the longest stroke stands for the others
                ks.sort(key=lambda k: -next(s["length_m"] for s in comp.strokes if s["stage"] == comp.stages[k].name))
            k = ks[0]
            _progress.stage_event(comp.stages[k].name, f"choosing t_f by {goal.objective}")
            choice[builder] = choose_t_f(base, comp.stages[k], states[k], goal.objective, goal.t_f_min, jobs)
            choice[builder]["representative"] = comp.stages[k].name
            say(f"t_f of the {builder}s: {choice[builder]['chosen_s']:.3g} s ({goal.objective}, "
                f"from {comp.stages[k].name})")
        stages = [replace(spec, t_f=choice[b]["chosen_s"]) for spec, b in zip(comp.stages, comp.builders)]
    else:
        stages = list(comp.stages)
        choice = {b: {"chosen_s": t, "candidates": [], "reason": "given (goal.t_f_support, goal.t_f_swing)"}
                  for b, t in (("stroke", t_sup), ("grip", t_sw), ("lift", t_sw))}
    gait = gait_report(scenario, goal, comp, stages, choice, fam)
    gait["stance"]["holding"] = holding
    if holding["height_m"] != THESIS_HEIGHT or held < scenario.goal.offset_max - 1e-12:  # type: ignore[union-attr]
        gait["why"].append(
            f"the {scenario.contact.model} contact does not hold the thesis's {THESIS_HEIGHT} m stances over the "
            f"whole offset range on this surface (with {100 * GRASP_MARGIN:g} % more gravity, at rest), so the "
            f"body stands {holding['height_m']:g} m high with |offset| up to {held:.3f} m: the lower the body, "
            "the shorter the weight's lever about the grippers")
    return replace(scenario, start=comp.start, stages=tuple(stages), gait=gait)


def gait_report(scenario: Scenario, goal: Goal, comp: Composition, stages: Sequence[StageSpec],
                choice: dict, fam: StanceFamily) -> dict:
    """results.json ``gait``: the goal, the surface, the stance family, and per stage what
    the generator chose (docs/results-schema.md)."""
    d = np.asarray(goal.displacement, float)
    return {
        "goal": {"displacement_m": d.tolist(), "yaw_rad": goal.yaw, "objective": goal.objective,
                 "start_m": list(goal.start), "tolerance_m": goal.tolerance},
        "surface": surface_kind(scenario.gravity),
        "stance": {"knee_q2_rad": fam.q2, "offset_min_m": goal.offset_min, "offset_max_m": goal.offset_max,
                   "cross_symmetric": goal.cross_symmetric,
                   "height_at_offset_min_m": fam.height(goal.offset_min),
                   "height_at_offset_max_m": fam.height(goal.offset_max),
                   "goal_across_1_3_m": float(d @ U24), "goal_across_2_4_m": float(d @ U13)},
        "sequence": [{"stage": s.name, "builder": b, "kind": s.kind,
                      "legs": list(s.grounded) if s.kind == "support" else [s.leg],
                      "grounded": list(s.grounded), "t_f_s": s.t_f, "concurrent": bool(s.concurrent)}
                     for s, b in zip(stages, comp.builders)],
        "strokes": comp.strokes,
        "grips": comp.grips,
        "lifts": comp.lifts,
        "t_f": choice,
        "strokes_count": len(comp.strokes),
        "cycles": math.ceil(len(comp.strokes) / 2),
        "planned_displacement_m": comp.planned_displacement.tolist(),
        "planned_yaw_rad": comp.planned_yaw,
        **({"turn": comp.turn} if comp.turn is not None else {}),
        "why": comp.why or [
            "strokes alternate between the diagonals: the 1-3 pair carries P along u24, the 2-4 pair along u13 "
            "(two grippers let the platform translate across their diagonal only); the goal splits into "
            f"{float(d @ U24):.4f} m along u24 and {float(d @ U13):.4f} m along u13",
            (f"each stroke is as long as the stance's room allows (|offset| {goal.offset_min:g} to "
             f"{goal.offset_max:g} m at rest, from one side of the symmetric stance to the other: the translation "
             "branch is smooth through it, only the point itself is singular): fewest strokes, so the fewest "
             "swings, is both the least time and the least holding loss" if goal.cross_symmetric else
             f"each stroke is as long as the stance's room allows (offsets {goal.offset_min:g} to "
             f"{goal.offset_max:g} m, never through the singular symmetric stance: goal.cross_symmetric = false): "
             "fewest strokes, so the fewest swings, is both the least time and the least holding loss"),
            "a landing pair takes the stance of the same height on the side that leaves the next stroke "
            "the most room; lifted legs clear the surface by the hover height plus the next stroke's drop",
            ("the two legs of a pair swing at once, held by the other pair (the thesis's 260 s cycle): half "
             "the swing time, and the holding legs' loss over half the time" if goal.concurrent else
             "swings one leg at a time (goal.concurrent = false): the other three legs hold"),
        ],
    }


def format_gait(gait: dict) -> str:
    """The generator's choices as a printed table (stages, strokes, grips, durations)."""
    g = gait["goal"]
    lines = [f"gait generated for a goal of {g['displacement_m']} m, yaw {g['yaw_rad']:g} rad ({g['objective']}) on a "
             f"{gait['surface']['kind']}: {gait['strokes_count']} strokes, {gait['cycles']} cycles, "
             f"{len(gait['sequence'])} stages"]
    lines.append(f"{'stage':22s} {'builder':7s} {'legs':6s} {'t_f[s]':>7s}  what")
    strokes = {s["stage"]: s for s in gait["strokes"]}
    grips = {s["stage"]: s for s in gait["grips"]}
    lifts = {s["stage"]: s for s in gait["lifts"]}
    for row in gait["sequence"]:
        name = row["stage"]
        if name in strokes and "turn_rad" in strokes[name]:
            s = strokes[name]
            what = (f"yaw {s['yaw_from_rad']:+.4f} -> {s['yaw_to_rad']:+.4f} rad (about its grips "
                    f"{s['relative_yaw_from_rad']:+.3f} -> {s['relative_yaw_to_rad']:+.3f}), P moves {s['length_m']:.4f} m")
        elif name in strokes:
            s = strokes[name]
            what = (f"P {s['length_m']:.4f} m along [{s['direction'][0]:+.3f}, {s['direction'][1]:+.3f}], "
                    f"offset {s['offset_from_m']:+.3f} -> {s['offset_to_m']:+.3f} m")
        elif name in grips:
            pt = grips[name]["point"]
            what = f"grip at [{pt[0]:.4f}, {pt[1]:.4f}, {pt[2]:.1f}] m"
        else:
            what = f"lift {lifts[name]['height_m']:.3f} m above the surface"
        lines.append(f"{name:22s} {row['builder']:7s} {','.join(map(str, row['legs'])):6s} "
                     f"{row['t_f_s']:7.3g}  {what}" + ("  (at once with the previous)" if row.get("concurrent") else ""))
    for b, c in gait["t_f"].items():
        cands = ", ".join(f"{x['t_f_s']:.3g} s: " + (f"{x['energy_J']:.3f} J" if x.get("feasible") else "no")
                          for x in c["candidates"])
        lines.append(f"t_f of the {b}s {c['chosen_s']:.3g} s: {c['reason']}" + (f" [{cands}]" if cands else ""))
    return "\n".join(lines)
