"""The walk of fig. 6.2 as a sequence of stage objects, and the planner of a cycle.

A gait is a list of stages, each a small object that knows how to plan itself
from the robot's state at its start (:class:`GaitState`) and returns what it
planned (:class:`~kamambare.stage_result.StageResult`) and the state at its
end.  Two kinds, composed from the scenario's ``[[stages]]``:

* :class:`SupportStage` — two gripping legs carry the platform to a target
  horizontal position (the closed chain of :mod:`kamambare.closed_chain`; the
  platform's height and tilt follow).  The measured mobility is 2, so two of
  the grounded legs' joints are independent (chosen by the conditioning of the
  dependent block along the stage), optimised by the thesis's method; the other
  joints are dependent: their currents and voltages follow from their motion
  and torques, and when one breaks its motor limits t_f is lengthened
  (figs. 6.22–6.23), each step recorded.  Legs in the air are locked.
* :class:`SwingStage` — one leg in the air moves its gripper to a target point
  (on the surface: a new grip; above it: a lift), q1..q3 active and q4 (the
  gripper roll) passive and locked (table 6.1).  At the target link 5 is normal
  to the surface (§6.4, item 1).  With ``lift_height`` > 0 a via-point at
  mid-time raises the gripper that far above the midpoint of its start and
  target, so it leaves and approaches the surface from above; a grip is left
  with a separate lift stage (the thesis's III (l=1), III (l=3)).  The grounded
  legs' holding torques are computed and their Joule loss reported apart.

The time grid is the optimiser's (:mod:`kamambare.stage_result`); every stage
starts exactly where the previous one ended (its last q, at rest).  Since a
stage also *ends* at rest at a configuration its targets fix (``end_state``,
computed before any optimisation), the stages of a cycle are independent
problems once their starts are known: :func:`plan_cycle` plans them at once on
worker processes (:mod:`kamambare.parallel`), then checks that they join.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Protocol, Sequence

import numpy as np
import pinocchio as pin

from . import tf_rule
from .closed_chain import SupportChain
from .coupled import solve_stage
from .errors import (
    ClosureError,
    InfeasibleError,
    InputError,
    JointLimitError,
    KamambareError,
    SingularityError,
    UnreachableError,
)
from .fixed_point import StageSolution, single_thread_blas, to_joint_series
from .loads import SwingLoad
from .model import JOINT_NAMES, build_robot_model, leg_index
from .motor import invert_motor
from .parallel import fork_map, worker_count
from .params import LEGS, MotorParams
from .qp import JointSpec, StageProblem
from .scenario import Scenario
from .scenario import Stage as StageSpec
from .stage_result import JointSeries, StageResult
from .support_load import SupportLoad

Progress = Callable[[str], None]

#: Residual [m, rad] below which a gripper placement counts as exact.
PLACEMENT_TOL = 1e-9
#: How far [m] a requested grip may be from the nearest point where link 5 can be
#: normal to the surface: numbers typed with a few decimals are accepted, the
#: gripper goes to that nearest point and the stage notes the difference.
GRIP_TOLERANCE = 1e-4
#: Default margin [rad] around a joint's start/target range for its QP window:
#: a swing leg has room; a support stage's closure ends close past its target
#: (≈0.165 m across the diagonal, where link 3 turns horizontal), so its
#: independent joints get a narrow window that keeps every iterate on the manifold.
WINDOW_MARGIN = {"swing": 0.15, "support": 0.02}
#: Samples along a support stage's straight platform path used to rank the
#: independent-joint candidates by conditioning.
RANKING_SAMPLES = 9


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

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> "WalkContext":
        urdf = scenario.robot.urdf
        model = build_robot_model() if urdf is None else build_robot_model(urdf)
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
        q[list(idx.idx_q)] = [0.0, 0.6, -2.17, 0.0]
        target = st.grip(leg)
        try:
            q[list(idx.idx_q)] = place_gripper(ctx, q, leg, target, stage="start")
        except KamambareError as exc:
            raise exc.within(key=f"start.grips.leg{leg}")
        if abs(ctx.height(target)) < 1e-9:
            gripping.append(leg)
    return GaitState(q=q, gripping=tuple(gripping), t=0.0)


# --------------------------------------------------------------------------- helpers


def _window(name: str, start: float, target: float, spec: StageSpec, model: pin.Model,
            extra: Sequence[float] = ()) -> tuple[float, float]:
    """The QP's position window for a joint: the scenario's, or the start/target
    range widened by WINDOW_MARGIN, within the URDF's joint range."""
    j = model.getJointId(name)
    lo_u = float(model.lowerPositionLimit[model.joints[j].idx_q])
    hi_u = float(model.upperPositionLimit[model.joints[j].idx_q])
    if name in spec.joint_windows:
        lo, hi = spec.joint_windows[name]
    else:
        vals = [start, target, *extra]
        margin = WINDOW_MARGIN[spec.kind]
        lo, hi = min(vals) - margin, max(vals) + margin
    return max(lo, lo_u), min(hi, hi_u)


