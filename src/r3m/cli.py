"""The ``r3m`` command line. Thin: each subcommand's module (``r3m.bandit.cli``,
``r3m.control.cli``, ``r3m.lm.cli``, ``r3m.audit.cli``, ``r3m.sweep.cli``; ``data`` and
``plot`` here) adds its parser, built from config dataclasses, and a handler that calls the
library; :func:`main` maps bad input to one line on stderr and exit code 2.

Heavy modules (transformers, matplotlib) are imported inside the handlers.
"""

from __future__ import annotations

import argparse
import errno
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn

from r3m import __version__
from r3m.config import EXIT_INTERRUPTED, UsageError, add_overwrite
from r3m.console import filter_known_warnings, set_quiet, set_verbose
from r3m.data import FORMATS
from r3m.errors import InputError

__all__ = ["main"]

EXIT_BAD_INPUT = 2


def _cmd_data_check(args: argparse.Namespace) -> int:
    from r3m.data import load_pairs

    pairs = load_pairs(args.path, fmt=args.format)
    lengths = sorted(len(p.chosen) + len(p.rejected) for p in pairs)
    print(
        f"{args.path}: {len(pairs)} preference pairs, ids {pairs[0].id}..{pairs[-1].id}, "
        f"median response chars {lengths[len(lengths) // 2] // 2}"
    )
    return 0


def _cmd_plot(args: argparse.Namespace) -> int:
    from r3m.plots import plot_loss_shape

    if args.loss_shape is not None:
        print(f"wrote {plot_loss_shape(args.loss_shape)}")
    if not args.runs:
        if args.loss_shape is None:
            raise UsageError("give run folders to plot, or --loss-shape FILE")
        return 0
    from r3m.control.report import format_table, load_runs, summarize_groups
    from r3m.plots import plot_control
    from r3m.runs import atomic_write_text, claim_output

    runs = load_runs(list(args.runs))
    out = args.out if args.out is not None else args.runs[0] / "figures"
    claim_output(out, "plot", overwrite=args.overwrite, legacy=("table.md",))
    table = format_table(summarize_groups(runs))
    print(table)
    written = [*plot_control(runs, out), atomic_write_text(out / "table.md", table + "\n")]
    print("\nwrote " + ", ".join(str(p) for p in written))
    return 0


def _add_data_parser(sub: Any) -> None:
    """``r3m data check``."""
    data = sub.add_parser("data", help="preference data utilities")
    data_sub = data.add_subparsers(dest="data_command", required=True, metavar="ACTION")
    check = data_sub.add_parser("check", help="load and validate a preference file")
    check.add_argument("path", type=Path, help="JSONL or JSONL.gz file")
    check.add_argument(
        "--format",
        choices=FORMATS,
        default="auto",
        help="trl: prompt/chosen/rejected; hh: full transcripts",
    )
    check.set_defaults(handler=_cmd_data_check)


def _add_plot_parser(sub: Any) -> None:
    """``r3m plot``."""
    plot = sub.add_parser(
        "plot",
        help="figures and a table from run folders (never train)",
        description="Learning curves (EMA 0.2), percentile plots and outlier-ratio bars of "
        "control runs, CE vs R^3M vs oracle, plus table.md with normalized returns.",
    )
    plot.add_argument("runs", type=Path, nargs="*", metavar="RUN_DIR", help="run folders")
    plot.add_argument(
        "--out", type=Path, default=None, help="figure folder (default: RUN_DIR/figures)"
    )
    add_overwrite(plot)
    plot.add_argument(
        "--loss-shape",
        type=Path,
        default=None,
        metavar="FILE",
        help="also draw the R^3M loss and pair weight vs margin to FILE (.png, .svg)",
    )
    plot.set_defaults(handler=_cmd_plot)


class Parser(argparse.ArgumentParser):
    """argparse with r3m's error format: one line, ``r3m ACTION: error: ...``, exit 2."""

    def error(self, message: str) -> NoReturn:
        """Print one line naming the command and what is wrong, then exit 2."""
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser: each subcommand's module adds its own parser."""
    from r3m.audit.cli import add_parser as add_audit
    from r3m.bandit.cli import add_parser as add_bandit
    from r3m.bench.cli import add_parser as add_bench
    from r3m.control.cli import add_parser as add_control
    from r3m.lm.cli import add_parser as add_lm
    from r3m.sweep.cli import add_parser as add_sweep

    parser = Parser(
        prog="r3m",
        description="Robust reinforcement learning from corrupted human feedback (R^3M).",
    )
    parser.add_argument("--version", action="version", version=f"r3m {__version__}")
    parser.add_argument(
        "-q",
        "--quiet",
        action="store_true",
        help="no progress bars or progress lines (results still go to stdout)",
    )
    parser.add_argument(
        "-v",
        "--verbose",
        action="store_true",
        help="show each known third-party warning once (hidden by default: r3m.console)",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    add_bandit(sub)
    _add_data_parser(sub)
    add_control(sub)
    add_lm(sub)
    add_audit(sub)
    add_sweep(sub)
    add_bench(sub)
    _add_plot_parser(sub)
    return parser


ENVIRONMENT_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EACCES, errno.EROFS, errno.EPERM)
"""OS errors that are the machine's state, not r3m's bug: reported in one line, exit 1."""


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit code: 2 for bad input (:class:`r3m.errors.InputError`,
    one line on stderr), 1 for a full disk or a permission refused (one line), 130 for
    Ctrl-C (one line). Any other exception is a bug and propagates with its traceback."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.quiet:
        set_quiet()
    if args.verbose:
        set_verbose()
    filter_known_warnings()
    handler: Callable[[argparse.Namespace], int] = args.handler
    try:
        return handler(args)
    except InputError as err:
        print(f"r3m: error: {_one_line(str(err))}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(
            "r3m: interrupted (a control run continues from its last checkpoint with "
            "--resume, a sweep with the same command)",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    except OSError as err:
        if err.errno not in ENVIRONMENT_ERRNOS:
            raise
        where = f"{err.filename}: " if err.filename else ""
        print(f"r3m: error: {where}{err.strerror or err}", file=sys.stderr)
        return 1


def _one_line(message: str) -> str:
    """Messages that quote other tools' multi-line errors are folded onto one line."""
    return " ".join(message.split())


if __name__ == "__main__":
    sys.exit(main())
