"""Settings of ``r3m lm reward`` and ``r3m lm sft`` as frozen configs (the CLI is built from
them). Light: no transformers or TRL import, so ``r3m --help`` stays fast."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from r3m.config import (
    check_booleans,
    check_device,
    check_positive_floats,
    check_positive_ints,
    check_seed,
)
from r3m.losses import configured_loss
from r3m.tracking import check_wandb_installed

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
    device: Literal["cpu", "cuda"] = "cpu"
    """Where to train: cpu, or cuda (an accelerator)."""
    wandb: bool = False
    """Report to Weights & Biases through transformers' callback (needs the wandb package,
    r3m-rlhf[wandb]); its files go to the output folder's wandb/."""

    def __post_init__(self) -> None:
        check_positive_floats(self, ("epochs", "lr"))
        check_positive_ints(self, ("batch_size", "max_length"))
        check_seed(self)
        check_booleans(self, ("lora", "wandb"))
        check_device(self)
        if self.wandb:
            check_wandb_installed()


@dataclass(frozen=True)
class RewardSettings:
    """A text reward model (sequence classifier) trained with R^3M or CE."""

    loss: str = "r3m"
    """Loss, a name of r3m.losses' registry: r3m (robust), ce (Bradley-Terry) or any other
    robust loss (docs/losses.md lists each with its parameter)."""
    lam: float | None = None
    """R^3M's raw lambda in (0, 1) (the paper's parameter). Unset: R^3M at lam_share."""
    lam_share: float | None = None
    """R^3M's scale-free form: the share of each batch whose weight is capped (threshold at
    that quantile of the batch's margins, CE's gradient mass; docs/lam.md). Unset with lam
    unset: 0.2. Give lam or lam_share, not both."""
    loss_param: float | None = None
    """The parameter of a loss other than r3m; unset: the registry default."""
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
    device: Literal["cpu", "cuda"] = "cpu"
    """Where to train: cpu, or cuda (an accelerator)."""
    wandb: bool = False
    """Report to Weights & Biases through transformers' callback (needs the wandb package,
    r3m-rlhf[wandb]); its files go to the output folder's wandb/."""

    def __post_init__(self) -> None:
        configured_loss(self.loss, self.lam, self.loss_param, self.lam_share)
        check_positive_floats(self, ("epochs", "lr"))
        check_positive_ints(self, ("batch_size", "max_length"))
        check_seed(self)
        check_booleans(self, ("wandb",))
        check_device(self)
        if self.wandb:
            check_wandb_installed()
