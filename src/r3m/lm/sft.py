"""Supervised fine-tuning of the reference policy (TRL ``SFTTrainer``): the first stage
before DPO, on the preferred responses of a preference file (prompt-completion format, loss
on the completion only)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from r3m.lm.local import save_trained_model, trainer_options
from r3m.lm.settings import SFTSettings
from r3m.models import check_model_folder

__all__ = ["train_sft"]


def train_sft(
    model_path: str | os.PathLike[str],
    rows: list[dict[str, Any]],
    out: str | os.PathLike[str],
    settings: SFTSettings | None = None,
) -> Path:
    """Fine-tune ``model_path`` on ``rows`` (``prompt``, ``chosen``) into ``out`` with
    ``settings`` (default :class:`~r3m.lm.settings.SFTSettings`).

    Raises:
        InputError: for a path that is not a local model folder.
    """
    settings = settings or SFTSettings()
    check_model_folder(model_path)
    from datasets import Dataset  # lazy: datasets
    from transformers import AutoModelForCausalLM, AutoTokenizer  # lazy: transformers
    from trl.trainer.sft_config import SFTConfig  # lazy: trl
    from trl.trainer.sft_trainer import SFTTrainer  # lazy: trl

    tokenizer = AutoTokenizer.from_pretrained(str(model_path))
    if tokenizer.pad_token is None:
        tokenizer.pad_token = tokenizer.eos_token
    data = Dataset.from_list([{"prompt": r["prompt"], "completion": r["chosen"]} for r in rows])
    config = SFTConfig(**trainer_options(out, settings))
    peft_config = None
    if settings.lora:
        from peft import LoraConfig  # lazy: peft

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
