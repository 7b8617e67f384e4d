"""The closed form of kamambare.mechanics.rnea_trig (RneaLoad's path below the BATCH_* sample
counts) against independent computations: Pinocchio's per-sample ``computeRNEADerivatives`` and
``rnea`` (the same load with ``CLOSED_FORM`` off), and the weighted Hessian against central
differences of Pinocchio's exact first derivatives.  Each check is also run where it must fail."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from kamambare.mechanics import loads
from kamambare.mechanics.loads import RneaLoad, SwingLoad
from kamambare.mechanics.rnea_trig import TrigDynamics

TILTED = np.array([2.5, -4.0, -8.6])  # a climb on an inclined wall: gravity off the platform normal

CASES = [  # (leg, active, locked, gravity)
    (2, ("q1", "q2", "q3"), None, None),
    (2, ("q1", "q2", "q3"), {"q4": 0.4}, TILTED),
    (1, ("q1", "q2", "q3"), None, TILTED),
    (3, ("q2", "q3", "q4"), {"q1": 0.3}, None),  # no joint on the base among the active ones
]


def _states(N: int, seed: int):  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(seed)
    th = np.array([0.1, 0.6, -2.17]) + 0.8 * rng.normal(size=(N, 3))
    return th, rng.normal(size=(N, 3)), 2.0 * rng.normal(size=(N, 3)), rng.normal(size=(N, 3))


def _pin_path(load: RneaLoad, monkeypatch):  # type: ignore[no-untyped-def]
    """The same load's Pinocchio per-sample path (the reference)."""
    monkeypatch.setattr(loads, "CLOSED_FORM", False)


@pytest.mark.parametrize("leg,active,locked,gravity", CASES)
def test_trig_equals_pinocchio_torques_and_derivatives(leg, active, locked, gravity, monkeypatch):
    """τ to 1e-12, ∂τ/∂θ, ∂τ/∂θ̇ and M to 1e-11 of their scale against Pinocchio (per sample), for
    four legs/joint sets/gravities; the closed form is in use (``_trig`` built).  Can fail: the closed
    form of the same joints under the other gravity (the tilted wall's for the default's and back:
    another model) is > 1e-8 off.  (Measured: τ 8e-16 – 1.3e-15, ∂τ/∂θ 5e-16 – 2.6e-15, ∂τ/∂θ̇
    1.7e-15 – 5.4e-15, M 7.5e-16 – 3.1e-15 of their scale; the locked q4 moved was tried as the
    failing case: its torques on q1–q3 did not change, 4e-15.)"""
    load = SwingLoad(leg, active=active, locked=locked, gravity=gravity)
    th, dth, ddth, _ = _states(60, leg)
    tau = load.torques(th, dth, ddth)
    D = load.derivatives(th, dth, ddth)
    assert load._trig is not None
    with monkeypatch.context() as m:
        _pin_path(load, m)
        tau0 = load.torques(th, dth, ddth)
        D0 = load.derivatives(th, dth, ddth)
    errs = [np.abs(tau - tau0).max() / np.abs(tau0).max()]
    errs += [np.abs(x - x0).max() / np.abs(x0).max() for x, x0 in zip(D, D0)]
    print(f"τ {errs[0]:.1e}, ∂τ/∂θ {errs[1]:.1e}, ∂τ/∂θ̇ {errs[2]:.1e}, M {errs[3]:.1e} of their scale")
    assert errs[0] <= 1e-12 and max(errs[1:]) <= 1e-11
    other = SwingLoad(leg, active=active, locked=locked, gravity=None if gravity is not None else TILTED)
    assert other._use_trig() is not None
    assert np.abs(other.torques(th, dth, ddth) - tau0).max() > 1e-8 * np.abs(tau0).max()


