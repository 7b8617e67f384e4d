"""The second-order test of a KKT point and the escape along negative curvature
(kamambare.optimise.second_order): a constructed NLP with a known saddle, and stage I of the ideal
cycle at N = 30 (a saddle there too: docs/speed.md, "Session 9: saddle")."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

from kamambare.optimise import second_order as SO

# --------------------------------------------------------------------------- a constructed NLP
# f(x) = x0² + x3² + 3 x0 x3 + (x1² − 1)² − 5 x2² + x2,  x0 − x3 = 0,  x2 ≥ 0.
# At x = 0: ∇f = (0, 0, 1, 0), a KKT point with the bound x2 ≥ 0 held (multiplier 1).  ∇²f =
# [[2, 0, 0, 3], [0, −4, 0, 0], [0, 0, −10, 0], [3, 0, 0, 2]]: on the face {x0 = x3, x2 = 0} the
# eigenvalues are −4 (along x1: a saddle) and 5 (along (1, 0, 0, 1)/√2); ignoring the held bound
# would give −10, ignoring the equality −1 besides.  The minima: x1 = ±1 (f = 0; curvature 8 there).


def f_toy(x: np.ndarray) -> float:
    return float(x[0] ** 2 + x[3] ** 2 + 3 * x[0] * x[3] + (x[1] ** 2 - 1) ** 2 - 5 * x[2] ** 2 + x[2])


def hess_toy(x: np.ndarray) -> np.ndarray:
    return np.array([[2.0, 0, 0, 3], [0, 12 * x[1] ** 2 - 4, 0, 0], [0, 0, -10, 0], [3, 0, 0, 2]])


C_TOY = sp.csr_matrix(np.array([[1.0, 0, 0, -1]]))


class ToyState:
    def __init__(self, x: np.ndarray) -> None:
        self.W, self.TH, self.DTH = x[:2].copy(), x[2:3].copy(), x[3:].copy()
        self.f = f_toy(x)
        self.viol = abs(x[0] - x[3]) + max(-x[2], 0.0)


class ToySQP:
    """What :func:`kamambare.optimise.second_order.escape_step` needs of an SQP."""

    @staticmethod
    def split(d: np.ndarray):  # type: ignore[no-untyped-def]
        return d[:2], d[2:3], d[3:]

    @staticmethod
    def evaluate(W, TH, DTH) -> ToyState:  # type: ignore[no-untyped-def]
        return ToyState(np.concatenate([W, TH, DTH]))


@pytest.mark.parametrize("method", ["dense", "lanczos"])
def test_reduced_spectrum_reports_the_known_saddle_and_escape_reaches_the_minimum(method: str) -> None:
    x = np.zeros(4)
    spec = SO.reduced_spectrum(hess_toy(x), C_TOY, [2], k=2, method=method)
    assert spec.face_dim == 2
    np.testing.assert_allclose(spec.values, [-4.0, 5.0], atol=1e-8)
    assert spec.saddle
    v = spec.vectors[:, 0]
    assert abs(abs(v[1]) - 1.0) < 1e-8  # along x1, on the face
    # the escape: a feasible step that lowers the merit, then a descent method on the face (x1 only:
    # x0 = x3 = 0 is the face's minimum in its other direction) reaches a known minimum, which passes
    tr, _t = SO.escape_step(ToySQP(), ToyState(x), v, spec.smallest, nu=2.0)
    assert tr is not None and tr.f < f_toy(x) and tr.viol < 1e-12
    y = np.concatenate([tr.W, tr.TH, tr.DTH])
    for _ in range(50):  # damped Newton with a positive model (a descent method)
        g = 4 * y[1] * (y[1] ** 2 - 1)
        y[1] -= g / max(12 * y[1] ** 2 - 4, 1.0)
    assert abs(abs(y[1]) - 1.0) < 1e-10 and f_toy(y) < 1e-18
    after = SO.reduced_spectrum(hess_toy(y), C_TOY, [2], k=2, method=method)
    np.testing.assert_allclose(after.values, [5.0, 8.0], atol=1e-7)
    assert not after.saddle


def test_lanczos_agrees_with_dense_on_a_random_face() -> None:
    rng = np.random.default_rng(3)
    n = 300
    B = sp.random(n, n, density=0.02, random_state=4)
    P = (B + B.T + sp.diags(rng.uniform(-1.0, 3.0, n))).tocsc()
    C = sp.random(40, n, density=0.05, random_state=5) + sp.eye(40, n)
    fixed = rng.choice(n, 30, replace=False)
    dense = SO.reduced_spectrum(P, C, fixed, k=3, method="dense")
    lanc = SO.reduced_spectrum(P, C, fixed, k=3, method="lanczos")
    assert dense.face_dim == lanc.face_dim
    np.testing.assert_allclose(lanc.values, dense.values, atol=1e-7)
    for c in range(3):  # the same eigenvectors (up to sign), zero on the fixed entries, on C's null space
        assert abs(abs(lanc.vectors[:, c] @ dense.vectors[:, c]) - 1.0) < 1e-6
        assert np.abs(lanc.vectors[fixed, c]).max() == 0.0
        assert np.abs(C @ lanc.vectors[:, c]).max() < 1e-8


# --------------------------------------------------------------------------- stage I, N = 30

SCENARIO = Path(__file__).resolve().parents[2] / "examples" / "ideal-cycle.toml"


def _stage_one(N: int):  # type: ignore[no-untyped-def]
    """Stage I's problem and load as the planner poses them (the ideal cycle at N)."""
    from kamambare.gait.planner import stage_with_start
    from kamambare.gait.scenario import parse_scenario

    text = SCENARIO.read_text(encoding="utf-8")
    head, sep, tail = text.partition("[[stages]]")
    text = re.sub(r"(?m)^N = \d+", f"N = {N}", head, count=1) + sep + re.sub(r"(?m)^N = \d+.*$", "", tail)
    text = re.sub(r"(?m)^grid_check = true", "grid_check = false", text, count=1)
    sc = parse_scenario(text)

    ctx, stage, start = stage_with_start(sc, "I")
    return stage.posed_problem(ctx, start)


