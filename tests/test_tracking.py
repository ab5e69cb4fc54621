"""Weights & Biases opt-in: off by default, never required, offline-capable, display only."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path
from typing import Any

import pytest

from r3m.cli import main
from r3m.tracking import WandbLogger

TINY = [
    "control", "train", "--env-id", "Pendulum-v1", "--timesteps", "1024",
    "--rollouts-per-stage", "1", "--eval-every", "512", "--eval-episodes", "1",
    "--eval-envs", "1", "--initial-pairs", "20", "--pairs-per-stage", "20",
    "--ppo-n-envs", "2", "--ppo-n-steps", "256", "--no-progress", "--no-tensorboard",
]  # fmt: skip


class FakeRun:
    def __init__(self) -> None:
        self.logged: list[tuple[dict[str, float], int]] = []

    def log(self, data: dict[str, float], step: int) -> None:
        self.logged.append((data, step))


def test_logger_sends_finite_scalars_under_their_kind() -> None:
    run = FakeRun()
    WandbLogger(run).log(
        {"kind": "eval", "timesteps": 512, "return_mean": -3.5, "returns": [1.0],
         "lam": math.nan, "done": True, "stage": 2}
    )  # fmt: skip
    assert run.logged == [({"eval/return_mean": -3.5, "eval/stage": 2.0}, 512)]


def test_wandb_is_off_by_default_and_needs_the_package(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from r3m.control.config import ControlConfig

    assert ControlConfig().wandb is False
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "wandb" else real(name, *a)
    )
    assert main([*TINY, "--wandb", "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["r3m: error: --wandb needs the wandb package: pip install 'r3m-rlhf[wandb]' "
                   "(or leave --wandb off)"]  # fmt: skip
    assert not (tmp_path / "run").exists()


def test_control_run_logs_offline_and_results_do_not_change(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("wandb")
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    assert main([*TINY, "--out", str(tmp_path / "plain")]) == 0
    assert main([*TINY, "--wandb", "--out", str(tmp_path / "tracked")]) == 0
    records = list((tmp_path / "tracked" / "wandb").glob("offline-run-*/run-*.wandb"))
    assert len(records) == 1 and records[0].stat().st_size > 0

    def rows(run: str) -> list[dict[str, Any]]:
        lines = (tmp_path / run / "metrics.jsonl").read_text().splitlines()
        return [{k: v for k, v in json.loads(x).items() if k != "seconds"} for x in lines]

    assert rows("plain") == rows("tracked")  # W&B only watches
    assert not list((tmp_path / "plain").glob("wandb"))
    # a resume with a longer budget continues the same W&B run (same id)
    longer = [a if a != "1024" else "1536" for a in TINY]
    assert main([*longer, "--wandb", "--resume", "--out", str(tmp_path / "tracked")]) == 0
    runs = {p.name.rsplit("-", 1)[-1] for p in (tmp_path / "tracked" / "wandb").glob("*run-*")}
    assert len(runs - {"run"}) == 1


def test_lm_trainers_report_to_wandb_only_when_asked(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("wandb")
    from r3m.lm.baselines import DPOSettings
    from r3m.lm.local import trainer_options

    monkeypatch.delenv("WANDB_DIR", raising=False)
    assert trainer_options(tmp_path, DPOSettings())["report_to"] == []
    monkeypatch.setenv("WANDB_DIR", "elsewhere")  # restored after the test
    assert trainer_options(tmp_path / "o", DPOSettings(wandb=True))["report_to"] == ["wandb"]
    import os

    assert os.environ["WANDB_DIR"] == str(tmp_path / "o")
