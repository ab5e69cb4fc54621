"""The local process pool: results by call index, errors raised, no worker left behind."""

from __future__ import annotations

import multiprocessing
import operator

import pytest

from r3m.workers import run_in_processes


def test_every_call_once_by_index() -> None:
    calls = [(i, 10 * i) for i in range(5)]
    assert sorted(run_in_processes(operator.add, calls, 2)) == [(i, 11 * i) for i in range(5)]


def test_an_error_is_raised_and_the_workers_are_gone() -> None:
    before = set(multiprocessing.active_children())
    with pytest.raises(ZeroDivisionError):
        list(run_in_processes(operator.truediv, [(1, 1), (1, 0), (2, 1)], 2))
    assert set(multiprocessing.active_children()) == before


def test_stopping_early_terminates_the_workers() -> None:
    before = set(multiprocessing.active_children())
    results = run_in_processes(operator.add, [(i, i) for i in range(20)], 2)
    next(results)
    results.close()
    assert set(multiprocessing.active_children()) == before