def test_stage_one_saddle_is_found_and_escaped() -> None:
    from kamambare.optimise.banded_sqp import solve_coupled_banded

    problem, load = _stage_one(30)
    sol = solve_coupled_banded(problem, load)
    assert sol.converged
    seen = []
    best, rep = SO.check_and_escape(problem, load, sol, "escape", accept=lambda c: seen.append(c) or None)
    first = rep.rounds[0]
    assert first["smallest"] < -1.0, rep.rounds  # (measured −9.71 on a 4-dimensional face)
    assert rep.verdict == "saddle: escaped", rep.note()
    assert best is not sol and seen and best is seen[-1]
    assert rep.rounds[-1]["smallest"] > 0.5  # the point reported: a local minimum (2.15)
    assert best.energy.joule_J < sol.energy.joule_J - 1e-3  # (27.4569491 → 27.4539645 J)
    assert rep.note().startswith("saddle: escaped, loss ")
    # refused by the caller's after-the-fact checks: the original kept, and the note says why
    kept, rep2 = SO.check_and_escape(problem, load, sol, "escape", accept=lambda c: "a dependent joint's limit")
    assert kept is sol and rep2.verdict == "saddle: kept" and "refused: a dependent joint's limit" in rep2.note()
    # "check": reported, not moved
    same, rep3 = SO.check_and_escape(problem, load, sol, "check")
    assert same is sol and rep3.verdict == "saddle"


