"""Supervised fine-tuning of the reference policy (TRL ``SFTTrainer``): the first stage
before DPO, on the preferred responses of a preference file (prompt-completion format, loss
on the completion only)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from r3m.lm.local import check_model_folder, save_trained_model

__all__ = ["train_sft"]


def train_sft(
    model_path: str | os.PathLike[str],
    rows: list[dict[str, Any]],
    out: str | os.PathLike[str],
    epochs: float = 1.0,
    lr: float = 2e-5,
    batch_size: int = 8,
    max_length: int = 1024,
    seed: int = 0,
    lora: bool = False,
    cpu: bool = True,
) -> Path:
    """Fine-tune ``model_path`` on ``rows`` (``prompt``, ``chosen``) into ``out``.

    Raises:
        ValueError: for a path that is not a local model folder.
    """
    check_model_folder(model_path)
    from datasets import Dataset
    from transformers import AutoModelForCausalLM, AutoTokenizer
    from trl.trainer.sft_config import SFTConfig
    from trl.trainer.sft_trainer import SFTTrainer

    tokenizer = AutoTokenizer.from_pretrained(str(model_path))
    if tokenizer.pad_token is None:
        tokenizer.pad_token = tokenizer.eos_token
    data = Dataset.from_list([{"prompt": r["prompt"], "completion": r["chosen"]} for r in rows])
    config = SFTConfig(
        output_dir=str(out),
        num_train_epochs=epochs,
        learning_rate=lr,
        per_device_train_batch_size=batch_size,
        max_length=max_length,
        seed=seed,
        logging_steps=10,
        report_to=[],
        save_strategy="no",
        use_cpu=cpu,
        bf16=False,
    )
    peft_config = None
    if lora:
        from peft import LoraConfig

        peft_config = LoraConfig(r=64, lora_alpha=16, task_type="CAUSAL_LM")
    trainer = SFTTrainer(
        model=AutoModelForCausalLM.from_pretrained(str(model_path)),
        args=config,
        train_dataset=data,
        processing_class=tokenizer,
        peft_config=peft_config,
    )
    trainer.train()
    save_trained_model(trainer, out)
    tokenizer.save_pretrained(str(out))
    return Path(out)
