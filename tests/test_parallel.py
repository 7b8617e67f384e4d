"""Work on forked processes: the same results as in process, errors arrive whole."""

from __future__ import annotations

import os

import pytest

from kamambare.errors import InfeasibleError
from kamambare.parallel import fork_map, worker_count


def test_fork_map_gives_every_result_once_from_other_processes():
    tasks = [lambda k=k: (k * k, os.getpid()) for k in range(7)]
    got = dict(fork_map(tasks, jobs=2, order=[6, 5, 4, 3, 2, 1, 0]))
    assert sorted(got) == list(range(7))
    assert all(got[k][0] == k * k for k in got)
    if worker_count(7, 2) > 1:
        assert os.getpid() not in {pid for _, pid in got.values()}
    assert [k for k, _ in fork_map(tasks, jobs=1)] == list(range(7))  # in process, in order


def test_an_error_in_a_worker_is_raised_here_with_its_context():
    def bad():
        raise InfeasibleError("leg out of reach", leg=3, stage="II (l=4)")

    with pytest.raises(InfeasibleError) as e:
        list(fork_map([lambda: 1, bad, lambda: 2], jobs=2))
    assert e.value.context == {"leg": 3, "stage": "II (l=4)"} and "leg out of reach" in str(e.value)


def test_worker_count_is_at_most_one_per_task():
    assert worker_count(1, 8) == 1
    assert worker_count(5, 1) == 1
    assert 1 <= worker_count(5) <= 5


def test_no_processes_to_be_had_means_in_process_in_order(monkeypatch):
    import multiprocessing as mp

    class NoFork:
        def Pool(self, *a, **k):  # noqa: N802 - multiprocessing's name
            raise OSError("Resource temporarily unavailable")

    monkeypatch.setattr(mp, "get_context", lambda method: NoFork())
    tasks = [lambda k=k: (k, os.getpid()) for k in range(4)]
    got = list(fork_map(tasks, jobs=2, order=[3, 2, 1, 0]))
    assert [k for k, _ in got] == [3, 2, 1, 0] and all(pid == os.getpid() for _, (_, pid) in got)
