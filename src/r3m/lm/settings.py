"""Settings of ``r3m lm reward`` and ``r3m lm sft`` as frozen configs (the CLI is built from
them). Light: no transformers or TRL import, so ``r3m --help`` stays fast."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from r3m.config import check_booleans, check_positive_floats, check_positive_ints, check_seed
from r3m.errors import InputError
from r3m.losses import check_lam

__all__ = ["RewardSettings", "SFTSettings"]


@dataclass(frozen=True)
class SFTSettings:
    """Supervised fine-tuning of the reference policy on the preferred responses."""

    epochs: float = 1.0
    """Training epochs."""
    lr: float = 2e-5
    """Learning rate."""
    batch_size: int = 8
    """Sequences per device step."""
    max_length: int = 1024
    """Tokens kept per sequence."""
    seed: int = 0
    """Training seed."""
    lora: bool = False
    """Train LoRA adapters (rank 64, alpha 16) instead of all weights."""
    cpu: bool = True
    """Train on the CPU (--no-cpu uses an accelerator)."""

    def __post_init__(self) -> None:
        check_positive_floats(self, ("epochs", "lr"))
        check_positive_ints(self, ("batch_size", "max_length"))
        check_seed(self)
        check_booleans(self, ("lora", "cpu"))


@dataclass(frozen=True)
class RewardSettings:
    """A text reward model (sequence classifier) trained with R^3M or CE."""

    loss: Literal["r3m", "ce"] = "r3m"
    """Per-pair loss: r3m (robust) or ce (Bradley-Terry)."""
    lam: float = 0.5
    """R^3M lambda in (0, 1) (loss r3m)."""
    epochs: float = 1.0
    """Training epochs."""
    lr: float = 1e-5
    """Learning rate."""
    batch_size: int = 8
    """Pairs per device step."""
    max_length: int = 1024
    """Tokens kept per sequence."""
    seed: int = 0
    """Training seed."""
    cpu: bool = True
    """Train on the CPU (--no-cpu uses an accelerator)."""

    def __post_init__(self) -> None:
        if self.loss not in ("r3m", "ce"):
            raise InputError(f"loss must be 'r3m' or 'ce', got {self.loss!r}")
        check_lam(self.lam)
        check_positive_floats(self, ("epochs", "lr"))
        check_positive_ints(self, ("batch_size", "max_length"))
        check_seed(self)
        check_booleans(self, ("cpu",))
