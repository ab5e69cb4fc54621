"""What r3m shows in a console: progress bars (with ETA, on stderr) unless ``r3m --quiet``.

``--quiet`` sets ``R3M_QUIET=1`` in the environment, so the worker processes of sweeps and of
``r3m control demo`` stay quiet too, and turns off the progress bars of Hugging Face's
libraries (``HF_DATASETS_DISABLE_PROGRESS_BARS``, ``HF_HUB_DISABLE_PROGRESS_BARS``).
"""

from __future__ import annotations

import os

__all__ = ["QUIET_ENV", "quiet", "set_quiet", "show_progress"]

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


def show_progress(requested: bool) -> bool:
    """A progress bar the caller asked for is shown unless the console is quiet."""
    return requested and not quiet()
