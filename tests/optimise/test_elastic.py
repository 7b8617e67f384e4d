"""The banded SQP's elastic mode (:mod:`kamambare.optimise.elastic`): the ℓ1-elastic subproblem of an
infeasible linearisation checked against an independent solution of the merit's model (scipy's
SLSQP on its epigraph form) and against its own KKT conditions, and, on the real infeasible
subproblem of the path-constraint swing, its least violation against HiGHS's LP."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.optimize import linprog, minimize

from kamambare.optimise import elastic
from kamambare.optimise.banded import INF

#: the synthetic subproblem's layout: N samples, n joints (3nN variables), the cap's 2ⁿ patterns,
#: one path row a sample
N, n = 2, 2
NZ = 3 * n * N
M_CAP = 2 ** n


def _synthetic(seed: int = 3):  # type: ignore[no-untyped-def]
    """A small subproblem in the banded SQP's form (P, q, b, G, h_l, h_u, x_l, x_u) whose rows cannot all
    be met: current and voltage rows (two-sided), the cap's sign patterns (upper only; the cap below
    what the box lets the currents reach, two patterns of a sample past it), path rows (lower only)
    that ask more than the variables' box allows; P positive definite, one equality."""
    rng = np.random.default_rng(seed)
    L = rng.normal(size=(NZ, NZ))
    P = L @ L.T / NZ + np.eye(NZ)
    q = rng.normal(size=NZ)
    Jc = rng.normal(size=(n * N, NZ))  # "currents" of the step
    i0 = np.array([0.8, -0.8, 0.1, 0.1]) * np.sign(rng.normal(size=n * N))  # (joint 0's currents ≫ joint 1's)
    G_cur, G_volt = Jc, 1.5 * Jc + 0.3 * rng.normal(size=(n * N, NZ))
    signs = np.array([[1.0 if (k >> b) & 1 else -1.0 for b in range(n)] for k in range(M_CAP)])
    G_cap = np.einsum("kb,bjx->kjx", signs, Jc.reshape(n, N, NZ)).reshape(M_CAP * N, NZ)
    cap = 0.3  # (below |i_0| − |i_1|: two of a sample's four patterns past it)
    G_path = rng.normal(size=(N, NZ))
    G = np.vstack([G_cur, G_volt, G_cap, G_path])
    h_l = np.concatenate([-1.0 - i0, -1.2 - 1.5 * i0, np.full(M_CAP * N, -INF), np.full(N, 3.0)])
    h_u = np.concatenate([1.0 - i0, 1.2 - 1.5 * i0, cap - (signs @ i0.reshape(n, N)).reshape(-1), np.full(N, INF)])
    x_l, x_u = np.full(NZ, -0.4), np.full(NZ, 0.4)
    A = rng.normal(size=(1, NZ))
    data = (sp.csc_matrix(P), q, np.zeros(1), sp.csc_matrix(G), h_l, h_u, x_l, x_u)
    return data, sp.csc_matrix(A)


def _merit_violation(G, h_l, h_u, d):  # type: ignore[no-untyped-def]
    """The merit's ℓ1 measure written out: every row's excess, the cap per sample the largest of its
    patterns'."""
    gv = G @ d
    ex = np.maximum(np.maximum(gv - h_u, h_l - gv), 0.0)
    nN = n * N
    cap = ex[2 * nN:2 * nN + M_CAP * N].reshape(M_CAP, N).max(axis=0)
    return float(ex[:2 * nN].sum() + cap.sum() + ex[2 * nN + M_CAP * N:].sum())