@pytest.mark.parametrize("leg,active,locked,gravity", CASES[:2] + CASES[3:])
def test_trig_hessian_equals_differences_of_pinocchio_derivatives(leg, active, locked, gravity, monkeypatch):
    """The exact weighted Hessian against central differences (h = 1e-6) of Pinocchio's exact
    derivatives in every one of θ, θ̇, θ̈ (a computation that shares nothing with the closed form):
    agreement to the differences' O(h²) ≈ 1e-9 relative; the old forward-difference Hessian is ≈ 1e-8
    off; and the check fails for the Hessian of other weights."""
    load = SwingLoad(leg, active=active, locked=locked, gravity=gravity)
    th, dth, ddth, w = _states(40, 10 + leg)
    H = load.weighted_hessian(th, dth, ddth, w)
    n, x = 3, [th, dth, ddth]
    Hf = np.zeros_like(H)
    with monkeypatch.context() as m:
        _pin_path(load, m)
        for p in range(3):
            for b in range(n):
                h = 1e-6
                xp = [y.copy() for y in x]
                xm = [y.copy() for y in x]
                xp[p][:, b] += h
                xm[p][:, b] -= h
                dp, dm = load.derivatives(*xp), load.derivatives(*xm)
                for s in range(3):
                    Hf[:, s * n:(s + 1) * n, p * n + b] = (np.einsum("ja,jab->jb", w, dp[s])
                                                           - np.einsum("ja,jab->jb", w, dm[s])) / (2 * h)
        H_fd = load.weighted_hessian(th, dth, ddth, w)  # the Pinocchio path's (forward differences)
    scale = np.abs(Hf).max()
    assert np.abs(H - Hf).max() <= 1e-8 * scale
    for r in range(3):  # block by block, each against its own size (the θ̇θ̇, θθ̇ … blocks are small)
        for c in range(3):
            blk = (slice(None), slice(r * n, (r + 1) * n), slice(c * n, (c + 1) * n))
            assert np.abs(H[blk] - Hf[blk]).max() <= 1e-6 * np.abs(Hf[blk]).max() + 1e-9 * scale
    assert np.abs(H - H.transpose(0, 2, 1)).max() == 0.0
    assert np.abs(H[:, 2 * n:, 2 * n:]).max() == 0.0 and np.abs(H[:, n:2 * n, 2 * n:]).max() == 0.0
    assert np.abs(H_fd - Hf).max() <= 1e-6 * scale  # the old one: same Hessian, to its O(h)
    H_other = load.weighted_hessian(th, dth, ddth, w * np.array([1.0, 1.01, 1.0]))
    assert np.abs(H_other - Hf).max() > 1e-4 * scale  # the check can fail


def test_same_point_hessian_reuses_the_derivatives_pass():
    """The SQP's order: derivatives at a point, then the Hessian there: Φ's θ-derivatives computed
    once (the kept point), and the kept point is refreshed at a new θ (not a stale Hessian)."""
    load = SwingLoad(2)
    th, dth, ddth, w = _states(30, 3)
    load.derivatives(th, dth, ddth)
    kept = load._trig_point[1]
    H1 = load.weighted_hessian(th, dth, ddth, w)
    assert load._trig_point[1] is kept
    th2 = th + 0.1
    H2 = load.weighted_hessian(th2, dth, ddth, w)
    assert load._trig_point[1] is not kept
    fresh = SwingLoad(2).weighted_hessian(th2, dth, ddth, w)
    np.testing.assert_array_equal(H2, fresh)
    assert np.abs(H2 - H1).max() > 1e-3 * np.abs(H1).max()
    import pickle

    again = pickle.loads(pickle.dumps(load))  # the cache is not pickled; the closed form is
    assert again._trig_point is None and again._trig is not None
    np.testing.assert_array_equal(again.weighted_hessian(th2, dth, ddth, w), H2)


def test_a_model_outside_the_form_is_refused():
    """A prismatic joint (τ polynomial, not trigonometric, in its coordinate): the fit's check
    against pin.rnea fails, TrigDynamics raises, RneaLoad keeps Pinocchio's path (same torques)."""
    m = pin.Model()
    j1 = m.addJoint(0, pin.JointModelRZ(), pin.SE3.Identity(), "r1")
    m.appendBodyToJoint(j1, pin.Inertia(1.0, np.array([0.2, 0.0, 0.0]), np.diag([0.01, 0.02, 0.03])),
                        pin.SE3.Identity())
    j2 = m.addJoint(j1, pin.JointModelPX(), pin.SE3(np.eye(3), np.array([0.3, 0.0, 0.0])), "p2")
    m.appendBodyToJoint(j2, pin.Inertia(0.5, np.array([0.1, 0.05, 0.0]), np.diag([0.01, 0.01, 0.01])),
                        pin.SE3.Identity())
    j3 = m.addJoint(j2, pin.JointModelRY(), pin.SE3(np.eye(3), np.array([0.2, 0.0, 0.0])), "r3")
    m.appendBodyToJoint(j3, pin.Inertia(0.3, np.array([0.1, 0.0, 0.02]), np.diag([0.01, 0.01, 0.01])),
                        pin.SE3.Identity())
    m.gravity = pin.Motion(TILTED, np.zeros(3))
    load = RneaLoad(m, ["r1", "p2", "r3"])
    th, dth, ddth, _ = _states(20, 5)
    tau = load.torques(th, dth, ddth)
    assert load._trig is None
    d = m.createData()
    ref = np.array([pin.rnea(m, d, q, v, a) for q, v, a in zip(th, dth, ddth)])
    np.testing.assert_allclose(tau, ref, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="trigonometric"):
        TrigDynamics(3, lambda q: np.eye(3), lambda q: np.array([q[1], 0.0, 0.0]),
                     lambda q, v, a: a + np.array([q[1], 0.0, 0.0]), (True, False, False))


