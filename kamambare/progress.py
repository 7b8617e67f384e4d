"""Progress of long work: the solvers say where they are, whoever listens decides what to show.

A solver calls :func:`solver_step` once per iteration (the thesis's loop, an SQP step) and
:func:`stage_event` at the stage's milestones (a t_f extension, a second grid).  With no
listener installed (the library's default) each call costs one global lookup.  The command
line installs a listener (:func:`listening`) that prints a line at most every few seconds;
forked worker processes inherit it, and each writes its own lines.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import Callable, Iterator


@dataclass(frozen=True)
class SolverStep:
    """One iteration of a stage's solver.

    stage: the stage's name; method: "fixed-point" or "coupled-sqp"; iteration: 1-based;
    residual: the method's own convergence measure (‖T^k − T^(k−1)‖∞ [N m] for the fixed
    point, the step's largest change of a current [A] or an angle [rad] for the SQP).
    """

    stage: str
    method: str
    iteration: int
    residual: float


@dataclass(frozen=True)
class StageEvent:
    """A milestone of a stage: ``what`` in words (e.g. "t_f 40 s → 50 s: leg1_q3 at 3.7 A > 3.5 A")."""

    stage: str
    what: str


Listener = Callable[[SolverStep | StageEvent], None]
_listener: Listener | None = None


def solver_step(stage: str, method: str, iteration: int, residual: float) -> None:
    """Report one solver iteration (cheap when nobody listens)."""
    if _listener is not None:
        _listener(SolverStep(stage, method, iteration, float(residual)))


def stage_event(stage: str, what: str) -> None:
    """Report a stage's milestone."""
    if _listener is not None:
        _listener(StageEvent(stage, what))


@contextlib.contextmanager
def listening(listener: Listener | None) -> Iterator[None]:
    """Install ``listener`` for the duration of the block (None: nobody listens)."""
    global _listener
    saved, _listener = _listener, listener
    try:
        yield
    finally:
        _listener = saved
