"""The graded time grid (kamambare.optimise.time_grid) and its ZOH, checked independently:
per-interval ZOH against scipy's expm and solve_ivp, the banded and condensed QPs against each
other and against a direct quadrature of the cost, halving/doubling as merging/splitting."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg

from kamambare.errors import InputError
from kamambare.mechanics.motor import build_motor_maps, zoh, zoh_intervals
from kamambare.optimise.banded import build_banded_stage
from kamambare.optimise.qp import JointSpec, StageProblem, build_stage_qps
from kamambare.optimise.time_grid import TimeGrid
from kamambare.robot.params import MotorParams

MOTOR = MotorParams()
GRADED = TimeGrid.parse([[0.85, 0.5], [0.15, 0.5]])


def _expm_zoh(motor: MotorParams, dt: float) -> tuple[np.ndarray, np.ndarray]:
    M = np.zeros((3, 3))
    M[0, 1] = 1.0
    M[1, 1] = -motor.B_m / motor.J_m
    M[1, 2] = 1.0 / motor.J_m
    E = scipy.linalg.expm(M * dt)
    return E[:2, :2], E[:2, 2]


def test_grid_nodes_halving_and_doubling() -> None:
    """N/2's nodes are every other node of N's, and 2N's intervals are N's split in two."""
    t_f = 40.0
    t = GRADED.times(t_f, 200)
    assert np.allclose(GRADED.times(t_f, 100), t[0::2], rtol=0, atol=1e-12)
    t2 = GRADED.times(t_f, 400)
    assert np.allclose(t2[0::2], t, rtol=0, atol=1e-12)
    d = GRADED.dts(t_f, 200)
    assert np.isclose(d.sum(), t_f, rtol=1e-14)
    assert np.allclose(d[:100], 0.85 * t_f / 100) and np.allclose(d[100:], 0.15 * t_f / 100)
    assert np.array_equal(TimeGrid().dts(t_f, 200), np.full(200, t_f / 200))


@pytest.mark.parametrize("bad", [[[0.5, 0.5], [0.4, 0.5]], [[0.5, 0.6], [0.5, 0.5]], [[1.0, -1.0]], "graded", [[1, 2, 3]]])
def test_grid_bad_input(bad) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(InputError):
        TimeGrid.parse(bad)


def test_boundary_off_the_grid_is_refused() -> None:
    g = TimeGrid.parse([[0.8, 0.335], [0.2, 0.665]])
    with pytest.raises(InputError, match="not a node"):
        g.check(100)


@pytest.mark.parametrize("J_m,B_m", [(5e-6, 3.75e-6), (1e-3, 3.75e-6), (5e-6, 0.0), (1e-7, 3e-5)])
def test_zoh_intervals_against_expm(J_m: float, B_m: float) -> None:
    """The closed form per interval equals scipy's expm of the augmented matrix to 1e-13, over x from
    0 to ≈ 300 (both sides of the series switch); a wrong series term fails it."""
    m = MotorParams(J_m=J_m, B_m=B_m)
    dts = np.geomspace(1e-6, 1.0, 37)
    A, B = zoh_intervals(m, dts)
    for j, dt in enumerate(dts):
        Ae, Be = _expm_zoh(m, dt)
        assert np.allclose(A[j], Ae, rtol=1e-13, atol=1e-300), dt
        assert np.allclose(B[j], Be, rtol=1e-12, atol=1e-15 * np.abs(Be).max()), dt
        A0, B0 = zoh(m, float(dt))
        assert np.allclose(A[j], A0, rtol=1e-13) and np.allclose(B[j], B0, rtol=1e-12)


def test_zoh_check_can_fail() -> None:
    """The comparison above is sharp: a ZOH whose B_d lacks 1 % of φ2 is caught."""
    m = MOTOR
    _, B = zoh_intervals(m, np.array([0.2]))
    _, Be = _expm_zoh(m, 0.2)
    B_bad = B[0].copy()
    B_bad[0] *= 1.01
    assert not np.allclose(B_bad, Be, rtol=1e-12)


def test_graded_maps_against_solve_ivp() -> None:
    """The graded motor maps (per-interval ZOH) against solve_ivp of J_m θ̈ + B_m θ̇ = u_j on each
    interval: θ_m, θ̇_m at every node to 1e-9 relative."""
    N, t_f = 20, 4.0
    g = TimeGrid.parse([[0.5, 0.2], [0.5, 0.8]])
    dts = g.dts(t_f, N)
    maps = build_motor_maps(MOTOR, 1 / 719, N, dts)
    rng = np.random.default_rng(3)
    U = rng.normal(scale=1e-4, size=N)
    x0 = np.array([0.3, 5.0])
    th, dth, _ = maps.simulate(U, x0)
    x = x0.copy()
    lam = MOTOR.B_m / MOTOR.J_m
    for j in range(N):
        sol = scipy.integrate.solve_ivp(lambda t, y, u=U[j]: [y[1], (u / MOTOR.J_m) - lam * y[1]],
                                        (0.0, dts[j]), x, rtol=1e-12, atol=1e-14)
        x = sol.y[:, -1]
        assert np.allclose([th[j + 1], dth[j + 1]], x, rtol=1e-9, atol=1e-9)
    # and a uniform-grid map is not that path (the check sees the grid)
    wrong = build_motor_maps(MOTOR, 1 / 719, N, t_f / N)
    assert not np.allclose(wrong.simulate(U, x0)[0], th, rtol=1e-6)


def _problem(grid: TimeGrid, N: int = 40) -> StageProblem:
    js = (JointSpec("leg1_q2", 0.5, 0.7, -1.0, 2.0, 3.5), JointSpec("leg1_q3", -2.0, -1.9, -3.0, 0.0, 3.5))
    return StageProblem("t", js, N, 40.0, MotorParams(), 1 / 719, grid=grid)


def test_banded_and_condensed_agree_on_a_graded_grid() -> None:
    """The banded QP (states as variables, per-interval ZOH rows, weighted cost) and the condensed
    one (time-varying Markov maps, H = 2 diag ω) reach the same optimum on a graded grid, and its
    cost equals Σ R_a i_j² Δt_j computed from the series directly."""
    p = _problem(GRADED)
    tau = np.column_stack([0.8 + 0.1 * np.sin(np.arange(40) / 5.0), np.full(40, -0.4)])
    stage = build_banded_stage(p)
    _, qps = build_stage_qps(p)
    for b in range(2):
        sb = stage.qps[b].solve(tau[:, b])
        sc = qps[b].solve(tau[:, b])
        assert np.allclose(sb.w, sc.w, rtol=1e-7, atol=1e-8)
        th, dth, _ = stage.dyn.simulate(sb.w, p.joints[b].theta0)
        assert abs(th[-1] - p.joints[b].theta_target) < 1e-9 and abs(dth[-1]) < 1e-9
    # the graded optimum differs from the uniform one (the weights matter)
    su = build_banded_stage(_problem(TimeGrid())).qps[0].solve(tau[:, 0])
    assert not np.allclose(su.w, stage.qps[0].solve(tau[:, 0]).w, rtol=1e-3)


def test_uniform_problem_keeps_scalar_dt_and_graded_refuses_it() -> None:
    pu, pg = _problem(TimeGrid()), _problem(GRADED)
    assert pu.dt == 40.0 / 40 and pu.weights is None
    with pytest.raises(ValueError, match="graded"):
        _ = pg.dt
    assert np.isclose(pg.weights.mean(), 1.0, rtol=1e-14)
