"""Support stages as a closed chain: closure, velocities, accelerations, torque
distribution, holding torques, errors, and the measured facts of SPEC §3.

Every check uses a computation other than the one under test: grip poses by
plain forward kinematics, J_c v = 0 with Pinocchio's frame Jacobian called
directly, velocities and accelerations against finite differences of solved
positions, the equation of motion with crba + nonLinearEffects, the torque
distribution against a KKT system in (τ, λ), and the weight against the
table-6.2 masses.
"""

import math

import numpy as np
import pinocchio as pin
import pytest

from kamambare.errors import ClosureError, InputError, JointLimitError, SingularityError, UnreachableError
from kamambare.mechanics.closed_chain import (
    SupportChain,
    joule_weights,
    solve_platform_displacement,
    symmetric_stance,
)
from kamambare.mechanics.dynamics import SwingLegDynamics
from kamambare.robot.model import build_robot_model, leg_index
from kamambare.robot.params import DEFAULT

MODEL = build_robot_model()
Q0 = symmetric_stance()
ACROSS = np.array([1.0, 1.0]) / math.sqrt(2)  # across the 1-3 diagonal
ALONG = np.array([1.0, -1.0]) / math.sqrt(2)  # along it
TF = 40.0


def quintic(t, tf):
    s = t / tf
    S = 10 * s**3 - 15 * s**4 + 6 * s**5
    dS = (30 * s**2 - 60 * s**3 + 30 * s**4) / tf
    ddS = (60 * s - 180 * s**2 + 120 * s**3) / tf**2
    return S, dS, ddS


def independent_path(t, delta):
    S, dS, ddS = quintic(np.asarray(t, float), TF)
    delta = np.asarray(delta)
    return delta * np.atleast_1d(S)[:, None], delta * np.atleast_1d(dS)[:, None], delta * np.atleast_1d(ddS)[:, None]


@pytest.fixture(scope="module")
def chain():
    return SupportChain(MODEL, grounded=(1, 3), q_start=Q0, independent=("leg1_q1", "leg3_q1"), stage="I")


@pytest.fixture(scope="module")
def traj(chain):
    t = np.linspace(TF / 20, TF, 20)
    th, dth, ddth = independent_path(t, [-0.3, 0.25])
    return t, chain.trajectory(th, dth, ddth)


def grip_poses(q, legs=(1, 3)):
    d = MODEL.createData()
    pin.framesForwardKinematics(MODEL, d, q)
    return {leg: d.oMf[leg_index(MODEL, leg).frame_A].copy() for leg in legs}


def constraint_jacobian_direct(q, legs=(1, 3)):
    d = MODEL.createData()
    return np.vstack([pin.computeFrameJacobian(MODEL, d, q, leg_index(MODEL, leg).frame_A, pin.ReferenceFrame.LOCAL)
                      for leg in legs])


def test_grips_stay_fixed_and_link5_perpendicular(traj):
    _, tr = traj
    start = grip_poses(Q0)
    for q in tr.q:
        now = grip_poses(q)
        for leg in (1, 3):
            assert np.max(np.abs(now[leg].translation - start[leg].translation)) < 1e-9
            # link 5 (its x axis) keeps its direction: perpendicular to the surface
            np.testing.assert_allclose(now[leg].rotation[:, 0], start[leg].rotation[:, 0], atol=1e-9)
            np.testing.assert_allclose(now[leg].rotation, start[leg].rotation, atol=1e-9)
    # the surface is level and link 5 points straight down to 0.8 mrad at this stance
    assert start[1].rotation[2, 0] == pytest.approx(-1.0, abs=1e-6)
    # the platform did move: not a trivial path
    assert np.linalg.norm(tr.q[-1, :3] - Q0[:3]) > 0.05


def test_velocities_satisfy_constraint_and_match_finite_differences(chain, traj):
    t, tr = traj
    for q, v in zip(tr.q, tr.v):
        assert np.max(np.abs(constraint_jacobian_direct(q) @ v)) < 1e-9
    h = 1e-3
    for k in (3, 9, 15):
        th, dth, ddth = independent_path([t[k] - h, t[k], t[k] + h], [-0.3, 0.25])
        qm = chain.solve(th[0], tr.q[k])
        qp = chain.solve(th[2], tr.q[k])
        v_fd = pin.difference(MODEL, qm, qp) / (2 * h)
        np.testing.assert_allclose(v_fd, tr.v[k], atol=1e-8 + 1e-5 * np.max(np.abs(tr.v[k])))
        vm = chain.velocity(qm, dth[0])
        vp = chain.velocity(qp, dth[2])
        a_fd = (vp - vm) / (2 * h)
        np.testing.assert_allclose(a_fd, tr.a[k], atol=1e-9 + 1e-4 * np.max(np.abs(tr.a[k])))


