"""The walk's context (model, motors, limits: fixed during a plan), the robot's state
between stages, and the placement of a gripper on the surface with link 5 normal to it."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from ..errors import (
    InputError,
    JointLimitError,
    KamambareError,
    ScenarioError,
    UnreachableError,
)
from ..robot.model import JOINT_NAMES, build_robot_model, leg_index
from ..robot.params import LEGS, MotorParams
from .scenario import Scenario

#: Residual [m, rad] below which a gripper placement counts as exact.
PLACEMENT_TOL = 1e-9
#: How far [m] a requested grip may be from the nearest point where link 5 can be
#: normal to the surface: numbers typed with a few decimals are accepted, the
#: gripper goes to that nearest point and the stage notes the difference.
GRIP_TOLERANCE = 1e-4


# --------------------------------------------------------------------------- context and state


@dataclass
class WalkContext:
    """Everything fixed during a plan: the model, motors, limits and settings."""

    scenario: Scenario
    model: pin.Model
    data: pin.Data
    motor: MotorParams
    r: float
    gravity: np.ndarray  # world [m/s²]
    normal: np.ndarray  # unit surface normal (world)
    surface_point: np.ndarray  # a point of the surface plane (world) [m]

    @property
    def contact(self):  # type: ignore[no-untyped-def]
        """The scenario's ``[contact]`` (mechanics.contact.ContactSpec)."""
        return self.scenario.contact

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> "WalkContext":
        urdf = scenario.robot.urdf
        model = build_robot_model() if urdf is None else scenario_model(scenario, urdf)
        n = np.asarray(scenario.start.surface_normal, float)
        n = n / np.linalg.norm(n)
        # The surface passes through the grips given at the start that lie on it:
        # take the lowest start grip along the normal as the plane's point.
        grips = [np.asarray(g, float) for g in scenario.start.grips]
        surface_point = min(grips, key=lambda g: float(g @ n))
        return cls(
            scenario=scenario,
            model=model,
            data=model.createData(),
            motor=scenario.motor_params(),
            r=scenario.r,
            gravity=np.asarray(scenario.gravity, float),
            normal=n,
            surface_point=surface_point,
        )

    def height(self, point: np.ndarray) -> float:
        """Signed distance [m] of a world point above the surface plane."""
        return float((np.asarray(point) - self.surface_point) @ self.normal)

    def gripper_point(self, q: np.ndarray, leg: int) -> np.ndarray:
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[leg_index(self.model, leg).frame_A].translation.copy()


@dataclass
class GaitState:
    """The robot between stages: configuration (at rest), gripping legs, time."""

    q: np.ndarray  # (23,)
    gripping: tuple[int, ...]
    t: float = 0.0


# --------------------------------------------------------------------------- gripper placement


@dataclass
class GripperPlacer:
    """What :func:`place_gripper` needs: a free-flyer model, its data, the surface normal."""

    model: pin.Model
    data: pin.Data
    normal: np.ndarray


def scenario_model(scenario: Scenario, urdf: Path) -> pin.Model:
    """The model of the scenario's ``robot.urdf``, checked to be the Kamambaré's: XML with a
    ``<robot>`` root that Pinocchio reads, with every leg's joints q1..q4 and its frames E, A and
    gripper. A file that is not is the scenario's error, naming the file and key ``robot.urdf``
    (exit 2), not a traceback from Pinocchio or a leg missing later in the plan."""
    import xml.etree.ElementTree as ET

    def fail(problem: str) -> ScenarioError:
        return ScenarioError(f"{urdf}: {problem}", file=scenario.source, key="robot.urdf")

    try:  # (first by Python's parser: urdfdom prints its own lines for malformed XML)
        root = ET.fromstring(urdf.read_bytes())
    except ET.ParseError as exc:
        raise fail(f"not a URDF Pinocchio can read: malformed XML ({exc})") from None
    if root.tag != "robot":
        raise fail(f"not a URDF Pinocchio can read: its root element is <{root.tag}>, not <robot>")
    try:
        model = build_robot_model(urdf)
    except ValueError as exc:  # (Pinocchio: "The XML stream does not contain a valid URDF model.")
        raise fail(f"not a URDF Pinocchio can read ({exc})") from None
    for leg in LEGS:
        try:
            leg_index(model, leg)
        except InputError:
            raise fail(f"not the Kamambaré's URDF: no joints of leg {leg} (leg{leg}_q1 … leg{leg}_q4)") from None
        frames = [f"leg{leg}_{f}" for f in ("E", "A", "gripper")]
        missing = [f for f in frames if not model.existFrame(f)]
        if missing:
            raise fail(f"not the Kamambaré's URDF: no frame {', '.join(missing)}")
    return model


