"""The contact models' distributions (mechanics.distribution) against independent checks.

* grasp: the QP's solution against its KKT conditions; the torques and wrenches
  against the equations of motion M a + h = Sᵀτ + J_cᵀλ from CRBA and nle (not
  the RNEA the distribution used); the wrenches within their bounds; an infeasible
  grasp raises a named error; each check shown able to fail.
* thesis: θ1 passive and no moment at E, checked by Pinocchio's RNEA *with* the
  contact wrenches as external forces (the wrench through joint q1, ``data.f``),
  the equations of motion from CRBA/nle; the least-norm reading is the least-norm
  torque among admissible distributions, the least-force reading the least force
  at E.
* SupportLoad under both models: its derivatives against central differences of
  the slow reference (continuation through every sample).
"""


import numpy as np
import pinocchio as pin
import pytest

from kamambare import gait
from kamambare.errors import LimitsError
from kamambare.gait.scenario import default_scenario
from kamambare.mechanics.closed_chain import SupportChain
from kamambare.mechanics.contact import ContactSpec, normal_basis, wrench_rows
from kamambare.mechanics.support_load import SupportLoad
from kamambare.robot.model import JOINT_NAMES

SC = default_scenario()
CTX = gait.WalkContext.from_scenario(SC)
START = gait.initial_state(CTX)
SPEC = SC.stages[0]


def chain_with(model, q=None, independent=("leg1_q1", "leg3_q1"), **kw):
    spec = ContactSpec(model=model, **kw)
    return SupportChain(CTX.model, SPEC.grounded, START.q if q is None else q, independent,
                        stage=SPEC.name, gravity_world=CTX.gravity, contact=spec, surface_normal=CTX.normal)


def a_motion(chain):
    """A moving sample: the start configuration with some independent rates and accelerations."""
    q = chain.q_start
    v = chain.velocity(q, [0.02, -0.01])
    a = chain.acceleration(q, v, [0.05, 0.03])
    return q, v, a


def eom_residual(chain, q, v, a, tau, lam):
    """‖M a + h − Sᵀτ − J_cᵀλ‖∞ from CRBA and nonLinearEffects (independent of the RNEA used)."""
    m, d = chain.model, chain.model.createData()
    M = pin.crba(m, d, q)
    M = np.triu(M) + np.triu(M, 1).T
    h = pin.nonLinearEffects(m, d, q, v)
    _, J = chain.constraint_jacobian(q)
    r = M @ a + h - lam @ J
    r[6:] -= tau
    return float(np.abs(r).max())


# ----------------------------------------------------------------------------- grasp


@pytest.fixture(scope="module")
def grasp():
    ch = chain_with("grasp")
    q, v, a = a_motion(ch)
    sol = ch.inverse_dynamics(q, v, a)
    return ch, q, v, a, sol


def test_grasp_satisfies_the_equations_of_motion(grasp):
    ch, q, v, a, sol = grasp
    assert eom_residual(ch, q, v, a, sol.tau, sol.lam) < 1e-9
    bad = sol.tau.copy()
    bad[1] = -bad[1]  # a wrong sign on one joint: the check sees it
    assert eom_residual(ch, q, v, a, bad, sol.lam) > 1e-3


def test_grasp_is_the_kkt_point_of_its_qp(grasp):
    ch, q, v, a, sol = grasp
    dist = ch.contact_distribution
    b = pin.rnea(ch.model, ch.model.createData(), q, v, a)
    x = np.r_[sol.tau[ch.idx_v_joints - 6], sol.lam]
    k = dist.kkt_residuals(_J(ch, q), b, x)
    assert k["equality"] < 1e-9 and k["bound_excess"] < 1e-7
    assert k["stationarity"] < 1e-8 and k["dual_sign"] < 1e-8
    # an admissible but not optimal point (move along the equality's null space) fails stationarity
    A = dist._A(_J(ch, q))
    Z = np.linalg.svd(A)[2][A.shape[0]:].T
    x2 = x + 1e-2 * Z[:, 0]
    k2 = dist.kkt_residuals(_J(ch, q), b, x2)
    assert k2["equality"] < 1e-9
    assert k2["stationarity"] > 1e-5


def _J(ch, q):
    return ch.constraint_jacobian(q)[1]


def test_grasp_wrenches_within_their_bounds_and_bending_binds(grasp):
    ch, q, v, a, sol = grasp
    spec = ch.contact
    worst_bend = 0.0
    for c, G in enumerate(ch.grip):
        C, lo, hi = wrench_rows(spec, normal_basis(G.rotation, CTX.normal))
        w = C @ sol.lam[6 * c:6 * c + 6]
        assert np.all(w <= hi + 1e-7) and np.all(w >= lo - 1e-7)
        worst_bend = max(worst_bend, float(np.abs(w[5:7]).max()))
    # the cheapest distribution leans on the grippers as far as the plan allows: the bound
    # less the tracking margin left to the joint loops
    assert spec.tracking_margin == pytest.approx(0.03)
    assert worst_bend == pytest.approx(spec.bending_Nm * (1.0 - spec.tracking_margin), rel=1e-6)


