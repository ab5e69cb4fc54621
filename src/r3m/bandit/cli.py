"""``r3m bandit``: the tabular rate experiment."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from r3m.config import add_config_arguments, add_config_file, add_overwrite, config_from_args
from r3m.errors import InputError
from r3m.runs import RunDir, claim_output, remove_own

__all__ = ["COMMANDS", "add_parser"]


COMMANDS = {
    "bandit": "tabular theory: error of CE vs R^3M vs clean MLE over n and outlier counts",
}
"""The top-level commands ``add_parser`` adds and their one-line help."""


def _bandit_config_class() -> type:
    from r3m.bandit.config import BanditConfig  # lazy: numpy

    return BanditConfig


BANDIT_WRITES = (
    "config.json",
    "metrics.jsonl",
    "results.json",
    "results.csv",
    "table.md",
    "rates.png",
)
"""What a bandit run writes into --out (checked against foreign entries before any work)."""

QUICK_BANDIT = {"sizes": (250, 1000, 4000), "seeds": 2, "theorem_max_n": 1000}
"""What ``r3m bandit --quick`` overrides: three sample sizes, two seeds."""


def _cmd_bandit(args: argparse.Namespace) -> int:
    from r3m.bandit.config import BanditConfig  # lazy: numpy
    from r3m.bandit.experiment import run_experiment, summarize  # lazy: torch
    from r3m.bandit.report import format_table, read_results, write_results  # lazy: numpy

    if args.from_results is not None:
        config, rows = read_results(args.from_results)
        if not rows:
            raise InputError(f"{args.from_results}/results.json: holds no rows to summarize")
        claim_output(args.from_results, "bandit", writes=BANDIT_WRITES)
        summary = summarize(rows)
        print(format_table(summary))
        written = write_results(args.from_results, config, rows, summary)
        print("\nwrote " + ", ".join(str(p) for p in written))
        return 0
    defaults = BanditConfig()
    given = vars(args)
    overrides: dict[str, Any] = {  # --quick changes only what the command line left as is
        k: v
        for k, v in (QUICK_BANDIT if args.quick else {}).items()
        if (tuple(given[k]) if isinstance(given[k], list) else given[k]) == getattr(defaults, k)
    }
    config = config_from_args(BanditConfig, args, **overrides)

    run = None
    if args.out:
        run = RunDir(
            claim_output(args.out, "bandit", overwrite=args.overwrite, writes=BANDIT_WRITES)
        )
        remove_own(run.metrics_path)  # r3m's own rows of an earlier run here
        run.save_config(config)

    def log_cell(cell: list[dict[str, Any]]) -> None:
        if run is not None:
            run.log(*cell)

    rows = run_experiment(config, on_rows=log_cell, progress=not args.no_progress)
    summary = summarize(rows)
    print(format_table(summary))
    if run is not None:
        written = write_results(run.path, config, rows, summary)
        print("\nwrote " + ", ".join(str(p) for p in written))
    return 0


def add_parser(sub: Any) -> None:
    """Add ``bandit`` to the top-level subparsers ``sub``."""
    bandit = sub.add_parser(
        "bandit",
        help=COMMANDS["bandit"],
        description="Rate experiment of the paper's tabular theory (docs/theory.md).",
    )
    add_config_arguments(bandit, _bandit_config_class())
    add_config_file(bandit, (_bandit_config_class(), ""))
    bandit.add_argument(
        "--quick",
        action="store_true",
        help=f"small grid that finishes in under a minute ({QUICK_BANDIT}, where not given)",
    )
    bandit.add_argument(
        "--out",
        type=Path,
        default=None,
        help="run folder for config.json, metrics.jsonl, results.json, results.csv and rates.png",
    )
    add_overwrite(bandit)
    bandit.add_argument(
        "--from-results",
        type=Path,
        default=None,
        metavar="DIR",
        help="recompute the summary, table, CSV and figure from DIR/results.json (no fitting)",
    )
    bandit.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    bandit.set_defaults(handler=_cmd_bandit)
