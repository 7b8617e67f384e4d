"""The swing stage: one leg in the air moves its gripper to a new grip or lifts it off
one; the gripping legs hold the platform."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from ..errors import (
    InfeasibleError,
    InputError,
    KamambareError,
)
from ..mechanics.clearance import Clearance, ClearancePath, required_height
from ..mechanics.closed_chain import SupportChain
from ..mechanics.drive import holding_drive_torque
from ..mechanics.loads import SwingLoad
from ..optimise.qp import JointSpec, StageProblem
from ..optimise.solution import to_joint_series
from ..optimise.stage_result import StageResult
from ..robot.model import JOINT_NAMES, leg_index
from .accounting import account_stage
from .context import (
    PLACEMENT_TOL,
    GaitState,
    WalkContext,
    place_gripper,
)
from .grid import energy_only
from .holding import check_stage_holding
from .scenario import Stage as StageSpec
from .stage import (
    _fill_from_solution,
    _problem,
    _solve,
    _window,
    label_windows,
    stage_grid,
    stage_N,
    with_t_f_rule,
)
from .support import grip_drift, gripper_heights, record_contact

# --------------------------------------------------------------------------- swing stage


@dataclass(frozen=True)
class _SwingPosed:
    """A swing's problem as posed from its start state (:meth:`SwingStage._posed`)."""

    leg: int
    grounded: tuple[int, ...]
    idx: object  # the leg's joint indices (kamambare.robot.model.leg_index)
    active: tuple[int, ...]  # the leg's moving joints (0..3: q1..q4)
    joints: tuple[JointSpec, ...]
    clearance: tuple  # the clearance rows (path constraints)
    load: object  # the swing leg's load (kamambare.mechanics.loads.SwingLoad)
    target: np.ndarray  # the gripper's target point [m]
    adjustment: float  # how far the placement moved the requested target [m]
    N: int


