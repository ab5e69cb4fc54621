"""How to audit a preference data set: :class:`AuditConfig`, in a module of its own so that
the command line builds its parser without importing torch."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from r3m.config import (
    check_finite,
    check_positive_floats,
    check_positive_ints,
    check_seed,
    is_number,
)
from r3m.errors import InputError
from r3m.lam import lam_for_share

__all__ = ["AuditConfig"]


@dataclass(frozen=True)
class AuditConfig:
    """How to audit a preference data set."""

    folds: int = 5
    """Cross-fitting folds; 1 scores every pair with a model trained on it (not advised)."""
    lam: str | None = None
    """R^3M's raw lambda in (0, 1), or auto: set from an estimate of the corruption rate.
    Unset: auto, unless flag_share is given."""
    flag_share: float | None = None
    """Flag this share of the pairs, in (0, 0.5]: R^3M's threshold at that quantile of all
    the held-out CE margins (not the trainers' per-batch lam_share: docs/lam.md). Not with
    lam."""
    head: Literal["linear", "mlp"] = "linear"
    """Reward head on the features: linear (default: with the strong L2 below, a ridge-like
    head; best on HH-RLHF, docs/results/audit.md), or the paper's MLP with two hidden layers
    of 64."""
    ensemble: int = 1
    """Heads per fold with different seeds; their margins are averaged."""
    epochs: int = 40
    """Training epochs of each head."""
    lr: float = 1e-3
    """Adam learning rate of the heads."""
    batch_size: int = 64
    """Pairs per Adam step."""
    weight_decay: float = 1.0
    """Adam L2 weight decay of the heads (on standardized features; 1.0 suits a linear head
    on a few thousand pairs of 384-2,304 features; an MLP needs far less, e.g. 0.01)."""
    inject_flips: float = 0.0
    """Swap this share of pairs before auditing, in [0, 0.5), and score the ranking."""
    seed: int = 0
    """Seeds folds, injected flips and head training."""
    top: int = 50
    """Suspects shown in the report (all pairs are in suspects.jsonl/csv)."""
    scorer: Literal["r3m", "cleanlab"] = "r3m"
    """What ranks and flags the pairs: r3m (R^3M's delta of heads refitted at lambda), or
    cleanlab (confident learning on the held-out CE probabilities: cleanlab's
    self-confidence ranks, find_label_issues flags; needs the audit extra)."""

    def __post_init__(self) -> None:
        if not isinstance(self.folds, int) or self.folds < 1:
            raise InputError(f"folds must be a positive integer, got {self.folds!r}")
        if self.lam is not None and self.flag_share is not None:
            raise InputError(f"give lam or flag_share, not both (got lam={self.lam!r}, "
                             f"flag_share={self.flag_share!r})")  # fmt: skip
        if self.flag_share is not None and (
            not is_number(self.flag_share) or not 0.0 < self.flag_share <= 0.5
        ):
            raise InputError(f"flag_share must lie in (0, 0.5], got {self.flag_share!r}")
        if self.lam not in (None, "auto"):
            try:
                value = float(self.lam)
            except ValueError:
                raise InputError(
                    f"lam must be 'auto' or a number in (0, 1), got {self.lam!r}"
                ) from None
            if not 0.0 < value < 1.0:
                raise InputError(f"lam must be 'auto' or lie in (0, 1), got {self.lam!r}")
        if self.scorer not in ("r3m", "cleanlab"):
            raise InputError(f"scorer must be 'r3m' or 'cleanlab', got {self.scorer!r}")
        if self.head not in ("linear", "mlp"):
            raise InputError(f"head must be 'linear' or 'mlp', got {self.head!r}")
        check_positive_ints(self, ("ensemble", "epochs", "batch_size", "top"))
        check_positive_floats(self, ("lr",))
        check_finite(self, ("weight_decay", "inject_flips"), low=0.0)
        check_seed(self)
        if not 0.0 <= self.inject_flips < 0.5:
            raise InputError(f"inject_flips must lie in [0, 0.5), got {self.inject_flips!r}")

    def pick_lam(self, margin: NDArray[np.floating], estimate: float) -> float:
        """The lambda of the audit: ``lam`` as given, the threshold at the ``flag_share``
        quantile of ``margin``, or (unset / auto) the corruption-rate match ``estimate``."""
        if self.flag_share is not None:
            return lam_for_share(margin, self.flag_share)
        if self.lam in (None, "auto"):
            return estimate
        return float(self.lam)

    @property
    def lam_rule(self) -> str:
        """How :meth:`pick_lam` chose lambda, in words."""
        if self.flag_share is not None:
            return f"share: the {self.flag_share:g} of pairs with the lowest CE margins"
        if self.lam in (None, "auto"):
            return "auto: matched to the estimated corruption rate"
        return "given"
