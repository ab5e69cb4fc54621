"""Step-time overhead of R^3M-DPO over TRL's DPO (``loss_type="sigmoid"``).

Both trainers are built on the same small causal LM (a Llama from a config, 2 layers of width
128, over a word-level tokenizer trained here: no hub) and the same preference data; each
timed step is ``trainer.training_step`` (policy and reference forward, loss, backward) on the
same collated batch, no optimizer step, so only the loss path differs. The two sides alternate
inside each repeat (machine drift hits both alike); the ratio R^3M/DPO is taken per repeat and
min/median/max are reported.

Run: ``python benchmarks/dpo_overhead.py [--repeats 20] [--inner 10] [--batch 8] [--json OUT]``
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import tempfile
import time
from typing import Any

import numpy as np
import torch

WORDS = [f"w{i}" for i in range(200)]


def _tokenizer() -> Any:
    from tokenizers import Tokenizer, models, pre_tokenizers, trainers
    from transformers import PreTrainedTokenizerFast

    tokenizer = Tokenizer(models.WordLevel(unk_token="[UNK]"))
    tokenizer.pre_tokenizer = pre_tokenizers.Whitespace()
    trainer = trainers.WordLevelTrainer(special_tokens=["[PAD]", "[UNK]", "[EOS]"])
    tokenizer.train_from_iterator([" ".join(WORDS)] * 4, trainer=trainer)
    return PreTrainedTokenizerFast(
        tokenizer_object=tokenizer, pad_token="[PAD]", unk_token="[UNK]", eos_token="[EOS]"
    )


def _rows(n: int, rng: np.random.Generator) -> list[dict[str, Any]]:
    def text(length: int) -> str:
        return " " + " ".join(rng.choice(WORDS, size=length).tolist())

    return [
        {"id": i, "prompt": text(16).strip(), "chosen": text(24), "rejected": text(24)}
        for i in range(n)
    ]


def _trainers(batch: int, out: str) -> tuple[Any, Any]:
    from datasets import Dataset
    from transformers import LlamaConfig, LlamaForCausalLM
    from trl.trainer.dpo_config import DPOConfig
    from trl.trainer.dpo_trainer import DPOTrainer

    from r3m.lm.dpo import R3MDPOConfig, R3MDPOTrainer

    tokenizer = _tokenizer()
    torch.manual_seed(0)
    config = LlamaConfig(
        vocab_size=tokenizer.vocab_size, hidden_size=128, intermediate_size=256,
        num_hidden_layers=2, num_attention_heads=4, num_key_value_heads=4,
        max_position_embeddings=128, pad_token_id=tokenizer.pad_token_id,
        eos_token_id=tokenizer.eos_token_id,
    )  # fmt: skip
    base = os.path.join(out, "base")  # TRL loads its reference copy from the model's path
    LlamaForCausalLM(config).save_pretrained(base)
    tokenizer.save_pretrained(base)
    data = Dataset.from_list(_rows(4 * batch, np.random.default_rng(0)))
    common: dict[str, Any] = {
        "per_device_train_batch_size": batch, "report_to": [], "save_strategy": "no",
        "use_cpu": True, "bf16": False, "beta": 0.1, "max_length": 128,
    }  # fmt: skip
    dpo = DPOTrainer(
        model=LlamaForCausalLM.from_pretrained(base),
        args=DPOConfig(output_dir=os.path.join(out, "dpo"), loss_type=["sigmoid"], **common),
        processing_class=tokenizer,
        train_dataset=data,
    )
    r3m = R3MDPOTrainer(
        model=LlamaForCausalLM.from_pretrained(base),
        args=R3MDPOConfig(output_dir=os.path.join(out, "r3m"), lam=0.7, **common),
        processing_class=tokenizer,
        train_dataset=data,
    )
    return dpo, r3m


def _step_time(trainer: Any, batch: dict[str, Any], inner: int) -> float:
    model = trainer.model
    start = time.perf_counter()
    for _ in range(inner):
        model.zero_grad(set_to_none=True)
        trainer.training_step(model, batch)
    return (time.perf_counter() - start) / inner


def run(repeats: int, inner: int, batch: int) -> dict[str, float]:
    """Measure; returns the ratio statistics and both median step times."""
    with tempfile.TemporaryDirectory() as out:
        dpo, r3m = _trainers(batch, out)
        sides = {}
        for name, trainer in (("dpo", dpo), ("r3m", r3m)):
            rows = [trainer.train_dataset[i] for i in range(batch)]
            sides[name] = (trainer, trainer.data_collator(rows))
            trainer.create_optimizer_and_scheduler(num_training_steps=1)
            trainer.current_gradient_accumulation_steps = 1  # set by train() otherwise
            _step_time(trainer, sides[name][1], inner)  # warm-up
        ratios, times = [], {"dpo": [], "r3m": []}
        for k in range(repeats):
            order = ("dpo", "r3m") if k % 2 == 0 else ("r3m", "dpo")
            measured = {name: _step_time(*sides[name], inner) for name in order}
            for name, value in measured.items():
                times[name].append(value)
            ratios.append(measured["r3m"] / measured["dpo"])
    return {
        "ratio_min": min(ratios),
        "ratio_median": statistics.median(ratios),
        "ratio_max": max(ratios),
        "dpo_ms_median": 1e3 * statistics.median(times["dpo"]),
        "r3m_ms_median": 1e3 * statistics.median(times["r3m"]),
    }


def main() -> None:
    """Parse arguments, run, print a Markdown table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20, help="timed repeats")
    parser.add_argument("--inner", type=int, default=10, help="steps per timed repeat")
    parser.add_argument("--batch", type=int, default=8, help="pairs per step")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--json", default=None, help="also write the row as JSON here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    row = run(args.repeats, args.inner, args.batch)
    print(
        f"torch {torch.__version__}, {platform.processor() or platform.machine()}, "
        f"{args.threads} thread(s), {args.repeats} repeats x {args.inner} steps, "
        f"batch {args.batch} pairs"
    )
    print("| DPO ms/step | R^3M-DPO ms/step | ratio min | median | max |")
    print("|---|---|---|---|---|")
    print(
        f"| {row['dpo_ms_median']:.2f} | {row['r3m_ms_median']:.2f} | {row['ratio_min']:.3f} | "
        f"{row['ratio_median']:.3f} | {row['ratio_max']:.3f} |"
    )
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(row, handle, indent=2)


if __name__ == "__main__":
    main()
