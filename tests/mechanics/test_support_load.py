"""The fast support-stage load against the slow reference (SupportChain.load:
continuation from q_start through every sample, central differences through
the whole closed chain).

Torques agree to 1e-10 N m; derivatives to ~1e-6 of their scale (the reference's
own differences carry Newton noise ≈ tol/h); warm starts, the fallback to the
continuation, the weighted distributions, friction and the errors behave as the
reference.
"""

import math

import numpy as np
import pytest

from kamambare.errors import ClosureError, JointLimitError, KamambareError
from kamambare.mechanics.closed_chain import SupportChain, symmetric_stance
from kamambare.mechanics.dynamics import JointFriction
from kamambare.mechanics.loads import StageLoad
from kamambare.mechanics.support_load import SupportLoad
from kamambare.robot.model import build_robot_model
from kamambare.robot.params import MotorParams

MODEL = build_robot_model()
MODEL_MOTOR = MotorParams()
TF = 40.0
N = 24


def quintic(tf, n):
    t = np.linspace(tf / n, tf, n) / tf
    S = 10 * t**3 - 15 * t**4 + 6 * t**5
    dS = (30 * t**2 - 60 * t**3 + 30 * t**4) / tf
    ddS = (60 * t - 180 * t**2 + 120 * t**3) / tf**2
    return S, dS, ddS


def path(chain, delta, wiggle=0.0, n=N, tf=TF):
    """Independent samples from the chain's start values: a quintic of size delta
    plus a smooth wiggle (so velocity and acceleration are not proportional)."""
    S, dS, ddS = quintic(tf, n)
    t = np.linspace(tf / n, tf, n)
    w = 2 * math.pi / tf
    delta = np.asarray(delta, float)
    th = chain.chart_values(chain.q_start) + delta * S[:, None] + wiggle * np.sin(w * t)[:, None] * [1, -0.5]
    dth = delta * dS[:, None] + wiggle * w * np.cos(w * t)[:, None] * [1, -0.5]
    ddth = delta * ddS[:, None] - wiggle * w * w * np.sin(w * t)[:, None] * [1, -0.5]
    return th, dth, ddth


@pytest.fixture(scope="module")
def default_chain():
    """Stage I of the default scenario: the planner's chain."""
    from kamambare import gait
    from kamambare.gait.scenario import default_scenario

    sc = default_scenario()
    ctx = gait.WalkContext.from_scenario(sc)
    st = gait.initial_state(ctx)
    spec = sc.stages[0]
    return SupportChain(ctx.model, spec.grounded, st.q, ("leg1_q1", "leg3_q1"), stage=spec.name,
                        gravity_world=ctx.gravity)


@pytest.fixture(scope="module")
def sym_chain():
    return SupportChain(MODEL, (1, 3), symmetric_stance(), ("leg1_q1", "leg3_q1"), stage="I")


def rel(a, b):
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))


def check_against_reference(load, th, dth, ddth, deriv_tol=1e-6):
    ref = load.reference_load(th, dth, ddth)
    tau = load.torques(th, dth, ddth)
    assert np.abs(tau - ref.tau).max() <= 1e-10
    fast = load.load(th, dth, ddth)
    assert np.abs(fast.tau - ref.tau).max() <= 1e-10
    d = load.derivatives(th, dth, ddth)
    # τ is exactly quadratic in θ̇ at fixed θ, θ̈ (h(q, v) and the drift are), so a central
    # difference with a large step is exact up to rounding (≈ eps |τ| / h): with the
    # reference's h = 1e-6 that rounding alone reaches ~1e-6 of this small derivative.
    # (Not with friction: its Coulomb term sgn(θ̇) is not quadratic; the h = 1e-6 reference then.)
    ref_v = (ref.dtau_dv if load.chain.friction is not None else
             load.chain.load(th, dth, ddth, distribution=load.distribution, h=1e-2).dtau_dv)
    for got, want, name in zip(d, (ref.dtau_dq, ref_v, ref.dtau_da), ("q", "v", "a")):
        assert got.shape == want.shape
        assert rel(got, want) <= deriv_tol, name
    assert rel(ref.dtau_dv, ref_v) <= 1e-4  # the h = 1e-6 reference agrees to its own noise
    return ref, fast


