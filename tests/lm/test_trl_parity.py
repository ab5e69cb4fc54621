"""R3MDPOTrainer against TRL itself: with r3m's CE loss it gives TRL's DPO loss and TRL's own
metrics on the same batch, under every option it honours; every ``DPOConfig`` option is
honoured or refused with one line; TRL's own ``trl/scripts/dpo.py`` with the two classes
swapped trains and writes ``delta.jsonl`` by the user's ids."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import torch

trl = pytest.importorskip("trl")

from trl import DPOConfig, DPOTrainer  # noqa: E402

from r3m.errors import InputError  # noqa: E402
from r3m.lm.dpo import REFUSED, TRL_LOSS_TYPES, R3MDPOConfig, R3MDPOTrainer  # noqa: E402

COMMON: dict[str, Any] = {"per_device_train_batch_size": 4, "report_to": [], "use_cpu": True,
                          "bf16": False, "seed": 0, "beta": 0.5}  # fmt: skip


def _rows(n: int = 8) -> list[dict[str, Any]]:
    words = ["good kind", "helpful safe", "bad rude", "harmful unsafe"]
    return [{"id": f"u{i}", "prompt": "the answer is" + " very" * (i % 3),
             "chosen": " " + words[i % 2] + " good" * (i % 2), "rejected": " " + words[2 + i % 2]}
            for i in range(n)]  # fmt: skip


def _batch_loss(trainer: Any) -> float:
    trainer.model.train()
    batch = next(iter(trainer.get_train_dataloader()))
    with torch.no_grad():
        return float(trainer.compute_loss(trainer.model, batch))


OPTIONS = [
    {},
    {"f_divergence_type": "js_divergence"},
    {"f_divergence_type": "forward_kl"},
    {"f_divergence_type": "alpha_divergence", "f_alpha_divergence_coef": 0.3},
    {"ld_alpha": 0.5},
    {"use_weighting": True},
    {"loss_type": "hinge"},
    {"loss_type": "robust", "label_smoothing": 0.2},
    {"precompute_ref_log_probs": True},
]
METRICS = ["rewards/chosen", "rewards/rejected", "rewards/accuracies", "rewards/margins",
           "logps/chosen", "logps/rejected", "logits/chosen", "logits/rejected", "entropy",
           "num_tokens", "mean_token_accuracy"]  # fmt: skip


@pytest.mark.parametrize("options", OPTIONS, ids=[json.dumps(o) for o in OPTIONS])
def test_trls_loss_and_metrics_on_the_same_batch(
    options: dict[str, Any], tiny_policy: Path, tmp_path: Path
) -> None:
    from datasets import Dataset
    from transformers import AutoModelForCausalLM, AutoTokenizer

    def build(trainer_class: Any, config_class: Any, **extra: Any) -> Any:
        args = config_class(output_dir=str(tmp_path / trainer_class.__name__), **COMMON,
                            **options, **extra)  # fmt: skip
        model = AutoModelForCausalLM.from_pretrained(tiny_policy)
        tokenizer = AutoTokenizer.from_pretrained(tiny_policy)
        return trainer_class(model=model, args=args, train_dataset=Dataset.from_list(_rows()),
                             processing_class=tokenizer)  # fmt: skip

    theirs = build(DPOTrainer, DPOConfig)
    ours = build(R3MDPOTrainer, R3MDPOConfig, **({} if options.get("loss_type") else
                                                 {"loss": "ce"}))  # fmt: skip
    assert _batch_loss(ours) == pytest.approx(_batch_loss(theirs), rel=1e-5, abs=1e-6)
    recorded = ours._batch_metrics()["train"]
    for name in METRICS:
        assert recorded[name] == pytest.approx(theirs._metrics["train"][name], rel=1e-5), name
    assert "r3m/sparsity" in recorded and "r3m/delta_mean" in recorded


def _own_fields() -> set[str]:
    from transformers import TrainingArguments

    base = {f.name for f in dataclasses.fields(TrainingArguments)}
    return {f.name for f in dataclasses.fields(DPOConfig)} - base


HONOURED = {
    "model_init_kwargs": "TRL's model loading",
    "trust_remote_code": "TRL's model loading",
    "router_aux_loss_coef": "the MoE router's auxiliary loss is added as in TRL",
    "disable_dropout": "TRL's initialisation",
    "dataset_num_proc": "TRL's data preparation",
    "max_length": "TRL's data preparation (rows it drops keep their ids)",
    "truncation_mode": "TRL's data preparation",
    "padding_free": "TRL's collator (TRL itself falls back to padding)",
    "pad_to_multiple_of": "TRL's collator",
    "precompute_ref_log_probs": "the precomputed columns are read",
    "precompute_ref_batch_size": "TRL's precomputation",
    "loss_type": f"one of {sorted(TRL_LOSS_TYPES)} (a registry loss); others refused",
    "loss_weights": "None or [1]; a mixture is refused",
    "ld_alpha": "LD-DPO's weighting of the sequence log-probs",
    "f_divergence_type": "the f-divergence scores of the margin",
    "f_alpha_divergence_coef": "the alpha divergence's coefficient",
    "label_smoothing": "rDPO's eps under loss_type='robust'; otherwise refused",
    "beta": "the margin's scale",
    "use_weighting": "WPO's per-pair weights",
    "activation_offloading": "TRL's initialisation",
    "sync_ref_model": "TRL's reference-sync callback",
    "ref_model_mixup_alpha": "TRL's reference-sync callback",
    "ref_model_sync_steps": "TRL's reference-sync callback",
    "pad_token": "TRL's tokenizer set-up",
}


def test_every_dpo_config_option_is_honoured_or_refused(tmp_path: Path) -> None:
    assert _own_fields() <= set(HONOURED) | set(REFUSED)  # a new TRL option fails here
    assert not set(HONOURED) & set(REFUSED)
    refused = [{"discopop_tau": 0.1}, {"loss_type": "ipo"}, {"loss_type": "discopop"},
               {"loss_type": ["sigmoid", "sft"], "loss_weights": [1.0, 0.5]},
               {"label_smoothing": 0.1}, {"loss_type": "hinge", "loss": "ce"}]  # fmt: skip
    for options in refused:
        with pytest.raises(InputError, match="R3MDPOConfig: "):
            R3MDPOConfig(output_dir=str(tmp_path), use_cpu=True, report_to=[], **options)
    assert R3MDPOConfig(output_dir=str(tmp_path), use_cpu=True, report_to=[]).loss == "r3m"
    robust = R3MDPOConfig(output_dir=str(tmp_path), use_cpu=True, report_to=[],
                          loss_type="robust", label_smoothing=0.2)  # fmt: skip
    assert (robust.loss, robust.pair_loss().param) == ("rdpo", 0.2)


SCRIPT = Path(trl.__file__).parent / "scripts" / "dpo.py"


def _swapped_script(folder: Path) -> Path:
    """TRL's own ``dpo.py`` with ``DPOConfig``/``DPOTrainer`` swapped for r3m's classes."""
    text = SCRIPT.read_text()
    swaps = [
        ("    from trl import DPOTrainer, ",
         "    from r3m.lm.dpo import R3MDPOTrainer as DPOTrainer\n    from trl import "),
        ("    from trl import DatasetMixtureConfig, DPOConfig, ",
         "    from r3m.lm.dpo import R3MDPOConfig as DPOConfig\n    from trl import "
         "DatasetMixtureConfig, "),
    ]  # fmt: skip
    for old, new in swaps:
        assert text.count(old) == 1, f"TRL's dpo.py changed: {old!r}"
        text = text.replace(old, new)
    path = folder / "dpo.py"
    path.write_text(text)
    return path


def test_trls_own_dpo_script_with_the_two_classes_swapped(
    tiny_policy: Path, tmp_path: Path
) -> None:
    from datasets import Dataset

    rows = _rows(12)
    for row in rows[:3]:
        row["prompt"] = "the answer is " + "very " * 40  # fills max_length: TRL drops these
    data = tmp_path / "data"
    data.mkdir()
    Dataset.from_list(rows).to_parquet(str(data / "train.parquet"))
    out = tmp_path / "out"
    argv = [sys.executable, str(_swapped_script(tmp_path)), "--model_name_or_path",
            str(tiny_policy), "--dataset_name", str(data), "--output_dir", str(out),
            "--max_length", "24", "--per_device_train_batch_size", "4", "--max_steps", "2",
            "--report_to", "none", "--use_cpu", "--bf16", "false", "--lam_share", "0.2",
            "--f_divergence_type", "js_divergence", "--logging_steps", "1"]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    done = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=600, check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    deltas = [json.loads(x) for x in (out / "delta.jsonl").read_text().splitlines()]
    assert sorted(r["id"] for r in deltas) == sorted(r["id"] for r in rows[3:])  # the user's ids
    printed = done.stdout + done.stderr  # the Trainer prints each log line
    for name in ("r3m/sparsity", "logps/chosen", "entropy", "num_tokens", "mean_token_accuracy"):
        assert f"'{name}'" in printed, name
    bad = subprocess.run([*argv[:-2], "--loss_type", "ipo"], env=env, capture_output=True,
                         text=True, timeout=600, check=False)  # fmt: skip
    assert (
        bad.returncode != 0 and "loss_type='ipo' is not a loss R3MDPOTrainer trains" in bad.stderr
    )
