"""``make demo`` / ``r3m control demo``: what R^3M does, in two parts.

1. **Paired, on fixed data** (the benchmark's design, :mod:`r3m.bench.cells`): the Hopper-v5
   pool of ``r3m bench`` and the paper's irrational teacher at p = 1/2 (in every 64 pairs
   the 8 with the largest true gap are reversed), seeds 10-19. Each seed draws its pairs,
   labels, initial weights and minibatch order once, and CE, R^3M at its default
   (``lam_share`` 0.2) and Dr. DPO (the strongest robust peer of the benchmark) all train on
   them with one fixed setting (weight decay 3e-3, 10 epochs). Printed: held-out accuracy
   against the true order, each method minus CE with a 95% interval, and the precision and
   recall of R^3M's ``delta > 0`` for the corrupted labels. The noise and the setting were
   chosen on seeds 0-9 (``python scripts/demo_setting.py``: where R^3M's default gains most
   over CE, among 2 noises x 3 weight decays x 2 epoch counts); seeds 10-19 were not used
   for the choice.
2. **End to end, one seed** (a demonstration, not a comparison): PPO on HalfCheetah-v5 with
   R^3M's reward learned online from a stochastic teacher, beside PPO on the true reward.

Part 1 writes ``OUT/paired/results.jsonl``; part 2 the run folders ``OUT/oracle`` and
``OUT/r3m`` (resumable); both end in ``OUT/figures/demo.png`` and ``OUT/figures/table.md``.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import Any

from r3m.bench.config import BenchConfig
from r3m.bench.pools import load_pool
from r3m.control.config import ControlConfig
from r3m.control.report import format_table, load_runs, summarize_groups
from r3m.plots import plot_demo
from r3m.runs import atomic_write_text, claim_output, write_jsonl
from r3m.stats import paired, summarize
from r3m.workers import run_in_processes, usable_cores

__all__ = ["DEMO", "PAIRED", "PAIRED_FITS", "demo_configs", "paired_table", "run_demo"]

DEMO = ControlConfig(
    env_id="HalfCheetah-v5",
    timesteps=200_000,
    noise="stochastic:tau=1.0",
    initial_pairs=200,
    pairs_per_stage=90,  # 200 + 20 stages x 90 = 2,000 labels
    progress=False,
)
"""Part 2: R^3M at its default (nothing set); the oracle differs only in ``oracle``."""

PAIRED = BenchConfig(
    pools=("Hopper-v5",),
    noises=("irrational:p=1/2",),
    methods=("ce", "r3mq", "drdpo"),
    seeds=10,
    seed=10,
    weight_decays=(3e-3,),
    epochs=(10,),
    workers=2,
)
"""Part 1: the benchmark's Hopper-v5 pool and design, one noise, 10 paired seeds (10-19)."""

PAIRED_FITS: tuple[tuple[str, float | None, float], ...] = (
    ("ce", None, 3e-3),
    ("r3mq", 0.2, 3e-3),
    ("drdpo", 1.0, 3e-3),
)
"""``(registry loss, parameter, weight decay)``: CE, R^3M at its default ``lam_share`` 0.2
(the registry's ``r3mq``) and Dr. DPO at its default."""

LABELS = {"ce": "CE", "r3mq": "R^3M (default)", "drdpo": "Dr. DPO"}


def demo_configs(base: ControlConfig = DEMO) -> dict[str, ControlConfig]:
    """Part 2's two runs: the oracle and R^3M, same seed and budget."""
    return {"oracle": dataclasses.replace(base, oracle=True), "r3m": base}


def _say(line: str) -> None:
    print(f"r3m demo: {line}", file=sys.stderr, flush=True)


def _run_one(item: tuple[ControlConfig, Path, bool]) -> dict[str, Any]:
    from r3m.control.loop import train_control  # lazy: torch

    config, folder, resume = item
    summary = train_control(config, folder, resume=resume, status=_say)
    print(f"finished {folder.name}: final true return {summary['final_return']:.0f}", flush=True)
    return summary


def _paired_cell(
    config: BenchConfig, fits: tuple[tuple[str, float | None, float], ...], seed: int
) -> list[dict[str, Any]]:
    import torch  # lazy: torch

    from r3m.bench.cells import _pool, run_cell  # lazy: torch

    torch.set_num_threads(1)
    pool = _pool(config, config.pools[0], None)  # read once per worker process, as the bench
    return run_cell(config, pool, config.noises[0], seed, fits=list(fits))