def test_four_joints_keep_the_other_paths():
    """Four active joints (a basis of 375 terms > MAX_BASIS): no closed form, Pinocchio's path, the
    same torques as pin.rnea; three joints of the same leg have it."""
    load = SwingLoad(2, active=("q1", "q2", "q3", "q4"), locked={})
    rng = np.random.default_rng(4)
    th, dth, ddth = rng.normal(size=(3, 12, 4))
    tau = load.torques(th, dth, ddth)
    assert load._trig is None
    np.testing.assert_array_equal(tau, load.full_torques(th, dth, ddth)[:, load.idx_v])
    three = SwingLoad(2)
    three.torques(th[:, :3], dth[:, :3], ddth[:, :3])
    assert three._trig is not None


def test_trig_identification_is_checked_against_rnea():
    """The check compares the fitted τ with the reference it is given: a reference with a velocity
    term the masses do not imply (viscous friction) is refused."""
    load = SwingLoad(2)
    model, data = load.model, load.model.createData()
    iv, iq = load.idx_v, load.idx_q

    def full(q):  # type: ignore[no-untyped-def]
        Q = load.q_ref.copy()
        Q[iq] = q
        return Q

    def mass(q):  # type: ignore[no-untyped-def]
        return loads.mirror_upper(pin.crba(model, data, full(q)))[np.ix_(iv, iv)]

    def grav(q):  # type: ignore[no-untyped-def]
        return pin.computeGeneralizedGravity(model, data, full(q))[iv].copy()

    def rnea(q, v, a):  # type: ignore[no-untyped-def]
        V, A = np.zeros(model.nv), np.zeros(model.nv)
        V[iv], A[iv] = v, a
        return pin.rnea(model, data, full(q), V, A)[iv].copy()

    ok = TrigDynamics(3, mass, grav, rnea, (True, False, False))
    assert ok.check_error < 1e-13
    with pytest.raises(ValueError, match="trigonometric"):
        TrigDynamics(3, mass, grav, lambda q, v, a: rnea(q, v, a) + 1e-3 * v, (True, False, False))
    # a component of small scale checked against its own: g of the joint gravity does not load (q1's
    # vertical axis: 0) given a term outside the basis (2e-13 q1³ N m): 2.3e-11 of the whole g, 2.3e-8 on
    # the floored component scale — under
    # the whole-matrix test alone (the check before) it passed
    g_scale = np.abs(np.array([grav(q) for q in np.random.default_rng(0).uniform(-3, 3, (20, 3))])).max(axis=0)
    c = int(np.argmin(g_scale))
    assert g_scale[c] <= 1e-12 * g_scale.max()

    def grav_off(q):  # type: ignore[no-untyped-def]
        g = grav(q)
        g[c] += 2e-13 * q[0] ** 3
        return g

    with pytest.raises(ValueError, match="trigonometric"):
        TrigDynamics(3, mass, grav_off, rnea, (True, False, False))


def test_bad_input_is_refused():
    load = SwingLoad(2)
    th, dth, ddth, w = _states(10, 1)
    with pytest.raises(loads.InputError):
        load.torques(th[:, :2], dth, ddth)
    bad = th.copy()
    bad[3, 1] = np.nan
    with pytest.raises(loads.InputError):
        load.derivatives(bad, dth, ddth)
    with pytest.raises(loads.InputError):
        load.weighted_hessian(th, dth, ddth, w[:, :2])


def test_blocks_equal_one_pass(monkeypatch):
    """The basis's derivatives in blocks (rnea_trig.BLOCK, here 7 samples, a ragged last block) equal
    the one-pass ones to round-off (BLAS picks its kernel by size), and so do the derivatives and the
    Hessian built on them; a block that skipped samples would leave them uninitialised."""
    from kamambare.mechanics import rnea_trig

    load = SwingLoad(2, gravity=TILTED)
    th, dth, ddth, w = _states(30, 21)
    one = [load.derivatives(th, dth, ddth), load.weighted_hessian(th, dth, ddth, w)]
    monkeypatch.setattr(rnea_trig, "BLOCK", 7)
    load._trig_point = None
    blocked = [load.derivatives(th, dth, ddth), load.weighted_hessian(th, dth, ddth, w)]
    for a, b in zip(one[0] + (one[1],), blocked[0] + (blocked[1],)):
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-14 * np.abs(a).max())