def test_protocol(default_chain):
    load = SupportLoad(default_chain)
    assert isinstance(load, StageLoad)
    assert load.joint_names == ("leg1_q1", "leg3_q1")


def test_default_stage_matches_reference(default_chain):
    load = SupportLoad(default_chain)
    th, dth, ddth = path(default_chain, [-0.05, 0.06], wiggle=0.01)
    check_against_reference(load, th, dth, ddth)
    assert load.stats["fallbacks"] == 0


def test_symmetric_stance_path_matches_reference(sym_chain):
    load = SupportLoad(sym_chain)
    th, dth, ddth = path(sym_chain, [-0.3, 0.25], wiggle=0.02, tf=20.0)
    check_against_reference(load, th, dth, ddth)


def test_derivatives_against_own_differences(default_chain):
    """Tighter than the reference allows: central differences of the fast torques
    (which re-solve positions to 1e-14), per input, with steps suited to each."""
    load = SupportLoad(default_chain)
    th, dth, ddth = path(default_chain, [-0.05, 0.06], wiggle=0.01, n=8)
    d = load.derivatives(th, dth, ddth)
    x = [th, dth, ddth]
    for p, (D, h) in enumerate(zip(d, (1e-5, 1e-2, 1e-2))):
        for b in range(2):
            xp = [y.copy() for y in x]
            xm = [y.copy() for y in x]
            xp[p][:, b] += h
            xm[p][:, b] -= h
            fd = (load.torques(*xp) - load.torques(*xm)) / (2 * h)
            assert rel(D[:, :, b], fd) <= 1e-7, (p, b)


@pytest.mark.parametrize("chain_name", ["default_chain", "sym_chain"])
def test_exact_theta_derivative_equals_tangential_differences(chain_name, request):
    """The chain-rule ∂τ/∂θ against central differences along the tangent; the
    differences' error falls as h² towards it (near the symmetric stance, where
    the third derivatives are large, h = 1e-5 is only ≈ 1e-5 accurate)."""
    chain = request.getfixturevalue(chain_name)
    load = SupportLoad(chain)
    th, dth, ddth = path(chain, [-0.05, 0.06], wiggle=0.01, n=10)
    exact = load.load(th, dth, ddth)
    load.theta_derivative = "fd"
    errs = []
    for h in (1e-4, 1e-5):
        load.theta_step = h
        fd = load.load(th, dth, ddth)
        errs.append(rel(exact.dtau_dq, fd.dtau_dq))
    assert errs[1] <= 1e-5 and errs[1] <= 0.02 * errs[0]  # O(h²) convergence to the exact value
    assert rel(exact.dtau_dv, fd.dtau_dv) <= 1e-9 and np.abs(exact.tau - fd.tau).max() <= 1e-12


def test_warm_start_follows_the_iterates(default_chain):
    """Successive calls at moved θ (as SQP iterates) continue from the last call's
    configurations and give the reference's torques."""
    load = SupportLoad(default_chain)
    th, dth, ddth = path(default_chain, [-0.05, 0.06], wiggle=0.01)
    load.torques(th, dth, ddth)
    rng = np.random.default_rng(1)
    for step in (1e-4, 3e-3, 1e-2):
        th = th + step * rng.standard_normal(th.shape)
        it0 = load.stats["newton_iterations"]
        tau = load.torques(th, dth, ddth)
        ref = default_chain.load(th, dth, ddth, with_derivatives=False)
        assert np.abs(tau - ref.tau).max() <= 1e-10
        assert load.stats["newton_iterations"] - it0 <= 6
    assert load.stats["fallbacks"] == 0


