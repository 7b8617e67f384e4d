"""DC motor + gearbox of one joint, armature inductance neglected (thesis §5.2).

Model (motor side unless said otherwise; SI units):

* rotor state x_m = [θ_m, θ̇_m]  [rad, rad/s];
* J_m θ̈_m + B_m θ̇_m = u,  with u = τ_m − r τ  the *net* rotor torque [N m]
  (5.6), (5.7), (5.11)–(5.15);  τ_m = K_m i_a  (5.3);
* i_a = τ_m / K_m = (u + r τ) / K_m  [A]   (from (5.12); the printed (5.23)
  has the sign of r τ wrong, see docs/errata);
* V_a = R_a i_a + K_b θ̇_m  [V]  ((5.8) prints K_b θ_m: the dot is missing);
* θ = r θ_m  joint side, r = 1/719 (joint/motor).  τ is the joint-side load.

Time grid (one convention everywhere): N intervals of Δt = t_f/N (or graded,
Δt_j of :mod:`kamambare.optimise.time_grid`, each interval its own ZOH); u_j is
constant on [t_(j−1), t_j), j = 1..N; θ_m, θ̇_m are sampled at t_0..t_N;
θ̈_m(t_j⁻) = (u_j − B_m θ̇_m(t_j)) / J_m is the left limit at t_j under u_j.

Exact zero-order hold (5.24)–(5.28): x_j = A_d x_(j−1) + B_d u_j with
[A_d B_d; 0 1] = expm([Ā B̄; 0 0] Δt).  Stacked over the grid,
θ_m(t_1..t_N) = F U + f x_0 and θ̇_m(t_1..t_N) = G U + g x_0, where F, G are
lower-triangular Toeplitz matrices of the Markov parameters C A_d^(j−k) B_d.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..robot.params import MotorParams


def continuous_matrices(motor: MotorParams) -> tuple[np.ndarray, np.ndarray]:
    """Ā (2x2) and B̄ (2,) of (5.13)–(5.14): ẋ_m = Ā x_m + B̄ u (motor side)."""
    _check_motor(motor)
    A = np.array([[0.0, 1.0], [0.0, -motor.B_m / motor.J_m]])
    B = np.array([0.0, 1.0 / motor.J_m])
    return A, B


def zoh(motor: MotorParams, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation: (A_d (2x2), B_d (2,)) for step dt [s].

    The closed form of expm([[Ā, B̄], [0, 0]] dt) for Ā = [[0, 1], [0, −a]], B̄ = [0, 1/J_m],
    a = B_m/J_m [1/s], x = a dt:

        A_d = [[1, dt φ₁(x)], [0, e^(−x)]],   B_d = [dt² φ₂(x), dt φ₁(x)] / J_m,
        φ₁(x) = (1 − e^(−x))/x,   φ₂(x) = (x − 1 + e^(−x))/x²

    (φ₁ → 1, φ₂ → 1/2 as x → 0: B_m = 0 is the double integrator): :func:`zoh_intervals` for
    one step.  A closed form rather than scipy's expm: the same to round-off
    (``tests/mechanics/test_motor.py`` checks it against expm and against integration), and no
    BLAS call, which with a multi-threaded BLAS cost ≈ 7.7 ms a 3 × 3 expm against ≈ 0.05 ms on
    one thread (a script calling the planner outside the command line's one-thread limit paid it
    at every call).
    """
    if not (np.isfinite(dt) and dt > 0):
        raise InputError(f"time step must be positive and finite, got dt={dt!r}")
    A_d, B_d = zoh_intervals(motor, np.array([float(dt)]))
    return A_d[0], B_d[0]


#: Below this x = B_m Δt / J_m the ZOH's φ1, φ2 are summed as their series (to x⁸: truncation
#: below 1e-19); above it the closed forms lose at most ≈ 2 ε / x relative to cancellation.
SERIES_BELOW = 0.05