def place_gripper(ctx: "WalkContext | GripperPlacer", q: np.ndarray, leg: int, target: np.ndarray,
                  stage: str, max_iter: int = 80, normal_to_surface: bool = True,
                  tolerance: float = GRIP_TOLERANCE) -> np.ndarray:
    """Joint angles (4,) of ``leg`` that put its gripper point A at ``target``
    (world, m) with link 5 along −n (normal to the surface), the platform and
    q4 (the passive roll) as in ``q``.

    Five conditions on three joints (q1, q2, q3): link 5 normal (2) and A on the
    plane through ``target`` (1) are imposed exactly; within what they leave
    (a circle of placements when the platform is level, a point when it is tilted)
    A is put nearest to ``target``: weighted Gauss–Newton on
    r = [w (A − target)·n; w (d + n); (A − target) − ((A − target)·n) n], w = 10³,
    d the unit axis of link 5 (∂A/∂q from the frame Jacobian, ∂d/∂q_k = ω_k × d).
    A target farther than ``tolerance`` [m] from every such placement raises
    UnreachableError naming the nearest one; within it, the gripper goes to the
    nearest placement (the caller records the difference).  With
    ``normal_to_surface=False`` only the point is imposed (a via-point in the
    air: three equations, three unknowns), from the branch of ``q``.
    """
    model, data = ctx.model, ctx.data
    idx = leg_index(model, leg)
    qq = np.array(q, float)
    iq = list(idx.idx_q[:3])
    iv = list(idx.idx_v[:3])
    target = np.asarray(target, float)
    n = ctx.normal
    w = 1e3 if normal_to_surface else 1.0
    lo = model.lowerPositionLimit[iq]
    hi = model.upperPositionLimit[iq]
    hard = far = np.inf
    for _ in range(max_iter):
        pin.computeJointJacobians(model, data, qq)
        pin.updateFramePlacements(model, data)
        oMa = data.oMf[idx.frame_A]
        d = oMa.rotation[:, 0]
        e = oMa.translation - target
        J = pin.getFrameJacobian(model, data, idx.frame_A, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:, iv]
        if normal_to_surface:
            Jd = np.cross(J[3:].T, d).T  # ∂d/∂q_k = ω_k × d
            P = np.eye(3) - np.outer(n, n)
            res = np.concatenate([[w * (e @ n)], w * (d + n), P @ e])
            Jr = np.vstack([w * (n @ J[:3])[None, :], w * Jd, P @ J[:3]])
            hard = float(max(abs(e @ n), np.max(np.abs(d + n))))
        else:
            res, Jr = e, J[:3]
            hard = float(np.max(np.abs(e)))
        step = np.linalg.lstsq(Jr, -res, rcond=None)[0]
        far = float(np.linalg.norm(e))
        if hard < PLACEMENT_TOL * 1e-2 and np.max(np.abs(step)) < 1e-13:
            break
        big = np.max(np.abs(step))
        if big > 0.2:
            step *= 0.2 / big
        qq[iq] += step
    if hard > PLACEMENT_TOL or far > (tolerance if normal_to_surface else PLACEMENT_TOL):
        A = data.oMf[idx.frame_A].translation
        raise UnreachableError(
            f"gripper target {np.round(target, 6).tolist()} m cannot be reached"
            + (" with link 5 normal to the surface" if normal_to_surface else "")
            + f" from this platform pose: nearest placement found A = {np.round(A, 6).tolist()} "
            f"({np.linalg.norm(A - target):.4g} m away"
            + (f", tolerance {tolerance:g} m" if normal_to_surface else "") + ")"
            + (f", link-5 axis error {np.linalg.norm(data.oMf[idx.frame_A].rotation[:, 0] + n):.3g}"
               if normal_to_surface else ""),
            stage=stage, leg=leg,
        )
    out = qq[list(idx.idx_q)]
    bad = [(k, out[k]) for k in range(3) if not lo[k] - 1e-12 <= out[k] <= hi[k] + 1e-12]
    if bad:
        k, val = bad[0]
        raise JointLimitError(
            f"placing the gripper at {np.round(target, 6).tolist()} m needs {val:.4f} rad, outside the joint "
            f"range [{lo[k]:.4f}, {hi[k]:.4f}] rad",
            stage=stage, leg=leg, joint=JOINT_NAMES[idx.idx_v[k] - 6],
        )
    return out


def initial_state(ctx: WalkContext) -> GaitState:
    """The start configuration: platform level at the scenario's position and
    yaw, every gripper at its start point with link 5 normal to the surface;
    legs whose point lies on the surface grip it, the others are in the air."""
    st = ctx.scenario.start
    R = pin.utils.rpyToMatrix(0.0, 0.0, float(st.platform_yaw))
    q = np.concatenate([np.asarray(st.platform_position, float), pin.Quaternion(R).coeffs(), np.zeros(16)])
    gripping = []
    for leg in LEGS:
        idx = leg_index(ctx.model, leg)
        # start each leg from the symmetric stance's shape (a branch with the knee up)
        q[list(idx.idx_q)] = [0.0, 0.6, -2.17, 0.0 if st.rolls is None else float(st.rolls[leg - 1])]
        target = st.grip(leg)
        try:
            q[list(idx.idx_q)] = place_gripper(ctx, q, leg, target, stage="start")
        except KamambareError as exc:
            raise exc.within(key=f"start.grips.leg{leg}")
        if abs(ctx.height(target)) < 1e-9:
            gripping.append(leg)
    return GaitState(q=q, gripping=tuple(gripping), t=0.0)