def test_warm_start_large_moves(default_chain):
    """Iterates that move θ by ~0.2 rad (as the first SQP / fixed-point iterations
    do) are reached in sub-steps from the cache, without the fallback."""
    load = SupportLoad(default_chain)
    th, dth, ddth = path(default_chain, [-0.05, 0.06])
    load.torques(th, dth, ddth)
    bump = np.sin(np.linspace(0, math.pi, N))[:, None] * [0.2, -0.15]
    for sign in (1.0, -1.0):
        th2 = th + sign * bump
        tau = load.torques(th2, dth, ddth)
        ref = default_chain.load(th2, dth, ddth, with_derivatives=False)
        assert np.abs(tau - ref.tau).max() <= 1e-10
    assert load.stats["fallbacks"] == 0


def test_fallback_when_the_cache_is_off_branch(default_chain):
    """A cache far from the samples (here: the samples reversed) is not trusted;
    the continuation from q_start gives the reference's configurations."""
    load = SupportLoad(default_chain)
    th, dth, ddth = path(default_chain, [-0.05, 0.06])
    load.torques(th, dth, ddth)
    load._Q = load._Q[::-1].copy()
    load._Q[:, 7:] += 0.2  # a poor guess: corrections beyond max_correction
    load._TH = load._Q[:, load.ind_v + 1].copy()
    tau = load.torques(th, dth, ddth)
    assert load.stats["fallbacks"] == 1
    ref = default_chain.load(th, dth, ddth, with_derivatives=False)
    assert np.abs(tau - ref.tau).max() <= 1e-10


@pytest.mark.parametrize("distribution", ["min_joule", "weighted"])
def test_weighted_distributions(distribution):
    w = np.linspace(1.0, 3.0, 16)
    chain = SupportChain(MODEL, (1, 3), symmetric_stance(), ("leg1_q1", "leg3_q1"), weights=w)
    load = SupportLoad(chain, distribution=distribution)
    th, dth, ddth = path(chain, [-0.2, 0.15], wiggle=0.02, n=10, tf=20.0)
    check_against_reference(load, th, dth, ddth)


def test_friction():
    fr = JointFriction(coulomb=0.02, viscous=0.5)
    chain = SupportChain(MODEL, (1, 3), symmetric_stance(), ("leg1_q1", "leg3_q1"), friction=fr)
    load = SupportLoad(chain)
    th, dth, ddth = path(chain, [-0.2, 0.15], wiggle=0.02, n=10, tf=20.0)
    check_against_reference(load, th, dth, ddth)


def test_errors_as_the_reference(default_chain):
    load = SupportLoad(default_chain)
    th, dth, ddth = path(default_chain, [-0.05, 0.06])
    load.torques(th, dth, ddth)
    far = th.copy()
    far[-1] += [2.5, -2.5]  # out of the closure's reach / the joint ranges
    with pytest.raises(KamambareError) as ref_exc:
        default_chain.load(far, dth, ddth, with_derivatives=False)
    with pytest.raises(KamambareError) as exc:
        load.torques(far, dth, ddth)
    assert type(exc.value) is type(ref_exc.value)
    assert isinstance(exc.value, (ClosureError, JointLimitError)) or "singular" in str(exc.value)
    # the load still works afterwards
    tau = load.torques(th, dth, ddth)
    ref = default_chain.load(th, dth, ddth, with_derivatives=False)
    assert np.abs(tau - ref.tau).max() <= 1e-10


def test_weighted_hessian_exact(default_chain):
    """The structured Hessian (zero θ̈θ̈ and θ̈θ̇ blocks, exact θ̇ differences)
    against plain central differences of the first derivatives."""
    from kamambare.mechanics.loads import FiniteDifferenceDerivatives

    load = SupportLoad(default_chain)
    th, dth, ddth = path(default_chain, [-0.05, 0.06], wiggle=0.01, n=6)
    w = np.random.default_rng(3).standard_normal(th.shape)
    H = load.weighted_hessian_exact(th, dth, ddth, w)
    assert H.shape == (6, 6, 6)
    assert np.allclose(H, H.transpose(0, 2, 1))
    assert np.all(H[:, 4:, 2:] == 0.0)

    class Plain(FiniteDifferenceDerivatives):
        joint_names = load.joint_names

        def torques(self, *a):  # type: ignore[no-untyped-def]
            return load.torques(*a)

        def derivatives(self, *a):  # type: ignore[no-untyped-def]
            return load.derivatives(*a)

    H2 = Plain().weighted_hessian(th, dth, ddth, w, step=1e-4)
    assert rel(H, H2) <= 1e-5


