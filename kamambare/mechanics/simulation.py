"""A plan replayed through Pinocchio's constrained dynamics (fig. 6.26's layer 4: joint
loops and motors on the real chain).

Plant (joint side; the rotor reflected through the gearbox, (5.6) with θ_m = θ / r):

    (M(q) + diag(J_m/r²)) q̈ + h(q, q̇) + (B_m/r²) q̇ = τ_cmd + J_cᵀ λ,   J_c q̈ + J̇_c q̇ = −Baumgarte
    τ_cmd = (K_m / r) i,   i = i_ff(t) + (r / K_m) τ_fb

on the free-flyer model with J_m/r² as ``model.armature`` and one
``RigidConstraintModel(CONTACT_6D)`` per gripping leg (frame ``leg{l}_A`` welded at
its grip pose), solved by ``constraintDynamics`` with ``ProximalSettings`` (a
proximal method: J_c may lose rank, as three level grips do).  All 16 motors are
driven: the moving joints by the plan's current, the holding ones (grounded legs of
a swing, legs locked in the air) by the plan's holding current.

Feedforward: the plan's ZOH input u_j (constant on (t_j, t_{j+1}]) plus r τ_load
linear between the samples (τ_load at t_0 taken as at t_1; the holding currents
linear likewise; under the drive model the moving joints' τ_load is the intervals'
midpoint values, ``DriveParams.at_midpoints``, and is interpolated between the midpoints).  Feedback: a joint PID per motor on the planned θ — between the
samples the exact ZOH motion of the rotor under u_j, J_m θ̈_m + B_m θ̇_m = u_j (the
plan's own model), holding joints at their start value — tuned to ``bandwidth``
[rad/s] on the reflected inertia.  RK4 at Δt / ``substeps``.  In a support stage
only the independent joints follow their own ZOH; the dependent ones follow the
closure (:class:`SupportChain` continuation at every step: a per-joint ZOH would
leave the manifold and the loops would fight the chain), and their rotor term of the
feedforward is (J_m θ̈ + B_m θ̇)/r² on that reference instead of u_j / r.

Reported per stage (:func:`simulate_stage`): the largest tracking error [rad], the
feedback's RMS share of the feedforward torque, the simulated gripper wrenches (at
t_1..t_N, world frame, at A) against the planned ones — where J_c loses rank (three
level grips) only their determined part: along ker J_cᵀ the rigid model leaves λ
free and the plan's choice is kept (``wrench_undetermined_dim``) — and the Joule
loss Σ R_a i² integrated over the fine steps against the plan's.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from ..errors import InputError
from ..robot.model import JOINT_NAMES, leg_index
from ..robot.params import MotorParams
from .closed_chain import SupportChain
from .drive import DriveParams, drive_torque
from .motor import zoh_intervals


@dataclass(frozen=True)
class SimulationSettings:
    """substeps: RK4 steps per plan interval (≥ 20); bandwidth [rad/s] of the joint
    PID; ki_factor: k_i = ki_factor · bandwidth · k_p; link_inertia [kg m²]: a bound on
    a joint's own link inertia added to the reflected rotor for the gains; the
    proximal solver's accuracy, μ and iterations; Baumgarte gains on the grips."""

    substeps: int = 20
    bandwidth: float = 5.0  # [rad/s]: 2 rad/s left 1.2e-3 rad on swing III (l=1); feedback stays < 0.1 % RMS
    ki_factor: float = 0.1
    link_inertia: float = 0.05
    accuracy: float = 1e-12
    mu: float = 1e-10
    max_iter: int = 30
    baumgarte_kp: float = 100.0
    baumgarte_kd: float = 20.0


