"""The vectorised RNEA (kamambare.mechanics.rnea_batch) and RneaLoad's vectorised paths against
Pinocchio's per-sample calls; each check is also run on a perturbed model to show it can fail."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from kamambare.mechanics import loads
from kamambare.mechanics.loads import SwingLoad
from kamambare.mechanics.rnea_batch import AnalyticRnea, BatchRnea, supports
from kamambare.robot.model import build_leg_model

TILTED = np.array([2.5, -4.0, -8.6])  # a climb on an inclined wall: gravity off the platform normal


def _states(N: int, nv: int, seed: int):  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(seed)
    return np.array([0.1, 0.6, -2.17, 0.2][:nv]) + 0.8 * rng.normal(size=(N, nv)), \
        rng.normal(size=(N, nv)), 2.0 * rng.normal(size=(N, nv))


def _model(gravity=None, heavier: float = 0.0):  # type: ignore[no-untyped-def]
    m = build_leg_model(2)
    if gravity is not None:
        m.gravity = pin.Motion(np.asarray(gravity, float), np.zeros(3))
    if heavier:  # the perturbed model: link 3 heavier by a fraction
        Y = m.inertias[3]
        m.inertias[3] = pin.Inertia((1 + heavier) * Y.mass, Y.lever, (1 + heavier) * Y.inertia)
    return m


def _pin_rnea(m, Q, V, A):  # type: ignore[no-untyped-def]
    d = m.createData()
    return np.array([pin.rnea(m, d, q, v, a) for q, v, a in zip(Q, V, A)])


def _pin_derivatives(m, Q, V, A):  # type: ignore[no-untyped-def]
    d = m.createData()
    out = [[], [], []]
    for q, v, a in zip(Q, V, A):
        dq, dv, M = (np.array(x) for x in pin.computeRNEADerivatives(m, d, q, v, a))
        for k, x in enumerate((dq, dv, np.triu(M) + np.triu(M, 1).T)):
            out[k].append(x)
    return [np.array(x) for x in out]


def test_leg_model_is_supported_and_other_joints_are_not():
    assert supports(build_leg_model(2))
    free = pin.Model()
    free.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "ff")
    assert not supports(free)
    with pytest.raises(ValueError, match="revolute"):
        BatchRnea(free)


@pytest.mark.parametrize("gravity", [None, TILTED])
def test_batch_torques_equal_pinocchio_rnea(gravity):
    """All four joints moving (q4 included), standard and tilted gravity: to 1e-12 N m.  The same
    states on a model with link 3 5 % heavier differ by > 1e-3 N m (the check can fail)."""
    m = _model(gravity)
    Q, V, A = _states(64, 4, 1)
    ref = _pin_rnea(m, Q, V, A)
    for cls in (BatchRnea, AnalyticRnea):
        got = cls(m).torques(Q, V, A)
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)
    tau_an = AnalyticRnea(m).derivatives(Q, V, A, (0, 1, 2, 3))[0]
    np.testing.assert_allclose(tau_an, ref, rtol=0, atol=1e-12)
    assert np.abs(BatchRnea(_model(gravity, heavier=0.05)).torques(Q, V, A) - ref).max() > 1e-3


@pytest.mark.parametrize("gravity", [None, TILTED])
def test_batch_derivatives_equal_compute_rnea_derivatives(gravity):
    """∂τ/∂q, ∂τ/∂q̇, M of the closed form (AnalyticRnea) and of the tangent lanes (BatchRnea)
    against pin.computeRNEADerivatives sample by sample, to 1e-10; a perturbed model fails."""
    m = _model(gravity)
    Q, V, A = _states(40, 4, 2)
    ref = _pin_derivatives(m, Q, V, A)
    cols = (0, 1, 2, 3)
    for cls in (AnalyticRnea, BatchRnea):
        got = cls(m).derivatives(Q, V, A, cols)[1:]
        for g, r in zip(got, ref):
            np.testing.assert_allclose(g, r, rtol=0, atol=1e-10)
    bad = AnalyticRnea(_model(gravity, heavier=0.05)).derivatives(Q, V, A, cols)[1:]
    assert max(np.abs(g - r).max() for g, r in zip(bad, ref)) > 1e-4
    # a subset of columns in another order
    got = AnalyticRnea(m).derivatives(Q, V, A, (2, 0))[1:]
    for g, r in zip(got, ref):
        np.testing.assert_allclose(g, r[:, :, [2, 0]], rtol=0, atol=1e-10)


@pytest.mark.parametrize("gravity", [None, TILTED])
def test_complex_step_second_derivatives_equal_differences_of_the_exact_ones(gravity):
    """∂/∂q_c of the exact derivatives (complex step; q1, on the base, by the gravity rotation:
    none under the standard gravity, parallel to its axis) against central differences of them
    (h = 1e-5: truncation ≈ 1e-10 × the third derivatives); a perturbed model's fails."""
    m = _model(gravity)
    Q, V, A = _states(12, 4, 3)
    cols = (0, 1, 2, 3)
    an = AnalyticRnea(m)
    d2, base = an.dtheta_derivatives(Q, V, A, cols)
    for b, r in zip(base, an.derivatives(Q, V, A, cols)):
        np.testing.assert_allclose(b, r, rtol=0, atol=1e-12)
    h = 1e-5
    for c in range(4):
        Qp, Qm = Q.copy(), Q.copy()
        Qp[:, c] += h
        Qm[:, c] -= h
        for k, (p_, m_) in enumerate(zip(an.derivatives(Qp, V, A, cols), an.derivatives(Qm, V, A, cols))):
            fd = (p_ - m_) / (2 * h)
            np.testing.assert_allclose(d2[k][c], fd, rtol=0, atol=1e-7 * (1 + np.abs(fd).max()))
    bad = AnalyticRnea(_model(gravity, heavier=0.05)).dtheta_derivatives(Q, V, A, cols)[0]
    assert max(np.abs(b - g).max() for b, g in zip(bad, d2)) > 1e-4