@dataclass
class SwingStage:
    """One leg in the air moves its gripper to ``spec.grip_target``."""

    spec: StageSpec
    # the gripper's placement from a start q (bytes): end_state computes it, plan reuses it
    _geometry: dict = field(default_factory=dict, repr=False, compare=False)
    # the swing leg's loads by (active, locked, gravity): one object for the stage's N/2, N and 2N plans
    # and the twin detection before them (its closed form, rnea_trig, is built at its first use, ≈ 5–10 ms;
    # its kept point is keyed by θ, so a shared load gives every plan the floats of its own)
    _loads: dict = field(default_factory=dict, repr=False, compare=False)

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
            if self.spec.gripper_roll is not None:  # the roll about link 5 moves A nowhere
                placed[3] = float(self.spec.gripper_roll)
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

    def _posed(self, ctx: WalkContext, state: GaitState) -> _SwingPosed:
        """What the stage asks of the optimiser from ``state``: its moving joints' specs (start, target,
        window, I_max, via-points), the clearance rows and the swing leg's load, before any solve."""
        spec = self.spec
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
        N = stage_N(spec, opt)
        via = self._via_points(ctx, q0, leg, a_start, target, q_leg_end, N)
        lim = ctx.scenario.limits
        joints = []
        # of q1..q3; a joint with nothing to do (start = target, no via-point) stays locked, but for
        # q2 and q3 (the joints that lift the gripper) when the clearance asks for a height
        active = []
        lifts = ctx.scenario.clearance.height_m > 0
        for k in range(3 if spec.gripper_roll is None else 4):  # q4 moves only to a given roll
            name = names[k]
            th0 = float(q0[idx.idx_q[k]])
            thf = float(q_leg_end[k])
            if abs(thf - th0) <= 1e-9 and not via and not (lifts and k in (1, 2)):
                continue
            active.append(k)
            points = tuple((kv, float(qv[k])) for kv, qv in via)
            joints.append(JointSpec(name, th0, thf, *_window(name, spec, ctx.model), lim.I_max_swing_A,
                                    via_points=points))
        if not joints:
            raise InputError("the gripper is already at grip_target: nothing to swing", stage=spec.name, leg=leg,
                             key="grip_target")
        clearance = self._clearance(ctx, q0, leg, active, a_start, target, N)
        R = pin.Quaternion(q0[3:7]).toRotationMatrix()
        short = ("q1", "q2", "q3", "q4")
        locked = {short[k]: float(q0[idx.idx_q[k]]) for k in range(4) if k not in active}
        gravity = R.T @ ctx.gravity
        key = (leg, tuple(active), tuple(sorted(locked.items())), gravity.tobytes())
        load = self._loads.get(key)
        if load is None:
            load = self._loads[key] = SwingLoad(leg, active=tuple(short[k] for k in active), locked=locked,
                                                gravity=gravity)
        return _SwingPosed(leg, grounded, idx, tuple(active), tuple(joints), clearance, load, target, adjustment, N)

    def posed(self, ctx: WalkContext, state: GaitState) -> tuple[StageProblem, object]:
        """(the stage's problem at its own t_f, its load) from ``state``: what the twin detection compares
        (:mod:`kamambare.gait.twin`); the plan solves this problem, at a longer t_f where the t_f rule asks."""
        p = self._posed(ctx, state)
        lim = ctx.scenario.limits
        return _problem(self.spec, ctx, p.joints, float(self.spec.t_f), cap=lim.total_current_swing_leg_A,
                        paths=p.clearance), p.load

    def plan(self, ctx: WalkContext, state: GaitState) -> tuple[StageResult, GaitState]:
        spec = self.spec
        t0 = time.perf_counter()
        p = self._posed(ctx, state)
        leg, grounded, idx, active, joints, clearance, load = (p.leg, p.grounded, p.idx, p.active, p.joints,
                                                               p.clearance, p.load)
        q0, N, target, adjustment = state.q, p.N, p.target, p.adjustment
        lim = ctx.scenario.limits
        sol, t_f, extensions = with_t_f_rule(spec, ctx, lambda t_f: (_solve(
            _problem(spec, ctx, joints, t_f, cap=lim.total_current_swing_leg_A, paths=clearance), load, ctx), None))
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
        if energy_only():  # the grid check's second plan: its moving motors' loss only (kamambare.gait.grid)
            account_stage(res, sol, ctx.motor, ctx.r, ctx.scenario.drive)
            res.t_proc_s = time.perf_counter() - t0
            return res, GaitState(q=q[-1].copy(), gripping=self._gripping_after(ctx, state, leg, target),
                                  t=state.t + t_f)
        self._holding(ctx, res, q0, grounded, leg)
        account_stage(res, sol, ctx.motor, ctx.r, ctx.scenario.drive)
        label_windows(res, spec)
        low = float(gripper_heights(ctx, q[1:-1], leg).min()) if N > 1 else 0.0
        res.notes.append(f"lowest gripper point during the swing: {low:.4f} m above the surface "
                         f"(required: {ctx.scenario.clearance.height_m:g} m, ramped at the grips)")
        if low < -1e-6:  # an independent check of the optimiser's clearance rows
            raise InfeasibleError(
                f"the planned swing takes the gripper {-low:.4f} m below the surface",
                stage=spec.name, leg=leg, key="clearance.height_m")
        if adjustment > PLACEMENT_TOL:
            res.notes.append(f"grip_target moved {adjustment:.3g} m to the nearest point where link 5 is normal "
                             f"to the surface: {np.round(target, 9).tolist()}")
        res.t_proc_s = time.perf_counter() - t0
        gripping = self._gripping_after(ctx, state, leg, target)
        return res, GaitState(q=q[-1].copy(), gripping=gripping, t=state.t + t_f)

    def _clearance(self, ctx: WalkContext, q0: np.ndarray, leg: int, active: list[int], a_start: np.ndarray,
                   target: np.ndarray, N: int) -> tuple:
        """The gripper's clearance above the surface at t_1..t_{N−1} as a nonlinear constraint of the
        coupled SQP (:class:`kamambare.mechanics.clearance.ClearancePath`): h(θ_j) ≥ h_req(t_j),
        ``[clearance] height_m`` ramped at the ends that grip.  The per-joint problems of the
        thesis's fixed point choose each joint's timing freely (with a rotor this light the
        optimum lets the leg fall and catch itself: measured, the gripper 9 mm into the surface
        next to a grip), so clearance must be a constraint of the coupled problem."""
        cs = ctx.scenario.clearance
        if not active:
            return ()
        grid = stage_grid(self.spec, ctx.scenario.optimizer)  # (a graded grid: its t_j / t_f)
        lower = required_height(N, cs.height_m, cs.ramp_fraction, ctx.height(a_start), ctx.height(target),
                                s=None if grid.uniform else grid.nodes_fraction(N)[1:], shape=cs.ramp)
        c = Clearance(ctx.model, q0, leg, active, ctx.normal, ctx.surface_point)
        ramp = {"height_m": cs.height_m, "ramp_fraction": cs.ramp_fraction, "shape": cs.ramp}
        return (ClearancePath(c, range(len(active)), lower, leg, ramp=ramp),)

    def _via_points(self, ctx: WalkContext, q0: np.ndarray, leg: int, a_start: np.ndarray, target: np.ndarray,
                    q_leg_end: np.ndarray, N: int) -> list[tuple[int, np.ndarray]]:
        """Via-points (grid index, leg joints (4,)): only when a user asks, with h = ``lift_height``
        > 0 the gripper passes h above the midpoint of its start and target at t_f/2 (only the
        point is imposed; link 5 is free in the air).  The default is none: the clearance
        constraint (``_clearance``) keeps the gripper off the surface."""
        h = self.spec.lift_height
        if h <= 0:
            return []
        idx = leg_index(ctx.model, leg)
        wanted: list[tuple[int, np.ndarray, float]] = []
        grid = stage_grid(self.spec, ctx.scenario.optimizer)  # t_f/2: the node nearest it on a graded grid
        k_mid = N // 2 if grid.uniform else int(np.argmin(np.abs(grid.nodes_fraction(N) - 0.5)))
        wanted.append((k_mid, 0.5 * (a_start + target) + h * ctx.normal, 0.5))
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
                             stage=res.name, gravity_world=ctx.gravity, contact=ctx.contact,
                             surface_normal=ctx.normal)
        idx = leg_index(ctx.model, leg)
        hold_names = [nm for nm in JOINT_NAMES if not nm.startswith(f"leg{leg}_")]
        cols = [JOINT_NAMES.index(nm) for nm in hold_names]
        tau_all, _ = chain.holding_torque_series(
            leg, res.q[1:, list(idx.idx_q)], res.v[1:, list(idx.idx_v)], res.a[:, list(idx.idx_v)])  # type: ignore[index]
        tau = tau_all[:, cols]
        i_hold = ctx.r * holding_drive_torque(tau, ctx.scenario.drive) / ctx.motor.K_m
        res.holding_torque = tau
        res.holding_current = i_hold
        res.holding_joule_energy_J = ctx.motor.R_a * res.integral(i_hold ** 2)
        check_stage_holding(res, hold_names, grounded, ctx.scenario.limits)
        record_contact(res, ctx, chain, chain.last_holding_lam)
        res.closure_residual_max = grip_drift(ctx, grounded, q0, res.q)  # type: ignore[arg-type]