def test_platform_coordinates_as_independents_are_world_coordinates():
    ch = SupportChain(MODEL, (1, 3), Q0, ("platform_x", "platform_y"), stage="I")
    q = Q0.copy()
    for s in np.linspace(0.01, 0.1, 10):
        target = s * ACROSS
        q = ch.solve(target, q)
    np.testing.assert_allclose(q[:2], 0.1 * ACROSS, atol=1e-15)
    rate = np.array([0.01, -0.004])
    v = ch.velocity(q, rate)
    R = pin.Quaternion(q[6], q[3], q[4], q[5]).toRotationMatrix()
    np.testing.assert_allclose((R @ v[:3])[:2], rate, atol=1e-14)  # world velocity of P
    assert np.max(np.abs(constraint_jacobian_direct(q) @ v)) < 1e-9
    # acceleration against finite differences along a world-linear path p(t) = p + rate t + ½ acc t²
    acc = np.array([0.002, 0.003])
    h = 1e-4
    qs, vs = [], []
    for tt in (-h, h):
        qq = ch.solve(q[:2] + rate * tt + 0.5 * acc * tt * tt, q)
        qs.append(qq)
        vs.append(ch.velocity(qq, rate + acc * tt))
    a = ch.acceleration(q, v, acc)
    np.testing.assert_allclose((vs[1] - vs[0]) / (2 * h), a, atol=1e-8)
    assert np.max(np.abs(constraint_jacobian_direct(q) @ a + drift(q, v))) < 1e-9


def drift(q, v):
    """J̇_c v from Pinocchio's frame acceleration with a = 0 (the classical
    and spatial accelerations coincide at a welded frame, whose velocity is 0)."""
    d = MODEL.createData()
    pin.forwardKinematics(MODEL, d, q, v, np.zeros(MODEL.nv))
    pin.updateFramePlacements(MODEL, d)
    return np.concatenate([pin.getFrameAcceleration(MODEL, d, leg_index(MODEL, leg).frame_A,
                                                    pin.ReferenceFrame.LOCAL).vector for leg in (1, 3)])


def test_equation_of_motion_with_crba_and_nle(traj):
    _, tr = traj
    d = MODEL.createData()
    for q, v, a, tau, lam in zip(tr.q, tr.v, tr.a, tr.tau, tr.lam):
        assert np.max(np.abs(constraint_jacobian_direct(q) @ a + drift(q, v))) < 1e-9
        M = pin.crba(MODEL, d, q)
        M = np.triu(M) + np.triu(M, 1).T
        h = pin.nonLinearEffects(MODEL, d, q, v)
        S_tau = np.r_[np.zeros(6), tau]
        res = M @ a + h - S_tau - constraint_jacobian_direct(q).T @ lam
        assert np.max(np.abs(res)) < 1e-8


def kkt_distribution(q, v, a, W, grounded=(1, 3)):
    """min ½ τ_gᵀ W τ_g s.t. the active rows of M a + h = Sᵀτ + J_cᵀλ, by one KKT solve."""
    d = MODEL.createData()
    b = pin.rnea(MODEL, d, q, v, a)
    J = constraint_jacobian_direct(q, grounded)
    idx_g = [i for g in grounded for i in leg_index(MODEL, g).idx_v]
    act = list(range(6)) + idx_g
    ng, nl = len(idx_g), J.shape[0]
    S = np.zeros((len(act), ng))
    S[6:, :] = np.eye(ng)
    E = np.hstack([S, J[:, act].T])  # E [τ_g; λ] = b_act
    H = np.zeros((ng + nl, ng + nl))
    H[:ng, :ng] = np.diag(W)
    K = np.block([[H, E.T], [E, np.zeros((len(act), len(act)))]])
    sol = np.linalg.lstsq(K, np.r_[np.zeros(ng + nl), b[act]], rcond=None)[0]
    return sol[:ng], idx_g