def _both_paths(monkeypatch, load, *args, weights=None):  # type: ignore[no-untyped-def]
    """(per-sample Pinocchio, vectorised) results of torques, derivatives and the weighted Hessian
    (the closed form of rnea_trig off: it has its own tests, tests/mechanics/test_rnea_trig.py)."""
    monkeypatch.setattr(loads, "CLOSED_FORM", False)
    out = []
    for thr in (10**12, 0):
        for name in ("BATCH_TORQUES_MIN_N", "BATCH_DERIVATIVES_MIN_N", "BATCH_HESSIAN_MIN_N"):
            monkeypatch.setattr(loads, name, thr)
        res = [load.torques(*args), load.derivatives(*args)]
        if weights is not None:
            res.append(load.weighted_hessian(*args, weights))
        out.append(res)
    return out


@pytest.mark.parametrize("kw", [{}, {"locked": {"q4": 0.4}, "gravity": TILTED},
                                {"active": ("q2", "q3"), "locked": {"q1": 0.3, "q4": -0.2}}])
def test_swing_load_vectorised_path_equals_the_per_sample_one(monkeypatch, kw):
    """RneaLoad (the locked joints merged into their bodies for the batch): torques to 1e-12,
    derivatives to 1e-10, as the per-sample path; the exact Hessian within the per-sample
    path's forward differences (≈ 1e-8 relative: step √ε)."""
    load = SwingLoad(2, **kw)
    assert load._use_batch(1, 0) and load._batch is not None
    n = load.n
    th, dth, ddth = _states(30, n, 4)
    w = np.random.default_rng(5).normal(size=(30, n))
    (t0, D0, H0), (t1, D1, H1) = _both_paths(monkeypatch, load, th, dth, ddth, weights=w)
    np.testing.assert_allclose(t1, t0, rtol=0, atol=1e-12)
    for a, b in zip(D1, D0):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-10)
    scale = np.abs(H0).max()
    np.testing.assert_allclose(H1, H0, rtol=0, atol=1e-6 * scale)
    np.testing.assert_array_equal(H1, H1.transpose(0, 2, 1))


def test_exact_hessian_equals_central_differences_of_the_exact_derivatives(monkeypatch):
    """The vectorised weighted Hessian of φ = λᵀτ against an independent one: central differences
    (h = 1e-5) of the exact first derivatives in every variable, θ̇ and θ̈ included (which the
    Hessian takes from the Christoffel form and symmetry), to 1e-8 relative; the per-sample
    forward-difference Hessian is ≈ 1e-8 off, and a Hessian with its θ̇θ̇ block dropped fails."""
    for name in ("BATCH_DERIVATIVES_MIN_N", "BATCH_HESSIAN_MIN_N"):
        monkeypatch.setattr(loads, name, 0)
    monkeypatch.setattr(loads, "CLOSED_FORM", False)  # (rnea_trig's own: tests/mechanics/test_rnea_trig.py)
    load = SwingLoad(2, gravity=TILTED)
    N, n = 10, 3
    th, dth, ddth = _states(N, n, 6)
    w = np.random.default_rng(8).normal(size=(N, n))
    H = load.weighted_hessian(th, dth, ddth, w)
    x = [th, dth, ddth]
    ref = np.empty((N, 3 * n, 3 * n))
    h = 1e-5
    for s in range(3):
        for b in range(n):
            xp = [y.copy() for y in x]
            xm = [y.copy() for y in x]
            xp[s][:, b] += h
            xm[s][:, b] -= h
            gp = np.concatenate([np.einsum("ja,jab->jb", w, D) for D in load.derivatives(*xp)], axis=1)
            gm = np.concatenate([np.einsum("ja,jab->jb", w, D) for D in load.derivatives(*xm)], axis=1)
            ref[:, :, s * n + b] = (gp - gm) / (2 * h)
    scale = np.abs(ref).max()
    np.testing.assert_allclose(H, ref, rtol=0, atol=1e-8 * scale)
    broken = H.copy()
    broken[:, n:2 * n, n:2 * n] = 0.0
    assert np.abs(broken - ref).max() > 1e-3 * scale


