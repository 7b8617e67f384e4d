"""Swing-leg dynamics: RNEA against (5.16), an independent Newton–Euler
recursion (tests/newton_euler_reference.py), closed-form statics, finite
differences and the friction law (4.26)."""

import math
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the shared helpers in tests/
from newton_euler_reference import newton_euler_torques  # noqa: E402

from kamambare.errors import InputError  # noqa: E402
from kamambare.mechanics.dynamics import JointFriction, SwingLegDynamics  # noqa: E402
from kamambare.robot.model import build_leg_model  # noqa: E402
from kamambare.robot.params import DEFAULT  # noqa: E402

finite = st.floats(-3.0, 3.0, allow_nan=False, allow_infinity=False)
vec4 = arrays(np.float64, 4, elements=finite)
legs = st.sampled_from([1, 2, 3, 4])
unit3 = arrays(np.float64, 3, elements=st.floats(-1, 1)).filter(lambda x: np.linalg.norm(x) > 0.1)

_DYN = {}


def dyn(leg, g=(0, 0, -9.81), R=None):
    key = (leg, tuple(np.round(g, 12)), None if R is None else tuple(np.round(R, 12).ravel()))
    if key not in _DYN:
        _DYN[key] = SwingLegDynamics(leg, gravity_world=g, platform_rotation=R)
    return _DYN[key]


def random_rotation(axis, angle):
    return pin.exp3(np.asarray(axis) / np.linalg.norm(axis) * angle)


@settings(max_examples=150, deadline=None)
@given(legs, vec4, vec4, vec4, unit3, st.floats(-3.1, 3.1))
def test_rnea_equals_configuration_space_form(leg, q, v, a, axis, angle):
    R = random_rotation(axis, angle)
    d = dyn(leg, (0.0, 0.0, -9.81), R)
    tau = d.torques(q, v, a)
    M = d.mass_matrix(q)
    np.testing.assert_allclose(M, M.T, atol=0)
    np.testing.assert_allclose(tau, M @ a + d.nonlinear_effects(q, v), atol=1e-9)
    # h = C v + G: the gravity part alone
    np.testing.assert_allclose(d.gravity_torques(q), d.torques(q, np.zeros(4), np.zeros(4)), atol=1e-12)
    # M is positive definite
    assert np.all(np.linalg.eigvalsh(M) > 0)


@settings(max_examples=150, deadline=None)
@given(legs, vec4, vec4, vec4, unit3, st.floats(-3.1, 3.1), unit3)
def test_rnea_equals_independent_newton_euler(leg, q, v, a, axis, angle, gdir):
    g_world = 9.81 * gdir / np.linalg.norm(gdir)  # any direction: walls, trees
    R = random_rotation(axis, angle)
    d = dyn(leg, g_world, R)
    ref = newton_euler_torques(leg, q, v, a, gravity_platform=R.T @ g_world)
    np.testing.assert_allclose(d.torques(q, v, a), ref, atol=1e-9)


@settings(max_examples=100, deadline=None)
@given(legs, vec4)
def test_static_torques_closed_form(leg, q):
    """Platform level, gravity −z: τ1 = τ4 = 0 (axes along / through gravity
    lines) and the hand-derived moments of links 3..5 about D and C."""
    d = dyn(leg)
    g = 9.81
    geo, m = DEFAULT.geometry, DEFAULT.masses
    c2, c23 = math.cos(q[1]), math.cos(q[1] + q[2])
    m3, m4, m5 = m.link3.mass, m.link4.mass, m.link5.mass
    tau3 = g * (m4 * geo.L4 / 2 + m5 * (geo.L4 + geo.L5 / 2)) * c23
    tau2 = g * (m3 * geo.L3 / 2 * c2 + m4 * (geo.L3 * c2 + geo.L4 / 2 * c23)
                + m5 * (geo.L3 * c2 + (geo.L4 + geo.L5 / 2) * c23))
    np.testing.assert_allclose(d.gravity_torques(q), [0.0, tau2, tau3, 0.0], atol=1e-12)


