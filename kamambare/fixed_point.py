"""The thesis's outer loop (§5.3, figs. 5.3–5.4) and what a solved stage holds.

Fixed point T = f(T) on the stacked joint-side load torques T (N, n):

    T⁰ = 0;  for k = 1, 2, ...:
        each joint's QP with T^(k−1)  →  U_b                    (5.29)–(5.37)
        integrate the motors (exact ZOH) → θ, θ̇, θ̈ joint side   (5.68)–(5.71)
        T^k = load.torques(θ(t_j), θ̇(t_j), θ̈(t_j⁻))            (5.16), (5.72)
        stop when ‖T^k − T^(k−1)‖∞ ≤ ξ                         (5.40)

The reported trajectory is the one of the last QPs (built with T^(k−1)) and
the reported τ = T^k is recomputed from it, so the stage is self-consistent:
the dynamics of the reported trajectory give the reported τ exactly, and the
QP that produced it used a τ within ξ of it.  Currents are i = (u + r τ)/K_m
with the reported τ.

A fixed point is an equilibrium of per-joint problems, not the optimum of the
coupled problem (see :mod:`kamambare.coupled`).  Whether the map contracts is
decided by numbers the thesis does not give (J_m above all); the certificate
(:mod:`kamambare.certificate`) reports it, and a stage that does not converge
is never called converged.
"""

from __future__ import annotations

import contextlib
import ctypes
import glob
import os
import time
from dataclasses import dataclass, field
from typing import Iterator

import numpy as np

from .errors import InputError
from .loads import StageLoad
from .params import Battery
from .qp import (JointQP, JointQPMatrices, QPSolution, StageProblem, build_stage_qps, enforce_equalities,
                 polish_active_set)


def _openblas_handles() -> list[tuple[ctypes.CDLL, str]]:
    """numpy's and scipy's bundled OpenBLAS libraries (already loaded), with their symbol prefix."""
    import numpy as _np
    import scipy as _sp

    out = []
    for pkg in (_np, _sp):
        libdir = os.path.join(os.path.dirname(os.path.dirname(pkg.__file__)), pkg.__name__ + ".libs")
        for path in glob.glob(os.path.join(libdir, "libscipy_openblas*.so*")):
            try:
                lib = ctypes.CDLL(path)
            except OSError:
                continue
            for prefix in ("scipy_openblas_", "openblas_"):
                for suffix in ("64_", "_64_", ""):
                    name = f"{prefix}set_num_threads{suffix}"
                    if hasattr(lib, name) and hasattr(lib, f"{prefix}get_num_threads{suffix}"):
                        out.append((lib, f"{prefix}%s_num_threads{suffix}"))
                        break
                else:
                    continue
                break
    return out


_BLAS: list[tuple[ctypes.CDLL, str]] | None = None


@contextlib.contextmanager
def single_thread_blas() -> Iterator[None]:
    """Run the block with one BLAS thread (restored after).

    The stage's matrices are small (≤ a few hundred): on a shared 2-core
    machine a multi-threaded OpenBLAS is up to 30× slower on them under load.
    """
    global _BLAS
    if _BLAS is None:
        try:
            _BLAS = _openblas_handles()
        except Exception:  # pragma: no cover - no bundled OpenBLAS: nothing to do
            _BLAS = []
    saved = []
    for lib, pattern in _BLAS:
        saved.append(int(getattr(lib, pattern % "get")()))
        getattr(lib, pattern % "set")(1)
    try:
        yield
    finally:
        for (lib, pattern), n in zip(_BLAS, saved):
            getattr(lib, pattern % "set")(n)


