"""What r3m shows in a console: progress bars (with ETA, on stderr) unless ``r3m --quiet``,
and third-party warnings a user cannot act on only with ``r3m -v``.

``--quiet`` sets ``R3M_QUIET=1`` in the environment, so the worker processes of sweeps and of
``r3m control demo`` stay quiet too, and turns off the progress bars of Hugging Face's
libraries (``HF_DATASETS_DISABLE_PROGRESS_BARS``, ``HF_HUB_DISABLE_PROGRESS_BARS``).

:data:`KNOWN_WARNINGS` lists those warnings by category and message;
:func:`filter_known_warnings` (called by :func:`r3m.cli.main` and where workers start
environments) ignores exactly those, or with ``-v`` (``R3M_VERBOSE=1``, inherited by
workers) shows each once. Every other warning is left to Python's defaults.
"""

from __future__ import annotations

import os
import re
import warnings
from typing import Literal

__all__ = [
    "KNOWN_WARNINGS",
    "QUIET_ENV",
    "VERBOSE_ENV",
    "MuJoCoWarning",
    "filter_known_warnings",
    "quiet",
    "set_quiet",
    "set_verbose",
    "show_progress",
    "verbose",
]


class MuJoCoWarning(UserWarning):
    """A warning MuJoCo raised while r3m ran an environment."""


KNOWN_WARNINGS: tuple[tuple[type[Warning], str], ...] = (
    # gymnasium's own MuJoCo model files use an attribute MuJoCo 3.3+ deprecates
    (MuJoCoWarning, "compiler attribute 'settotalmass' is deprecated"),
    # wandb's telemetry imports a module that opentelemetry 1.46 deprecates
    (DeprecationWarning, "The opentelemetry._logs module is deprecated"),
    # torch.ao's eager quantization, r3m's call behind `r3m audit --precision int8`
    (DeprecationWarning, "torch.ao.quantization is deprecated"),
    (UserWarning, "torch.quantize_per_tensor, torch.quantize_per_channel"),
)
"""``(category, message start)`` of third-party warnings a user cannot act on."""

VERBOSE_ENV = "R3M_VERBOSE"
"""The environment variable that ``-v`` sets."""

QUIET_ENV = "R3M_QUIET"
"""The environment variable that ``--quiet`` sets."""


def quiet() -> bool:
    """Whether progress output is off (``r3m --quiet`` here or in the parent process)."""
    return os.environ.get(QUIET_ENV) == "1"


def set_quiet() -> None:
    """Turn progress output off for this process and the processes it starts."""
    os.environ[QUIET_ENV] = "1"
    os.environ["HF_DATASETS_DISABLE_PROGRESS_BARS"] = "1"
    os.environ["HF_HUB_DISABLE_PROGRESS_BARS"] = "1"


def verbose() -> bool:
    """Whether known third-party warnings are shown (``r3m -v`` here or in the parent)."""
    return os.environ.get(VERBOSE_ENV) == "1"


def set_verbose() -> None:
    """Show each known third-party warning once, here and in the processes this one starts."""
    os.environ[VERBOSE_ENV] = "1"


def filter_known_warnings() -> None:
    """Ignore the :data:`KNOWN_WARNINGS` (by category and message), or show each once under
    ``-v``; no other warning is touched."""
    action: Literal["once", "ignore"] = "once" if verbose() else "ignore"
    for category, message in KNOWN_WARNINGS:
        warnings.filterwarnings(action, message=re.escape(message), category=category)


def show_progress(requested: bool) -> bool:
    """A progress bar the caller asked for is shown unless the console is quiet."""
    return requested and not quiet()