def zoh_intervals(motor: MotorParams, dts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The exact ZOH of every interval of a graded grid: (A_d (N, 2, 2), B_d (N, 2)) for steps dts [s].

    Closed form of expm([[Ā, B̄], [0, 0]] Δt) with λ = B_m / J_m, x = λ Δt:
    A_d = [[1, Δt φ1], [0, e^(−x)]], B_d = [Δt² φ2, Δt φ1] / J_m, φ1 = (1 − e^(−x)) / x,
    φ2 = (x − 1 + e^(−x)) / x² (B_m = 0: φ1 = 1, φ2 = 1/2): :func:`zoh` for an array of steps, with
    φ1, φ2 by their series to x⁸ below :data:`SERIES_BELOW`.  Tested against scipy's expm and
    :func:`zoh` per interval (tests/optimise/test_time_grid.py)."""
    _check_motor(motor)
    dts = np.asarray(dts, dtype=float)
    if dts.ndim != 1 or not np.all(np.isfinite(dts) & (dts > 0)):
        raise InputError("time steps must be a 1-D array of positive finite values")
    lam = motor.B_m / motor.J_m
    x = lam * dts
    small = x < SERIES_BELOW
    phi1 = np.empty_like(x)
    phi2 = np.empty_like(x)
    xs = x[small]
    # φ1 = Σ_k (−x)^k / (k + 1)!,  φ2 = Σ_k (−x)^k / (k + 2)!,  k = 0..8
    p1 = np.zeros_like(xs)
    p2 = np.zeros_like(xs)
    term = np.ones_like(xs)
    fact1, fact2 = 1.0, 2.0
    for k in range(9):
        p1 += term / fact1
        p2 += term / fact2
        term = term * (-xs)
        fact1 *= k + 2
        fact2 *= k + 3
    phi1[small], phi2[small] = p1, p2
    xl = x[~small]
    em = np.expm1(-xl)
    phi1[~small] = -em / xl
    phi2[~small] = (xl + em) / (xl * xl)
    A = np.zeros((dts.size, 2, 2))
    A[:, 0, 0] = 1.0
    A[:, 0, 1] = dts * phi1
    A[:, 1, 1] = np.exp(-x)
    B = np.stack([dts * dts * phi2, dts * phi1], axis=1) / motor.J_m
    return A, B


def _check_motor(motor: MotorParams) -> None:
    for name in ("R_a", "K_m", "K_b", "J_m", "V_max"):
        value = getattr(motor, name)
        if not (np.isfinite(value) and value > 0):
            raise InputError(f"motor parameter {name} must be positive, got {value!r}")
    if not (np.isfinite(motor.B_m) and motor.B_m >= 0):
        raise InputError(f"motor parameter B_m must be >= 0, got {motor.B_m!r}")


@dataclass(frozen=True)
class MotorMaps:
    """The stacked linear maps of one motor over an N-interval grid (motor side).

    θ_m(t_1..t_N) = F U + f x_0,   θ̇_m(t_1..t_N) = G U + g x_0,
    θ̈_m(t_1..t_N⁻) = Acc U + acc x_0  with Acc = (I − B_m G)/J_m,
    acc = −B_m g / J_m.  U = [u_1..u_N] [N m].  F, G, Acc: (N, N); f, g, acc: (N, 2).
    """

    motor: MotorParams
    r: float
    N: int
    dt: float  # [s] uniform grid; on a graded grid t_f / N (the steps are ``dts``)
    A_d: np.ndarray
    B_d: np.ndarray
    F: np.ndarray
    f: np.ndarray
    G: np.ndarray
    g: np.ndarray
    Acc: np.ndarray
    acc: np.ndarray
    dts: np.ndarray | None = None  # (N,) [s] on a graded grid (A_d (N, 2, 2), B_d (N, 2) then)

    @property
    def t_f(self) -> float:
        return self.N * self.dt if self.dts is None else float(self.dts.sum())

    # --- conversions -----------------------------------------------------
    def current(self, u: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """i_a = (u + r τ)/K_m [A]; u motor side [N m], τ joint side [N m]."""
        return (np.asarray(u) + self.r * np.asarray(tau)) / self.motor.K_m

    def voltage(self, current: np.ndarray, dtheta_m: np.ndarray) -> np.ndarray:
        """V_a = R_a i_a + K_b θ̇_m [V] (θ̇_m motor side at the same samples)."""
        return self.motor.R_a * np.asarray(current) + self.motor.K_b * np.asarray(dtheta_m)

    def simulate(self, U: np.ndarray, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Motor-side (θ_m (N+1), θ̇_m (N+1), θ̈_m (N) at t_j⁻) under the ZOH input U (N,)."""
        U = np.asarray(U, dtype=float)
        x0 = np.asarray(x0, dtype=float)
        th = np.empty(self.N + 1)
        dth = np.empty(self.N + 1)
        th[0], dth[0] = x0
        th[1:] = self.F @ U + self.f @ x0
        dth[1:] = self.G @ U + self.g @ x0
        ddth = (U - self.motor.B_m * dth[1:]) / self.motor.J_m
        return th, dth, ddth

    def simulate_joint(self, U: np.ndarray, theta0: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Joint-side (θ, θ̇ (N+1), θ̈ (N)) from rest at joint angle theta0 [rad]."""
        th, dth, ddth = self.simulate(U, np.array([theta0 / self.r, 0.0]))
        return self.r * th, self.r * dth, self.r * ddth


def build_motor_maps(motor: MotorParams, r: float, N: int, dt: float | np.ndarray) -> MotorMaps:
    """Build the stacked ZOH maps of (5.24)–(5.28) for N intervals of dt [s] (a scalar: uniform;
    an (N,) array: a graded grid, each interval its own A_d, B_d).

    Row j−1 of F is [C A_d^(j−1) B_d, ..., C B_d, 0, ..., 0]: θ_m(t_j) depends
    on u_1..u_j (u_k acts on [t_(k−1), t_k)).  Built by recurrence, O(N²).
    """
    if not (isinstance(N, (int, np.integer)) and N >= 1):
        raise InputError(f"N must be a positive integer, got {N!r}")
    if not (np.isfinite(r) and r != 0):
        raise InputError(f"gear factor r must be finite and nonzero, got {r!r}")
    if np.ndim(dt) == 1:
        return _graded_motor_maps(motor, float(r), int(N), np.asarray(dt, dtype=float))
    A_d, B_d = zoh(motor, dt)
    markov = np.empty((N, 2))  # A_d^k B_d, k = 0..N-1
    powers = np.empty((N, 2, 2))  # A_d^(k+1), k = 0..N-1
    x = B_d.copy()
    P = A_d.copy()
    for k in range(N):
        markov[k] = x
        powers[k] = P
        x = A_d @ x
        P = A_d @ P
    idx = np.arange(N)[:, None] - np.arange(N)[None, :]
    lower = idx >= 0
    kk = np.where(lower, idx, 0)
    F = np.where(lower, markov[kk, 0], 0.0)
    G = np.where(lower, markov[kk, 1], 0.0)
    f = powers[:, 0, :].copy()
    g = powers[:, 1, :].copy()
    Acc = (np.eye(N) - motor.B_m * G) / motor.J_m
    acc = -motor.B_m * g / motor.J_m
    return MotorMaps(motor, float(r), int(N), float(dt), A_d, B_d, F, f, G, g, Acc, acc)


def _graded_motor_maps(motor: MotorParams, r: float, N: int, dts: np.ndarray) -> MotorMaps:
    """The maps of a graded grid: rows j of [F; G] = A_j (rows j−1) with column j = B_j, and
    [f; g] row j = A_j ... A_1 (the time-varying Markov parameters)."""
    if dts.shape != (N,):
        raise InputError(f"dts has shape {dts.shape}, expected ({N},)")
    A, B = zoh_intervals(motor, dts)
    FG = np.zeros((N, 2, N))
    P = np.eye(2)
    powers = np.empty((N, 2, 2))
    row = np.zeros((2, N))
    for j in range(N):
        row = A[j] @ row
        row[:, j] = B[j]
        FG[j] = row
        P = A[j] @ P
        powers[j] = P
    F, G = FG[:, 0, :].copy(), FG[:, 1, :].copy()
    f, g = powers[:, 0, :].copy(), powers[:, 1, :].copy()
    Acc = (np.eye(N) - motor.B_m * G) / motor.J_m
    acc = -motor.B_m * g / motor.J_m
    return MotorMaps(motor, r, N, float(dts.sum()) / N, A, B, F, f, G, g, Acc, acc, dts=dts.copy())


@dataclass(frozen=True)
class MotorSeries:
    """A motor's electrical series for a given joint motion and load."""

    u: np.ndarray  # (N,) net rotor torque [N m], motor side
    current: np.ndarray  # (N,) [A]
    voltage: np.ndarray  # (N,) [V]
    dtheta_m: np.ndarray  # (N,) rotor speed at t_1..t_N [rad/s]


def invert_motor(
    motor: MotorParams, r: float, dtheta: np.ndarray, ddtheta: np.ndarray, tau: np.ndarray
) -> MotorSeries:
    """The motor model inverted for a prescribed joint motion (dependent joints, §6.5).

    Given joint-side θ̇(t_j), θ̈(t_j⁻) [rad/s, rad/s²] and load τ(t_j) [N m] at
    t_1..t_N: θ̇_m = θ̇/r, θ̈_m = θ̈/r, u = J_m θ̈_m + B_m θ̇_m,
    i = (u + r τ)/K_m, V = R_a i + K_b θ̇_m.
    """
    dtheta = np.asarray(dtheta, dtype=float)
    ddtheta = np.asarray(ddtheta, dtype=float)
    tau = np.asarray(tau, dtype=float)
    dth_m = dtheta / r
    u = motor.J_m * ddtheta / r + motor.B_m * dth_m
    i = (u + r * tau) / motor.K_m
    V = motor.R_a * i + motor.K_b * dth_m
    return MotorSeries(u, i, V, dth_m)