@dataclass(frozen=True)
class StageEnergy:
    """Energy figures of a stage's moving motors (§6.5, table 6.4).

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
    charge = float(np.abs(i).sum() * dt / 3600.0)
    return StageEnergy(
        joule_J=float(R_a * (i**2).sum() * dt),
        net_electrical_J=float((V * i).sum() * dt),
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

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self.problem.joint_names

    @property
    def w(self) -> np.ndarray:
        """(N, n) the QP variable u / K_m [A]."""
        return self.u / self.problem.motor.K_m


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
    """Build a StageSolution from the variables W (N, n) [A]: τ recomputed from the motion."""
    motor = problem.motor
    th, dth, ddth = trajectory_from_w(mats, W)
    tau = load.torques(th[1:], dth[1:], ddth)
    u = motor.K_m * W
    current = (u + problem.r * tau) / motor.K_m
    voltage = motor.R_a * current + motor.K_b * dth[1:] / problem.r
    energy = stage_energy(current, voltage, problem.dt, motor.R_a)
    return StageSolution(problem=problem, u=u, theta=th, dtheta=dth, ddtheta=ddth, tau=tau,
                         current=current, voltage=voltage, energy=energy, **info)  # type: ignore[arg-type]


@dataclass
class FixedPointRun:
    """Raw outcome of the iteration (the solution is built from it)."""

    W: np.ndarray  # (N, n) last QP solutions
    T_used: np.ndarray  # the T^(k−1) those QPs used
    T_new: np.ndarray  # T^k from their motion
    residuals: list[float]
    converged: bool
    reason: str
    qp_solutions: list[QPSolution]


def iterate(problem: StageProblem, load: StageLoad, mats: list[JointQPMatrices], qps: list[JointQP],
            xi: float = 1e-7, max_iterations: int = 100, patience: int = 15,
            T0: np.ndarray | None = None) -> FixedPointRun:
    """Run the thesis's outer loop from T⁰ (default 0).

    Stops when ‖T^k − T^(k−1)‖∞ ≤ ξ (converged), at max_iterations, when the
    residual is non-finite or above 1e6 N m (diverged), or when it has not
    improved on its best for ``patience`` iterations (stalled/oscillating).
    QP infeasibility raises LimitsError (from the QP).
    """
    if tuple(load.joint_names) != problem.joint_names:
        raise InputError(f"load joints {load.joint_names} differ from the stage's {problem.joint_names}",
                         stage=problem.name)
    N, n = problem.N, len(problem.joints)
    T = np.zeros((N, n)) if T0 is None else np.array(T0, dtype=float)
    W = np.empty((N, n))
    residuals: list[float] = []
    best = np.inf
    since_best = 0
    reason = "max_iterations"
    converged = False
    sols: list[QPSolution] = []
    T_new = T
    T_used = T
    for _ in range(max_iterations):
        sols = [qp.solve(T[:, b], polish=False) for b, qp in enumerate(qps)]
        T_used = T
        for b, s in enumerate(sols):
            W[:, b] = s.w
        th, dth, ddth = trajectory_from_w(mats, W)
        T_new = load.torques(th[1:], dth[1:], ddth)
        res = float(np.abs(T_new - T).max()) if np.all(np.isfinite(T_new)) else float("inf")
        residuals.append(res)
        if res <= xi:
            converged, reason = True, "converged"
            break
        if not np.isfinite(res) or res > 1e6:
            reason = "diverged"
            break
        if res < best:
            best, since_best = res, 0
        else:
            since_best += 1
            if since_best >= patience:
                reason = "stalled"
                break
        T = T_new
    # polish the reported QP solutions (exact KKT on their active sets)
    for b, (m, sol) in enumerate(zip(mats, sols)):
        pol = polish_active_set(m, m.c_of(T_used[:, b]), sol)
        if pol is not None:
            sols[b] = pol
            W[:, b] = pol.w
        W[:, b] = enforce_equalities(m, W[:, b])
    if sols:
        th, dth, ddth = trajectory_from_w(mats, W)
        T_new = load.torques(th[1:], dth[1:], ddth)
    return FixedPointRun(W.copy(), T_used.copy(), T_new.copy(), residuals, converged, reason, sols)


def observed_ratio(residuals: list[float], tail: int = 5) -> float:
    """Median of r_(k+1)/r_k over the last ``tail`` steps (the empirical contraction)."""
    r = np.asarray(residuals, float)
    r = r[np.isfinite(r) & (r > 0)]
    if r.size < 3:
        return float("nan")
    ratios = r[1:] / r[:-1]
    return float(np.median(ratios[-tail:]))


Built = tuple  # (list[JointQPMatrices], list[JointQP]): a stage's QPs from build_stage_qps


def solve_fixed_point(problem: StageProblem, load: StageLoad, xi: float = 1e-7,
                      max_iterations: int = 100, certify: bool = True,
                      certificate_samples: int = 0, built: Built | None = None) -> StageSolution:
    """The thesis's method for one stage; returns a solution with ``converged`` set honestly.

    With ``certify`` the Jacobian of T → f(T) at the solution gives
    lipschitz_bound (α, Frobenius) and spectral_radius (see certificate.py);
    ``certificate_samples`` > 0 also evaluates α at sampled points around it.
    ``built``: the stage's QPs when the caller has them (else they are built here).
    """
    with single_thread_blas():
        return _solve_fixed_point(problem, load, xi, max_iterations, certify, certificate_samples, built)


def _solve_fixed_point(problem: StageProblem, load: StageLoad, xi: float, max_iterations: int,
                       certify: bool, certificate_samples: int, built: Built | None) -> StageSolution:
    t0 = time.perf_counter()
    mats, qps = build_stage_qps(problem) if built is None else built
    run = iterate(problem, load, mats, qps, xi=xi, max_iterations=max_iterations)
    sol = assemble_solution(problem, mats, run.W, load, iterations=len(run.residuals),
                            residual_history=run.residuals, converged=run.converged,
                            method="fixed-point")
    sol.observed_ratio = observed_ratio(run.residuals)
    sol.fixed_point_info = {"reason": run.reason}
    if certify and np.all(np.isfinite(run.T_used)) and run.reason != "diverged":
        from .certificate import certify_stage

        cert = certify_stage(mats, qps, load, run.T_used, samples=certificate_samples)
        sol.lipschitz_bound = cert.frobenius
        sol.spectral_radius = cert.spectral_radius
        sol.lipschitz_sampled_max = cert.frobenius_sampled_max
    if not run.converged:
        sol.notes.append(f"fixed point {run.reason} after {len(run.residuals)} iterations, "
                         f"last residual {run.residuals[-1]:.3g} N m")
    sol.fixed_point_energy = sol.energy
    sol.t_proc_s = time.perf_counter() - t0
    return sol


def start_check(problem: StageProblem, load: StageLoad, built: Built | None = None):  # -> certificate.StartCheck
    """§6.4's precondition for ``problem``: α and ρ of 𝔍_f at T⁰ = 0, the loop's first iterate
    (``built``: the stage's QPs when the caller has them)."""
    from .certificate import check_at_start

    with single_thread_blas():
        mats, qps = build_stage_qps(problem) if built is None else built
        return check_at_start(mats, qps, load, np.zeros((problem.N, len(problem.joints))))


def to_joint_series(solution: StageSolution) -> list:
    """The solution's independent joints as :class:`kamambare.stage_result.JointSeries`."""
    from .stage_result import JointSeries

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
