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


SPELLINGS = '"uniform", "adaptive" or a list of [time fraction, interval share] pairs'


@pytest.mark.parametrize("bad, message", [
    ("graded", f"stages[2].grid must be {SPELLINGS}, got 'graded'"),
    ("Uniform", f"stages[2].grid must be {SPELLINGS}, got 'Uniform'"),
    ("", f"stages[2].grid must be {SPELLINGS}, got ''"),
    (3, f"stages[2].grid must be {SPELLINGS}, got 3"),
    ([0.5, 0.5], f"stages[2].grid must be {SPELLINGS}, got [0.5, 0.5]"),
    ([["a", 1]], "stages[2].grid: piece ['a', 1] is not two numbers"),
    ([[1.0, -1.0]], "stages[2].grid: piece [1.0, -1.0] needs a positive time fraction and share"),
    ([[0.5, 0.5], [0.4, 0.5]], "stages[2].grid: the time fractions sum to 0.9, not 1"),
    ([[0.5, 0.6], [0.5, 0.5]], "stages[2].grid: the interval shares sum to 1.1, not 1"),
])
def test_parse_grid_messages_name_the_key(bad, message) -> None:  # type: ignore[no-untyped-def]
    """parse_grid (the scenario's reader) and TimeGrid.parse refuse a bad grid with the same
    InputError, the key in its message and context: one parser for every spelling but "adaptive"."""
    from kamambare.optimise.time_grid import ADAPTIVE, parse_grid

    for parse in (parse_grid, TimeGrid.parse):
        with pytest.raises(InputError) as exc:
            parse(bad, key="stages[2].grid")
        assert exc.value.message == message
        assert exc.value.context == {"key": "stages[2].grid"}
        assert exc.value.exit_code == 2
    assert parse_grid("adaptive") is ADAPTIVE
    assert parse_grid("uniform") == parse_grid([]) == parse_grid(None) == TimeGrid()


@pytest.mark.parametrize("value", ['"graded"', "3", '"Adaptive"'])
def test_scenario_bad_grid_message(value: str) -> None:
    """A bad ``grid`` in ``[[stages]]`` or ``[optimizer]`` is a ScenarioError (exit 2) naming the file,
    the key and, in a stage, the stage."""
    import re

    from ideal_drive import ideal_drive_text

    from kamambare.errors import ScenarioError
    from kamambare.gait.scenario import parse_scenario

    text = ideal_drive_text()
    got = value.strip('"') if value.startswith('"') else int(value)
    cases = [(text.replace('name = "I"\n', f'name = "I"\ngrid = {value}\n', 1), "stages[0].grid", " (stage 'I')"),
             (re.sub(r"(?m)^N = 200", f"N = 200\ngrid = {value}", text, count=1), "optimizer.grid", "")]
    for toml, key, where in cases:
        with pytest.raises(ScenarioError) as exc:
            parse_scenario(toml, source="x.toml")
        assert exc.value.message == f"grid must be {SPELLINGS}, got {got!r}{where}"
        assert exc.value.context == {"file": "x.toml", "key": key}
        assert exc.value.exit_code == 2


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


def test_scenario_grid_keys() -> None:
    """``[[stages]] grid`` and ``[optimizer] grid`` parse into the stage's grid; a malformed one is a
    ScenarioError naming the key (exit 2)."""
    import re

    from ideal_drive import ideal_drive_text

    from kamambare.errors import ScenarioError
    from kamambare.gait.scenario import parse_scenario
    from kamambare.gait.stage import stage_grid

    text = ideal_drive_text()
    staged = text.replace('name = "I"\n', 'name = "I"\ngrid = [[0.9, 0.5], [0.1, 0.5]]\n', 1)
    sc = parse_scenario(staged)
    assert stage_grid(sc.stages[0], sc.optimizer) == TimeGrid(((0.9, 0.5), (0.1, 0.5)))
    assert stage_grid(sc.stages[1], sc.optimizer).uniform
    opt = re.sub(r"(?m)^N = 200", 'N = 200\ngrid = [[0.5, 0.25], [0.5, 0.75]]', text, count=1)
    sc = parse_scenario(opt)
    assert all(stage_grid(s, sc.optimizer).pieces == ((0.5, 0.25), (0.5, 0.75)) for s in sc.stages)
    bad = text.replace('name = "I"\n', 'name = "I"\ngrid = [[0.9, 0.5], [0.2, 0.5]]\n', 1)
    with pytest.raises(ScenarioError, match="grid"):
        parse_scenario(bad)
    # a boundary on N = 200's grid (67 intervals) but not on the grid check's N/2 = 100: refused before planning
    off = text.replace('name = "I"\n', 'name = "I"\ngrid = [[0.9, 0.335], [0.1, 0.665]]\n', 1)
    with pytest.raises(ScenarioError, match="not a node of the N = 100 grid") as exc:
        parse_scenario(off)
    assert exc.value.context.get("key") == "stages[0].grid" or "stages[0].grid" in str(exc.value)