def test_weld_is_the_cheapest_distribution():
    """Σ τ² of the grounded legs at rest: the weld's free wrench is the least constrained
    (grasp: bounded wrench; thesis: θ1 passive and no moment at E), so it is least."""
    loss = {}
    for model in ("weld", "grasp", "thesis"):
        ch = chain_with(model)
        sol = ch.inverse_dynamics(ch.q_start, np.zeros(22), np.zeros(22))
        loss[model] = float((sol.tau[ch.idx_v_joints - 6] ** 2).sum())
    assert loss["weld"] < loss["grasp"] and loss["weld"] < loss["thesis"]


def test_a_grasp_too_weak_is_a_named_error():
    ch = chain_with("grasp", bending_Nm=0.05, torsion_Nm=0.05)
    with pytest.raises(LimitsError) as exc:
        ch.inverse_dynamics(ch.q_start, np.zeros(22), np.zeros(22))
    msg = str(exc.value)
    assert "leg" in msg and "exceeds its bound by at least" in msg and exc.value.exit_code == 3
    assert exc.value.context["stage"] == SPEC.name


# ----------------------------------------------------------------------------- thesis


def wrench_through_q1(chain, q, v, a, lam):
    """Joint q1's wrench (moment at E) of each grounded leg by RNEA with the grippers'
    wrenches λ as external forces: what the platform passes to link 2."""
    m = chain.model
    d = m.createData()
    fext = pin.StdVec_Force()
    for _ in range(m.njoints):
        fext.append(pin.Force.Zero())
    pin.forwardKinematics(m, d, q)
    for c, f in enumerate(chain.frames):
        fr = m.frames[f]
        jMA = fr.placement
        fext[fr.parentJoint] = fext[fr.parentJoint] + jMA.act(pin.Force(lam[6 * c:6 * c + 6]))
    pin.rnea(m, d, q, v, a, fext)
    return np.array([d.f[chain.legs[g].joint_ids[0]].vector for g in chain.grounded])


@pytest.mark.parametrize("reading", ["least_norm_torque", "least_force"])
def test_thesis_theta1_passive_and_no_moment_at_E(reading):
    ch = chain_with("thesis", thesis_reading=reading)
    q, v, a = a_motion(ch)
    sol = ch.inverse_dynamics(q, v, a)
    # the rigid-body equations hold but for the platform moment about E1–E3 that two
    # point couplings cannot carry (4.13's pseudo-inverse drops it; reported as "unbalanced")
    unbalanced = float(ch.last_distribution_info["unbalanced"].max())
    assert unbalanced < 1e-3
    assert eom_residual(ch, q, v, a, sol.tau, sol.lam) <= unbalanced + 1e-9
    pin.framesForwardKinematics(ch.model, ch.data, q)
    e = [ch.data.oMi[ch.legs[g].joint_ids[0]].translation for g in ch.grounded]
    u = (e[1] - e[0]) / np.linalg.norm(e[1] - e[0])
    m, d = ch.model, ch.model.createData()
    b = pin.rnea(m, d, q, v, a)
    _, J = ch.constraint_jacobian(q)
    r = b - sol.lam @ J
    r[6:] -= sol.tau
    R = pin.Quaternion(q[6], q[3], q[4], q[5]).normalized().toRotationMatrix()
    # the residual is a pure moment about the E1–E3 line (free-flyer rows; world frame)
    assert np.abs(r[6:]).max() < 1e-9 and np.linalg.norm(r[:3]) < 1e-9
    mw = R @ r[3:6]
    assert np.linalg.norm(np.cross(mw, u)) < 1e-9
    FE = wrench_through_q1(ch, q, v, a, sol.lam)
    assert np.abs(FE[:, 3:]).max() < 1e-9  # no moment at E, θ1 included
    for g in ch.grounded:
        assert sol.tau[4 * (g - 1)] == 0.0
    # the weld's distribution does put moments through E: the check can fail
    weld = chain_with("weld").inverse_dynamics(q, v, a)
    assert np.abs(wrench_through_q1(ch, q, v, a, weld.lam)[:, 3:]).max() > 1e-2


def test_thesis_readings_are_least_torque_and_least_force():
    """Both readings are admissible thesis distributions; each is least in its own norm."""
    lt = chain_with("thesis", thesis_reading="least_norm_torque")
    lf = chain_with("thesis", thesis_reading="least_force")
    q, v, a = a_motion(lt)
    s1, s2 = lt.inverse_dynamics(q, v, a), lf.inverse_dynamics(q, v, a)
    act = np.array([4 * (g - 1) + i for g in lt.grounded for i in (1, 2, 3)])
    assert np.linalg.norm(s1.tau[act]) < np.linalg.norm(s2.tau[act])
    f1 = wrench_through_q1(lt, q, v, a, s1.lam)[:, :3]
    f2 = wrench_through_q1(lt, q, v, a, s2.lam)[:, :3]
    assert np.linalg.norm(f2) < np.linalg.norm(f1)
    # the two differ by a squeeze along E1–E3: equal and opposite, along the line
    pin.framesForwardKinematics(lt.model, lt.data, q)
    e = [lt.data.oMi[lt.legs[g].joint_ids[0]] for g in lt.grounded]
    dF = [e[i].rotation @ (f1[i] - f2[i]) for i in range(2)]
    u = e[1].translation - e[0].translation
    u /= np.linalg.norm(u)
    assert np.allclose(dF[0], -dF[1], atol=1e-8)
    assert np.linalg.norm(np.cross(dF[0], u)) < 1e-8 * max(1.0, np.linalg.norm(dF[0]))


