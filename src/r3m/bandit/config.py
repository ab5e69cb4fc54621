"""The configuration of the tabular rate experiment (``r3m bandit``), in a module of its own
so that the command line builds its parser without importing torch."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from r3m.bandit.instance import outlier_count
from r3m.config import (
    MAX_SEEDS,
    check_booleans,
    check_finite,
    check_positive_ints,
    check_seed,
)
from r3m.errors import InputError

__all__ = ["LEVELS", "BanditConfig"]

LEVELS = ("0", "n^1/3", "n^1/2", "n^2/3", "n/10")


MAX_SIZE = 10_000_000
"""The largest sample size n (the solver holds n pairs in memory)."""
MAX_CELLS = 100_000
"""The largest |S| x |A| (the reward vector's length)."""


@dataclass(frozen=True)
class BanditConfig:
    """The tabular rate experiment (``r3m bandit``)."""

    n_states: int = 5
    """|S|, number of states."""
    n_actions: int = 4
    """|A|, number of actions per state (>= 2)."""
    reward_norm2: float = 20.0
    """||R*||^2 of the true reward."""
    bound: float = 40.0
    """B of the constraint ||R||^2 <= B (>= reward_norm2)."""
    magnitude: float = 6.0
    """C, the size |delta*_i| of each outlier's perturbation."""
    outlier_mode: Literal["adversarial", "random"] = "random"
    """Which pairs are perturbed: random ones, or the largest true gaps (adversarial)."""
    sizes: tuple[int, ...] = (250, 500, 1000, 2000, 4000, 8000)
    """Sample sizes n."""
    levels: tuple[str, ...] = LEVELS
    """Outlier levels s: 0, n^1/3, n^1/2, n^2/3, n/10."""
    lams: tuple[float, ...] = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
    """Per-pair R^3M lambdas."""
    seeds: int = 5
    """Repetitions (seed, seed+1, ...)."""
    seed: int = 0
    """First seed."""
    theorem: bool = True
    """Also solve the joint objective at the Theorem's lam = 1/n (slow for large n)."""
    theorem_max_n: int = 2000
    """Largest n at which the Theorem's lam = 1/n is solved jointly."""

    def __post_init__(self) -> None:
        check_positive_ints(self, ("n_states", "n_actions", "seeds", "theorem_max_n"))
        check_finite(self, ("reward_norm2", "bound", "magnitude"))
        check_seed(self)
        check_booleans(self, ("theorem",))
        if self.outlier_mode not in ("adversarial", "random"):
            raise InputError(
                f"outlier_mode must be 'adversarial' or 'random', got {self.outlier_mode!r}"
            )
        if self.n_states < 1 or self.n_actions < 2:
            raise InputError("n_states must be >= 1 and n_actions >= 2")
        if not 0 < self.reward_norm2 <= self.bound:
            raise InputError(
                f"need 0 < reward_norm2 <= bound, got {self.reward_norm2} and {self.bound}"
            )
        if self.magnitude < 0:
            raise InputError(f"magnitude must be >= 0, got {self.magnitude}")
        if not self.sizes or min(self.sizes) < 2 or max(self.sizes) > MAX_SIZE:
            raise InputError(f"sizes must be integers in [2, {MAX_SIZE:,}], got {self.sizes}")
        if self.n_states * self.n_actions > MAX_CELLS:
            raise InputError(
                f"n_states * n_actions must be at most {MAX_CELLS:,}, got "
                f"{self.n_states} * {self.n_actions}"
            )
        if self.seeds > MAX_SEEDS:
            raise InputError(f"seeds must be at most {MAX_SEEDS:,}, got {self.seeds}")
        for level in self.levels:
            outlier_count(10, level)
        from r3m.losses import check_lam  # lazy: torch

        for lam in self.lams:
            check_lam(lam)
        if self.seeds < 1:
            raise InputError(f"seeds must be >= 1, got {self.seeds}")
