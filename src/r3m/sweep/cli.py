"""``r3m sweep`` and ``r3m report``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from r3m.config import EXIT_INTERRUPTED, EXIT_TERMINATED, add_overwrite, check_count_flag
from r3m.errors import Terminated
from r3m.workers import usable_cores

__all__ = ["COMMANDS", "add_parser"]


COMMANDS = {
    "sweep": "run a grid of control, bench or LM runs (local processes or Ray), resumable",
    "report": "the paper's selection rule and table for a sweep folder",
}
"""The top-level commands ``add_parser`` adds and their one-line help."""


def _cmd_sweep(args: argparse.Namespace) -> int:
    from r3m.sweep.grid import load_spec  # lazy: torch
    from r3m.sweep.runner import estimate_cost, run_sweep, sweep_status  # lazy: torch

    check_count_flag("--workers", args.workers)
    spec = load_spec(args.spec)
    out = args.out if args.out is not None else Path("runs") / "sweeps" / spec.name
    if args.dry_run:
        cost = estimate_cost(spec, out)
        workers = args.workers or usable_cores()
        head = f"{spec.name}: {cost['runs']} runs ({cost['finished']} finished in {out})"
        left = cost["control_left"]
        if left or not cost["lm_runs_not_estimated"]:
            head += (
                f", about {cost['cpu_hours']:.1f} CPU-hours for the {left} control run"
                f"{'' if left == 1 else 's'} left (about {cost['cpu_hours'] / workers:.1f} h "
                f"with {workers} worker{'s' if workers > 1 else ''})"
            )
        print(head + ":")
        if cost["runs_from_twins"]:
            print(
                f"  {cost['runs_from_twins']} runs at the median CPU time of their finished "
                f"twins (same task, method and budget): {cost['twin_cpu_hours']:.1f} CPU-hours"
            )
        if cost["runs_from_speeds"]:
            print(
                f"  {cost['runs_from_speeds']} runs at the speeds measured here: "
                f"{cost['cpu_hours'] - cost['twin_cpu_hours']:.1f} CPU-hours"
            )
        if cost["timed_runs"]:
            print(
                f"  {cost['timed_runs']} of the finished runs recorded "
                f"{cost['recorded_cpu_hours']:.1f} CPU-hours (their timing.json)"
            )
        if cost["lm_runs_not_estimated"]:
            print(
                f"  {cost['lm_runs_not_estimated']} LM or bench runs left: no speed model, "
                "not estimated"
            )
        for env, speed in cost["speeds"].items():
            print(
                f"  {env}: {speed['ppo_steps_per_s']} PPO steps/s, "
                f"{speed['eval_steps_per_s']} evaluation steps/s (1 thread)"
            )
        return 0
    try:
        rows = run_sweep(
            spec,
            out,
            workers=args.workers,
            use_ray=args.ray,
            ray_address=args.ray_address,
            progress=not args.no_progress,
            overwrite=args.overwrite,
        )
    except KeyboardInterrupt as stop:
        rows = sweep_status(spec, out)
        done = sum(r["status"] == "finished" for r in rows)
        print(
            f"{spec.name}: stopped, {done}/{len(rows)} runs finished -> {out}; the same "
            "command continues (a run that was in progress resumes from its last checkpoint)",
            file=sys.stderr,
        )
        return EXIT_TERMINATED if isinstance(stop, Terminated) else EXIT_INTERRUPTED
    failed = [r for r in rows if r["status"] == "failed"]
    done = sum(r["status"] == "finished" for r in rows)
    print(f"{spec.name}: {done}/{len(rows)} runs finished, {len(failed)} failed -> {out}")
    for row in failed:
        print(f"  failed {row['key']} after {row['attempts']} attempts: {row['error']}")
    return 1 if failed else 0


def _cmd_report(args: argparse.Namespace) -> int:
    from r3m.sweep.report import write_report  # lazy: torch

    markdown, written = write_report(args.sweep_dir, args.out, overwrite=args.overwrite)
    print(markdown)
    print("wrote " + ", ".join(str(p) for p in written))
    return 0


def add_parser(sub: Any) -> None:
    """Add ``sweep`` and ``report`` to the top-level subparsers ``sub``."""
    sweep = sub.add_parser(
        "sweep",
        help=COMMANDS["sweep"],
        description="Expand a sweep YAML (a file, or a shipped preset: paper-robotics, "
        "paper-chosen, reduced) and run every unfinished run; a rerun skips finished runs, "
        "resumes interrupted ones from their checkpoints and retries failures.",
    )
    sweep.add_argument("spec", help="sweep YAML file or preset name")
    sweep.add_argument("--out", type=Path, default=None, help="default: runs/sweeps/NAME")
    add_overwrite(sweep)
    sweep.add_argument("--workers", type=int, default=None, help="parallel runs (default: cores)")
    sweep.add_argument("--ray", action="store_true", help="run the tasks on Ray")
    sweep.add_argument("--ray-address", default=None, help="an existing Ray cluster (with --ray)")
    sweep.add_argument("--dry-run", action="store_true", help="count runs, estimate CPU-hours")
    sweep.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    sweep.set_defaults(handler=_cmd_sweep)

    report = sub.add_parser(
        "report",
        help=COMMANDS["report"],
        description="For each task, noise and method pick the setting with the highest "
        "average return over evaluations; table.md / table.csv and figures.",
    )
    report.add_argument("sweep_dir", type=Path, metavar="SWEEP_DIR")
    report.add_argument("--out", type=Path, default=None, help="default: SWEEP_DIR/report")
    add_overwrite(report)
    report.set_defaults(handler=_cmd_report)
