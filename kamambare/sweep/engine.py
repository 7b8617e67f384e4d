"""Where a sweep's points run: Dask distributed, a LocalCluster on this machine or a real cluster.

* No address: a :class:`distributed.LocalCluster` on 127.0.0.1 only (no dashboard), worker
  *processes* with one thread each (the plans are Python and BLAS bound: threads would share
  one interpreter), :func:`local_worker_count` of them.  It is closed on every way out of
  :func:`dask_client` (the end, an error, Ctrl-C).
* ``--scheduler ADDRESS`` or ``DASK_SCHEDULER_ADDRESS``: a cluster started with
  ``dask scheduler`` and ``dask worker ADDRESS`` (kamambare installed on each worker, and the
  scenario's URDF at the same path); this process only submits and collects.

Points are sent in batches (:func:`batch_size`): Dask spends a few ms of scheduler work per
task, and on a small machine the scheduler shares the CPUs with the workers, so tasks of
one short plan each would be slower than a serial loop (measured here: ≈0.9× with 25 ms
tasks).  Unless ``batch`` is given, the first points go one per task to time a plan, and the
rest are batched so that a task lasts about :data:`TARGET_TASK_S`.

Points that pose some stages the same problem (a ``share`` group: the same values of every axis
that is not a stage's own key) go to the same task, whose memo plans each shared stage once
(:func:`kamambare.sweep.point.plan_batch`); a group is cut into chunks only for the load balance
(:func:`share_units`), so its task lasts about one plan plus its points' own stages.

A worker that dies loses nothing: the scheduler gives its tasks to another worker (Dask
stops after ``distributed.scheduler.allowed-failures`` deaths of the same task; those points
become ``error`` rows).
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import shutil
import signal
import tempfile
import threading
from typing import Any, Callable, Iterator, Sequence

from ..errors import InputError
from ..parallel import available_cpus
from .point import PointTask, plan_batch

#: A task (a batch of points) should take about this long [s]: far above the scheduler's few
#: ms a task, short enough that a killed worker loses little and the progress stays live.
TARGET_TASK_S = 2.0
#: At least this many tasks per worker (when there are enough points): the load balances.
TASKS_PER_WORKER = 4
#: At most this many points of a share group in one task: a bigger group is cut (its shared stages
#: planned once a chunk, ≥ 15/16 of the reuse), so that a task stays within a few plans' time and
#: a stopped or lost task loses little.
UNIT_MAX = 16

Row = dict[str, Any]
OnRow = Callable[[Row, "str | None"], None]


def local_worker_count(cpus: int | None = None) -> int:
    """Worker processes of the LocalCluster: one per CPU available, less one for this process
    (the scheduler, the client, the table) when there are more than 2 CPUs.  On 2 CPUs both
    work: with batched tasks the scheduler is idle nearly all the time, and leaving a CPU to
    it would halve the throughput."""
    cpus = available_cpus() if cpus is None else cpus
    return max(1, cpus - 1) if cpus > 2 else max(1, cpus)


def batch_size(t_plan_s: float, n_left: int, n_workers: int) -> int:
    """Points per task from the measured time of a plan [s]: about TARGET_TASK_S a task, but
    no fewer than TASKS_PER_WORKER tasks a worker, and at least one point."""
    by_time = math.ceil(TARGET_TASK_S / max(t_plan_s, 1e-3))
    by_balance = math.ceil(n_left / (TASKS_PER_WORKER * max(n_workers, 1)))
    return max(1, min(by_time, by_balance))


def scheduler_address(flag: str | None) -> str | None:
    """``--scheduler`` if given, else ``DASK_SCHEDULER_ADDRESS``, else None (a LocalCluster)."""
    return flag or os.environ.get("DASK_SCHEDULER_ADDRESS") or None


@contextlib.contextmanager
def dask_client(address: str | None, workers: int | None = None) -> Iterator[Any]:
    """A connected :class:`distributed.Client`; a LocalCluster of ``workers`` (default
    :func:`local_worker_count`) processes when ``address`` is None.  Everything started here
    is stopped when the block is left, however it is left."""
    import dask
    from distributed import Client, LocalCluster

    if address:
        try:
            client = Client(address, timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise InputError(f"cannot reach the Dask scheduler at {address}: {exc}") from None
        try:
            yield client
        finally:
            client.close()
        return
    n = local_worker_count() if workers is None else workers
    if n < 1:
        raise InputError(f"--workers must be at least 1, got {n}")
    # The workers are started with SIGINT ignored (inherited through their exec): Ctrl-C reaches
    # the whole process group, and it is this process that stops them (closing the cluster),
    # without a KeyboardInterrupt traceback from each worker.  Their logs at CRITICAL only: on a
    # Ctrl-C a worker's heartbeat can meet the scheduler already closed, and distributed logs that
    # at ERROR with a traceback (seen once in CI on test_ctrl_c_leaves_a_consistent_table_…); what
    # a sweep must report reaches this process anyway (a point's error in its row, a lost worker
    # as the future's exception).
    main = threading.current_thread() is threading.main_thread()
    # The scheduler's and the workers' workspaces (spill and lock files: every Dask server makes one
    # under temporary-directory) in a directory of this cluster's own, removed with it: under the
    # temporary directory itself Dask left dask-scratch-space/ and its lock files behind, and each
    # worker's dirlock after Ctrl-C
    scratch = tempfile.mkdtemp(prefix="kamambare-dask-")
    with contextlib.ExitStack() as stack:
        stack.callback(shutil.rmtree, scratch, ignore_errors=True)
        stack.enter_context(dask.config.set({"temporary-directory": scratch}))
        saved = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
        try:
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                                   scheduler_port=0, dashboard_address=None, silence_logs=logging.CRITICAL)
        finally:
            if main:
                signal.signal(signal.SIGINT, saved)
        try:
            client = Client(cluster)
            try:
                yield client
            finally:
                client.close()
        finally:
            cluster.close()


def n_workers_of(client: Any) -> int:
    return max(1, len(client.scheduler_info(n_workers=-1).get("workers", {})))


def share_units(tasks: Sequence[PointTask], n_workers: int) -> list[list[PointTask]]:
    """The points cut into *units*, each planned in one task: the points of a ``share`` group
    (they pose some stages the same problem: their task's memo plans those once) together, in
    near-equal chunks of at most ``min(ceil(len(tasks) / n_workers), UNIT_MAX)`` points (every
    worker has work: a group is cut for that, not for a finer balance, since each chunk plans the
    shared stages again); a point without a group, or with ``reuse`` off, is a unit of its own.
    Groups in the order of their first point, points in their order."""
    groups: dict[str, list[PointTask]] = {}
    units: list[list[PointTask]] = []
    for t in tasks:
        if t.reuse and t.share:
            if t.share not in groups:
                groups[t.share] = []
                units.append(groups[t.share])  # (filled as the points come)
            groups[t.share].append(t)
        else:
            units.append([t])
    cap = max(1, min(math.ceil(len(tasks) / max(n_workers, 1)), UNIT_MAX))
    out: list[list[PointTask]] = []
    for u in units:
        k = math.ceil(len(u) / cap)  # chunks, of near-equal sizes
        out.extend(u[j * len(u) // k:(j + 1) * len(u) // k] for j in range(k))
    return out


def pack(units: Sequence[list[PointTask]], size: int) -> list[list[PointTask]]:
    """Units packed in order into tasks of about ``size`` points: a unit is never cut, and
    units are joined while the task stays within ``size``."""
    tasks: list[list[PointTask]] = []
    cur: list[PointTask] = []
    for u in units:
        if cur and len(cur) + len(u) > size:
            tasks.append(cur)
            cur = []
        cur = cur + u
        if len(cur) >= size:
            tasks.append(cur)
            cur = []
    if cur:
        tasks.append(cur)
    return tasks


def run_points(client: Any, tasks: Sequence[PointTask], on_row: OnRow, batch: int | None = None,
               on_batch: Callable[[int], None] | None = None) -> None:
    """Plan ``tasks`` on the cluster; ``on_row(row, plan_text)`` is called here, in this
    process, as each point finishes (in no particular order; a task's rows when it ends).
    ``on_batch(size)`` is told the batch size once it is chosen.

    Points of the same ``share`` group (and ``reuse``) go to the same task
    (:func:`share_units`), whose memo plans their shared stages once.  ``batch`` B: B points a
    task, cut from the points in group order."""
    from distributed import as_completed

    if batch is not None and batch < 1:
        raise InputError(f"--batch must be at least 1, got {batch}")
    workers = n_workers_of(client)
    units = share_units(tasks, workers)
    ac = as_completed()
    batches: dict[str, list[PointTask]] = {}

    def submit(group: list[PointTask]) -> None:
        fut = client.submit(plan_batch, group, pure=False)
        batches[fut.key] = group
        ac.add(fut)

    def submit_rest(size: int) -> None:
        nonlocal units
        if on_batch is not None:
            on_batch(size)
        for group in pack(units, size):
            submit(group)
        units = []

    if batch is None:
        for u in units[:workers]:  # a unit a task: they time a plan
            submit(u)
        units = units[workers:]
        if not batches and units:
            submit_rest(1)
    else:
        flat = [t for u in units for t in u]
        units = [flat[k:k + batch] for k in range(0, len(flat), batch)]
        submit_rest(batch)
    try:
        for fut in ac:
            group = batches.pop(fut.key)
            try:
                out = fut.result()
            except Exception as exc:  # noqa: BLE001 - the task itself failed (e.g. its worker died too often)
                out = [({"point": t.index, "point_id": t.point_id, "status": "error",
                         "message": f"task failed on the cluster: {type(exc).__name__}: {exc}"}, None)
                       for t in group]
            fut.release()
            for row, text in out:
                on_row(row, text)
            if units:
                t_plan = min(r.get("planning_s", TARGET_TASK_S) for r, _ in out)
                submit_rest(batch_size(t_plan, sum(len(u) for u in units), workers))
    finally:
        client.cancel(list(ac.futures), force=True) if ac.futures else None
