"""External reward signals for the audit: a Hugging Face sequence-classification reward
model, or a DPO policy against its reference (implicit reward). Both give the margin
``r(chosen) - r(rejected)`` of every pair directly (no head is trained)."""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from r3m.data import TextPair
from r3m.models import check_model_folder

__all__ = ["implicit_reward_margins", "reward_model_margins"]


def _check(path: str | os.PathLike[str]) -> str:
    return check_model_folder(path, "model")


def reward_model_margins(
    model_path: str | os.PathLike[str],
    pairs: Sequence[TextPair],
    max_length: int = 512,
    batch_size: int = 8,
) -> NDArray[np.float64]:
    """``r(prompt + chosen) - r(prompt + rejected)`` from a sequence-classification reward
    model (logit 0), texts truncated on the left so the response stays in the window."""
    import torch  # lazy: torch
    from transformers import AutoModelForSequenceClassification, AutoTokenizer  # lazy: transformers

    path = _check(model_path)
    tokenizer = AutoTokenizer.from_pretrained(path, truncation_side="left")
    if tokenizer.pad_token is None:
        tokenizer.pad_token = tokenizer.eos_token
    model = AutoModelForSequenceClassification.from_pretrained(path)
    model.eval()
    if model.config.pad_token_id is None:
        model.config.pad_token_id = tokenizer.pad_token_id

    def score(texts: list[str]) -> NDArray[np.float64]:
        values = []
        with torch.no_grad():
            for start in range(0, len(texts), batch_size):
                batch = tokenizer(
                    texts[start : start + batch_size],
                    padding=True,
                    truncation=True,
                    max_length=max_length,
                    return_tensors="pt",
                )
                values.append(model(**batch).logits[:, 0].double().numpy())
        return np.concatenate(values) if values else np.zeros(0)

    chosen = score([p.prompt + p.chosen for p in pairs])
    rejected = score([p.prompt + p.rejected for p in pairs])
    return chosen - rejected


def _response_logps(model_path: str, pairs: Sequence[TextPair], side: str) -> NDArray[np.float64]:
    import torch  # lazy: torch
    from transformers import AutoModelForCausalLM, AutoTokenizer  # lazy: transformers

    tokenizer = AutoTokenizer.from_pretrained(model_path)
    model = AutoModelForCausalLM.from_pretrained(model_path)
    model.eval()  # type: ignore[no-untyped-call]
    out = []
    with torch.no_grad():
        for pair in pairs:
            prompt_ids = tokenizer(pair.prompt, add_special_tokens=False)["input_ids"]
            response_ids = tokenizer(getattr(pair, side), add_special_tokens=False)["input_ids"]
            ids = torch.tensor([prompt_ids + response_ids])
            logps = torch.log_softmax(model(ids).logits[0, :-1].double(), dim=-1)
            targets = ids[0, 1:]
            token_logps = logps.gather(1, targets[:, None])[:, 0]
            out.append(float(token_logps[len(prompt_ids) - 1 :].sum()))
    return np.asarray(out)


def implicit_reward_margins(
    policy: str | os.PathLike[str],
    reference: str | os.PathLike[str],
    pairs: Sequence[TextPair],
    beta: float = 0.1,
) -> NDArray[np.float64]:
    """DPO's implicit reward margin ``beta * (log pi/pi_ref(chosen) - log pi/pi_ref(rejected))``
    summed over response tokens (one pair at a time)."""
    policy_path, reference_path = _check(policy), _check(reference)
    chosen = _response_logps(policy_path, pairs, "chosen") - _response_logps(
        reference_path, pairs, "chosen"
    )
    rejected = _response_logps(policy_path, pairs, "rejected") - _response_logps(
        reference_path, pairs, "rejected"
    )
    return beta * (chosen - rejected)
