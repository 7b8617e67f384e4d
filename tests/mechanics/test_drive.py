"""The drive model: the exact torque map by hand, the smooth model against it and its
derivatives against finite differences, the battery's side, the energy balance of a solved
stage (and that each check fails when a term is dropped)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from kamambare.errors import InputError
from kamambare.gait.drive_solve import continuation_speeds, solve_with_drive
from kamambare.mechanics.drive import (
    DriveParams,
    back_efficiency,
    battery_draw,
    drive_torque,
    holding_drive_torque,
    smooth_drive_load,
    smooth_drive_torque,
)
from kamambare.mechanics.energy_balance import joint_energy
from kamambare.mechanics.loads import SwingLoad
from kamambare.mechanics.motor import zoh
from kamambare.optimise.method import solve_stage
from kamambare.robot.params import MotorParams
from optimiser_swing import swing_problem

D = DriveParams(efficiency_driving=0.5, efficiency_driven=0.25, coulomb_Nm=0.1, viscous_Nms=0.2)


def test_exact_map_by_hand():
    # driving: τ_out = 2 + 0.1 + 0.2·1 = 2.3 with power > 0 → 2.3 / 0.5
    assert drive_torque(np.array([2.0]), np.array([1.0]), D)[0][0] == pytest.approx(4.6)
    # driven (lowering against the load): τ_out = 2 − 0.1 − 0.2 = 1.7, θ̇ < 0 → 0.25 · 1.7
    assert drive_torque(np.array([2.0]), np.array([-1.0]), D)[0][0] == pytest.approx(0.425)
    # at rest (|θ̇| ≤ rest_speed): a static hold, no Coulomb help counted → η_back τ
    assert drive_torque(np.array([2.0]), np.array([0.0]), D)[0][0] == pytest.approx(0.5)
    # self-locking: lowering needs the motor to push the way it moves; holding is free
    lock = replace(D, efficiency_driven=-0.3)
    assert drive_torque(np.array([2.0]), np.array([-1.0]), lock)[0][0] == pytest.approx(-0.3 * 1.7)
    assert holding_drive_torque(np.array([2.0, -5.0]), lock) == pytest.approx([0.0, 0.0])
    assert holding_drive_torque(np.array([2.0]), D) == pytest.approx([0.5])


def test_default_gearbox_numbers():
    d = DriveParams()
    assert d.efficiency_driving == pytest.approx(0.9**7)
    assert d.efficiency_driven == pytest.approx((2 - 1 / 0.9) ** 7)
    assert back_efficiency(0.9, 1) == pytest.approx(0.8888888889)
    assert not d.regeneration
    assert DriveParams.ideal().torque_is_ideal and not d.torque_is_ideal


@pytest.mark.parametrize("bad", [dict(efficiency_driving=0.0), dict(efficiency_driving=1.2),
                                 dict(efficiency_driven=1.5), dict(coulomb_Nm=-1.0),
                                 dict(bridge_efficiency=0.0), dict(rest_speed=0.0), dict(load_point="start"),
                                 dict(switch_nodes=0), dict(switch_nodes=2.5)])
def test_bad_parameters_are_refused(bad):
    with pytest.raises(InputError):
        DriveParams(**bad)


def test_smooth_model_is_exact_outside_the_band_and_at_rest():
    rng = np.random.default_rng(1)
    tau = rng.normal(scale=3.0, size=400)
    w = 0.01
    dth = np.concatenate([rng.uniform(w, 2.0, 200) * rng.choice([-1, 1], 200), np.zeros(200)])
    eps = 1e-9
    exact = drive_torque(tau, dth, replace(D, rest_speed=w, smoothing_speed_rad_s=w, smoothing_start=w))[0]
    smooth = smooth_drive_torque(tau, dth, D, w, eps).value
    c2 = 0.5 * (1 / D.efficiency_driving - D.efficiency_driven)
    assert np.max(np.abs(smooth - exact)) <= c2 * eps * 1.01 + 1e-12
    # inside the band it lies between the rest value and the moving one (no cheaper than holding)
    inside = np.full(50, 0.5 * w)
    s_in = smooth_drive_torque(np.full(50, 2.0), inside, D, w, eps).value
    lo, hi = drive_torque(np.array([2.0]), np.array([0.0]), D)[0][0], drive_torque(
        np.array([2.0]), np.array([1.0]), D)[0][0]
    assert np.all((s_in >= lo - 1e-12) & (s_in <= hi + 1e-12))


def _hessian_check(load, th, dth, ddth, wts, h=1e-6):  # type: ignore[no-untyped-def]
    """The weighted Hessian against central differences of the exact weighted gradients (3 joints)."""
    H = load.weighted_hessian(th, dth, ddth, wts)
    for p in range(3):
        for b in range(3):
            xp = [th.copy(), dth.copy(), ddth.copy()]
            xm = [th.copy(), dth.copy(), ddth.copy()]
            xp[p][:, b] += h
            xm[p][:, b] -= h
            gp = np.concatenate([np.einsum("ja,jab->jb", wts, d) for d in load.derivatives(*xp)], axis=1)
            gm = np.concatenate([np.einsum("ja,jab->jb", wts, d) for d in load.derivatives(*xm)], axis=1)
            col = (gp - gm) / (2 * h)
            assert np.max(np.abs(col - H[:, :, 3 * p + b])) <= 1e-5 * (1 + np.abs(H).max())


def _fd_check(load, th, dth, ddth, h=1e-7):
    D3 = load.derivatives(th, dth, ddth)
    worst = 0.0
    for p in range(3):
        for b in range(th.shape[1]):
            xp = [th.copy(), dth.copy(), ddth.copy()]
            xm = [th.copy(), dth.copy(), ddth.copy()]
            xp[p][:, b] += h
            xm[p][:, b] -= h
            fd = (load.torques(*xp) - load.torques(*xm)) / (2 * h)
            worst = max(worst, float(np.max(np.abs(fd - D3[p][:, :, b]))))
    return worst


def test_smooth_load_derivatives_against_finite_differences():
    rng = np.random.default_rng(0)
    load = smooth_drive_load(SwingLoad(2), D, 0.05, 1e-2)
    N = 9
    th, ddth = rng.normal(size=(N, 3)), rng.normal(size=(N, 3))
    dth = 0.04 * rng.normal(size=(N, 3))  # inside and outside the band
    assert _fd_check(load, th, dth, ddth) < 1e-7
    # the check can fail: a wrapper that forgets the θ̇ dependence of the drive is caught
    class Broken(type(load)):
        def load(self, theta, dtheta, ddtheta):
            s = super().load(theta, dtheta, ddtheta)
            s.dtau_dv[:] = 0.0
            return s
    assert _fd_check(Broken(SwingLoad(2), D, 0.05, 1e-2), th, dth, ddth) > 1e-3
    # the weighted Hessian against differences of the exact gradients
    wts = rng.normal(size=(N, 3))
    _hessian_check(load, th, dth, ddth, wts)


def test_interval_load_derivatives_against_finite_differences():
    """The optimiser's load at the intervals' midpoints, the switch averaged over 4 nodes
    (IntervalDriveLoad): derivatives and weighted Hessian against differences; the check fails
    when the nodes' θ̈ dependence (v_k = θ̇ + m_k θ̈) is dropped from the derivatives."""
    rng = np.random.default_rng(3)
    motor = MotorParams(J_m=5e-6)
    load = smooth_drive_load(SwingLoad(2), replace(D, switch_nodes=4), 0.05, 1e-2, motor=motor, dt=0.3)
    N = 7
    th, ddth = rng.normal(size=(N, 3)), 0.2 * rng.normal(size=(N, 3))
    dth = 0.04 * rng.normal(size=(N, 3))
    assert _fd_check(load, th, dth, ddth) < 1e-7

    class Broken(type(load)):
        def speeds(self, dtheta, ddtheta):  # the nodes' speeds right, their derivative not
            return super().speeds(dtheta, ddtheta)

        def load(self, theta, dtheta, ddtheta):
            s = super().load(theta, dtheta, ddtheta)
            s.dtau_da[:] = 0.0
            return s
    assert _fd_check(Broken(SwingLoad(2), replace(D, switch_nodes=4), 0.05, 1e-2, motor, 0.3), th, dth, ddth) > 1e-3
    wts = rng.normal(size=(N, 3))
    _hessian_check(load, th, dth, ddth, wts)


