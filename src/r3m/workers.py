"""Local worker processes: the one pool that sweeps, the bench and the demo run their jobs in.

:func:`run_in_processes` calls a function in spawned processes (no fork after torch is
loaded) and yields each result as it arrives. Ctrl-C stops it at once: the queued calls are
cancelled and the workers, which ignore the terminal's SIGINT themselves, are terminated.
Every job run this way checkpoints or appends as it goes, so a terminated one loses at most
its work since the last checkpoint.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import multiprocessing
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any, TypeVar

from tqdm.auto import tqdm

__all__ = ["run_in_processes", "usable_cores"]

R = TypeVar("R")


def usable_cores() -> int:
    """The CPU cores this process may run on (its affinity where the OS reports one, else
    the machine's count): the default number of worker processes and of an audit's torch
    threads."""
    affinity = getattr(os, "sched_getaffinity", None)
    if affinity is not None:
        return max(1, len(affinity(0)))
    return os.cpu_count() or 1


def _die_with_parent() -> None:
    """On Linux, have the kernel send this worker SIGTERM when the process that started it
    dies, however it dies (SIGKILL included): an orphaned worker would go on with a run
    that the next ``r3m sweep`` of the folder wants to resume. Elsewhere nothing is set (the
    folder lock still keeps a second writer out)."""
    if not sys.platform.startswith("linux"):
        return

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    parent = multiprocessing.parent_process()
    if parent is not None and os.getppid() != parent.pid:  # it died before prctl
        os.kill(os.getpid(), signal.SIGTERM)


def _init_worker() -> None:
    """Worker initializer. Ctrl-C in a terminal reaches the whole process group; the main
    process stops the workers itself, so they ignore it. tqdm's bars in a worker share a
    thread lock, not its default multiprocessing one: a named semaphore that a terminated
    worker would leave behind for the resource tracker to report. A worker ends with the
    process that started it."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    tqdm.set_lock(threading.RLock())
    _die_with_parent()


def run_in_processes(
    fn: Callable[..., R], calls: Sequence[tuple[Any, ...]], workers: int
) -> Iterator[tuple[int, R]]:
    """``fn(*calls[i])`` for every ``i`` in ``workers`` spawned processes.

    Args:
        fn: a module-level function (spawned workers import it by name).
        calls: the argument tuples, picklable.
        workers: how many processes.

    Yields:
        ``(i, result)`` in the order the calls finish. An exception from ``fn`` is raised
        here. On any exception (Ctrl-C included), or when the caller stops reading, the
        queued calls are cancelled and the workers terminated before it propagates.
    """
    context = multiprocessing.get_context("spawn")
    before = set(multiprocessing.active_children())
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_init_worker)
    try:
        futures = {pool.submit(fn, *args): i for i, args in enumerate(calls)}
        for future in as_completed(futures):
            yield futures[future], future.result()
    except BaseException:
        started = set(multiprocessing.active_children()) - before
        for process in started:
            process.terminate()
        # the pool's manager thread finds its workers gone, fails the queued calls and
        # reaps the workers; shutdown waits for it, so none is left among the children
        pool.shutdown(cancel_futures=True)
        for process in started:
            process.join()
        raise
    pool.shutdown()