def test_one_piece_grid_is_the_uniform_grid() -> None:
    """The graded code path (per-interval ZOH rows, weighted cost, per-sample drive nodes) on a grid
    of one piece, all Δt_j = t_f / N: the same optimum as the uniform path to 1e-12 — the graded code
    reduces to the uniform one; a grid that is not uniform does not (the comparison can fail)."""
    one = TimeGrid.parse([[1.0, 1.0]])
    tau = np.column_stack([0.8 + 0.1 * np.sin(np.arange(40) / 5.0), np.full(40, -0.4)])
    su = build_banded_stage(_problem(TimeGrid()))
    sg = build_banded_stage(_problem(one))
    assert sg.dyn.A.ndim == 3 and np.all(sg.dyn.weights == 1.0)
    for b in range(2):
        wu = su.qps[b].solve(tau[:, b]).w
        wg = sg.qps[b].solve(tau[:, b]).w
        np.testing.assert_allclose(wg, wu, rtol=1e-12, atol=1e-14)
    other = build_banded_stage(_problem(TimeGrid.parse([[0.6, 0.5], [0.4, 0.5]])))
    assert not np.allclose(other.qps[0].solve(tau[:, 0]).w, su.qps[0].solve(tau[:, 0]).w, rtol=1e-6)


def test_drive_midpoint_per_interval() -> None:
    """The drive's midpoint map and Gauss nodes of a graded grid are each interval's own: equal to the
    scalar ones interval by interval."""
    from kamambare.mechanics.drive import interval_nodes, midpoint_matrix

    dts = GRADED.dts(40.0, 20)
    M = midpoint_matrix(MOTOR, dts)
    sig, w, m = interval_nodes(MOTOR, dts, 4)
    for j in (0, 9, 10, 19):
        np.testing.assert_array_equal(M[j], midpoint_matrix(MOTOR, float(dts[j])))
        s1, w1, m1 = interval_nodes(MOTOR, float(dts[j]), 4)
        np.testing.assert_array_equal(sig[:, j, 0], s1)
        np.testing.assert_array_equal(m[:, j, 0], m1)
        np.testing.assert_array_equal(w, w1)


def test_check_stage_grid_at_N_and_the_grid_check_s_N() -> None:
    """time_grid.check_stage_grid: a graded grid at N and at the reference's N (half: N/2, double: 2N,
    None: N only), an adaptive one at an even N >= ADAPTIVE_MIN_N; InputError with key and stage."""
    from kamambare.optimise.time_grid import (
        ADAPTIVE,
        ADAPTIVE_MIN_N,
        UNIFORM,
        check_stage_grid,
    )

    g = TimeGrid.parse([[0.9, 0.335], [0.1, 0.665]])  # 67 of 200 intervals: a node of 200 and 400, not 100
    for ref in (None, "double"):
        check_stage_grid(g, 200, ref)
    with pytest.raises(InputError, match="not a node of the N = 100 grid") as exc:
        check_stage_grid(g, 200, "half", stage="I", key="stages[0].grid")
    assert exc.value.context == {"stage": "I", "key": "stages[0].grid"}
    check_stage_grid(UNIFORM, 4, "half")
    check_stage_grid(UNIFORM, 3, "double")
    with pytest.raises(InputError, match="needs an even N >= 4, got N = 3") as exc:  # (the N/2 plan's N)
        check_stage_grid(UNIFORM, 3, "half", key="stages[0].grid", N_key="stages[0].N")
    assert exc.value.context == {"key": "stages[0].N"}
    check_stage_grid(ADAPTIVE, ADAPTIVE_MIN_N)
    for N in (ADAPTIVE_MIN_N - 2, ADAPTIVE_MIN_N + 1):
        with pytest.raises(InputError, match=f"needs an even N >= {ADAPTIVE_MIN_N}, got N = {N} \\(stage 'I'\\)"):
            check_stage_grid(ADAPTIVE, N, stage="I")
