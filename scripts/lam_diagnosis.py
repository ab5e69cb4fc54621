"""Margins of the control reward across training: what sets the scale lambda acts on.

On the bench's HalfCheetah-v5 pool (the cells of ``r3m bench``: same pairs, labels,
initialization, minibatch order), CE is trained under the paper's three noise models in
four settings: r3m's reward trainer as control uses it (standardized inputs, weight decay
3e-2), the same with weight decay 3e-3 and 0, and the paper's (raw inputs, no weight decay).
Each epoch records the quantiles of the oriented margins of clean and corrupted training
pairs and the share of pairs below the R^3M threshold of each lambda.

Run: ``python scripts/lam_diagnosis.py --out docs/results/lam [--seeds 3] [--epochs 30]``
(about 2 minutes on one core; the pool is built once and cached).
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

import torch

from r3m.bench.config import BenchConfig
from r3m.bench.margins import LAMS, MarginSetting, margin_trajectories
from r3m.bench.pools import load_pool
from r3m.plots import plot_margin_trajectories
from r3m.runs import atomic_write_json, atomic_write_text, claim_output

NOISES = ("stochastic:tau=1", "myopic:gamma=0.5", "irrational:p=1/2")
SETTINGS = [
    MarginSetting("std inputs, wd 3e-2 (control default)", "ce", None, 3e-2),
    MarginSetting("std inputs, wd 3e-3", "ce", None, 3e-3),
    MarginSetting("std inputs, wd 0", "ce", None, 0.0),
    MarginSetting("raw inputs, wd 0 (paper)", "ce", None, 0.0, standardize=False),
]


def _table(rows: list[dict[str, object]], epochs: int) -> str:
    lines = [
        f"Oriented margins of the training pairs after {epochs} epochs of CE (mean over seeds): "
        "median of clean and of corrupted pairs, their spread (standard deviation over all "
        "pairs), and the share of pairs below the R^3M threshold log(1/lam - 1).",
        "",
        "| noise | setting | clean median | corrupted median | std | "
        + " | ".join(f"below lam {lam}" for lam in LAMS)
        + " |",
        "|---|---|---|---|---|" + "---|" * len(LAMS),
    ]
    last = [r for r in rows if r["epoch"] == epochs]
    keys = list(dict.fromkeys((r["noise"], r["setting"]) for r in last))
    for noise, setting in keys:
        mine = [r for r in last if r["noise"] == noise and r["setting"] == setting]

        def mean(key: str, mine: list[dict[str, object]] = mine) -> float:
            return statistics.fmean(float(r[key]) for r in mine if key in r)  # type: ignore[arg-type]

        cells = [mean("clean_q50"), mean("corrupted_q50"), mean("std")]
        cells += [mean(f"below_lam_{lam}") for lam in LAMS]
        lines.append(f"| {noise} | {setting} | " + " | ".join(f"{v:.2f}" for v in cells) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    """Train, record, write ``margins.json``, ``margins.md`` and ``margins.png``."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--cache", type=Path, default=None)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--epochs", type=int, default=30)
    args = parser.parse_args()
    torch.set_num_threads(1)
    config = BenchConfig()
    pool = load_pool(config.pool_config("HalfCheetah-v5"), args.cache)
    rows = []
    for noise in NOISES:
        for seed in range(args.seeds):
            rows += margin_trajectories(config, pool, noise, seed, SETTINGS, args.epochs)
    out = claim_output(
        args.out, "lam-diagnosis", writes=("margins.json", "margins.md", "margins.png")
    )
    atomic_write_json(out / "margins.json", rows)
    command = (
        f"python scripts/lam_diagnosis.py --out {args.out} --seeds {args.seeds} "
        f"--epochs {args.epochs}"
    )
    atomic_write_text(out / "margins.md", f"Made by `{command}`.\n\n" + _table(rows, args.epochs))
    plot_margin_trajectories(rows, out / "margins.png")
    print(_table(rows, args.epochs))


if __name__ == "__main__":
    main()
