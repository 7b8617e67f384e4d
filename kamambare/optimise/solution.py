"""What a solved stage holds (:class:`StageSolution`), its energy figures, and the
motion and currents rebuilt from the QP variables (shared by the fixed point, the
certificate and the coupled SQP)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import ClosureError, JointLimitError, SingularityError
from ..mechanics.loads import StageLoad, dependent_currents
from ..robot.params import Battery
from .qp import JointQPMatrices, StageProblem
from .stage_result import JointSeries


@dataclass(frozen=True)
class StageEnergy:
    """Energy figures of a stage's moving motors (§6.5, table 6.4): all of them, the
    independent joints' and a closed chain's dependent joints'.

    joule_J: Σ_b Σ_j R_a i_bj² Δt [J].  net_electrical_J: Σ V_a i_a Δt [J]
    (what the battery delivers net, regeneration counted negative).
    charge_Ah: Σ |i_a| Δt / 3600 [A h]; battery_share: charge / capacity.
    peak_current: max_j |i_bj| per motor [A]; peak_total: max_j Σ_b |i_bj| [A].
    """

    joule_J: float
    net_electrical_J: float
    charge_Ah: float
    battery_share: float
    peak_current: tuple[float, ...]
    peak_total: float


def stage_energy(current: np.ndarray, voltage: np.ndarray, dt: float, R_a: float,
                 battery: Battery = Battery()) -> StageEnergy:
    """Energy, charge and peaks from (N, n) currents [A] and voltages [V] on the grid."""
    i = np.asarray(current, float)
    V = np.asarray(voltage, float)
    if i.ndim == 1:
        i, V = i[:, None], V[:, None]
    if np.ndim(dt) == 1:  # a graded grid: dt = Δt_j (N,) [s] (kamambare.optimise.time_grid)
        d = np.asarray(dt, float)[:, None]
        charge = float((np.abs(i) * d).sum() / 3600.0)
        joule, net = float(R_a * (i**2 * d).sum()), float((V * i * d).sum())
    else:
        charge = float(np.abs(i).sum() * dt / 3600.0)
        joule, net = float(R_a * (i**2).sum() * dt), float((V * i).sum() * dt)
    return StageEnergy(
        joule_J=joule,
        net_electrical_J=net,
        charge_Ah=charge,
        battery_share=charge / battery.capacity_Ah,
        peak_current=tuple(float(x) for x in np.abs(i).max(axis=0)),
        peak_total=float(np.abs(i).sum(axis=1).max()),
    )


@dataclass
class StageSolution:
    """A planned stage: joint-side motion, motor-side series, and how it was found.

    u (N, n) net rotor torque [N m] motor side; theta, dtheta (N+1, n) joint
    side at t_0..t_N [rad, rad/s]; ddtheta, tau, current, voltage (N, n) at
    t_1..t_N [rad/s², N m joint side, A, V].  residual_history: ‖T^k − T^(k−1)‖∞
    [N m] (fixed point) or the step/KKT measure (coupled).  lipschitz_bound: the
    thesis's α (Frobenius norm of the Jacobian of T → f(T)) at the solution;
    spectral_radius: of that Jacobian; observed_ratio: from the residuals.
    """

    problem: StageProblem
    u: np.ndarray
    theta: np.ndarray
    dtheta: np.ndarray
    ddtheta: np.ndarray
    tau: np.ndarray
    current: np.ndarray
    voltage: np.ndarray
    iterations: int
    residual_history: list[float]
    converged: bool
    method: str
    energy: StageEnergy
    lipschitz_bound: float = float("nan")
    lipschitz_sampled_max: float = float("nan")
    spectral_radius: float = float("nan")
    observed_ratio: float = float("nan")
    t_proc_s: float = 0.0
    fixed_point_energy: StageEnergy | None = None
    coupled_energy: StageEnergy | None = None
    fixed_point_info: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    #: a closed chain's dependent joints and their motor currents (N, m) [A] (in ``energy``)
    dependent_names: tuple[str, ...] = ()
    dependent_current: np.ndarray | None = None

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self.problem.joint_names

    @property
    def w(self) -> np.ndarray:
        """(N, n) the QP variable u / K_m [A]."""
        return self.u / self.problem.motor.K_m


def evaluate_load(load: StageLoad, theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray,
                  derivatives: bool = False):  # type: ignore[no-untyped-def]
    """(τ (N, n), (∂τ/∂θ, ∂τ/∂θ̇, ∂τ/∂θ̈) or None, the dependent joints' series or None) in one
    pass where the load allows it.  A closed chain's load (``with_dependent`` / ``load``)
    also gives its dependent joints (:class:`kamambare.mechanics.loads.DependentSeries`,
    with derivatives when ``derivatives``): their motors count in the stage's objective."""
    both = getattr(load, "load", None) if derivatives else None
    if both is not None:
        ls = both(theta, dtheta, ddtheta)
        return ls.tau, (ls.dtau_dq, ls.dtau_dv, ls.dtau_da), getattr(ls, "dependent", None)
    wd = getattr(load, "with_dependent", None)
    if wd is not None:
        tau, dep = wd(theta, dtheta, ddtheta)
        return tau, None, dep
    return load.torques(theta, dtheta, ddtheta), None, None


#: What a load raises at a point outside its domain: a closed chain's configuration off the
#: closure, at a singularity of its dependent block, or past a dependent joint's range.
OUTSIDE_DOMAIN = (ClosureError, JointLimitError, SingularityError)


def trial_point(evaluate, *args, **kwargs):  # type: ignore[no-untyped-def]
    """A line search's trial point, ``evaluate(*args, **kwargs)``, or None where the load is not defined there
    (:data:`OUTSIDE_DOMAIN`): a rejected trial, so the step is shortened (both SQPs' line search).
    The iterate itself was evaluated, so a short enough step is inside the domain again.  Seen on
    the turn-90 example's first stroke: the SQP run from the converged fixed point (to report the
    coupled energy beside it) crept towards the singular closure, a trial at α = 1/8 had
    cond(J_dep) = 7.4e8, and the SingularityError it raised failed a stage whose plan was ready."""
    try:
        return evaluate(*args, **kwargs)
    except OUTSIDE_DOMAIN:
        return None


def trajectory_from_w(mats: list[JointQPMatrices], W: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joint-side θ, θ̇ (N+1, n) and θ̈ (N, n) from the per-joint variables W (N, n)."""
    N = mats[0].N
    n = len(mats)
    th = np.empty((N + 1, n))
    dth = np.empty((N + 1, n))
    ddth = np.empty((N, n))
    for b, m in enumerate(mats):
        th[0, b] = m.spec.theta0
        dth[0, b] = 0.0
        th[1:, b] = m.Sth @ W[:, b] + m.sth
        dth[1:, b] = m.Sdth @ W[:, b] + m.sdth
        ddth[:, b] = m.Sddth @ W[:, b] + m.sddth
    return th, dth, ddth


def assemble_solution(problem: StageProblem, mats: list[JointQPMatrices], W: np.ndarray,
                      load: StageLoad, **info: object) -> StageSolution:
    """Build a StageSolution from the variables W (N, n) [A]: τ recomputed from the motion
    (re-integrated by the ZOH recursion when ``mats`` is a banded stage, O(N)).

    ``energy`` counts every motor of the stage: the independent joints' and, for a closed
    chain, the dependent joints' (``dependent_current``, from the load's dependent series by
    :func:`kamambare.mechanics.loads.dependent_currents`) — the basis the stage reports."""
    motor = problem.motor
    th, dth, ddth = mats.trajectory(W) if hasattr(mats, "trajectory") else trajectory_from_w(mats, W)
    tau, _, dep = evaluate_load(load, th[1:], dth[1:], ddth)
    u = motor.K_m * W
    current = (u + problem.r * tau) / motor.K_m
    voltage = motor.R_a * current + motor.K_b * dth[1:] / problem.r
    i_all, V_all = current, voltage
    dep_i = None
    if dep is not None and len(dep.names):
        dep_i, dep_V, _ = dependent_currents(dep, motor, problem.r)
        i_all, V_all = np.hstack([current, dep_i]), np.hstack([voltage, dep_V])
    energy = stage_energy(i_all, V_all, problem.step, motor.R_a)
    sol = StageSolution(problem=problem, u=u, theta=th, dtheta=dth, ddtheta=ddth, tau=tau,
                        current=current, voltage=voltage, energy=energy, **info)  # type: ignore[arg-type]
    if dep_i is not None:
        sol.dependent_names = tuple(dep.names)
        sol.dependent_current = dep_i
    return sol



def to_joint_series(solution: StageSolution) -> list:
    """The solution's independent joints as :class:`kamambare.optimise.stage_result.JointSeries`."""
    out = []
    for b, js in enumerate(solution.problem.joints):
        out.append(JointSeries(
            name=js.name, role="independent", I_max=js.I_max, theta_min=js.theta_min,
            theta_max=js.theta_max, theta=solution.theta[:, b].copy(), dtheta=solution.dtheta[:, b].copy(),
            ddtheta=solution.ddtheta[:, b].copy(), u=solution.u[:, b].copy(),
            tau_load=solution.tau[:, b].copy(), current=solution.current[:, b].copy(),
            voltage=solution.voltage[:, b].copy(),
        ))
    return out