def _problem(spec: StageSpec, ctx: WalkContext, joints: Sequence[JointSpec], t_f: float,
             cap: float | None) -> StageProblem:
    opt = ctx.scenario.optimizer
    return StageProblem(name=spec.name, joints=tuple(joints), N=opt.N, t_f=t_f, motor=ctx.motor, r=ctx.r,
                        V_max=ctx.scenario.limits.V_max_V, total_current_cap=cap)


def _solve(problem: StageProblem, load: object, ctx: WalkContext) -> StageSolution:
    """The stage's optimisation, by the scenario's method (:func:`kamambare.coupled.solve_stage`;
    with "auto" and a fixed point that converges, the coupled SQP also runs from it and its
    energy is reported beside)."""
    opt = ctx.scenario.optimizer
    return solve_stage(problem, load, method=opt.method, xi=opt.xi,  # type: ignore[arg-type]
                       max_iterations=opt.max_iterations, compare=True)


def with_t_f_rule(spec: StageSpec, ctx: WalkContext, attempt):  # type: ignore[no-untyped-def]
    """:func:`kamambare.tf_rule.with_t_f_rule` from the stage's t_f, with the scenario's
    growth and cap (``optimizer.t_f_growth``, ``optimizer.t_f_max_factor``)."""
    opt = ctx.scenario.optimizer
    return tf_rule.with_t_f_rule(float(spec.t_f), attempt, spec.name, growth=opt.t_f_growth,
                                 max_factor=opt.t_f_max_factor)


def _fill_from_solution(res: StageResult, sol: StageSolution) -> None:
    res.method = sol.method
    res.iterations = int(sol.iterations)
    res.converged = bool(sol.converged)
    res.residual_history = [float(x) for x in sol.residual_history]
    res.lipschitz_bound = float(sol.lipschitz_bound)
    res.spectral_radius = float(sol.spectral_radius)
    if sol.fixed_point_energy is not None:
        res.fixed_point_joule_energy_J = sol.fixed_point_energy.joule_J
    if sol.coupled_energy is not None:
        res.coupled_joule_energy_J = sol.coupled_energy.joule_J
    res.notes.extend(sol.notes)


class Stage(Protocol):
    """A phase of the gait: it starts and ends at rest, so where it ends is known before
    it is planned (``end_state``), and the stages of a cycle can be planned independently."""

    spec: StageSpec

    def end_state(self, ctx: WalkContext, state: GaitState) -> GaitState: ...

    def plan(self, ctx: WalkContext, state: GaitState) -> tuple[StageResult, GaitState]: ...


# --------------------------------------------------------------------------- support stage


