"""A support stage's optimiser minimises what the stage reports: the Joule loss of *all* its motors.

Stage I of the default cycle (grasp contact) is solved by the banded SQP; at its optimum the
reported total — Σ R_a i² Δt over the independent and the dependent motors, computed by the
reporting path (``assemble_solution``, whose dependent currents come from the closure and
``invert_motor``), not by the SQP's own linearisation — must be stationary on the feasible set:
its gradient in the QP variables W, by central differences, projected on the null space of the
equalities (terminal rest) and of the window rows active at the optimum, is small against the
gradient itself.  Solved with the dependent motors hidden from the objective (only the two
independent motors counted, as before), the same check fails.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import null_space
from stage_capture import stage_one_at

from kamambare.mechanics.dynamics import LoadSeries
from kamambare.optimise.banded_sqp import solve_coupled_banded
from kamambare.optimise.qp import build_stage_qps
from kamambare.optimise.solution import assemble_solution


@pytest.fixture(scope="module")
def stage_one():
    """(problem, load) of stage I as the planner poses it (planning stops there), at N = 100 (the
    default is 200 since the grid study): the property does not depend on N."""
    return stage_one_at(100)


class IndependentOnly:
    """The load with its dependent joints hidden: the objective counts the independent motors only."""

    def __init__(self, inner):  # type: ignore[no-untyped-def]
        self.inner = inner
        self.joint_names = inner.joint_names

    def torques(self, *x):  # type: ignore[no-untyped-def]
        return self.inner.torques(*x)

    def derivatives(self, *x):  # type: ignore[no-untyped-def]
        return self.inner.derivatives(*x)

    def load(self, *x):  # type: ignore[no-untyped-def]
        s = self.inner.load(*x)
        return LoadSeries(s.tau, s.dtau_dq, s.dtau_dv, s.dtau_da)


def projected_gradient_ratio(problem, load, W: np.ndarray, eps: float = 1e-6) -> tuple[float, float]:  # type: ignore[no-untyped-def]
    """(‖Z Zᵀ g‖ / ‖g‖, ‖g‖) for g the central-difference gradient in W of the reported all-motor
    loss and Z an orthonormal basis of the directions that keep the terminal equalities and the
    window rows active at W."""
    mats, _ = build_stage_qps(problem)
    N, n = W.shape

    def F(Wx):  # type: ignore[no-untyped-def]
        return assemble_solution(problem, mats, Wx, load, iterations=0, residual_history=[], converged=True,
                                 method="check").energy.joule_J

    g = np.zeros((N, n))
    for b in range(n):
        for j in range(N):
            Wp, Wm = W.copy(), W.copy()
            Wp[j, b] += eps
            Wm[j, b] -= eps
            g[j, b] = (F(Wp) - F(Wm)) / (2 * eps)
    Zs = []
    for b, m in enumerate(mats):
        th = m.Sth @ W[:, b] + m.sth
        active = (th - m.spec.theta_min <= 1e-7) | (m.spec.theta_max - th <= 1e-7)
        E = np.vstack([m.A, m.Sth[active]])
        Zs.append(null_space(E))
    pg = np.concatenate([Z @ (Z.T @ g[:, b]) for b, Z in enumerate(Zs)])
    return float(np.linalg.norm(pg) / np.linalg.norm(g)), float(np.linalg.norm(g))


def test_the_sqp_optimum_of_a_support_stage_is_stationary_for_the_reported_total(stage_one):
    problem, load = stage_one
    sol = solve_coupled_banded(problem, load)
    assert sol.converged
    assert len(sol.dependent_names) == 6  # the 8 joints of two gripping legs, 2 independent
    ratio, gnorm = projected_gradient_ratio(problem, load, sol.w)
    print(f"all motors: projected gradient / gradient = {ratio:.3g} (‖g‖ = {gnorm:.3g} J/A)")
    assert ratio < 1e-4


def test_counting_only_the_independent_motors_fails_the_stationarity_check(stage_one):
    problem, load = stage_one
    sol = solve_coupled_banded(problem, IndependentOnly(load))
    assert sol.converged
    assert not sol.dependent_names  # the objective saw two motors
    ratio, _ = projected_gradient_ratio(problem, load, sol.w)
    print(f"independent motors only: projected gradient / gradient = {ratio:.3g}")
    assert ratio > 1e-3


@pytest.mark.parametrize("graded", [False, True])
def test_a_support_stage_s_joule_sums_are_the_reported_ones(graded):
    """Stage I planned (N = 100, uniform and graded): its holding loss is the one results.json
    reports (``stage_energies``, the same ``StageResult.integral``: equal to the bit), and the t_f
    rule's stage energy (``generator._stage_energy``) is the reported moving + holding loss; both
    against a plain-Python Σ R_a i² Δt_j over the series (1e-12).  Fails (graded) with the holding
    loss summed as R_a Σ i² t_f / N, the graded grid's weights dropped (checked)."""
    from dataclasses import replace

    from ideal_drive import ideal_scenario

    from kamambare.gait.generator import _stage_energy
    from kamambare.gait.planner import stage_with_start
    from kamambare.optimise.time_grid import TimeGrid
    from kamambare.output.results import stage_energies

    sc = ideal_scenario()
    opt = replace(sc.optimizer, N_scale=0.5, grid_check=False)
    if graded:
        opt = replace(opt, grid=TimeGrid.parse([[0.7, 0.5], [0.3, 0.5]]))
    ctx, stage, start = stage_with_start(replace(sc, optimizer=opt), "I")
    res, _ = stage.plan(ctx, start)
    assert res.N == 100 and res.uniform is not graded and res.holding_current is not None
    R_a = ctx.motor.R_a
    dts = [float(d) for d in res.dts]
    plain_hold = sum(R_a * i * i * dts[j] for j, row in enumerate(np.asarray(res.holding_current).tolist())
                     for i in row)
    plain_moving = sum(R_a * i * i * dts[j] for js in res.joints for j, i in enumerate(np.asarray(js.current).tolist()))
    assert plain_hold > 0 and plain_moving > 0
    rep = stage_energies(res, ctx.motor)
    assert res.holding_joule_energy_J == rep["holding_joule_energy_J"]
    assert res.holding_joule_energy_J == pytest.approx(plain_hold, rel=1e-12)
    total = _stage_energy(res, ctx.motor)
    assert total == pytest.approx(rep["joule_energy_J"] + rep["holding_joule_energy_J"], rel=1e-14)
    assert total == pytest.approx(plain_moving + plain_hold, rel=1e-12)
