"""``r3m bench``: the paired robustness benchmark of every loss on fixed pools."""

from __future__ import annotations

import argparse
import dataclasses
import shlex
from pathlib import Path
from typing import Any

from r3m.config import (
    UsageError,
    add_config_arguments,
    add_config_file,
    add_overwrite,
    config_from_args,
)
from r3m.runs import claim_output

__all__ = ["COMMANDS", "add_parser"]


COMMANDS = {
    "bench": "paired benchmark of every robust loss on fixed trajectory pools",
}
"""The top-level commands ``add_parser`` adds and their one-line help."""


def _command(config: Any, args: argparse.Namespace) -> str:
    """The command line that remakes ``config``: ``--quick`` and the fields that differ."""

    from r3m.bench.config import BenchConfig, quick_config  # lazy: numpy

    base = quick_config() if args.quick else BenchConfig()
    parts = ["r3m", "bench", *(["--quick"] if args.quick else [])]
    for field in dataclasses.fields(BenchConfig):
        value = getattr(config, field.name)
        if value != getattr(base, field.name):
            values = value if isinstance(value, tuple) else (value,)
            parts += [f"--{field.name.replace('_', '-')}", *(str(v) for v in values)]
    parts += ["--out", str(args.out)]
    return " ".join(shlex.quote(p) for p in parts)


def _cmd_bench(args: argparse.Namespace) -> int:
    from r3m.bench.cells import fits_of, run_bench  # lazy: torch
    from r3m.bench.config import BenchConfig, quick_config  # lazy: numpy
    from r3m.bench.report import console_lines, write_bench_report  # lazy: numpy

    if args.out is None and not (args.dry_run or args.pools_only):
        raise UsageError("--out is required unless --dry-run or --pools-only")
    if args.from_rows is not None:
        from r3m.bench.report import read_rows  # lazy: numpy

        rows = read_rows(args.from_rows)
        claim_output(args.out, "bench-report", overwrite=args.overwrite,
                     writes=("table.md", "heatmap.png", "heatmap-noisy.png"))  # fmt: skip
        print("\n".join(console_lines(rows)))
        command = f"r3m bench --from-rows {shlex.quote(str(args.from_rows))} --out {args.out}"
        written = write_bench_report(rows, args.out, command)
        print("\nwrote " + ", ".join(str(p) for p in written))
        return 0
    config = config_from_args(BenchConfig, args)
    if args.quick:  # --quick changes only what the command line left at its default
        defaults, quick = BenchConfig(), quick_config()
        changed = {
            f.name: getattr(quick, f.name)
            for f in dataclasses.fields(BenchConfig)
            if getattr(config, f.name) == getattr(defaults, f.name)
        }
        config = dataclasses.replace(config, **changed)
    cells = config.cells()
    fits = len(fits_of(config))
    if args.dry_run:
        print(f"{len(cells)} cells (pools x noises x seeds), {fits} fits each "
              f"({fits * len(cells)} fits, {len(config.epochs)} epoch counts each)")  # fmt: skip
        return 0
    if args.pools_only:
        from r3m.bench.pools import load_pool, pool_summary  # lazy: numpy

        for env in config.pools:
            pool = load_pool(config.pool_config(env), args.cache, progress=True)
            print(pool_summary(pool, args.cache))
        return 0

    rows = run_bench(config, args.out, cache=args.cache, overwrite=args.overwrite)
    print("\n".join(console_lines(rows)))
    command = _command(config, args)
    written = write_bench_report(rows, args.out, command)
    print("\nwrote " + ", ".join(str(p) for p in [Path(args.out) / "results.jsonl", *written]))
    return 0


def add_parser(sub: Any) -> None:
    """Add ``bench`` to the top-level subparsers ``sub``."""
    from r3m.bench.config import BenchConfig  # lazy: numpy

    bench = sub.add_parser(
        "bench",
        help=COMMANDS["bench"],
        description="Every loss of r3m.losses on the same pairs and labels, many seeds, "
        "tuned on true or on noisy validation labels; differences to CE with 95% intervals "
        "(docs/results/bench.md).",
    )
    add_config_arguments(bench, BenchConfig)
    add_config_file(bench, (BenchConfig, ""))
    bench.add_argument(
        "--quick",
        action="store_true",
        help="a linear pool with a known answer, CE and R^3M, 5 seeds (seconds)",
    )
    bench.add_argument(
        "--out",
        type=Path,
        default=None,
        help="folder for config.json, results.jsonl, table.md, heatmap.png",
    )
    bench.add_argument(
        "--cache",
        type=Path,
        default=None,
        help="pool cache folder (default $XDG_CACHE_HOME/r3m/pools, i.e. ~/.cache/r3m/pools)",
    )
    bench.add_argument(
        "--dry-run", action="store_true", help="print the size of the run, run nothing"
    )
    bench.add_argument(
        "--pools-only",
        action="store_true",
        help="build (or check) the pools of --pools in the cache, print their size, fit nothing",
    )
    bench.add_argument(
        "--from-rows",
        type=Path,
        default=None,
        metavar="FILE",
        help="write table.md and the heatmaps from a results.jsonl(.gz), fitting nothing",
    )
    add_overwrite(bench)
    bench.set_defaults(handler=_cmd_bench)