def _reference(data, A, nu: float):  # type: ignore[no-untyped-def]
    """min ½dᵀPd + qᵀd + ν m(d) over A d = b and the box, by SLSQP on the epigraph form: one t a row
    (a sample for the cap), t ≥ each of its rows' excess, t ≥ 0."""
    P, q, _, G, h_l, h_u, x_l, x_u = data
    P, G, A = P.toarray(), G.toarray(), A.toarray()
    nN = n * N
    rows = np.arange(G.shape[0])
    owner = np.where((rows >= 2 * nN) & (rows < 2 * nN + M_CAP * N), 2 * nN + (rows - 2 * nN) % N, rows)
    owners = np.unique(owner)
    t_of = {o: k for k, o in enumerate(owners)}
    nt = owners.size
    cons = [{"type": "eq", "fun": lambda x: A @ x[:NZ], "jac": lambda x: np.hstack([A, np.zeros((1, nt))])}]
    for r in rows:
        e = np.zeros(nt)
        e[t_of[owner[r]]] = 1.0
        if h_u[r] < INF / 2:  # t ≥ G_r d − h_u
            cons.append({"type": "ineq", "fun": lambda x, r=r, e=e: e @ x[NZ:] - G[r] @ x[:NZ] + h_u[r],
                         "jac": lambda x, r=r, e=e: np.concatenate([-G[r], e])})
        if h_l[r] > -INF / 2:  # t ≥ h_l − G_r d
            cons.append({"type": "ineq", "fun": lambda x, r=r, e=e: e @ x[NZ:] + G[r] @ x[:NZ] - h_l[r],
                         "jac": lambda x, r=r, e=e: np.concatenate([G[r], e])})

    def obj(x):  # type: ignore[no-untyped-def]
        d = x[:NZ]
        return 0.5 * d @ P @ d + q @ d + nu * x[NZ:].sum()

    def grad(x):  # type: ignore[no-untyped-def]
        return np.concatenate([P @ x[:NZ] + q, np.full(nt, nu)])

    x0 = np.concatenate([np.zeros(NZ), np.full(nt, 10.0)])
    bounds = [(a, b) for a, b in zip(x_l, x_u)] + [(0.0, None)] * nt
    r = minimize(obj, x0, jac=grad, constraints=cons, bounds=bounds, method="SLSQP",
                 options={"ftol": 1e-10, "maxiter": 1000})  # (1e-12: SLSQP stops on its line search at ν = 30)
    assert r.success, r.message
    return r.x[:NZ], float(r.fun)


def _infeasible(data, A) -> bool:  # type: ignore[no-untyped-def]
    """Is the subproblem's feasible set empty?  (HiGHS's LP on its rows.)"""
    _, _, b, G, h_l, h_u, x_l, x_u = data
    G = G.tocsr()
    up, lo = np.flatnonzero(h_u < INF / 2), np.flatnonzero(h_l > -INF / 2)
    r = linprog(np.zeros(NZ), A_ub=sp.vstack([G[up], -G[lo]]), b_ub=np.concatenate([h_u[up], -h_l[lo]]),
                A_eq=A, b_eq=b, bounds=list(zip(x_l, x_u)), method="highs")
    return r.status == 2


