"""The support load's bit-for-bit fast paths (session 10) against the paths they replace, kept as the
references behind their switches: the grounded sub-tree's kinematics
(``SupportLoad.reduced_kinematics``) and the grasp's windows of guesses ended where the last call's
active sets changed (``GraspDistribution.predicted_windows``).  Each must give the same numbers to
the bit — the drive default's stage I is chaotic in its round-off (docs/speed.md, "Session 10:
supportload": a one-ulp change of the tangents moved its Joule energy by 2.8e-4) — so every
comparison here is ``np.array_equal``, not a tolerance.
"""

import numpy as np

from kamambare import gait
from kamambare.gait.scenario import default_scenario
from kamambare.mechanics.closed_chain import SupportChain
from kamambare.mechanics.contact import ContactSpec
from kamambare.mechanics.support_load import SupportLoad

SC = default_scenario()
CTX = gait.WalkContext.from_scenario(SC)
START = gait.initial_state(CTX)
SPEC = SC.stages[0]


def grasp_chain() -> SupportChain:
    """Stage I's closed chain under the default scenario's grasp."""
    return SupportChain(CTX.model, SPEC.grounded, START.q, ("leg1_q1", "leg3_q1"), stage=SPEC.name,
                        gravity_world=CTX.gravity, contact=ContactSpec(model="grasp"), surface_normal=CTX.normal)


def grasp_path(chain: SupportChain, n: int = 40, s: float = 1.0):  # type: ignore[no-untyped-def]
    """(θ, θ̇, θ̈) on n samples whose grasp changes its active set once (at sample 32–34 for
    s = 0.94 … 1.06: the switch moves with s, as the SQP's iterates move it)."""
    t = np.linspace(1, n, n) / n
    return (chain.chart_values(chain.q_start) + s * np.c_[0.02 * t ** 2, -0.015 * t ** 2],
            s * np.c_[0.04 * t, -0.03 * t] / 10, s * np.c_[0.04 + 0 * t, -0.03 + 0 * t] / 100)


def reference(load: SupportLoad) -> SupportLoad:
    load.reduced_kinematics = False
    load.lean_values = False
    load.contact.predicted_windows = False
    return load


def arrays(out) -> list:  # type: ignore[no-untyped-def]
    """Every array of a with_dependent / load result."""
    if isinstance(out, tuple):
        tau, dep = out
        return [tau, dep.tau, dep.dtheta, dep.ddtheta]
    dep = out.dependent
    return [out.tau, out.dtau_dq, out.dtau_dv, out.dtau_da, dep.tau, dep.dtheta, dep.ddtheta,
            dep.d_tau, dep.d_dtheta, dep.d_ddtheta]


def counted_guesses(dist) -> list:  # type: ignore[no-untyped-def]
    """Record the size of every window of guesses ``dist`` solves."""
    sizes: list = []
    real = dist._guesses
    dist._guesses = lambda Js, Ba, act: sizes.append(len(Js)) or real(Js, Ba, act)  # type: ignore[method-assign]
    return sizes


def test_fast_paths_give_the_reference_bit_for_bit():
    """A sequence of calls as the SQP makes them (values at a trial point, then its derivatives;
    derivatives at the next; the active set's switch moving from call to call) gives the same
    numbers, bit for bit, with the fast paths on as with both references; and the fast paths are
    taken (the grounded sub-tree applies; fewer samples solved for guesses)."""
    fast, ref = SupportLoad(grasp_chain()), reference(SupportLoad(grasp_chain()))
    n_fast, n_ref = counted_guesses(fast.contact), counted_guesses(ref.contact)
    switches = set()
    for s in (1.0, 0.97, 1.03, 0.94, 1.06, 1.0):
        x = grasp_path(fast.chain, s=s)
        for call in ("with_dependent", "load"):
            a, b = getattr(fast, call)(*x), getattr(ref, call)(*x)
            for u, v in zip(arrays(a), arrays(b)):
                np.testing.assert_array_equal(u, v)
        acts = fast.contact._prev_acts
        switches |= {k for k in range(1, len(acts)) if acts[k] != acts[k - 1]}
    assert len(switches) >= 2  # (the switch moved: the predicted windows were tested off the last call's)
    assert fast._reduced(fast._Q) is not None
    assert sum(n_fast) < sum(n_ref)
    assert fast._tangent_memo is not None and ref._tangent_memo is None
    assert fast.stats["newton_iterations"] == ref.stats["newton_iterations"]


