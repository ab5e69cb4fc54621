"""The local process pool: results by call index, errors raised, no worker left behind."""

from __future__ import annotations

import multiprocessing
import operator
import subprocess
import sys
import time
from pathlib import Path

import pytest

from r3m.workers import run_in_processes

ROOT = Path(__file__).resolve().parent.parent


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


def _sleep_and_say(folder: str, index: int) -> None:
    import os
    import time
    from pathlib import Path

    Path(folder, f"{index}.pid").write_text(str(os.getpid()))
    time.sleep(120)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_workers_end_when_the_process_that_started_them_is_killed(tmp_path: Path) -> None:
    """SIGKILL to the main process (no cleanup runs in it): its workers end too, instead of
    going on with runs that the next sweep of the folder would resume."""
    script = (
        "import sys\n"
        "from r3m.workers import run_in_processes\n"
        "from tests.test_workers import _sleep_and_say\n"
        f"for _ in run_in_processes(_sleep_and_say, [({str(tmp_path)!r}, 0), "
        f"({str(tmp_path)!r}, 1)], 2):\n"
        "    pass\n"
    )
    # The killed process's resource tracker outlives it and reports the pool's queue
    # semaphores, which it then removes; its stderr goes to a file, not into pytest's output.
    with (tmp_path / "stderr.txt").open("w") as log:
        main = subprocess.Popen([sys.executable, "-c", script], cwd=ROOT, stderr=log)
        deadline = time.monotonic() + 60
        while len(list(tmp_path.glob("*.pid"))) < 2 and time.monotonic() < deadline:
            time.sleep(0.2)
        pids = [int(p.read_text()) for p in tmp_path.glob("*.pid")]
        assert len(pids) == 2
        main.kill()
        main.wait()
        deadline = time.monotonic() + 20
        while any(_alive(pid) for pid in pids) and time.monotonic() < deadline:
            time.sleep(0.2)
    assert not any(_alive(pid) for pid in pids)


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie, reaped by init soon, counts as ended)."""
    try:
        status = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    return status.split(")")[-1].split()[0] != "Z"
