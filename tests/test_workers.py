"""The local process pool: results by call index, errors raised, no worker left behind."""

from __future__ import annotations

import multiprocessing
import operator

import pytest

from r3m.workers import run_in_processes


def test_every_call_once_by_index() -> None:
    calls = [(i, 10 * i) for i in range(5)]
    assert sorted(run_in_processes(operator.add, calls, 2)) == [(i, 11 * i) for i in range(5)]


def test_an_error_or_an_early_stop_leaves_no_worker() -> None:
    """Repeated: the pool's own thread reaps the terminated workers too, and a check made
    before it has finished would see a worker still listed."""
    before = set(multiprocessing.active_children())
    for _ in range(10):
        with pytest.raises(ZeroDivisionError):
            list(run_in_processes(operator.truediv, [(1, 1), (1, 0), (2, 1)], 2))
        assert set(multiprocessing.active_children()) == before
        results = run_in_processes(operator.add, [(i, i) for i in range(20)], 2)
        next(results)
        results.close()
        assert set(multiprocessing.active_children()) == before
