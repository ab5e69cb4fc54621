"""The audit's encoder paths: shared pair contexts against texts encoded one by one, and the
precisions (bfloat16, int8) against float32, each with its own cache."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from r3m.audit import features
from r3m.data import TextPair
from r3m.errors import InputError

PROMPT = "the answer is very kind and the answer is"
PAIRS = [
    TextPair(0, PROMPT, " good", " bad", 0),
    TextPair(1, PROMPT, " very good kind helpful", " rude", 1),
    TextPair(2, "the answer", " is safe", " is safe and careful", 2),  # one side extends the other
    TextPair(3, "", "good answer", "bad answer", 3),  # no prompt: nothing shared
    TextPair(4, PROMPT, " harmful unsafe careless", " harmful unsafe", 4),
]


@pytest.fixture(scope="module")
def deep_lm(tiny_policy: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 3-block Llama over the tiny tokenizer (position ids matter past the first block)."""
    import torch
    from transformers import AutoTokenizer, LlamaConfig, LlamaForCausalLM

    config = LlamaConfig.from_pretrained(tiny_policy)
    config.num_hidden_layers = 3
    torch.manual_seed(3)
    folder = tmp_path_factory.mktemp("deep-lm")
    LlamaForCausalLM(config).save_pretrained(folder)
    AutoTokenizer.from_pretrained(tiny_policy).save_pretrained(folder)
    return folder


def _encoder(folder: Path, layer: str = "", **kwargs: Any) -> features.DecoderEncoder:
    encoder = features.encoder_for(f"{folder}{layer}", None, folder.parent, **kwargs)
    assert isinstance(encoder, features.DecoderEncoder)
    return encoder


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.integers(0, 3), max_size=12),
    st.lists(st.integers(0, 3), min_size=1, max_size=8),
    st.lists(st.integers(0, 3), min_size=1, max_size=8),
    st.integers(1, 24),
)
def test_shared_windows_against_brute_force(
    common: list[int], a: list[int], b: list[int], limit: int
) -> None:
    first, second = common + a, common + b
    window = features.shared_windows(first, second, limit)
    start = max(0, max(len(first), len(second)) - limit)
    # brute force: the longest common prefix that leaves each side a token of its own
    end = max(k for k in range(min(len(first), len(second))) if first[:k] == second[:k])
    if end <= start:
        assert window is None
        return
    assert window == (start, end)
    assert first[start:end] == second[start:end]
    assert len(first) - start <= limit and len(second) - start <= limit


def test_shared_contexts_give_the_features_of_texts_encoded_alone(deep_lm: Path) -> None:
    """No pair needs truncation: the shared path's features are each text's own, for the
    last layer and an intermediate one read in the same pass."""
    shared = [_encoder(deep_lm, "@1"), _encoder(deep_lm)]
    alone = [_encoder(deep_lm, "@1"), _encoder(deep_lm)]
    for encoder in shared[1:] + alone[1:]:
        encoder.model = shared[0].model if encoder in shared else alone[0].model
    got = features.encode_pairs_jointly(shared, PAIRS, progress=False)  # type: ignore[arg-type]
    texts = features.pair_texts(PAIRS)
    expected = features.encode_jointly(alone, texts, progress=False)  # type: ignore[arg-type]
    for g, e in zip(got, expected, strict=True):
        np.testing.assert_allclose(g.reshape(len(texts), -1), e, rtol=1e-4, atol=1e-5)
    # and pair_features uses the shared path for a causal LM, filed under pair keys
    encoder = _encoder(deep_lm)
    chosen, rejected = features.pair_features(PAIRS, encoder)
    np.testing.assert_allclose(chosen[:, : encoder.dim], expected[1][0::4], rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(rejected[:, encoder.dim :], expected[1][3::4], rtol=1e-4, atol=1e-5)
    keys = {encoder.context_key(p.prompt, p.chosen, p.rejected) for p in PAIRS}
    assert keys <= set(encoder.cache.vectors)
    encoder.model = None  # a second call is read from the cache
    again = features.pair_features(PAIRS, encoder)
    np.testing.assert_array_equal(again[0], chosen)


def test_a_truncated_pair_reads_one_context_for_both_sides(deep_lm: Path) -> None:
    """The longer side keeps its own window (its features are those of the text alone); the
    shorter one reads the same context, so it starts where the longer one starts."""
    import torch

    encoder = _encoder(deep_lm)
    encoder.max_length = 9
    pair = TextPair(0, PROMPT, " good kind helpful safe", " bad", 1)  # 9 + 4 and 9 + 1 tokens
    shared = features.encode_pairs_jointly([encoder], [pair], progress=False)[0][0]
    tokenizer = encoder.tokenizer
    longer = tokenizer(pair.prompt + pair.chosen)["input_ids"]
    shorter = tokenizer(pair.prompt + pair.rejected)["input_ids"]
    start = len(longer) - 9
    assert features.shared_windows(longer, shorter, 9) is not None
    for side, ids in ((0, longer[start:]), (2, shorter[start:])):
        batch = {"input_ids": torch.tensor([ids]), "attention_mask": torch.ones(1, len(ids))}
        with torch.no_grad():
            hidden = encoder.model(**batch).last_hidden_state  # type: ignore[union-attr]
        expected = encoder.pool(hidden, batch["attention_mask"].long())[0].numpy()
        np.testing.assert_allclose(shared[side], expected, rtol=1e-4, atol=1e-5)
    alone = _encoder(deep_lm)
    alone.max_length = 9
    np.testing.assert_allclose(
        shared[0], alone.encode([pair.prompt + pair.chosen])[0], rtol=1e-4, atol=1e-5
    )


@pytest.mark.parametrize("precision", ["bfloat16", "int8"])
def test_precisions_agree_with_float32_and_cache_apart(
    deep_lm: Path, tmp_path: Path, precision: str
) -> None:
    cache = tmp_path / "cache"
    exact = features.encoder_for(str(deep_lm), cache, tmp_path)
    other = features.encoder_for(str(deep_lm), cache, tmp_path, precision)
    assert isinstance(exact, features.DecoderEncoder) and isinstance(other, features.DecoderEncoder)
    assert other.precision == precision and other.model_id.endswith(f":{precision}")
    assert exact.cache.path != other.cache.path  # a float32 cache is never read by the other
    a = np.concatenate(features.pair_features(PAIRS, exact), 1).reshape(-1, exact.dim)
    b = np.concatenate(features.pair_features(PAIRS, other), 1).reshape(-1, exact.dim)
    cosine = (a * b).sum(1) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
    assert cosine.min() > 0.9, cosine
    assert not np.array_equal(a, b)  # the arithmetic did change
    assert len(list(cache.glob("*.npz"))) == 2


def test_precision_auto_and_bad_values() -> None:
    assert features.resolve_precision("auto") == (
        "bfloat16" if features.bf16_supported() else "float32"
    )
    for name in features.PRECISIONS:
        assert features.resolve_precision(name) == name
    with pytest.raises(InputError, match="precision must be auto or one of"):
        features.resolve_precision("float16")
