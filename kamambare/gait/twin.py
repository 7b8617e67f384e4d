"""Twin stages: a stage whose optimisation problem is another stage's, planned from that stage's
plans and proved by its own optimiser's tests, not assumed.

The mirror legs of the cycle (2 and 4, 1 and 3) swing from mirror stances to mirror grips, so the
swings II (l=2) / II (l=4), III (l=1) / III (l=3) and IV (l=1) / IV (l=3) pose their moving legs the
same problem up to a mirror map θ_b = S θ_a, S = diag(±1) (II's and IV's q1 turn ±0.4077 / ∓ rad; III's
problems are equal, S = I): the same start and target angles, windows, current bound, t_f, grid,
clearance rows, and a load with τ_b(S θ, S θ̇, S θ̈) = S τ_a(θ, θ̇, θ̈) (to ≈ 4e-16 relative); only their
holding legs differ.  Planned in full each twin pays its whole chain (the N/2 plan's smoothing
continuation, the N plan, the grid check's 2N plan); here the second plans from the first's.

* **Detection** (:func:`find_twins`), before anything is solved: from the problems as each stage
  poses them from its start (:meth:`kamambare.gait.swing.SwingStage.posed`), compared number by
  number within :data:`TWIN_TOL` under a sign map (:func:`problem_difference`) — N, t_f, the grid, the
  motor, V_max and the cap; per moving joint (the same joint of the leg, q1…q4, in the same order) its
  start, target, window ([θ̌, θ̂] ↦ [−θ̂, −θ̌] under s = −1), I_max and via-points; the clearance rows'
  lower bounds, ramp and columns — and the loads' torques and the clearance heights along a probe
  motion (:func:`load_difference`).  Stage names are not read.
* **Recording**: the first twin (the leader) is planned as any stage, and each of its optimiser's
  solves (:func:`kamambare.gait.stage._solve`: the N/2, N and 2N plans, every t_f the t_f rule tried)
  is kept with its problem and load (:func:`recording`).
* **Following**: the second twin's chain runs as any stage's — its own t_f rule, holding legs,
  limits, clearance and self-collision checks, grid check — but each optimiser solve takes the
  leader's solve of the same problem (the next recorded one whose problem matches, as above, and
  whose load gives the same torques and heights along the leader's solution under the map) and proves
  it: the stage's own banded SQP, on its own problem and load, is started at the candidate's currents
  mapped onto its joints, W = W_a S (its own ZOH gives θ, θ̇ from its own start), and may solve
  :data:`VERIFY_SUBPROBLEMS` subproblems (:func:`verify`).  It is taken only where that SQP stops by its
  own tests (the step ≤ its step tolerance, or the first-order KKT error ≤ KKT_TOL — its own
  multipliers, its own load with derivatives, every bound and row its own) within
  :data:`VERIFY_MOVE_A` of the candidate and with its Joule loss within :data:`VERIFY_JOULE_REL`; under a
  drive model at the smoothing speed the leader was accepted at, whose own smoothing test (the exact
  switching model's loss of the same motion) must pass too; under the ideal drive with §6.4's check run
  on its own problem where the scenario's method asks for it.  Anything else — no matching solve,
  another method, a load or a clearance that differs, an SQP that moves on — rejects the twin
  (:class:`TwinRejected`), and the stage is planned cold, as if it had none
  (:func:`kamambare.gait.planner._plan_twin`).

The follower's record (``StageResult.twin``, results.json's ``twin``) lists every verified solve; its
``iterations`` are its own SQP's (1 on the default cycle's twins).  A twin's N/2 plan is its leader's:
where the cold N/2 solves of two twins land on different KKT points of the same problem (the packaged
default's IV (l=3): 0.244937 J against IV (l=1)'s 0.244163 J, +0.32 %, round-off choosing the route),
its grid record's ``half_estimate`` is now its leader's figure (docs/speed.md, *Session 12: mirror*).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..optimise.qp import StageProblem
from ..optimise.solution import StageSolution

#: Posed data of twins agree within this, relative to max(1, |x|) (the mirror legs': ≈ 4e-16; the
#: load's torques relative to their largest magnitude along the motion).
TWIN_TOL = 1e-12
#: The follower's own SQP from the candidate may solve this many subproblems (take one step) before it
#: must have stopped: its step and KKT tests at the candidate need the multipliers of a subproblem, and
#: where the first subproblem's point is PIQP's (no active set yet) the test after the step it takes
#: (≈ 1e-7 A on swing IV (l=3) of the default at N = 20) is the SNOPT-like one with that subproblem's
#: multipliers (banded_sqp.HELD_KKT_TEST), the one its leader stopped by.
VERIFY_SUBPROBLEMS = 2
#: ... and it must stop within this of the candidate: the largest current change [A] (the SQP's own
#: KKT tolerance, banded_sqp.KKT_TOL, is 1e-6) and the Joule loss's relative change.
VERIFY_MOVE_A = 1e-6
VERIFY_JOULE_REL = 1e-10


class TwinRejected(Exception):
    """A twin's candidate did not pass the stage's own tests, or no recorded solve fits: the stage is
    then planned cold (not an error of the plan)."""


@dataclass
class Solved:
    """One optimiser solve of a leader: its problem, load, the method it was asked for, the solution."""

    problem: StageProblem
    load: Any
    method: str
    sol: StageSolution


def _close(a: Any, b: Any, tol: float = TWIN_TOL) -> bool:
    """Whether two arrays agree within ``tol`` relative to max(1, |b|), infinities equal."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape:
        return False
    fin = np.isfinite(b)
    if not np.array_equal(np.isfinite(a), fin) or not np.array_equal(a[~fin], b[~fin]):
        return False
    return bool(np.all(np.abs(a[fin] - b[fin]) <= tol * np.maximum(1.0, np.abs(b[fin]))))