@dataclass
class StagePlan:
    """What a stage of results.json commands: names (16,), per joint the reference θ, θ̇
    at t_0..t_N, the input u (N,) [N m motor side] and τ_load (N,) [N m] (zeros and the
    holding torque for holding joints), the grounded legs and the start state."""

    name: str
    t_f: float
    N: int
    grounded: tuple[int, ...]
    theta: np.ndarray  # (N+1, 16)
    dtheta: np.ndarray  # (N+1, 16)
    u: np.ndarray  # (N, 16)
    tau_load: np.ndarray  # (N, 16)
    q0: np.ndarray  # (23,)
    v0: np.ndarray  # (22,)
    planned_joule_J: float
    planned_wrench: dict
    independent: tuple[str, ...] = ()  # a support stage's independent joints
    #: (16,) joints whose τ_load[j] is interval j's midpoint value (the drive model's moving joints,
    #: DriveParams.at_midpoints); the others' are at t_j
    at_midpoints: np.ndarray | None = None
    #: (N,) Δt_j [s] of a graded grid (results.json ``dts``, kamambare.optimise.time_grid); None: t_f / N
    dts: np.ndarray | None = None


def stage_plan(s: dict[str, Any], motor: MotorParams, r: float, drive: DriveParams | None = None) -> StagePlan:
    """The commands of one results.json stage (see :class:`StagePlan`); ``drive``: the plan's
    (results.json ``drive``; None: the ideal one), through which a holding current
    i = r max(η_back, 0) τ / K_m gives the holding joint's torque τ back."""
    drive = DriveParams.ideal() if drive is None else drive
    N = int(s["N"])
    q = np.asarray(s["q"], float)
    v = np.asarray(s["v"], float)
    th = q[:, 7:].copy()
    dth = v[:, 6:].copy()
    u = np.zeros((N, 16))
    tl = np.zeros((N, 16))
    moving = {j["name"]: j for j in s["joints"]}
    for k, nm in enumerate(JOINT_NAMES):
        if nm in moving:
            j = moving[nm]
            th[:, k] = j["theta"]
            dth[:, k] = j["dtheta"]
            u[:, k] = j["u"]
            tl[:, k] = j["tau_load"]
    # held: every joint but the moving ones (and, in a swing, the swing leg's unplanned joints,
    # which keep their planned positions with no feedforward)
    legs = tuple(int(x) for x in s["legs"])
    held_leg = (lambda nm: True) if s["kind"] == "support" else \
        (lambda nm: not any(nm.startswith(f"leg{leg}_") for leg in legs))
    hold = [k for k, nm in enumerate(JOINT_NAMES) if nm not in moving and held_leg(nm)]
    if hold:
        hc = np.asarray(s.get("holding_current", np.zeros((N, len(hold)))), float)
        if hc.shape != (N, len(hold)):
            raise InputError(f"holding_current has shape {hc.shape}, expected {(N, len(hold))}", stage=s["name"])
        phi = max(drive.efficiency_driven, 0.0)  # a static hold through the drive: i = r φ τ / K_m
        if phi == 0.0:
            raise InputError("a self-locking drive (efficiency_driven <= 0) holds for no current: the holding "
                             "torques are not in the plan's currents, so the stage cannot be simulated", stage=s["name"])
        tl[:, hold] = hc * motor.K_m / (r * phi)
        th[:, hold] = q[0, 7 + np.array(hold)]
        dth[:, hold] = 0.0
    mid = np.array([drive.at_midpoints and nm in moving for nm in JOINT_NAMES])
    dts = None
    if s.get("dts") is not None:
        dts = np.asarray(s["dts"], float)
        if dts.shape != (N,) or not np.all(dts > 0):
            raise InputError(f"dts must be {N} positive interval lengths [s]", stage=s["name"])
    return StagePlan(s["name"], float(s["t_f"]), N, tuple(int(g) for g in s["grounded"]), th, dth, u, tl,
                     q[0].copy(), v[0].copy(),
                     float(s.get("joule_energy_J", 0.0)) + float(s.get("holding_joule_energy_J", 0.0)),
                     s.get("gripper_wrench") or {},
                     tuple(j["name"] for j in s["joints"] if j["role"] == "independent")
                     if s["kind"] == "support" else (), mid, dts)


