"""Tabular bandit theory of R^3M: instances, constrained MLE, the rate experiment.

The names below are imported on first use, so that ``r3m.bandit.cli`` (the command line's
parser) does not import torch."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from r3m.bandit.config import BanditConfig
    from r3m.bandit.estimators import Fit, fit_joint, fit_profiled, project, sigma0_error
    from r3m.bandit.experiment import run_experiment, summarize
    from r3m.bandit.instance import BanditData, BanditInstance, make_instance, sample_pairs

__all__ = [
    "BanditConfig",
    "BanditData",
    "BanditInstance",
    "Fit",
    "fit_joint",
    "fit_profiled",
    "make_instance",
    "project",
    "run_experiment",
    "sample_pairs",
    "sigma0_error",
    "summarize",
]

_HOMES = {
    **dict.fromkeys(("Fit", "fit_joint", "fit_profiled", "project", "sigma0_error"), "estimators"),
    "BanditConfig": "config",
    **dict.fromkeys(("run_experiment", "summarize"), "experiment"),
    **dict.fromkeys(("BanditData", "BanditInstance", "make_instance", "sample_pairs"), "instance"),
}


def __getattr__(name: str) -> Any:
    if name not in _HOMES:
        raise AttributeError(f"module 'r3m.bandit' has no attribute {name!r}")
    return getattr(importlib.import_module(f"r3m.bandit.{_HOMES[name]}"), name)
