"""The support stage: two gripping legs carry the platform (a closed chain); the
independent joints are optimised, the dependent ones follow."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import pinocchio as pin

from ..errors import (
    ClosureError,
    InfeasibleError,
    InputError,
    JointLimitError,
    KamambareError,
    SingularityError,
    UnreachableError,
)
from ..mechanics.closed_chain import SupportChain
from ..mechanics.contact import normal_basis, world_wrenches
from ..mechanics.drive import drive_torque, holding_drive_torque
from ..mechanics.motor import invert_motor
from ..mechanics.support_load import SupportLoad
from ..optimise import tf_rule
from ..optimise.qp import JointSpec
from ..optimise.solution import StageSolution, to_joint_series
from ..optimise.stage_result import JointSeries, StageResult
from ..robot.model import JOINT_NAMES, leg_index
from ..robot.params import LEGS
from .accounting import account_stage
from .context import (
    GaitState,
    WalkContext,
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
    stage_drive,
    with_t_f_rule,
)

#: Samples along a support stage's straight platform path used to rank the
#: independent-joint candidates by conditioning.
RANKING_SAMPLES = 9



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

    def _posed(self, ctx: WalkContext, state: GaitState):  # type: ignore[no-untyped-def]
        """The stage's optimisation as :meth:`plan` poses it, before any solve: (independent joints,
        their ranking and the worst conditioning of the dependent block, the closed chain, the
        windows, the JointSpecs, the support load)."""
        spec = self.spec
        q0 = state.q
        q_end, samples, xy_chain = self._end_configuration(ctx, q0)
        ranking = xy_chain.rank_independent(samples, independent_candidates(ctx, spec.grounded))
        independent, worst_cond = ranking[0]
        chain = SupportChain(ctx.model, spec.grounded, q0, independent, stage=spec.name,
                             gravity_world=ctx.gravity, contact=ctx.contact, surface_normal=ctx.normal)
        lim = ctx.scenario.limits
        I_max = lim.I_max_support_A
        jidx = {name: 7 + JOINT_NAMES.index(name) for name in JOINT_NAMES}
        moving = [name for leg in spec.grounded for name in JOINT_NAMES[4 * (leg - 1):4 * leg]]
        windows = {name: _window(name, spec, ctx.model) for name in moving}
        margin = ctx.scenario.clearance.closure_margin_rad
        for name in independent:  # the one margin that remains: the closure's domain (ClearanceSpec)
            if margin is not None and name not in spec.joint_windows:
                lo, hi = windows[name]
                a, b = sorted((float(q0[jidx[name]]), float(q_end[jidx[name]])))
                windows[name] = (max(lo, a - margin), min(hi, b + margin))
        joints = [JointSpec(name, float(q0[jidx[name]]), float(q_end[jidx[name]]), *windows[name], I_max)
                  for name in independent]
        load = SupportLoad(chain)
        return independent, ranking, worst_cond, chain, windows, joints, load

    def posed_problem(self, ctx: WalkContext, state: GaitState):  # type: ignore[no-untyped-def]
        """(problem, load): the stage's first solve as :meth:`plan` poses it (at the stage's own t_f),
        for benchmarks and tests that study the solver on the planner's own problem."""
        _, _, _, _, _, joints, load = self._posed(ctx, state)
        return _problem(self.spec, ctx, joints, self.spec.t_f, cap=None), load

    def plan(self, ctx: WalkContext, state: GaitState) -> tuple[StageResult, GaitState]:
        spec = self.spec
        t0 = time.perf_counter()
        self._check(state)
        independent, ranking, worst_cond, chain, windows, joints, load = self._posed(ctx, state)

        def built(sol: StageSolution, t_f: float):  # type: ignore[no-untyped-def]
            traj = load.trajectory(sol.theta[1:], sol.dtheta[1:], sol.ddtheta)  # (= chain.trajectory, warm)
            return self._assemble(ctx, state, sol, traj, independent, windows, t_f), traj

        def attempt(t_f: float):  # type: ignore[no-untyped-def]
            problem = _problem(spec, ctx, joints, t_f, cap=None)
            sol = _solve(problem, load, ctx)
            out, traj = built(sol, t_f)
            report = None
            if out[1] is None:  # (a point the t_f rule refuses is planned again at a longer t_f anyway)
                sol2, report, again = second_order_test(ctx, problem, load, sol, lambda s: built(s, t_f))
                if sol2 is not sol:
                    out, traj = again
            if report is not None:
                out[0].notes.append(report.note())
                out[0].second_order = report.as_dict()  # type: ignore[attr-defined]
            if not energy_only():  # (the grid check's second plan: its moving motors' loss only)
                record_contact(out[0], ctx, chain, traj.lam)
            return out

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
        # under the drive model the dependent joints' motors are costed at the intervals' midpoints
        # (kamambare.gait.drive_solve): their series there, with the optimiser's currents
        mid = getattr(sol, "drive_dependent", None)
        mid_col = {nm: c for c, nm in enumerate(mid.names)} if mid is not None else {}
        for leg in spec.grounded:
            for k in range(4 * (leg - 1), 4 * leg):  # index into JOINT_NAMES and τ (16,)
                name = JOINT_NAMES[k]
                if name in solved:
                    js = solved[name]
                elif name in mid_col:
                    c = mid_col[name]
                    dth_m, ddth_m = mid.dtheta[:, c] / r, mid.ddtheta[:, c] / r  # motor side, midpoints
                    i_d = sol.dependent_current[:, c]
                    js = JointSeries(name=name, role="dependent", I_max=lim.I_max_support_A,
                                     theta_min=windows[name][0], theta_max=windows[name][1], theta=q[:, 7 + k],
                                     dtheta=v[:, 6 + k], ddtheta=a[:, 6 + k],
                                     u=motor.J_m * ddth_m + motor.B_m * dth_m, tau_load=mid.tau[:, c].copy(),
                                     current=i_d.copy(), voltage=motor.R_a * i_d + motor.K_b * dth_m)
                    if violation is None:
                        violation = tf_rule.dependent_violation(js, lim.V_max_V)
                else:
                    dth, ddth, tau = v[:, 6 + k], a[:, 6 + k], traj.tau[:, k]
                    ms = invert_motor(motor, r, dth[1:], ddth, drive_torque(tau, dth[1:], ctx.scenario.drive)[0])
                    js = JointSeries(name=name, role="dependent", I_max=lim.I_max_support_A,
                                     theta_min=windows[name][0], theta_max=windows[name][1], theta=q[:, 7 + k],
                                     dtheta=dth, ddtheta=ddth, u=ms.u, tau_load=tau, current=ms.current,
                                     voltage=ms.voltage)
                    if violation is None:
                        violation = tf_rule.dependent_violation(js, lim.V_max_V)
                res.joints.append(js)
                total += np.abs(js.current)
        reference = energy_only()  # the grid check's second plan: what its Joule loss and t_f rule need only
        for leg in LEGS:  # legs locked in the air ride with the platform: they must stay clear
            if leg in spec.grounded or reference:
                continue
            low = float(gripper_heights(ctx, q, leg).min())
            if low < -1e-6:
                raise InfeasibleError(
                    f"leg {leg}, locked in the air, is carried {-low:.4f} m into the surface by the platform's "
                    f"motion; lift it higher before this stage", stage=spec.name, leg=leg)
        if violation is None:
            violation = tf_rule.total_current_violation(total, lim.total_current_stage_A, t_f)
        # legs in the air ride locked on the platform: their motors hold them (static: i = r τ / K_m)
        locked = [name for leg in LEGS if leg not in spec.grounded for name in JOINT_NAMES[4 * (leg - 1):4 * leg]]
        if reference:
            account_stage(res, sol, motor, r, ctx.scenario.drive)
            return res, violation
        if locked:
            cols = [JOINT_NAMES.index(nm) for nm in locked]
            i_hold = r * holding_drive_torque(traj.tau[:, cols], ctx.scenario.drive) / motor.K_m
            res.holding_torque = traj.tau[:, cols]
            res.holding_current = i_hold
            res.holding_joule_energy_J = motor.R_a * res.integral(i_hold ** 2)  # Σ_j R_a i_j² Δt_j [J]
            check_stage_holding(res, locked, spec.grounded, lim)
        res.closure_residual_max = grip_drift(ctx, spec.grounded, state.q, q)
        account_stage(res, sol, motor, r, ctx.scenario.drive)
        label_windows(res, spec, independent, ctx.scenario.clearance.closure_margin_rad)
        return res, violation


