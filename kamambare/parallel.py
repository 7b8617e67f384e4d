"""Independent pieces of work on forked worker processes (the stages of a cycle, the figures).

The tasks are closures set before the workers fork, which inherit them: nothing is
pickled on the way in, only each task's result (and an error, with its context) on
the way back.  Where processes cannot be forked (not Linux) everything runs here,
in order.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
from typing import Callable, Iterator, Sequence, TypeVar

T = TypeVar("T")

#: The tasks of the running :func:`fork_map`, inherited by its forked workers.
_TASKS: Sequence[Callable[[], object]] | None = None


def available_cpus() -> int:
    """The CPUs this process may run on (its affinity mask, not the machine's count)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def worker_count(n_tasks: int, jobs: int | None = None) -> int:
    """How many processes run ``n_tasks``: ``jobs`` (default the CPUs available), at most
    one per task; 1 where processes cannot be forked."""
    out = max(1, min(available_cpus() if jobs is None else int(jobs), n_tasks))
    if out > 1 and "fork" not in mp.get_all_start_methods():  # pragma: no cover - not Linux
        out = 1
    return out


def _quiet_interrupt() -> None:
    # Ctrl-C reaches the whole process group: the parent stops the pool (and says so);
    # the workers, terminated by it, need not print their own KeyboardInterrupt
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # the parent's own SIGTERM/SIGHUP handlers (the CLI's clean-up) are not the workers':
    # the pool ends them with SIGTERM, which must simply end them
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGHUP, signal.SIG_DFL)
    _die_with_parent()
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _ENDING)  # blocked by fork_map around the fork


#: The signals that end a command; blocked while the pool forks (see :func:`fork_map`).
_ENDING = {signal.SIGINT, signal.SIGTERM, signal.SIGHUP}


def _die_with_parent() -> None:
    """Linux: this process gets SIGKILL when its parent dies, however it dies (even SIGKILL),
    so that no worker outlives the command."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        PR_SET_PDEATHSIG = 1
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        pass


def _run(k: int) -> tuple[int, object]:
    return k, _TASKS[k]()  # type: ignore[index]


def fork_map(tasks: Sequence[Callable[[], T]], jobs: int | None = None,
             order: Sequence[int] | None = None) -> Iterator[tuple[int, T]]:
    """Run ``tasks`` (callables without arguments) on ``worker_count`` processes; yield
    (index, result) as each finishes, started in ``order`` (default: as given).  With one
    worker they run in this process, in order.  A task's exception is raised here."""
    global _TASKS
    order = list(range(len(tasks))) if order is None else list(order)
    n = worker_count(len(tasks), jobs)
    if n == 1:
        for k in order:
            yield k, tasks[k]()
        return
    _TASKS = tasks
    try:
        # A signal that lands while the pool forks would run its handler inside an at-fork
        # callback (logging's lock release), where Python ignores the KeyboardInterrupt and
        # the plan goes on: hold the ending signals until the workers exist, then take them
        # here.  The workers start with them blocked and unblock them once their own
        # handlers are set.
        saved_mask = signal.pthread_sigmask(signal.SIG_BLOCK, _ENDING)
        try:
            pool = mp.get_context("fork").Pool(n, initializer=_quiet_interrupt)
        except OSError:  # no processes to be had (a limit on them, no memory): here, in order
            signal.pthread_sigmask(signal.SIG_SETMASK, saved_mask)
            for k in order:
                yield k, tasks[k]()
            return
        except BaseException:
            signal.pthread_sigmask(signal.SIG_SETMASK, saved_mask)
            raise
        with pool:  # (entered first: a pending Ctrl-C, raised as the mask lifts, ends the pool)
            signal.pthread_sigmask(signal.SIG_SETMASK, saved_mask)
            for k, value in pool.imap_unordered(_run, order):
                yield k, value  # type: ignore[misc]
    finally:
        _TASKS = None
