"""``make demo`` / ``r3m control demo``: CE vs R^3M vs oracle on HalfCheetah-v5 with a
stochastic teacher, one seed, at the budget of the comparison with the ``imitation`` library
(200k timesteps, 2,000 labels from a temperature-1 stochastic teacher).

The three runs go to ``OUT/{oracle,ce,r3m}`` (each a normal, resumable run folder), run
side by side on ``workers`` processes; then the table and figures are written as
``r3m plot OUT`` would.
"""

from __future__ import annotations

import dataclasses
import os
import sys
from pathlib import Path
from typing import Any

from r3m.control.config import ControlConfig
from r3m.workers import run_in_processes

__all__ = ["DEMO", "demo_configs", "run_demo"]

DEMO = ControlConfig(
    env_id="HalfCheetah-v5",
    timesteps=200_000,
    noise="stochastic:tau=1.0",
    lam=0.7,
    initial_pairs=200,
    pairs_per_stage=90,  # 200 + 20 stages x 90 = 2,000 labels
    progress=False,
)
"""The embedded default: R^3M's row; CE and the oracle differ only in ``loss``/``oracle``."""


def demo_configs(base: ControlConfig = DEMO) -> dict[str, ControlConfig]:
    """The three runs: oracle, CE and R^3M, same seed and budget."""
    return {
        "oracle": dataclasses.replace(base, oracle=True),
        "ce": dataclasses.replace(base, loss="ce"),
        "r3m": dataclasses.replace(base, loss="r3m"),
    }


def _say(line: str) -> None:
    print(f"r3m demo: {line}", file=sys.stderr, flush=True)


def _run_one(item: tuple[ControlConfig, Path, bool]) -> dict[str, Any]:
    from r3m.control.loop import train_control

    config, folder, resume = item
    summary = train_control(config, folder, resume=resume, status=_say)
    print(f"finished {folder.name}: final true return {summary['final_return']:.0f}", flush=True)
    return summary


def run_demo(
    out: Path,
    base: ControlConfig = DEMO,
    workers: int | None = None,
    resume: bool = False,
    overwrite: bool = False,
) -> list[Path]:
    """Run the three demo runs (or resume them) and write table.md and figures to
    ``out/figures``; returns the written paths."""
    from r3m.control.report import format_table, load_runs, summarize_groups
    from r3m.plots import plot_control
    from r3m.runs import atomic_write_text, claim_output

    configs = demo_configs(base)
    names = (*configs, "figures")
    claim_output(out, "control-demo", overwrite=overwrite, writes=names, legacy=tuple(configs))
    items = [(c, out / name, resume) for name, c in configs.items()]
    workers = workers or min(len(items), os.cpu_count() or 1)
    print(
        f"r3m demo: {base.env_id}, {base.noise}, {base.timesteps} timesteps, seed {base.seed}: "
        f"oracle, CE, R^3M on {workers} worker(s) -> {out}",
        flush=True,
    )
    if workers == 1:
        for item in items:
            _run_one(item)
    else:
        for _ in run_in_processes(_run_one, [(item,) for item in items], workers):
            pass
    runs = load_runs([out / name for name in configs])
    table = format_table(summarize_groups(runs))
    print("\n" + table)
    figures = out / "figures"
    return [*plot_control(runs, figures), atomic_write_text(figures / "table.md", table + "\n")]
