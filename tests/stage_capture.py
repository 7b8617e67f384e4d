"""A stage's problem as the planner poses it: the planner runs until it calls the solver, and
the call's arguments are kept (the plan stops there)."""

from __future__ import annotations

import re
from collections.abc import Callable
from typing import Any

import pytest


class _Captured(Exception):
    pass


def capture(module: Any, name: str, run: Callable[[], Any]) -> tuple[Any, ...]:
    """The positional arguments of the first call of ``module.name`` while ``run()`` plans."""
    real = getattr(module, name)
    got: dict[str, tuple[Any, ...]] = {}

    def grab(*args: Any, **kw: Any) -> None:
        got["args"] = args
        raise _Captured

    setattr(module, name, grab)
    try:
        with pytest.raises(_Captured):
            run()
    finally:
        setattr(module, name, real)
    return got["args"]


def stage_one_at(N: int) -> tuple[Any, Any]:
    """(problem, load) of stage I of the default cycle (grasp contact) at ``N`` intervals."""
    from ideal_drive import ideal_drive_text

    import kamambare.gait.stage as stage_mod
    from kamambare.gait import plan_cycle
    from kamambare.gait.scenario import parse_scenario

    text = re.sub(r"(?m)^N = \d+", f"N = {N}", ideal_drive_text(), count=1)
    problem, load = capture(stage_mod, "solve_stage", lambda: plan_cycle(parse_scenario(text), jobs=1))[:2]
    return problem, load
