"""R^3M-DPO (and every registry loss) on TRL: a thin subclass of TRL's ``DPOTrainer``.

Everything of TRL's trainer stays (data preparation, the preference collator, the reference
model or PEFT adapter switching, precomputed reference log-probs, the reference sync
callback, logging, multi-process); only the per-pair loss changes. ``compute_loss`` takes
the policy's completion log-probs with TRL's fused LM head (summed, or LD-DPO's
``ld_alpha`` weighting of the longer tail), the reference's with TRL's own
``compute_ref_log_probs`` (or the precomputed columns), turns the log-ratios into TRL's
``f_divergence_type`` scores, forms the margin ``m = beta * (score_chosen -
score_rejected)`` and calls the registry loss of :mod:`r3m.losses` (R^3M at ``lam`` or its
scale-free form ``lam_share`` by default; ``loss`` names another); WPO's
``use_weighting`` weights and an MoE router's auxiliary loss apply as in TRL.

TRL's ``loss_type`` is honoured where it is a registry loss on the margin: ``sigmoid``
(DPO's Bradley-Terry loss, the base R^3M perturbs), ``hinge`` (r3m's ``hinge`` at target 1)
and ``robust`` (r3m's ``rdpo`` at ``label_smoothing``); any other value, a mixture of loss
types, and options that only such losses read, are refused with one line
(:data:`REFUSED`). It logs TRL's own metrics (``rewards/*``, ``logps/*``, ``logits/*``,
``entropy``, ``num_tokens``, ``mean_token_accuracy``) plus ``r3m/sparsity`` and
``r3m/delta_mean``, and writes every training pair's final delta by id to
``output_dir/delta.jsonl`` at the end of :meth:`R3MDPOTrainer.train`.
"""

from __future__ import annotations

import math
from collections.abc import Sized
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from trl.trainer.dpo_config import DPOConfig
from trl.trainer.dpo_trainer import DPOTrainer

from r3m.errors import InputError
from r3m.lm.deltas import BatchMetrics, CarriesLoss, write_delta_file
from r3m.lm.local import lam_field, lam_share_field
from r3m.losses import PairLoss, configured_loss

__all__ = ["REFUSED", "TRL_LOSS_TYPES", "R3MDPOConfig", "R3MDPOTrainer", "f_divergence_scores"]

_NON_MODEL_KEYS = {"completion_mask", "ref_chosen_logps", "ref_rejected_logps"}

TRL_LOSS_TYPES: dict[str, tuple[str, float | None]] = {
    "sigmoid": ("ce", None),
    "hinge": ("hinge", 1.0),
    "robust": ("rdpo", None),  # its parameter is label_smoothing
}
"""TRL's ``loss_type`` values that are registry losses on the margin: ``(loss, parameter)``."""

REFUSED: dict[str, str] = {
    "discopop_tau": "is read only by loss_type='discopop', which R3MDPOTrainer does not train",
}
"""``DPOConfig`` options R3MDPOTrainer refuses when set away from their default, and why."""


def f_divergence_scores(logratio: torch.Tensor, kind: str, alpha: float) -> torch.Tensor:
    """The f-divergence score of a policy/reference log-ratio ``t`` (TRL's
    ``f_divergence_type``; Wang et al. 2024, f-DPO): ``t`` (reverse KL), ``1 - exp(-t)``
    (forward KL), ``log 2 + log sigmoid(t)`` (Jensen-Shannon), ``(exp((alpha-1) t) - 1) /
    (alpha - 1)`` (alpha divergence, exponent clamped as TRL does)."""
    if kind == "reverse_kl" or (kind == "alpha_divergence" and abs(alpha - 1.0) < 1e-6):
        return logratio
    if kind == "forward_kl":
        return 1 - torch.exp(-logratio)
    if kind == "js_divergence":
        return math.log(2) + F.logsigmoid(logratio)
    if kind == "alpha_divergence":
        scaled = (alpha - 1.0) * logratio
        clamp = {torch.float16: 11.0, torch.bfloat16: 80.0}.get(scaled.dtype, 80.0)
        value = torch.exp(torch.clamp(scaled.float(), max=clamp)) - 1.0
        return value.to(scaled.dtype) / (alpha - 1.0)
    raise InputError(f"f_divergence_type {kind!r} is not one TRL defines")