def test_gravity_along_platform_normal_is_what_a_wall_climber_sees():
    """A platform on a vertical wall (normal horizontal): gravity along the
    platform's −x makes q1 (normal axis) carry a torque, unlike on the floor."""
    R_wall = pin.exp3(np.array([0.0, -math.pi / 2, 0.0]))  # platform z → world x
    d_wall = SwingLegDynamics(2, platform_rotation=R_wall)
    np.testing.assert_allclose(d_wall.gravity_platform, R_wall.T @ [0, 0, -9.81], atol=1e-15)
    q = np.array([0.3, 0.5, -1.2, 0.1])
    ref = newton_euler_torques(2, q, np.zeros(4), np.zeros(4), gravity_platform=R_wall.T @ [0, 0, -9.81])
    np.testing.assert_allclose(d_wall.gravity_torques(q), ref, atol=1e-12)
    assert abs(d_wall.gravity_torques(q)[0]) > 0.1


def test_models_are_not_shared_or_mutated():
    shared = build_leg_model(1)
    d1 = SwingLegDynamics(1, gravity_world=(9.81, 0, 0), model=shared)
    d2 = SwingLegDynamics(1, model=shared)
    np.testing.assert_array_equal(shared.gravity.linear, [0, 0, -9.81])
    np.testing.assert_array_equal(d1.model.gravity.linear, [9.81, 0, 0])
    q = np.array([0.1, 0.4, -1.0, 0.0])
    assert not np.allclose(d1.gravity_torques(q), d2.gravity_torques(q))


@settings(max_examples=60, deadline=None)
@given(legs, vec4, vec4, vec4)
def test_derivatives_match_finite_differences_of_the_reference(leg, q, v, a):
    d = dyn(leg)
    dq, dv, da = d.derivatives(q, v, a)
    h = 1e-6
    for D, which in ((dq, 0), (dv, 1), (da, 2)):
        fd = np.empty((4, 4))
        for j in range(4):
            x_p = [q.copy(), v.copy(), a.copy()]
            x_m = [q.copy(), v.copy(), a.copy()]
            x_p[which][j] += h
            x_m[which][j] -= h
            fd[:, j] = (newton_euler_torques(leg, *x_p) - newton_euler_torques(leg, *x_m)) / (2 * h)
        np.testing.assert_allclose(D, fd, atol=1e-6)
    np.testing.assert_allclose(da, d.mass_matrix(q), atol=1e-12)


def test_friction_law_4_26_and_default_off():
    beta = np.array([0.1, 0.2, 0.3, 0.4])
    gamma = np.array([1.0, 2.0, 3.0, 4.0])
    fr = JointFriction(coulomb=beta, viscous=gamma)
    d0 = SwingLegDynamics(3)
    d1 = SwingLegDynamics(3, friction=fr)
    q = np.array([0.2, 0.5, -1.5, 0.3])
    v = np.array([0.5, -0.25, 0.0, 1.0])
    a = np.array([0.1, 0.2, -0.3, 0.4])
    assert d0.friction is None
    np.testing.assert_allclose(d0.torques(q, v, a), newton_euler_torques(3, q, v, a), atol=1e-12)
    expected_f = np.array([0.1 + 0.5, -0.2 - 0.5, 0.0, 0.4 + 4.0])  # β sgn(v) + γ v by hand
    np.testing.assert_allclose(d1.torques(q, v, a) - d0.torques(q, v, a), expected_f, atol=1e-12)
    np.testing.assert_allclose(d1.derivatives(q, v, a)[1] - d0.derivatives(q, v, a)[1], np.diag(gamma), atol=1e-12)
    with pytest.raises(InputError):
        JointFriction(coulomb=-1.0)


def test_batch_and_load_interface():
    d = dyn(4)
    rng = np.random.default_rng(4)
    Q, V, A = rng.normal(size=(3, 7, 4))
    ref = np.array([newton_euler_torques(4, *x) for x in zip(Q, V, A)])
    np.testing.assert_allclose(d.torques_batch(Q, V, A), ref, atol=1e-10)
    # three joints move, q4 stays at 0.2
    joints = (0, 1, 2)
    base = np.array([0.0, 0.0, 0.0, 0.2])
    out = d.load(Q[:, :3], V[:, :3], A[:, :3], joints=joints, q_fixed=base)
    for k in range(7):
        q = base.copy()
        q[:3] = Q[k, :3]
        v = np.r_[V[k, :3], 0.0]
        a = np.r_[A[k, :3], 0.0]
        np.testing.assert_allclose(out.tau[k], newton_euler_torques(4, q, v, a)[:3], atol=1e-10)
        dq, dv, da = d.derivatives(q, v, a)
        np.testing.assert_allclose(out.dtau_dq[k], dq[:3, :3], atol=1e-12)
        np.testing.assert_allclose(out.dtau_da[k], da[:3, :3], atol=1e-12)