# ----------------------------------------------------------------------------- the optimiser's load


@pytest.mark.parametrize("model", ["grasp", "thesis"])
def test_support_load_derivatives_against_the_reference(model):
    # the thesis's θ1 is passive (τ ≡ 0): drive actuated joints, as the planner does
    ch = chain_with(model, independent=("leg1_q4", "leg3_q4") if model == "thesis" else ("leg1_q1", "leg3_q1"))
    load = SupportLoad(ch)
    n = 12
    t = np.linspace(1, n, n) / n
    th = ch.chart_values(ch.q_start) + np.c_[0.02 * t ** 2, -0.015 * t ** 2]
    dth = np.c_[0.04 * t, -0.03 * t] / 10
    ddth = np.c_[0.04 + 0 * t, -0.03 + 0 * t] / 100
    fast = load.load(th, dth, ddth)
    ref = load.reference_load(th, dth, ddth)
    assert np.abs(fast.tau - ref.tau).max() < 1e-9
    for D, R in ((fast.dtau_dq, ref.dtau_dq), (fast.dtau_dv, ref.dtau_dv), (fast.dtau_da, ref.dtau_da)):
        scale = max(1.0, np.abs(R).max())
        assert np.abs(D - R).max() < 2e-5 * scale
    # a dropped term (the θ derivative zeroed) is seen by the same comparison
    assert np.abs(ref.dtau_dq).max() > 1e-3


@pytest.mark.parametrize("model", ["grasp", "weld"])
def test_dependent_joints_series_against_the_chain_trajectory(model):
    """The dependent joints' τ, θ̇, θ̈ the optimiser sees (SupportLoad.load's DependentSeries)
    equal the slow path's (SupportChain.trajectory: continuation, the chain's own tangent,
    drift and distribution), and their derivatives in x = [θ, θ̇, θ̈] equal central
    differences of that slow path (re-solved closure at every perturbed θ)."""
    ch = chain_with(model)
    load = SupportLoad(ch)
    n = 6
    t = np.linspace(1, n, n) / n
    th = ch.chart_values(ch.q_start) + np.c_[0.02 * t ** 2, -0.015 * t ** 2]
    dth = np.c_[0.04 * t, -0.03 * t] / 10
    ddth = np.c_[0.04 + 0 * t, -0.03 + 0 * t] / 100
    dep = load.load(th, dth, ddth).dependent
    assert len(dep.names) == 6 and not set(dep.names) & {"leg1_q1", "leg3_q1"}
    cols = [JOINT_NAMES.index(nm) for nm in dep.names]

    def slow(x):  # type: ignore[no-untyped-def]
        tr = ch.trajectory(x[0], x[1], x[2])
        return np.hstack([tr.tau[:, cols], tr.v[:, [6 + c for c in cols]], tr.a[:, [6 + c for c in cols]]])

    x0 = [th, dth, ddth]
    ref = slow(x0)
    fast = np.hstack([dep.tau, dep.dtheta, dep.ddtheta])
    assert np.abs(fast - ref).max() < 1e-9
    Dfast = np.concatenate([dep.d_tau, dep.d_dtheta, dep.d_ddtheta], axis=1)  # (N, 3m, 3n)
    # (θ step 1e-6: at the last sample the grasp's active set changes within 1e-5 of the point)
    for p_, h in ((0, 1e-6), (1, 1e-3), (2, 1e-2)):
        for b in range(2):
            xp = [y.copy() for y in x0]
            xm = [y.copy() for y in x0]
            xp[p_][:, b] += h
            xm[p_][:, b] -= h
            col = (slow(xp) - slow(xm)) / (2 * h)
            scale = max(1.0, np.abs(col).max())
            err = np.abs(Dfast[:, :, 2 * p_ + b] - col)
            assert err.max() < 2e-5 * scale, (p_, b, np.argwhere(err > 2e-5 * scale), h)
    # the comparison sees a dropped term: the closure's drift in θ̈_d (its θ̇ derivative) is not small
    assert np.abs(dep.d_ddtheta[:, :, 2:4]).max() > 1e-4