@pytest.mark.parametrize("contact", ["weld", "grasp"])
def test_weighted_hessian_exact_with_the_dependent_motors(default_chain, contact):
    """With ``dependent_weights`` the Hessian of Σ w τ + Σ c i_d (i_d the dependent motors'
    currents, :func:`dependent_currents`) against second differences of its *values* alone
    (torques and dependent series, no derivatives), along random per-sample directions in
    x = [θ, θ̇, θ̈]: dᵀ H_j d per sample.  Fails without the dependent term (its share is checked to
    be far above the tolerance) and when the θ̈ block is not filled by symmetry (the θ–θ̈
    cross terms halved)."""
    from kamambare import gait
    from kamambare.gait.scenario import default_scenario
    from kamambare.mechanics.contact import ContactSpec
    from kamambare.mechanics.loads import dependent_currents

    chain = default_chain
    if contact == "grasp":
        ctx = gait.WalkContext.from_scenario(default_scenario())
        chain = SupportChain(ctx.model, chain.grounded, chain.q_start, chain.independent, stage="I",
                             gravity_world=ctx.gravity, contact=ctx.contact, surface_normal=ctx.normal)
        assert isinstance(ctx.contact, ContactSpec) and ctx.contact.model == "grasp"
    load = SupportLoad(chain)
    motor, r = MODEL_MOTOR, 719.0
    th, dth, ddth = path(chain, [-0.05, 0.06], wiggle=0.01, n=6)
    K, n = th.shape
    rng = np.random.default_rng(5)
    w = rng.standard_normal((K, n))
    c = rng.standard_normal((K, len(load.dep_names)))
    H = load.weighted_hessian_exact(th, dth, ddth, w, dependent_weights=c, motor=motor, r=r)
    H_ind = load.weighted_hessian_exact(th, dth, ddth, w)
    assert H.shape == (K, 3 * n, 3 * n) and np.allclose(H, H.transpose(0, 2, 1))

    def phi(x):  # per sample (K,)
        tau, dep = load.with_dependent(*x)
        return (w * tau).sum(axis=1) + (c * dependent_currents(dep, motor, r)[0]).sum(axis=1)

    d = rng.standard_normal((K, 3 * n)) * np.r_[np.full(n, 1.0), np.full(n, 0.01), np.full(n, 0.01)]
    x0 = [th, dth, ddth]
    second = {}
    for eps in (2e-3, 1e-3):
        xp = [x + eps * d[:, p * n:(p + 1) * n] for p, x in enumerate(x0)]
        xm = [x - eps * d[:, p * n:(p + 1) * n] for p, x in enumerate(x0)]
        second[eps] = (phi(xp) - 2 * phi(x0) + phi(xm)) / eps ** 2
    want = (4 * second[1e-3] - second[2e-3]) / 3  # Richardson: O(eps⁴)
    got = np.einsum("ja,jab,jb->j", d, H, d)
    # (under the grasp a sample whose distribution changes its active set within the stencil has a
    # kink, and neither side is a Hessian: there the two steps' second differences disagree; the
    # check takes the samples where they agree, most of them)
    smooth = np.abs(second[1e-3] - second[2e-3]) <= 1e-3 * np.abs(want)
    assert smooth.sum() >= K - 1 and (contact == "grasp" or smooth.all())
    scale = np.abs(want[smooth]).max()
    assert np.abs(got - want)[smooth].max() <= 1e-5 * scale
    # the dependent motors' term is what the independent torques' Hessian leaves out
    assert np.abs(np.einsum("ja,jab,jb->j", d, H_ind, d) - want)[smooth].max() >= 1e-2 * scale
    # the θ–θ̈ cross block (filled by symmetry) on its own, by polarisation:
    # φ(x+a+b) − φ(x+a−b) − φ(x−a+b) + φ(x−a−b) = 4 ε² aᵀ H b (+ O(ε⁴)), a in θ, b in θ̈
    a = np.zeros_like(d)
    b = np.zeros_like(d)
    a[:, :n] = rng.standard_normal((K, n))
    b[:, 2 * n:] = rng.standard_normal((K, n))
    eps = 1e-3

    def at(u):  # type: ignore[no-untyped-def]
        return phi([x + u[:, p * n:(p + 1) * n] for p, x in enumerate(x0)])
    cross = (at(eps * (a + b)) - at(eps * (a - b)) - at(eps * (b - a)) + at(-eps * (a + b))) / (4 * eps ** 2)
    got_x = np.einsum("ja,jab,jb->j", a, H, b)
    sx = np.abs(cross[smooth]).max()
    assert sx > 0 and np.abs(got_x - cross)[smooth].max() <= 1e-4 * sx
    half = H.copy()
    half[:, :n, 2 * n:] *= 0.5
    half[:, 2 * n:, :n] *= 0.5
    assert np.abs(np.einsum("ja,jab,jb->j", a, half, b) - cross)[smooth].max() >= 0.1 * sx


