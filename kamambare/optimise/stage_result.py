"""What planning one stage of the gait produces: the data behind results.json.

Time grid (the optimiser's convention, used by every series): N intervals of
Δt = t_f / N; u_j constant on [t_(j-1), t_j); positions and velocities at
t_0..t_N (N+1 samples); accelerations, load torques, u, currents and voltages
at t_1..t_N (N samples), taken at t_j as the left limit under u_j.

Joint-side angles [rad], joint-side load torques [N m]; motor-side net torque
u [N m], armature current [A] and voltage [V].
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from .time_grid import UNIFORM, TimeGrid

StageKind = Literal["support", "swing"]
JointRole = Literal["independent", "dependent"]


@dataclass
class JointSeries:
    """One moving joint's planned motion and its motor's electrical series."""

    name: str  # e.g. "leg3_q2"
    role: JointRole
    I_max: float  # [A]
    theta_min: float  # joint-side window [rad]
    theta_max: float
    theta: np.ndarray  # (N+1,) joint angle [rad]
    dtheta: np.ndarray  # (N+1,) [rad/s]
    ddtheta: np.ndarray  # (N,) left limits at t_1..t_N [rad/s²]
    u: np.ndarray  # (N,) net rotor torque J_m θ̈_m + B_m θ̇_m [N m], motor side
    tau_load: np.ndarray  # (N,) joint-side load torque τ [N m]
    current: np.ndarray  # (N,) i_a [A]
    voltage: np.ndarray  # (N,) V_a [V]
    tau_drive: np.ndarray | None = None  # (N,) joint-side torque the drive supplies (kamambare.mechanics.drive) [N m]


@dataclass
class StageResult:
    """One planned stage (a support stage or one leg's swing)."""

    name: str  # e.g. "I", "II (l=2)"
    kind: StageKind
    legs: tuple[int, ...]  # the legs that move (support: the grounded ones carrying P)
    grounded: tuple[int, ...]  # the legs gripping the surface during the stage
    method: str  # "fixed-point" or the safeguarded method's name
    t_f: float  # [s], after any extension
    N: int
    t_f_extensions: list[dict] = field(default_factory=list)  # each {"t_f": .., "reason": ..}
    iterations: int = 0
    converged: bool = False
    residual_history: list[float] = field(default_factory=list)  # ‖T^k − T^(k−1)‖∞ [N m], or the SQP's steps
    lipschitz_bound: float = float("nan")  # α of (5.75) (Frobenius) at the loop's last iterate, or at T⁰ when not run
    spectral_radius: float = float("nan")
    t_proc_s: float = 0.0
    q: np.ndarray | None = None  # (N+1, 23) Pinocchio configurations
    v: np.ndarray | None = None  # (N+1, 22)
    a: np.ndarray | None = None  # (N, 22) left limits at t_1..t_N
    joints: list[JointSeries] = field(default_factory=list)
    holding_torque: np.ndarray | None = None  # (N, n_hold) grounded legs during a swing
    holding_current: np.ndarray | None = None
    holding_joule_energy_J: float = 0.0
    closure_residual_max: float = 0.0  # [m] / [rad] max over samples
    fixed_point_joule_energy_J: float | None = None  # when both methods ran
    coupled_joule_energy_J: float | None = None
    notes: list[str] = field(default_factory=list)
    # the stage's books (kamambare.gait.accounting): energy balance per motor [J], the battery's
    # side through the drive, active-constraint counts, and the constraints the optimiser used
    energy_balance: dict | None = None
    battery: dict | None = None
    active_constraints: dict | None = None
    constraints: dict | None = None
    grid_error_estimate: dict | None = None  # see kamambare.gait.grid
    #: grid = "adaptive": how the stage's grid was derived (kamambare.gait.grid.adaptive_grid)
    grid_adaptive: dict | None = None
    #: a twin stage planned from another's plans and verified (kamambare.gait.twin): {"of", "plans", "what"}
    twin: dict | None = None
    # the contact model of the gripping legs (mechanics.contact) and their wrenches
    contact_model: str = "weld"
    gripper_wrench: dict | None = None  # {"leg1": (N, 6) [N, N m] at A, world frame, t_1..t_N}
    wrench_bounds: dict | None = None  # the [contact] bounds ("grasp"), else None
    #: the time grid (kamambare.optimise.time_grid): uniform (Δt = t_f / N) or graded
    grid: TimeGrid = UNIFORM

    @property
    def uniform(self) -> bool:
        return self.grid.uniform

    @property
    def dt(self) -> float:
        """Δt = t_f / N [s] of a uniform grid; a graded grid has no one Δt (use :attr:`dts`)."""
        if not self.grid.uniform:
            raise ValueError(f"stage {self.name!r} has a graded time grid: use dts, not dt")
        return self.t_f / self.N

    @property
    def dts(self) -> np.ndarray:
        """Δt_j [s], j = 1..N."""
        return self.grid.dts(self.t_f, self.N)

    @property
    def step(self) -> float | np.ndarray:
        """The scalar Δt of a uniform grid, the (N,) Δt_j of a graded one."""
        return self.dt if self.grid.uniform else self.dts

    @property
    def times(self) -> np.ndarray:
        """t_0..t_N [s]."""
        return self.grid.times(self.t_f, self.N)

    def integral(self, values: np.ndarray) -> float:
        """Σ_j values_j Δt_j over the intervals (values (N, ...), summed over every axis)."""
        v = np.asarray(values, float)
        if self.grid.uniform:
            return float(v.sum() * self.dt)
        return float((v * self.dts.reshape((-1,) + (1,) * (v.ndim - 1))).sum())
