"""R^3M-DPO (and cDPO) on TRL: a thin subclass of TRL's ``DPOTrainer``.

Everything of TRL's trainer stays (data preparation, the preference collator, the reference
model or PEFT adapter switching, precomputed reference log-probs, logging, multi-process);
only the per-pair loss changes. ``compute_loss`` takes the policy's summed completion
log-probs with TRL's fused LM head, the reference's with TRL's own
``compute_ref_log_probs`` (or the precomputed columns), forms the DPO margin
``m = beta * (logratio_chosen - logratio_rejected)`` and calls the registry loss of
:mod:`r3m.losses` (``"r3m"`` at ``lam`` or its scale-free form at ``lam_share``, ``"cdpo"`` at
``cdpo_eps``, ...); the mean is the
batch loss. It logs TRL's ``rewards/*`` metrics plus ``r3m/sparsity`` and ``r3m/delta_mean``,
and :meth:`R3MDPOTrainer.write_deltas` writes the final delta of every training row by id.

Scope: standard DPO's reverse-KL scores and summed log-probs (TRL's ``f_divergence_type``
and ``ld_alpha`` variants are refused with a clear error rather than silently ignored).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from trl.trainer.dpo_config import DPOConfig
from trl.trainer.dpo_trainer import DPOTrainer

from r3m.errors import InputError
from r3m.lm.deltas import BatchMetrics, write_delta_file
from r3m.lm.local import lam_field, lam_share_field
from r3m.losses import PreferenceLoss, configured_loss

__all__ = ["R3MDPOConfig", "R3MDPOTrainer"]

_NON_MODEL_KEYS = {"completion_mask", "ref_chosen_logps", "ref_rejected_logps"}


@dataclass
class R3MDPOConfig(DPOConfig):
    """TRL's ``DPOConfig`` plus the robust losses."""

    r3m_loss: str = field(
        default="r3m",
        metadata={"help": "A loss of r3m.losses: r3m (R^3M-DPO), ce, cdpo, rdpo, ipo, hinge, "
                  "ropo, drdpo, holder, smallloss."},
    )  # fmt: skip
    lam: float | None = lam_field()
    lam_share: float | None = lam_share_field()
    r3m_lambda: float | None = field(
        default=None, metadata={"help": "Refused: the old spelling of lam."}
    )
    cdpo_eps: float = field(default=0.1, metadata={"help": "cDPO label smoothing in [0, 0.5)."})
    loss_param: float | None = field(
        default=None,
        metadata={"help": "The parameter of r3m_loss other than r3m and cdpo (rdpo eps, ipo/"
                  "hinge target, ropo alpha, drdpo beta', holder gamma, smallloss drop)."},
    )  # fmt: skip

    def __post_init__(self) -> None:
        super().__post_init__()  # type: ignore[no-untyped-call]
        if self.r3m_lambda is not None:
            raise InputError("r3m_lambda is now called lam: R3MDPOConfig(lam=...)")
        if not 0.0 <= self.cdpo_eps < 0.5:
            raise InputError(f"cdpo_eps must lie in [0, 0.5), got {self.cdpo_eps!r}")
        self.pair_loss()

    def pair_loss(self) -> PreferenceLoss:
        """The loss this config names, with its parameter (cdpo's is ``cdpo_eps`` unless
        ``loss_param`` is given)."""
        param = self.loss_param
        if param is None and self.r3m_loss == "cdpo":
            param = self.cdpo_eps
        return configured_loss(self.r3m_loss, self.lam, param, self.lam_share)


