"""README.md's three quick starts run as a user would type them, on small stand-ins: a tiny
local model for the Hub id, a small preference file for ``prefs.jsonl``, and a tiny control
budget appended to the control commands (a later flag overrides an earlier one)."""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
from tests.control.test_loop import TINY_ARGS

from r3m.cli import main

ROOT = Path(__file__).resolve().parents[2]
README = (ROOT / "README.md").read_text("utf-8")
HUB_ID = "HuggingFaceTB/SmolLM2-135M-Instruct"
CONTROL_BUDGET = TINY_ARGS


def _section(title: str) -> str:
    start = README.index(f"## {title}")
    end = README.find("\n## ", start + 1)
    return README[start : end if end > 0 else None]


def _blocks(section: str, language: str) -> list[str]:
    fences = re.findall(r"^```(\w*)\n(.*?)^```", section, re.M | re.S)  # opening to closing
    return [body for lang, body in fences if lang == language]


def _commands(section: str) -> list[list[str]]:
    lines = [line for block in _blocks(section, "") for line in block.splitlines()]
    return [shlex.split(line, comments=True) for line in lines if line.strip()]


def _prefs(folder: Path, n: int = 64) -> Path:
    good, bad = ["good", "kind", "helpful", "safe"], ["bad", "rude", "harmful", "unsafe"]
    rows = [
        {"prompt": "the answer is", "chosen": f"very {g}", "rejected": f"very {b}"}
        for i in range(n)
        for g, b in [(good[i % 4], bad[i % 4])]
    ]
    path = folder / "prefs.jsonl"
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    return path


def _python(code: str, cwd: Path) -> str:
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1"}
    result = subprocess.run([sys.executable, "-c", code], cwd=cwd, capture_output=True,
                            text=True, timeout=600, env=env)  # fmt: skip
    assert result.returncode == 0, f"{code}\n{result.stderr[-3000:]}"
    return result.stdout


def test_quick_start_1_trl_script(tiny_policy: Path, tmp_path: Path) -> None:
    (code,) = _blocks(_section("Quick start 1"), "python")
    assert HUB_ID in code
    _prefs(tmp_path)
    out = _python(code.replace(HUB_ID, str(tiny_policy)), tmp_path)
    rows = (tmp_path / "r3m-dpo" / "delta.jsonl").read_text().splitlines()
    assert len(rows) == 64 and '"delta"' in out


def test_quick_start_2_audit_cli_and_python(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    section = _section("Quick start 2")
    _prefs(tmp_path, n=120)
    monkeypatch.chdir(tmp_path)
    (command,) = _commands(section)
    assert command[0] == "r3m" and main(command[1:]) == 0
    assert (tmp_path / "clean" / "train.jsonl").exists()
    assert (tmp_path / "clean" / "README.md").exists()  # the dataset card
    assert (tmp_path / "audit" / "report.html").exists()
    (code,) = _blocks(section, "python")
    out = _python(code, tmp_path)
    assert "of the labels look corrupted" in out and "ce_margin" in out
    assert (tmp_path / "clean-py" / "README.md").exists()
    assert (tmp_path / "audit-py" / "report.html").exists()


def test_quick_start_3_control(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    commands = _commands(_section("Quick start 3"))
    assert [c[:3] for c in commands] == [["r3m", "control", "train"]] * 2 + [
        ["r3m", "control", "oracle"], ["r3m", "plot", "runs/r3m"]]  # fmt: skip
    monkeypatch.chdir(tmp_path)
    for command in commands:
        extra = CONTROL_BUDGET if command[1] == "control" else []
        assert main([*command[1:], *extra]) == 0, command
    assert (tmp_path / "runs" / "figures" / "table.md").exists()
