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


def stage_solved(stage: str) -> None:
    """Say that ``stage``'s solver has returned (a listener with a ``stage_done`` method
    stops reporting it as in progress)."""
    done = getattr(_listener, "stage_done", None)
    if done is not None:
        done(stage)


@contextlib.contextmanager
def listening(listener: Listener | None) -> Iterator[None]:
    """Install ``listener`` for the duration of the block (None: nobody listens)."""
    global _listener
    saved, _listener = _listener, listener
    try:
        yield
    finally:
        _listener = saved


class LineReporter:
    """The command line's listener: a line on ``write`` at least every ``interval_s`` while a
    stage is being solved, and one for every milestone.

    A line reads ``stage II (l=2): coupled-sqp, iteration 12, residual 3.1e-05`` (the
    residual's unit is the method's: see :class:`SolverStep`).  Iterations faster than
    ``interval_s`` are summed up in the next line; an iteration slower than it (a large N)
    is covered by a heartbeat thread that repeats the last known state with the time since
    the stage's first iteration, so the user hears something every ``interval_s`` whatever
    the solver does.  Forked worker processes inherit the reporter; each keeps its own state
    (keyed by process id) and its own heartbeat thread.  Nothing here writes to a terminal
    specially: the lines suit a log file as well as a terminal.
    """

    def __init__(self, write: Callable[[str], None], interval_s: float = 3.0,
                 clock: Callable[[], float] | None = None, heartbeat: bool = True) -> None:
        import threading
        import time

        self._write = write
        self.interval_s = float(interval_s)
        self._clock = clock or time.monotonic
        self._heartbeat = heartbeat
        self._threading = threading
        self._pid: int | None = None
        self._reset()

    def _reset(self) -> None:
        import os

        self._pid = os.getpid()
        self._lock = self._threading.Lock()
        self._last: dict[str, tuple[SolverStep, float]] = {}  # stage -> (last step, its first time)
        self._said = self._clock()
        self._stop = self._threading.Event()
        self._thread = None

    def _ensure_process(self) -> None:
        import os

        if self._pid != os.getpid():  # a forked worker: its own state, its own heartbeat
            self._reset()
        if self._heartbeat and self._thread is None:
            self._thread = self._threading.Thread(target=self._beat, name="kamambare-progress", daemon=True)
            self._thread.start()

    def __call__(self, event: SolverStep | StageEvent) -> None:
        self._ensure_process()
        now = self._clock()
        with self._lock:
            if isinstance(event, StageEvent):
                self._last.pop(event.stage, None)  # a new t_f: the iterations start again
                self._emit(f"stage {event.stage}: {event.what}", now)
                return
            first = self._last.get(event.stage, (event, now))[1] if event.iteration > 1 else now
            self._last[event.stage] = (event, first)
            if now - self._said >= self.interval_s:
                self._emit(self._describe(event, now - first), now)

    def _describe(self, e: SolverStep, elapsed: float) -> str:
        return (f"stage {e.stage}: {e.method}, iteration {e.iteration}, residual {e.residual:.3g}"
                f" ({elapsed:.1f} s on this stage)")

    def _emit(self, line: str, now: float) -> None:
        self._said = now
        try:
            self._write(line)
        except (OSError, ValueError):  # a closed stderr must not stop the solver
            pass

    def _beat(self) -> None:
        while not self._stop.wait(self.interval_s / 3):
            now = self._clock()
            with self._lock:
                if now - self._said < self.interval_s or not self._last:
                    continue
                stage, (e, first) = next(reversed(self._last.items()))
                self._emit(self._describe(e, now - first) + ", still working on it", now)

    def stage_done(self, stage: str) -> None:
        """Forget ``stage`` (its solver has returned): the heartbeat stops repeating it."""
        with self._lock:
            self._last.pop(stage, None)

    def close(self) -> None:
        """Stop this process's heartbeat thread."""
        self._stop.set()
