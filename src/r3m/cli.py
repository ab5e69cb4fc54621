"""The ``r3m`` command line. Thin: each subcommand's module (``r3m.bandit.cli``,
``r3m.control.cli``, ``r3m.lm.cli``, ``r3m.audit.cli``, ``r3m.sweep.cli``; ``data`` and
``plot`` here) adds its parser, built from config dataclasses, and a handler that calls the
library; :func:`main` maps bad input to one line on stderr and exit code 2.

Heavy modules (transformers, matplotlib) are imported inside the handlers.
"""

from __future__ import annotations

import argparse
import errno
import os
import shlex
import signal
import sys
import threading
from collections.abc import Callable, Collection, Sequence
from pathlib import Path
from typing import Any, NoReturn

from r3m import __version__
from r3m.audit import cli as audit
from r3m.bandit import cli as bandit
from r3m.bench import cli as bench
from r3m.config import (
    EXIT_INTERRUPTED,
    EXIT_TERMINATED,
    UsageError,
    add_overwrite,
    apply_config_file,
)
from r3m.console import filter_known_warnings, set_quiet, set_verbose
from r3m.control import cli as control
from r3m.control.report import format_table, load_runs, summarize_groups
from r3m.data import FORMATS, SOURCE_HELP, load_pairs
from r3m.errors import InputError, Terminated
from r3m.lm import cli as lm
from r3m.plots import plot_control, plot_loss_shape
from r3m.runs import atomic_write_text, claim_output

__all__ = ["main"]

EXIT_BAD_INPUT = 2


def _cmd_data_check(args: argparse.Namespace) -> int:
    pairs = load_pairs(args.path, fmt=args.format)
    lengths = sorted(len(p.chosen) + len(p.rejected) for p in pairs)
    print(
        f"{args.path}: {len(pairs)} preference pairs, ids {pairs[0].id}..{pairs[-1].id}, "
        f"median response chars {lengths[len(lengths) // 2] // 2}"
    )
    return 0


def _cmd_plot(args: argparse.Namespace) -> int:
    if args.loss_shape is not None:
        print(f"wrote {plot_loss_shape(args.loss_shape)}")
    if not args.runs:
        if args.loss_shape is None:
            raise UsageError("give run folders to plot, or --loss-shape FILE")
        return 0

    runs = load_runs(list(args.runs))
    out = args.out if args.out is not None else args.runs[0] / "figures"
    claim_output(out, "plot", overwrite=args.overwrite)
    table = format_table(summarize_groups(runs))
    print(table)
    written = [*plot_control(runs, out), atomic_write_text(out / "table.md", table + "\n")]
    print("\nwrote " + ", ".join(str(p) for p in written))
    return 0