def second_order_test(ctx: WalkContext, problem, load: SupportLoad, sol: StageSolution, build):  # type: ignore[no-untyped-def]
    """The ``[optimizer] second_order`` test of a support stage's KKT point (and with "escape" the escape
    to a lower local minimum): :func:`kamambare.optimise.second_order.check_and_escape`.  A lower point
    replaces ``sol`` only if the stage's own after-the-fact checks pass on it (``build``: the stage's
    assembly — the dependent joints' limits, the t_f rule, the locked legs' clearance and holding).
    Returns (solution, report or None where the test does not apply, build(solution) when it moved)."""
    mode = getattr(ctx.scenario.optimizer, "second_order", "escape")
    if mode == "off":
        return sol, None, None
    from ..optimise.second_order import SecondOrderReport, check_and_escape
    from .drive_solve import is_ideal_drive

    if not is_ideal_drive(ctx.scenario):
        return sol, _drive_check(ctx, problem, load, sol), None
    if sol.method != "coupled-sqp" or ctx.scenario.optimizer.formulation != "banded" or not sol.converged:
        rep = SecondOrderReport(mode=mode, verdict="not checked",
                                why=f"not a converged banded-SQP point (method {sol.method}, formulation "
                                    f"{ctx.scenario.optimizer.formulation}, converged {sol.converged})")
        return sol, rep, None
    kept: dict = {}

    def accept(cand):  # type: ignore[no-untyped-def]
        try:
            out = build(cand)
        except KamambareError as exc:
            return f"{type(exc).__name__}: {exc}"
        if out[0][1] is not None:
            return f"the t_f rule: {out[0][1]}"
        kept["out"] = out
        return None

    best, rep = check_and_escape(problem, load, sol, mode, accept=accept)
    return best, rep, kept.get("out")


