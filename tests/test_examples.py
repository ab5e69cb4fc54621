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