def test_sqp_swing_energy_equal_on_both_paths(monkeypatch):
    """The coupled SQP of the leg-2 swing (J_m = 5e-6) at N = 100 and 1000 with the load's
    vectorised path forced on, forced off with the closed form of rnea_trig (the small-N path) and
    with neither (the per-sample Pinocchio path, the older code): the same Joule loss to 1e-9
    relative; with link 3 5 % heavier (on the vectorised path) it differs by > 1e-4."""
    from optimiser_swing import swing_problem

    from kamambare.optimise.coupled import solve_coupled

    for N in (100, 1000):
        res = []
        for thr, trig in ((10**12, False), (0, False), (10**12, True)):
            for name in ("BATCH_TORQUES_MIN_N", "BATCH_DERIVATIVES_MIN_N", "BATCH_HESSIAN_MIN_N"):
                monkeypatch.setattr(loads, name, thr)
            monkeypatch.setattr(loads, "CLOSED_FORM", trig)
            sol = solve_coupled(swing_problem(J_m=5e-6, N=N), SwingLoad(2))
            assert sol.converged
            res.append(sol.energy.joule_J)
        assert res[1] == pytest.approx(res[0], rel=1e-9), (N, res)
        assert res[2] == pytest.approx(res[0], rel=1e-9), (N, res)
        if N == 100:
            heavy = loads.RneaLoad(_model(heavier=0.05), SwingLoad(2).joint_names)
            bad = solve_coupled(swing_problem(J_m=5e-6, N=N), heavy).energy.joule_J
            assert abs(bad - res[0]) > 1e-4 * res[0]


@pytest.mark.parametrize("friction", [False, True])
def test_swing_leg_dynamics_batch_equals_per_sample(monkeypatch, friction):
    """SwingLegDynamics.torques_batch and .load on the vectorised path (a tilted platform, friction
    (4.26) on or off) equal the per-sample Pinocchio path: torques to 1e-12, derivatives to 1e-10.
    The switch is RneaLoad's (``loads.BATCH_*_MIN_N``, one for both loads): the batch object is
    called on the forced-vectorised pass only (fails if the thresholds stop reaching this class)."""
    from kamambare.mechanics.dynamics import JointFriction, SwingLegDynamics

    R = pin.utils.rpyToMatrix(0.3, -0.8, 0.2)
    fr = JointFriction(coulomb=np.array([0.02, 0.03, 0.01, 0.02]), viscous=0.4) if friction else None
    d = SwingLegDynamics(2, platform_rotation=R, friction=fr)
    calls = []
    batch = d._batch
    for name in ("torques", "derivatives"):
        f = getattr(batch, name)
        monkeypatch.setattr(batch, name, lambda *a, _f=f, _n=name, **k: calls.append(_n) or _f(*a, **k))
    Q, V, A = _states(25, 4, 9)
    res = []
    for thr in (10**12, 0):
        monkeypatch.setattr(loads, "BATCH_TORQUES_MIN_N", thr)
        monkeypatch.setattr(loads, "BATCH_DERIVATIVES_MIN_N", thr)
        ls = d.load(Q[:, :3], V[:, :3], A[:, :3], joints=(0, 1, 2), q_fixed=[0, 0, 0, 0.3])
        res.append((d.torques_batch(Q, V, A), ls))
        assert calls == ([] if thr else ["derivatives", "torques"]), (thr, calls)
    (t0, l0), (t1, l1) = res
    np.testing.assert_allclose(t1, t0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(l1.tau, l0.tau, rtol=0, atol=1e-12)
    for x in ("dtau_dq", "dtau_dv", "dtau_da"):
        np.testing.assert_allclose(getattr(l1, x), getattr(l0, x), rtol=0, atol=1e-10)