class R3MDPOTrainer(BatchMetrics, DPOTrainer):
    """TRL's DPO trainer with the per-pair loss from :mod:`r3m.losses`."""

    args: R3MDPOConfig

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        """Same arguments as TRL's ``DPOTrainer``; ``args`` must be an ``R3MDPOConfig``.

        A ``train_dataset`` (a ``datasets.Dataset``) without an ``id`` column gets one, each
        row's index in the data set as given, before TRL tokenizes and filters it, so
        ``delta.jsonl`` names every pair by the user's row even where TRL drops rows (a
        prompt that fills ``max_length``)."""
        data: Any = kwargs.get("train_dataset")
        if _indexable(data) and "id" not in data.column_names:
            kwargs["train_dataset"] = data.add_column("id", list(range(len(data))))
        super().__init__(*args, **kwargs)
        if not isinstance(self.args, R3MDPOConfig):
            raise ValueError("R3MDPOTrainer needs args=R3MDPOConfig(...)")
        if self.f_divergence_type != "reverse_kl" or self.ld_alpha is not None:
            raise InputError(
                "R3MDPOTrainer supports standard DPO scores only "
                "(f_divergence_type='reverse_kl', ld_alpha=None)"
            )
        self.pair_loss = self.args.pair_loss()

    def _logratios(self, model: Any, inputs: dict[str, Any]) -> tuple[torch.Tensor, torch.Tensor]:
        """Policy-minus-reference summed completion log-probs, chosen and rejected."""
        model_kwargs = {k: v for k, v in inputs.items() if k not in _NON_MODEL_KEYS}
        model_kwargs["use_cache"] = False
        completion_mask = inputs["completion_mask"]
        labels = inputs["input_ids"].masked_fill(completion_mask == 0, -100)
        outputs = model(**model_kwargs, labels=labels, fused_lm_head=True)
        seq_len = completion_mask[..., 1:].size(1)
        chosen, rejected = outputs.log_probs[:, -seq_len:].sum(dim=1).chunk(2, dim=0)
        if self.precompute_ref_logps:
            ref_chosen, ref_rejected = inputs["ref_chosen_logps"], inputs["ref_rejected_logps"]
        else:
            reference = self.ref_model if self.ref_model is not None else model
            ref_chosen, ref_rejected = self.compute_ref_log_probs(reference, inputs)  # type: ignore[no-untyped-call]
        return chosen - ref_chosen, rejected - ref_rejected

    def compute_loss(
        self,
        model: Any,
        inputs: dict[str, Any],
        return_outputs: bool = False,
        num_items_in_batch: Any = None,
    ) -> Any:
        """Mean over pairs of the robust per-pair loss of the DPO margin; logs metrics."""
        chosen, rejected = self._logratios(model, inputs)
        margin = self.beta * (chosen - rejected)
        loss = self.pair_loss.objective(margin)
        _, delta = self.pair_loss(margin)
        self.record("rewards/chosen", self.beta * chosen)
        self.record("rewards/rejected", self.beta * rejected)
        self.record("rewards/accuracies", margin > 0)
        self.record("rewards/margins", margin)
        self.record_r3m(delta)
        if self.pair_loss.corruption_estimate is not None:  # RE-PO's 1 - reliability
            self.record("r3m/corruption_estimate", self.pair_loss.corruption_estimate(margin))
        if return_outputs:
            raise ValueError("R3MDPOTrainer does not return logits (TRL's fused LM head)")
        return loss

    def train(self, *args: Any, **kwargs: Any) -> Any:
        """TRL's training, then every pair's delta under the final policy to
        ``output_dir/delta.jsonl`` (:meth:`write_deltas`), by the data set's ids."""
        result = super().train(*args, **kwargs)
        self.write_deltas()
        return result

    def save_model(self, output_dir: str | None = None, _internal_call: bool = False) -> None:
        """TRL's save; a save the user asks for into another folder than ``output_dir``
        (where :meth:`train` wrote it) also writes ``delta.jsonl`` beside the model."""
        super().save_model(output_dir, _internal_call)
        if _internal_call or output_dir is None:
            return
        if Path(output_dir).resolve() != Path(str(self.args.output_dir)).resolve():
            self.write_deltas(Path(output_dir) / "delta.jsonl")

    def write_deltas(self, path: str | Path | None = None, batch_size: int = 8) -> Path:
        """Write ``{"id", "margin", "delta"}`` of every training row under the final policy
        to ``path`` (default ``output_dir/delta.jsonl``), atomically."""
        model: Any = self.model
        model.eval()

        def margins(batch: dict[str, Any]) -> torch.Tensor:
            chosen, rejected = self._logratios(model, batch)
            return self.beta * (chosen - rejected)

        target = Path(path) if path is not None else Path(str(self.args.output_dir)) / "delta.jsonl"
        device = next(model.parameters()).device
        return write_delta_file(
            self.train_dataset,
            self.data_collator,
            margins,
            self.pair_loss,
            target,
            device,
            batch_size,
            self.accelerator,
        )


def _indexable(data: Any) -> bool:
    """A map-style ``datasets.Dataset`` (one r3m can add a column to), not a dict of splits
    or an ``IterableDataset``."""
    return (
        hasattr(data, "column_names") and hasattr(data, "add_column") and hasattr(data, "__len__")
    )