def test_other_diagonal_and_independents():
    """Legs 2 and 4 gripping, other independent joints (q4 of one leg)."""
    chain = SupportChain(MODEL, (2, 4), symmetric_stance(), ("leg2_q1", "leg4_q4"), stage="III")
    load = SupportLoad(chain)
    th, dth, ddth = path(chain, [0.2, -0.1], wiggle=0.02, n=10, tf=20.0)
    check_against_reference(load, th, dth, ddth)


def test_the_last_evaluation_is_handed_over_only_at_the_same_point(default_chain):
    """load() at exactly the last evaluation's point returns that evaluation (§6.4's start check and
    the SQP's first iterate evaluate one point): what evaluating again gives, to round-off (the
    positions' Newton polish from themselves); a point one ulp away, or the same point after another
    evaluation, is evaluated."""
    load = SupportLoad(default_chain)
    th, dth, ddth = path(default_chain, [-0.05, 0.06], wiggle=0.01)
    a = load.load(th, dth, ddth)
    assert load.load(th.copy(), dth.copy(), ddth.copy()) is a and load.stats["handed_over"] == 1
    again = load._load(th, dth, ddth)  # evaluated again, past the hand-over
    for x, y in zip((a.tau, a.dtau_dq, a.dtau_dv, a.dtau_da), (again.tau, again.dtau_dq, again.dtau_dv,
                                                                again.dtau_da)):
        assert x is not y and np.abs(x - y).max() <= 1e-12 * np.abs(x).max()
    th1 = th.copy()
    th1[3, 0] = np.nextafter(th1[3, 0], np.inf)
    b = load.load(th1, dth, ddth)
    assert b is not a and load.stats["handed_over"] == 1
    load.load(th, dth, ddth)  # (the last evaluation again)
    load.torques(th + 1e-3, dth, ddth)  # another evaluation between: no hand-over
    c = load.load(th, dth, ddth)
    assert c is not a and load.stats["handed_over"] == 1
    assert np.abs(c.tau - a.tau).max() <= 1e-12 * np.abs(a.tau).max()


def _support_load(chain, closed: bool):  # type: ignore[no-untyped-def]
    load = SupportLoad(chain)
    if closed:  # (the closed forms for any number of samples, as test_support_kinematics._case does)
        load.closed_form_min = load.jacobians_min = load.integrate_min = 0
    return load