def test_battery_draw_with_and_without_regeneration():
    e = np.array([[2.0, -1.0], [1.0, 0.5]])  # J per interval, two motors
    off = battery_draw(e, 0.5, replace(D, bridge_efficiency=0.8, regeneration=False), 12.0)
    assert off.energy_J == pytest.approx(3.5 / 0.8)
    assert off.regeneration_lost_J == pytest.approx(1.0)
    assert off.bridge_loss_J == pytest.approx(3.5 / 0.8 - 3.5)
    assert off.charge_Ah == pytest.approx(3.5 / 0.8 / 12.0 / 3600.0)
    assert off.peak_current_A == pytest.approx(2.0 / 0.8 / 0.5 / 12.0)
    on = battery_draw(e, 0.5, replace(D, bridge_efficiency=0.8, regeneration=True), 12.0)
    assert on.energy_J == pytest.approx(3.5 / 0.8 - 0.8)
    assert on.regeneration_lost_J == 0.0


def test_continuation_halves_down_to_the_smoothing_speed():
    d = DriveParams()
    assert continuation_speeds(d) == [d.smoothing_start, d.smoothing_speed_rad_s] == [0.00625, 0.003125]
    sp = continuation_speeds(replace(d, smoothing_start=0.05, smoothing_speed_rad_s=0.004))
    assert sp == pytest.approx([0.05, 0.025, 0.0125, 0.00625, 0.004])
    assert continuation_speeds(replace(d, smoothing_start=0.01, smoothing_speed_rad_s=0.01)) == [0.01]


