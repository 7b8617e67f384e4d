"""One joint's hold-and-dash under the RS-540 / 70103 drive: the discrete optimum on a grid against
the continuous-time optimum (a reduced problem for stage I's grid convergence, README "The drive").

    python scripts/dash_reduced.py [--tau 4.0] [--D 0.3] [--tf 40] [--N 100 200 400 800 1600]

One joint, motor side J_m θ̈_m + B_m θ̇_m = u, i = (u + r φ τ)/K_m, a constant joint load τ [N m] lifted
by D [rad] (joint side) from rest at t = 0 to rest at t_f, φ = η_back while held (a static hold:
u = 0 keeps the rotor at rest exactly), φ = 1/η_fwd while moving forward (τ θ̇ > 0).  The plan's model
(:mod:`kamambare.mechanics.drive`: ZOH current per interval, the switch at the midpoint speed) on a grid:
the optimum holds on intervals 1..k and dashes on k+1..N; for a fixed k the dash is a least-squares
problem with the two end conditions (closed form, the ZOH of :mod:`kamambare.mechanics.motor`), and k is
enumerated, so the discrete optimum is exact (no SQP, no smoothing).  The continuous-time optimum:
the dash of duration T costs (R_a/K_m²)[d W(T)⁻¹ d + 2 c B_m D_m + c² T], W the reachability Gramian
(scipy quad), plus the hold c_h² (t_f − T); minimised over T (bounded scalar search).  No grid in it.

Under current control (inductance neglected, thesis §5.2) R_a does not enter the dynamics, so the
electromechanical time constant J_m R_a / (K_b K_m) ≈ 33 ms sets no time scale of the optimum; the
dash's duration is set by the trade-off between the hold's and the drive's current:
T* ≈ (36 J_m² D_m² / (c² − c_h²))^(1/4) with B_m → 0, c = r τ/η_fwd, c_h = r η_back τ [N m motor side].
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.integrate import quad
from scipy.linalg import expm
from scipy.optimize import minimize_scalar

from kamambare.mechanics.drive import DriveParams
from kamambare.mechanics.motor import zoh_intervals
from kamambare.robot.params import MotorParams

R_GEAR = 1.0 / 719.0


def constants(tau: float, drive: DriveParams) -> tuple[float, float]:
    """(c, c_h) [N m motor side]: the gearbox torque driving and holding."""
    return R_GEAR * tau / drive.efficiency_driving, R_GEAR * max(drive.efficiency_driven, 0.0) * tau


def _midpoint_speeds_ok(m: MotorParams, dts: np.ndarray, u: np.ndarray, drive: DriveParams) -> bool:
    """Every interval's midpoint joint speed above rest_speed (the switch the dash was costed with)."""
    A, B = zoh_intervals(m, dts)
    Ah, Bh = zoh_intervals(m, 0.5 * dts)
    x = np.zeros(2)
    for j in range(len(dts)):
        if R_GEAR * (Ah[j, 1] @ x + Bh[j, 1] * u[j]) <= drive.rest_speed:
            return False
        x = A[j] @ x + B[j] * u[j]
    return True


def discrete_optimum(m: MotorParams, dts: np.ndarray, tau: float, D: float, drive: DriveParams):  # type: ignore[no-untyped-def]
    """(loss [J], onset index k, u (N,) [N m]) of the plan model's optimum on intervals dts [s]: hold on
    intervals 0..k−1 (u = 0), dash on k..N−1 (every midpoint speed forward), k enumerated."""
    c, ch = constants(tau, drive)
    N = len(dts)
    A, B = zoh_intervals(m, dts)  # (N, 2, 2), (N, 2)
    G = np.zeros((2, N))  # x_N = Σ_j G[:, j] u_j from rest
    P = np.eye(2)
    for j in range(N - 1, -1, -1):
        G[:, j] = P @ B[j]
        P = P @ A[j]
    target = np.array([D / R_GEAR, 0.0])
    hold_time = np.concatenate([[0.0], np.cumsum(dts)])
    cands = []
    for k in range(N - 1):  # at least two dash intervals
        w, Gk = dts[k:], G[:, k:]
        # minimise Σ w (u + c)² s.t. Gk u = target: with v = u + c, Gk v = target + c Gk 1 (min-norm)
        rhs = target + c * Gk.sum(axis=1)
        v = (Gk.T @ np.linalg.solve((Gk / w) @ Gk.T, rhs)) / w
        loss = m.R_a / m.K_m**2 * (ch**2 * hold_time[k] + float((w * v * v).sum()))
        cands.append((loss, k, v - c))
    for loss, k, u in sorted(cands, key=lambda z: z[0]):
        if _midpoint_speeds_ok(m, dts[k:], u, drive):
            uu = np.zeros(N)
            uu[k:] = u
            return loss, k, uu
    raise RuntimeError("no onset with a forward dash")


