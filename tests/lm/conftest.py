"""Tiny models built from configs, with a tokenizer trained on the spot (no hub)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

WORDS = [
    "good",
    "kind",
    "helpful",
    "safe",
    "careful",
    "bad",
    "rude",
    "harmful",
    "unsafe",
    "careless",
    "the",
    "answer",
    "is",
    "very",
]


def _tokenizer() -> Any:
    """A word-level tokenizer over WORDS, trained here, with pad/unk/eos tokens."""
    from tokenizers import Tokenizer, models, pre_tokenizers, trainers
    from transformers import PreTrainedTokenizerFast

    tokenizer = Tokenizer(models.WordLevel(unk_token="[UNK]"))
    tokenizer.pre_tokenizer = pre_tokenizers.Whitespace()
    trainer = trainers.WordLevelTrainer(special_tokens=["[PAD]", "[UNK]", "[EOS]"])
    tokenizer.train_from_iterator([" ".join(WORDS)] * 10, trainer=trainer)
    fast = PreTrainedTokenizerFast(
        tokenizer_object=tokenizer, pad_token="[PAD]", unk_token="[UNK]", eos_token="[EOS]"
    )
    return fast


def _llama_config(fast: Any, **extra: Any) -> Any:
    """A 1-layer, 16-wide Llama config over the tokenizer ``fast``."""
    from transformers import LlamaConfig

    return LlamaConfig(
        vocab_size=fast.vocab_size,
        hidden_size=16,
        intermediate_size=32,
        num_hidden_layers=1,
        num_attention_heads=2,
        num_key_value_heads=2,
        max_position_embeddings=64,
        pad_token_id=fast.pad_token_id,
        **extra,
    )


@pytest.fixture(scope="session")
def tiny_reward_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 1-layer Llama sequence classifier (num_labels=1) and its tokenizer, saved to a folder."""
    pytest.importorskip("trl")
    import torch
    from transformers import AutoModelForSequenceClassification

    fast = _tokenizer()
    torch.manual_seed(0)
    config = _llama_config(fast, num_labels=1)
    model = AutoModelForSequenceClassification.from_config(config)
    folder = tmp_path_factory.mktemp("tiny-reward")
    model.save_pretrained(folder)
    fast.save_pretrained(folder)
    return folder


@pytest.fixture(scope="session")
def tiny_policy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 1-layer Llama causal LM and its word-level tokenizer, saved to a folder."""
    pytest.importorskip("trl")
    import torch
    from transformers import LlamaForCausalLM

    fast = _tokenizer()
    torch.manual_seed(0)
    config = _llama_config(fast, eos_token_id=fast.eos_token_id)
    folder = tmp_path_factory.mktemp("tiny-policy")
    LlamaForCausalLM(config).save_pretrained(folder)
    fast.save_pretrained(folder)
    return folder
