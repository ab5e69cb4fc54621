"""The files of examples/ run as a user would run them, on a tiny budget."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def test_sb3_learned_reward_example(tmp_path: Path) -> None:
    pytest.importorskip("stable_baselines3")
    result = subprocess.run(
        [sys.executable, str(EXAMPLES / "sb3_learned_reward.py"), "--timesteps", "512",
         "--pairs", "100"],
        cwd=tmp_path, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    assert "flagged as corrupted" in result.stdout
    assert "trained PPO for 512 timesteps" in result.stdout


def test_wandb_control_example_offline(tmp_path: Path) -> None:
    pytest.importorskip("wandb")
    pytest.importorskip("stable_baselines3")
    import os

    env = {**os.environ, "WANDB_MODE": "offline", "WANDB_SILENT": "true"}
    result = subprocess.run(
        [sys.executable, str(EXAMPLES / "wandb_control.py"), "--timesteps", "2048", "--out",
         str(tmp_path / "runs")],
        cwd=tmp_path, capture_output=True, text=True, timeout=300, env=env,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    assert "ce: final true return" in result.stdout and "r3m: final" in result.stdout
    for loss in ("ce", "r3m"):
        assert list((tmp_path / "runs" / loss / "wandb").glob("offline-run-*/run-*.wandb"))