def test_bad_input_is_rejected_with_the_leg_named():
    d = dyn(1)
    with pytest.raises(InputError, match="leg 1"):
        d.torques(np.zeros(3), np.zeros(4), np.zeros(4))
    with pytest.raises(InputError, match="non-finite"):
        d.torques([0, np.nan, 0, 0], np.zeros(4), np.zeros(4))
    with pytest.raises(InputError):
        SwingLegDynamics(5)
    with pytest.raises(InputError, match="rotation"):
        SwingLegDynamics(1, platform_rotation=2 * np.eye(3))
    with pytest.raises(InputError):
        d.load(np.zeros((3, 2)), np.zeros((3, 2)), np.zeros((3, 2)), joints=(0, 0))


def test_erratum_4_20_printed_gyroscopic_term_disagrees():
    """(4.20) prints ω × (I ω̇); Euler's equation has ω × (I ω).  With the
    isotropic link tensors of this model ω × (I ω) = 0, while the printed
    ω × (I ω̇) = I ω × ω̇ is not zero when ω̇ ∦ ω: the printed form disagrees
    with RNEA (and with Pinocchio's crba + nle, tested above)."""
    q = np.array([0.3, 0.5, -1.2, 0.4])
    v = np.array([1.0, -2.0, 1.5, 3.0])
    a = np.array([2.0, 1.0, -1.0, 0.5])
    corrected = newton_euler_torques(1, q, v, a)
    printed = newton_euler_torques(1, q, v, a, printed_euler=True)
    np.testing.assert_allclose(corrected, dyn(1).torques(q, v, a), atol=1e-12)
    assert np.max(np.abs(printed - dyn(1).torques(q, v, a))) > 1e-4


def test_swing_load_torques_and_derivatives_equal_the_per_sample_calls():
    """RneaLoad's torques and its derivative loop give, to the bit, what pin.rnea /
    pin.computeRNEADerivatives give sample by sample on a fresh Data (the optimiser's optima are
    compared to 1e-9 across rounds: a different sum order would show there first), with the
    holding torque of the locked q4, against the independent Newton–Euler reference, and
    survive pickling.  Fails if the derivative loop keeps Pinocchio's overwritten views (every
    sample would then hold the last one's)."""
    import pickle

    from kamambare.mechanics.loads import SwingLoad

    load = SwingLoad(3, locked={"q4": 0.2})
    rng = np.random.default_rng(7)
    th, dth, ddth = rng.normal(size=(3, 9, 3))
    tau = load.full_torques(th, dth, ddth)
    Dq, Dv, Da = load.full_derivatives(th, dth, ddth)
    m, d = load.model, load.model.createData()
    for k in range(9):
        q = load.q_ref.copy()
        q[load.idx_q] = th[k]
        v = np.zeros(m.nv)
        a = np.zeros(m.nv)
        v[load.idx_v], a[load.idx_v] = dth[k], ddth[k]
        np.testing.assert_array_equal(tau[k], pin.rnea(m, d, q, v, a))
        dq, dv, M = (x.copy() for x in pin.computeRNEADerivatives(m, d, q, v, a))
        np.testing.assert_array_equal(Dq[k], dq)
        np.testing.assert_array_equal(Dv[k], dv)
        np.testing.assert_array_equal(np.triu(Da[k]), np.triu(M))
        np.testing.assert_allclose(tau[k], newton_euler_torques(3, q, v, a), atol=1e-10)
    again = pickle.loads(pickle.dumps(load))
    np.testing.assert_array_equal(again.full_torques(th, dth, ddth), tau)
    from kamambare.mechanics import loads

    # the active joints' torques: the closed form (rnea_trig, to round-off), or with it off these loops
    np.testing.assert_allclose(load.torques(th, dth, ddth), tau[:, load.idx_v], rtol=0,
                               atol=1e-12 * np.abs(tau).max())
    loads.CLOSED_FORM = False
    try:
        np.testing.assert_array_equal(load.torques(th, dth, ddth), tau[:, load.idx_v])
    finally:
        loads.CLOSED_FORM = True