def test_reduced_kinematics_equal_the_whole_model():
    """The closure's residual, J_c and the drift on the grounded sub-tree equal the whole model's,
    bit for bit, on configurations off q_start (and J_c's locked-leg columns are zero)."""
    load = SupportLoad(grasp_chain())
    x = grasp_path(load.chain)
    th, dth, _ = load._inputs(*x)
    Q, _, _ = load._positions(th)
    _, Nt = load._tangents(Q, load._jacobians(Q)[1], True)
    V = np.einsum("kvn,kn->kv", Nt, dth)
    assert load._reduced(Q) is not None
    R1, J1 = load._jacobians(Q)
    g1 = load._drift(Q, V)
    rows = np.array([3, 17, 39])
    R1r, J1r = load._jacobians(Q, rows, np.zeros_like(R1), np.zeros_like(J1))
    load.reduced_kinematics = False
    R0, J0 = load._jacobians(Q)
    g0 = load._drift(Q, V)
    R0r, J0r = load._jacobians(Q, rows, np.zeros_like(R0), np.zeros_like(J0))
    for u, v in ((R1, R0), (J1, J0), (g1, g0), (R1r, R0r), (J1r, J0r)):
        np.testing.assert_array_equal(u, v)
    assert np.abs(g0).max() > 0 and np.abs(R0).max() > 0


def test_predicted_windows_end_at_the_last_calls_switch():
    """After a call, the next one's window of guesses for the active set taken after the switch
    starts where the switch is and the window before it ends ``window_margin`` past the last call's
    switch; the distribution is the doubling windows' bit for bit."""
    fast, ref = SupportLoad(grasp_chain()), reference(SupportLoad(grasp_chain()))
    x0, x1 = grasp_path(fast.chain, s=1.0), grasp_path(fast.chain, s=0.97)
    for load in (fast, ref):
        load.with_dependent(*x0)
    prev = list(fast.contact._prev_acts)
    switch = next(k for k in range(1, len(prev)) if prev[k] != prev[k - 1])
    sizes = counted_guesses(fast.contact)
    for u, v in zip(arrays(fast.with_dependent(*x1)), arrays(ref.with_dependent(*x1))):
        np.testing.assert_array_equal(u, v)
    # the last call ended on the second active set, which the first sample does not take: the first
    # window is the expected miss's (margin + 1 samples); then, after ProxSuite's set at sample 0,
    # the window from sample 1 to the last call's switch + margin
    margin = fast.contact.window_margin
    assert sizes[:2] == [margin + 1, switch + margin]
    assert fast.contact._prev_acts == ref.contact._prev_acts


def test_the_tangents_are_not_computed_again_only_for_the_same_jacobians(monkeypatch):
    """The derivatives at the point whose values were just taken reuse its tangents (one inverse of
    J_dep fewer), with the same numbers as computing them; at another point they are computed."""
    fast, ref = SupportLoad(grasp_chain()), reference(SupportLoad(grasp_chain()))
    inverses = []
    real = np.linalg.inv
    monkeypatch.setattr(np.linalg, "inv", lambda a: inverses.append(len(a)) or real(a))
    x0, x1 = grasp_path(fast.chain, s=1.0), grasp_path(fast.chain, s=0.97)
    fast.with_dependent(*x0)
    n0 = len(inverses)
    a = fast.load(*x0)
    assert len(inverses) == n0  # (the same J_c: no inverse)
    fast.load(*x1)
    assert len(inverses) > n0  # (another point: computed)
    ref.with_dependent(*x0)
    for u, v in zip(arrays(a), arrays(ref.load(*x0))):
        np.testing.assert_array_equal(u, v)


def test_the_grasps_bound_rows_do_not_depend_on_the_window():
    """A window of guesses is only a batch: the bound rows C x of its samples are the floats of the
    samples one at a time (``x @ C.T`` was not: a gemv for one row, a gemm for more — seen failing,
    most rows off by ≈ 1e-15), so which active set a window accepts does not depend on its size.
    x the window's points (τ_g, λ) perturbed at random."""
    load = SupportLoad(grasp_chain())
    seen: list = []
    real = load.contact._guesses

    def spy(Js, Ba, act):  # type: ignore[no-untyped-def]
        out = real(Js, Ba, act)
        seen.append(out[0])
        return out

    load.contact._guesses = spy  # type: ignore[method-assign]
    load.torques(*grasp_path(load.chain))
    x0 = max(seen, key=len)
    rng = np.random.default_rng(1)
    x = x0 * (1 + 1e-3 * rng.standard_normal(x0.shape))
    assert len(x) >= 3
    # (the grasp's C has ≈ 2 entries a row, whose sums round alike in any order; a dense C of its
    # shape makes the products round, as a contact model with fuller rows would)
    load.contact.C = rng.standard_normal(load.contact.C.shape)
    batch = load.contact._bound_rows(x)
    one_by_one = np.vstack([load.contact._bound_rows(x[k:k + 1]) for k in range(len(x))])
    assert np.array_equal(batch, one_by_one)
