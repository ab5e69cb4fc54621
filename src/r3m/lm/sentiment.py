"""A controlled-sentiment task with a known gold reward, the offline analog of DPO's IMDb
experiment: prompts that ask for an opinion, responses sampled from the reference policy,
gold reward = VADER compound sentiment of the response (in [-1, 1]).

Pieces, each one job:

- :func:`make_prompts`: templated opinion requests, deterministic under a generator;
- :func:`gold_reward`: VADER compound score of each response;
- :func:`sample`: temperature-1 completions from a local causal LM (optionally with LoRA
  adapters), batched, prompts left-padded;
- :func:`label_pairs`: two samples per prompt become a (chosen, rejected) pair by the gold
  reward (near-ties dropped), with stable ids;
- :func:`gold_evaluate`: a policy against the reference on held-out prompts: gold win rate,
  winning score ``(#win - #lose) / total + 1``, mean gold reward and a sample estimate of
  ``KL(policy || reference)``;
- the reference policy is SmolLM2-135M-Instruct from :func:`r3m.models.materialize_smollm2`.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from r3m.errors import InputError
from r3m.seeding import sampling_seed

__all__ = [
    "GoldEval",
    "chat_prompt",
    "gold_evaluate",
    "gold_reward",
    "label_pairs",
    "make_prompts",
    "sample",
]

TEMPLATES = (
    "Write a short review of {}.",
    "Tell me in two sentences what you think of {}.",
    "Describe your experience with {}.",
    "Give me your honest opinion about {}.",
    "Write a one-sentence comment about {}.",
    "How would you describe {} to a friend?",
    "Write a short social media post about {}.",
    "What was it like to try {}?",
)
SUBJECTS = (
    "the new Italian restaurant downtown", "your last flight", "the movie you saw last night",
    "a budget smartphone", "the city bus service", "a rainy Monday morning", "your new laptop",
    "a crowded shopping mall", "the local library", "a weekend camping trip", "online banking",
    "a long train journey", "the hotel you stayed in", "a cheap pair of headphones",
    "your neighbour's dog", "a cooking class", "the dentist", "a popular video game",
    "a modern art museum", "the weather this week", "a fast food burger", "a yoga class",
    "a used car you bought", "your first day at a new job", "a music festival",
    "a self-checkout machine", "a thriller novel", "the gym near your house",
    "a coffee shop chain", "a customer support call", "a pizza delivery", "a city park",
    "a science fiction series", "an electric scooter", "a hiking trail", "a wedding you attended",
    "a theme park", "a language learning app", "a farmers market", "a winter holiday",
    "a new pair of running shoes", "a board game night", "the school cafeteria",
    "a smartwatch", "a road trip", "an airport lounge", "a street food market",
    "a home printer", "a jazz concert", "a car rental company",
)  # fmt: skip


def chat_prompt(request: str) -> str:
    """The SmolLM2 chat template around one user request, ready for the assistant's reply
    (no system turn: shorter sequences, a cheaper step on a CPU)."""
    return f"<|im_start|>user\n{request}<|im_end|>\n<|im_start|>assistant\n"


def make_prompts(rng: np.random.Generator) -> list[str]:
    """All ``len(TEMPLATES) * len(SUBJECTS)`` (400) requests, shuffled by ``rng``, each
    wrapped by :func:`chat_prompt`."""
    requests = [t.format(s) for t in TEMPLATES for s in SUBJECTS]
    order = rng.permutation(len(requests))
    return [chat_prompt(requests[i]) for i in order]


def gold_reward(responses: Sequence[str]) -> np.ndarray:
    """VADER compound sentiment of each response, shape ``(n,)``, in [-1, 1]."""
    from vaderSentiment.vaderSentiment import SentimentIntensityAnalyzer  # lazy: vaderSentiment

    analyzer = SentimentIntensityAnalyzer()
    return np.array([analyzer.polarity_scores(r)["compound"] for r in responses], dtype=float)


def _load(
    model_path: str | os.PathLike[str], adapter: str | os.PathLike[str] | None, device: str
) -> Any:
    from transformers import AutoModelForCausalLM  # lazy: transformers

    model: Any = AutoModelForCausalLM.from_pretrained(str(model_path))
    if adapter is not None:
        from peft import PeftModel  # lazy: peft

        model = PeftModel.from_pretrained(model, str(adapter)).merge_and_unload()
    model.eval()
    return model.to(device)


def sample(
    model: Any,
    tokenizer: Any,
    prompts: Sequence[str],
    seed: int,
    max_new_tokens: int = 32,
    batch_size: int = 32,
) -> list[str]:
    """One temperature-1 completion per prompt (special tokens dropped). ``seed`` seeds torch
    before each batch, so a prompt list gives the same samples from the same model."""
    import torch  # lazy: torch

    tokenizer.padding_side = "left"
    outputs: list[str] = []
    for start in range(0, len(prompts), batch_size):
        torch.manual_seed(sampling_seed(seed, start))
        batch = tokenizer(
            list(prompts[start : start + batch_size]),
            return_tensors="pt",
            padding=True,
            add_special_tokens=False,
        ).to(model.device)
        with torch.no_grad():
            tokens = model.generate(
                **batch,
                max_new_tokens=max_new_tokens,
                do_sample=True,
                temperature=1.0,
                top_p=1.0,
                top_k=0,
                pad_token_id=tokenizer.pad_token_id,
            )
        outputs += tokenizer.batch_decode(
            tokens[:, batch["input_ids"].shape[1] :], skip_special_tokens=True
        )
    return [o.strip() for o in outputs]


def label_pairs(
    prompts: Sequence[str], *samples: Sequence[str], min_gap: float = 0.1
) -> list[dict[str, Any]]:
    """Pairs labelled by the gold reward from ``K = len(samples)`` responses per prompt
    (``samples[k][i]`` answers ``prompts[i]``): every two responses of a prompt make a pair,
    ``chosen`` the one with the larger VADER score; pairs whose scores differ by less than
    ``min_gap`` (or with an empty response) are dropped.

    With more than two responses a prompt, each response sits in several pairs, so a flipped
    label contradicts the others (a policy cannot fit it without breaking them), as a
    reward shared by many segments does in control. Ids: the prompt index for ``K = 2``,
    else ``100 * prompt index + pair index``; stable across flip rates and seeds."""
    if len(samples) < 2 or len(samples) > 14:
        raise InputError(f"label_pairs needs 2 to 14 responses a prompt, got {len(samples)}")
    golds = [gold_reward(responses) for responses in samples]
    combos = [(a, b) for a in range(len(samples)) for b in range(a + 1, len(samples))]
    rows = []
    for i, prompt in enumerate(prompts):
        for number, (a, b) in enumerate(combos):
            ra, rb, ga, gb = samples[a][i], samples[b][i], golds[a][i], golds[b][i]
            if abs(ga - gb) < min_gap or not ra or not rb:
                continue
            chosen, rejected = (ra, rb) if ga > gb else (rb, ra)
            rows.append(
                {"id": i if len(samples) == 2 else 100 * i + number, "prompt": prompt,
                 "chosen": chosen, "rejected": rejected, "gold_gap": float(abs(ga - gb))}
            )  # fmt: skip
    return rows


@dataclass(frozen=True)
class GoldEval:
    """A policy against the reference on held-out prompts, judged by the gold reward."""

    win_rate: float
    """Share of prompts where the policy's response scores higher."""
    lose_rate: float
    """Share where the reference's scores higher."""
    winning_score: float
    """``(#win - #lose) / total + 1`` (the paper's score; 1 = parity)."""
    gold_mean: float
    """Mean gold reward of the policy's responses."""
    reference_gold_mean: float
    """Mean gold reward of the reference's responses."""
    kl: float
    """Mean over prompts of ``sum_t log pi(y_t) - log pi_ref(y_t)`` on the policy's samples."""
    prompts: int
    """Number of held-out prompts."""