def _grasp_load_pair():
    ch = chain_with("grasp")
    n = 12
    t = np.linspace(1, n, n) / n
    x = (ch.chart_values(ch.q_start) + np.c_[0.02 * t ** 2, -0.015 * t ** 2],
         np.c_[0.04 * t, -0.03 * t] / 10, np.c_[0.04 + 0 * t, -0.03 + 0 * t] / 100)
    exact = SupportLoad(ch)
    fd = SupportLoad(ch)
    fd.contact_derivative = "fd"  # central differences through the distribution, active set held
    fd.theta_step = 1e-6
    return exact, fd, x


def _derivative_gap(a, b) -> float:  # type: ignore[no-untyped-def]
    """Largest difference of all derivatives (independent τ; dependent τ, θ̇, θ̈) relative to their scale."""
    pairs = [(a.dtau_dq, b.dtau_dq), (a.dtau_dv, b.dtau_dv), (a.dtau_da, b.dtau_da),
             (a.dependent.d_tau, b.dependent.d_tau), (a.dependent.d_dtheta, b.dependent.d_dtheta),
             (a.dependent.d_ddtheta, b.dependent.d_ddtheta)]
    return max(float(np.abs(x - y).max()) / max(1.0, float(np.abs(y).max())) for x, y in pairs)


def test_grasp_exact_derivatives_equal_finite_differences():
    """The grasp's derivatives by the implicit function theorem on the distribution's KKT system
    (Pinocchio's RNEA / kinematics derivatives, the frame Jacobian time variation) against central
    differences of the whole evaluation with the active set held (h = 1e-6: error O(h²))."""
    exact, fd, x = _grasp_load_pair()
    a, b = exact.load(*x), fd.load(*x)
    assert np.abs(a.tau - b.tau).max() < 1e-12
    assert _derivative_gap(a, b) < 1e-8


@pytest.mark.parametrize("kinematics", ["closed_form", "pinocchio"])
def test_grasp_exact_derivatives_check_sees_a_dropped_term(monkeypatch, kinematics):
    """The same comparison with the variation of J_c dropped from the KKT sensitivity fails (δJ_c
    from SupportLoad._chain_terms' closed form, the default, or from Pinocchio's passes)."""
    exact, fd, x = _grasp_load_pair()
    b = fd.load(*x)
    if kinematics == "pinocchio":
        exact._chains = None
        assert _derivative_gap(exact.load(*x), b) < 1e-8
        exact.clear_cache()
        monkeypatch.setattr(exact, "_jacobian_variations", lambda Q, Nt: np.zeros((Q.shape[0], Nt.shape[2], 12, 22)))
    else:
        exact.closed_form_min = 0  # (the closed forms on these 12 samples)
        assert _derivative_gap(exact.load(*x), b) < 1e-8
        exact.clear_cache()
        real = exact._chain_terms

        def no_dJ(J, V, X=None):  # type: ignore[no-untyped-def]
            out = real(J, V, X)
            return out if X is None else (out[0], np.zeros_like(out[1])) + out[2:]

        monkeypatch.setattr(exact, "_chain_terms", no_dJ)
    assert _derivative_gap(exact.load(*x), b) > 1e-3


def test_grasp_load_on_the_grounded_subtree_equals_the_whole_model(monkeypatch):
    """The derivative passes on the model with the legs in the air locked (SupportLoad._reduced:
    pin.buildReducedModel at q_start) against the same passes on the whole robot: τ, every
    derivative and the dependent series to round-off; the check fails when the locked legs are
    welded at other angles (their weight then pulls the platform differently)."""
    exact, _, x = _grasp_load_pair()
    ch = exact.chain
    assert exact._reduced(ch.q_start[None]) is not None  # stage I: legs 2 and 4 in the air
    a = exact.load(*x)
    whole = SupportLoad(ch)
    monkeypatch.setattr(whole, "_reduced", lambda Q: None)
    b = whole.load(*x)
    assert np.abs(a.tau - b.tau).max() < 1e-12 * max(1.0, np.abs(b.tau).max())
    assert _derivative_gap(a, b) < 1e-12
    assert np.abs(a.dependent.tau - b.dependent.tau).max() < 1e-12 * max(1.0, np.abs(b.dependent.tau).max())
    # welded elsewhere: the air legs' q1..q4 at zero instead of their start angles
    import pinocchio as pin
    wrong = SupportLoad(ch)
    red = wrong._reduced(ch.q_start[None])
    q_other = ch.q_start.copy()
    q_other[red.iq_locked] = 0.0
    mr = pin.buildReducedModel(ch.model, [j for j in range(1, ch.model.njoints)
                                          if ch.model.joints[j].idx_q in set(red.iq_locked.tolist())], q_other)
    wrong._red = red._replace(model=mr, data=mr.createData())
    assert _derivative_gap(wrong.load(*x), b) > 1e-6