def continuous_optimum(m: MotorParams, t_f: float, tau: float, D: float, drive: DriveParams) -> tuple[float, float]:
    """(loss [J], dash duration T [s]) of the continuous-time optimum (Gramian, no grid)."""
    c, ch = constants(tau, drive)
    Ac = np.array([[0.0, 1.0], [0.0, -m.B_m / m.J_m]])
    Bc = np.array([0.0, 1.0 / m.J_m])
    Dm = D / R_GEAR

    def gram(T: float) -> np.ndarray:
        Wm = np.zeros((2, 2))
        for a in range(2):
            for b in range(2):
                Wm[a, b] = quad(lambda s, a=a, b=b: (expm(Ac * s) @ Bc)[a] * (expm(Ac * s) @ Bc)[b], 0.0, T,
                                epsabs=0, epsrel=1e-12, limit=200)[0]
        return Wm

    def loss(T: float) -> float:
        d = np.array([Dm, 0.0])  # from rest: e^{AT} x_0 = 0
        Emin = float(d @ np.linalg.solve(gram(T), d))
        return m.R_a / m.K_m**2 * (Emin + 2.0 * c * m.B_m * Dm + c * c * T + ch * ch * (t_f - T))

    r = minimize_scalar(loss, bounds=(0.01, t_f), method="bounded", options={"xatol": 1e-7})
    return float(r.fun), float(r.x)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tau", type=float, default=4.0, help="joint load [N m]")
    ap.add_argument("--D", type=float, default=0.3, help="joint displacement [rad]")
    ap.add_argument("--tf", type=float, default=40.0)
    ap.add_argument("--N", type=int, nargs="+", default=[100, 200, 400, 800, 1600])
    ap.add_argument("--grid", default=None, help="last fraction of t_f holding half of N, e.g. 0.1")
    a = ap.parse_args()
    m, drive = MotorParams(), DriveParams()
    tau_m = m.J_m * m.R_a / (m.K_b * m.K_m)
    cont, T = continuous_optimum(m, a.tf, a.tau, a.D, drive)
    c, ch = constants(a.tau, drive)
    T0 = (36 * m.J_m**2 * (a.D / R_GEAR) ** 2 / (c * c - ch * ch)) ** 0.25
    print(f"tau_m = J_m R_a/(K_b K_m) = {1e3 * tau_m:.1f} ms; J_m/B_m = {m.J_m / m.B_m:.3f} s")
    print(f"continuous optimum {cont:.6f} J, dash T* = {T:.4f} s (B_m -> 0 estimate {T0:.4f} s); "
          f"currents hold {ch / m.K_m:.3f} A, drive {c / m.K_m:.3f} A")
    prev = None
    for N in a.N:
        if a.grid:
            f = float(a.grid)
            dts = np.concatenate([np.full(N // 2, (1 - f) * a.tf / (N // 2)), np.full(N - N // 2, f * a.tf / (N - N // 2))])
        else:
            dts = np.full(N, a.tf / N)
        loss, k, u = discrete_optimum(m, dts, a.tau, a.D, drive)
        ch_ = "" if prev is None else f", change {100 * (loss - prev) / prev:+.3f} %"
        print(f"N = {N}: dt in the dash {dts[-1]:.4g} s, discrete optimum {loss:.6f} J{ch_}, "
              f"vs continuous {100 * (loss - cont) / cont:+.3f} %, dash {dts[k:].sum():.3f} s ({N - k} intervals), "
              f"onset current step {ch / m.K_m:.3f} -> {(u[k] + c) / m.K_m:.3f} A")
        prev = loss


if __name__ == "__main__":
    main()
