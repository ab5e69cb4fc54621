"""kill -9 at random points of an LM run (``r3m lm dpo``), 10 cycles, then run it again: an
LM run restarts from its reference (TRL checkpoints are not kept), so the rerun must end
byte-identical to a run never interrupted, with no temporary file left behind."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from tests.test_faults import _kill_cycles

from r3m.cli import main
from r3m.runs import TEMP_PREFIX

pytestmark = pytest.mark.slow


def test_lm_run_ten_kill_cycles_rerun_identical(tiny_policy: Path, tmp_path: Path) -> None:
    data = tmp_path / "prefs.jsonl"
    data.write_text(
        "".join(
            json.dumps({"prompt": "the answer is", "chosen": " good kind", "rejected": " bad rude"})
            + "\n"
            for _ in range(40)
        )
    )
    args = ["lm", "dpo", "--method", "r3m", "--model", str(tiny_policy), "--data", str(data),
            "--epochs", "100", "--lr", "1e-3", "--inject-flips", "0.2"]  # fmt: skip
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    assert main([*args, "--out", str(whole)]) == 0
    command = [sys.executable, "-m", "r3m.cli", *args, "--out", str(killed)]
    kills = _kill_cycles(command, 10, seed=2, low=1.0, high=9.0)
    assert kills == 10, f"only {kills} of 10 kills landed before the run ended"
    assert main([*args, "--out", str(killed)]) == 0
    for name in ("summary.json", "delta.jsonl", "flipped.jsonl", "model.safetensors"):
        assert (whole / name).read_bytes() == (killed / name).read_bytes(), name
    assert not list(killed.rglob(f"{TEMP_PREFIX}*"))
    assert not (killed / "training_args.bin").exists()