class ConstrainedPlant:
    """The free-flyer model with the rotors as armature and the grips as 6D constraints.
    Build once per stage; :meth:`acceleration` allocates nothing but its result."""

    def __init__(self, model: pin.Model, grounded, q0: np.ndarray, motor: MotorParams, r: float,
                 settings: SimulationSettings) -> None:
        self.model = pin.Model(model)
        self.model.armature = np.r_[np.zeros(6), np.full(16, motor.J_m / r ** 2)]
        self.data = self.model.createData()
        self.damping = motor.B_m / r ** 2
        pin.framesForwardKinematics(self.model, self.data, q0)
        self.cmodels = pin.StdVec_RigidConstraintModel()
        self.frames = []
        self.grip_rot = []
        for leg in grounded:
            f = leg_index(self.model, leg).frame_A
            fr = self.model.frames[f]
            cm = pin.RigidConstraintModel(pin.ContactType.CONTACT_6D, self.model, fr.parentJoint, fr.placement,
                                          0, self.data.oMf[f].copy(), pin.ReferenceFrame.LOCAL)
            bp = cm.m_baumgarte_parameters
            bp.Kp = settings.baumgarte_kp
            bp.Kd = settings.baumgarte_kd
            cm.m_baumgarte_parameters = bp
            self.cmodels.append(cm)
            self.frames.append(f)
            self.grip_rot.append(self.data.oMf[f].rotation.copy())
        self.cdatas = pin.StdVec_RigidConstraintData()
        for cm in self.cmodels:
            self.cdatas.append(cm.createData())
        pin.initConstraintDynamics(self.model, self.data, self.cmodels, self.cdatas)
        self.prox = pin.ProximalSettings(settings.accuracy, settings.mu, settings.max_iter)

    def acceleration(self, q: np.ndarray, v: np.ndarray, tau_joint: np.ndarray) -> np.ndarray:
        """q̈ (22,) under joint torques τ (16,) [N m] (rotor damping subtracted here)."""
        tau = np.zeros(self.model.nv)
        tau[6:] = tau_joint - self.damping * v[6:]
        if len(self.cmodels):
            return pin.constraintDynamics(self.model, self.data, q, v, tau, self.cmodels, self.cdatas,
                                          self.prox).copy()
        return pin.aba(self.model, self.data, q, v, tau).copy()

    def wrenches_world(self, planned: np.ndarray | None = None, rtol: float = 1e-9) -> tuple[np.ndarray, int]:
        """(g, 6) the last call's grip wrenches on link 5, world frame, at A [N, N m],
        and the dimension of ker J_cᵀ.  Where J_c loses rank (three level grips: 17 of
        18) the rigid model does not determine λ along ker J_cᵀ: the proximal solver
        returns its least-norm λ there, so with ``planned`` (g, 6) world wrenches that
        component is taken from the plan (only the determined part is simulated)."""
        lam = np.asarray(self.data.lambda_c, float).copy()
        J = pin.getConstraintsJacobian(self.model, self.data, self.cmodels, self.cdatas)
        U, s, _ = np.linalg.svd(J)
        k = int(np.sum(s > rtol * s[0]))
        Z = U[:, k:]
        if planned is not None and Z.shape[1]:
            loc = np.concatenate([np.r_[R.T @ w[:3], R.T @ w[3:]] for R, w in zip(self.grip_rot, planned)])
            lam = lam + Z @ (Z.T @ (loc - lam))
        lam = lam.reshape(-1, 6)
        return np.array([np.r_[R @ w[:3], R @ w[3:]] for R, w in zip(self.grip_rot, lam)]), Z.shape[1]


def zoh_propagators(motor: MotorParams, h: float, substeps: int) -> np.ndarray:
    """(S, 2, 3): exp of [[A, b], [0, 0]] · k h, k = 0..S−1, for the rotor
    x = (θ_m, θ̇_m), ẋ = A x + b u, A = [[0, 1], [0, −B_m/J_m]], b = (0, 1/J_m): [A_d | B_d] of
    :func:`kamambare.mechanics.motor.zoh_intervals` (its closed form) for a step k h, the identity at k = 0."""
    out = np.zeros((substeps, 2, 3))
    out[0, :, :2] = np.eye(2)
    if substeps > 1:
        out[1:, :, :2], out[1:, :, 2] = zoh_intervals(motor, h * np.arange(1, substeps))
    return out