def test_smooth_model_is_twice_continuously_differentiable_in_the_speed():
    """The transition S is C² (6x⁵ − 15x⁴ + 10x³): ∂²τ_drive/∂θ̇² is continuous through θ̇ = 0 (where
    the held samples sit) and at the band's edge ω.  With the C¹ smoothstep 3x² − 2x³ it jumps by
    6 (1/η_fwd − η_back) τ / ω² at 0: the check fails (shown with that S substituted)."""
    import kamambare.mechanics.drive as drive_mod

    w, tau = 0.01, np.array([2.0])

    def jumps():  # type: ignore[no-untyped-def]
        out = []
        for at in (0.0, w, -w):
            a = smooth_drive_torque(tau, np.array([at - 1e-9]), D, w, 1e-9).d_dtheta_dtheta[0]
            b = smooth_drive_torque(tau, np.array([at + 1e-9]), D, w, 1e-9).d_dtheta_dtheta[0]
            out.append(abs(a - b))
        return max(out)

    scale = (1 / D.efficiency_driving) * tau[0] / w**2
    assert jumps() < 1e-4 * scale

    def c1_step(x):  # type: ignore[no-untyped-def]
        xc = np.clip(x, 0.0, 1.0)
        inside = (x > 0.0) & (x < 1.0)
        return (xc * xc * (3 - 2 * xc), np.where(inside, 6 * xc * (1 - xc), 0.0),
                np.where(inside, 6 - 12 * xc, 0.0))

    real = drive_mod._smoothstep
    drive_mod._smoothstep = c1_step
    try:
        assert jumps() > 1.0 * scale
    finally:
        drive_mod._smoothstep = real


@pytest.fixture(scope="module")
def driven_swing():
    """The realistic leg-2 swing with the default drive (light rotor), solved as the planner does."""
    problem = swing_problem(J_m=5e-6, N=60)
    load = SwingLoad(2)
    drive = DriveParams()
    sol = solve_with_drive(problem, load, drive, lambda p, ld: solve_stage(p, ld, method="auto", compare=False))
    return problem, load, drive, sol


