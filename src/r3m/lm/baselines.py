"""One entry point for R^3M-DPO and the paper's baselines on TRL (``r3m lm dpo --method ...``).

| method | what runs |
|---|---|
| ``r3m`` | :class:`~r3m.lm.dpo.R3MDPOTrainer`, R^3M loss at ``lam`` |
| ``cdpo`` | the same trainer, conservative DPO (label smoothing ``loss_param``) |
| ``dpo`` | TRL ``DPOTrainer``, ``loss_type="sigmoid"`` |
| ``ipo`` | TRL, ``loss_type="ipo"`` |
| ``slic`` | TRL, ``loss_type="hinge"`` (SLiC-HF) |
| ``rdpo`` | TRL, ``loss_type="robust"`` told the flip rate (``label_smoothing``) |
| ``dropout`` | DPO with the model's dropout kept (``disable_dropout=False``) |
| ``kto`` | TRL ``KTOTrainer`` on the pairs made unpaired (chosen desirable, rejected not) |
| ``filter`` | DPO, then a fresh DPO from the reference on the pairs whose implicit |
| | reward margin under the first exceeds ``filter_threshold`` (twice the cost) |
| every other name of :mod:`r3m.losses` (``ce``, ``ropo``, ...: docs/losses.md) | r3m's |
| | trainer with that loss at ``loss_param`` (its default if unset) |

Every loss of the registry of :mod:`r3m.losses` is a method here (``ipo`` and ``rdpo`` run
TRL's own implementation of the same formula).

Every method writes the trained policy to ``out`` (LoRA adapters with ``lora=True``: rank 64,
alpha 16 as the paper) and ``summary.json``; ``r3m`` / ``cdpo`` also write ``delta.jsonl``,
``filter`` writes ``kept.jsonl`` (the ids it kept).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from r3m.config import (
    check_booleans,
    check_device,
    check_finite,
    check_positive_floats,
    check_positive_ints,
    check_seed,
)
from r3m.errors import InputError
from r3m.lm.deltas import read_delta_file
from r3m.lm.local import save_trained_model, trainer_options
from r3m.losses import available_losses, configured_loss, loss_info
from r3m.models import check_model_folder
from r3m.runs import atomic_write_json, write_jsonl
from r3m.tracking import check_wandb_installed

__all__ = ["METHODS", "REGISTRY", "DPOSettings", "Method", "train_dpo"]


@dataclass(frozen=True)
class DPOSettings:
    """Settings shared by every method."""

    beta: float = 0.1
    """DPO temperature."""
    lam: float | None = None
    """R^3M's raw lambda (method r3m) in (0, 1), the paper's parameter. Unset: R^3M at
    lam_share."""
    lam_share: float | None = None
    """R^3M's scale-free form: the share of each batch whose weight is capped (threshold at
    that quantile of the batch's margins, CE's gradient mass; docs/lam.md). Unset with lam
    unset: 0.2. Give lam or lam_share, not both."""
    loss_param: float | None = None
    """The parameter of the method's loss (cdpo's label smoothing and the flip rate rdpo is
    told, both eps in [0, 0.5); the others' in docs/losses.md); unset: the registry default
    (eps 0.1)."""
    filter_threshold: float = 0.0
    """Keep pairs whose implicit reward margin exceeds this (method filter)."""
    epochs: float = 1.0
    """Training epochs."""
    lr: float = 5e-7
    """Learning rate (the paper's DPO setting; raise it for LoRA or tiny models)."""
    batch_size: int = 8
    """Pairs per device step."""
    max_length: int = 1024
    """Tokens kept per sequence."""
    lora: bool = False
    """Train LoRA adapters (rank 64, alpha 16) instead of all weights."""
    lora_top_layers: int = 0
    """With ``lora``, adapt only the top this many transformer layers (backward then stops
    there: a cheaper step on a CPU); 0 adapts every layer."""
    precompute_ref: bool = False
    """Compute the reference log-probs once before training (TRL's
    ``precompute_ref_log_probs``) instead of at every step."""
    seed: int = 0
    """Training seed."""
    device: Literal["cpu", "cuda"] = "cpu"
    """Where to train: cpu, or cuda (an accelerator)."""
    wandb: bool = False
    """Report to Weights & Biases through transformers' callback (needs the wandb package,
    r3m-rlhf[wandb]); its files go to the output folder's wandb/."""

    def __post_init__(self) -> None:
        configured_loss("r3m", self.lam, None, self.lam_share)  # lam / lam_share as R^3M's
        check_finite(self, ("filter_threshold",))
        check_positive_floats(self, ("beta", "lr", "epochs"))
        check_positive_ints(self, ("batch_size", "max_length"))
        check_seed(self)
        check_booleans(self, ("lora", "precompute_ref", "wandb"))
        check_device(self)
        if self.wandb:
            check_wandb_installed()
        if not isinstance(self.lora_top_layers, int) or self.lora_top_layers < 0:
            raise InputError(f"lora_top_layers must be >= 0, got {self.lora_top_layers!r}")


def _common(settings: DPOSettings, out: Path) -> dict[str, Any]:
    return {
        **trainer_options(out, settings),
        "beta": settings.beta,
        "precompute_ref_log_probs": settings.precompute_ref,
    }


def _peft(settings: DPOSettings, model: Any) -> Any:
    if not settings.lora:
        return None
    from peft import LoraConfig  # lazy: peft

    layers = None
    if settings.lora_top_layers:
        total = int(model.config.num_hidden_layers)
        layers = list(range(max(total - settings.lora_top_layers, 0), total))
    return LoraConfig(r=64, lora_alpha=16, task_type="CAUSAL_LM", layers_to_transform=layers)


def _kto(model: Any, tokenizer: Any, rows: list[dict[str, Any]], common: dict[str, Any],
         settings: DPOSettings) -> Any:  # fmt: skip
    """TRL's KTO on the pairs made unpaired (chosen desirable, rejected not)."""
    from datasets import Dataset  # lazy: datasets
    from trl.trainer.kto_config import KTOConfig  # lazy: trl
    from trl.trainer.kto_trainer import KTOTrainer  # lazy: trl

    unpaired = [
        {"id": r["id"], "prompt": r["prompt"], "completion": r[side], "label": side == "chosen"}
        for r in rows
        for side in ("chosen", "rejected")
    ]
    return KTOTrainer(
        model=model,
        args=KTOConfig(**common),
        processing_class=tokenizer,
        train_dataset=Dataset.from_list(unpaired),
        peft_config=_peft(settings, model),
    )


def _robust(loss: str) -> Builder:
    """r3m's own trainer with the robust loss ``loss`` (``R3MDPOConfig.loss``)."""

    def build(model: Any, tokenizer: Any, rows: list[dict[str, Any]], common: dict[str, Any],
              settings: DPOSettings) -> Any:  # fmt: skip
        from datasets import Dataset  # lazy: datasets

        from r3m.lm.dpo import R3MDPOConfig, R3MDPOTrainer  # lazy: trl

        config = R3MDPOConfig(
            **common,
            loss=loss,
            lam=settings.lam,
            lam_share=settings.lam_share,
            loss_param=settings.loss_param,
        )
        return R3MDPOTrainer(
            model=model,
            args=config,
            processing_class=tokenizer,
            train_dataset=Dataset.from_list(rows),
            peft_config=_peft(settings, model),
        )

    return build


def _trl_dpo(**options: Any) -> Builder:
    """TRL's ``DPOTrainer`` with ``options`` added to its ``DPOConfig`` (a value that is a
    callable is called with the settings)."""

    def build(model: Any, tokenizer: Any, rows: list[dict[str, Any]], common: dict[str, Any],
              settings: DPOSettings) -> Any:  # fmt: skip
        from datasets import Dataset  # lazy: datasets
        from trl.trainer.dpo_config import DPOConfig  # lazy: trl
        from trl.trainer.dpo_trainer import DPOTrainer  # lazy: trl

        extra = {k: v(settings) if callable(v) else v for k, v in options.items()}
        return DPOTrainer(
            model=model,
            args=DPOConfig(**common, **extra),
            processing_class=tokenizer,
            train_dataset=Dataset.from_list(rows),
            peft_config=_peft(settings, model),
        )

    return build


Builder = Callable[[Any, Any, list[dict[str, Any]], dict[str, Any], DPOSettings], Any]
"""Builds a method's trainer from the model, tokenizer, rows, TRL options and settings."""


@dataclass(frozen=True)
class Method:
    """How one method of ``r3m lm dpo --method`` is built and what it writes."""

    build: Builder
    """Builds its trainer."""
    writes_deltas: bool = False
    """Its trainer has ``write_deltas`` (per-pair delta, ``delta.jsonl``)."""
    filter_first: bool = False
    """Train plain DPO first and keep the pairs whose margin exceeds ``filter_threshold``."""
    loss: str | None = None
    """The registry loss whose parameter ``loss_param`` sets (None: the method has none, so
    ``loss_param`` is refused)."""


def _told_rate(settings: DPOSettings) -> float:
    """The flip rate rDPO is told: ``loss_param``, else the registry rdpo's default."""
    if settings.loss_param is None:
        return float(loss_info("rdpo").default or 0.0)
    return settings.loss_param


REGISTRY: dict[str, Method] = {
    "r3m": Method(_robust("r3m"), writes_deltas=True, loss="r3m"),
    "dpo": Method(_trl_dpo(loss_type=["sigmoid"])),
    "ipo": Method(_trl_dpo(loss_type=["ipo"])),
    "slic": Method(_trl_dpo(loss_type=["hinge"])),
    "kto": Method(_kto),
    "dropout": Method(_trl_dpo(loss_type=["sigmoid"], disable_dropout=False)),
    "filter": Method(_trl_dpo(loss_type=["sigmoid"]), filter_first=True),
    "rdpo": Method(_trl_dpo(loss_type=["robust"], label_smoothing=_told_rate), loss="rdpo"),
    "cdpo": Method(_robust("cdpo"), writes_deltas=True, loss="cdpo"),
}
REGISTRY.update(
    {
        name: Method(_robust(name), writes_deltas=True, loss=name)
        for name in available_losses()
        if name not in REGISTRY
    }
)
"""Every method by name: adding one is one entry."""

METHODS = tuple(REGISTRY)
"""The method names ``r3m lm dpo --method`` and ``R3MDPOConfig(loss=)`` take: the loss
registry's."""


def _fit(
    method: str, model_path: Path, rows: list[dict[str, Any]], out: Path, settings: DPOSettings
) -> Any:
    from transformers import AutoModelForCausalLM, AutoTokenizer  # lazy: transformers

    tokenizer = AutoTokenizer.from_pretrained(model_path)
    if tokenizer.pad_token is None:
        tokenizer.pad_token = tokenizer.eos_token
    model = AutoModelForCausalLM.from_pretrained(model_path)
    trainer = REGISTRY[method].build(model, tokenizer, rows, _common(settings, out), settings)
    trainer.train()
    return trainer


def _filtered(
    model_path: Path, rows: list[dict[str, Any]], out: Path, settings: DPOSettings
) -> list[dict[str, Any]]:
    """The pairs whose implicit reward margin under a first DPO pass (cDPO at eps 0, which
    writes margins) exceeds ``filter_threshold``; their ids go to ``kept.jsonl``."""
    first: Any = _fit(
        "cdpo", model_path, rows, out / "first-pass", dataclasses.replace(settings, loss_param=0.0)
    )
    margins = {row["id"]: row["margin"] for row in read_delta_file(first.write_deltas())}
    kept = [r for r in rows if margins.get(r["id"], float("-inf")) > settings.filter_threshold]
    if not kept:
        raise InputError(f"filter kept no pair above margin {settings.filter_threshold}")
    if first.accelerator.is_main_process:
        write_jsonl(out / "kept.jsonl", ({"id": r["id"]} for r in kept))
    return kept


def train_dpo(
    method: str,
    model_path: str | os.PathLike[str],
    rows: list[dict[str, Any]],
    out: str | os.PathLike[str],
    settings: DPOSettings,
) -> dict[str, Any]:
    """Train ``method`` from the reference at ``model_path`` on ``rows`` (``id``, ``prompt``,
    ``chosen``, ``rejected``) into ``out``; returns the summary (also ``summary.json``).

    Raises:
        ValueError: for an unknown method (listing the valid ones) or a missing model folder.
    """
    if method not in METHODS:
        raise InputError(f"unknown method {method!r}; valid: {', '.join(METHODS)}")
    model_path, out = Path(model_path), Path(out)
    check_model_folder(model_path)
    summary: dict[str, Any] = {
        "method": method,
        "pairs": len(rows),
        "settings": dataclasses.asdict(settings),
    }
    if REGISTRY[method].filter_first:
        kept = _filtered(model_path, rows, out, settings)
        summary["kept"] = len(kept)
        trainer = _fit(method, model_path, kept, out, settings)
    else:
        trainer = _fit(method, model_path, rows, out, settings)
    save_trained_model(trainer, out)
    if REGISTRY[method].writes_deltas:
        written = Path(str(trainer.args.output_dir)) / "delta.jsonl"  # by train()
        deltas = [row["delta"] for row in read_delta_file(written)]
        summary["sparsity"] = sum(d > 0 for d in deltas) / max(len(deltas), 1)
    logs = [row for row in trainer.state.log_history if "loss" in row]
    ends = [row for row in trainer.state.log_history if "train_loss" in row]
    # the last logged step's loss; under logging_steps, the run's mean (TRL's train_loss)
    summary["final_train_loss"] = (
        logs[-1]["loss"] if logs else ends[-1]["train_loss"] if ends else None
    )
    summary["steps"] = trainer.state.global_step
    summary["world_size"] = trainer.accelerator.num_processes
    if trainer.accelerator.is_main_process:
        atomic_write_json(out / "summary.json", summary)
    trainer.accelerator.wait_for_everyone()
    return summary
