"""The audit's rankings beside cleanlab's and the robust losses' on the HH harmless file
(docs/results/audit-compare.md): same features, same folds, same injected flips.

    python scripts/audit_compare.py --threads 2

For each preset (fast: MiniLM; strong: SmolLM2 layer 20) and each seed, 10% of the pairs are
swapped (the seed draws them, the folds and the heads) and every ranking of
:func:`r3m.audit.compare.compare_rankings` is scored against that truth. Seeds 10-14 were
fixed before any of them was run: seeds 0-2 chose the audit's defaults (docs/results/audit.md),
so these five measure them. Rows append to ``rows.jsonl`` as each (preset, seed) finishes and
a rerun skips the finished ones; the table is rewritten from all rows at the end.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import torch

from r3m.audit.compare import SHARES, compare_rankings
from r3m.audit.config import AuditConfig
from r3m.audit.features import PRESETS, encoder_for, pair_features
from r3m.data import load_pairs
from r3m.runs import atomic_write_text, default_cache_dir
from r3m.stats import paired, summarize

DATA = Path(__file__).resolve().parents[2] / "shared/data/hh-rlhf-harmless-base/test.jsonl.gz"
SEEDS = (10, 11, 12, 13, 14)
INJECT = 0.1


def _read(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text("utf-8").splitlines() if line]


def _cell(values: list[float]) -> str:
    s = summarize(values)
    return f"{s.mean:.3f} [{s.low:.3f}, {s.high:.3f}]"


def table(rows: list[dict[str, Any]]) -> str:
    """The Markdown table of ``rows``: per preset and ranking, the mean over seeds with its
    95% interval, and AUROC paired against the audit's own ranking (r3m)."""
    lines = []
    for preset in dict.fromkeys(r["preset"] for r in rows):
        mine = [r for r in rows if r["preset"] == preset]
        seeds = sorted({r["seed"] for r in mine})
        names = list(dict.fromkeys(r["ranking"] for r in mine))

        def values(
            name: str, key: str, of: list[dict[str, Any]] = mine, seeds: list[int] = seeds
        ) -> list[float]:
            by_seed = {r["seed"]: r.get(key, float("nan")) for r in of if r["ranking"] == name}
            return [by_seed.get(seed, float("nan")) for seed in seeds]

        lines += [
            f"### {preset} (`--preset {preset}`: {PRESETS[preset]}), seeds "
            f"{', '.join(map(str, seeds))}",
            "",
            "| ranking | AUROC | AUROC - r3m (paired) | "
            + " | ".join(f"precision@{s:.0%}" for s in SHARES)
            + " | flagged share | flagged precision | flagged recall |",
            "|---|---|---|" + "---|" * len(SHARES) + "---|---|---|",
        ]
        for name in names:
            flags = [
                _cell(values(name, key)) if name in ("r3m", "cleanlab-find-label-issues") else "-"
                for key in ("flagged_share", "flagged_precision", "flagged_recall")
            ]
            versus = (
                "-"
                if name == "r3m"
                else paired(values(name, "auroc"), values("r3m", "auroc")).markdown()
            )
            lines.append(
                f"| {name} | {_cell(values(name, 'auroc'))} | {versus} | "
                + " | ".join(_cell(values(name, f"precision@{s:.0%}")) for s in SHARES)
                + " | "
                + " | ".join(flags)
                + " |"
            )
        lines.append("")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("docs/results/audit/compare"))
    parser.add_argument("--presets", nargs="+", default=["fast", "strong"], choices=list(PRESETS))
    parser.add_argument("--seeds", nargs="+", type=int, default=list(SEEDS))
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--cache", type=Path, default=None)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    args.out.mkdir(parents=True, exist_ok=True)
    rows_path = args.out / "rows.jsonl"
    done = {(r["preset"], r["seed"]) for r in _read(rows_path)}
    pairs = load_pairs(DATA)
    cache = args.cache or default_cache_dir()
    for preset in args.presets:
        todo = [seed for seed in args.seeds if (preset, seed) not in done]
        if not todo:
            continue
        chosen, rejected = pair_features(
            pairs, encoder_for(PRESETS[preset], cache, cache / "models")
        )
        for seed in todo:
            start = time.perf_counter()
            config = AuditConfig(inject_flips=INJECT, seed=seed)
            rows = compare_rankings(chosen, rejected, config)
            seconds = round(time.perf_counter() - start, 1)
            with rows_path.open("a", encoding="utf-8") as handle:
                for row in rows:
                    handle.write(json.dumps({"preset": preset, "seed": seed, **row,
                                             "seconds": seconds}) + "\n")  # fmt: skip
            r3m = rows[0]
            print(f"{preset} seed {seed}: r3m AUROC {r3m['auroc']:.3f} ({seconds:.0f} s)")
    atomic_write_text(args.out / "table.md", table(_read(rows_path)))
    print(f"wrote {args.out}/rows.jsonl and table.md")


if __name__ == "__main__":
    main()