@pytest.mark.parametrize("nu", [0.3, 3.0, 30.0])
def test_the_elastic_subproblem_minimises_the_merits_model(nu):
    """On a small linearisation whose rows cannot all be met (HiGHS: infeasible), the elastic step at ν
    (no raise) is the minimiser of ½dᵀPd + qᵀd + ν m(d) over the equalities and the box — SLSQP's
    on the epigraph form, written independently: d to 1e-6, the objective to 1e-9 —, its m(d) the
    merit's measure (the cap per sample, not per pattern) and the slacks' sum, and it meets its KKT
    conditions: stationarity with the returned multipliers (the equalities' by least squares),
    Σ|μ| of each slack's rows ≤ ν, = ν where the slack is positive, μ zero off the rows' bounds.
    (Fails with one slack a cap pattern, a multiplier's sign or a slack's sign broken.)"""
    data, A = _synthetic()
    assert _infeasible(data, A)
    P, q, _, G, h_l, h_u, x_l, x_u = data
    step = elastic.solve_elastic(data, A, N, n, n * 0 + M_CAP * N, np.arange(N), nu, raises=0)
    assert step is not None and step.nu == nu
    d_ref, f_ref = _reference(data, A, nu)
    f = 0.5 * step.d @ (P @ step.d) + q @ step.d + nu * _merit_violation(G, h_l, h_u, step.d)
    assert np.abs(step.d - d_ref).max() <= 2e-6  # (SLSQP to its ftol: 8e-7 off at ν = 0.3)
    assert f == pytest.approx(f_ref, rel=1e-9, abs=1e-9)
    assert step.v_d == pytest.approx(_merit_violation(G, h_l, h_u, step.d), abs=1e-12)
    assert step.v_d > 1e-3  # (infeasible: slacks remain)
    assert step.slack == pytest.approx(step.v_d, abs=1e-8)
    assert step.v0 == pytest.approx(_merit_violation(G, h_l, h_u, np.zeros(NZ)), abs=1e-12)
    # stationarity in d: P d + q + Gᵀμ_G + μ_x + Aᵀλ = 0
    r = P @ step.d + q + G.T @ step.mg + step.mx
    Ad = A.toarray()
    lam = np.linalg.lstsq(Ad.T, -r, rcond=None)[0]
    assert np.abs(r + Ad.T @ lam).max() <= 1e-7 * (1.0 + nu)
    # the slacks' conditions: a row's multiplier ≤ ν, summed over the rows that share a slack
    slack, n_s = elastic.slack_of_rows(h_l, h_u, N, n, M_CAP * N, np.arange(N))
    per = np.bincount(slack, weights=np.abs(step.mg), minlength=n_s)
    assert per.max() <= nu * (1 + 1e-7)
    gv = G @ step.d
    ex = np.maximum(np.maximum(gv - h_u, h_l - gv), 0.0)
    own = np.bincount(slack, weights=ex, minlength=n_s)  # (positive where a slack is)
    assert np.all(np.abs(per[own > 1e-7] - nu) <= 1e-6 * nu)
    # signs: μ > 0 only where G d reaches h_u (+ its slack), μ < 0 only at h_l (− its slack)
    s_of = np.zeros(n_s)
    np.maximum.at(s_of, slack, ex)  # (each slack: its rows' largest excess)
    s_row = s_of[slack]
    up_gap, lo_gap = h_u + s_row - gv, gv - h_l + s_row
    assert np.all(step.mg[up_gap > 1e-6] <= 1e-7 * (1 + nu))
    assert np.all(step.mg[lo_gap > 1e-6] >= -1e-7 * (1 + nu))


def _least_violation(data, A) -> float:  # type: ignore[no-untyped-def]
    """min m(d) over the equalities and the box (the linearisation's least violation), by HiGHS's LP:
    min Σ t, t ≥ each row's excess (a sample's cap rows one t)."""
    _, _, b, G, h_l, h_u, x_l, x_u = data
    nN = n * N
    Gd = G.toarray()
    rows = np.arange(Gd.shape[0])
    owner = np.where((rows >= 2 * nN) & (rows < 2 * nN + M_CAP * N), 2 * nN + (rows - 2 * nN) % N, rows)
    owners = list(np.unique(owner))
    nt = len(owners)
    A_ub, b_ub = [], []
    for r in rows:
        e = np.zeros(nt)
        e[owners.index(owner[r])] = 1.0
        if h_u[r] < INF / 2:
            A_ub.append(np.concatenate([Gd[r], -e]))
            b_ub.append(h_u[r])
        if h_l[r] > -INF / 2:
            A_ub.append(np.concatenate([-Gd[r], -e]))
            b_ub.append(-h_l[r])
    lp = linprog(np.concatenate([np.zeros(NZ), np.ones(nt)]), A_ub=np.array(A_ub), b_ub=np.array(b_ub),
                 A_eq=np.hstack([A.toarray(), np.zeros((1, nt))]), b_eq=b,
                 bounds=list(zip(x_l, x_u)) + [(0, None)] * nt, method="highs")
    assert lp.status == 0
    return float(lp.fun)