@pytest.mark.parametrize("n,closed", [(10, False), (80, False), (10, True)])
def test_merged_derivative_pass_equals_the_per_direction_one(default_chain, monkeypatch, n, closed):
    """The min-norm load's derivatives from the merged pass (δJ_c along the tangents: Pinocchio's
    Jacobian variations below closed_form_min, the closed forms from it) equal those from a
    kinematics-derivative pass a direction (its other implementation), every derivative and the
    dependent series; with δJ_c dropped from the merged pass they do not.  n = 10 and 80 are below
    the packaged closed_form_min (500): Pinocchio's variations; ``closed``: the thresholds set to 0,
    the closed forms' branch (checked to run: its δJ_c term is the one dropped)."""
    th, dth, ddth = path(default_chain, [-0.05, 0.06], wiggle=0.01, n=n)
    a_load = _support_load(default_chain, closed)
    calls = []
    if closed:
        real_terms = a_load._chain_terms
        monkeypatch.setattr(a_load, "_chain_terms", lambda J, V, X=None: (calls.append(X is not None),
                                                                           real_terms(J, V, X))[1])
    a = a_load.load(th, dth, ddth)
    assert any(calls) == closed
    ref = _support_load(default_chain, closed)
    real = ref._evaluate
    monkeypatch.setattr(ref, "_evaluate", lambda *x, **kw: real(*x, **{**kw, "jacobian_variations": False}))
    b = ref.load(th, dth, ddth)
    pairs = [(a.tau, b.tau), (a.dtau_dq, b.dtau_dq), (a.dtau_dv, b.dtau_dv), (a.dtau_da, b.dtau_da),
             (a.dependent.d_tau, b.dependent.d_tau), (a.dependent.d_dtheta, b.dependent.d_dtheta),
             (a.dependent.d_ddtheta, b.dependent.d_ddtheta)]
    assert max(rel(x, y) for x, y in pairs) < 1e-10
    bad = _support_load(default_chain, closed)
    if n >= bad.closed_form_min:
        chain_terms = bad._chain_terms

        def no_dJ(J, V, X=None):  # type: ignore[no-untyped-def]
            out = chain_terms(J, V, X)
            return out if X is None else (out[0], np.zeros_like(out[1])) + out[2:]

        monkeypatch.setattr(bad, "_chain_terms", no_dJ)
    else:
        monkeypatch.setattr(bad, "_jacobian_variations", lambda Q, Nt: np.zeros((len(Q), Nt.shape[2], bad.n_con, 22)))
    c = bad.load(th, dth, ddth)
    assert rel(c.dtau_dq, b.dtau_dq) > 1e-6


def test_weighted_hessian_exact_hands_over_the_point_only_when_it_was_the_last_evaluated(default_chain):
    """weighted_hessian_exact takes 3n + 1 load passes from a point not evaluated last (the one at x
    a pass of its own) and 3n where x was the last evaluation's point (that one handed over, counted
    in ``stats["handed_over"]``): the docstring's count."""
    load = SupportLoad(default_chain)
    th, dth, ddth = path(default_chain, [-0.05, 0.06], wiggle=0.01, n=6)
    n = th.shape[1]
    w = np.random.default_rng(3).standard_normal(th.shape)
    passes = [0]
    real = load._load

    def counted(*a):  # type: ignore[no-untyped-def]
        passes[0] += 1
        return real(*a)

    load._load = counted
    load.load(th + 0.01, dth, ddth)  # (the last evaluation elsewhere)
    passes[0], handed = 0, load.stats["handed_over"]
    cold = load.weighted_hessian_exact(th, dth, ddth, w)
    assert passes[0] == 3 * n + 1 and load.stats["handed_over"] == handed
    load.load(th, dth, ddth)
    passes[0], handed = 0, load.stats["handed_over"]
    warm = load.weighted_hessian_exact(th, dth, ddth, w)
    assert passes[0] == 3 * n and load.stats["handed_over"] == handed + 1
    assert rel(warm, cold) <= 1e-9