def test_min_norm_and_min_joule_equal_the_kkt_solution(chain, traj):
    _, tr = traj
    rng = np.random.default_rng(1)
    W_uneq = rng.uniform(0.5, 3.0, 16)
    ch_w = SupportChain(MODEL, (1, 3), Q0, ("leg1_q1", "leg3_q1"), stage="I", weights=W_uneq)
    for k in (0, 7, 19):
        q, v, a = tr.q[k], tr.v[k], tr.a[k]
        for dist, W, ch in (("min_norm", np.ones(16), chain), ("weighted", W_uneq, ch_w)):
            sol = ch.inverse_dynamics(q, v, a, dist)
            ref, idx_g = kkt_distribution(q, v, a, W[np.array(idx_g_of((1, 3))) - 6])
            np.testing.assert_allclose(sol.tau[np.array(idx_g) - 6], ref, atol=1e-9)
            assert sol.residual < 1e-9
        # equal motors: the Joule-optimal torques are the minimum-norm ones
        np.testing.assert_allclose(chain.inverse_dynamics(q, v, a, "min_joule").tau,
                                   chain.inverse_dynamics(q, v, a, "min_norm").tau, atol=1e-12)
    m, r = DEFAULT.motor, DEFAULT.gearbox.r
    assert joule_weights()[0] == pytest.approx(m.R_a * r * r / m.K_m**2)


def idx_g_of(grounded):
    return [i for g in grounded for i in leg_index(MODEL, g).idx_v]


@pytest.mark.parametrize("gravity", [(0, 0, -9.81), (-9.81, 0, 0), (3.0, -4.0, -8.0)])
def test_at_rest_the_grips_carry_exactly_the_weight(gravity):
    ch = SupportChain(MODEL, (1, 3), Q0, ("leg1_q1", "leg3_q1"), gravity_world=gravity)
    q = ch.solve([-0.2, 0.2])
    sol = ch.inverse_dynamics(q, np.zeros(22), np.zeros(22))
    poses = grip_poses(q)
    force = sum(poses[leg].rotation @ sol.lam[6 * k:6 * k + 3] for k, leg in enumerate((1, 3)))
    weight = DEFAULT.masses.total_mass * np.asarray(gravity, float)  # 8.29 kg, table 6.2
    np.testing.assert_allclose(force, -weight, atol=1e-9)
    # moments about the world origin too: the grips' wrench balances gravity at the COM
    com = pin.centerOfMass(MODEL, MODEL.createData(), q)
    moment = sum(poses[leg].rotation @ sol.lam[6 * k + 3:6 * k + 6]
                 + np.cross(poses[leg].translation, poses[leg].rotation @ sol.lam[6 * k:6 * k + 3])
                 for k, leg in enumerate((1, 3)))
    np.testing.assert_allclose(moment, -np.cross(com, weight), atol=1e-9)


def test_holding_torques_of_a_swinging_leg():
    ch = SupportChain(MODEL, (1, 3), Q0, ("leg1_q1", "leg3_q1"), stage="II (l=2)")
    qs, vs, as_ = np.array([0.3, 0.8, -1.6, 0.1]), np.array([0.2, -0.1, 0.3, 0.0]), np.array([0.5, 0.4, -0.2, 0.1])
    sol = ch.holding_torques(2, qs, vs, as_)
    # the swinging leg's own torques: the one-leg model (platform still, level)
    np.testing.assert_allclose(sol.tau[4:8], SwingLegDynamics(2).torques(qs, vs, as_), atol=1e-10)
    # the grounded legs' torques and λ close the equation of motion (crba + nle)
    q = Q0.copy()
    q[list(leg_index(MODEL, 2).idx_q)] = qs
    v = np.zeros(22)
    a = np.zeros(22)
    v[list(leg_index(MODEL, 2).idx_v)] = vs
    a[list(leg_index(MODEL, 2).idx_v)] = as_
    d = MODEL.createData()
    M = pin.crba(MODEL, d, q)
    M = np.triu(M) + np.triu(M, 1).T
    res = M @ a + pin.nonLinearEffects(MODEL, d, q, v) - np.r_[np.zeros(6), sol.tau] \
        - constraint_jacobian_direct(q).T @ sol.lam
    assert np.max(np.abs(res)) < 1e-8
    # three grounded legs: no mobility left, the weld carries all, motors hold nothing
    ch3 = SupportChain(MODEL, (1, 3, 4), Q0, (), stage="II (l=2)")
    sol3 = ch3.holding_torques(2, qs, vs, as_)
    np.testing.assert_allclose(sol3.tau[4:8], sol.tau[4:8], atol=1e-10)
    np.testing.assert_allclose(sol3.tau[[0, 1, 2, 3, 8, 9, 10, 11, 12, 13, 14, 15]], 0.0, atol=1e-9)
    assert sol3.residual < 1e-9