def run_paired(
    out: Path,
    config: BenchConfig = PAIRED,
    fits: tuple[tuple[str, float | None, float], ...] = PAIRED_FITS,
    workers: int = 2,
) -> list[dict[str, Any]]:
    """Part 1: every seed's fits, one row a (seed, method), also written to
    ``out/results.jsonl``."""

    load_pool(config.pool_config(config.pools[0]), progress=True)  # generated once, cached
    seeds = range(config.seed, config.seed + config.seeds)
    jobs = [(config, fits, seed) for seed in seeds]
    rows: list[dict[str, Any]] = []
    if workers == 1:
        for job in jobs:
            rows += _paired_cell(*job)
    else:
        for _, cell in run_in_processes(_paired_cell, jobs, workers):
            rows += cell
    rows.sort(key=lambda r: (r["seed"], [f[0] for f in fits].index(r["method"])))
    out.mkdir(parents=True, exist_ok=True)
    write_jsonl(out / "results.jsonl", rows)
    return rows


def paired_table(rows: list[dict[str, Any]], config: BenchConfig = PAIRED) -> str:
    """Part 1 as Markdown: accuracy per method, each minus CE (95% interval, seeds ahead),
    and R^3M's flagged set against the flipped labels."""

    methods = list(dict.fromkeys(r["method"] for r in rows))
    by = {m: {r["seed"]: r for r in rows if r["method"] == m} for m in methods}
    seeds = sorted(by["ce"])
    n = len(seeds)
    lines = [
        f"Held-out accuracy against the true order, {config.pools[0]}, "
        f"{config.noises[0]}, {n} paired seeds (mean, 95% interval):",
        "",
        "| method | accuracy | minus CE | seeds ahead of CE |",
        "|---|---|---|---|",
    ]
    ce = [by["ce"][s]["test_acc"] for s in seeds]
    for method in methods:
        acc = [by[method][s]["test_acc"] for s in seeds]
        s = summarize(acc)
        interval = f"{s.mean:.3f} [{s.low:.3f}, {s.high:.3f}]"
        if method == "ce":
            lines.append(f"| {LABELS.get(method, method)} | {interval} | | |")
            continue
        p = paired(acc, ce)
        lines.append(f"| {LABELS.get(method, method)} | {interval} | {p.markdown()} | "
                     f"{p.ahead} of {p.n} |")  # fmt: skip
    flagger = next((m for m in methods if "precision" in by[m][seeds[0]]), None)
    if flagger is not None:
        flags = [by[flagger][s] for s in seeds]
        precision = summarize([r["precision"] for r in flags])
        recall = summarize([r["recall"] for r in flags])
        flagged = summarize([r["flagged"] for r in flags])
        lines += [
            "",
            f"Which labels {LABELS.get(flagger, flagger)} flags (delta > 0 on the training "
            f"pairs after training: {flagged.mean:.0%} of them; corrupted: "
            f"{summarize([r['corrupted'] for r in flags]).mean:.0%}):",
            "",
            "| | mean | 95% interval |",
            "|---|---|---|",
            f"| precision (flagged pairs that were corrupted) | {precision.mean:.3f} | "
            f"[{precision.low:.3f}, {precision.high:.3f}] |",
            f"| recall (corrupted pairs that were flagged) | {recall.mean:.3f} | "
            f"[{recall.low:.3f}, {recall.high:.3f}] |",
        ]
    return "\n".join(lines)


def run_demo(
    out: Path,
    base: ControlConfig = DEMO,
    workers: int | None = None,
    resume: bool = False,
    overwrite: bool = False,
    paired_config: BenchConfig = PAIRED,
) -> list[Path]:
    """Run both parts (part 2's runs resumed with ``resume``) and write ``out/figures``;
    returns the written paths."""

    configs = demo_configs(base)
    names = ("paired", *configs, "figures")
    claim_output(out, "control-demo", overwrite=overwrite, writes=names)
    workers = workers or min(2, usable_cores())
    first, n = paired_config.seed, paired_config.seeds
    print(f"r3m demo, part 1: {paired_config.pools[0]}, {paired_config.noises[0]}, seeds "
          f"{first}-{first + n - 1}: CE, R^3M (default), Dr. DPO", flush=True)  # fmt: skip
    rows = run_paired(out / "paired", paired_config, workers=workers)
    table = paired_table(rows, paired_config)
    print("\n" + table + "\n", flush=True)
    print(
        f"r3m demo, part 2 (one seed, a demonstration): PPO on {base.env_id} with R^3M's "
        f"reward learned from a {base.noise} teacher, beside the oracle, "
        f"{base.timesteps} timesteps, on {workers} worker(s)",
        flush=True,
    )
    items = [(c, out / name, resume) for name, c in configs.items()]
    if workers == 1:
        for item in items:
            _run_one(item)
    else:
        for _ in run_in_processes(_run_one, [(item,) for item in items], workers):
            pass
    runs = load_runs([out / name for name in configs])
    control = format_table(summarize_groups(runs))
    print("\n" + control)
    figures = out / "figures"
    text = f"{table}\n\nEnd to end, one seed (a demonstration):\n\n{control}\n"
    written = [plot_demo(rows, runs, figures / "demo.png", LABELS),
               atomic_write_text(figures / "table.md", text)]  # fmt: skip
    print(f"\nwrote {', '.join(str(p) for p in written)}")
    return written
