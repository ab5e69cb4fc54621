"""r3m sweep on a multi-node Ray cluster built on this machine (``ray.cluster_utils.Cluster``,
as Ray's own tests build one): a node removed mid-run and another added, and the head's
worker process killed mid-run; every run finishes with the metrics of a local sweep."""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest
from tests.sweep.test_sweep import BASE

from r3m.errors import InputError
from r3m.sweep.grid import expand
from r3m.sweep.runner import _check_shared_folder, _visible_here, run_sweep

ray = pytest.importorskip("ray")
cluster_utils = pytest.importorskip("ray.cluster_utils")
psutil = pytest.importorskip("psutil")

SPEC = {"name": "cluster", "retries": 1, "base": {**BASE, "timesteps": 2048},
        "grids": [{"loss": "r3m", "lam": 0.5, "seed": [0, 1, 2]}]}  # fmt: skip


def _metrics(folder: Path) -> dict[str, str]:
    return {p.parent.name: p.read_text() for p in sorted(folder.glob("runs/*/metrics.jsonl"))}


@pytest.fixture(scope="module")
def local(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    out = tmp_path_factory.mktemp("local")
    rows = run_sweep(expand(SPEC), out, workers=2, progress=False)
    assert all(r["status"] == "finished" for r in rows)
    return _metrics(out)


@pytest.fixture
def cluster() -> Iterator[Any]:
    made = cluster_utils.Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
    made.add_node(num_cpus=1)
    made.wait_for_nodes()
    yield made
    made.shutdown()


def _sweep_in_thread(out: Path, address: str) -> tuple[threading.Thread, dict[str, Any]]:
    result: dict[str, Any] = {}

    def run() -> None:
        result["rows"] = run_sweep(expand(SPEC), out, use_ray=True, ray_address=address)

    thread = threading.Thread(target=run)
    thread.start()
    return thread, result


def _wait_for_a_checkpoint(out: Path, limit: float = 240) -> None:
    deadline = time.time() + limit
    while not list(out.glob("runs/*/checkpoints/stage-*")):
        assert time.time() < deadline, "no run reached a checkpoint"
        time.sleep(0.1)


def test_a_lost_node_costs_only_its_runs_in_flight(
    cluster: Any, local: dict[str, str], tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    worker = next(n for n in cluster.list_all_nodes() if n is not cluster.head_node)
    thread, result = _sweep_in_thread(tmp_path, cluster.address)
    _wait_for_a_checkpoint(tmp_path)
    cluster.remove_node(worker)  # a preempted node
    time.sleep(2)
    cluster.add_node(num_cpus=1)  # and a fresh one joins
    thread.join(timeout=600)
    assert not thread.is_alive()
    rows = result["rows"]
    assert [r["status"] for r in rows] == ["finished"] * 3
    assert all(r["attempts"] <= 1 for r in rows), rows  # not counted as the runs' failures
    assert _metrics(tmp_path) == local
    err = capfd.readouterr().err
    lost = [line for line in err.splitlines() if "r3m sweep: lost node" in line]
    assert len(lost) == 1, err
    assert "Traceback" not in err


def test_a_killed_worker_process_is_rescheduled(
    cluster: Any, local: dict[str, str], tmp_path: Path
) -> None:
    thread, result = _sweep_in_thread(tmp_path, cluster.address)
    _wait_for_a_checkpoint(tmp_path)
    tasks = [p for p in psutil.process_iter(["cmdline"])
             if "ray::_on_node" in " ".join(p.info["cmdline"] or [])]  # fmt: skip
    assert tasks, "no Ray worker is running a run"
    os.kill(tasks[0].pid, signal.SIGKILL)
    thread.join(timeout=600)
    assert not thread.is_alive()
    assert [r["status"] for r in result["rows"]] == ["finished"] * 3
    assert _metrics(tmp_path) == local


def test_a_node_that_cannot_see_the_folder_is_refused(tmp_path: Path) -> None:
    assert _visible_here(str(tmp_path), "abc") is not None  # no probe file: not visible
    (tmp_path / "runs").mkdir()
    (tmp_path / "runs" / ".r3m-probe-abc").write_text("abc")
    assert _visible_here(str(tmp_path), "abc") is None

    class Remote:
        def options(self, **_: Any) -> Remote:
            return self

        def remote(self, *_: Any) -> str:
            return "10.1.2.3"  # what a node without the shared folder answers

    fake = SimpleNamespace(
        remote=lambda **_: lambda fn: Remote(),
        nodes=lambda: [{"NodeID": "ab" * 28, "Alive": True}],
        get=lambda refs: refs,
    )
    with pytest.raises(InputError, match=r"not visible on node\(s\) 10\.1\.2\.3"):
        _check_shared_folder(fake, tmp_path)
    assert not list((tmp_path / "runs").glob(".r3m-probe-*[!c]"))  # its probe removed
