"""R^3M-DPO under ``accelerate launch`` with 2 CPU processes (slow tier)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest


@pytest.mark.slow
def test_two_cpu_processes_train_and_write_every_delta_once(
    tiny_policy: Path, tmp_path: Path
) -> None:
    pytest.importorskip("accelerate")
    launcher = shutil.which("accelerate", path=str(Path(sys.executable).parent))
    assert launcher is not None, "accelerate's launcher is not installed beside this python"
    data = tmp_path / "prefs.jsonl"
    words = ["good", "kind", "helpful", "safe", "careful"]
    rows = [
        {"id": 100 + i, "prompt": "the answer is", "chosen": f" {words[i % 5]}",
         "rejected": " bad rude" if i % 2 else " harmful"}
        for i in range(13)  # odd: the last batch is uneven across the processes
    ]  # fmt: skip
    data.write_text("".join(json.dumps(r) + "\n" for r in rows))
    out = tmp_path / "run"
    command = [
        launcher, "launch", "--multi_gpu", "--num_processes", "2", "--num_machines", "1",
        "--mixed_precision", "no", "--dynamo_backend", "no", "-m", "r3m.cli",
        "lm", "dpo", "--method", "r3m", "--model", str(tiny_policy), "--data", str(data),
        "--out", str(out), "--epochs", "2", "--lr", "1e-2", "--batch-size", "2",
        "--lam", "0.5", "--inject-flips", "0.2",
    ]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1", "TOKENIZERS_PARALLELISM": "false"}
    done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["pairs"] == 13 and summary["final_train_loss"] is not None
    ids = [json.loads(x)["id"] for x in (out / "delta.jsonl").read_text().splitlines()]
    assert sorted(ids) == [r["id"] for r in rows]  # every pair exactly once
    assert summary["world_size"] == 2 and summary["steps"] > 0