def test_grasp_active_set_guess_gives_the_qp_solution(monkeypatch):
    """The previous sample's active set, accepted by its KKT point's signs and feasibility, gives
    the same distribution as ProxSuite's active set on every sample (and is used on most)."""
    exact, _, x = _grasp_load_pair()
    tau, dep = exact.with_dependent(*x)
    dist = exact.contact
    assert dist.stats["kkt_guesses"] > 0
    ch = chain_with("grasp")
    cold = SupportLoad(ch)
    monkeypatch.setattr(cold.contact, "_guesses",  # ProxSuite on every sample
                        lambda Js, Ba, act: (np.zeros((len(Js), cold.contact.n)), np.zeros(len(Js), dtype=bool), np.zeros((len(Js), 0))))
    tau_c, dep_c = cold.with_dependent(*x)
    assert cold.contact.stats["kkt_guesses"] == 0 and cold.contact.stats["qp_solves"] >= len(x[0])
    assert np.abs(tau - tau_c).max() < 1e-10
    assert np.abs(dep.tau - dep_c.tau).max() < 1e-10


def _kkt_stack(degenerate: bool, k: int = 6, m6: int = 12, r: int = 8, seed: int = 3):
    """k KKT matrices [H, Eᵀ; E, 0] shaped like the grasp's: H = JᵀJ + 1e-8 I (J of rank 8 < m6:
    H has eigenvalues of 1e-8), E (r, m6); ``degenerate``: E's last row a combination of two others."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(k):
        Jg = rng.standard_normal((8, m6))
        H = Jg.T @ Jg + 1e-8 * np.eye(m6)
        E = rng.standard_normal((r, m6))
        if degenerate:
            E[-1] = 0.3 * E[0] - 0.7 * E[1]
        K = np.zeros((m6 + r, m6 + r))
        K[:m6, :m6], K[:m6, m6:], K[m6:, :m6] = H, E.T, E
        out.append(K)
    return np.array(out), m6, rng.standard_normal((k, m6 + r, 3))


@pytest.mark.parametrize("degenerate", [False, True])
def test_kkt_inverse_is_least_squares_with_its_cut_off(degenerate):
    """The grasp sensitivity's batched KKT solve (LU where E has full row rank, SVD where not) is
    numpy's lstsq with rcond 1e-12, sample by sample, on regular and on degenerate active sets."""
    from kamambare.mechanics.distribution import _KKTInverse

    K, m6, R = _kkt_stack(degenerate)
    inv = _KKTInverse(K, m6, 1e-8, 1e-12)
    assert (inv.svd.size == len(K)) if degenerate else (inv.lu.size == len(K))
    got = inv.apply(R)
    for k in range(len(K)):
        ref = np.linalg.lstsq(K[k], R[k], rcond=1e-12)[0]
        assert np.abs(got[k] - ref).max() < 1e-11 * max(1.0, np.abs(ref).max())


def test_kkt_inverse_check_sees_lu_on_a_degenerate_set(monkeypatch):
    """The same comparison with LU forced on the degenerate active set (no margin) fails."""
    from kamambare.mechanics.distribution import _KKTInverse

    monkeypatch.setattr(_KKTInverse, "margin", 0.0)
    K, m6, R = _kkt_stack(True)
    got = _KKTInverse(K, m6, 1e-8, 1e-12).apply(R)
    ref = np.array([np.linalg.lstsq(K[k], R[k], rcond=1e-12)[0] for k in range(len(K))])
    assert np.abs(got - ref).max() > 1e-3 * max(1.0, np.abs(ref).max())


def _trajectory_gap(load, x) -> float:  # type: ignore[no-untyped-def]
    """Largest difference of SupportLoad.trajectory from the chain's own (continuation from
    q_start, one sample at a time), each field relative to its scale."""
    load.load(*x)  # the optimiser's last call: the warm start the stage's trajectory reuses
    fast, ref = load.trajectory(*x), load.chain.trajectory(*x)
    return max(float(np.abs(getattr(fast, f) - getattr(ref, f)).max()) / max(1.0, float(np.abs(getattr(ref, f)).max()))
               for f in ("q", "v", "a", "tau", "lam", "cond"))


def test_support_load_trajectory_is_the_chains():
    """The support stage's final motion from the load's warm positions and one batched grasp
    distribution equals SupportChain.trajectory (q, v, a, the 16 torques, λ, cond K_d)."""
    exact, _, x = _grasp_load_pair()
    assert _trajectory_gap(exact, x) < 1e-10


def test_support_load_trajectory_check_sees_a_dropped_drift(monkeypatch):
    """The same comparison with the closure's drift acceleration dropped fails."""
    exact, _, x = _grasp_load_pair()
    monkeypatch.setattr(exact, "_drift", lambda Q, V: np.zeros((len(Q), exact.n_con, 1)))
    assert _trajectory_gap(exact, x) > 1e-6


def _batched_and_one_by_one(load, x):  # type: ignore[no-untyped-def]
    """(X, active sets) of the grasp distribution on the samples of ``x`` in one batched call and
    sample by sample (a fresh distribution called once per sample, in order)."""
    th, dth, ddth = load._inputs(*x)
    Q, J, _ = load._positions(th)
    mo = load._evaluate(Q, J, dth, ddth, derivs=True, motion_only=True)
    Xb, ab = load.contact.solve_active(J, mo["B"])
    one = SupportLoad(chain_with("grasp")).contact
    rows = [one.solve_active(J[k:k + 1], mo["B"][k:k + 1]) for k in range(len(J))]
    return Xb, ab, np.vstack([r[0] for r in rows]), [r[1][0] for r in rows]


