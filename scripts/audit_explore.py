"""The head/feature exploration behind the ridge default of docs/results/audit.md.

Each argument is ``ENCODER[,key=value...]`` (AuditConfig fields, e.g.
``smollm2@20,head=linear,weight_decay=1.0,epochs=40``); for each it prints one JSON line with
the AUROC of the cross-fitted **CE** margins against 10% injected flips, and the held-out
agreement with the noisy labels (``noisy_acc``, needs no truth) and with the true ones. Uses the
embedding caches in runs/cache (run ``scripts/audit_results.py`` first).

Run: ``python scripts/audit_explore.py "smollm2@20" "smollm2@20,head=linear,weight_decay=1.0"``
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from r3m.audit.config import AuditConfig
from r3m.audit.core import auroc, cross_fit, with_injected_flips
from r3m.audit.features import encoder_for, pair_features
from r3m.data import load_pairs

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT.parent / "shared" / "data" / "hh-rlhf-harmless-base" / "test.jsonl.gz"
CACHE = ROOT / "runs" / "cache"


def explore(spec: str, pairs: list[Any]) -> dict[str, Any]:
    """One line of results for ``spec``."""
    name, _, rest = spec.partition(",")
    settings: dict[str, Any] = {}
    for item in filter(None, rest.split(",")):
        key, value = item.split("=")
        settings[key] = (
            float(value)
            if key in ("lr", "weight_decay")
            else int(value)
            if value.isdigit()
            else value
        )
    chosen, rejected = pair_features(pairs, encoder_for(name, CACHE, CACHE / "models"))
    config = AuditConfig(inject_flips=0.1, **settings)
    first, second, truth = with_injected_flips(chosen, rejected, config)
    start = time.perf_counter()
    margin = cross_fit(first, second, config, "ce", 0.5)
    return {
        "encoder": name,
        **settings,
        "auroc": round(auroc(-margin, truth), 4),
        "noisy_acc": round(float(np.mean(margin > 0)), 4),
        "true_acc": round(float(np.mean(np.where(truth, -margin, margin) > 0)), 4),
        "s": round(time.perf_counter() - start, 1),
    }


def main() -> None:
    """Print one JSON line per argument."""
    torch.set_num_threads(1)
    pairs = load_pairs(DATA)
    for spec in sys.argv[1:]:
        print(json.dumps(explore(spec, pairs)), flush=True)


if __name__ == "__main__":
    main()