def _add_data_parser(sub: Any) -> None:
    """``r3m data check``."""
    data = sub.add_parser("data", help=COMMANDS["data"])
    data_sub = data.add_subparsers(dest="data_command", required=True, metavar="ACTION")
    check = data_sub.add_parser("check", help="load and validate preference data")
    check.add_argument("path", type=Path, help=SOURCE_HELP)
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
        help=COMMANDS["plot"],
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
    """argparse with r3m's error format: one line, ``r3m ACTION: error: ...``, exit 2; long
    flags only in full (an abbreviation such as ``--over`` for ``--overwrite`` is refused, not
    guessed). Subparsers are made of this class too."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        """As :class:`argparse.ArgumentParser`, with ``allow_abbrev=False``."""
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> NoReturn:
        """Print one line naming the command and what is wrong, then exit 2."""
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


COMMANDS = {
    "data": "preference data utilities",
    "plot": "figures and a table from run folders (never train)",
}
"""The top-level commands this module adds and their one-line help."""


def _command_groups() -> list[tuple[dict[str, str], Callable[[Any], None]]]:
    """Each module's top-level commands with the function that adds their parsers, in the
    order ``r3m --help`` lists them. The modules import their heavy parts (torch, numpy
    and the config classes built on them) only inside those functions (``# lazy:``)."""
    from r3m.sweep import cli as sweep  # lazy: tqdm

    data = {"data": COMMANDS["data"]}
    plot = {"plot": COMMANDS["plot"]}
    return [
        (bandit.COMMANDS, bandit.add_parser),
        (data, _add_data_parser),
        (control.COMMANDS, control.add_parser),
        (lm.COMMANDS, lm.add_parser),
        (audit.COMMANDS, audit.add_parser),
        (sweep.COMMANDS, sweep.add_parser),
        (bench.COMMANDS, bench.add_parser),
        (plot, _add_plot_parser),
    ]


EXAMPLES = {
    "bandit": "r3m bandit --quick --out runs/bandit",
    "data check": "r3m data check pairs.jsonl",
    "control train": "r3m control train --env-id HalfCheetah-v5 --noise stochastic:tau=1 "
    "--loss r3m --out runs/r3m",
    "control oracle": "r3m control oracle --env-id HalfCheetah-v5 --out runs/oracle",
    "control demo": "r3m control demo --out runs/demo",
    "lm reward": "r3m lm reward --model MODEL_DIR --data pairs.jsonl --out runs/rm",
    "lm sft": "r3m lm sft --model MODEL_DIR --data pairs.jsonl --out runs/sft",
    "lm dpo": "r3m lm dpo --model MODEL_DIR --data pairs.jsonl --method r3m --out runs/dpo",
    "lm eval": "r3m lm eval --policy runs/dpo --reference MODEL_DIR --data pairs.jsonl "
    "--judge vader --out runs/eval",
    "lm agreement": "r3m lm agreement --run runs/dpo --judge vader --out runs/agreement",
    "audit": "r3m audit pairs.jsonl --out runs/audit --export-clean clean.jsonl",
    "sweep": "r3m sweep paper-chosen --dry-run",
    "report": "r3m report runs/sweeps/paper-chosen --out runs/report",
    "bench": "r3m bench --quick --out runs/bench",
    "plot": "r3m plot runs/demo/ce runs/demo/r3m --out runs/figures",
}
"""One example command line per leaf command, shown at the end of its ``--help``."""


def _add_examples(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()) -> None:
    """Put each leaf command's example of :data:`EXAMPLES` under its ``--help``."""
    subparsers = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    for action in subparsers:
        for name, child in action.choices.items():
            _add_examples(child, (*path, name))
    example = EXAMPLES.get(" ".join(path))
    if not subparsers and example is not None:
        parser.epilog = f"example: {example}"


def _command_in(argv: Sequence[str]) -> str | None:
    """The command a command line names: its first word that is not an option (the
    top-level options take no value)."""
    return next((word for word in argv if not word.startswith("-")), None)


def build_parser(commands: Collection[str] | None = None) -> argparse.ArgumentParser:
    """The argument parser: each subcommand's module adds its own parser. Only the
    ``commands`` named (all when None) get their full parsers; the others are listed with
    their one-line help, so that ``r3m --help`` or ``r3m data check`` need not import torch."""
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
    for names, add in _command_groups():
        if commands is None or any(name in commands for name in names):
            add(sub)
        else:
            for name, text in names.items():
                sub.add_parser(name, help=text)
    _add_examples(parser)
    return parser


ENVIRONMENT_ERRNOS = (
    errno.ENOSPC, errno.EDQUOT, errno.EACCES, errno.EROFS, errno.EPERM,
    errno.ENAMETOOLONG, errno.ENOTDIR, errno.EISDIR, errno.ELOOP, errno.EEXIST, errno.EBUSY,
    errno.EXDEV, errno.EMFILE, errno.ENFILE, errno.ETXTBSY,
)  # fmt: skip
"""OS errors that are the machine's or the given paths' state, not r3m's bug: reported in one
line naming the path and the error, exit 1 (``ENOENT`` too, when it names a path)."""


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit code: 2 for bad input (:class:`r3m.errors.InputError`,
    one line on stderr), 1 for a full disk or a permission refused (one line), 130 for
    Ctrl-C and 143 for SIGTERM (one line). Any other exception is a bug and propagates with
    its traceback."""
    argv = sys.argv[1:] if argv is None else list(argv)
    _replace_unencodable()
    command = _command_in(argv)
    parser = build_parser(commands=() if command is None else (command,))
    args = parser.parse_args(argv)
    args.command_line = shlex.join(["r3m", *argv])  # as given: what a dataset card records
    if args.quiet:
        set_quiet()
    if args.verbose:
        set_verbose()
    filter_known_warnings()
    handler: Callable[[argparse.Namespace], int] = args.handler
    previous = _raise_on_sigterm()
    try:
        return handler(apply_config_file(parser, argv, args))
    except InputError as err:
        print(f"r3m: error: {_one_line(str(err))}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt as stop:
        terminated = isinstance(stop, Terminated)
        print(
            f"r3m: {'terminated' if terminated else 'interrupted'} (a control run continues "
            "from its last checkpoint with --resume, a sweep with the same command)",
            file=sys.stderr,
        )
        return EXIT_TERMINATED if terminated else EXIT_INTERRUPTED
    except BrokenPipeError:  # stdout closed by the reader (`r3m ... | head`): quiet, as Unix tools
        _silence_stdout()
        return EXIT_BROKEN_PIPE
    except OSError as err:
        named_missing = err.errno == errno.ENOENT and err.filename is not None
        if err.errno not in ENVIRONMENT_ERRNOS and not named_missing:
            raise
        where = f"{err.filename}: " if err.filename else ""
        print(f"r3m: error: {where}{err.strerror or err}", file=sys.stderr)
        return 1
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _replace_unencodable() -> None:
    """Write what the console's encoding cannot hold as escapes (``\\xb1`` for a ``±`` under
    ``PYTHONIOENCODING=ascii``), as Python already does on stderr, instead of failing."""
    for stream in (sys.stdout, sys.stderr):
        reconfigure = getattr(stream, "reconfigure", None)  # absent on a test's StringIO
        if reconfigure is not None:
            reconfigure(errors="backslashreplace")


EXIT_BROKEN_PIPE = 141
"""128 + SIGPIPE: what a Unix tool's status is when its reader closed the pipe."""