def test_grasp_batched_samples_are_the_one_by_one_loop():
    """The batched distribution (the previous active set tried on a window of samples at once, the
    samples before the first miss accepted) gives the sample-by-sample loop's active sets and
    distribution on a path whose active set changes (a bound becomes active at sample 11)."""
    exact, _, x = _grasp_load_pair()
    Xb, ab, X1, a1 = _batched_and_one_by_one(exact, x)
    assert len(set(map(tuple, a1))) == 2  # the path has a miss inside the window
    assert [tuple(a) for a in ab] == [tuple(a) for a in a1]
    assert np.abs(Xb - X1).max() < 1e-12 * max(1.0, np.abs(X1).max())


def test_grasp_batched_after_a_uniform_call_is_the_one_by_one_loop():
    """After a call whose samples all took the guessed active set, the next call tries it on every
    sample at once (one window): on the path whose active set changes at sample 11 that gives the
    sample-by-sample loop's active sets and distribution all the same."""
    exact, _, x = _grasp_load_pair()
    dist = exact.contact
    th, dth, ddth = exact._inputs(*x)
    Q, J, _ = exact._positions(th)
    mo = exact._evaluate(Q, J, dth, ddth, derivs=True, motion_only=True)
    dist.solve_active(J[:8], mo["B"][:8])  # (the first samples: one active set)
    dist.solve_active(J[:8], mo["B"][:8])
    assert dist._uniform
    windows = []
    real = dist._guesses
    dist._guesses = lambda Js, Ba, act: windows.append(len(Js)) or real(Js, Ba, act)  # type: ignore[method-assign]
    Xb, ab = dist.solve_active(J, mo["B"])
    assert windows[0] == len(J) and not dist._uniform
    one = SupportLoad(chain_with("grasp")).contact
    rows = [one.solve_active(J[k:k + 1], mo["B"][k:k + 1]) for k in range(len(J))]
    assert [tuple(a) for a in ab] == [tuple(r[1][0]) for r in rows]
    assert len({tuple(a) for a in ab}) == 2
    X1 = np.vstack([r[0] for r in rows])
    assert np.abs(Xb - X1).max() < 1e-12 * max(1.0, np.abs(X1).max())


def test_grasp_sensitivities_from_the_kept_solutions_are_bit_for_bit():
    """The KKT sensitivities from solve_active's kept solutions equal those that solve for them
    again, bit for bit; and kept solutions that are not the systems' (perturbed) change them."""
    exact, _, x = _grasp_load_pair()
    th, dth, ddth = exact._inputs(*x)
    Q, J, _ = exact._positions(th)
    mo = exact._evaluate(Q, J, dth, ddth, derivs=True, motion_only=True, jacobian_variations=True)
    sols: list = []
    _, acts = exact.contact.solve_active(J, mo["B"], solutions=sols)
    assert len(sols) == len(J)
    rng = np.random.default_rng(3)
    dB = rng.normal(size=(len(J), mo["B"].shape[1], 6))
    a = exact.contact.sensitivities(J, mo["B"], acts, mo["dJ"], dB)
    b = exact.contact.sensitivities(J, mo["B"], acts, mo["dJ"], dB, solutions=sols)
    np.testing.assert_array_equal(a, b)
    bad = [s * (1 + 1e-6) for s in sols]
    c = exact.contact.sensitivities(J, mo["B"], acts, mo["dJ"], dB, solutions=bad)
    assert np.abs(c - a).max() > 1e-12 * np.abs(a).max()


def test_grasp_batched_samples_check_sees_a_stale_active_set(monkeypatch):
    """The same comparison with a batch that accepts every guess (the stale active set kept past
    the miss) fails."""
    exact, _, x = _grasp_load_pair()
    real = exact.contact._guesses  # (the batched distribution only; the one-by-one one is a fresh one)
    monkeypatch.setattr(exact.contact, "_guesses",
                        lambda Js, Ba, act: (real(Js, Ba, act)[0], np.ones(len(Js), dtype=bool), real(Js, Ba, act)[2]))
    Xb, ab, X1, a1 = _batched_and_one_by_one(exact, x)
    assert [tuple(a) for a in ab] != [tuple(a) for a in a1] or np.abs(Xb - X1).max() > 1e-6


def _cold_positions(load, x):  # type: ignore[no-untyped-def]
    """A first call's configurations (no warm start) beside the chain's continuation from q_start."""
    th = load._inputs(*x)[0]
    Q, _, R = load._positions(th)
    Qc, _, _ = load._continuation(th)
    return float(np.abs(Q - Qc).max()), float(np.abs(R).max())