def test_the_restart_takes_fewer_iterations_than_gauss_newton_to_the_same_point() -> None:
    """The restart's model (∇²L's exact curvature at the escape point, held) against the planner's
    Gauss–Newton restart (the first version) on stage I at N = 100: the same landing (the loss to 1e-9
    relative, both a minimum), fewer iterations (measured 100 against 172).  At N = 30 the two land on
    different minima (27.4323767 J in 63 iterations against 27.4539645 J in 17: docs/speed.md, "Session 9:
    escapefast"), so the comparison is at N = 100.  Seen failing with the Gauss–Newton model as the
    default (the counts equal)."""
    from kamambare.optimise.banded_sqp import solve_coupled_banded

    problem, load = _stage_one(100)
    sol = solve_coupled_banded(problem, load)
    fast, rf = SO.check_and_escape(problem, load, sol, "escape")
    slow, rs = SO.check_and_escape(problem, load, sol, "escape", restart_model="gauss-newton")
    assert rf.verdict == rs.verdict == "saddle: escaped", (rf.note(), rs.note())
    assert abs(fast.energy.joule_J - slow.energy.joule_J) <= 1e-9 * slow.energy.joule_J, \
        (fast.energy.joule_J, slow.energy.joule_J)
    assert rf.rounds[-1]["smallest"] > 0.5 and rs.rounds[-1]["smallest"] > 0.5  # (both 1.76)
    assert len(rf.restart_iterations) == len(rs.restart_iterations) == 1
    assert rf.restart_iterations[0] < 0.8 * rs.restart_iterations[0], (rf.restart_iterations, rs.restart_iterations)


