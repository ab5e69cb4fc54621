"""R3MRewardTrainer: TRL's RewardTrainer with the R^3M loss, sparsity logs, delta by id."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("trl")


def _dataset(n: int, flips: int) -> object:
    from datasets import Dataset

    rng = np.random.default_rng(0)
    good = ["good", "kind", "helpful", "safe", "careful"]
    bad = ["bad", "rude", "harmful", "unsafe", "careless"]
    rows = []
    for i in range(n):
        chosen = " ".join(rng.choice(good, 3))
        rejected = " ".join(rng.choice(bad, 3))
        if i < flips:
            chosen, rejected = rejected, chosen
        rows.append(
            {
                "id": 1000 + i,
                "prompt": "the answer is",
                "chosen": " " + chosen,
                "rejected": " " + rejected,
            }
        )
    return Dataset.from_list(rows)


def _train(model_dir: Path, out: Path, loss: str, n: int = 48, flips: int = 6) -> object:
    from transformers import AutoModelForSequenceClassification, AutoTokenizer

    from r3m.lm.reward import R3MRewardConfig, R3MRewardTrainer

    args = R3MRewardConfig(
        output_dir=str(out),
        loss=loss,
        lam=0.3,
        per_device_train_batch_size=8,
        num_train_epochs=8,
        learning_rate=5e-3,
        logging_steps=1,
        report_to=[],
        save_strategy="no",
        use_cpu=True,
        bf16=False,
        seed=0,
    )
    trainer = R3MRewardTrainer(
        model=AutoModelForSequenceClassification.from_pretrained(model_dir),
        args=args,
        train_dataset=_dataset(n, flips),
        processing_class=AutoTokenizer.from_pretrained(model_dir),
    )
    trainer.train()
    return trainer


def test_r3m_reward_trainer_learns_logs_and_writes_delta(
    tiny_reward_model: Path, tmp_path: Path
) -> None:
    trainer = _train(tiny_reward_model, tmp_path, "r3m")
    logs = trainer.state.log_history  # type: ignore[attr-defined]
    assert any("r3m/sparsity" in row for row in logs)
    assert all(0 <= row["r3m/sparsity"] <= 1 for row in logs if "r3m/sparsity" in row)
    path = trainer.write_deltas()  # type: ignore[attr-defined]
    rows = [json.loads(line) for line in Path(path).read_text().splitlines()]
    assert sorted(r["id"] for r in rows) == list(range(1000, 1048))
    threshold = np.log(1 / 0.3 - 1)
    for row in rows:
        assert row["delta"] == pytest.approx(max(threshold - row["margin"], 0.0), abs=1e-5)
    by_id = {r["id"]: r for r in rows}
    flipped = np.mean([by_id[1000 + i]["delta"] > 0 for i in range(6)])
    clean = np.mean([by_id[1000 + i]["delta"] > 0 for i in range(6, 48)])
    assert flipped > clean, (flipped, clean)  # the flipped labels are the ones it flags
    accuracy = np.mean([by_id[1000 + i]["margin"] > 0 for i in range(6, 48)])
    assert accuracy > 0.9


def test_ce_and_validation(tiny_reward_model: Path, tmp_path: Path) -> None:
    from r3m.lm.reward import R3MRewardConfig

    trainer = _train(tiny_reward_model, tmp_path, "ce", n=16, flips=0)
    path = Path(trainer.write_deltas())  # type: ignore[attr-defined]
    rows = [json.loads(line) for line in path.read_text().splitlines()]
    assert all(r["delta"] == 0 for r in rows)
    with pytest.raises(ValueError, match="lam must lie in the open interval"):
        R3MRewardConfig(output_dir=str(tmp_path), lam=1.0, use_cpu=True, report_to=[])
    with pytest.raises(ValueError, match="unknown loss"):
        R3MRewardConfig(output_dir=str(tmp_path), loss="mse", use_cpu=True, report_to=[])


def test_cli_lm_reward(tiny_reward_model: Path, tmp_path: Path) -> None:
    from r3m.cli import main

    data = tmp_path / "prefs.jsonl"
    data.write_text(
        "".join(
            json.dumps(
                {
                    "id": 7 + i,
                    "prompt": "the answer is",
                    "chosen": " good kind",
                    "rejected": " bad rude",
                }
            )
            + "\n"
            for i in range(8)
        )
    )
    out = tmp_path / "rm"
    args = [
        "lm",
        "reward",
        "--model",
        str(tiny_reward_model),
        "--data",
        str(data),
        "--out",
        str(out),
        "--epochs",
        "1",
        "--lr",
        "1e-3",
        "--lam",
        "0.4",
    ]
    assert main(args) == 0
    rows = [json.loads(line) for line in (out / "delta.jsonl").read_text().splitlines()]
    assert sorted(r["id"] for r in rows) == list(range(7, 15))
    assert (out / "config.json").exists()
    assert main([*args[:3], str(tmp_path / "nope"), *args[4:]]) == 2