def _drive_check(ctx: WalkContext, problem, load: SupportLoad, sol: StageSolution):  # type: ignore[no-untyped-def]
    """Under a drive model, with ``second_order = "check"``: the test only, on the drive's own objective at the accepted smoothing
    speed (the smooth drive load, its Hessian by central differences of its exact first derivatives:
    :func:`kamambare.optimise.second_order.fd_lagrangian_hessian`).  No escape: a lower point would have
    to be found again through the drive's continuation (kamambare.gait.drive_solve)."""

    from ..mechanics.drive import smooth_drive_load
    from ..optimise.second_order import SecondOrderReport, check_and_escape

    mode = ctx.scenario.optimizer.second_order
    if mode != "check":  # ("escape", the default: the drive's test costs stage I ≈ 25 s CPU; README)
        return SecondOrderReport(mode=mode, verdict="not checked",
                                 why='under the drive the test runs with second_order = "check" only (it costs '
                                     'stage I of the default ≈ 25 s CPU; there it found a minimum: README)')
    info = getattr(sol, "drive_info", None)
    if not sol.converged or info is None or ctx.scenario.optimizer.formulation != "banded":
        return SecondOrderReport(mode=mode, verdict="not checked", why="not a converged drive-model SQP point")
    drive = stage_drive(ctx.scenario, problem.name)
    smooth = smooth_drive_load(load, drive, float(info["smoothing_speed_rad_s"]), drive.torque_scale_Nm,
                               hessian="none", motor=problem.motor, dt=problem.step)
    try:
        _, rep = check_and_escape(problem, smooth, sol, "check", hessian="fd")
    except (np.linalg.LinAlgError, RuntimeError, ValueError) as exc:  # (a diagnostic: never the plan's failure)
        return SecondOrderReport(mode=mode, verdict="not checked", why=f"the test failed: {type(exc).__name__}: {exc}")
    rep.mode = mode
    rep.why = ("under the drive the test only (its Hessian by differences of the smooth drive load's "
               "derivatives; no escape)" + (f": {rep.why}" if rep.why else ""))
    return rep


