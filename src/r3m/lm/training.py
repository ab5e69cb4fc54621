"""One LM alignment run as a frozen config, for sweeps: a reference policy, a preference
file, optional random flips, a method and its settings."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from r3m.config import CarriesParsed, carry, check_seed, is_number
from r3m.data import FORMATS, TextPair, id_order, load_pairs
from r3m.errors import InputError, first_line
from r3m.lm.baselines import METHODS, REGISTRY, DPOSettings, train_dpo
from r3m.lm.local import HF_WRITES, check_device_available
from r3m.losses import configured_loss
from r3m.models import check_model_folder
from r3m.noise import NoiseModel, label_ordered_pairs, order_only_teacher
from r3m.runs import RunDir, claim_locked, write_jsonl
from r3m.seeding import generator

__all__ = [
    "LMRunConfig",
    "read_flipped",
    "train_lm_run",
    "with_flips",
    "with_teacher",
    "write_flipped",
]


@dataclass(frozen=True)
class LMRunConfig(CarriesParsed):
    """An ``r3m lm dpo`` run."""

    model: str = ""
    """Local reference policy folder."""
    data: str = ""
    """Preference JSONL(.gz)."""
    format: str = "auto"
    """auto, trl, hh or tldr."""
    method: str = "r3m"
    """A method of ``r3m lm dpo --method`` (``r3m.lm.baselines.METHODS``: every registry
    loss, and TRL's dpo, slic, kto, dropout and filter)."""
    inject_flips: float = 0.0
    """Swap exactly this share of the pairs first, drawn at random, in [0, 0.5) (the teacher
    ``flip_exact:share=EPS``)."""
    inject_noise: str | None = None
    """Instead of inject_flips: a teacher of :mod:`r3m.noise` applied to the file's labels
    first, e.g. ``flip:eps=0.2`` (each label swapped with probability 0.2); only the
    teachers that need no true returns (``flip``, ``flip_exact``, ``mistake`` and their
    ``+``)."""
    inject_seed: int = 0
    """Seed of the injected noise."""
    settings: DPOSettings = field(default_factory=DPOSettings)
    """Training settings."""

    def __post_init__(self) -> None:
        if not isinstance(self.model, str) or not isinstance(self.data, str):
            raise InputError(f"model and data must be paths, got {self.model!r}, {self.data!r}")
        if not self.model or not self.data:
            raise InputError("an lm run needs model and data")
        check_seed(self, ("inject_seed",))
        if not isinstance(self.settings, DPOSettings):
            raise InputError(f"settings must be DPOSettings, got {self.settings!r}")
        if self.method not in METHODS:
            raise InputError(f"unknown method {self.method!r}; valid: {', '.join(METHODS)}")
        if self.settings.loss_param is not None:  # its range, by the loss that reads it
            loss = REGISTRY[self.method].loss
            if loss is None:
                raise InputError(f"method {self.method!r} takes no loss_param "
                                 f"(got {self.settings.loss_param!r})")  # fmt: skip
            configured_loss(loss, None, self.settings.loss_param)
        if self.format not in FORMATS:
            raise InputError(f"format must be one of {', '.join(FORMATS)}, got {self.format!r}")
        if not is_number(self.inject_flips) or not 0.0 <= self.inject_flips < 0.5:
            raise InputError(f"inject_flips must lie in [0, 0.5), got {self.inject_flips!r}")
        if self.inject_noise is not None:
            if not isinstance(self.inject_noise, str):
                raise InputError(f"inject_noise must be a noise spec, got {self.inject_noise!r}")
            if self.inject_flips:
                raise InputError("give inject_flips or inject_noise, not both")
        teacher = self.teacher
        try:
            carry(self, "_teacher", None if teacher is None else order_only_teacher(teacher))
        except InputError as err:
            raise InputError(f"inject_noise: {err}") from None

    @property
    def teacher(self) -> str | None:
        """The noise spec applied to the file's labels (None: none)."""
        if self.inject_noise is not None:
            return self.inject_noise
        return f"flip_exact:{self.inject_flips!r}" if self.inject_flips else None

    @property
    def teacher_model(self) -> NoiseModel | None:
        """:attr:`teacher`, parsed once in ``__post_init__`` (None: no noise)."""
        model: NoiseModel | None = self.__dict__["_teacher"]
        return model


def write_flipped(out: Path, ids: Sequence[int | str]) -> None:
    """Record the ids of the pairs whose labels were swapped (``out/flipped.jsonl``)."""

    write_jsonl(out / "flipped.jsonl", ({"id": i} for i in ids))


def read_flipped(run: Path) -> set[int | str]:
    """The swapped ids a run recorded (empty when it flipped nothing).

    Raises:
        InputError: ``path:line: ...`` for a torn or malformed line.
    """
    path = run / "flipped.jsonl"
    if not path.exists():
        return set()
    ids = set()
    for number, line in enumerate(path.read_text("utf-8").splitlines(), start=1):
        try:
            row = json.loads(line)
        except json.JSONDecodeError as err:
            raise InputError(f"{path}:{number}: torn or invalid JSON ({err.msg})") from None
        if not isinstance(row, dict) or not isinstance(row.get("id"), int):
            raise InputError(f"{path}:{number}: expected {{'id': int}}")
        ids.add(row["id"])
    return ids


RUN_CONFIG = "run.json"
"""An ``lm dpo`` run's config: not ``config.json``, which the model saved beside it owns."""


def train_lm_run(config: LMRunConfig, out: Path, overwrite: bool = False) -> dict[str, Any]:
    """Load, flip, train; writes flipped.jsonl, :data:`RUN_CONFIG` and the method's outputs.

    Raises:
        InputError: for a model path that is not a local model folder, bad data, or an
            --out that is not an lm-dpo folder (without ``overwrite``); before writing.
    """

    check_model_folder(config.model)
    pairs = load_pairs(config.data, fmt=config.format)  # type: ignore[arg-type]

    check_device_available(config.settings.device)
    check_prompts_fit(config.model, pairs, config.settings.max_length)
    claim = {"overwrite": overwrite, "writes": (*HF_WRITES, RUN_CONFIG)}
    folder, lock = claim_locked(out, "lm-dpo", "DPO run", **claim)
    with lock:
        rows, flipped = with_teacher(pairs, config.teacher_model, config.inject_seed)
        RunDir(folder).save_config(config, RUN_CONFIG)
        if flipped:
            write_flipped(folder, flipped)
        return train_dpo(config.method, config.model, rows, folder, config.settings)


def check_prompts_fit(model: str, pairs: Sequence[TextPair], max_length: int) -> None:
    """Refuse a ``max_length`` that every prompt fills (TRL drops such pairs, and training
    would have none), before anything is written; the trainer checks again after TRL's
    tokenization (a chat template can make prompts longer).

    Raises:
        InputError: naming ``--max-length`` and the shortest prompt's length in tokens.
    """
    from transformers import AutoTokenizer  # lazy: transformers

    if not pairs:
        return
    prompts = [p.prompt for p in pairs]
    try:
        tokenizer = AutoTokenizer.from_pretrained(model)
    except (OSError, ValueError, TypeError, KeyError, AttributeError) as err:
        raise InputError(
            f"--model {model}: cannot load its tokenizer ({first_line(err)})"
        ) from None
    shortest = min(len(ids) for ids in tokenizer(prompts, add_special_tokens=False)["input_ids"])
    if shortest >= max_length:
        raise InputError(
            f"--max-length {max_length}: every prompt fills it (the shortest is {shortest} "
            f"token{'' if shortest == 1 else 's'}), so no pair would be left to train on; "
            "raise --max-length"
        )


def with_teacher(
    pairs: Sequence[TextPair], spec: str | NoiseModel | None, seed: int
) -> tuple[list[dict[str, Any]], list[int | str]]:
    """TRL rows (id, prompt, chosen, rejected) of ``pairs`` with the pairs the teacher
    ``spec`` (a spec or its parsed model, one that needs no true returns; None: no noise)
    mislabels swapped, drawn by ``seed``, and the sorted ids of the swapped ones.

    Raises:
        NoiseSpecError: for a spec that is bad or needs true returns.
    """

    flipped: set[int] = set()
    if spec is not None:
        teacher = label_ordered_pairs(spec, len(pairs), generator(seed))
        flipped = set(np.flatnonzero(teacher.corrupted).tolist())
    rows = []
    for index, p in enumerate(pairs):
        chosen, rejected = (p.rejected, p.chosen) if index in flipped else (p.chosen, p.rejected)
        rows.append({"id": p.id, "prompt": p.prompt, "chosen": chosen, "rejected": rejected})
    return rows, sorted((pairs[i].id for i in flipped), key=id_order)


def with_flips(
    pairs: Sequence[TextPair], rate: float, seed: int
) -> tuple[list[dict[str, Any]], list[int | str]]:
    """:func:`with_teacher` with exactly ``round(rate * n)`` pairs swapped (``flip_exact``)."""
    return with_teacher(pairs, f"flip_exact:{rate!r}", seed)