@dataclass
class R3MDPOConfig(CarriesLoss, DPOConfig):
    """TRL's ``DPOConfig`` plus the robust losses."""

    loss: str | None = field(
        default=None,
        metadata={"help": "A loss of r3m.losses' registry (docs/losses.md lists each with its "
                  "parameter). Unset: r3m (R^3M-DPO), or the loss TRL's loss_type names "
                  "(hinge, robust)."},
    )  # fmt: skip
    lam: float | None = lam_field()
    lam_share: float | None = lam_share_field()
    loss_param: float | None = field(
        default=None,
        metadata={"help": "The parameter of a loss other than r3m (each loss's parameter, "
                  "range and default: docs/losses.md); unset: the registry default."},
    )  # fmt: skip

    def __post_init__(self) -> None:
        super().__post_init__()  # type: ignore[no-untyped-call]
        defaults = DPOConfig.__dataclass_fields__
        for name, why in REFUSED.items():
            if getattr(self, name) != defaults[name].default:
                raise InputError(f"R3MDPOConfig: {name}={getattr(self, name)!r} {why}")
        self.loss = self._loss_name()
        self.pair_loss()

    def _loss_name(self) -> str:
        """The registry loss: ``loss``, else the one TRL's ``loss_type`` names."""
        types = list(self.loss_type)
        if len(types) != 1 or self.loss_weights not in (None, [1], [1.0]):
            raise InputError(
                f"R3MDPOConfig: loss_type={types} with loss_weights={self.loss_weights}: "
                "R3MDPOTrainer trains one loss; give one loss_type (or loss)"
            )
        base = types[0]
        if base not in TRL_LOSS_TYPES:
            raise InputError(
                f"R3MDPOConfig: loss_type={base!r} is not a loss R3MDPOTrainer trains; "
                f"loss_type may be {', '.join(TRL_LOSS_TYPES)}, or choose loss from r3m's "
                "registry (r3m losses)"
            )
        if self.label_smoothing and base != "robust":
            raise InputError(
                f"R3MDPOConfig: label_smoothing={self.label_smoothing} is read by "
                "loss_type='robust' only; for cDPO set loss='cdpo' and loss_param"
            )
        named = TRL_LOSS_TYPES[base][0]
        if base == "sigmoid":
            return self.loss or "r3m"
        if self.loss not in (None, named):
            raise InputError(
                f"R3MDPOConfig: loss_type={base!r} is r3m's {named!r} but loss="
                f"{self.loss!r}; give one of them"
            )
        return named

    def _loss_fields(self) -> tuple[Any, ...]:
        types = tuple(self.loss_type)
        return (self.loss, self.lam, self.lam_share, self.loss_param, types, self.label_smoothing)

    def _build_loss(self) -> PairLoss:
        """The loss this config names, with its parameter (``loss_param``; rdpo's under
        ``loss_type='robust'`` is ``label_smoothing``, hinge's under ``loss_type=
        'hinge'`` is 1, unless ``loss_param`` is given)."""
        name = self.loss or "r3m"
        param = self.loss_param
        base = next(iter(self.loss_type))
        if param is None and base == "robust":
            param = self.label_smoothing
        elif param is None and base != "sigmoid":
            param = TRL_LOSS_TYPES[base][1]
        return configured_loss(name, self.lam, param, self.lam_share)


