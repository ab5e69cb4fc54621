"""Greedy generation from a local causal LM, batched, prompt left-padded."""

from __future__ import annotations

import os
from collections.abc import Sequence

from r3m.models import check_model_folder

__all__ = ["generate"]


def generate(
    model_path: str | os.PathLike[str],
    prompts: Sequence[str],
    max_new_tokens: int = 128,
    batch_size: int = 8,
) -> list[str]:
    """Greedy completions of ``prompts`` (decoded, special tokens dropped).

    Raises:
        ValueError: for a path that is not a local model folder (no hub downloads).
    """
    check_model_folder(model_path, "model")
    import torch  # lazy: torch
    from transformers import AutoModelForCausalLM, AutoTokenizer  # lazy: transformers

    tokenizer = AutoTokenizer.from_pretrained(str(model_path), padding_side="left")
    if tokenizer.pad_token is None:
        tokenizer.pad_token = tokenizer.eos_token
    model = AutoModelForCausalLM.from_pretrained(str(model_path))
    model.eval()  # type: ignore[no-untyped-call]
    outputs: list[str] = []
    for start in range(0, len(prompts), batch_size):
        batch = tokenizer(
            list(prompts[start : start + batch_size]), return_tensors="pt", padding=True
        )
        with torch.no_grad():
            tokens = model.generate(
                **batch,
                max_new_tokens=max_new_tokens,
                do_sample=False,
                pad_token_id=tokenizer.pad_token_id,
            )
        new = tokens[:, batch["input_ids"].shape[1] :]
        outputs += tokenizer.batch_decode(new, skip_special_tokens=True)
    return outputs