def _close_or_none(a: float | None, b: float | None) -> bool:
    """Both None, or both given and :func:`_close` (an optional limit: V_max, the total current cap)."""
    return a is None and b is None or (a is not None and b is not None and _close(a, b))


def _joint(name: str) -> str:
    """The joint of its leg ("leg2_q1" → "q1")."""
    return name.rsplit("_", 1)[-1]


def _joint_signs(ja: Any, jb: Any) -> list[float]:
    """The signs s (+1 first) with which joint ``jb``'s data are joint ``ja``'s mapped by θ ↦ s θ: start,
    target, window ([θ̌, θ̂] ↦ [−θ̂, −θ̌] for s = −1), via-points; its I_max the same."""
    out = []
    if not _close(ja.I_max, jb.I_max) or [k for k, _ in ja.via_points] != [k for k, _ in jb.via_points]:
        return out
    for sgn in (1.0, -1.0):
        lo, hi = (ja.theta_min, ja.theta_max) if sgn > 0 else (-ja.theta_max, -ja.theta_min)
        if _close([sgn * ja.theta0, sgn * ja.theta_target, lo, hi, *(sgn * v for _, v in ja.via_points)],
                  [jb.theta0, jb.theta_target, jb.theta_min, jb.theta_max, *(v for _, v in jb.via_points)]):
            out.append(sgn)
    return out


