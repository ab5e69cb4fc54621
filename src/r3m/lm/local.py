"""How the LM trainers write a model folder: the one way r3m saves a trained model (weights
and plain files, no pickle), the names it writes, and the trainers' shared options (the
check that a path is a local model folder is :func:`r3m.models.check_model_folder`)."""

from __future__ import annotations

import dataclasses
import os
import re
from pathlib import Path
from typing import Any

from r3m.console import quiet
from r3m.errors import InputError
from r3m.runs import record_output, remove_own
from r3m.tracking import wandb_report_to

__all__ = ["HF_WRITES", "save_trained_model", "trainer_options"]

HF_WRITES = (
    "config.json",
    "model.safetensors",
    "generation_config.json",
    "tokenizer.json",
    "tokenizer_config.json",
    "special_tokens_map.json",
    "chat_template.jinja",
    "adapter_config.json",
    "adapter_model.safetensors",
    "README.md",
    "delta.jsonl",
    "summary.json",
    "flipped.jsonl",
    "kept.jsonl",
    "first-pass",
    "training_args.bin",
)
"""Top-level names the LM trainers write into --out (Hugging Face's save_model and r3m's);
checked against a folder's foreign entries before training starts."""

PICKLED = ("training_args.bin",)
"""Files Hugging Face's ``Trainer.save_model`` writes as pickles; r3m removes them (a run
folder holds nothing executable: the settings are in config.json)."""


def save_trained_model(trainer: Any, out: str | os.PathLike[str]) -> None:
    """``trainer.save_model(out)``, then remove the pickled training arguments it leaves."""
    try:
        trainer.save_model(str(out))
    except Exception as err:
        raise _os_error(err, Path(out)) from err
    if trainer.accelerator.is_main_process:
        for name in HF_WRITES:  # what the library wrote is r3m's output: recorded as such
            if (Path(out) / name).exists():
                record_output(Path(out) / name)
        for name in PICKLED:
            remove_own(Path(out) / name)


def _os_error(err: Exception, out: Path) -> Exception:
    """The OS error inside safetensors' own error type (a full disk while the weights are
    written: ``I/O error: No space left on device (os error 28)``) as an ``OSError`` naming
    the folder, which the CLI reports in one line; any other error as it is."""

    from safetensors import SafetensorError  # lazy: safetensors

    found = re.search(r"os error (\d+)", str(err)) if isinstance(err, SafetensorError) else None
    if found is None:
        return err
    code = int(found.group(1))
    return OSError(code, os.strerror(code), str(out))


def lam_field() -> Any:
    """The ``lam`` field of r3m's TRL configs (``R3MDPOConfig``, ``R3MRewardConfig``)."""
    return dataclasses.field(
        default=None,
        metadata={"help": "R^3M's raw lambda in (0, 1); unset: R^3M at lam_share."},
    )


def lam_share_field() -> Any:
    """The ``lam_share`` field of r3m's TRL configs."""
    return dataclasses.field(
        default=None,
        metadata={"help": "R^3M's scale-free form: the share of each batch whose weight is "
                  "capped (default 0.2 when lam is unset too); not with lam."},
    )  # fmt: skip


def check_device_available(device: str) -> None:
    """Refuse ``device`` cuda where torch sees no CUDA device (never train on the CPU while
    recording cuda). Checked on the machine that trains, before anything is written, not
    where a sweep's grid is expanded (a CPU head node may drive GPU workers).

    Raises:
        InputError: naming torch's build.
    """
    import torch  # lazy: torch

    if device == "cuda" and not torch.cuda.is_available():
        raise InputError(
            "device cuda: torch sees no CUDA device on this machine (torch "
            f"{torch.__version__}, CUDA build {torch.version.cuda or 'none'}); use --device cpu"
        )


def trainer_options(out: str | os.PathLike[str], settings: Any) -> dict[str, Any]:
    """The Hugging Face ``TrainingArguments`` every r3m trainer shares, from a settings
    object with ``epochs``, ``lr``, ``batch_size``, ``max_length``, ``seed`` and ``device``:
    no checkpoints (r3m saves the final model), a log row every 10 steps, reported to W&B
    when ``settings.wandb`` (:func:`r3m.tracking.wandb_report_to`), else nowhere.

    Raises:
        InputError: see :func:`check_device_available`.
    """

    check_device_available(settings.device)

    return {
        "output_dir": str(out),
        "num_train_epochs": settings.epochs,
        "learning_rate": settings.lr,
        "per_device_train_batch_size": settings.batch_size,
        "max_length": settings.max_length,
        "seed": settings.seed,
        "logging_steps": 10,
        "report_to": wandb_report_to(settings.wandb, Path(out)),
        "disable_tqdm": quiet(),
        "save_strategy": "no",
        "use_cpu": settings.device == "cpu",
        "bf16": False,
    }