def test_holding_torque_series_equals_the_per_sample_solve():
    """The batched holding torques (distribution built once) against one closed-chain
    solve per sample, and their residual against the equations of motion."""
    ch = SupportChain(MODEL, (1, 3), Q0, ("leg1_q1", "leg3_q1"), stage="II (l=2)")
    rng = np.random.default_rng(7)
    Qs = np.array([0.3, 0.8, -1.6, 0.1]) + 0.2 * rng.normal(size=(6, 4))
    Vs, As = rng.normal(size=(6, 4)), rng.normal(size=(6, 4))
    tau, res = ch.holding_torque_series(2, Qs, Vs, As)
    for k in range(6):
        one = ch.holding_torques(2, Qs[k], Vs[k], As[k])
        np.testing.assert_allclose(tau[k], one.tau, atol=1e-12)
        assert one.residual < 1e-8
    assert res < 1e-8
    bad = Qs.copy()
    bad[3, 2] = 1.0  # past leg2_q3's upper limit (0)
    with pytest.raises(JointLimitError, match="leg2_q3"):
        ch.holding_torque_series(2, bad, Vs, As)


def test_off_manifold_and_joint_limits_raise_named_errors(chain):
    q = Q0.copy()
    q[7 + 9] += 1e-3  # leg3_q2 moved alone
    with pytest.raises(ClosureError, match=r"stage I.*leg 3.*leg3_A"):
        chain.check_closure(q)
    with pytest.raises(ClosureError, match=r"stage I.*leg 3.*leg3_A off its grip pose.*orientation"):
        chain.inverse_dynamics(q, np.zeros(22), np.zeros(22))
    with pytest.raises(ClosureError, match=r"leg 3"):
        chain.velocity(q, [0.0, 0.0])
    # a target past the reach (q1 = ±0.6 across needs more than the ≈0.165 m possible)
    with pytest.raises(ClosureError, match=r"stage I.*no closure configuration.*leg1_q1"):
        chain.solve([-0.6, 0.6])
    q = Q0.copy()
    q[7 + 2] = 0.3  # leg1_q3 > 0
    with pytest.raises(JointLimitError, match=r"stage I.*leg 1.*leg1_q3 = 0.300000 rad is past its upper limit 0"):
        chain.check_limits(q)
    # a solve's round-off past a limit (3e-12 rad, measured on a 2N lift) is within it; 1e-8 is not
    from kamambare.mechanics.closed_chain import LIMIT_TOL

    hi = chain.model.upperPositionLimit[7 + 2]
    for past, refused in ((3e-12, False), (0.5 * LIMIT_TOL, False), (10 * LIMIT_TOL, True)):
        q[7 + 2] = hi + past
        for check in (chain.check_limits, lambda q: chain.check_limits_series(np.stack([Q0, q]))):
            if refused:
                with pytest.raises(JointLimitError, match="leg1_q3"):
                    check(q)
            else:
                check(q)
    q = Q0.copy()
    # a model with a narrower q4 range: the across motion turns q4 with q1 and leaves it
    narrow = pin.Model(MODEL)
    iq = leg_index(narrow, 1).idx_q[3]
    narrow.lowerPositionLimit[iq] = -0.1
    ch = SupportChain(narrow, (1, 3), Q0, ("leg1_q1", "leg3_q1"), stage="I")
    ch.solve([-0.05, 0.05])
    with pytest.raises(JointLimitError, match=r"leg 1.*leg1_q4 .* past its lower limit -0.100000"):
        ch.solve([-0.2, 0.2])


