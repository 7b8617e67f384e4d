"""Three gripping legs on a level platform keep one degree of freedom (SPEC §3, issue 11).

With link 5 normal to the surface and the platform level, each gripping leg imposes
one constraint, (ρ − L2)² + (h − L4 − L5)² = L3², on (x, y, z, yaw) of the platform:
three legs leave one freedom.  Measured here at the walk's own three-leg stance
(stage II (l=4), legs 1, 2, 3 grip): J_c (18 × 18 on the active coordinates) has
rank 17, and the platform rises 20 mm with all three grips fixed, closure ≤ 1e-13.
"""

import numpy as np
import pytest

from kamambare import gait
from kamambare.gait.planner import build_walk
from kamambare.gait.scenario import default_scenario
from kamambare.mechanics.closed_chain import SupportChain


@pytest.fixture(scope="module")
def stance():
    sc = default_scenario()
    ctx = gait.WalkContext.from_scenario(sc)
    stages = build_walk(sc)
    state = gait.initial_state(ctx)
    for st in stages:
        if st.spec.kind == "swing" and len(st.spec.grounded) == 3:
            return SupportChain(ctx.model, st.spec.grounded, state.q, (), stage=st.spec.name,
                                gravity_world=ctx.gravity)
        state = st.end_state(ctx, state)
    raise AssertionError("the default walk has no three-grip stance")


def close_with(chain, fixed: dict, iters: int = 40) -> tuple[np.ndarray, float]:
    """Gauss–Newton on the grips' residual r(q) = 0 with the chart coordinates in
    ``fixed`` (index → value) held, the others free; returns q and ‖r‖∞."""
    q = chain.q_start.copy()
    idx = list(fixed)
    chain._set_chart(q, np.array(idx), np.array([fixed[i] for i in idx]))
    free = np.array([i for i in range(chain.n_act) if i not in idx])
    err = np.inf
    for _ in range(iters):
        r, J = chain.constraint_jacobian(q)
        err = float(np.abs(r).max())
        if err < 1e-14:
            break
        K = chain._chart_jacobian(q, J)
        dw = np.zeros(chain.n_act)
        dw[free] = np.linalg.lstsq(K[:, free], -r, rcond=None)[0]
        q = chain._step(q, dw)
    return q, err


def test_level_three_grip_stance_keeps_one_freedom(stance):
    _, J = stance.constraint_jacobian(stance.q_start)
    s = np.linalg.svd(J[:, stance.active_v], compute_uv=False)
    assert J[:, stance.active_v].shape == (18, 18)
    assert s[-1] < 1e-10 * s[0] < s[-2]  # rank 17 of 18
    # a finite motion with all three grips fixed: the platform rises 20 mm
    z0 = stance.q_start[2]
    q, err = close_with(stance, {2: z0 + 0.02})
    assert err < 1e-13
    assert q[2] - z0 == pytest.approx(0.02, abs=1e-12)
    assert np.abs(q - stance.q_start).max() > 1e-3  # the legs moved to follow
    # one constraint too many (x held as well) and there is no closure: the test can fail
    _, err2 = close_with(stance, {0: stance.q_start[0], 2: z0 + 0.02})
    assert err2 > 1e-6


def test_grasp_holds_a_three_grip_stance_without_a_rank_cut_off(stance):
    """The grasp's distribution QP on the rank-17 stance: the equations of motion hold
    (CRBA/nle, independent of the RNEA it used), the wrenches within their bounds, the
    QP's KKT conditions met — the swing leg moving, so the holding torques vary."""
    import pinocchio as pin

    from kamambare.mechanics.contact import ContactSpec, normal_basis, wrench_rows

    ch = SupportChain(stance.model, stance.grounded, stance.q_start, (), stage=stance.stage,
                      contact=ContactSpec(model="grasp"), surface_normal=(0.0, 0.0, 1.0))
    swing = next(leg for leg in (1, 2, 3, 4) if leg not in ch.grounded)
    li = ch.legs[swing]
    q0 = ch.q_start[list(li.idx_q)]
    K = 5
    Qs = q0 + np.outer(np.linspace(0, 1, K), [0.1, 0.2, -0.1, 0.0])
    Vs = np.tile([0.05, 0.1, -0.05, 0.0], (K, 1))
    As = np.tile([0.01, -0.02, 0.01, 0.0], (K, 1))
    tau, res = ch.holding_torque_series(swing, Qs, Vs, As)
    lam = ch.last_holding_lam
    assert res < 1e-8
    m, d = ch.model, ch.model.createData()
    _, J = ch.constraint_jacobian(ch.q_start)
    for k in range(K):
        q = ch.q_start.copy()
        q[list(li.idx_q)] = Qs[k]
        v = np.zeros(m.nv)
        a = np.zeros(m.nv)
        v[list(li.idx_v)], a[list(li.idx_v)] = Vs[k], As[k]
        M = pin.crba(m, d, q)
        M = np.triu(M) + np.triu(M, 1).T
        r = M @ a + pin.nonLinearEffects(m, d, q, v) - lam[k] @ J
        r[6:] -= tau[k]
        assert np.abs(r).max() < 1e-8
        for c, G in enumerate(ch.grip):
            C, lo, hi = wrench_rows(ch.contact, normal_basis(G.rotation, (0.0, 0.0, 1.0)))
            w = C @ lam[k, 6 * c:6 * c + 6]
            assert np.all(w <= hi + 1e-7) and np.all(w >= lo - 1e-7)
        b = pin.rnea(m, d, q, v, a)
        x = np.r_[tau[k][ch.idx_v_joints - 6], lam[k]]
        kk = ch.contact_distribution.kkt_residuals(J, b, x)
        assert kk["stationarity"] < 1e-7 and kk["dual_sign"] < 1e-8 and kk["equality"] < 1e-8
