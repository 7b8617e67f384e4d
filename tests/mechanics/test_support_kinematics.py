"""The support load's grip-frame kinematics in closed form (SupportLoad._chain_terms) against
Pinocchio's passes: the drift γ = J̇ v, its derivatives ∂γ/∂v and (∂γ/∂q) t, and the frame
Jacobians' variations δJ_c along t — and the whole load (τ, every derivative, the dependent
series) by either path."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from test_distribution import (  # (tests/mechanics on the path)
    _derivative_gap,
    _grasp_load_pair,
    chain_with,
)

import kamambare.mechanics.support_load as sl
from kamambare.mechanics.support_load import SupportLoad


def _pinocchio_terms(load, Q, V, X):  # type: ignore[no-untyped-def]
    """γ, δJ_c, (∂γ/∂q) X, ∂γ/∂v by Pinocchio, a sample at a time."""
    m, d = load.model, load.data
    K, nc = len(Q), load.n_con
    gam = load._drift(Q, V)
    dJ = load._jacobian_variations(Q, X)
    dgam = np.empty((K, nc, X.shape[2]))
    dgdv = np.empty((K, nc, m.nv))
    for k in range(K):
        pin.computeForwardKinematicsDerivatives(m, d, Q[k], V[k], np.zeros(m.nv))
        for c, f in enumerate(load.frames):
            _, aq, av, _ = pin.getFrameAccelerationDerivatives(m, d, f, pin.LOCAL)
            dgam[k, 6 * c:6 * c + 6] = aq @ X[k]
            dgdv[k, 6 * c:6 * c + 6] = av
    return gam, dJ, dgam, dgdv


def _case(seed: int = 0):  # type: ignore[no-untyped-def]
    """A support load on stage I's chain, configurations on the closure, and velocities and
    directions of order 1 in every coordinate (not only the tangents': the closed form holds for
    any v and t)."""
    exact, _, x = _grasp_load_pair()
    exact.batch_min = exact.closed_form_min = exact.jacobians_min = exact.integrate_min = 0  # (the closed forms for any number of samples)
    exact.torques(*x)
    Q, J = exact._Q, exact._J
    rng = np.random.default_rng(seed)
    V = rng.normal(size=(len(Q), exact.model.nv))
    X = rng.normal(size=(len(Q), exact.model.nv, 3))
    return exact, Q, J, V, X


def _gap(a, b) -> float:  # type: ignore[no-untyped-def]
    return max(float(np.abs(x - y).max()) / max(1.0, float(np.abs(y).max())) for x, y in zip(a, b))


def test_chain_terms_equal_pinocchio():
    load, Q, J, V, X = _case()
    assert load._chains is not None and load._chains.shape == (2, 4)
    closed = load._chain_terms(J, V, X)
    ref = _pinocchio_terms(load, Q, V, X)
    assert _gap(closed, ref) < 1e-12
    assert np.array_equal(load._chain_terms(J, V), closed[0])  # γ alone: the same numbers
    assert max(float(np.abs(r).max()) for r in ref) > 0.1  # (not a comparison of zeros)


def test_chain_terms_check_sees_the_chain_order_reversed(monkeypatch):
    """The same comparison with the blocks' order reversed (the sums over the joints before each
    one instead of after) fails."""
    load, Q, J, V, X = _case()
    ref = _pinocchio_terms(load, Q, V, X)
    monkeypatch.setattr(sl, "_suffix", sl._prefix)
    assert _gap(load._chain_terms(J, V, X), ref) > 1e-2


@pytest.mark.parametrize("model", ["grasp", "weld"])
def test_load_with_closed_form_kinematics_equals_pinocchio_passes(model, monkeypatch):
    """The whole load (τ, its derivatives, the dependent joints' series) with the closed form and
    with Pinocchio's passes, on a path whose samples move (warm-started positions with the
    second-order predictor, which uses the drift too), to round-off."""
    ch = chain_with(model)
    n = 12
    t = np.linspace(1, n, n) / n
    x0 = ch.chart_values(ch.q_start)
    # (a path away from the chart's singular set: cond(J_dep) ≤ 220 on it — where it nears a
    # singularity, cond 1e4, q is fixed by Newton's tolerance only to 1e-13 and ∂θ̈_d/∂θ, through
    # J_dep⁻¹ twice, to 1e-5 by either path)
    xs = [(x0 + np.c_[s * 0.2 * t ** 2, s * 0.15 * t ** 2], np.c_[0.4 * t, -0.3 * t],
           np.c_[0.4 + 0 * t, -0.3 + 0 * t]) for s in (1.0, 1.3)]
    a = SupportLoad(ch)
    a.batch_min = a.closed_form_min = a.jacobians_min = a.integrate_min = 0  # (the closed forms for any number of samples: 12 here)
    monkeypatch.setattr(SupportLoad, "kinematics", "pinocchio")
    b = SupportLoad(ch)
    assert a._chains is not None and a._fk is not None and a._flat
    assert b._chains is None and b._fk is None and not b._flat
    for x in xs:
        la, lb = a.load(*x), b.load(*x)
        assert np.abs(la.tau - lb.tau).max() < 1e-12
        # (the residuals and steps differ at round-off, so the positions differ within what
        # Newton's tolerance ‖r‖∞ ≤ 1e-14 fixes them to, ≈ 4e-14 here; the dependent joints'
        # ∂θ̈_d/∂θ amplify that through J_dep⁻¹)
        assert np.abs(a._Q - b._Q).max() < 2e-13
        sv = np.linalg.svd(a._J[:, :, a.dep_v], compute_uv=False)
        assert (sv[:, 0] / sv[:, -1]).max() < 300
        assert _derivative_gap(la, lb) < 1e-10
        ta, da = a.with_dependent(*x)
        tb, db = b.with_dependent(*x)
        assert np.abs(ta - tb).max() < 1e-12 and np.abs(da.tau - db.tau).max() < 1e-12


@pytest.mark.parametrize("scale", [0.3, 1e-3, 1e-8, 0.0])
def test_batched_integrate_equals_pinocchio(scale, monkeypatch):
    """SupportLoad._integrate (all samples at once: the free flyer's M₀ exp6(v) by quaternions,
    q + v for the joints) against pin.integrate a sample at a time, for steps from the predictor's
    (0.3) to Newton's last (1e-8) and none; and the check fails with the translation's V(ω)
    reduced to the identity (the cross products dropped)."""
    load, Q, _, _, _ = _case()
    rng = np.random.default_rng(2)
    m = load.model
    Q = np.vstack([Q, [pin.randomConfiguration(m, -np.ones(m.nq), np.ones(m.nq)) for _ in range(8)]])
    V = rng.normal(size=(len(Q), m.nv)) * scale
    ref = np.array([pin.integrate(m, q, v) for q, v in zip(Q, V)])
    assert load._flat
    assert np.abs(load._integrate(Q, V) - ref).max() < 1e-15
    if scale == 0.3:
        monkeypatch.setattr(np, "cross", lambda a, b: np.zeros_like(a))
        assert np.abs(load._integrate(Q, V) - ref).max() > 1e-3


def test_closure_residual_and_jacobian_equal_pinocchio(monkeypatch):
    """SupportLoad._jacobians by the composed placements (all samples at once: the residual
    log6(G⁻¹ ᵒM_A) and the LOCAL grip-frame Jacobians) against Pinocchio's passes a sample at a
    time, on the closure (residuals ≈ 1e-15: log6's small-angle series) and at random
    configurations (grip frames up to π from their grips: beyond 3 rad Pinocchio's log6 is
    used); and the check fails with one joint axis reversed."""
    load, Q, _, _, _ = _case()
    m = load.model
    np.random.seed(4)  # (pin.randomConfiguration draws from numpy's global generator)
    Qr = np.array([pin.randomConfiguration(m, -np.ones(m.nq), np.ones(m.nq)) for _ in range(40)])
    ref = SupportLoad.__new__(SupportLoad)
    ref.__dict__.update(load.__dict__)
    ref._fk = None
    for X in (Q, Qr):
        R0, J0 = ref._jacobians(X)
        R1, J1 = load._jacobians(X)
        assert np.abs(J1 - J0).max() < 1e-14 and np.abs(R1 - R0).max() < 1e-13
    assert np.abs(ref._jacobians(Q)[0]).max() < 1e-13  # (on the closure)
    assert np.abs(ref._jacobians(Qr)[0]).max() > 1.0
    iv, P, Pp, a = load._fk[0][1][1]
    fk = list(load._fk)
    fk[0] = (fk[0][0], [*fk[0][1][:1], (iv, tuple(-x if k else x for k, x in enumerate(P)), Pp, -a),
                        *fk[0][1][2:]], fk[0][2])
    monkeypatch.setattr(load, "_fk", fk)
    assert np.abs(load._jacobians(Qr)[1] - ref._jacobians(Qr)[1]).max() > 1e-2


def test_below_closed_form_min_the_load_is_pinocchios_bit_for_bit(monkeypatch):
    """A call on fewer than closed_form_min samples (500: the cycles' N ≤ 400) is
    the reference's bit for bit; from closed_form_min on the closed forms are used."""
    exact, _, x = _grasp_load_pair()
    monkeypatch.setattr(SupportLoad, "kinematics", "pinocchio")
    ref = SupportLoad(exact.chain)
    la, lb = exact.load(*x), ref.load(*x)
    for u, w in ((la.tau, lb.tau), (la.dtau_dq, lb.dtau_dq), (la.dtau_dv, lb.dtau_dv),
                 (la.dependent.d_ddtheta, lb.dependent.d_ddtheta), (exact._Q, ref._Q)):
        assert np.array_equal(u, w)
    used = []
    real = exact._chain_terms
    monkeypatch.setattr(exact, "_chain_terms", lambda *a: used.append(1) or real(*a))
    exact.load(*x)
    assert not used
    exact.closed_form_min = len(x[0])
    exact.load(x[0] + 1e-4, x[1], x[2])
    assert used


def _textbook(load, Q, V):  # type: ignore[no-untyped-def]
    """The residual, LOCAL grip Jacobians, drift and q ⊕ v by Pinocchio's calls a sample at a time,
    written out as the functions read before their loops bound the calls once."""
    m, d = load.model, load.data
    K, nc = len(Q), load.n_con
    R, J, gam = np.empty((K, nc)), np.empty((K, nc, m.nv)), np.empty((K, nc, 1))
    for k in range(K):
        pin.computeJointJacobians(m, d, Q[k])
        for c, (Gi, f) in enumerate(zip(load.grip_inv, load.frames)):
            R[k, 6 * c:6 * c + 6] = pin.log6(Gi * pin.updateFramePlacement(m, d, f)).vector
            J[k, 6 * c:6 * c + 6] = pin.getFrameJacobian(m, d, f, pin.LOCAL)
    for k in range(K):
        pin.forwardKinematics(m, d, Q[k], V[k], np.zeros(m.nv))
        for c, f in enumerate(load.frames):
            gam[k, 6 * c:6 * c + 6, 0] = pin.getFrameAcceleration(m, d, f, pin.LOCAL).vector
    Qn = np.array([pin.integrate(m, q, v) for q, v in zip(Q, V)])
    return R, J, gam, Qn


def test_pinocchio_loops_equal_the_textbook_calls_bit_for_bit():
    """The reference path's per-sample loops (_jacobians, _drift, _integrate: what the default and
    drive cycles run below closed_form_min and each kernel's own minimum) give Pinocchio's per-sample calls bit for bit, off the
    closure too; and the comparison fails when two grip frames' rows are swapped."""
    load, Q, _, V, _ = _case()
    load._cf = load._cf_jac = load._cf_int = False  # (the reference path, as a call on fewer than closed_form_min samples)
    rng = np.random.default_rng(7)
    Qo = Q.copy()
    Qo[:, 7:] += 0.05 * rng.normal(size=Qo[:, 7:].shape)  # (off the closure: residuals of order 0.1)
    for X in (Q, Qo):
        R0, J0, g0, Qn0 = _textbook(load, X, V)
        R1, J1 = load._jacobians(X)
        np.testing.assert_array_equal(R1, R0)
        np.testing.assert_array_equal(J1, J0)
        np.testing.assert_array_equal(load._drift(X, V), g0)
        np.testing.assert_array_equal(load._integrate(X, V), Qn0)
    assert np.abs(R0).max() > 1e-3
    # (the rows of the two grips swapped in the grip-row table, built once: the check sees it)
    t = load._grip_inv_rows
    load._grip_inv_rows = [(Gi, f, rc) for (Gi, f, _), (_, _, rc) in zip(t, t[::-1])]
    assert not np.array_equal(load._jacobians(Qo)[1], J0)


def test_gauss_legendre_nodes_cached_read_only():
    """The drive's Gauss nodes are numpy's leggauss, computed once per K and not writable."""
    from kamambare.mechanics.drive import _gauss_legendre

    x, w = _gauss_legendre(4)
    x0, w0 = np.polynomial.legendre.leggauss(4)
    np.testing.assert_array_equal(x, x0)
    np.testing.assert_array_equal(w, w0)
    assert _gauss_legendre(4)[0] is x
    with pytest.raises(ValueError):
        x[0] = 0.0