def test_the_steered_nu_buys_a_fair_share_of_the_least_violation():
    """From a ν whose elastic step raises the violation (seed 4, ν = 0.01: v − m(d) < 0), the steering
    rule raises ν: the feasibility step (ν · 10⁴) reaches the linearisation's least violation — HiGHS's
    LP, independent — to 1e-6 (an exact penalty), and the ν kept is the lowest tenfold raise whose step
    predicts at least ELASTIC_EPS1 of that decrease and a merit-model decrease of ELASTIC_EPS2 ν times it
    (the raise below it does not).  (Fails where the raise is never taken, or the rule's tests are
    inverted.)"""
    data, A = _synthetic(4)
    assert _infeasible(data, A)
    least = _least_violation(data, A)
    nu0 = 0.01
    args = (data, A, N, n, M_CAP * N, np.arange(N))
    low = elastic.solve_elastic(*args, nu0, raises=0)
    assert low.reduction < 0
    feasibility = elastic.solve_elastic(*args, nu0 * elastic.ELASTIC_RAISE ** elastic.ELASTIC_RAISES, raises=0)
    assert feasibility.v_d == pytest.approx(least, abs=1e-6)
    target = low.v0 - least
    counters: dict = {}
    steered = elastic.solve_elastic(*args, nu0, counters=counters)
    assert steered.nu > nu0 and counters["raises"] >= 1 and not steered.stalled
    assert steered.nu == pytest.approx(nu0 * elastic.ELASTIC_RAISE ** counters["raises"])

    def fair(st) -> bool:  # type: ignore[no-untyped-def]
        return (st.reduction >= elastic.ELASTIC_EPS1 * target - 1e-9
                and st.merit_decrease() >= elastic.ELASTIC_EPS2 * st.nu * target - 1e-9)

    assert fair(steered)
    below = elastic.solve_elastic(*args, steered.nu / elastic.ELASTIC_RAISE, raises=0)
    assert not fair(below)


def test_a_stationary_point_of_the_violation_is_stalled():
    """Where the iterate's violation is already the linearisation's least (the step can reduce it by
    nothing), the elastic step says so (stalled: the solve ends as an infeasible subproblem did)."""
    data, A = _synthetic()
    P, q, b, G, h_l, h_u, x_l, x_u = data
    # one path row asking what no step can give: its bound past the box's reach, every other row free
    h_l2 = np.full_like(h_l, -INF)
    h_u2 = np.full_like(h_u, INF)
    x_l2, x_u2 = np.zeros(NZ), np.zeros(NZ)  # (the box a point: d = 0 the only step)
    h_l2[-1] = 1.0
    step = elastic.solve_elastic((P, q, b, G, h_l2, h_u2, x_l2, x_u2), A, N, n, M_CAP * N, np.arange(N), 10.0)
    assert step is not None and step.stalled
    assert step.v0 == pytest.approx(1.0) and step.v_d == pytest.approx(1.0, abs=1e-8)