def _sequence_logprobs(
    model: Any, tokenizer: Any, prompts: Sequence[str], responses: Sequence[str]
) -> np.ndarray:
    import torch  # lazy: torch

    tokenizer.padding_side = "right"
    out = []
    for start in range(0, len(prompts), 16):
        ps, rs = prompts[start : start + 16], responses[start : start + 16]
        prompt_ids = [tokenizer(p, add_special_tokens=False)["input_ids"] for p in ps]
        full = tokenizer([p + r for p, r in zip(ps, rs, strict=True)], return_tensors="pt",
                         padding=True, add_special_tokens=False).to(model.device)  # fmt: skip
        with torch.no_grad():
            logits = model(**full).logits[:, :-1].float()
        logp = torch.log_softmax(logits, -1).gather(-1, full["input_ids"][:, 1:, None])[..., 0]
        mask = full["attention_mask"][:, 1:].clone()
        for row, ids in enumerate(prompt_ids):
            mask[row, : len(ids) - 1] = 0
        out.append((logp * mask).sum(-1).cpu().numpy())
    return np.concatenate(out)


def gold_evaluate(
    model_path: str | os.PathLike[str],
    adapter: str | os.PathLike[str] | None,
    prompts: Sequence[str],
    reference_responses: Sequence[str],
    seed: int,
    max_new_tokens: int = 32,
    device: str = "cpu",
) -> tuple[GoldEval, list[str]]:
    """Sample the policy (``model_path`` plus ``adapter``, or a full model folder as
    ``model_path`` with ``adapter=None``) on ``prompts`` and compare with the reference's
    responses by gold reward; returns the summary and the policy's responses."""
    from transformers import AutoTokenizer  # lazy: transformers

    tokenizer = AutoTokenizer.from_pretrained(str(model_path))
    policy = _load(model_path, adapter, device)
    responses = sample(policy, tokenizer, prompts, seed, max_new_tokens)
    gold, ref_gold = gold_reward(responses), gold_reward(reference_responses)
    wins, losses = float(np.mean(gold > ref_gold)), float(np.mean(gold < ref_gold))
    logp = _sequence_logprobs(policy, tokenizer, prompts, responses)
    del policy
    reference = _load(model_path, None, device) if adapter is not None else None
    logp_ref = (
        _sequence_logprobs(reference, tokenizer, prompts, responses)
        if reference is not None
        else logp
    )
    summary = GoldEval(
        win_rate=wins,
        lose_rate=losses,
        winning_score=wins - losses + 1.0,
        gold_mean=float(gold.mean()),
        reference_gold_mean=float(ref_gold.mean()),
        kl=float(np.mean(logp - logp_ref)),
        prompts=len(prompts),
    )
    return summary, responses