def test_first_call_continues_every_sample_from_q_start_at_once():
    """Without a warm start every sample is continued from q_start as a warm start would be (all
    at once): the same configurations as the chain's continuation sample by sample, on the
    closure to the load's tolerance, and the batched path taken (no fallback)."""
    exact, _, x = _grasp_load_pair()
    gap, res = _cold_positions(exact, x)
    assert gap < 1e-11 and res < 1e-13
    assert exact.stats["cold_fallbacks"] == 0 and exact.stats["fallbacks"] == 0


def test_first_call_check_sees_the_fallback(monkeypatch):
    """The same check fails when the first call cannot seed the batched path (it falls back to the
    continuation sample by sample)."""
    exact, _, x = _grasp_load_pair()
    monkeypatch.setattr(exact, "_seed", lambda N: (_ for _ in ()).throw(np.linalg.LinAlgError("no seed")))
    _cold_positions(exact, x)
    assert exact.stats["cold_fallbacks"] == 1


def _thesis_load_and_path(reading="least_norm_torque"):  # type: ignore[no-untyped-def]
    ch = chain_with("thesis", thesis_reading=reading)
    n = 12
    t = np.linspace(1, n, n) / n
    x = (ch.chart_values(ch.q_start) + np.c_[0.02 * t ** 2, -0.015 * t ** 2],
         np.c_[0.04 * t, -0.03 * t] / 10, np.c_[0.04 + 0 * t, -0.03 + 0 * t] / 100)
    return SupportLoad(ch), x


@pytest.mark.parametrize("reading", ["least_norm_torque", "least_force"])
def test_thesis_batched_distribution_is_the_per_sample_one(monkeypatch, reading):
    """The thesis's distribution of all samples at once (batched SVDs, its own cut-offs) gives the
    per-sample solve's τ and dependent series, and — through the central differences — its
    derivatives (each evaluation distributed both ways)."""
    from kamambare.mechanics.distribution import ThesisDistribution

    batched, x = _thesis_load_and_path(reading)
    a = batched.load(*x)
    one, _ = _thesis_load_and_path(reading)
    monkeypatch.delattr(ThesisDistribution, "solve_configurations")  # (the per-sample loop)
    b = one.load(*x)
    scale = float(np.abs(b.dependent.tau).max())  # (the independent q1 are passive: τ = 0)
    assert scale > 1.0
    assert np.abs(a.tau - b.tau).max() < 1e-12 * scale
    assert np.abs(a.dependent.tau - b.dependent.tau).max() < 1e-12 * scale
    assert _derivative_gap(a, b) < 1e-8


def test_thesis_batched_distribution_check_sees_mixed_samples():
    """The batched distribution with the samples' dual actions X*_l taken from the wrong samples
    (reversed) is not the per-sample one: the comparison above can fail."""
    load, x = _thesis_load_and_path()
    th, dth, ddth = load._inputs(*x)
    Q, J, _ = load._positions(th)
    out = load._evaluate_contact(Q, J, dth, ddth)
    wrong = load._evaluate_contact(Q, J, dth, ddth, at_q=(out["at_q"][0][::-1].copy(), None))
    assert np.abs(wrong["tau_dep"] - out["tau_dep"]).max() > 1e-6 * np.abs(out["tau_dep"]).max()


def test_thesis_factors_at_the_same_configurations_are_reused_bit_for_bit():
    """The thesis's configuration-only factors (X*_l, the SVDs) handed to a call at the same Q, J
    with other rates give what that call computes afresh, bit for bit."""
    load, x = _thesis_load_and_path()
    th, dth, ddth = load._inputs(*x)
    Q, J, _ = load._positions(th)
    base = load._evaluate_contact(Q, J, dth, ddth)
    moved = (dth + 0.3, ddth - 0.2)
    fresh = load._evaluate_contact(Q, J, *moved)
    kept = load._evaluate_contact(Q, J, *moved, at_q=base["at_q"])
    np.testing.assert_array_equal(kept["tau_dep"], fresh["tau_dep"])
    assert np.abs(fresh["tau_dep"] - base["tau_dep"]).max() > 1e-6