def problem_difference(a: StageProblem, b: StageProblem) -> tuple[list[list[float]], str | None]:
    """(per moving joint the signs s that map ``a``'s joint onto ``b``'s, θ_b = s θ_a — :func:`_joint_signs` —,
    the first datum in which the problems differ beyond :data:`TWIN_TOL` under every such map, or None):
    the moving joints' specs in order, t_f, N, the grid, motor, limits and the clearance rows' bounds.
    A mirror leg's q1 is such a map with s = −1 (the swings II (l=2) and (l=4) turn it ±0.4077 rad)."""
    if a.N != b.N:
        return [], f"N {a.N} against {b.N}"
    if not _close(a.t_f, b.t_f):
        return [], f"t_f {a.t_f:g} against {b.t_f:g} s"
    if a.grid.to_list() != b.grid.to_list():
        return [], "the time grid"
    if a.motor != b.motor or not _close(a.r, b.r):
        return [], "the motor"
    if not _close_or_none(a.V_max, b.V_max):
        return [], "V_max"
    if not _close_or_none(a.total_current_cap, b.total_current_cap):
        return [], "the total current cap"
    if [_joint(j.name) for j in a.joints] != [_joint(j.name) for j in b.joints]:
        return [], "the moving joints"
    signs = []
    for ja, jb in zip(a.joints, b.joints):
        signs.append(_joint_signs(ja, jb))
        if not signs[-1]:
            return [], f"joint {_joint(ja.name)}'s start, target, window, I_max or via-points"
    if len(a.path_constraints) != len(b.path_constraints):
        return [], "the path constraints"
    for pa, pb in zip(a.path_constraints, b.path_constraints):
        if type(pa) is not type(pb) or getattr(pa, "columns", None) != getattr(pb, "columns", None) \
                or getattr(pa, "ramp", None) != getattr(pb, "ramp", None) \
                or not _close(getattr(pa, "lower", np.nan), getattr(pb, "lower", np.nan)):
            return [], "the clearance rows"
    return signs, None


def load_difference(la: Any, lb: Any, pa: StageProblem, pb: StageProblem, S: np.ndarray, theta: np.ndarray,
                    dtheta: np.ndarray, ddtheta: np.ndarray) -> str | None:
    """Whether ``b``'s load and clearance rows are ``a``'s under the map θ_b = S θ_a (S (n,) of ±1) along
    ``a``'s motion (θ, θ̇, θ̈) (M, n): τ_b(S θ, S θ̇, S θ̈) = S τ_a(θ, θ̇, θ̈) within :data:`TWIN_TOL` of the
    largest |τ| [N m], h_b(S θ) = h_a(θ) [m]; None, or what differs."""
    ta = S * np.asarray(la.torques(theta, dtheta, ddtheta))
    tb = np.asarray(lb.torques(S * theta, S * dtheta, S * ddtheta))
    scale = max(1.0, float(np.max(np.abs(ta)))) if ta.size else 1.0
    if ta.shape != tb.shape or not np.all(np.abs(ta - tb) <= TWIN_TOL * scale):
        return "the load's torques"
    for ra, rb in zip(pa.path_constraints, pb.path_constraints):
        cols = list(getattr(rb, "columns", range(theta.shape[1])))
        if not _close(ra.values(theta[:, cols])[0], rb.values((S * theta)[:, cols])[0]):
            return "the clearance heights"
    return None


def twin_map(a: tuple[StageProblem, Any], b: tuple[StageProblem, Any], theta: np.ndarray, dtheta: np.ndarray,
             ddtheta: np.ndarray) -> tuple[np.ndarray | None, str]:
    """(S, "") with θ_b = S θ_a the map under which stage ``b``'s posed (problem, load) is ``a``'s
    (:func:`problem_difference`, then :func:`load_difference` along ``a``'s motion (θ, θ̇, θ̈); of several
    sign choices the first that passes, +1 first), or (None, what differs)."""
    signs, why = problem_difference(a[0], b[0])
    if why is not None:
        return None, why
    for choice in itertools.product(*signs):
        S = np.array(choice)
        why = load_difference(a[1], b[1], a[0], b[0], S, theta, dtheta, ddtheta)
        if why is None:
            return S, ""
    return None, str(why)