def test_singular_dependent_block_is_reported_with_its_condition_number():
    # link 5 exactly vertical on the symmetric stance: the constraint Jacobian loses a rank (SPEC §3)
    q_sym = symmetric_stance(0.5, -0.5 - math.pi / 2)
    ch = SupportChain(MODEL, (1, 3), q_sym, ("leg1_q1", "leg3_q1"), stage="I")
    s = np.linalg.svd(constraint_jacobian_direct(q_sym)[:, ch.active_v], compute_uv=False)
    assert s[-1] < 1e-12 * s[0]
    with pytest.raises(SingularityError, match=r"stage I.*cond = .*e\+"):
        ch.velocity(q_sym, [0.01, 0.0])
    # torques still exist there (kernel by SVD): at rest the equation holds
    sol = ch.inverse_dynamics(q_sym, np.zeros(22), np.zeros(22))
    assert sol.residual < 1e-9


def test_chart_jacobian_against_finite_differences_of_the_residual(chain, traj):
    _, tr = traj
    q = tr.q[10]
    _, J = chain.constraint_jacobian(q)
    K = chain._chart_jacobian(q, J)
    h = 1e-7
    for j in range(chain.n_act):
        e = np.zeros(chain.n_act)
        e[j] = h
        fd = (chain.residual(chain._step(q, e)) - chain.residual(chain._step(q, -e))) / (2 * h)
        np.testing.assert_allclose(K[:, j], fd, atol=1e-6)


def test_rank_independent_orders_by_worst_condition(chain, traj):
    _, tr = traj
    ranking = chain.rank_independent(tr.q[::4])
    assert len(ranking) == 28
    conds = [c for _, c in ranking]
    assert conds == sorted(conds)
    best, worst_of_best = ranking[0]
    expected = max(chain.dependent_condition(q, best) for q in tr.q[::4])
    assert worst_of_best == pytest.approx(expected, rel=1e-12)
    assert worst_of_best < conds[-1]


def test_spec_section_3_mobility_facts():
    # across the 1-3 diagonal: the body rises +0.064 m after 0.14 m (SPEC §3)
    q = solve_platform_displacement((1, 3), Q0, 0.14 * ACROSS, steps=28, model=MODEL)
    assert q[2] - Q0[2] == pytest.approx(0.064, abs=0.002)
    legs1, legs3 = q[7:11], q[15:19]
    # q1 and q4 of both legs turn together like a parallelogram (exactly so if link 5
    # were exactly vertical; q2 + q3 = -1.57 leaves it 0.8 mrad off)
    assert abs(legs1[0]) > 0.3
    assert legs1[0] == pytest.approx(legs1[3], abs=1e-5) and legs3[0] == pytest.approx(-legs1[0], abs=1e-5)
    # ... and there is no solution past ≈ 0.16 m
    solve_platform_displacement((1, 3), Q0, 0.16 * ACROSS, steps=32, model=MODEL)
    with pytest.raises(UnreachableError, match="out of reach"):
        solve_platform_displacement((1, 3), Q0, 0.18 * ACROSS, steps=36, model=MODEL)
    # along the diagonal it hardly moves
    with pytest.raises(UnreachableError):
        solve_platform_displacement((1, 3), Q0, 0.05 * ALONG, steps=20, model=MODEL)


def test_load_interface_and_bad_input(chain, traj):
    t, _ = traj
    th, dth, ddth = independent_path(t[:4], [-0.3, 0.25])
    out = chain.load(th, dth, ddth)
    assert out.tau.shape == (4, 2) and out.dtau_dq.shape == (4, 2, 2)
    full = chain.trajectory(th, dth, ddth)
    np.testing.assert_allclose(out.tau, full.tau[:, [0, 8]], atol=0)
    # ∂τ/∂θ̈ is linear: exact against a direct difference of two accelerations
    e = np.array([1.0, 0.0])
    q, v = full.q[2], full.v[2]
    t1 = chain.inverse_dynamics(q, v, chain.acceleration(q, v, ddth[2] + e)).tau[[0, 8]]
    t0 = chain.inverse_dynamics(q, v, chain.acceleration(q, v, ddth[2])).tau[[0, 8]]
    np.testing.assert_allclose(out.dtau_da[2][:, 0], t1 - t0, atol=1e-7)
    with pytest.raises(InputError, match="leave 2"):
        SupportChain(MODEL, (1, 3), Q0, ("leg1_q1",))
    with pytest.raises(InputError, match="neither"):
        SupportChain(MODEL, (1, 3), Q0, ("leg1_q1", "leg2_q1"))
    with pytest.raises(InputError):
        chain.solve([0.0, np.nan])


