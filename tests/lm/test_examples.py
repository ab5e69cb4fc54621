"""examples/trl_r3m_dpo.py runs from a user's point of view on a tiny local model."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "trl_r3m_dpo.py"


def test_trl_r3m_dpo_example(tiny_policy: Path, tmp_path: Path) -> None:
    data = tmp_path / "prefs.jsonl"
    data.write_text(
        "".join(
            json.dumps({"prompt": "the answer is", "chosen": " good kind", "rejected": " bad"})
            + "\n"
            for _ in range(8)
        )
    )
    result = subprocess.run(
        [sys.executable, str(EXAMPLE), "--model", str(tiny_policy), "--data", str(data),
         "--out", str(tmp_path / "out")],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    assert "of 8 labels treated as corrupted" in result.stdout
    assert (tmp_path / "out" / "delta.jsonl").exists()
