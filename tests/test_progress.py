"""The solvers report each iteration to a listener, and nothing when none is installed."""

from __future__ import annotations

from optimiser_swing import swing_problem

from kamambare import progress
from kamambare.mechanics.loads import SwingLoad
from kamambare.optimise.method import solve_stage


def test_each_iteration_of_either_method_reaches_the_listener():
    for J_m, method in ((1e-3, "fixed-point"), (5e-6, "coupled")):
        problem = swing_problem(J_m=J_m)
        heard: list = []
        with progress.listening(heard.append):
            sol = solve_stage(problem, SwingLoad(2), method=method)
        steps = [e for e in heard if isinstance(e, progress.SolverStep)]
        assert steps and all(e.stage == problem.name for e in steps)
        assert {e.method for e in steps} == {sol.method}
        assert [e.iteration for e in steps] == list(range(1, len(steps) + 1))
        assert steps[-1].residual == sol.residual_history[-1]
    assert progress._listener is None  # the block restored "nobody listens"
