"""The drive model on a graded time grid (kamambare.optimise.time_grid), checked independently: the
midpoint states and Gauss-node speeds against the ZOH integrated over each interval's own Δt_j, the
exact switching model's loss Σ R_a i_j² Δt_j recomputed here, and the energy balance closing to 1e-9
with the interval lengths (and failing with a wrong rotor or with the uniform Δt)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from optimiser_swing import swing_problem

from kamambare.gait.drive_solve import solve_with_drive
from kamambare.mechanics.drive import DriveParams, drive_torque, smooth_drive_torque
from kamambare.mechanics.energy_balance import joint_energy
from kamambare.mechanics.loads import SwingLoad
from kamambare.mechanics.motor import zoh
from kamambare.optimise.method import solve_stage
from kamambare.optimise.time_grid import TimeGrid

GRID = TimeGrid.parse([[0.7, 0.5], [0.3, 0.5]])


@pytest.fixture(scope="module")
def graded_driven_swing():
    """The leg-2 swing (light rotor) on a graded grid of N = 60 under the default drive."""
    problem = replace(swing_problem(J_m=5e-6, N=60), grid=GRID)
    load = SwingLoad(2)
    drive = DriveParams()
    sol = solve_with_drive(problem, load, drive, lambda p, ld: solve_stage(p, ld, method="auto", compare=False))
    return problem, load, drive, sol


def test_graded_drive_solution_is_the_drive_model(graded_driven_swing):
    problem, load, drive, sol = graded_driven_swing
    assert sol.converged
    m, r, dts = problem.motor, problem.r, problem.dts
    thm0, dthm0 = sol.theta[:-1] / r, sol.dtheta[:-1] / r
    th_mid, dth_mid = np.empty_like(sol.u), np.empty_like(sol.u)
    for j, d in enumerate(dts):  # each interval's midpoint by its own ZOH over Δt_j / 2
        A, B = zoh(m, 0.5 * float(d))
        th_mid[j] = r * (A[0, 0] * thm0[j] + A[0, 1] * dthm0[j] + B[0] * sol.u[j])
        dth_mid[j] = r * (A[1, 0] * thm0[j] + A[1, 1] * dthm0[j] + B[1] * sol.u[j])
    ddth_mid = r * (sol.u - m.B_m * dth_mid / r) / m.J_m
    tau = load.torques(th_mid, dth_mid, ddth_mid)
    assert np.allclose(sol.tau, tau, atol=1e-9)
    omega = sol.drive_info["smoothing_speed_rad_s"]
    xg, wg = np.polynomial.legendre.leggauss(drive.switch_nodes)
    smooth, exact_td = np.zeros_like(tau), np.zeros_like(tau)
    for x, w in zip(xg, 0.5 * wg):
        for j, d in enumerate(dts):
            Ak, Bk = zoh(m, 0.5 * float(d) * (1.0 + x))
            v = r * (Ak[1, 0] * thm0[j] + Ak[1, 1] * dthm0[j] + Bk[1] * sol.u[j])
            smooth[j] += w * smooth_drive_torque(tau[j], v, drive, omega, drive.torque_scale_Nm).value
            exact_td[j] += w * drive_torque(tau[j], v, drive)[0]
    assert np.allclose(sol.current, (sol.u + r * smooth) / m.K_m, atol=1e-9)
    exact_i = (sol.u + r * exact_td) / m.K_m
    exact = m.R_a * float((exact_i**2 * dts[:, None]).sum())
    assert sol.drive_info["exact_model_joule_J"] == pytest.approx(exact, rel=1e-9)
    # the reported Joule loss weights interval j by Δt_j (not by t_f / N)
    assert sol.energy.joule_J == pytest.approx(m.R_a * float((sol.current**2 * dts[:, None]).sum()), rel=1e-12)
    assert sol.energy.joule_J != pytest.approx(m.R_a * float((sol.current**2).sum()) * problem.t_f / problem.N, rel=1e-3)


def _balance(sol, problem, drive, motor=None, dt=None):  # type: ignore[no-untyped-def]
    m = problem.motor if motor is None else motor
    d = problem.dts if dt is None else dt
    return [joint_energy(sol.theta[:, b], sol.dtheta[:, b], sol.u[:, b], sol.tau[:, b], sol.current[:, b],
                         sol.voltage[:, b], m, problem.r, d, drive) for b in range(sol.u.shape[1])]


def test_graded_energy_balance_closes_to_1e9(graded_driven_swing):
    problem, _, drive, sol = graded_driven_swing
    for e in _balance(sol, problem, drive):
        assert e.relative_residual < 1e-9, e
        assert e.gearbox_loss_J >= -1e-12
    # the check can fail: a wrong B_m, or the balance taken with the uniform Δt = t_f / N
    wrong = replace(problem.motor, B_m=0.5 * problem.motor.B_m)
    assert max(e.relative_residual for e in _balance(sol, problem, drive, wrong)) > 1e-4
    uniform = _balance(sol, problem, drive, dt=problem.t_f / problem.N)
    assert max(e.relative_residual for e in uniform) > 1e-4
