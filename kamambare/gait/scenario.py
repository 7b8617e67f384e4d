"""The scenario file: a TOML description of one gait cycle, strictly validated.

A scenario says which robot (URDF, gear ratio, motor overrides), which gravity,
the optimiser's settings, the motor limits, the start stance (platform pose and
the four grip points in the world frame) and the list of stages.  Units are SI
(m, s, rad, A, V); angles are joint side.  The format (``schema =
"kamambare.scenario/1"``) is documented in ``docs/cli.md``.

Every problem raises :class:`kamambare.errors.ScenarioError` naming the file,
the key path (``stages[2].t_f``; stage indices count from 0 as in the file's
order) and what is wrong: unknown keys, wrong types (a bool is not a number, a
float is not an integer), wrong lengths, non-finite numbers, non-positive times,
N < 2, legs outside 1..4, joint windows with lo >= hi or naming a joint that
does not move in the stage.  Nothing is clamped or silently repaired; the only
normalisation is the surface normal, which must have unit length to 1e-3 and is
then rescaled to exactly 1.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from importlib.resources import files
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ..errors import InputError, ScenarioError
from ..mechanics.clearance import RAMP_SHAPES
from ..mechanics.contact import CONTACT_MODELS, THESIS_READINGS, ContactSpec
from ..mechanics.drive import DriveParams
from ..optimise.time_grid import (
    UNIFORM,
    AdaptiveGrid,
    TimeGrid,
    check_stage_grid,
    parse_grid,
)
from ..robot.params import LEGS, Gearbox, MotorParams, RobotParams, joint_name

SCHEMA = "kamambare.scenario/1"
METHODS = ("auto", "fixed-point", "coupled")
FORMULATIONS = ("banded", "dense")
SECOND_ORDER = ("escape", "check", "off")  # [optimizer] second_order
MOTOR_KEYS = ("R_a", "K_m", "K_b", "J_m", "B_m", "V_max")

Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]


# --------------------------------------------------------------------------- data


@dataclass(frozen=True)
class RobotSection:
    """``[robot]``: ``urdf`` is None for the packaged URDF; ``gear_ratio`` n of n:1 (r = 1/n)."""

    urdf: Path | None = None
    gear_ratio: float = 719.0


@dataclass(frozen=True)
class MotorOverrides:
    """``[motor]``: optional overrides of :class:`kamambare.robot.params.MotorParams` (motor side, SI)."""

    R_a: float | None = None  # [Ω]
    K_m: float | None = None  # [N m/A]
    K_b: float | None = None  # [V s/rad]
    J_m: float | None = None  # [kg m²]
    B_m: float | None = None  # [N m s/rad]
    V_max: float | None = None  # [V]

    def apply(self, base: MotorParams | None = None) -> MotorParams:
        """``base`` (default: the RS-540 of params.py) with the given values replaced."""
        base = MotorParams() if base is None else base
        changes = {k: getattr(self, k) for k in MOTOR_KEYS if getattr(self, k) is not None}
        return replace(base, **changes)


@dataclass(frozen=True)
class OptimizerSettings:
    """``[optimizer]``: N intervals, stop tolerance ξ [N m] (5.40), iteration cap, method,
    the t_f growth factor on limit violations and the largest t_f / requested t_f."""

    N: int = 100
    xi: float = 1e-7
    max_iterations: int = 60
    method: Literal["auto", "fixed-point", "coupled"] = "auto"
    t_f_growth: float = 1.25
    t_f_max_factor: float = 4.0
    #: intervals of a swing stage when set (None: N): the swings' loss converges more slowly in the
    #: grid than the support stages' (docs/drive-and-grid.md, *The grid*) and costs a tenth as much per interval
    N_swing: int | None = None
    grid_check: bool = False  # plan every stage again at 2N (kamambare.gait.grid)
    grid_tolerance: float = 0.01  # largest relative change of a stage's Joule loss from N to 2N
    #: the second plan of the grid check (kamambare.gait.grid): "double" (2N) or "half" (N/2)
    grid_reference: Literal["double", "half"] = "double"
    #: internal, not a TOML key: every stage's N times this (the grid check's second plan)
    N_scale: float = 1.0
    #: the stage problems' form (kamambare.optimise.method.solve_stage): "banded" (states as
    #: variables, linear in N) or "dense" (condensed in the controls, the thesis's form)
    formulation: Literal["banded", "dense"] = "banded"
    #: every stage's time grid unless its ``[[stages]] grid`` says otherwise
    #: (:mod:`kamambare.optimise.time_grid`): "uniform", [[time fraction, interval share], ...] or
    #: "adaptive" (derived per stage by the planner: :func:`kamambare.gait.grid.adaptive_grid`)
    grid: TimeGrid | AdaptiveGrid = UNIFORM
    #: a support stage's KKT point tested to second order (kamambare.optimise.second_order):
    #: "escape" (a saddle left along its negative curvature for the lower local minimum), "check"
    #: (tested and reported only) or "off"; under a drive model the test is not available (README)
    second_order: Literal["escape", "check", "off"] = "escape"


@dataclass(frozen=True)
class Limits:
    """``[limits]``: |i_a| ≤ I_max [A] per motor (support / swing stages), |V_a| ≤ V_max [V],
    Σ|i_a| ≤ total_current_stage_A per stage and ≤ total_current_swing_leg_A per swinging leg."""

    I_max_support_A: float = 3.5
    I_max_swing_A: float = 2.8
    V_max_V: float = 12.0
    total_current_stage_A: float = 14.0
    total_current_swing_leg_A: float = 7.0


@dataclass(frozen=True)
class ClearanceSpec:
    """``[clearance]``: what the optimiser keeps a swinging gripper clear of (kamambare/mechanics/clearance.py).

    height_m [m]: the gripper point A's least height above the surface during a swing, a
    constraint at every sample (the thesis gives none: 0.02 m stands for the surface's roughness
    and the jaws' lower edge, which is at A; a swing that never leaves the surface is no swing).
    ramp_fraction: h_min is reached ramp_fraction·t_f after leaving a grip and kept until as long
    before the next grip (a ramp in time, so that the constraint converges with the grid).  0.25:
    inactive on the default cycle (its swings fold the leg far above h_min); on the ceiling
    example's 3 s swings the ramp binds and, under the linear ramp, 0.1 doubled their cost (a grip
    pair 4.43 J against 2.84 J at 0.25, moving and holding; measured before ``ramp``).
    ramp: the ramp's shape in the time τ from the grip (:func:`kamambare.mechanics.clearance.required_height`):
    ``"quadratic"`` h_min (τ/t_r)², the default, or ``"linear"`` h_min τ/t_r.  Reason: a swing leaves
    and reaches its grips at rest, so near a grip the gripper's height is ≈ a τ²/2 for a bounded
    normal acceleration a; the quadratic ramp asks a ≥ 2 h_min / t_r² whatever the grid, the linear
    one asks ≈ 2 h_min N / (ramp_fraction t_f²) at the sample next to the grip — unbounded in N, so
    its continuous-time problem has no solution at all (h ≥ h_min τ/t_r with h(0) = ḣ(0) = 0 needs an
    infinite acceleration), its row's multiplier grows ∝ N² and its energies do not converge with
    the grid (docs/drive-and-grid.md, *The clearance ramp*).
    self_collision: check the planned motion of every stage for links that meet (Coal, the
    URDF's collision geometry; kamambare/mechanics/self_collision.py).
    closure_margin_rad [rad]: the one window margin that remains.  A support stage's independent
    joints keep within their start–target range ± this (within the URDF's range; every other
    window is the URDF's).  Reason: the closure of the two gripping legs is lost where link 3
    turns horizontal (≈0.165 m across the diagonal) and nothing in the SQP keeps an iterate
    inside the closure's domain.  Measured on stage I (N = 100, grasp): 0.02 rad 27.06 J,
    0.05 rad 26.92 J (−0.5 %, the banded SQP no longer converges, the dense one does),
    0.1 rad: neither converges; with the URDF's range the first trial point leaves the closure's
    domain.
    """

    height_m: float = 0.02
    ramp_fraction: float = 0.25
    ramp: Literal["quadratic", "linear"] = "quadratic"
    self_collision: bool = True
    closure_margin_rad: float = 0.02


@dataclass(frozen=True)
class Start:
    """``[start]``: platform centre P [m] and yaw [rad] in the world, the grip points A_l [m]
    of legs 1..4 in the world (``grips[l-1]``), and the unit surface normal."""

    platform_position: Vec3
    platform_yaw: float
    grips: tuple[Vec3, Vec3, Vec3, Vec3]
    surface_normal: Vec3 = (0.0, 0.0, 1.0)
    #: gripper rolls q4 [rad] of legs 1..4 at the start (None: 0, as placed); set by the gait
    #: generator, whose turning stances grip with the roll their stance has (the grasp's
    #: bending axes turn with q4), not a [start] key
    rolls: tuple[float, float, float, float] | None = None

    def grip(self, leg: int) -> np.ndarray:
        """World grip point of ``leg`` (1..4) [m]."""
        return np.array(self.grips[leg - 1], dtype=float)


@dataclass(frozen=True)
class Stage:
    """One ``[[stages]]`` entry.

    support: ``grounded`` (two legs) carry the platform to ``platform_target`` (world x, y of P
    at t_f [m]; height and tilt follow from the closure).
    swing: ``leg`` moves its gripper to ``grip_target`` (world, [m]) lifting ``lift_height`` [m]
    along the surface normal; ``grounded`` (default: the other diagonal pair) hold the platform.
    ``joint_windows`` maps a joint name to its joint-side [lo, hi] [rad] for this stage.
    ``N``: this stage's number of intervals (None: ``[optimizer] N_swing`` for a swing when set,
    else ``[optimizer] N``), for a stage whose loss converges more slowly in the grid.
    """

    name: str
    kind: Literal["support", "swing"]
    t_f: float
    grounded: tuple[int, ...]
    leg: int | None = None
    platform_target: Vec2 | None = None
    grip_target: Vec3 | None = None
    lift_height: float = 0.0
    joint_windows: dict[str, tuple[float, float]] = field(default_factory=dict)
    #: swing only: the gripper's roll q4 [rad] at the target (None: q4 stays locked as it
    #: was).  A grip's roll about the normal is welded, so a leg that lands with the roll it
    #: left with carries the last stroke's turn of q4 into the next (a walk of many strokes
    #: drifts past q4's range); the gait generator lands each leg with its stance's roll.
    gripper_roll: float | None = None
    #: swing only: this swing runs at the same time as the previous stage (a swing of another
    #: leg): the two are planned as one stage of the same t_f (:mod:`kamambare.gait.pair_swing`),
    #: held by the legs that grip and do not swing.
    concurrent: bool = False
    N: int | None = None
    #: this stage's ``[drive] switch_nodes`` (None: the scenario's): the Gauss nodes of an interval the
    #: drive model's gearbox factor is averaged over (kamambare.mechanics.drive.DriveParams)
    switch_nodes: int | None = None
    #: this stage's time grid (None: ``[optimizer] grid``): graded pieces [[time fraction, interval
    #: share], ...] (:mod:`kamambare.optimise.time_grid`), for a stage whose optimum dashes
    grid: TimeGrid | AdaptiveGrid | None = None

    @property
    def moving_legs(self) -> tuple[int, ...]:
        """The legs whose joints move: the grounded legs of a support stage, the swing leg."""
        return self.grounded if self.kind == "support" else (self.leg,)  # type: ignore[return-value]


OBJECTIVES = ("energy", "time")


@dataclass(frozen=True)
class Goal:
    """``[goal]``: where the platform is to go, instead of a list of stages.

    Surface frame (the plan's world frame): z along the surface normal, out of the
    surface; the surface is z = 0; x, y in it.  Gravity (``[gravity] vector``) is
    given in this frame, so it says which surface this is: [0, 0, −9.81] a floor,
    [0, −9.81, 0] a wall with +y up, [0, 0, +9.81] a ceiling.

    ``displacement`` (dx, dy) [m] of the platform centre P in the surface plane;
    ``yaw`` [rad] about the normal; ``objective`` "energy" (least Joule loss, moving and
    holding) or "time" (shortest walk); ``start`` (x, y) [m] of P at the start;
    ``tolerance`` [m] on the reached displacement; ``offset_min``/``offset_max`` [m]
    the range of P's offset across a gripping diagonal that strokes may use (the
    closure ends at ≈0.165 m; the symmetric stance, offset 0, is a constraint
    singularity, which strokes pass through unless ``cross_symmetric`` = false);
    ``hover`` [m] above the surface for legs in the air;
    ``lift_height`` [m] a via-point of every swing that high above its chord (0, the default:
    none; the ``[clearance]`` constraint keeps the gripper off the surface); ``t_f_support`` /
    ``t_f_swing`` [s] fix the stages' durations (default: chosen by the objective, not
    below ``t_f_min`` [s]).
    """

    displacement: Vec2
    yaw: float = 0.0
    objective: Literal["energy", "time"] = "energy"
    start: Vec2 = (0.0, 0.0)
    tolerance: float = 0.01
    offset_min: float = 0.02
    offset_max: float = 0.15
    hover: float = 0.05
    lift_height: float = 0.0
    t_f_support: float | None = None
    t_f_swing: float | None = None
    #: [s] the shortest stage the generator tries: below ≈3 s the stage certificate's
    #: spectral radius (ARPACK) takes seconds per stage (measured on a swing: 0.4 s at 3 s,
    #: 3.4 s at 2 s, 17 s at 1.41 s) for ≈0.7 J less per swing.
    t_f_min: float = 3.0
    #: swing the two legs of a pair at once (the thesis's 260 s cycle), held by the other pair
    concurrent: bool = True
    #: strokes may run through the symmetric stance (offset 0), from −offset_max to +offset_max
    #: (kamambare/gait/generator.py, _stroke_end); false keeps each stroke on one side
    cross_symmetric: bool = True


def _read_goal(top: "_Table") -> Goal:
    """``[goal]`` (see :class:`Goal`)."""
    t = top.table("goal")
    objective = t.string("objective", "energy")
    if objective not in OBJECTIVES:
        t.fail(f"must be one of {list(OBJECTIVES)}, got {objective!r}", t.key("objective"))
    d = Goal(displacement=(0.0, 0.0))
    goal = Goal(
        displacement=t.vector("displacement", 2),  # type: ignore[arg-type]
        yaw=t.number("yaw", 0.0),  # type: ignore[arg-type]
        objective=objective,  # type: ignore[arg-type]
        start=t.vector("start", 2, d.start),  # type: ignore[arg-type]
        tolerance=t.number("tolerance", d.tolerance, positive=True),  # type: ignore[arg-type]
        offset_min=t.number("offset_min", d.offset_min, positive=True),  # type: ignore[arg-type]
        offset_max=t.number("offset_max", d.offset_max, positive=True),  # type: ignore[arg-type]
        hover=t.number("hover", d.hover, positive=True),  # type: ignore[arg-type]
        lift_height=t.number("lift_height", d.lift_height, nonneg=True),  # type: ignore[arg-type]
        t_f_support=t.number("t_f_support", None, positive=True),
        t_f_swing=t.number("t_f_swing", None, positive=True),
        t_f_min=t.number("t_f_min", d.t_f_min, positive=True),  # type: ignore[arg-type]
        concurrent=t.flag("concurrent", d.concurrent),  # type: ignore[arg-type]
        cross_symmetric=t.flag("cross_symmetric", d.cross_symmetric),  # type: ignore[arg-type]
    )
    if not goal.offset_min < goal.offset_max:
        t.fail(f"needs offset_min < offset_max, got {goal.offset_min} and {goal.offset_max} m", t.key("offset_max"))
    t.finish()
    return goal


def _goal_scenario(top: "_Table", goal: Goal, **sections: Any) -> "Scenario":
    """The rest of a ``[goal]`` scenario: no ``[start]`` (the generator designs the start
    stance; ``goal.start`` places it) and no ``[[stages]]`` (the generator composes them).
    The start here is a placeholder until :func:`kamambare.gait.generator.expand_goal`."""
    for key, why in (("stages", "the gait generator composes the stages from [goal]"),
                     ("start", "the gait generator designs the start stance (place it with goal.start)")):
        if top.has(key):
            top.fail(f"give either [goal] or [[stages]]/[start], not both: {why}", key)
    nt = top.table("notes")
    dev = nt.raw("deviations", False)
    if dev is not None and (not isinstance(dev, list) or not all(isinstance(x, str) for x in dev)):
        nt.fail("must be an array of strings", nt.key("deviations"))
    nt.finish()
    contact = _read_contact(top.table("contact"))
    drive = _read_drive(top.table("drive")) if top.has("drive") else _NO_DRIVE_SECTION
    top.finish()
    x, y = goal.start
    placeholder = Start(platform_position=(x, y, 0.0), platform_yaw=0.0, grips=((0.0, 0.0, 0.0),) * 4)  # type: ignore[arg-type]
    return Scenario(start=placeholder, stages=(), deviations=tuple(dev or ()), goal=goal, contact=contact,
                    drive=drive, **sections)


@dataclass(frozen=True)
class Scenario:
    """A whole, validated scenario.  ``source`` is the file it came from (for messages)."""

    description: str
    robot: RobotSection
    motor: MotorOverrides
    gravity: Vec3
    optimizer: OptimizerSettings
    limits: Limits
    start: Start
    stages: tuple[Stage, ...]
    deviations: tuple[str, ...] = ()
    source: str = "<string>"
    drive: DriveParams = field(default_factory=DriveParams)  # [drive]; see kamambare.mechanics.drive
    contact: ContactSpec = ContactSpec()
    clearance: ClearanceSpec = ClearanceSpec()
    #: ``[goal]`` (instead of ``[[stages]]``): the gait generator composes the stages
    #: (:func:`kamambare.gait.generator.expand_goal`); None for a scenario of given stages.
    goal: "Goal | None" = None
    #: what the generator chose and why (results.json ``gait``); None when not generated.
    gait: dict | None = None

    def motor_params(self) -> MotorParams:
        """The RS-540 parameters with this scenario's overrides."""
        return self.motor.apply()

    def robot_params(self) -> RobotParams:
        """Robot parameters with this scenario's motor and gear ratio."""
        return replace(RobotParams(), motor=self.motor_params(), gearbox=Gearbox(self.robot.gear_ratio))

    @property
    def r(self) -> float:
        """Joint/motor factor r = 1/gear_ratio (θ = r θ_m)."""
        return 1.0 / self.robot.gear_ratio