def test_the_drive_solution_is_the_drive_model(driven_swing):
    problem, load, drive, sol = driven_swing
    # the intervals' midpoint states, here by integrating the ZOH from each interval's start (an
    # independent check of midpoint_matrix): θ, θ̇, θ̈ at t_j − Δt/2
    m, h = problem.motor, 0.5 * problem.dt
    A, B = zoh(m, h)
    thm0, dthm0 = sol.theta[:-1] / problem.r, sol.dtheta[:-1] / problem.r
    th_mid = problem.r * (A[0, 0] * thm0 + A[0, 1] * dthm0 + B[0] * sol.u)
    dth_mid = problem.r * (A[1, 0] * thm0 + A[1, 1] * dthm0 + B[1] * sol.u)
    ddth_mid = problem.r * (sol.u - m.B_m * dth_mid / problem.r) / m.J_m
    tau = load.torques(th_mid, dth_mid, ddth_mid)
    assert np.allclose(sol.tau, tau, atol=1e-9)  # reported τ is the mechanical one at the midpoints
    # the currents are the smooth drive's at the reported ω, averaged over the interval's Gauss nodes
    # at each node's own speed (here from the ZOH integrated to the node)
    info = sol.drive_info
    omega = info["smoothing_speed_rad_s"]
    assert omega in continuation_speeds(drive)
    xg, wg = np.polynomial.legendre.leggauss(drive.switch_nodes)
    smooth = np.zeros_like(tau)
    exact_td = np.zeros_like(tau)
    for x, w in zip(xg, 0.5 * wg):
        Ak, Bk = zoh(m, h * (1.0 + x))
        v = problem.r * (Ak[1, 0] * thm0 + Ak[1, 1] * dthm0 + Bk[1] * sol.u)
        smooth += w * smooth_drive_torque(tau, v, drive, omega, drive.torque_scale_Nm).value
        exact_td += w * drive_torque(tau, v, drive)[0]
    assert np.allclose(sol.current, (sol.u + problem.r * smooth) / problem.motor.K_m, atol=1e-9)
    # the exact switching model's loss for the same motion, recomputed here from the exact map
    exact_i = (sol.u + problem.r * exact_td) / problem.motor.K_m
    exact = problem.motor.R_a * float((exact_i**2).sum()) * problem.dt
    assert info["exact_model_joule_J"] == pytest.approx(exact, rel=1e-9)
    assert info["smoothing_relative_error"] == pytest.approx(abs(info["joule_J"] - exact) / exact, rel=1e-9)
    assert info["smoothing_relative_error"] <= drive.smoothing_tolerance
    assert sol.converged
    assert info["joule_J"] != pytest.approx(info["ideal_drive_joule_J"], rel=0.05)


def _balance(sol, problem, drive, motor=None):
    out = []
    m = problem.motor if motor is None else motor
    for b in range(sol.u.shape[1]):
        out.append(joint_energy(sol.theta[:, b], sol.dtheta[:, b], sol.u[:, b], sol.tau[:, b], sol.current[:, b],
                                sol.voltage[:, b], m, problem.r, problem.dt, drive))
    return out


def test_energy_balance_closes_to_1e9(driven_swing):
    problem, _, drive, sol = driven_swing
    for e in _balance(sol, problem, drive):
        assert e.relative_residual < 1e-9, e
        assert e.gearbox_loss_J >= -1e-12  # a gear train does not make energy
    # the check can fail: a rotor with another B_m (a dropped or wrong viscous term) does not balance
    wrong = replace(problem.motor, B_m=0.5 * problem.motor.B_m)
    assert max(e.relative_residual for e in _balance(sol, problem, drive, wrong)) > 1e-4


def test_energy_balance_sees_a_constant_mismatch():
    """K_b ≠ K_m: the balance states the electromechanical mismatch and still closes."""
    problem = swing_problem(J_m=1e-3, N=40)
    motor = replace(problem.motor, K_b=1.03 * problem.motor.K_m)
    problem = replace(problem, motor=motor)
    sol = solve_stage(problem, SwingLoad(2), method="auto", compare=False)
    for b in range(3):
        e = joint_energy(sol.theta[:, b], sol.dtheta[:, b], sol.u[:, b], sol.tau[:, b], sol.current[:, b],
                         sol.voltage[:, b], motor, problem.r, problem.dt, DriveParams.ideal())
        assert e.relative_residual < 1e-9
        if abs(e.joint_work_J) > 1e-3:
            assert abs(e.conversion_mismatch_J) > 1e-3 * abs(e.joint_work_J)