def test_a_failed_restart_falls_back_to_gauss_newton(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """Where the held-curvature restart stops unconverged, the escape restarts with the planner's own model
    (stage I, N = 30: the Gauss–Newton landing, 27.4539645 J).  Seen failing without the fallback (the
    escape then stops: "the restart did not converge")."""
    from kamambare.optimise.banded_sqp import solve_coupled_banded

    problem, load = _stage_one(30)
    sol = solve_coupled_banded(problem, load)
    real = SO.restart

    def failing(*a, model=None, **k):  # type: ignore[no-untyped-def]
        s, hist, ok, why = real(*a, model=model, **k)
        return (s, hist[:3], False, "max_iterations") if (model or SO.RESTART_MODEL) == "exact-start" else (s, hist, ok, why)

    monkeypatch.setattr(SO, "restart", failing)
    best, rep = SO.check_and_escape(problem, load, sol, "escape")
    ref, rref = SO.check_and_escape(problem, load, sol, "escape", restart_model="gauss-newton")
    assert rep.verdict == "saddle: escaped", rep.note()
    assert abs(best.energy.joule_J - ref.energy.joule_J) <= 1e-12 * ref.energy.joule_J  # (27.4539645 J)
    assert rep.restart_iterations[0] == 3 + rref.restart_iterations[0]


def test_the_scenario_key() -> None:
    from kamambare.errors import ScenarioError
    from kamambare.gait.scenario import default_scenario, parse_scenario

    assert default_scenario().optimizer.second_order == "escape"
    text = SCENARIO.read_text(encoding="utf-8")
    for mode in ("check", "off", "escape"):
        sc = parse_scenario(re.sub(r"(?m)^\[optimizer\].*$", f'[optimizer]\nsecond_order = "{mode}"', text, count=1))
        assert sc.optimizer.second_order == mode
    with pytest.raises(ScenarioError, match="second_order"):
        parse_scenario(re.sub(r"(?m)^\[optimizer\].*$", '[optimizer]\nsecond_order = "newton"', text, count=1))


def test_the_planner_reports_and_escapes_stage_one() -> None:
    """Stage I planned by its SupportStage at N = 30 (no grid check): "escape" reports the saddle and the
    lower point in the stage's notes and results.json; "check" reports it and keeps the point ("off"'s)."""
    import sys
    from dataclasses import replace

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from ideal_drive import ideal_scenario

    from kamambare.gait.grid import joule
    from kamambare.gait.planner import _plan_stage, stage_with_start
    from kamambare.output.results import _stage_dict

    base = ideal_scenario()
    out = {}
    for mode in ("off", "check", "escape"):
        sc = replace(base, optimizer=replace(base.optimizer, grid_check=False, second_order=mode),
                     stages=tuple(replace(s, N=30) if s.name == "I" else s for s in base.stages))
        ctx, stage, start = stage_with_start(sc, "I")
        out[mode] = _plan_stage(ctx, stage, start)[0]
    off, check, esc = out["off"], out["check"], out["escape"]
    assert getattr(off, "second_order", None) is None
    assert check.second_order["verdict"] == "saddle" and joule(check) == joule(off)
    assert check.notes[-2].startswith("second-order: saddle, not escaped")
    assert esc.second_order["verdict"] == "saddle: escaped"
    assert joule(esc) < joule(off) - 1e-3  # (27.457 → 27.454 J)
    assert any(n.startswith("saddle: escaped, loss ") for n in esc.notes)
    d = _stage_dict(esc, ctx.motor)
    assert d["second_order"]["verdict"] == "saddle: escaped" and abs(d["coupled_joule_energy_J"] - joule(esc)) < 1e-9
    # §6.4's check at T⁰ = 0 is the stage's, not the point's: the escaped plan reports the same α
    assert np.isfinite(off.lipschitz_bound) and esc.lipschitz_bound == off.lipschitz_bound
    assert d["lipschitz_bound"] == _stage_dict(off, ctx.motor)["lipschitz_bound"]


def test_the_finite_difference_hessian_agrees_with_the_exact_one() -> None:
    """The drive's test (fd: central differences of the exact first derivatives) against the support
    load's exact Hessian at stage I's saddle (N = 30): the same reduced spectrum."""
    from kamambare.optimise.banded import build_banded_stage
    from kamambare.optimise.banded_sqp import solve_coupled_banded

    problem, load = _stage_one(30)
    sol = solve_coupled_banded(problem, load)
    stage = build_banded_stage(problem)
    W = sol.u / problem.motor.K_m
    exact, *_ = SO.test_point(problem, load, stage, W, k=3)
    fd, *_ = SO.test_point(problem, load, stage, W, k=3, hessian="fd")
    assert exact.face_dim == fd.face_dim and exact.saddle and fd.saddle
    np.testing.assert_allclose(fd.values, exact.values, rtol=1e-3, atol=1e-3)


def test_under_the_drive_check_only() -> None:
    """Stage I of the packaged default (the drive) at N = 30: with "check" the test runs on the drive's own
    objective (its Hessian by differences) and reports a verdict; with the default "escape" it is not run."""
    from dataclasses import replace

    import kamambare.gait.support as G
    from kamambare.gait import plan_cycle
    from kamambare.gait.scenario import default_scenario

    sc = default_scenario()
    sc = replace(sc, optimizer=replace(sc.optimizer, grid_check=False, second_order="off"),
                 stages=tuple(replace(s, N=30, grid=None) for s in sc.stages if s.name == "I"))
    got, real = {}, G._solve

    def grab(problem, load, ctx):  # type: ignore[no-untyped-def]
        sol = real(problem, load, ctx)
        got["a"] = (problem, load, sol, ctx)
        return sol

    G._solve = grab
    try:
        plan_cycle(sc, jobs=1)
    finally:
        G._solve = real
    problem, load, sol, ctx = got["a"]
    assert sol.converged and getattr(sol, "drive_info", None) is not None
    for mode, verdicts in (("check", ("minimum", "saddle")), ("escape", ("not checked",))):
        c = replace(ctx, scenario=replace(ctx.scenario, optimizer=replace(ctx.scenario.optimizer, second_order=mode)))
        rep = G._drive_check(c, problem, load, sol)
        assert rep.verdict in verdicts, rep.note()
        assert bool(rep.rounds) == (mode == "check")


class _JumpSQP:
    """What :func:`kamambare.optimise.second_order.front_jump` needs of the banded SQP: one joint on N
    samples, the SQP's column order, and one equality (sample 0's w) that the point meets."""

    def __init__(self, N: int, w0: float) -> None:
        from types import SimpleNamespace

        from kamambare.optimise.banded_sqp import sample_major_columns

        self.N, self.n, self.nz = N, 1, 3 * N
        self.p = SimpleNamespace(uniform=True)
        self.col = sample_major_columns(N, 1)
        self.Aeq = sp.csr_matrix(([1.0], ([0], [int(self.col[0, 0, 0])])), shape=(1, self.nz))
        self.beq = np.array([w0])

    def split(self, d: np.ndarray):  # type: ignore[no-untyped-def]
        return d[self.col[..., 0]], d[self.col[..., 1]], d[self.col[..., 2]]


def test_the_front_jump_translates_the_front_along_the_arc() -> None:
    """A front moving from the first end of a held arc (θ at 0.0375 on samples 8 … 25, the first
    subproblem's arc from sample 3): the jump moves the front and what lies behind it 18 − 5 = 13 samples
    on, fills the 13 freed samples with the plateau's sample most at rest (sample 5: |θ̇| + |w| least), and
    leaves the arc's last 5 samples and what follows it alone; the same reversed in time for a front at the
    arc's last end.  Seen failing with the copies taken from the sample beside the front (sample 7), with
    the shift one sample short, and (the reversed case) with the translation's slices off by one."""
    N = 30
    rng = np.random.default_rng(1)
    W = 1e-3 * rng.standard_normal((N, 1))
    TH = np.full((N, 1), 0.07)
    DTH = 1e-3 * rng.standard_normal((N, 1))
    W[5], DTH[5] = 1e-7, -1e-7  # (the plateau's sample most at rest)
    TH[6:8, 0] = [0.06, 0.05]  # (the front)
    TH[8:26, 0] = 0.0375  # (the arc, held)
    TH[26:, 0] = np.linspace(0.05, 0.14, N - 26)
    first = np.zeros((N, 1), np.int8)
    first[3:26] = -1
    last = np.zeros((N, 1), np.int8)
    last[8:26] = -1

    class S:
        pass

    s = S()
    s.W, s.TH, s.DTH = W, TH, DTH
    out = SO.front_jump(_JumpSQP(N, float(W[0, 0])), s, first, last, margin=5, min_move=5)
    assert out is not None
    (W2, TH2, DTH2), what = out
    assert "[8, 25]" in what and "13 samples" in what
    m = 13
    for X, X2 in ((W, W2), (TH, TH2), (DTH, DTH2)):
        np.testing.assert_array_equal(X2[:5], X[:5])  # (before the plateau's sample: as it was)
        np.testing.assert_array_equal(X2[5:5 + m], np.repeat(X[5:6], m, axis=0))  # the copies
        np.testing.assert_array_equal(X2[5 + m:26], X[5:26 - m])  # the front, translated
        np.testing.assert_array_equal(X2[26:], X[26:])  # past the arc: as it was
    # the same front moving from the arc's last end (every array reversed in time): the result reversed
    r = S()
    r.W, r.TH, r.DTH = W[::-1].copy(), TH[::-1].copy(), DTH[::-1].copy()
    out_r = SO.front_jump(_JumpSQP(N, float(r.W[0, 0])), r, first[::-1].copy(), last[::-1].copy(), margin=5, min_move=5)
    assert out_r is not None and "[4, 21]" in out_r[1] and "last end" in out_r[1]
    for X2, X2r in zip((W2, TH2, DTH2), out_r[0]):
        np.testing.assert_array_equal(X2r[::-1], X2)
    # no front: an arc whose ends did not move
    assert SO.front_jump(_JumpSQP(N, float(W[0, 0])), s, last, last) is None
    # nor one split by a sample released inside it (its longest piece [3, 14] ends 11 samples short of
    # the first run's end, but one sample was freed: stage I at N = 200 after 10 iterations; seen failing
    # with the move measured by the run's ends, a jump of the wrong joint to a higher minimum)
    split = first.copy()
    split[15] = 0
    assert SO.front_jump(_JumpSQP(N, float(W[0, 0])), s, first, split) is None


def _plateau_case(N: int = 40):  # type: ignore[no-untyped-def]
    """One joint: the stage's start at rest (w = θ̇ = 0 at samples 0-4), an earlier held piece of joint
    b at samples 5-7, the plateau 8-17 (its sample most at rest: 10, 1e-7), the arc held at 18-35,
    ``first`` holding it from 12 (the front moved 6 samples)."""
    rng = np.random.default_rng(2)
    W = 1e-3 * rng.standard_normal((N, 1))
    DTH = 1e-3 * rng.standard_normal((N, 1))
    TH = np.full((N, 1), 0.07)
    W[:5], DTH[:5] = 0.0, 0.0
    TH[5:8], TH[18:36] = 0.0375, 0.0375
    W[10], DTH[10] = 1e-7, -1e-7
    first = np.zeros((N, 1), np.int8)
    first[5:8] = first[12:36] = -1
    last = np.zeros((N, 1), np.int8)
    last[5:8] = last[18:36] = -1

    class S:
        pass

    s = S()
    s.W, s.TH, s.DTH = W, TH, DTH
    return s, first, last


def test_the_front_jump_copies_the_plateau_next_to_the_front() -> None:
    """The copied sample is the plateau's beside the front (sample 10), not the stage's start (samples
    1-3, more at rest) past a held piece of the joint.  Seen failing with every free sample behind the
    front a candidate (the copies then sample 1's, the held piece translated with the front)."""
    N = 40
    s, first, last = _plateau_case(N)
    out = SO.front_jump(_JumpSQP(N, float(s.W[0, 0])), s, first, last, margin=5, min_move=5)
    assert out is not None
    (W2, TH2, DTH2), what = out
    m = 18 - 5
    assert "[18, 35]" in what and f"{m} samples" in what, what
    for X, X2 in ((s.W, W2), (s.TH, TH2), (s.DTH, DTH2)):
        np.testing.assert_array_equal(X2[:10], X[:10])  # (the start and the held piece: as they were)
        np.testing.assert_array_equal(X2[10:10 + m], np.repeat(X[10:11], m, axis=0))
        np.testing.assert_array_equal(X2[10 + m:36], X[10:36 - m])


def test_the_front_jump_takes_no_hole_nor_the_other_bound_for_a_front() -> None:
    """A 9-sample hole released inside the arc (first [3, 40], last [3, 10] and [20, 40]: its longest
    piece's first end 17 samples from the run's, 9 of them freed) is no front; nor is the run of the
    other bound beside the arc's far end part of the arc (runs per sign: the front found).  Seen failing
    with the freed samples counted anywhere in the block ("released 16 samples") and with the runs of
    θ_b ≠ 0 (the arc's far end then 4 samples past the first run's: no jump)."""
    N = 50
    s, _, _ = _plateau_case(N)
    first = np.zeros((N, 1), np.int8)
    first[3:41] = -1
    hole = first.copy()
    hole[11:20] = 0
    assert SO.front_jump(_JumpSQP(N, float(s.W[0, 0])), s, first, hole, margin=5, min_move=5) is None
    # (the front at 18 as in _plateau_case, the other bound held just past the arc's end)
    s, first, last = _plateau_case(N)
    last[36:40] = first[36:40] = 0
    last[36:40] = 1
    out = SO.front_jump(_JumpSQP(N, float(s.W[0, 0])), s, first, last, margin=5, min_move=5)
    assert out is not None and "[18, 35]" in out[1], out


def test_the_front_jump_declines_dependent_equalities() -> None:
    """A rank-deficient A (sample 0's w twice): A Aᵀ is singular, no least-norm correction by it — None,
    not a raise.  Seen failing (RuntimeError: Factor is exactly singular) with the bare splu."""
    N = 40
    s, first, last = _plateau_case(N)
    sqp = _JumpSQP(N, float(s.W[0, 0]))
    c = int(sqp.col[0, 0, 0])
    sqp.Aeq = sp.csr_matrix(([1.0, 1.0], ([0, 1], [c, c])), shape=(2, sqp.nz))
    sqp.beq = np.array([float(s.W[0, 0])] * 2)
    assert SO.front_jump(sqp, s, first, last, margin=5, min_move=5) is None


def _escape_point(N: int):  # type: ignore[no-untyped-def]
    """Stage I at N posed afresh (a new load: no warm state from an earlier solve), its SQP's point, the
    test there and the escape step: (problem, load, stage, the escape point)."""
    from kamambare.optimise.banded import build_banded_stage
    from kamambare.optimise.banded_sqp import solve_coupled_banded

    problem, load = _stage_one(N)
    sol = solve_coupled_banded(problem, load)
    stage = build_banded_stage(problem)
    spec, sqp, s, nu = SO.test_point(problem, load, stage, sol.u / problem.motor.K_m)
    tr, _ = SO.escape_step(sqp, s, spec.vectors[:, 0], spec.smallest, nu)
    return problem, load, stage, tr


def test_the_restart_without_a_jump_is_the_walk_bit_for_bit(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """Stage I at N = 100, from the escape point: the restart with no jump (JUMP_MAX = 0; a front_jump
    that finds none; one that returns a point of higher merit, refused) against the walk (JUMP_AFTER =
    0), each on a load posed afresh: the same iterations, the same point (W array_equal).  Seen failing
    with the restart split into runs of JUMP_AFTER, JUMP_EVERY, … (JUMP_MAX = 0: 101 iterations against
    100) and with the merit test dropped (the bad point taken)."""
    def run(name, value):  # type: ignore[no-untyped-def]
        problem, load, stage, tr = _escape_point(100)
        with monkeypatch.context() as mp:
            mp.setattr(SO, name, value)
            return SO.restart(problem, load, stage, tr.W, tr.TH, tr.DTH)

    walk = run("JUMP_AFTER", 0)
    assert walk[2] and len(walk[1]) > SO.JUMP_AFTER + 2 * SO.JUMP_EVERY, (len(walk[1]), walk[3])
    calls = []

    def none(sqp, s, first, last, **k):  # type: ignore[no-untyped-def]
        calls.append(len(calls))

    def bad(sqp, s, first, last, **k):  # type: ignore[no-untyped-def]
        calls.append(len(calls))
        return (s.W, s.TH + 0.3, s.DTH), "a bad jump"

    for name, value in (("JUMP_MAX", 0), ("front_jump", none), ("front_jump", bad)):
        got = run(name, value)
        assert got[1] == walk[1] and got[2] and got[3] == walk[3], (name, len(got[1]), len(walk[1]), got[3])
        np.testing.assert_array_equal(got[0].W, walk[0].W)
    assert len(calls) >= 2 * ((len(walk[1]) - SO.JUMP_AFTER) // SO.JUMP_EVERY), calls


def test_a_failed_jump_counts_its_iterations(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """Stage I at N = 100, the restart given 12 iterations: the jump at iteration 10, its SQP stopped
    after 2, the walk from the escape point 12 — the history holds all 24 (the walk's last 12).  Seen
    failing with the failed SQP's iterations dropped (12)."""
    problem, load, stage, tr = _escape_point(100)
    _, hist, ok, why = SO.restart(problem, load, stage, tr.W, tr.TH, tr.DTH, max_iterations=12)
    assert not ok and len(hist) == 24 and "stopped unconverged after 12 iterations" in why, (len(hist), why)


def test_the_front_jump_lands_where_the_walk_does_in_fewer_iterations(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """Stage I at N = 100: the restart with the front jump (after JUMP_AFTER = 10 iterations) against the
    walk (JUMP_AFTER = 0, the restart of before): the same landing (the loss to 1e-9 relative, a minimum),
    the jump made, under half the iterations (measured 36 against 100).  Seen failing with the jump off
    (JUMP_AFTER = 0: no jump in the notes) and with the copies taken from the sample beside the front
    (held at the bound: 101 iterations against 100)."""
    from kamambare.optimise.banded_sqp import solve_coupled_banded

    problem, load = _stage_one(100)
    sol = solve_coupled_banded(problem, load)
    fast, rf = SO.check_and_escape(problem, load, sol, "escape")
    monkeypatch.setattr(SO, "JUMP_AFTER", 0)
    slow, rs = SO.check_and_escape(problem, load, sol, "escape")
    assert rf.verdict == rs.verdict == "saddle: escaped", (rf.note(), rs.note())
    assert abs(fast.energy.joule_J - slow.energy.joule_J) <= 1e-9 * slow.energy.joule_J, \
        (fast.energy.joule_J, slow.energy.joule_J)
    assert rf.rounds[-1]["smallest"] > 0.5  # (1.76)
    assert any("front jump" in n for n in fast.notes), fast.notes
    assert rf.restart_iterations[0] < 0.5 * rs.restart_iterations[0], (rf.restart_iterations, rs.restart_iterations)


def test_the_face_basis_spans_the_null_space() -> None:
    """:func:`kamambare.optimise.second_order.face_basis` (pivoted QR) against scipy's ``null_space`` (SVD)
    on a rank-deficient C (40 × 60, rank 30: ten rows repeated in combination): orthonormal columns, C Z = 0,
    the same projector Z Zᵀ.  Seen failing with the rank taken as m (the dependent rows counted: 20
    columns, not 30) and with Q's first columns."""
    import scipy.linalg as sl

    rng = np.random.default_rng(3)
    B = rng.standard_normal((30, 60))
    C = np.vstack([B, rng.standard_normal((10, 30)) @ B])
    Z = SO.face_basis(C)
    Zs = sl.null_space(C)
    assert Z.shape == Zs.shape == (60, 30)
    np.testing.assert_allclose(Z.T @ Z, np.eye(30), atol=1e-12)
    np.testing.assert_allclose(C @ Z, 0.0, atol=1e-11)
    np.testing.assert_allclose(Z @ Z.T, Zs @ Zs.T, atol=1e-11)


def test_piqps_capped_first_attempts_are_counted(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """``piqp_first_capped``: the first PIQP attempts that stopped at PIQP_FIRST_MAX_ITER, apart from the
    retries (a first attempt may also stop short of it, e.g. PIQP's own stall test).  Stage I at N = 30
    with PIQP_EPS unreachable (1e-16) and a first attempt of 5 iterations: every retry's first attempt
    capped; as packaged, at most the retries.  (Here, not in
    test_banded.py: that file was another session's.)  Seen failing with the counter left at 0."""
    from kamambare.optimise import banded_sqp
    from kamambare.optimise.banded_sqp import solve_coupled_banded

    problem, load = _stage_one(30)
    with monkeypatch.context() as mp:
        mp.setattr(banded_sqp, "PIQP_EPS", 1e-16)
        mp.setattr(banded_sqp, "PIQP_FIRST_MAX_ITER", 5)
        st = solve_coupled_banded(problem, load).fixed_point_info["sqp_stats"]
    assert st["piqp_retries"] >= 1 and st["piqp_first_capped"] == st["piqp_retries"], st
    problem, load = _stage_one(30)
    st = solve_coupled_banded(problem, load).fixed_point_info["sqp_stats"]
    assert st["piqp_first_capped"] <= st["piqp_retries"], st
