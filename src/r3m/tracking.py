"""Weights & Biases, opt in (``--wandb``): never required, never on by default.

:func:`open_wandb` starts (or, for a resumed run, continues) one W&B run whose files live in
the run folder's ``wandb/`` (plain data: W&B's record file, its logs and a list of installed
packages). The run's id is derived from the run folder, so a resume logs into the same W&B
run. ``WANDB_PROJECT`` (default ``r3m``), ``WANDB_MODE`` (``offline`` logs without a
network; ``wandb sync`` uploads later) and W&B's other variables apply as usual.

The Hugging Face trainers of ``r3m lm`` report through transformers' own W&B callback
(:func:`wandb_report_to`), with the same project default and folder.
"""

from __future__ import annotations

import hashlib
import importlib.util
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from r3m.errors import InputError

__all__ = ["WandbLogger", "check_wandb", "check_wandb_installed", "open_wandb", "wandb_report_to"]

PROJECT = "r3m"
"""The W&B project unless ``WANDB_PROJECT`` names another."""


_MISSING = "--wandb needs the wandb package: pip install 'r3m-rlhf[wandb]' (or leave --wandb off)"


def check_wandb_installed() -> None:
    """Cheap check, for config validation (nothing imported).

    Raises:
        InputError: when wandb is not installed (the message says how to get it).
    """
    if importlib.util.find_spec("wandb") is None:
        raise InputError(_MISSING)


def check_wandb() -> Any:
    """The ``wandb`` module.

    Raises:
        InputError: when it is not installed (the message says how to get it).
    """
    try:
        import wandb
    except ImportError:
        raise InputError(_MISSING) from None
    return wandb


def _run_id(folder: Path) -> str:
    return hashlib.sha256(str(folder.resolve()).encode("utf-8")).hexdigest()[:16]


class WandbLogger:
    """Scalars of r3m's metric rows to one W&B run (``kind/key`` at step ``timesteps``)."""

    def __init__(self, run: Any) -> None:
        """Wrap a started ``wandb`` run."""
        self.run = run

    def log(self, row: Mapping[str, Any]) -> None:
        """Log the finite numbers of a metrics row under ``kind/``, at its ``timesteps``."""
        kind = str(row.get("kind", "metrics"))
        scalars = {
            f"{kind}/{key}": float(value)
            for key, value in row.items()
            if key not in ("kind", "timesteps")
            and isinstance(value, (int, float))
            and not isinstance(value, bool)
            and math.isfinite(value)
        }
        if scalars:
            self.run.log(scalars, step=int(row["timesteps"]))

    def close(self) -> None:
        """Finish the W&B run (files flushed to the run folder)."""
        self.run.finish()


def open_wandb(folder: Path, config: Mapping[str, Any]) -> WandbLogger:
    """Start or continue the W&B run of the r3m run folder ``folder``.

    Raises:
        InputError: when wandb is not installed.
    """
    wandb = check_wandb()
    folder.mkdir(parents=True, exist_ok=True)
    run = wandb.init(
        project=os.environ.get("WANDB_PROJECT", PROJECT),
        dir=str(folder),
        name=folder.name,
        id=_run_id(folder),
        resume="allow",
        config=dict(config),
        reinit="create_new",
    )
    return WandbLogger(run)


def wandb_report_to(enabled: bool, out: Path) -> list[str]:
    """``report_to`` for a Hugging Face trainer writing to ``out``: ``["wandb"]`` (files in
    ``out/wandb``, project ``r3m`` unless ``WANDB_PROJECT`` says otherwise) or none."""
    if not enabled:
        return []
    check_wandb()
    os.environ.setdefault("WANDB_PROJECT", PROJECT)
    os.environ["WANDB_DIR"] = str(out)
    Path(out).mkdir(parents=True, exist_ok=True)
    return ["wandb"]
