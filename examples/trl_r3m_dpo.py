"""R^3M-DPO from your own TRL script: ``R3MDPOConfig`` and ``R3MDPOTrainer`` are used
exactly as TRL's ``DPOConfig`` and ``DPOTrainer`` (any dataset in TRL's preference format),
plus ``lam`` and a per-pair delta file at the end.

    python examples/trl_r3m_dpo.py --model PATH_TO_LOCAL_MODEL --data prefs.jsonl --out out
"""

from __future__ import annotations

import argparse
import json

from datasets import Dataset
from transformers import AutoModelForCausalLM, AutoTokenizer

from r3m.data import load_pairs
from r3m.lm.dpo import R3MDPOConfig, R3MDPOTrainer


def main() -> None:
    """Train, save, write delta.jsonl and print how many labels R^3M treated as corrupted."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", required=True, help="a local causal LM folder")
    parser.add_argument("--data", required=True, help="preference JSONL (TRL or HH format)")
    parser.add_argument("--out", required=True)
    parser.add_argument("--lam", type=float, default=0.1)
    args = parser.parse_args()
    rows = [
        {"id": p.id, "prompt": p.prompt, "chosen": p.chosen, "rejected": p.rejected}
        for p in load_pairs(args.data)
    ]
    tokenizer = AutoTokenizer.from_pretrained(args.model)
    if tokenizer.pad_token is None:
        tokenizer.pad_token = tokenizer.eos_token
    config = R3MDPOConfig(
        output_dir=args.out,
        lam=args.lam,
        beta=0.1,
        learning_rate=1e-3,
        num_train_epochs=1,
        per_device_train_batch_size=4,
        report_to=[],
        save_strategy="no",
        use_cpu=True,
    )
    trainer = R3MDPOTrainer(
        model=AutoModelForCausalLM.from_pretrained(args.model),
        args=config,
        processing_class=tokenizer,
        train_dataset=Dataset.from_list(rows),
    )
    trainer.train()
    trainer.save_model(args.out)
    deltas = [json.loads(line)["delta"] for line in trainer.write_deltas().read_text().splitlines()]
    print(f"{sum(d > 0 for d in deltas)} of {len(deltas)} labels treated as corrupted")


if __name__ == "__main__":
    main()
