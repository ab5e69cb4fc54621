"""The audits behind docs/results/audit-default.md: the default encoder path, chosen by its plan.

    python scripts/audit_default.py encode            # one cold pass each: MiniLM, SmolLM2
    python scripts/audit_default.py design            # seeds 0-4, every candidate
    python scripts/audit_default.py held-out --chosen E   # seeds 20-29, every candidate

Every audit is ``r3m.audit.audit(DATA, inject_flips=0.1, seed=S, encoder=E,
precision="bfloat16", threads=2)``, the Python form of ``r3m audit DATA --inject-flips 0.1
--seed S --encoder E --precision bfloat16 --threads 2``; its row (AUROC, precision at 10%,
seconds) appends to ``docs/results/audit-default/rows.jsonl`` and a rerun skips finished
rows. ``encode`` fills the feature cache (``runs/cache``) with one pass for each encoder and
records each pass's wall time. The table is rewritten from all rows after each command.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT.parent / "shared" / "data" / "hh-rlhf-harmless-base" / "test.jsonl.gz"
OUT = ROOT / "docs" / "results" / "audit-default"
CACHE = ROOT / "runs" / "cache"
CANDIDATES = ("minilm", "smollm2@20")
DESIGN_SEEDS = tuple(range(5))
HELD_OUT_SEEDS = tuple(range(20, 30))
PRECISION = "bfloat16"
THREADS = 2


def _rows() -> list[dict[str, Any]]:
    from r3m.runs import read_metrics

    return read_metrics(OUT / "rows.jsonl")


def encode() -> None:
    """Fill the cache: MiniLM, then the SmolLM2 layers in one pass; time each."""
    import torch

    from r3m.audit.features import encode_pairs_jointly, encoder_for, pair_features
    from r3m.data import load_pairs
    from r3m.runs import append_jsonl

    torch.set_num_threads(THREADS)
    pairs = load_pairs(DATA)
    start = time.perf_counter()
    pair_features(pairs, encoder_for("minilm", CACHE, CACHE / "models", PRECISION))
    passes = [{"pass": "minilm", "seconds": time.perf_counter() - start}]
    start = time.perf_counter()
    layers = [c for c in CANDIDATES if c.startswith("smollm2@")]
    encoders = [encoder_for(name, CACHE, CACHE / "models", PRECISION) for name in layers]
    for encoder in encoders[1:]:
        encoder.model = encoders[0].model  # type: ignore[union-attr]  # one model serves all
    encode_pairs_jointly(encoders, pairs)  # type: ignore[arg-type]
    passes.append({"pass": "+".join(layers), "seconds": time.perf_counter() - start})
    for row in passes:
        print(f"{row['pass']}: {row['seconds']:.0f} s", flush=True)
        append_jsonl(OUT / "encode.jsonl", {**row, "threads": THREADS, "precision": PRECISION})


def run(cells: list[tuple[str, int]], split: str) -> None:
    """Audit every (encoder, seed) cell not yet in the rows."""
    from r3m.audit import audit
    from r3m.runs import append_jsonl

    done = {(r["encoder"], r["seed"]) for r in _rows()}
    for encoder, seed in cells:
        if (encoder, seed) in done:
            continue
        start = time.perf_counter()
        result = audit(
            DATA, encoder=encoder, precision=PRECISION, threads=THREADS, inject_flips=0.1,
            seed=seed, cache=CACHE,
        )  # fmt: skip
        detection = result.summary["detection"]
        row = {
            "split": split,
            "encoder": encoder,
            "seed": seed,
            "precision": PRECISION,
            "auroc": detection["auroc"],
            "precision_at_k": detection["precision_at_k"],
            "seconds": time.perf_counter() - start,
        }
        print(json.dumps(row), flush=True)
        append_jsonl(OUT / "rows.jsonl", row)


def table() -> str:
    """Per split and encoder: AUROC mean [95% t-interval] and per seed; held-out rows paired
    against MiniLM."""
    from r3m.stats import paired, summarize

    rows = _rows()
    lines = ["| split | encoder | seeds | AUROC mean [95% CI] | per seed | vs minilm (paired) |"]
    lines.append("|---|---|---|---|---|---|")
    for split in ("design", "held-out"):
        mine = [r for r in rows if r["split"] == split]
        for encoder in dict.fromkeys(r["encoder"] for r in mine):
            by_seed = {r["seed"]: r["auroc"] for r in mine if r["encoder"] == encoder}
            seeds = sorted(by_seed)
            s = summarize([by_seed[x] for x in seeds])
            base = {r["seed"]: r["auroc"] for r in mine if r["encoder"] == "minilm"}
            versus = ""
            if encoder != "minilm" and all(x in base for x in seeds):
                p = paired([by_seed[x] for x in seeds], [base[x] for x in seeds])
                versus = f"{p.markdown()}, ahead on {p.ahead} of {p.n}"
            per = " / ".join(f"{by_seed[x]:.3f}" for x in seeds)
            lines.append(
                f"| {split} | {encoder} | {seeds[0]}-{seeds[-1]} | {s.mean:.3f} "
                f"[{s.low:.3f}, {s.high:.3f}] | {per} | {versus} |"
            )
    return "\n".join(lines) + "\n"


def main() -> None:
    """Run one step of the plan, then rewrite the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("step", choices=("encode", "design", "held-out", "table"))
    parser.add_argument("--chosen", default=None, help="held-out: the design's choice")
    args = parser.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    if args.step == "encode":
        encode()
    elif args.step == "design":
        run([(e, s) for e in CANDIDATES for s in DESIGN_SEEDS], "design")
    elif args.step == "held-out":
        if args.chosen not in CANDIDATES:
            parser.error(f"--chosen must be one of {', '.join(CANDIDATES)}")
        run([(e, s) for s in HELD_OUT_SEEDS for e in CANDIDATES], "held-out")
    from r3m.runs import atomic_write_text

    text = table()
    atomic_write_text(OUT / "table.md", text)
    print(text)


if __name__ == "__main__":
    main()