def simulate_stage(model: pin.Model, plan: StagePlan, motor: MotorParams, r: float,
                   settings: SimulationSettings = SimulationSettings(), ff_load_sign: float = 1.0,
                   drive: DriveParams | None = None) -> dict[str, Any]:
    """Replay one stage; the figures of the module text.  ``ff_load_sign`` = −1 flips the
    load term of the feedforward (for the test that shows the check can fail).  ``drive`` (None:
    the ideal one): the motors' current for the commanded joint torque τ is
    i = (r τ_rotor + r τ_drive(τ − τ_rotor, θ̇_ref))/K_m, the exact switching model of
    :func:`kamambare.mechanics.drive.drive_torque` on the load part at the reference speed (the
    plant itself is driven by τ: the gearbox changes what the motor pays, not what the joint gets)."""
    drive = DriveParams.ideal() if drive is None else drive
    if settings.substeps < 20:
        raise InputError(f"substeps must be >= 20 (a step of Δt/20 or finer), got {settings.substeps}")
    plant = ConstrainedPlant(model, plan.grounded, plan.q0, motor, r, settings)
    N, S = plan.N, int(settings.substeps)
    dt = plan.t_f / N
    h = dt / S
    dts = plan.dts
    graded = dts is not None  # each interval its own step h_j = Δt_j / S and its own propagators
    E_of: dict[float, np.ndarray] = {}
    inertia = motor.J_m / r ** 2 + settings.link_inertia
    kp = inertia * settings.bandwidth ** 2
    kd = 2.0 * inertia * settings.bandwidth
    ki = settings.ki_factor * settings.bandwidth * kp
    tl = np.vstack([plan.tau_load[:1], plan.tau_load])  # τ_load at t_0..t_N
    mid = np.zeros(16, bool) if plan.at_midpoints is None else np.asarray(plan.at_midpoints, bool)
    # the midpoint joints' τ_load at the intervals' midpoints, linear between them (flat past the ends)
    tm = np.vstack([plan.tau_load[:1], plan.tau_load, plan.tau_load[-1:]])  # at t_j − Δt/2, j = 0..N+1
    E = None if graded else zoh_propagators(motor, h, S)
    chain = None
    if plan.independent:
        chain = SupportChain(model, plan.grounded, plan.q0, plan.independent, stage=plan.name)
        ind = np.array([JOINT_NAMES.index(nm) for nm in plan.independent])
        dep = np.array([6 + k for g in plan.grounded for k in range(4 * (g - 1), 4 * g)
                        if JOINT_NAMES[k] not in plan.independent]) - 6
        q_ref = plan.q0.copy()
    q, v = plan.q0.copy(), plan.v0.copy()
    integ = np.zeros(16)
    m = plant.model
    err_max = 0.0
    err_joint = np.zeros(16)
    ff_sq = fb_sq = 0.0
    joule = 0.0
    wrench = np.zeros((N, len(plan.grounded), 6))
    undetermined = 0
    for j in range(N):
        if graded:
            h = float(dts[j]) / S
            E = E_of.get(h)
            if E is None:
                E = E_of[h] = zoh_propagators(motor, h, S)
        for k in range(S):
            s = k / S
            x = E[k] @ np.vstack([plan.theta[j] / r, plan.dtheta[j] / r, plan.u[j]])  # (2, 16) motor side
            th_ref, dth_ref = r * x[0], r * x[1]
            rotor = plan.u[j] / r
            if chain is not None:  # the dependents on the closure
                ddth_ind = r * (plan.u[j, ind] - motor.B_m * x[1, ind]) / motor.J_m
                q_ref = chain.continue_to(q_ref, th_ref[ind])
                v_ref = chain.velocity(q_ref, dth_ref[ind])
                a_ref = chain.acceleration(q_ref, v_ref, ddth_ind)
                th_ref[dep], dth_ref[dep] = q_ref[7 + dep], v_ref[6 + dep]
                rotor = rotor.copy()
                rotor[dep] = (motor.J_m * a_ref[6 + dep] + motor.B_m * v_ref[6 + dep]) / r ** 2
            load = (1 - s) * tl[j] + s * tl[j + 1]
            if mid.any():
                if not graded:
                    lm = tm[j] + (s + 0.5) * (tm[j + 1] - tm[j]) if s < 0.5 else \
                        tm[j + 1] + (s - 0.5) * (tm[j + 2] - tm[j + 1])
                else:  # linear in time between the midpoints of intervals of their own lengths
                    dp = float(dts[j - 1]) if j > 0 else float(dts[0])
                    dn = float(dts[j + 1]) if j + 1 < N else float(dts[-1])
                    dj = float(dts[j])
                    lm = tm[j] + (0.5 * dp + s * dj) / (0.5 * (dp + dj)) * (tm[j + 1] - tm[j]) if s < 0.5 else \
                        tm[j + 1] + (s - 0.5) * dj / (0.5 * (dj + dn)) * (tm[j + 2] - tm[j + 1])
                load = np.where(mid, lm, load)
            tau_ff = rotor + ff_load_sign * load
            e = th_ref - q[7:]
            tau_fb = kp * e + kd * (dth_ref - v[6:]) + ki * integ
            tau = tau_ff + tau_fb  # held over the step (the controller's sample-and-hold)
            err_max = max(err_max, float(np.abs(e).max()))
            np.maximum(err_joint, np.abs(e), out=err_joint)
            ff_sq += float(tau_ff @ tau_ff)
            fb_sq += float(tau_fb @ tau_fb)
            if drive.torque_is_ideal:
                i = r * tau / motor.K_m
            else:  # the rotor's own torque in front of the gearbox, the rest through it, switched on the
                # reference speed: the plant has no static friction, so its micro-motions under feedback
                # (≈1e-3 rad/s where the plan holds) are not a gear train's slip
                i = r * (rotor + drive_torque(tau - rotor, dth_ref, drive)[0]) / motor.K_m
            joule += motor.R_a * float(i @ i) * h
            # RK4 on the manifold (increments in the tangent space)
            a1 = plant.acceleration(q, v, tau)
            q2 = pin.integrate(m, q, 0.5 * h * v)
            v2 = v + 0.5 * h * a1
            a2 = plant.acceleration(q2, v2, tau)
            q3 = pin.integrate(m, q, 0.5 * h * v2)
            v3 = v + 0.5 * h * a2
            a3 = plant.acceleration(q3, v3, tau)
            q4 = pin.integrate(m, q, h * v3)
            v4 = v + h * a3
            a4 = plant.acceleration(q4, v4, tau)
            q = pin.integrate(m, q, h / 6 * (v + 2 * v2 + 2 * v3 + v4))
            v = v + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
            integ += h * e
        # the grips' wrenches at t_{j+1} (the sample the plan reports)
        if len(plan.grounded):
            plant.acceleration(q, v, tau)
            planned = None
            if all(f"leg{g}" in plan.planned_wrench for g in plan.grounded):
                planned = np.array([plan.planned_wrench[f"leg{g}"][j] for g in plan.grounded], float)
            wrench[j], undetermined = plant.wrenches_world(planned)
    err_max = max(err_max, float(np.abs(plan.theta[-1] - q[7:]).max()))
    sim_w = {f"leg{leg}": wrench[:, c] for c, leg in enumerate(plan.grounded)}
    diff = 0.0
    for leg, w in sim_w.items():
        if leg in plan.planned_wrench:
            diff = max(diff, float(np.abs(w - np.asarray(plan.planned_wrench[leg], float)).max()))
    return {
        "name": plan.name,
        "tracking_error_max_rad": err_max,
        "tracking_error_by_joint_rad": dict(zip(JOINT_NAMES, err_joint.tolist())),
        "feedback_rms_share": float(np.sqrt(fb_sq / max(ff_sq, 1e-300))),
        "joule_simulated_J": joule,
        "joule_planned_J": plan.planned_joule_J,
        "joule_relative_difference": (joule - plan.planned_joule_J) / plan.planned_joule_J
        if plan.planned_joule_J > 0 else None,
        "gripper_wrench": {k: w.tolist() for k, w in sim_w.items()},
        "wrench_difference_max": diff,
        "wrench_undetermined_dim": int(undetermined),
        "steps": N * S,
        "step_s": h if not graded else float(dts.min()) / S,
    }