def test_the_swings_infeasible_subproblem_and_its_elastic_step(monkeypatch):
    """The path-constraint swing at h_min = 0.2 m, t_f = 60 s (the linear ramp): its second subproblem
    is infeasible (HiGHS's LP agrees with PIQP: the clearance rows with the window; dropping either makes it
    feasible); the elastic step there meets the equalities and the window, its linearised violation
    at the iterate is the SQP's own ℓ1 violation, it reduces it, and at a large ν it reaches HiGHS's
    least linearised violation over the equalities and the window (1e-7 m)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    import test_path_constraint as tpc

    from kamambare.optimise.banded_sqp import BandedSQP

    seen = []
    real = BandedSQP.elastic

    def spy(self, status, nu, data, *forms):  # type: ignore[no-untyped-def]
        import inspect

        s = inspect.currentframe().f_back.f_locals["s"]
        out = real(self, status, nu, data, *forms)
        seen.append((self, data, s, out))
        return out

    monkeypatch.setattr(BandedSQP, "elastic", spy)
    _, _, res = tpc._plan("banded", 0.2, "linear")
    assert res.t_f == 60.0 and res.converged
    sqp, data, s, step = seen[0]
    P, q, b, G, h_l, h_u, x_l, x_u = data
    A = sqp.Aeq
    nz = q.size
    Gr = G.tocsr()

    def lp(h_l, h_u, x_l, x_u):  # type: ignore[no-untyped-def]
        up, lo = np.flatnonzero(h_u < INF / 2), np.flatnonzero(h_l > -INF / 2)
        bounds = [(None if a < -INF / 2 else a, None if c > INF / 2 else c) for a, c in zip(x_l, x_u)]
        return linprog(np.zeros(nz), A_ub=sp.vstack([Gr[up], -Gr[lo]]), b_ub=np.concatenate([h_u[up], -h_l[lo]]),
                       A_eq=A, b_eq=b, bounds=bounds, method="highs").status

    paths = slice(2 * sqp.n * sqp.N + sqp._n_cap, G.shape[0])
    no_paths = h_l.copy()
    no_paths[paths] = -INF
    assert lp(h_l, h_u, x_l, x_u) == 2  # infeasible
    assert lp(no_paths, h_u, x_l, x_u) == 0
    assert lp(h_l, h_u, np.full(nz, -INF), np.full(nz, INF)) == 0
    assert step is not None and not step.stalled
    assert step.v0 == pytest.approx(s.viol, rel=1e-12)
    assert 0 < step.reduction <= step.v0
    assert np.abs(A @ step.d - b).max() <= 1e-9
    assert (step.d >= x_l - 1e-9).all() and (step.d <= x_u + 1e-9).all()
    # the least linearised violation (path rows only can be violated: dropping them is feasible), by HiGHS
    rows = np.arange(G.shape[0])[paths]
    k = rows.size
    Gp = Gr[rows]
    bounds = [(None if a < -INF / 2 else a, None if c > INF / 2 else c) for a, c in zip(x_l, x_u)] + [(0, None)] * k
    others = np.setdiff1d(np.arange(G.shape[0]), rows)
    up, lo = others[h_u[others] < INF / 2], others[h_l[others] > -INF / 2]
    A_ub = sp.vstack([sp.hstack([Gr[up], sp.csr_matrix((up.size, k))]), sp.hstack([-Gr[lo], sp.csr_matrix((lo.size, k))]),
                      sp.hstack([-Gp, -sp.identity(k)])])
    b_ub = np.concatenate([h_u[up], -h_l[lo], -h_l[rows]])
    least = linprog(np.concatenate([np.zeros(nz), np.ones(k)]), A_ub=A_ub, b_ub=b_ub,
                    A_eq=sp.hstack([A, sp.csr_matrix((A.shape[0], k))]), b_eq=b, bounds=bounds, method="highs")
    assert least.status == 0 and least.fun > 1e-4
    big = elastic.solve_elastic(data, A, sqp.N, sqp.n, sqp._n_cap, sqp.paths.sample_of_row(), 1e6, raises=0)
    assert big.v_d == pytest.approx(least.fun, abs=1e-7)
    assert step.v_d >= least.fun - 1e-9


def test_an_unconverged_solve_after_the_mode_keeps_the_binding_limit(monkeypatch):
    """Where the SQP ends unconverged after the elastic mode was entered (here: 2 iterations allowed, the
    second subproblem the infeasible one), the solve reports the first infeasible subproblem's binding
    limit, as it did without the mode — so the planner's t_f rule lengthens t_f on it (LimitsError), not
    NotConvergedError.  (Fails where solve_coupled_banded does not diagnose the entry.)"""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    import test_path_constraint as tpc

    from kamambare.optimise import banded_sqp

    calls = []
    real = banded_sqp.solve_coupled_banded

    def spy(problem, load, *a, **k):  # type: ignore[no-untyped-def]
        calls.append((problem, load))
        return real(problem, load, *a, **k)

    monkeypatch.setattr(banded_sqp, "solve_coupled_banded", spy)
    tpc._plan("banded", 0.2, "linear")
    problem, load = calls[-1]
    assert problem.t_f == 60.0
    sol = real(problem, load, max_iterations=2)
    st = sol.fixed_point_info["sqp_stats"]
    assert not sol.converged and st["elastic_steps"] == 1
    assert sol.fixed_point_info["coupled_binding"] == "position window or clearance"