@dataclass
class _Forward:
    """One batch through the policy (and reference): what the loss and TRL's metrics read."""

    chosen_logratio: torch.Tensor
    rejected_logratio: torch.Tensor
    chosen_logps: torch.Tensor
    rejected_logps: torch.Tensor
    outputs: Any
    mask: torch.Tensor
    """The completion mask shifted by one (the positions of the log-probs)."""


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
        if kwargs.get("compute_metrics") is not None:
            raise InputError(
                "R3MDPOTrainer: compute_metrics needs logits, which TRL's fused LM head does "
                "not build; evaluate from the logged metrics instead"
            )
        super().__init__(*args, **kwargs)
        if not isinstance(self.args, R3MDPOConfig):
            raise InputError("R3MDPOTrainer needs args=R3MDPOConfig(...)")
        train = self.train_dataset
        if _indexable(train) and isinstance(train, Sized) and len(train) == 0:
            raise InputError(
                f"R3MDPOTrainer: no pair left to train on; TRL drops every pair whose prompt "
                f"alone fills max_length ({self.args.max_length}): raise max_length"
            )
        self.pair_loss = self.args.pair_loss()
        if self.use_weighting and self.pair_loss.batch is not None:
            raise InputError(
                f"R3MDPOConfig: use_weighting weights each pair's loss; {self.pair_loss.name!r} "
                "is a batch-level objective"
            )

    def _sequence_logps(self, per_token: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Summed completion log-probs, or LD-DPO's shared part plus ``ld_alpha`` times the
        longer response's tail (as TRL's ``compute_ref_log_probs`` forms the reference's)."""
        if self.ld_alpha is None:
            return per_token.sum(dim=1)
        position = mask.cumsum(dim=1)
        shared = torch.minimum(*mask.sum(dim=1).long().chunk(2, dim=0))
        shared = torch.cat([shared, shared], dim=0).unsqueeze(1)
        in_shared = (position > 0) & (position <= shared)
        return (per_token * in_shared).sum(dim=1) + self.ld_alpha * (
            per_token * (position > shared)
        ).sum(dim=1)

    def _forward(self, model: Any, inputs: dict[str, Any]) -> _Forward:
        """Policy and reference log-probs of a batch ``[chosen..., rejected...]``."""
        model_kwargs = {k: v for k, v in inputs.items() if k not in _NON_MODEL_KEYS}
        model_kwargs["use_cache"] = False
        if self.aux_loss_enabled:
            model_kwargs["output_router_logits"] = True
        completion_mask = inputs["completion_mask"]
        labels = inputs["input_ids"].masked_fill(completion_mask == 0, -100)
        outputs = model(**model_kwargs, labels=labels, fused_lm_head=True)
        mask = completion_mask[..., 1:]
        logps = self._sequence_logps(outputs.log_probs[:, -mask.size(1) :], mask)
        chosen, rejected = logps.chunk(2, dim=0)
        if self.precompute_ref_logps:
            ref_chosen, ref_rejected = inputs["ref_chosen_logps"], inputs["ref_rejected_logps"]
        else:
            reference = self.ref_model if self.ref_model is not None else model
            ref_chosen, ref_rejected = self.compute_ref_log_probs(reference, inputs)  # type: ignore[no-untyped-call]
        return _Forward(
            chosen - ref_chosen, rejected - ref_rejected, chosen, rejected, outputs, mask
        )

    def _margin(self, forward: _Forward) -> torch.Tensor:
        """``beta`` times the difference of the two f-divergence scores."""
        kind, alpha = self.f_divergence_type, self.args.f_alpha_divergence_coef
        return self.beta * (
            f_divergence_scores(forward.chosen_logratio, kind, alpha)
            - f_divergence_scores(forward.rejected_logratio, kind, alpha)
        )

    def _wpo_weights(self, forward: _Forward) -> torch.Tensor:
        """WPO's per-pair weights (Zhou et al. 2024, eq. 2), as TRL's ``use_weighting``."""
        outputs, mask = forward.outputs, forward.mask
        with torch.no_grad():
            aligned = (
                outputs.log_probs[:, -mask.size(1) :] - outputs.log_sum_sq_probs[:, -mask.size(1) :]
            )
            weights = torch.exp((aligned * mask).sum(dim=1) / mask.sum(dim=1).clamp_min(1))
        chosen, rejected = weights.chunk(2, dim=0)
        return chosen * rejected

    def compute_loss(
        self,
        model: Any,
        inputs: dict[str, Any],
        return_outputs: bool = False,
        num_items_in_batch: Any = None,
    ) -> Any:
        """Mean over pairs of the robust per-pair loss of the margin; logs TRL's metrics and
        r3m's."""
        if return_outputs:
            raise InputError("R3MDPOTrainer does not return logits (TRL's fused LM head)")
        forward = self._forward(model, inputs)
        margin = self._margin(forward)
        per_pair, delta = self.pair_loss(margin)
        if self.use_weighting:
            loss = (per_pair * self._wpo_weights(forward)).mean()
        else:
            loss = self.pair_loss.objective(margin)
        if self.aux_loss_enabled:
            loss = loss + self.router_aux_loss_coef * forward.outputs.aux_loss
            self.record("aux_loss", forward.outputs.aux_loss)
        self._record_trl_metrics(forward, inputs)
        self.record_r3m(delta)
        if self.pair_loss.corruption_estimate is not None:  # RE-PO's 1 - reliability
            self.record("r3m/corruption_estimate", self.pair_loss.corruption_estimate(margin))
        return loss

    @torch.no_grad()
    def _record_trl_metrics(self, forward: _Forward, inputs: dict[str, Any]) -> None:
        """TRL's ``DPOTrainer`` metrics under its names: token-weighted ``entropy``,
        ``logits/*`` and ``mean_token_accuracy`` of the chosen side, ``num_tokens`` so far
        in training, ``rewards/*`` of the log-ratios, ``logps/*``."""
        outputs, mask = forward.outputs, forward.mask
        width = mask.size(1)
        chosen_mask, rejected_mask = mask.bool().chunk(2, dim=0)
        self.record_ratio("entropy", (outputs.entropy[:, -width:] * mask).sum(), mask.sum())
        chosen_logits, rejected_logits = outputs.mean_logits[:, -width:].chunk(2, dim=0)
        self.record_ratio("logits/chosen", chosen_logits[chosen_mask].sum(), chosen_mask.sum())
        self.record_ratio(
            "logits/rejected", rejected_logits[rejected_mask].sum(), rejected_mask.sum()
        )
        top1, _ = outputs.is_top1[:, -width:].chunk(2, dim=0)
        self.record_ratio("mean_token_accuracy", (top1 & chosen_mask).sum(), chosen_mask.sum())
        if self.model.training:
            self.count_tokens(inputs["attention_mask"].sum())
        chosen = self.beta * forward.chosen_logratio
        rejected = self.beta * forward.rejected_logratio
        self.record("rewards/chosen", chosen)
        self.record("rewards/rejected", rejected)
        self.record("rewards/accuracies", chosen > rejected)
        self.record("rewards/margins", chosen - rejected)
        self.record("logps/chosen", forward.chosen_logps)
        self.record("logps/rejected", forward.rejected_logps)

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
            return self._margin(self._forward(model, batch))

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