@dataclass
class SupportStage:
    """The platform carried by the grounded legs to ``spec.platform_target``."""

    spec: StageSpec
    # the closure continuation from a start q (bytes): end_state computes it, plan reuses it
    _geometry: dict = field(default_factory=dict, repr=False, compare=False)

    def _end_configuration(self, ctx: WalkContext, q0: np.ndarray
                           ) -> tuple[np.ndarray, list[np.ndarray], SupportChain]:
        """Continue the closure along the straight platform path; return the end
        configuration, samples along the way (for the conditioning ranking) and the
        chain with the platform's x, y as its independent coordinates."""
        key = np.asarray(q0, float).tobytes()
        if key not in self._geometry:
            self._geometry = {key: self._continue(ctx, q0)}
        return self._geometry[key]

    def _continue(self, ctx: WalkContext, q0: np.ndarray) -> tuple[np.ndarray, list[np.ndarray], SupportChain]:
        spec = self.spec
        chain = SupportChain(ctx.model, spec.grounded, q0, ("platform_x", "platform_y"), stage=spec.name,
                             gravity_world=ctx.gravity)
        p0 = q0[:2].copy()
        target = np.asarray(spec.platform_target, float)
        samples = [q0]
        q = q0
        steps = 40
        for k, s in enumerate(np.linspace(0.0, 1.0, steps + 1)[1:], start=1):
            try:
                q = chain.continue_to(q, p0 + s * (target - p0))
            except (ClosureError, JointLimitError, SingularityError) as exc:
                done = (s - 1.0 / steps) * np.linalg.norm(target - p0)
                raise UnreachableError(
                    f"platform target {np.round(target, 4).tolist()} m is out of reach on legs "
                    f"{spec.grounded}: the closure holds for {done:.4f} m of the "
                    f"{np.linalg.norm(target - p0):.4f} m path; then: {exc}",
                    stage=spec.name, key="platform_target",
                ) from exc
            if k % (steps // (RANKING_SAMPLES - 1)) == 0:
                samples.append(q)
        return q, samples, chain

    def _check(self, state: GaitState) -> None:
        spec = self.spec
        missing = [leg for leg in spec.grounded if leg not in state.gripping]
        if missing:
            raise InfeasibleError(f"grounded leg(s) {missing} do not grip the surface at the stage's start "
                                  f"(gripping: {state.gripping})", stage=spec.name)
        if spec.platform_target is None:
            raise InputError("a support stage needs platform_target", stage=spec.name)

    def end_state(self, ctx: WalkContext, state: GaitState) -> GaitState:
        """Where the stage ends, before any optimisation: at rest, on the closure at the
        platform target (the optimiser's terminal conditions put it there)."""
        self._check(state)
        q_end, _, _ = self._end_configuration(ctx, state.q)
        return GaitState(q=q_end.copy(), gripping=state.gripping)

    def plan(self, ctx: WalkContext, state: GaitState) -> tuple[StageResult, GaitState]:
        spec = self.spec
        t0 = time.perf_counter()
        self._check(state)
        q0 = state.q
        q_end, samples, xy_chain = self._end_configuration(ctx, q0)
        ranking = xy_chain.rank_independent(samples)
        independent, worst_cond = ranking[0]
        chain = SupportChain(ctx.model, spec.grounded, q0, independent, stage=spec.name,
                             gravity_world=ctx.gravity)
        lim = ctx.scenario.limits
        I_max = lim.I_max_support_A
        jidx = {name: 7 + JOINT_NAMES.index(name) for name in JOINT_NAMES}
        moving = [name for leg in spec.grounded for name in JOINT_NAMES[4 * (leg - 1):4 * leg]]
        windows = {name: _window(name, q0[jidx[name]], q_end[jidx[name]], spec, ctx.model) for name in moving}
        joints = [JointSpec(name, float(q0[jidx[name]]), float(q_end[jidx[name]]), *windows[name], I_max)
                  for name in independent]
        load = SupportLoad(chain)

        def attempt(t_f: float):  # type: ignore[no-untyped-def]
            problem = _problem(spec, ctx, joints, t_f, cap=None)
            sol = _solve(problem, load, ctx)
            traj = chain.trajectory(sol.theta[1:], sol.dtheta[1:], sol.ddtheta)
            return self._assemble(ctx, state, sol, traj, independent, windows, t_f)

        result, t_f, extensions = with_t_f_rule(spec, ctx, attempt)
        result.t_f_extensions = extensions
        result.notes.append(
            f"independent joints {independent} (worst cond of the dependent block along the path "
            f"{worst_cond:.3g}; next best {ranking[1][0]} at {ranking[1][1]:.3g})")
        result.t_proc_s = time.perf_counter() - t0
        q_last = result.q[-1].copy()  # type: ignore[index]
        return result, GaitState(q=q_last, gripping=state.gripping, t=state.t + t_f)

    def _assemble(self, ctx: WalkContext, state: GaitState, sol: StageSolution, traj, independent,
                  windows, t_f: float) -> tuple[StageResult, tf_rule.Violation | None]:
        spec = self.spec
        N = sol.theta.shape[0] - 1
        motor, r = ctx.motor, ctx.r
        lim = ctx.scenario.limits
        q = np.vstack([state.q, traj.q])
        v = np.vstack([np.zeros(ctx.model.nv), traj.v])
        a = traj.a
        res = StageResult(name=spec.name, kind="support", legs=tuple(spec.grounded),
                          grounded=tuple(spec.grounded), method=sol.method, t_f=t_f, N=N)
        _fill_from_solution(res, sol)
        res.q, res.v, res.a = q, v, a
        violation = None
        total = np.zeros(N)
        solved = {js.name: js for js in to_joint_series(sol)}  # the independent joints
        for leg in spec.grounded:
            for k in range(4 * (leg - 1), 4 * leg):  # index into JOINT_NAMES and τ (16,)
                name = JOINT_NAMES[k]
                if name in solved:
                    js = solved[name]
                else:
                    dth, ddth, tau = v[:, 6 + k], a[:, 6 + k], traj.tau[:, k]
                    ms = invert_motor(motor, r, dth[1:], ddth, tau)
                    js = JointSeries(name=name, role="dependent", I_max=lim.I_max_support_A,
                                     theta_min=windows[name][0], theta_max=windows[name][1], theta=q[:, 7 + k],
                                     dtheta=dth, ddtheta=ddth, u=ms.u, tau_load=tau, current=ms.current,
                                     voltage=ms.voltage)
                    if violation is None:
                        violation = tf_rule.dependent_violation(js, lim.V_max_V)
                res.joints.append(js)
                total += np.abs(js.current)
        for leg in LEGS:  # legs locked in the air ride with the platform: they must stay clear
            if leg in spec.grounded:
                continue
            low = min(ctx.height(ctx.gripper_point(qq, leg)) for qq in q)
            if low < -1e-6:
                raise InfeasibleError(
                    f"leg {leg}, locked in the air, is carried {-low:.4f} m into the surface by the platform's "
                    f"motion; lift it higher before this stage", stage=spec.name, leg=leg)
        if violation is None:
            violation = tf_rule.total_current_violation(total, lim.total_current_stage_A, t_f)
        # legs in the air ride locked on the platform: their motors hold them (static: i = r τ / K_m)
        locked = [name for leg in LEGS if leg not in spec.grounded for name in JOINT_NAMES[4 * (leg - 1):4 * leg]]
        if locked:
            cols = [JOINT_NAMES.index(nm) for nm in locked]
            i_hold = r * traj.tau[:, cols] / motor.K_m
            res.holding_torque = traj.tau[:, cols]
            res.holding_current = i_hold
            res.holding_joule_energy_J = float(motor.R_a * (i_hold ** 2).sum() * t_f / N)
        res.closure_residual_max = grip_drift(ctx, spec.grounded, state.q, q)
        return res, violation


def grip_drift(ctx: WalkContext, grounded: Sequence[int], q_ref: np.ndarray, Q: np.ndarray) -> float:
    """The largest grip-pose error max_k ‖log6(ᵒM_A(q_ref)⁻¹ ᵒM_A(Q_k))‖∞ of the grounded
    legs over the configurations Q [m, rad]: an independent check (plain forward
    kinematics, not the chain's own residual) that the grips did not move."""
    model, data = ctx.model, ctx.data
    frames = [leg_index(model, leg).frame_A for leg in grounded]
    pin.framesForwardKinematics(model, data, q_ref)
    ref = [data.oMf[f].copy() for f in frames]
    worst = 0.0
    for q in Q:
        pin.framesForwardKinematics(model, data, q)
        for M, f in zip(ref, frames):
            worst = max(worst, float(np.max(np.abs(pin.log6(M.actInv(data.oMf[f])).vector))))
    return worst


# --------------------------------------------------------------------------- swing stage


@dataclass
class SwingStage:
    """One leg in the air moves its gripper to ``spec.grip_target``."""

    spec: StageSpec
    # the gripper's placement from a start q (bytes): end_state computes it, plan reuses it
    _geometry: dict = field(default_factory=dict, repr=False, compare=False)

    def _check(self, state: GaitState) -> tuple[int, tuple[int, ...]]:
        """(the swinging leg, the legs that hold the platform meanwhile), after the checks."""
        spec = self.spec
        leg = int(spec.leg)  # type: ignore[arg-type]
        if spec.grip_target is None:
            raise InputError("a swing stage needs grip_target", stage=spec.name)
        grounded = tuple(g for g in spec.grounded if g != leg)
        not_gripping = [g for g in grounded if g not in state.gripping]
        if not_gripping:
            raise InfeasibleError(f"leg(s) {not_gripping} are to hold the platform but do not grip the surface "
                                  f"(gripping: {state.gripping})", stage=spec.name, leg=leg)
        if len(grounded) < 2:
            raise InfeasibleError(f"a swing needs at least two gripping legs to hold the platform, got {grounded}",
                                  stage=spec.name, leg=leg)
        return leg, grounded

    def _placement(self, ctx: WalkContext, q0: np.ndarray, leg: int) -> np.ndarray:
        """The leg's joint angles (4,) with its gripper at grip_target, link 5 normal."""
        key = np.asarray(q0, float).tobytes()
        if key not in self._geometry:
            try:
                placed = place_gripper(ctx, q0, leg, np.asarray(self.spec.grip_target, float),
                                       stage=self.spec.name)
            except KamambareError as exc:
                raise exc.within(key="grip_target")
            self._geometry = {key: placed}
        return self._geometry[key].copy()

    def _gripping_after(self, ctx: WalkContext, state: GaitState, leg: int, point: np.ndarray) -> tuple[int, ...]:
        on_surface = abs(ctx.height(point)) < 1e-9
        return tuple(sorted((set(state.gripping) - {leg}) | ({leg} if on_surface else set())))

    def end_state(self, ctx: WalkContext, state: GaitState) -> GaitState:
        """Where the stage ends, before any optimisation: at rest with the gripper placed
        (the optimiser's terminal conditions put it there)."""
        leg, _ = self._check(state)
        idx = leg_index(ctx.model, leg)
        q_end = state.q.copy()
        q_end[list(idx.idx_q)] = self._placement(ctx, state.q, leg)
        return GaitState(q=q_end, gripping=self._gripping_after(ctx, state, leg, ctx.gripper_point(q_end, leg)))

    def plan(self, ctx: WalkContext, state: GaitState) -> tuple[StageResult, GaitState]:
        spec = self.spec
        t0 = time.perf_counter()
        leg, grounded = self._check(state)
        q0 = state.q
        idx = leg_index(ctx.model, leg)
        names = [JOINT_NAMES[k - 6] for k in idx.idx_v]
        target = np.asarray(spec.grip_target, float)
        q_leg_end = self._placement(ctx, q0, leg)
        q_end = q0.copy()
        q_end[list(idx.idx_q)] = q_leg_end
        reached = ctx.gripper_point(q_end, leg)
        adjustment = float(np.linalg.norm(reached - target))
        target = reached  # the placement that was found (equal to the request but for ≤ GRIP_TOLERANCE)
        a_start = ctx.gripper_point(q0, leg)
        opt = ctx.scenario.optimizer
        via = self._via_points(ctx, q0, leg, a_start, target, q_leg_end, opt.N)
        lim = ctx.scenario.limits
        windows = {}
        joints = []
        active = []  # of q1..q3; a joint with nothing to do (start = target, no via-point) stays locked
        for k in range(3):
            name = names[k]
            th0 = float(q0[idx.idx_q[k]])
            thf = float(q_leg_end[k])
            if abs(thf - th0) <= 1e-9 and not via:
                continue
            active.append(k)
            points = tuple((kv, float(qv[k])) for kv, qv in via)
            windows[name] = _window(name, th0, thf, spec, ctx.model, [p for _, p in points])
            if k == 1:
                windows[name] = self._clearance_window(ctx, windows[name], th0, thf, a_start, target)
            joints.append(JointSpec(name, th0, thf, *windows[name], lim.I_max_swing_A, via_points=points))
        if not joints:
            raise InputError("the gripper is already at grip_target: nothing to swing", stage=spec.name, leg=leg,
                             key="grip_target")
        R = pin.Quaternion(q0[3:7]).toRotationMatrix()
        short = ("q1", "q2", "q3", "q4")
        locked = {short[k]: float(q0[idx.idx_q[k]]) for k in range(4) if k not in active}
        load = SwingLoad(leg, active=tuple(short[k] for k in active), locked=locked, gravity=R.T @ ctx.gravity)
        sol, t_f, extensions = with_t_f_rule(spec, ctx, lambda t_f: (_solve(
            _problem(spec, ctx, joints, t_f, cap=lim.total_current_swing_leg_A), load, ctx), None))
        N = opt.N
        res = StageResult(name=spec.name, kind="swing", legs=(leg,), grounded=grounded, method=sol.method,
                          t_f=t_f, N=N)
        res.t_f_extensions = extensions
        _fill_from_solution(res, sol)
        q = np.repeat(q0[None, :], N + 1, axis=0)
        v = np.zeros((N + 1, ctx.model.nv))
        a = np.zeros((N, ctx.model.nv))
        for b, k in enumerate(active):
            q[:, idx.idx_q[k]] = sol.theta[:, b]
            v[:, idx.idx_v[k]] = sol.dtheta[:, b]
            a[:, idx.idx_v[k]] = sol.ddtheta[:, b]
        res.joints.extend(to_joint_series(sol))
        res.q, res.v, res.a = q, v, a
        self._holding(ctx, res, q0, grounded, leg)
        clearance = min(ctx.height(ctx.gripper_point(qq, leg)) for qq in q[1:-1]) if N > 1 else 0.0
        res.notes.append(f"lowest gripper point during the swing: {clearance:.4f} m above the surface")
        if clearance < -1e-6:
            raise InfeasibleError(
                f"the planned swing takes the gripper {-clearance:.4f} m below the surface; raise lift_height",
                stage=spec.name, leg=leg, key="lift_height")
        if adjustment > PLACEMENT_TOL:
            res.notes.append(f"grip_target moved {adjustment:.3g} m to the nearest point where link 5 is normal "
                             f"to the surface: {np.round(target, 9).tolist()}")
        res.t_proc_s = time.perf_counter() - t0
        gripping = self._gripping_after(ctx, state, leg, target)
        return res, GaitState(q=q[-1].copy(), gripping=gripping, t=state.t + t_f)

    def _clearance_window(self, ctx: WalkContext, window: tuple[float, float], q2_start: float,
                          q2_target: float, a_start: np.ndarray, target: np.ndarray) -> tuple[float, float]:
        """Raise q2's lower bound to its value at an end that grips the surface.

        The per-joint problems choose each joint's timing freely (with a rotor
        this light the optimum lets the leg fall and catch itself, measured:
        the gripper 9 mm into the surface next to a grip), so clearance must be a
        constraint.  With the platform still, the gripper's height above E is
        L3 s2 + L̄4 s23 (eq. 2.20) and at a grip (link 5 normal, platform level)
        s23 = −1, its minimum: so h(q) − h(grip) ≥ L3 (sin q2 − sin q2_grip) ≥ 0
        whenever q2 ≥ q2_grip (q2 ≤ π/2).  A linear bound, exact for a level
        platform; the planned path is checked afterwards in any case."""
        lo, hi = window
        for q2_end, point in ((q2_start, a_start), (q2_target, target)):
            if abs(ctx.height(point)) < 1e-9:
                lo = max(lo, q2_end)
        return lo, hi

    def _via_points(self, ctx: WalkContext, q0: np.ndarray, leg: int, a_start: np.ndarray, target: np.ndarray,
                    q_leg_end: np.ndarray, N: int) -> list[tuple[int, np.ndarray]]:
        """Via-points (grid index, leg joints (4,)): with h = ``lift_height`` > 0
        the gripper passes h above the midpoint of its start and target at t_f/2
        (only the point is imposed; link 5 is free in the air)."""
        h = self.spec.lift_height
        if h <= 0:
            return []
        idx = leg_index(ctx.model, leg)
        wanted: list[tuple[int, np.ndarray, float]] = []
        wanted.append((N // 2, 0.5 * (a_start + target) + h * ctx.normal, 0.5))
        out = []
        for k, point, frac in wanted:
            q_guess = q0.copy()
            q_guess[list(idx.idx_q)] = (1 - frac) * q0[list(idx.idx_q)] + frac * q_leg_end
            try:
                joints = place_gripper(ctx, q_guess, leg, point, stage=self.spec.name, normal_to_surface=False)
            except KamambareError as exc:
                raise exc.within(key="lift_height")
            out.append((k, joints))
        return out

    def _holding(self, ctx: WalkContext, res: StageResult, q0: np.ndarray, grounded: tuple[int, ...],
                 leg: int) -> None:
        """Static torques of the gripping legs (and of locked legs in the air)
        while ``leg`` swings: the closed chain's inverse dynamics with the
        platform still and the swing leg's (q, v, a) at each sample."""
        mobility = 6 + 4 * len(grounded) - 6 * len(grounded)
        ground_joints = [JOINT_NAMES[4 * (g - 1) + i] for g in grounded for i in range(4)]
        chain = SupportChain(ctx.model, grounded, q0, tuple(ground_joints[:max(mobility, 0)]),
                             stage=res.name, gravity_world=ctx.gravity)
        idx = leg_index(ctx.model, leg)
        hold_names = [nm for nm in JOINT_NAMES if not nm.startswith(f"leg{leg}_")]
        cols = [JOINT_NAMES.index(nm) for nm in hold_names]
        tau_all, _ = chain.holding_torque_series(
            leg, res.q[1:, list(idx.idx_q)], res.v[1:, list(idx.idx_v)], res.a[:, list(idx.idx_v)])  # type: ignore[index]
        tau = tau_all[:, cols]
        i_hold = ctx.r * tau / ctx.motor.K_m
        res.holding_torque = tau
        res.holding_current = i_hold
        res.holding_joule_energy_J = float(ctx.motor.R_a * (i_hold ** 2).sum() * res.dt)
        res.closure_residual_max = grip_drift(ctx, grounded, q0, res.q)  # type: ignore[arg-type]


# --------------------------------------------------------------------------- the walk


def build_walk(scenario: Scenario) -> list[Stage]:
    """The scenario's stages as stage objects, in order."""
    stages: list[Stage] = []
    for k, spec in enumerate(scenario.stages):
        if spec.kind == "support":
            stages.append(SupportStage(spec))
        elif spec.kind == "swing":
            stages.append(SwingStage(spec))
        else:  # the scenario parser admits only these two
            raise InputError(f"unknown stage kind {spec.kind!r}", key=f"stages[{k}].kind")
    return stages


#: Largest difference [m, rad] between where a stage ended and where the next one was
#: planned to start (its predecessor's ``end_state``) for the two to join as one motion.
#: Above it (never on the default walk: the gaps there are below 1e-14) the next stage is
#: planned again from the actual end.
CONTINUITY_TOL = 1e-12


def _plan_stage(ctx: WalkContext, stage: Stage, start: GaitState) -> tuple[StageResult, GaitState]:
    try:
        with single_thread_blas():  # one BLAS thread per planning process: no oversubscription
            return stage.plan(ctx, start)
    except KamambareError as exc:
        raise exc.within(stage=stage.spec.name)


def plan_cycle(scenario: Scenario, progress: Progress | None = None, jobs: int | None = None
               ) -> list[StageResult]:
    """Plan every stage of the scenario; each starts where the previous ended.

    Every stage starts and ends at rest at a configuration its targets fix, so all
    start states are known before anything is optimised (``end_state``): the stages
    are then planned independently, on ``jobs`` worker processes (default: the CPUs
    available; 1 plans in this process, in order).  Afterwards each stage's last
    configuration is checked against the next one's start (``CONTINUITY_TOL``).
    The plan is the same for any ``jobs``.

    Raises the project's errors (with the stage named): InputError, InfeasibleError
    (unreachable targets, limits no t_f meets), NotConvergedError.
    """
    ctx = WalkContext.from_scenario(scenario)
    stages = build_walk(scenario)
    starts = [initial_state(ctx)]
    for stage in stages[:-1]:
        try:
            starts.append(stage.end_state(ctx, starts[-1]))
        except KamambareError as exc:
            raise exc.within(stage=stage.spec.name)
    n = len(stages)
    jobs = worker_count(n, jobs)
    results: list[StageResult | None] = [None] * n
    ends: list[GaitState | None] = [None] * n

    def record(k: int, res: StageResult, end: GaitState) -> None:
        results[k], ends[k] = res, end
        if progress is not None:
            progress(f"stage {k + 1}/{n}: {res.name} ({res.kind}): {res.method}, k = {res.iterations}, "
                     f"converged = {res.converged}, {res.t_proc_s:.3f} s")

    if jobs > 1 and progress is not None:
        progress(f"planning {n} stages on {jobs} processes")
    # the support stages first: they take the longest (closed-chain loads)
    order = sorted(range(n), key=lambda k: (stages[k].spec.kind != "support", k)) if jobs > 1 else range(n)
    tasks = [lambda k=k: _plan_stage(ctx, stages[k], starts[k]) for k in range(n)]
    for k, (res, end) in fork_map(tasks, jobs, order):
        record(k, res, end)
    for k in range(1, n):
        prev = ends[k - 1]
        assert prev is not None
        gap = float(np.max(np.abs(prev.q - starts[k].q)))
        if gap > CONTINUITY_TOL or prev.gripping != starts[k].gripping:
            if progress is not None:
                progress(f"stage {stages[k].spec.name}: its predecessor ended {gap:.3g} from the planned start; "
                         f"planning it again from there")
            starts[k] = prev
            record(k, *_plan_stage(ctx, stages[k], starts[k]))
    t = 0.0
    for k in range(n):  # the stages' times, after any t_f extensions
        t += results[k].t_f  # type: ignore[union-attr]
        ends[k].t = t  # type: ignore[union-attr]
    return results  # type: ignore[return-value]