def test_consistent_motor_constants():
    m = MotorParams()
    assert m.K_b == m.K_m
    # the no-load point closes: 12 V · 1 A = R_a · 1² + B_m ω₀²
    assert m.R_a * 1.0 + m.B_m * m.no_load_speed**2 == pytest.approx(12.0, rel=1e-12)
    assert m.K_m == pytest.approx(6.6e-3, rel=0.01)  # the table's 6.6 mN m/A to its digits


class _LinearChain:
    """A closed chain's load whose mechanics are affine in each sample's x = [θ, θ̇, θ̈] (τ and the
    dependent joints' τ_d, θ̇_d, θ̈_d): its second derivatives are those of the drive map alone."""

    def __init__(self, N: int, n: int, m: int, rng) -> None:  # type: ignore[no-untyped-def]
        self.joint_names = tuple(f"j{a}" for a in range(n))
        self.A = rng.normal(size=(N, n, 3 * n))
        self.c = rng.normal(size=(N, n))
        self.B = [rng.normal(size=(N, m, 3 * n)) * s for s in (1.0, 0.05, 0.3)]
        self.d = [rng.normal(size=(N, m)) * s for s in (1.0, 0.02, 0.2)]

    def _x(self, th, dth, ddth):  # type: ignore[no-untyped-def]
        return np.concatenate([th, dth, ddth], axis=1)

    def torques(self, th, dth, ddth):  # type: ignore[no-untyped-def]
        return np.einsum("jax,jx->ja", self.A, self._x(th, dth, ddth)) + self.c

    def _dep(self, th, dth, ddth, derivatives):  # type: ignore[no-untyped-def]
        from kamambare.mechanics.loads import DependentSeries

        x = self._x(th, dth, ddth)
        tau, v, a = (np.einsum("jdx,jx->jd", B, x) + d for B, d in zip(self.B, self.d))
        D = self.B if derivatives else (None, None, None)
        return DependentSeries(("d0", "d1")[:tau.shape[1]], tau, v, a, *D)

    def with_dependent(self, th, dth, ddth):  # type: ignore[no-untyped-def]
        return self.torques(th, dth, ddth), self._dep(th, dth, ddth, False)

    def load(self, th, dth, ddth):  # type: ignore[no-untyped-def]
        from kamambare.mechanics.dynamics import LoadSeries

        n = len(self.joint_names)
        A = self.A
        return LoadSeries(self.torques(th, dth, ddth), A[:, :, :n], A[:, :, n:2 * n], A[:, :, 2 * n:],
                          self._dep(th, dth, ddth, True))