def test_kkt_inverse_screen_is_the_eigenvalue_test():
    """_KKTInverse's LU-or-SVD screen (a shifted Cholesky factor of E Eᵀ, eigvalsh where it fails)
    decides as σ_min(E)² ≥ margin · rcond · ‖K‖∞² does, sample by sample: E of full rank to LU, E
    with two equal rows (σ_min = 0) or a tiny last row (σ_min² ≈ 3.5 decades under the bar) to SVD,
    and σ_min² at 0.5× the bar to SVD, at 2× to LU (by the screen alone and by eigvalsh)."""
    from kamambare.mechanics.distribution import _KKTInverse

    rng = np.random.default_rng(5)
    m6, rows, k = 12, 7, 9
    eps, rcond = 1e-5, 1e-12  # (ε above the cut: the E test decides)
    Ks = []
    for i in range(k):
        A = rng.normal(size=(20, m6))
        E = rng.normal(size=(rows, m6))
        if i in (2, 5):
            E[-1] = E[0]
        if i == 7:
            E[-1] = 1e-5 * rng.normal(size=m6)
        H = A.T @ A + eps * np.eye(m6)
        Ks.append(np.block([[H, E.T], [E, np.zeros((rows, rows))]]))
    Kst = np.array(Ks)
    inv = _KKTInverse(Kst, m6, eps, rcond)
    E = Kst[:, m6:, :m6]
    norm = np.abs(Kst).sum(axis=2).max(axis=1)
    cut = _KKTInverse.margin * rcond * norm
    expect = (eps >= cut) & (np.linalg.eigvalsh(E @ E.transpose(0, 2, 1))[:, 0] >= cut * norm)
    assert list(np.flatnonzero(expect)) == list(inv.lu)
    assert set(inv.svd) == {2, 5, 7}
    ones = _KKTInverse(Kst[[0, 1, 3]], m6, eps, rcond)  # (every sample of full rank: the factor alone)
    assert list(ones.lu) == [0, 1, 2] and not ones.svd.size
    # σ_min(E)² at 0.5× and 2× the bar (cut ‖K‖∞; sample 7 above is ≈ 3.5 decades under it): the first
    # to SVD, the second to LU, by the Cholesky screen alone (a batch of it and full-rank samples)
    # and by eigvalsh (a batch with the first, where the factorisation fails)
    near = []
    for f in (0.5, 2.0):
        A = rng.normal(size=(20, m6))
        H = A.T @ A + eps * np.eye(m6)
        U = np.linalg.qr(rng.normal(size=(rows, rows)))[0]
        V = np.linalg.qr(rng.normal(size=(m6, m6)))[0][:, :rows]
        sv = np.linspace(3.0, 1.0, rows)
        for _ in range(3):  # (the bar depends on ‖K‖∞, which barely depends on σ_min)
            E = U @ np.diag(sv) @ V.T
            K = np.block([[H, E.T], [E, np.zeros((rows, rows))]])
            norm_k = np.abs(K).sum(axis=1).max()
            sv[-1] = np.sqrt(f * _KKTInverse.margin * rcond * norm_k * norm_k)
        near.append(np.block([[H, (U @ np.diag(sv) @ V.T).T], [U @ np.diag(sv) @ V.T, np.zeros((rows, rows))]]))
    below, above = near
    both = _KKTInverse(np.array([Ks[0], below, above]), m6, eps, rcond)
    assert list(both.lu) == [0, 2] and list(both.svd) == [1]
    screen = _KKTInverse(np.array([Ks[0], above]), m6, eps, rcond)
    assert list(screen.lu) == [0, 1] and not screen.svd.size


def test_thesis_dual_actions_from_the_cached_placements_bit_for_bit():
    """ThesisDistribution.dual_actions (the frames' placements read once) gives e_dual_actions'
    matrices bit for bit at several configurations; a placement that is not the frame's changes them."""
    from kamambare.mechanics.distribution import e_dual_actions

    ch = chain_with("thesis")
    dist = ch.contact_distribution
    m = ch.model
    d = m.createData()
    rng = np.random.default_rng(2)
    for _ in range(3):
        q = ch.q_start.copy()
        q[7:] += 0.1 * rng.normal(size=q[7:].shape)
        pin.forwardKinematics(m, d, q)
        np.testing.assert_array_equal(dist.dual_actions(m, d), e_dual_actions(m, d, dist.layout))
    j, p, P = dist._grips[1][0]
    dist._grips[1][0] = (j, p, pin.SE3(P.rotation, P.translation + 0.01))
    assert np.abs(dist.dual_actions(m, d) - e_dual_actions(m, d, dist.layout)).max() > 1e-3


@pytest.mark.parametrize("reading", ["least_norm_torque", "least_force"])
def test_support_load_trajectory_is_the_chains_under_the_thesis(reading):
    """Under the thesis's model too the final motion from the warm positions and the batched
    distribution equals SupportChain.trajectory (continuation, one sample at a time)."""
    load, x = _thesis_load_and_path(reading)
    assert _trajectory_gap(load, x) < 1e-10


def test_support_load_trajectory_under_the_thesis_check_sees_mixed_samples(monkeypatch):
    """The same comparison with the batched distribution handed the samples' X*_l reversed fails."""
    load, x = _thesis_load_and_path()
    dist = load.contact
    real = dist.solve_configurations
    monkeypatch.setattr(dist, "solve_configurations", lambda J, B, FE, XE, geometry=None: real(J, B, FE, XE[::-1].copy()))
    assert _trajectory_gap(load, x) > 1e-6


def test_support_load_trajectory_is_the_chains_under_the_weld(monkeypatch):
    """Under the weld (no contact distribution: the minimum-norm one) the final motion from the warm
    positions and the batched distribution equals SupportChain.trajectory; and the comparison
    fails with the closure's drift dropped."""
    _, x = _thesis_load_and_path()
    load = SupportLoad(chain_with("weld"))
    assert load.contact is None
    assert _trajectory_gap(load, x) < 1e-10
    monkeypatch.setattr(load, "_drift", lambda Q, V: np.zeros((len(Q), load.n_con, 1)))
    assert _trajectory_gap(load, x) > 1e-6
