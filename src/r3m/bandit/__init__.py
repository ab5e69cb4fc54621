"""Tabular bandit theory of R^3M: instances, constrained MLE, the rate experiment."""

from r3m.bandit.estimators import Fit, fit_joint, fit_profiled, project, sigma0_error
from r3m.bandit.experiment import BanditConfig, run_experiment, summarize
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