# --------------------------------------------------------------------------- reading


class _Table:
    """A TOML table being read: typed getters by key, every key accounted for."""

    def __init__(self, data: Any, path: str, source: str) -> None:
        self.source = source
        self.path = path
        if not isinstance(data, dict):
            self.fail(f"must be a table, got {_tname(data)}", path)
        self.data: dict[str, Any] = data
        self.used: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def fail(self, problem: str, key: str | None = None) -> None:
        raise ScenarioError(problem, file=self.source, key=key if key is not None else self.path)

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, required: bool) -> Any:
        if name not in self.data:
            if required:
                self.fail("missing required key", self.key(name))
            return None
        self.used.add(name)
        return self.data[name]

    def table(self, name: str, required: bool = False) -> "_Table":
        val = self.raw(name, required)
        return _Table({} if val is None else val, self.key(name), self.source)

    def string(self, name: str, default: str | None = None) -> str:
        val = self.raw(name, default is None)
        if val is None:
            return default  # type: ignore[return-value]
        if not isinstance(val, str):
            self.fail(f"must be a string, got {_tname(val)}", self.key(name))
        return val

    def number(self, name: str, default: float | None = None, *, positive: bool = False,
               nonneg: bool = False, required: bool = False) -> float | None:
        val = self.raw(name, required)
        if val is None:
            return default
        return _number(val, self.key(name), self.source, positive=positive, nonneg=nonneg)

    def flag(self, name: str, default: bool | None = None) -> bool | None:
        """A true/false key (``default`` when absent)."""
        val = self.raw(name, False)
        if val is None:
            return default
        if not isinstance(val, bool):
            self.fail(f"must be true or false, got {_tname(val)}", self.key(name))
        return val

    def integer(self, name: str, default: int | None = None, *, minimum: int | None = None) -> int:
        val = self.raw(name, default is None)
        if val is None:
            return default  # type: ignore[return-value]
        if isinstance(val, bool) or not isinstance(val, int):
            self.fail(f"must be an integer, got {_tname(val)} {val!r}", self.key(name))
        if minimum is not None and val < minimum:
            self.fail(f"must be >= {minimum}, got {val}", self.key(name))
        return val

    def vector(self, name: str, length: int, default: tuple | None = None) -> tuple[float, ...]:
        val = self.raw(name, default is None)
        if val is None:
            return default  # type: ignore[return-value]
        return _vector(val, length, self.key(name), self.source)

    def finish(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            self.fail(
                f"unknown key {unknown[0]!r}" + (f" (and {unknown[1:]})" if unknown[1:] else ""),
                self.key(unknown[0]),
            )


def _tname(val: Any) -> str:
    return {bool: "a boolean", int: "an integer", float: "a float", str: "a string",
            list: "an array", dict: "a table"}.get(type(val), type(val).__name__)


def _number(val: Any, key: str, source: str, *, positive: bool = False, nonneg: bool = False) -> float:
    if isinstance(val, bool) or not isinstance(val, (int, float)):
        raise ScenarioError(f"must be a number, got {_tname(val)} {val!r}", file=source, key=key)
    x = float(val)
    if not math.isfinite(x):
        raise ScenarioError(f"must be finite, got {x}", file=source, key=key)
    if positive and not x > 0.0:
        raise ScenarioError(f"must be > 0, got {x}", file=source, key=key)
    if nonneg and x < 0.0:
        raise ScenarioError(f"must be >= 0, got {x}", file=source, key=key)
    return x


def _vector(val: Any, length: int, key: str, source: str) -> tuple[float, ...]:
    if not isinstance(val, list):
        raise ScenarioError(f"must be an array of {length} numbers, got {_tname(val)}", file=source, key=key)
    if len(val) != length:
        raise ScenarioError(f"must have {length} numbers, got {len(val)}", file=source, key=key)
    return tuple(_number(x, f"{key}[{i}]", source) for i, x in enumerate(val))


def _legs(val: Any, key: str, source: str) -> tuple[int, ...]:
    if not isinstance(val, list) or not val:
        raise ScenarioError("must be a non-empty array of leg numbers 1..4", file=source, key=key)
    out = []
    for i, x in enumerate(val):
        if isinstance(x, bool) or not isinstance(x, int):
            raise ScenarioError(f"must be an integer leg number, got {_tname(x)} {x!r}", file=source,
                                key=f"{key}[{i}]")
        if x not in LEGS:
            raise ScenarioError(f"leg must be one of {list(LEGS)}, got {x}", file=source, key=f"{key}[{i}]")
        if x in out:
            raise ScenarioError(f"leg {x} is listed twice", file=source, key=f"{key}[{i}]")
        out.append(x)
    return tuple(out)


def _diagonal_partner(leg: int) -> int:
    return (leg + 1) % 4 + 1  # 1↔3, 2↔4


def _read_stage(t: _Table, index: int) -> Stage:
    name = t.string("name")
    if not name.strip():
        t.fail("must not be empty", t.key("name"))
    kind = t.string("kind")
    if kind not in ("support", "swing"):
        t.fail(f"must be \"support\" or \"swing\", got {kind!r}", t.key("kind"))
    t_f = t.number("t_f", required=True, positive=True)
    n_stage = t.integer("N", minimum=2) if t.has("N") else None
    nodes = t.integer("switch_nodes", minimum=1) if t.has("switch_nodes") else None
    grid = _read_grid(t, name) if t.has("grid") else None
    if nodes is not None and nodes > 16:
        t.fail(f"switch_nodes must be 1..16, got {nodes}", t.key("switch_nodes"))
    leg = None
    roll = None
    concurrent = False
    platform_target = grip_target = None
    lift = 0.0
    if kind == "support":
        grounded = _legs(t.raw("grounded", True), t.key("grounded"), t.source)
        if len(grounded) != 2:
            t.fail(
                f"a support stage carries the platform on exactly 2 legs, got {len(grounded)} "
                "(three level grips leave the platform a single degree of freedom, no target in x, y)",
                t.key("grounded"))
        platform_target = t.vector("platform_target", 2)
        for bad in ("leg", "grip_target", "lift_height", "gripper_roll", "concurrent"):
            if t.has(bad):
                t.fail("not a key of a support stage (only of a swing stage)", t.key(bad))
    else:
        leg = t.integer("leg")
        if leg not in LEGS:
            t.fail(f"leg must be one of {list(LEGS)}, got {leg}", t.key("leg"))
        if t.has("grounded"):
            grounded = _legs(t.raw("grounded", True), t.key("grounded"), t.source)
        else:
            grounded = tuple(sorted(set(LEGS) - {leg, _diagonal_partner(leg)}))
        if leg in grounded:
            t.fail(f"the swinging leg {leg} cannot also be grounded", t.key("grounded"))
        if len(grounded) < 2:
            t.fail(f"at least 2 legs must grip while leg {leg} swings, got {len(grounded)}",
                   t.key("grounded"))
        grip_target = t.vector("grip_target", 3)
        lift = t.number("lift_height", 0.0, nonneg=True)  # a via-point only when asked for
        roll = t.number("gripper_roll", None)
        concurrent = t.flag("concurrent", False)
        if t.has("platform_target"):
            t.fail("not a key of a swing stage (only of a support stage)", t.key("platform_target"))
    moving = grounded if kind == "support" else (leg,)
    windows: dict[str, tuple[float, float]] = {}
    wt = t.table("joint_windows")
    valid = {joint_name(lg, i) for lg in LEGS for i in range(1, 5)}
    for jname in list(wt.data):
        key = wt.key(jname)
        if jname not in valid:
            wt.fail(f"unknown joint {jname!r} (joints are leg1_q1 .. leg4_q4)", key)
        jleg = int(jname[3])
        if jleg not in moving:
            wt.fail(f"leg {jleg} does not move in stage {name!r} (moving legs: {list(moving)})", key)
        lo, hi = wt.vector(jname, 2)
        if not lo < hi:
            wt.fail(f"window [lo, hi] needs lo < hi, got [{lo}, {hi}] rad", key)
        windows[jname] = (lo, hi)
    wt.finish()
    t.finish()
    return Stage(name=name, kind=kind, t_f=t_f, grounded=grounded, leg=leg,  # type: ignore[arg-type]
                 platform_target=platform_target, grip_target=grip_target,  # type: ignore[arg-type]
                 lift_height=lift, joint_windows=windows, gripper_roll=roll,
                 concurrent=bool(concurrent), N=n_stage, switch_nodes=nodes, grid=grid)


def _read_grid(t: "_Table", stage: str | None = None) -> TimeGrid | AdaptiveGrid:
    """``grid``: "uniform", "adaptive" or [[time fraction, interval share], ...] (kamambare.optimise.time_grid);
    a bad value names the key and, in ``[[stages]]``, the stage."""
    try:
        return parse_grid(t.raw("grid", True), key="grid")
    except InputError as exc:
        t.fail(exc.message + ("" if stage is None else f" (stage {stage!r})"), t.key("grid"))
        raise


def _N_source(spec: Stage, opt: OptimizerSettings) -> str:
    """Which key sets the stage's N: "N" (its own), "N_swing" (a swing's, when set) or "optimizer.N"."""
    if spec.N is not None:
        return "N"
    return "N_swing" if (spec.kind == "swing" and opt.N_swing is not None) else "optimizer.N"


def stage_N(spec: Stage, opt: OptimizerSettings) -> int:
    """The stage's number of intervals: its own ``N`` when set, else ``[optimizer] N_swing`` for a
    swing when set, else ``N``; times ``opt.N_scale`` (the grid check's second plan; 1 as parsed).
    The planner's and the parse-time grid check's one definition (:mod:`kamambare.gait.stage`
    imports it)."""
    base = {"N": spec.N, "N_swing": opt.N_swing, "optimizer.N": opt.N}[_N_source(spec, opt)]
    return max(2, int(round(base * opt.N_scale)))


def stage_grid(spec: Stage, opt: OptimizerSettings) -> TimeGrid | AdaptiveGrid:
    """The stage's time grid: its own ``grid`` when set, else ``[optimizer] grid`` (uniform by default)."""
    g = getattr(spec, "grid", None)
    return g if g is not None else getattr(opt, "grid", UNIFORM)


def _check_stage_grid(stage: Stage, opt: OptimizerSettings, source: str, i: int) -> None:
    """Before anything is planned: the stage's grid fits its N and the grid check's
    (:func:`kamambare.optimise.time_grid.check_stage_grid`), as a ScenarioError naming the key."""
    key = f"stages[{i}].grid" if stage.grid is not None else "optimizer.grid"
    n_key = {"N": f"stages[{i}].N", "N_swing": "optimizer.N_swing", "optimizer.N": "optimizer.N"}[_N_source(stage, opt)]
    try:
        check_stage_grid(stage_grid(stage, opt), stage_N(stage, opt),
                         opt.grid_reference if opt.grid_check else None, stage=stage.name, N_key=n_key)
    except InputError as exc:
        got = n_key if exc.context.get("key") == n_key else key  # (the N's rule names the N's key)
        raise ScenarioError(exc.message, file=source, key=got) from None


def parse_scenario(text: str, source: str = "<string>") -> Scenario:
    """Parse and validate scenario TOML ``text``; ``source`` names it in error messages."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"malformed TOML: {exc}", file=source) from None
    top = _Table(data, "", source)
    schema = top.string("schema")
    if schema != SCHEMA:
        top.fail(f"must be {SCHEMA!r}, got {schema!r}", "schema")
    description = top.string("description", "")

    rt = top.table("robot")
    urdf_s = rt.string("urdf", "")
    urdf: Path | None = None
    if urdf_s:
        urdf = Path(urdf_s)
        if not urdf.is_absolute() and source not in ("<string>", "<default>"):
            urdf = Path(source).resolve().parent / urdf
        if not urdf.exists():
            rt.fail(f"URDF file not found: {urdf}", rt.key("urdf"))
        if urdf.is_dir():
            rt.fail(f"{urdf_s}: is a directory, not a URDF file", rt.key("urdf"))
    robot = RobotSection(urdf=urdf, gear_ratio=rt.number("gear_ratio", 719.0, positive=True))
    rt.finish()

    mt = top.table("motor")
    motor = MotorOverrides(**{k: mt.number(k, None, positive=(k != "B_m"), nonneg=(k == "B_m"))
                              for k in MOTOR_KEYS})
    mt.finish()

    gt = top.table("gravity")
    gravity = gt.vector("vector", 3, (0.0, 0.0, -9.81))
    gt.finish()

    ot = top.table("optimizer")
    method = ot.string("method", "auto")
    if method not in METHODS:
        ot.fail(f"must be one of {list(METHODS)}, got {method!r}", ot.key("method"))
    formulation = ot.string("formulation", "banded")
    if formulation not in FORMULATIONS:
        ot.fail(f"must be one of {list(FORMULATIONS)}, got {formulation!r}", ot.key("formulation"))
    second_order = ot.string("second_order", "escape")
    if second_order not in SECOND_ORDER:
        ot.fail(f"must be one of {list(SECOND_ORDER)}, got {second_order!r}", ot.key("second_order"))
    optimizer = OptimizerSettings(
        N=ot.integer("N", 100, minimum=2),
        N_swing=ot.integer("N_swing", minimum=2) if ot.has("N_swing") else None,
        xi=ot.number("xi", 1e-7, positive=True),
        max_iterations=ot.integer("max_iterations", 60, minimum=1),
        method=method,  # type: ignore[arg-type]
        t_f_growth=ot.number("t_f_growth", 1.25, positive=True),
        t_f_max_factor=ot.number("t_f_max_factor", 4.0, positive=True),
        grid_check=ot.flag("grid_check", False),  # type: ignore[arg-type]
        grid_tolerance=ot.number("grid_tolerance", 0.01, positive=True),
        grid_reference=ot.string("grid_reference", "double"),  # type: ignore[arg-type]
        formulation=formulation,  # type: ignore[arg-type]
        grid=_read_grid(ot) if ot.has("grid") else UNIFORM,
        second_order=second_order,  # type: ignore[arg-type]
    )
    if optimizer.grid_reference not in ("double", "half"):
        ot.fail(f"must be \"double\" or \"half\", got {optimizer.grid_reference!r}", ot.key("grid_reference"))
    for key in ("N", "N_swing"):
        val = getattr(optimizer, key)
        if optimizer.grid_check and optimizer.grid_reference == "half" and val is not None and (val % 2 or val < 4):
            ot.fail(f"grid_reference = \"half\" needs an even {key} >= 4, got {val}", ot.key(key))
    if not optimizer.t_f_growth > 1.0:
        ot.fail(f"must be > 1 (t_f grows by this factor), got {optimizer.t_f_growth}", ot.key("t_f_growth"))
    if optimizer.t_f_max_factor < 1.0:
        ot.fail(f"must be >= 1, got {optimizer.t_f_max_factor}", ot.key("t_f_max_factor"))
    ot.finish()

    lt = top.table("limits")
    d = Limits()
    limits = Limits(**{k: lt.number(k, getattr(d, k), positive=True) for k in Limits.__dataclass_fields__})
    lt.finish()

    ct = top.table("clearance")
    dc = ClearanceSpec()
    clearance = ClearanceSpec(height_m=ct.number("height_m", dc.height_m, nonneg=True),  # type: ignore[arg-type]
                              ramp_fraction=ct.number("ramp_fraction", dc.ramp_fraction, positive=True),  # type: ignore[arg-type]
                              ramp=ct.string("ramp", dc.ramp),  # type: ignore[arg-type]
                              self_collision=ct.flag("self_collision", dc.self_collision),  # type: ignore[arg-type]
                              closure_margin_rad=ct.number("closure_margin_rad", dc.closure_margin_rad,  # type: ignore[arg-type]
                                                           nonneg=True))
    if clearance.ramp not in RAMP_SHAPES:
        ct.fail(f"must be one of {list(RAMP_SHAPES)}, got {clearance.ramp!r}", ct.key("ramp"))
    if not clearance.ramp_fraction <= 0.5:
        ct.fail(f"must be in (0, 0.5] (a ramp at each end of the swing), got {clearance.ramp_fraction}",
                ct.key("ramp_fraction"))
    ct.finish()

    if top.has("goal"):  # a goal instead of stages: the generator composes them
        if isinstance(optimizer.grid, AdaptiveGrid):  # the generator plans trial stages on their grid directly
            raise ScenarioError("grid = \"adaptive\" is derived by the cycle planner for given [[stages]]; the gait "
                                "generator ([goal]) plans its trial stages directly: give \"uniform\" or graded pieces",
                                file=source, key="optimizer.grid")
        return _goal_scenario(top, _read_goal(top), description=description, robot=robot, motor=motor,
                              gravity=gravity, optimizer=optimizer, limits=limits, source=source,
                              clearance=clearance)
    st = top.table("start", required=True)
    pos = st.vector("platform_position", 3)
    yaw = st.number("platform_yaw", 0.0)
    normal = st.vector("surface_normal", 3, (0.0, 0.0, 1.0))
    nn = math.sqrt(sum(x * x for x in normal))
    if abs(nn - 1.0) > 1e-3:
        st.fail(f"must be a unit vector, |n| = {nn:.6g}", st.key("surface_normal"))
    normal = tuple(x / nn for x in normal)
    grt = st.table("grips", required=True)
    grips = tuple(grt.vector(f"leg{lg}", 3) for lg in LEGS)
    grt.finish()
    st.finish()
    start = Start(platform_position=pos, platform_yaw=yaw, grips=grips,  # type: ignore[arg-type]
                  surface_normal=normal)  # type: ignore[arg-type]

    raw_stages = top.raw("stages", True)
    if not isinstance(raw_stages, list) or not raw_stages:
        top.fail("must be a non-empty array of tables [[stages]]", "stages")
    stages = []
    names: set[str] = set()
    for i, s in enumerate(raw_stages):
        stage = _read_stage(_Table(s, f"stages[{i}]", source), i)
        if stage.name in names:
            raise ScenarioError(f"stage name {stage.name!r} is used twice", file=source, key=f"stages[{i}].name")
        names.add(stage.name)
        if stage.concurrent and (not stages or stages[-1].kind != "swing" or stages[-1].leg == stage.leg
                                 or stages[-1].concurrent):
            raise ScenarioError("a concurrent swing runs with the previous stage, which must be a swing of "
                                "another leg (and not itself concurrent: two legs at once at most)",
                                file=source, key=f"stages[{i}].concurrent")
        if stage.concurrent and stage.N != stages[-1].N:
            raise ScenarioError(f"a concurrent swing is planned on its partner's grid: N = {stage.N} here, "
                                f"{stages[-1].N} on {stages[-1].name!r}", file=source, key=f"stages[{i}].N")
        _check_stage_grid(stage, optimizer, source, i)
        stages.append(stage)

    drive = _read_drive(top.table("drive")) if top.has("drive") else _NO_DRIVE_SECTION
    contact = _read_contact(top.table("contact"))

    nt = top.table("notes")
    dev = nt.raw("deviations", False)
    deviations: tuple[str, ...] = ()
    if dev is not None:
        if not isinstance(dev, list) or not all(isinstance(x, str) for x in dev):
            nt.fail("must be an array of strings", nt.key("deviations"))
        deviations = tuple(dev)
    nt.finish()
    top.finish()
    return Scenario(description=description, robot=robot, motor=motor, gravity=gravity,  # type: ignore[arg-type]
                    optimizer=optimizer, limits=limits, start=start, stages=tuple(stages),
                    deviations=deviations, source=source, contact=contact, drive=drive, clearance=clearance)


#: ``[drive]`` keys: DriveParams field names (see kamambare.mechanics.drive for units and defaults).
#: Without a ``[drive]`` section a scenario plans with the thesis's ideal drive, as the packaged
#: default does (``ideal = true``): under the RS-540 / 70103 drive (its load at the intervals'
#: midpoints) every stage converges and 7 of 8 are within the grid tolerance at the default N, but
#: stage I's loss moves 4.5 % from N/2 to N (its dash is not resolved), so the default grid check
#: refuses it; with stage I at N = 400 and switch_nodes = 4 all pass, but its 2N plan is 1.4 % cheaper;
#: on a graded grid (``[[stages]] grid``, kamambare.optimise.time_grid) its loss still moves ≈ 1 % per
#: halving of the dash's intervals, without converging (docs/drive-and-grid.md). An empty ``[drive]`` asks
#: for the real drive with every default.
_NO_DRIVE_SECTION = DriveParams.ideal()

DRIVE_KEYS = ("efficiency_driving", "efficiency_driven", "coulomb_Nm", "viscous_Nms", "regeneration",
              "bridge_efficiency", "rest_speed", "torque_scale_Nm", "smoothing_start", "smoothing_speed_rad_s",
              "smoothing_tolerance", "solver_tol")


def _read_drive(t: _Table) -> DriveParams:
    """``[drive]``: the gearbox, joint friction, regeneration and H-bridge of every joint's drive.

    The RS-540 / Tamiya 70103 drive of DriveParams's defaults (an empty section), each
    key overriding one (without the section: the ideal drive, see _NO_DRIVE_SECTION); ``ideal = true`` starts from the thesis's ideal drive instead
    (DriveParams.ideal: no gearbox loss, regeneration credited)."""
    ideal = t.flag("ideal", False)
    base = DriveParams.ideal() if ideal else DriveParams()
    changes: dict[str, Any] = {}
    for k in DRIVE_KEYS:
        if k == "regeneration":
            flag = t.flag(k)
            if flag is not None:
                changes[k] = flag
            continue
        val = t.number(k, None)
        if val is not None:
            changes[k] = val
    if t.has("load_point"):  # where the drive model takes the load in each interval (DriveParams.load_point)
        changes["load_point"] = t.string("load_point")
    if t.has("switch_nodes"):  # the nodes its gearbox factor is averaged over (DriveParams.switch_nodes)
        changes["switch_nodes"] = t.integer("switch_nodes", minimum=1)
    t.finish()
    try:
        return replace(base, **changes)
    except InputError as exc:
        t.fail(exc.message)
    raise AssertionError("unreachable")


def _read_contact(t: "_Table") -> ContactSpec:
    """``[contact]``: model = "grasp" (default) | "thesis" | "weld", the grasp's bounds
    (defaults: robot.params.GripperEstimate) and the thesis's reading of (4.13)."""
    d = ContactSpec()
    model = t.string("model", d.model)
    if model not in CONTACT_MODELS:
        t.fail(f"must be one of {list(CONTACT_MODELS)}, got {model!r}", t.key("model"))
    reading = t.string("thesis_reading", d.thesis_reading)
    if reading not in THESIS_READINGS:
        t.fail(f"must be one of {list(THESIS_READINGS)}, got {reading!r}", t.key("thesis_reading"))
    vals = {k: t.number(k, getattr(d, k), positive=True)
            for k in ("mu", "normal_pull_N", "normal_push_N", "clamp_N", "bending_Nm", "torsion_Nm")}
    margin = t.number("tracking_margin", d.tracking_margin, nonneg=True)
    if margin >= 1.0:  # type: ignore[operator]
        t.fail(f"must be in [0, 1), a fraction of each wrench bound, got {margin}", t.key("tracking_margin"))
    t.finish()
    return ContactSpec(model=model, thesis_reading=reading, tracking_margin=margin, **vals)  # type: ignore[arg-type]


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate the scenario file at ``path`` (ScenarioError when missing or invalid)."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise ScenarioError("scenario file not found", file=str(p)) from None
    except IsADirectoryError:
        raise ScenarioError("is a directory, not a scenario file", file=str(p)) from None
    except OSError as exc:
        raise ScenarioError(f"cannot read: {exc.strerror}", file=str(p)) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"not UTF-8 text ({exc.reason} at byte {exc.start})", file=str(p)) from None
    return parse_scenario(text, str(p))


def default_scenario_text() -> str:
    """The packaged default scenario (kamambare/data/default_scenario.toml) as text."""
    return files("kamambare.data").joinpath("default_scenario.toml").read_text(encoding="utf-8")


def default_scenario() -> Scenario:
    """The packaged default scenario, parsed."""
    return parse_scenario(default_scenario_text(), "<default>")
