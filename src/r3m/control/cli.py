"""``r3m control train / oracle / demo``."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any

from r3m.config import (
    add_config_arguments,
    add_config_file,
    add_overwrite,
    check_count_flag,
    config_from_args,
)

__all__ = ["COMMANDS", "add_parser"]


COMMANDS = {
    "control": "preference-based RL for control: PPO on a learned CE/R^3M reward, or the oracle",
}
"""The top-level commands ``add_parser`` adds and their one-line help."""


def _control_config_classes() -> tuple[type, type]:
    from r3m.control.config import ControlConfig, PPOConfig  # lazy: numpy

    return ControlConfig, PPOConfig


def _cmd_control(args: argparse.Namespace) -> int:
    from r3m.control.config import ControlConfig, PPOConfig  # lazy: numpy
    from r3m.control.loop import train_control  # lazy: torch

    ppo = config_from_args(PPOConfig, args, prefix="ppo")
    config = config_from_args(ControlConfig, args, ppo=ppo, oracle=args.oracle_run)
    summary = train_control(config, args.out, resume=args.resume, overwrite=args.overwrite)
    width = max(len(k) for k in summary)
    for key, value in summary.items():
        shown = f"{value:.4g}" if isinstance(value, float) else value
        print(f"{key:<{width}}  {shown}")
    print(f"\nrun folder: {args.out}")
    return 0


def _cmd_control_demo(args: argparse.Namespace) -> int:
    from r3m.demo import DEMO, run_demo  # lazy: tqdm

    base = dataclasses.replace(DEMO, timesteps=args.timesteps, seed=args.seed)
    check_count_flag("--workers", args.workers)
    run_demo(args.out, base, workers=args.workers, resume=args.resume, overwrite=args.overwrite)
    return 0


def add_parser(sub: Any) -> None:
    """Add ``control`` and its actions to the top-level subparsers ``sub``."""
    control = sub.add_parser(
        "control",
        help=COMMANDS["control"],
    )
    control_sub = control.add_subparsers(dest="control_command", required=True, metavar="ACTION")
    control_config, ppo_config = _control_config_classes()
    for name, oracle, text in (
        ("train", False, "PPO on a reward learned from noisy preferences (CE or R^3M)"),
        ("oracle", True, "PPO on the true reward, same protocol: the normalizing baseline"),
    ):
        action = control_sub.add_parser(name, help=text, description=text)
        add_config_arguments(action, control_config, skip=("ppo", "oracle"))
        add_config_arguments(action.add_argument_group("PPO"), ppo_config, prefix="ppo")
        add_config_file(action, (control_config, ""), (ppo_config, "ppo"), skip=("ppo", "oracle"),
                        fixed={"oracle": oracle})  # fmt: skip
        action.add_argument("--out", type=Path, required=True, help="run folder")
        add_overwrite(action)
        action.add_argument(
            "--resume",
            action="store_true",
            help="continue the run in --out from its last checkpoint (same options)",
        )
        action.set_defaults(handler=_cmd_control, oracle_run=oracle)
    demo = control_sub.add_parser(
        "demo",
        help="what make demo runs: CE vs R^3M vs Dr. DPO on fixed data (10 paired seeds), "
        "then PPO on R^3M's reward beside the oracle (one seed)",
    )
    demo.add_argument("--out", type=Path, default=Path("runs/demo"), help="demo folder")
    add_overwrite(demo)
    demo.add_argument("--timesteps", type=int, default=200_000, help="per run")
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--workers", type=int, default=None, help="processes (default: cores)")
    demo.add_argument("--resume", action="store_true", help="continue the runs in --out")
    demo.set_defaults(handler=_cmd_control_demo)