def _silence_stdout() -> None:
    """Point stdout at /dev/null, so the interpreter's final flush of the closed pipe does
    not print a second error at exit."""

    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)


def _raise_on_sigterm() -> Any:
    """Make SIGTERM raise :class:`r3m.errors.Terminated` in the main thread while a command
    runs, so ``kill PID`` stops it as Ctrl-C does; returns the handler it replaced (None
    where nothing was replaced: not the main thread, or SIGTERM ignored by the parent)."""
    if threading.current_thread() is not threading.main_thread():
        return None
    if signal.getsignal(signal.SIGTERM) is signal.SIG_IGN:
        return None

    _reset_sigterm_in_forks()
    return signal.signal(signal.SIGTERM, _terminate)


def _terminate(signum: int, frame: Any) -> None:
    raise Terminated()


_FORK_HOOK: list[bool] = []
"""Whether :func:`_reset_sigterm_in_forks` registered its hook (once a process)."""


def _reset_sigterm_in_forks() -> None:
    """A process forked while a command runs (a library's worker pool: cleanlab's) is not the
    command: SIGTERM, with which its pool ends it, ends it quietly as by default instead of
    raising :class:`r3m.errors.Terminated` with a traceback in the worker."""

    def child() -> None:
        if signal.getsignal(signal.SIGTERM) is _terminate:
            signal.signal(signal.SIGTERM, signal.SIG_DFL)

    if not _FORK_HOOK:
        os.register_at_fork(after_in_child=child)
        _FORK_HOOK.append(True)


def _one_line(message: str) -> str:
    """Messages that quote other tools' multi-line errors are folded onto one line."""
    return " ".join(message.split())


if __name__ == "__main__":
    sys.exit(main())
