"""R^3M reward models for text: a thin subclass of TRL's ``RewardTrainer``.

``R3MRewardTrainer`` keeps everything of TRL's trainer (tokenization, the preference
collator, logging, PEFT, multi-process) and replaces only the per-pair loss: the margin
``r(chosen) - r(rejected)`` (minus TRL's optional per-row ``margin``) goes through
:func:`r3m.losses.configured_loss` (any registry loss: ``"r3m"`` with ``lam``, ``"ce"``,
...), the trainer minimizes its objective. It logs ``r3m/sparsity`` (share of pairs with
delta > 0) and ``r3m/delta_mean``, and
:meth:`R3MRewardTrainer.write_deltas` writes the final delta of every training row by its
``id`` column (or row index) to ``delta.jsonl``, so users see which labels it treated as
corrupted.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from trl.trainer.reward_config import RewardConfig
from trl.trainer.reward_trainer import RewardTrainer

from r3m.data import TextPair
from r3m.lm.deltas import BatchMetrics, CarriesLoss, write_delta_file
from r3m.lm.local import lam_field, lam_share_field, save_trained_model, trainer_options
from r3m.lm.settings import RewardSettings
from r3m.losses import PairLoss, configured_loss
from r3m.models import check_model_folder

__all__ = ["R3MRewardConfig", "R3MRewardTrainer", "train_reward_model"]


@dataclass
class R3MRewardConfig(CarriesLoss, RewardConfig):
    """TRL's ``RewardConfig`` plus the robust loss."""

    loss: str = field(
        default="r3m", metadata={"help": "A loss of r3m.losses: r3m, ce, cdpo, rdpo, ..."}
    )
    lam: float | None = lam_field()
    lam_share: float | None = lam_share_field()
    loss_param: float | None = field(
        default=None, metadata={"help": "The parameter of a loss other than r3m."}
    )

    def __post_init__(self) -> None:
        super().__post_init__()  # type: ignore[no-untyped-call]
        self.pair_loss()

    def _loss_fields(self) -> tuple[Any, ...]:
        return (self.loss, self.lam, self.lam_share, self.loss_param)

    def _build_loss(self) -> PairLoss:
        return configured_loss(self.loss, self.lam, self.loss_param, self.lam_share)


class R3MRewardTrainer(BatchMetrics, RewardTrainer):
    """TRL's reward trainer with the per-pair loss from :mod:`r3m.losses`."""

    args: R3MRewardConfig

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        """Same arguments as TRL's ``RewardTrainer``; ``args`` must be an ``R3MRewardConfig``."""
        super().__init__(*args, **kwargs)
        if not isinstance(self.args, R3MRewardConfig):
            raise ValueError("R3MRewardTrainer needs args=R3MRewardConfig(...)")
        self.pair_loss = self.args.pair_loss()

    def _margins(self, model: Any, inputs: dict[str, Any]) -> tuple[torch.Tensor, Any]:
        offset = inputs.pop("margin", None)
        inputs["use_cache"] = False
        outputs = model(**inputs)
        chosen, rejected = torch.chunk(outputs.logits.squeeze(-1), chunks=2)
        margin = chosen - rejected
        return (margin if offset is None else margin - offset), outputs

    def compute_loss(
        self,
        model: Any,
        inputs: dict[str, Any],
        return_outputs: bool = False,
        num_items_in_batch: Any = None,
    ) -> Any:
        """Mean over pairs of the r3m (or ce) per-pair loss; logs sparsity and delta."""
        margin, outputs = self._margins(model, inputs)
        loss = self.pair_loss.objective(margin)
        _, delta = self.pair_loss(margin)
        if self.args.center_rewards_coefficient is not None:
            loss = loss + self.args.center_rewards_coefficient * torch.mean(
                outputs.logits.squeeze(-1) ** 2
            )
        self.record("accuracy", margin > 0)
        self.record("margin", margin)
        self.record_r3m(delta)
        return (loss, outputs) if return_outputs else loss

    def write_deltas(self, path: str | Path | None = None, batch_size: int = 16) -> Path:
        """Write ``{"id", "margin", "delta"}`` of every training row under the final model to
        ``path`` (default ``output_dir/delta.jsonl``), atomically."""
        model: Any = self.model
        model.eval()
        target = Path(path) if path is not None else Path(str(self.args.output_dir)) / "delta.jsonl"
        device = next(model.parameters()).device
        return write_delta_file(
            self.train_dataset,
            self.data_collator,
            lambda batch: self._margins(model, batch)[0],
            self.pair_loss,
            target,
            device,
            batch_size,
            self.accelerator,
        )


def train_reward_model(
    model_path: str | os.PathLike[str],
    pairs: Sequence[TextPair],
    out: str | os.PathLike[str],
    settings: RewardSettings,
) -> Path:
    """Train a sequence-classification reward model from the local ``model_path`` on
    ``pairs`` into ``out`` (``r3m lm reward``); returns the path of its ``delta.jsonl``."""
    from datasets import Dataset  # lazy: datasets
    from transformers import AutoModelForSequenceClassification, AutoTokenizer  # lazy: transformers

    check_model_folder(model_path)
    rows = [
        {"id": p.id, "prompt": p.prompt, "chosen": p.chosen, "rejected": p.rejected} for p in pairs
    ]
    config = R3MRewardConfig(
        **trainer_options(out, settings),
        loss=settings.loss,
        lam=settings.lam,
        lam_share=settings.lam_share,
        loss_param=settings.loss_param,
    )
    tokenizer = AutoTokenizer.from_pretrained(str(model_path))
    model = AutoModelForSequenceClassification.from_pretrained(str(model_path), num_labels=1)
    if model.config.pad_token_id is None:
        model.config.pad_token_id = tokenizer.pad_token_id
    trainer = R3MRewardTrainer(
        model=model, args=config, train_dataset=Dataset.from_list(rows), processing_class=tokenizer
    )
    trainer.train()
    save_trained_model(trainer, out)
    return trainer.write_deltas()
