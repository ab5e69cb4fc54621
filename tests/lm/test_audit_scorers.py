"""r3m audit with an external reward: a sequence-classification model or a DPO pair."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from r3m.audit.config import AuditConfig
from r3m.audit.core import audit_margins, detection
from r3m.cli import main


def test_audit_margins_injects_by_negating() -> None:
    rng = np.random.default_rng(0)
    margin = np.abs(rng.normal(2.0, 1.0, size=400))
    result = audit_margins(margin, AuditConfig(inject_flips=0.1))
    scores = detection(result)
    assert scores["auroc"] == 1.0 and scores["precision_at_k"] == 1.0
    assert np.all(result.margin[result.injected] < 0)


def _data(tmp_path: Path) -> Path:
    path = tmp_path / "d.jsonl"
    path.write_text(
        "".join(
            json.dumps(
                {
                    "id": i,
                    "prompt": "the answer is",
                    "chosen": " good kind",
                    "rejected": " bad rude",
                }
            )
            + "\n"
            for i in range(12)
        )
    )
    return path


def test_cli_audit_with_reward_model(tiny_reward_model: Path, tmp_path: Path) -> None:
    out = tmp_path / "a"
    args = [
        "audit",
        str(_data(tmp_path)),
        "--out",
        str(out),
        "--reward-model",
        str(tiny_reward_model),
        "--inject-flips",
        "0.25",
    ]
    assert main(args) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scorer"] == "reward_model" and summary["detection"]["k"] == 3
    assert "scored by the reward model" in (out / "report.md").read_text()


def test_cli_audit_with_dpo_pair(tiny_policy: Path, tmp_path: Path) -> None:
    out = tmp_path / "b"
    args = [
        "audit",
        str(_data(tmp_path)),
        "--out",
        str(out),
        "--policy",
        str(tiny_policy),
        "--reference",
        str(tiny_policy),
    ]
    assert main(args) == 0
    rows = [json.loads(x) for x in (out / "suspects.jsonl").read_text().splitlines()]
    assert len(rows) == 12 and all(abs(r["margin"]) < 1e-9 for r in rows)  # pi == pi_ref
    assert (
        main(["audit", str(_data(tmp_path)), "--out", str(out), "--policy", str(tiny_policy)]) == 2
    )


def test_decoder_encoder_left_truncates_and_caches(tiny_policy: Path, tmp_path: Path) -> None:
    from r3m.audit.features import DecoderEncoder, encoder_for

    encoder = encoder_for(str(tiny_policy), tmp_path / "cache", tmp_path / "models")
    assert isinstance(encoder, DecoderEncoder) and encoder.dim == 32  # 2 x hidden 16
    encoder.max_length = 4
    long = "the answer is very " * 6
    vectors = encoder.encode([long + "good", long + "bad", "good"])
    assert vectors.shape == (3, 32)
    assert not np.allclose(vectors[0], vectors[1])  # the differing end stays in the window
    np.testing.assert_allclose(np.linalg.norm(vectors[:, :16], axis=1), 1.0, rtol=1e-5)
    encoder.model = None  # a second call must not need the model
    np.testing.assert_array_equal(encoder.encode([long + "good"]), vectors[:1])


def test_audit_with_a_decoder_encoder(tiny_policy: Path, tmp_path: Path) -> None:
    out = tmp_path / "audit"
    args = ["audit", str(_data(tmp_path)), "--out", str(out), "--cache", str(tmp_path / "c")]
    assert main([*args, "--encoder", str(tiny_policy), "--folds", "2"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert "last-layer features" in summary["features"] and summary["pairs"] == 12
    assert main([*args, "--encoder", "no-such-encoder"]) == 2


def test_decoder_encoder_reads_the_layer_after_at(tiny_policy: Path, tmp_path: Path) -> None:
    from r3m.audit.features import DecoderEncoder, encode_jointly, encoder_for

    cache = tmp_path / "cache"
    last = encoder_for(str(tiny_policy), cache, tmp_path)
    assert isinstance(last, DecoderEncoder)
    blocks = int(last.model.config.num_hidden_layers)
    texts = ["the answer is good", "bad"]
    # hidden_states[blocks] is the final normed state: the same features as the default
    same = encoder_for(f"{tiny_policy}@{blocks}", cache, tmp_path)
    np.testing.assert_allclose(same.encode(texts), last.encode(texts), rtol=1e-5, atol=1e-6)
    first = encoder_for(f"{tiny_policy}@0", cache, tmp_path)  # the token embeddings
    assert isinstance(first, DecoderEncoder) and first.model_id != last.model_id
    assert not np.allclose(first.encode(texts), last.encode(texts))
    assert len(list(cache.glob("*.npz"))) == 3  # one cache per layer
    # one pass for several layers gives each layer's own features
    fresh = [encoder_for(f"{tiny_policy}{at}", tmp_path / "c2", tmp_path) for at in ("@0", "")]
    joint = encode_jointly(fresh, texts)  # type: ignore[arg-type]
    np.testing.assert_allclose(joint[0], first.encode(texts), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(joint[1], last.encode(texts), rtol=1e-5, atol=1e-6)
    for bad in (f"{tiny_policy}@{blocks + 1}", f"{tiny_policy}@x"):
        with pytest.raises(ValueError, match="layer"):
            encoder_for(bad, cache, tmp_path)


def test_intermediate_layers_skip_the_blocks_above(tiny_policy: Path, tmp_path: Path) -> None:
    """Reading layers 1 and 2 of a 4-block model runs 3 blocks (one above the deepest read,
    so the layer is never the normed last state), with the features of a full pass
    (hidden_states[L] of the whole model)."""
    import torch
    from transformers import AutoModel, AutoTokenizer, LlamaConfig, LlamaForCausalLM

    from r3m.audit.features import encode_jointly, encoder_for

    config = LlamaConfig.from_pretrained(tiny_policy)
    config.num_hidden_layers = 4
    torch.manual_seed(1)
    folder = tmp_path / "deep"
    LlamaForCausalLM(config).save_pretrained(folder)
    AutoTokenizer.from_pretrained(tiny_policy).save_pretrained(folder)
    encoders = [encoder_for(f"{folder}@{layer}", None, tmp_path) for layer in (1, 2)]
    ran: list[int] = []
    for block in encoders[0].model.layers:  # type: ignore[union-attr]
        block.register_forward_hook(lambda *_: ran.append(1))
    for encoder in encoders[1:]:
        encoder.model = encoders[0].model  # type: ignore[union-attr]
    texts = ["the answer is good", "bad", "kind good answer"]
    joint = encode_jointly(encoders, texts)  # type: ignore[arg-type]
    assert len(ran) == 3  # one batch, blocks 0, 1 and 2 only
    assert encoders[0].model.config.num_hidden_layers == 4  # type: ignore[union-attr]
    full = AutoModel.from_pretrained(folder).eval()
    tokenizer = encoders[0].tokenizer  # type: ignore[union-attr]
    for encoder, features in zip(encoders, joint, strict=True):
        expected = []
        for text in texts:
            batch = tokenizer([text], return_tensors="pt")
            with torch.no_grad():
                hidden = full(**batch, output_hidden_states=True).hidden_states
            layer = encoder.layer  # type: ignore[union-attr]
            expected.append(encoder.pool(hidden[layer], batch["attention_mask"])[0].numpy())
        np.testing.assert_allclose(features, np.stack(expected), rtol=1e-4, atol=1e-5)


def test_encoders_join_with_plus(tiny_policy: Path, tmp_path: Path) -> None:
    from r3m.audit.features import ConcatEncoder, encoder_for

    single = encoder_for(str(tiny_policy), None, tmp_path)
    joined = encoder_for(f"{tiny_policy}+{tiny_policy}", None, tmp_path)
    assert isinstance(joined, ConcatEncoder) and joined.dim == 2 * single.dim
    texts = ["the answer is good", "bad"]
    np.testing.assert_allclose(joined.encode(texts)[:, single.dim :], single.encode(texts))


def test_long_encodings_write_the_cache_as_they_go(tiny_policy: Path, tmp_path: Path) -> None:
    from r3m.audit.features import encoder_for

    encoder = encoder_for(str(tiny_policy), tmp_path / "cache", tmp_path / "models")
    encoder.batch_size, encoder.save_every_s = 1, 0.0  # type: ignore[union-attr]
    writes = []
    save = encoder.cache.save  # type: ignore[union-attr]
    encoder.cache.save = lambda: (writes.append(1), save())[1]  # type: ignore[union-attr]
    encoder.encode(["good", "bad", "kind"])
    assert len(writes) == 4  # after each of the 3 batches, then once at the end