def probe_motion(problem: StageProblem, samples: int = 9) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A motion to compare loads along before anything is solved: each joint from its start to its
    target on s(t) = 3t² − 2t³ plus a sine, at ``samples`` instants of a unit time (θ [rad], θ̇, θ̈)."""
    t = np.linspace(0.0, 1.0, samples)[:, None]
    th0 = np.array([j.theta0 for j in problem.joints])
    span = np.array([j.theta_target for j in problem.joints]) - th0
    wig = 0.1 * np.arange(1, len(th0) + 1)
    theta = th0 + span * (3 * t**2 - 2 * t**3) + wig * np.sin(np.pi * t)
    dtheta = span * (6 * t - 6 * t**2) + wig * np.pi * np.cos(np.pi * t)
    ddtheta = span * (6 - 12 * t) - wig * np.pi**2 * np.sin(np.pi * t)
    return theta, dtheta, ddtheta


def find_twins(posed: list[tuple[StageProblem, Any] | None]) -> dict[int, int]:
    """{follower index: leader index}: each stage whose posed (problem, load) — None for a stage that
    poses none (a support stage, a pair of swings) — is an earlier stage's under a map of
    :func:`twin_map` along :func:`probe_motion`; the leader is the first such stage, itself no follower."""
    out: dict[int, int] = {}
    leaders: list[int] = []
    for k, pk in enumerate(posed):
        if pk is None:
            continue
        for j in leaders:
            pj = posed[j]
            assert pj is not None
            if twin_map(pj, pk, *probe_motion(pj[0]))[0] is not None:
                out[k] = j
                break
        else:
            leaders.append(k)
    return out


# --------------------------------------------------------------------------- recording and following

_RECORD: ContextVar[list[Solved] | None] = ContextVar("kamambare_twin_record", default=None)


@contextmanager
def recording() -> Iterator[list[Solved]]:
    """Within the block every optimiser solve of a stage (:func:`record`) is kept in the yielded list."""
    solved: list[Solved] = []
    token = _RECORD.set(solved)
    try:
        yield solved
    finally:
        _RECORD.reset(token)


def record(problem: StageProblem, load: Any, method: str, sol: StageSolution) -> None:
    """Keep a solve within :func:`recording` (else nothing)."""
    solved = _RECORD.get()
    if solved is not None:
        solved.append(Solved(problem, load, method, sol))


@dataclass
class Follower:
    """A twin's chain in progress: the leader's solves not yet taken, and what was verified."""

    leader: str
    solved: list[Solved]
    log: list[dict[str, Any]] = field(default_factory=list)

    def take(self, problem: StageProblem, load: Any, method: str) -> tuple[Solved, np.ndarray]:
        """(the first recorded solve of this problem by ``method`` — data and load under a map θ = S θ_leader
        checked along the leader's solution, :func:`twin_map` —, S); it and those before it are used up.
        TwinRejected where none fits."""
        for i, cand in enumerate(self.solved):
            if cand.method != method or problem_difference(cand.problem, problem)[1] is not None:
                continue
            s = cand.sol
            S, why = twin_map((cand.problem, cand.load), (problem, load), s.theta[1:], s.dtheta[1:], s.ddtheta)
            if S is None:
                raise TwinRejected(f"{why} differ at {self.leader}'s solution (N = {problem.N})")
            del self.solved[:i + 1]
            return cand, S
        raise TwinRejected(f"{self.leader} solved no problem equal to this one (N = {problem.N}, "
                           f"t_f = {problem.t_f:g} s)")

    def record(self) -> dict[str, Any]:
        """results.json's ``twin``: the leader's name and every verified solve."""
        return {"of": self.leader, "plans": list(self.log),
                "what": ("planned from the twin stage's plans (the same moving-leg problem under the joint signs "
                         "joint_signs, detected from the posed data), each verified by this stage's own SQP "
                         "started at it, which stopped there by its own step / first-order KKT test "
                         "(kamambare.gait.twin)")}


_FOLLOW: ContextVar[Follower | None] = ContextVar("kamambare_twin_follow", default=None)


@contextmanager
def following(leader: str, solved: list[Solved]) -> Iterator[Follower]:
    """Within the block the stage's optimiser solves are the leader's ``solved``, verified
    (:func:`solve_following`); nothing is recorded."""
    f = Follower(leader, list(solved))
    t_follow, t_record = _FOLLOW.set(f), _RECORD.set(None)
    try:
        yield f
    finally:
        _FOLLOW.reset(t_follow)
        _RECORD.reset(t_record)


def follower() -> Follower | None:
    """The twin being followed in this context (None: plan as usual)."""
    return _FOLLOW.get()


def verify(problem: StageProblem, load: Any, cand: Solved, S: np.ndarray, method: str, drive: Any,
           formulation: str, leader: str) -> tuple[StageSolution, dict[str, Any]]:
    """The stage's own solve of ``problem`` from the candidate ``cand`` (:class:`Solved`, of the same
    problem under θ = S θ_leader): its banded SQP started at the candidate's currents mapped onto its
    joints, W = W_leader S [A] (a torque flips with its joint's sign), :data:`VERIFY_SUBPROBLEMS` subproblems
    at most (module text).  Under
    a drive model (``drive`` not None) the continuation's solve at the leader's accepted smoothing speed
    with its own smoothing test; with the ideal drive ``method`` ("coupled", or "auto": §6.4's check on
    this problem first, which must fail, as it did for the leader's coupled plan).  Returns (the
    solution, the log entry) or raises TwinRejected."""
    from ..optimise.banded_sqp import solve_coupled_banded
    from ..optimise.fixed_point import build, start_check
    from ..optimise.method import attach_start_check, feasible_start
    from .drive_solve import _continuation

    s = cand.sol
    W = np.asarray(s.w, float) * S
    if not s.converged or s.method != "coupled-sqp" or s.fixed_point_energy is not None:
        raise TwinRejected(f"{leader}'s plan at N = {problem.N} is not a converged coupled-SQP plan")
    if drive is not None:
        info = getattr(s, "drive_info", None) or {}
        omega = info.get("smoothing_speed_rad_s")
        if omega is None:
            raise TwinRejected(f"{leader}'s plan at N = {problem.N} has no accepted smoothing speed")
        sol = _continuation(problem, load, drive, None, W, [float(omega)], max_iterations=VERIFY_SUBPROBLEMS,
                            origin=f"its twin {leader}'s plan (to verify it)")
        stop = sol.drive_info["continuation"][-1]["stop"]  # type: ignore[attr-defined]
    else:
        if formulation != "banded" or method not in ("coupled", "auto"):
            raise TwinRejected(f"method {method!r} / formulation {formulation!r}: only the banded coupled SQP "
                               "is verified")
        built = build(problem, formulation)
        check = start_check(problem, load, built) if method == "auto" else None
        if check is not None and check.contracting:  # (the scenario's method would run the fixed point)
            raise TwinRejected(f"§6.4's check holds at N = {problem.N}: the fixed point plans it")
        W0 = feasible_start(problem, built, W)
        if W0 is None:
            raise TwinRejected(f"{leader}'s currents meet no point of this stage's linear constraints")
        sol = solve_coupled_banded(problem, load, W0, max_iterations=VERIFY_SUBPROBLEMS, stage=built)
        stop = sol.notes[-1] if sol.notes else ""
        if check is not None and sol.converged:
            attach_start_check(sol, check)
    moved = float(np.max(np.abs(sol.w - W))) if sol.w.shape == W.shape else float("inf")
    e_own, e_twin = float(sol.energy.joule_J), float(s.energy.joule_J)
    if not (sol.converged and moved <= VERIFY_MOVE_A and abs(e_own - e_twin) <= VERIFY_JOULE_REL * abs(e_twin)):
        raise TwinRejected(f"this stage's own SQP did not stop at {leader}'s plan at N = {problem.N} "
                           f"({stop or 'not converged'}; W moved {moved:.3g} A, the Joule loss "
                           f"{e_own / e_twin - 1:+.2g} relative)")
    sol.notes.append(f"twin: {leader}'s plan at N = {problem.N} verified by this stage's own SQP ({stop})")
    entry = {"N": int(problem.N), "t_f": float(problem.t_f), "sqp_iterations": int(sol.iterations), "stop": stop,
             "joule_J": float(sol.energy.joule_J), "twin_joule_J": float(s.energy.joule_J),
             "twin_sqp_iterations": int(s.iterations), "max_current_change_A": moved,
             "joint_signs": [int(x) for x in S]}
    return sol, entry


def solve_following(f: Follower, problem: StageProblem, load: Any, method: str, drive: Any,
                    formulation: str) -> StageSolution:
    """The follower's solve of ``problem``: the leader's matching solve, verified (:func:`verify`)."""
    cand, S = f.take(problem, load, method)
    sol, entry = verify(problem, load, cand, S, method, drive, formulation, f.leader)
    f.log.append(entry)
    return sol