def independent_candidates(ctx: WalkContext, grounded: Sequence[int]) -> list[tuple[str, str]] | None:
    """Pairs of the grounded legs' joints the optimiser may drive (None: all pairs).  Under
    the thesis's load path θ1 of a gripping leg is passive (table 6.1), so it cannot be one."""
    if ctx.contact.model != "thesis":
        return None
    names = [JOINT_NAMES[4 * (g - 1) + i] for g in grounded for i in (1, 2, 3)]
    return [(a, b) for i, a in enumerate(names) for b in names[i + 1:]]


def record_contact(res: StageResult, ctx: WalkContext, chain: SupportChain, lam: np.ndarray) -> None:
    """The stage's contact model, its grippers' wrenches (world frame, at A) and bounds."""
    res.contact_model = ctx.contact.model
    res.gripper_wrench = world_wrenches(lam, [G.rotation for G in chain.grip], chain.grounded)
    res.wrench_bounds = None
    if ctx.contact.model == "grasp":
        res.wrench_bounds = ctx.contact.bounds_dict()
        # the bounds' axes, world frame: rows n (outward normal), t1, t2 (bending about t1, t2)
        res.wrench_bounds["axes"] = {f"leg{leg}": (G.rotation @ normal_basis(G.rotation, ctx.normal).T).T.tolist()
                                     for leg, G in zip(chain.grounded, chain.grip)}


def grip_drift(ctx: WalkContext, grounded: Sequence[int], q_ref: np.ndarray, Q: np.ndarray) -> float:
    """The largest grip-pose error max_k ‖log6(ᵒM_A(q_ref)⁻¹ ᵒM_A(Q_k))‖∞ of the grounded
    legs over the configurations Q [m, rad]: an independent check (plain forward
    kinematics, not the chain's own residual) that the grips did not move.

    A grip frame's placement depends only on the coordinates of the joints on its path from the
    root (the free flyer's and its leg's): rows of Q equal in those are evaluated once — during a
    swing every row is (only the swinging leg moves), so one evaluation instead of N + 1, the same
    number."""
    model, data = ctx.model, ctx.data
    frames = [leg_index(model, leg).frame_A for leg in grounded]
    pin.framesForwardKinematics(model, data, q_ref)
    ref = [data.oMf[f].copy() for f in frames]
    worst = 0.0
    Q = np.asarray(Q, float)
    cols = sorted({iq for f in frames for j in model.supports[model.frames[f].parentJoint] if j > 0
                   for iq in range(model.joints[j].idx_q, model.joints[j].idx_q + model.joints[j].nq)})
    if len(Q):
        _, first = np.unique(Q[:, cols], axis=0, return_index=True)
        Q = Q[np.sort(first)]
    for q in Q:
        pin.forwardKinematics(model, data, q)  # (only the grounded legs' A frames are updated)
        for M, f in zip(ref, frames):
            worst = max(worst, float(np.max(np.abs(pin.log6(M.actInv(pin.updateFramePlacement(model, data, f))).vector))))
    return worst


def gripper_heights(ctx: WalkContext, Q: np.ndarray, leg: int) -> np.ndarray:
    """(K,) the height [m] of leg ``leg``'s gripper point A above the surface at K configurations
    (K, nq): what ``ctx.height(ctx.gripper_point(q, leg))`` gives for each, with the frame looked up
    once and only A's placement updated (not the robot's 51 frames) — the same numbers."""
    m, d = ctx.model, ctx.data
    f = leg_index(m, leg).frame_A
    out = np.empty(len(Q))
    for k, q in enumerate(Q):
        pin.forwardKinematics(m, d, q)
        out[k] = ctx.height(pin.updateFramePlacement(m, d, f).translation)
    return out
