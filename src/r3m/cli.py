"""The ``r3m`` command line. Thin: parses into config dataclasses, calls the library, maps
bad input to one line on stderr and exit code 2.

Heavy modules (torch, matplotlib) are imported inside the subcommands, so ``r3m --help``
is instant.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from r3m import __version__
from r3m.config import add_config_arguments, config_from_args

__all__ = ["main"]

EXIT_BAD_INPUT = 2


class UsageError(ValueError):
    """Bad command-line input that argparse itself cannot see."""


def _bandit_config_class() -> type:
    from r3m.bandit.experiment import BanditConfig

    return BanditConfig


QUICK_BANDIT = {"sizes": (250, 1000, 4000), "seeds": 2, "theorem_max_n": 1000}
"""What ``r3m bandit --quick`` overrides: three sample sizes, two seeds."""


def _cmd_bandit(args: argparse.Namespace) -> int:
    from r3m.bandit.experiment import BanditConfig, run_experiment, summarize
    from r3m.bandit.report import format_table, read_results, write_results
    from r3m.runs import RunDir

    if args.from_results is not None:
        config, rows = read_results(args.from_results)
        summary = summarize(rows)
        print(format_table(summary))
        written = write_results(args.from_results, config, rows, summary)
        print("\nwrote " + ", ".join(str(p) for p in written))
        return 0
    overrides = dict(QUICK_BANDIT) if args.quick else {}
    config = config_from_args(BanditConfig, args, **overrides)

    run = RunDir(args.out) if args.out else None
    if run is not None:
        run.save_config(config)

    def log_cell(cell: list[dict[str, Any]]) -> None:
        if run is not None:
            for row in cell:
                run.log(row)

    rows = run_experiment(config, on_rows=log_cell, progress=not args.no_progress)
    summary = summarize(rows)
    print(format_table(summary))
    if run is not None:
        written = write_results(run.path, config, rows, summary)
        print("\nwrote " + ", ".join(str(p) for p in written))
    return 0


def _cmd_data_check(args: argparse.Namespace) -> int:
    from r3m.data import load_pairs

    pairs = load_pairs(args.path, fmt=args.format)
    lengths = sorted(len(p.chosen) + len(p.rejected) for p in pairs)
    print(
        f"{args.path}: {len(pairs)} preference pairs, ids {pairs[0].id}..{pairs[-1].id}, "
        f"median response chars {lengths[len(lengths) // 2] // 2}"
    )
    return 0


def _cmd_plot_loss(args: argparse.Namespace) -> int:
    from r3m.plots import plot_loss_shape

    print(f"wrote {plot_loss_shape(args.out)}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser (subcommands add their config options)."""
    parser = argparse.ArgumentParser(
        prog="r3m",
        description="Robust reinforcement learning from corrupted human feedback (R^3M).",
    )
    parser.add_argument("--version", action="version", version=f"r3m {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    bandit = sub.add_parser(
        "bandit",
        help="tabular theory: error of CE vs R^3M vs clean MLE over n and outlier counts",
        description="Rate experiment of the paper's tabular theory (docs/theory.md).",
    )
    add_config_arguments(bandit, _bandit_config_class())
    bandit.add_argument(
        "--quick",
        action="store_true",
        help=f"small grid that finishes in under a minute (overrides {QUICK_BANDIT})",
    )
    bandit.add_argument(
        "--out",
        type=Path,
        default=None,
        help="run folder for config.json, metrics.jsonl, results.json, results.csv and rates.png",
    )
    bandit.add_argument(
        "--from-results",
        type=Path,
        default=None,
        metavar="DIR",
        help="recompute the summary, table, CSV and figure from DIR/results.json (no fitting)",
    )
    bandit.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    bandit.set_defaults(handler=_cmd_bandit)

    data = sub.add_parser("data", help="preference data utilities")
    data_sub = data.add_subparsers(dest="data_command", required=True, metavar="ACTION")
    check = data_sub.add_parser("check", help="load and validate a preference file")
    check.add_argument("path", type=Path, help="JSONL or JSONL.gz file")
    check.add_argument(
        "--format",
        choices=["auto", "trl", "hh"],
        default="auto",
        help="trl: prompt/chosen/rejected; hh: full transcripts",
    )
    check.set_defaults(handler=_cmd_data_check)

    plot = sub.add_parser("plot", help="figures (never train)")
    plot_sub = plot.add_subparsers(dest="plot_command", required=True, metavar="FIGURE")
    loss = plot_sub.add_parser("loss-shape", help="R^3M loss and pair weight vs margin")
    loss.add_argument("--out", type=Path, required=True, help="image file (.png, .svg)")
    loss.set_defaults(handler=_cmd_plot_loss)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit code (2 for bad input, with one line on stderr)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    handler: Callable[[argparse.Namespace], int] = args.handler
    try:
        return handler(args)
    except (ValueError, KeyError, OSError) as err:
        message = err.args[0] if isinstance(err, KeyError) and err.args else err
        print(f"r3m: error: {message}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