def test_friction_enters_the_equation_of_motion(traj):
    from kamambare.mechanics.dynamics import JointFriction

    _, tr = traj
    beta, gamma = 0.05, 2.0
    ch = SupportChain(MODEL, (1, 3), Q0, ("leg1_q1", "leg3_q1"), stage="I",
                      friction=JointFriction(coulomb=beta, viscous=gamma))
    q, v, a = tr.q[8], tr.v[8], tr.a[8]
    sol = ch.inverse_dynamics(q, v, a)
    d = MODEL.createData()
    M = pin.crba(MODEL, d, q)
    M = np.triu(M) + np.triu(M, 1).T
    tau_f = beta * np.sign(v[6:]) + gamma * v[6:]  # (4.26) by hand
    res = M @ a + pin.nonLinearEffects(MODEL, d, q, v) + np.r_[np.zeros(6), tau_f] \
        - np.r_[np.zeros(6), sol.tau] - constraint_jacobian_direct(q).T @ sol.lam
    assert np.max(np.abs(res)) < 1e-8
    assert np.max(np.abs(sol.tau - tr.tau[8])) > 1e-3  # friction does change the torques


def test_continuation_keeps_the_branch_of_the_previous_state(chain, traj):
    _, tr = traj
    # one big step to the end of the stage lands on the same branch as the fine path
    end = chain.chart_values(tr.q[-1])
    q_big = chain.continue_to(Q0, end)
    np.testing.assert_allclose(q_big, tr.q[-1], atol=1e-9)
    # a far guess (1 rad off in a knee) still converges (bounded Newton steps) to a closure
    q_far = tr.q[-1].copy()
    q_far[7 + 2] += 1.0
    q = chain.solve(end, q_far)
    assert np.max(np.abs(chain.residual(q))) <= 1e-12


@pytest.mark.parametrize("d", [0.05, 0.10, 0.14, 0.16])
def test_across_diagonal_motion_against_its_closed_form(d):
    """With link 5 exactly vertical (q3 = −q2 − π/2) the across-diagonal family
    has a closed form, derived by hand: the platform stays level, q4 = q1 (the
    roll about the vertical link 5 undoes q1), and in the horizontal plane each
    leg reaches ρ = L2 + L3 cos q2 with ρ² = ρ0² + d², tan q1 = d / ρ0
    (ρ0 = L2 + L3 cos q2(0)); the platform rises by L3 (sin q2(0) − sin q2).
    The reach ends at ρ = L2 + L3: d_max = √((L2 + L3)² − ρ0²) = 0.1674 m."""
    geo = DEFAULT.geometry
    q2_0 = 0.5
    qs = symmetric_stance(q2_0, -q2_0 - math.pi / 2)
    rho0 = geo.L2 + geo.L3 * math.cos(q2_0)
    rho = math.hypot(rho0, d)
    q2 = math.acos((rho - geo.L2) / geo.L3)
    q1 = math.atan2(d, rho0)
    rise = geo.L3 * (math.sin(q2_0) - math.sin(q2))
    q = solve_platform_displacement((1, 3), qs, d * ACROSS, steps=int(d / 0.004) + 2, model=MODEL)
    assert q[2] - qs[2] == pytest.approx(rise, abs=1e-9)
    np.testing.assert_allclose(q[3:7], [0, 0, 0, 1], atol=1e-9)  # level, no yaw
    np.testing.assert_allclose(q[7:11], [-q1, q2, -q2 - math.pi / 2, -q1], atol=1e-9)
    np.testing.assert_allclose(q[15:19], [q1, q2, -q2 - math.pi / 2, q1], atol=1e-9)
    d_max = math.sqrt((geo.L2 + geo.L3) ** 2 - rho0**2)
    assert d_max == pytest.approx(0.1674, abs=1e-4)


def test_no_solution_past_the_closed_form_reach():
    qs = symmetric_stance(0.5, -0.5 - math.pi / 2)
    with pytest.raises(UnreachableError, match=r"out of reach.*0\.16"):
        solve_platform_displacement((1, 3), qs, 0.17 * ACROSS, steps=40, model=MODEL)