@pytest.mark.parametrize("graded", [False, True])
def test_drive_curvature_is_the_hessian_of_the_drive_map(graded):
    """IntervalDriveLoad's drive_curvature (the smooth drive's own second derivatives, for a closed
    chain's secant SQP: drive_solve.DRIVE_CURVATURE) against central differences of the exact
    weighted gradient Σ_a w_a ∇τ̄_a + Σ_d w_d ∇τ̄_d, on a chain whose mechanics are affine (so the
    whole Hessian is the drive's), 2 switch nodes, samples in and out of the band; the check fails
    with the dependent joints' part left out."""
    rng = np.random.default_rng(11)
    N, n, m, omega = 6, 3, 2, 0.05
    motor = MotorParams(J_m=5e-6)
    dt = np.array([0.3, 0.1, 0.1, 0.2, 0.3, 0.05]) if graded else 0.3
    chain = _LinearChain(N, n, m, rng)
    load = smooth_drive_load(chain, replace(D, switch_nodes=2), omega, 1e-2, hessian="secant+drive",
                             motor=motor, dt=dt)
    assert not hasattr(load, "weighted_hessian") and hasattr(load, "drive_curvature")
    th, ddth = rng.normal(size=(N, n)), 0.05 * rng.normal(size=(N, n))
    dth = 0.04 * rng.normal(size=(N, n))
    w, wd = rng.normal(size=(N, n)), rng.normal(size=(N, m))

    def grad(x):  # type: ignore[no-untyped-def]
        s = load.load(x[:, :n], x[:, n:2 * n], x[:, 2 * n:])
        g = np.einsum("ja,jax->jx", w, np.concatenate([s.dtau_dq, s.dtau_dv, s.dtau_da], axis=2))
        return g + np.einsum("jd,jdx->jx", wd, s.dependent.d_tau)

    x0 = np.concatenate([th, dth, ddth], axis=1)
    h = 1e-6
    fd = np.empty((N, 3 * n, 3 * n))
    for c in range(3 * n):
        e = np.zeros_like(x0)
        e[:, c] = h
        fd[:, :, c] = (grad(x0 + e) - grad(x0 - e)) / (2 * h)
    H = load.drive_curvature(th, dth, ddth, w, wd)
    scale = 1 + np.abs(fd).max()
    assert np.abs(fd).max() > 1.0  # (the band's curvature is there to see)
    assert np.max(np.abs(H - fd)) <= 1e-5 * scale
    assert np.max(np.abs(H - H.transpose(0, 2, 1))) <= 1e-12 * scale
    # without the dependent joints' part the check fails
    assert np.max(np.abs(load.drive_curvature(th, dth, ddth, w) - fd)) > 1e-3 * scale
    # the other loads keep their models: a swing's the drive's Hessian, the default support load the secant alone
    assert not hasattr(smooth_drive_load(chain, D, omega, 1e-2, hessian="none", motor=motor, dt=dt), "drive_curvature")
    at_ends = smooth_drive_load(chain, D, omega, 1e-2, hessian="secant+drive")  # (load_point "end": the secant alone)
    assert not hasattr(at_ends, "drive_curvature") and not hasattr(at_ends, "weighted_hessian")
    # ... and says so (seen failing: the degradation to the secant alone was silent)
    assert "no motor and dt" in at_ends.hessian_note and not hasattr(load, "hessian_note")
    ends = smooth_drive_load(chain, replace(D, load_point="end"), omega, 1e-2, hessian="secant+drive", motor=motor, dt=dt)
    assert not hasattr(ends, "drive_curvature") and "load_point = 'end'" in ends.hessian_note


@pytest.mark.parametrize("graded", [False, True])
def test_the_weighted_hessians_drive_terms_are_the_drive_curvature(graded):
    """IntervalDriveLoad writes the drive's second-order terms twice: in its weighted Hessian (a loop over the
    joints, beside the inner load's Hessian carried back) and in drive_curvature (einsums, for the secant
    SQP); the weighted Hessian less its inner part is the drive curvature, to round-off, on the swing load
    (whose own Hessian is exact), samples in and out of the band.  Both kept: merging them would move the
    swings' floats.  Fails with either one's g_τv cross term or g_vv term changed."""
    rng = np.random.default_rng(5)
    N, n, omega = 8, 3, 0.05
    motor = MotorParams(J_m=5e-6)
    dt = np.array([0.3, 0.1, 0.1, 0.2, 0.3, 0.05, 0.2, 0.1]) if graded else 0.3
    load = smooth_drive_load(SwingLoad(2), replace(D, switch_nodes=2), omega, 1e-2, hessian="drive",
                             motor=motor, dt=dt)
    assert hasattr(load, "weighted_hessian")
    th, ddth = rng.uniform(-0.8, 0.8, size=(N, n)), 0.05 * rng.normal(size=(N, n))
    dth = 0.04 * rng.normal(size=(N, n))
    w = rng.normal(size=(N, n))
    H = load.weighted_hessian(th, dth, ddth, w)
    s = load.mid.load(th, dth, ddth)
    G = sum(wk * d.d_tau for wk, d in zip(load.w, load._mean(s.tau, load.speeds(dth, ddth))))
    inner = load.mid.weighted_hessian(th, dth, ddth, w * G)
    curv = load._drive_curvature(th, dth, ddth, w)
    scale = 1 + np.abs(H).max()
    assert np.abs(curv).max() > 1e-2 * scale and np.abs(inner).max() > 1e-6 * scale  # (both parts there)
    assert np.max(np.abs(H - inner - curv)) <= 1e-14 * scale  # (measured 3e-17)
