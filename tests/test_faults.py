"""Fault tests: kill -9 at random points of a control run and of a sweep, then resume; a full
disk mid-run. After the faults a resumed run ends byte-identical to one never interrupted,
with no temporary file left; a write that fails for lack of space leaves the previous
checkpoint and metrics intact.

The 10-cycle versions are ``slow`` (``make test-slow``); the fast tier runs 3 cycles of the
control run. BENCHMARKS.md's reliability section records the counts of the last full run.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from r3m.checkpoint import load_checkpoint
from r3m.cli import main
from r3m.runs import MANIFEST, TEMP_PREFIX, read_metrics

TINY = [
    "--env-id", "Pendulum-v1", "--timesteps", "4096", "--rollouts-per-stage", "1",
    "--eval-every", "512", "--eval-episodes", "1", "--eval-envs", "1",
    "--initial-pairs", "20", "--pairs-per-stage", "20", "--ppo-n-envs", "2",
    "--ppo-n-steps", "256", "--no-progress", "--no-tensorboard",
]  # fmt: skip
CLI = [sys.executable, "-m", "r3m.cli"]


def _kill_cycles(command: list[str], cycles: int, seed: int, low: float, high: float) -> int:
    """Start ``command`` and kill -9 its process group after a random delay, ``cycles``
    times (a run that finishes before its kill counts as no fault); returns the kills."""
    rng = np.random.default_rng(seed)
    kills = 0
    for _ in range(cycles):
        process = subprocess.Popen(
            command, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        time.sleep(float(rng.uniform(low, high)))
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            kills += 1
        process.wait()
    return kills


def _temporaries(folder: Path) -> list[Path]:
    return sorted(folder.rglob(f"{TEMP_PREFIX}*"))


def _control_kill_cycles(tmp_path: Path, cycles: int) -> None:
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    args = [*TINY, "--timesteps", str(2048 * cycles)]  # long enough to outlast the kills
    assert main(["control", "train", *args, "--out", str(whole)]) == 0
    command = [*CLI, "control", "train", *args, "--out", str(killed), "--resume"]
    kills = _kill_cycles(command, cycles, seed=0, low=1.0, high=4.5)
    assert kills == cycles, f"only {kills} of {cycles} kills landed before the run ended"
    assert main(["control", "train", *args, "--out", str(killed), "--resume"]) == 0
    for name in ("metrics.jsonl", "summary.json", "evals.csv", "stages.csv"):
        assert (whole / name).read_bytes() == (killed / name).read_bytes(), name
    assert _temporaries(killed) == []


def test_control_run_three_kill_cycles_resume_identical(tmp_path: Path) -> None:
    _control_kill_cycles(tmp_path, cycles=3)


@pytest.mark.slow
def test_control_run_ten_kill_cycles_resume_identical(tmp_path: Path) -> None:
    _control_kill_cycles(tmp_path, cycles=10)


SWEEP = """name: faults
retries: 0
base: {env_id: Pendulum-v1, timesteps: 2048, rollouts_per_stage: 1, eval_every: 512,
       eval_episodes: 1, eval_envs: 1, initial_pairs: 20, pairs_per_stage: 20,
       tensorboard: false, ppo: {n_envs: 2, n_steps: 256}}
grids:
  - {loss: [ce, r3m], seed: [0, 1, 2]}
  - {oracle: [true], seed: [0, 1]}
"""


def _metrics_by_run(out: Path) -> dict[str, str]:
    return {p.parent.name: p.read_text() for p in sorted(out.glob("runs/*/metrics.jsonl"))}


@pytest.mark.slow
def test_sweep_ten_kill_cycles_resume_identical(tmp_path: Path) -> None:
    spec = tmp_path / "faults.yaml"
    spec.write_text(SWEEP)
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    args = ["--workers", "2", "--no-progress"]
    assert main(["sweep", str(spec), "--out", str(whole), *args]) == 0
    command = [*CLI, "sweep", str(spec), "--out", str(killed), *args]
    kills = _kill_cycles(command, 10, seed=1, low=2.0, high=5.0)
    assert kills == 10, f"only {kills} of 10 kills landed before the sweep ended"
    assert main(["sweep", str(spec), "--out", str(killed), *args]) == 0
    assert _metrics_by_run(killed) == _metrics_by_run(whole)
    assert len(_metrics_by_run(whole)) == 8
    assert _temporaries(killed) == []


@pytest.fixture()
def small_disk(tmp_path: Path) -> Path:
    """A 512 KiB tmpfs (root only; skipped where mounting is not allowed)."""
    mount = tmp_path / "disk"
    mount.mkdir()
    result = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=512k", "tmpfs", str(mount)],
        capture_output=True,
        text=True,
    )
    if result.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here: {result.stderr.strip()}")
    yield mount
    subprocess.run(["umount", str(mount)], check=False)


def test_full_disk_mid_run_keeps_previous_results_then_resumes_identical(
    small_disk: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    whole, run = tmp_path / "whole", small_disk / "run"
    assert main(["control", "train", *TINY, "--out", str(whole)]) == 0
    # each checkpoint grows with the pair store; two are kept: the disk fills mid-run
    code = subprocess.run([*CLI, "control", "train", *TINY, "--out", str(run)],
                          capture_output=True, text=True)  # fmt: skip
    assert code.returncode == 1, code.stderr[-2000:]
    err = code.stderr.strip().splitlines()
    assert len(err) == 1 and "No space left on device" in err[0], code.stderr[-2000:]
    checkpoint = load_checkpoint(run / "checkpoints")  # the newest complete one is intact
    rows = read_metrics(run / "metrics.jsonl")
    assert rows and len(rows) >= int(checkpoint.state["metrics_rows"])
    expected = (whole / "metrics.jsonl").read_text().splitlines()
    assert [json.dumps(r) for r in rows] == expected[: len(rows)]
    # with the space back (the run moved to a roomy disk), --resume ends identical
    moved = tmp_path / "moved"
    shutil.copytree(run, moved)
    assert main(["control", "train", *TINY, "--out", str(moved), "--resume"]) == 0
    assert (moved / "metrics.jsonl").read_bytes() == (whole / "metrics.jsonl").read_bytes()
    assert _temporaries(moved) == []
    assert (moved / MANIFEST).exists()
