"""Final per-pair delta of a trained TRL model, by dataset row id (``delta.jsonl``)."""

from __future__ import annotations

import json
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from r3m.errors import InputError
from r3m.losses import PairLoss
from r3m.runs import write_jsonl

__all__ = ["BatchMetrics", "CarriesLoss", "read_delta_file", "write_delta_file"]


class CarriesLoss:
    """A mixin for r3m's TRL configs (mutable ``TrainingArguments``): :meth:`pair_loss` is
    the configured loss, built and validated once from the fields it reads (in
    ``__post_init__``) and carried; the trainer takes it from there. A field changed after
    construction (TRL scripts set some) is validated once more, when the loss is next asked
    for. The carried loss is a closure: pickling (``training_args.bin``) leaves it out, and
    the loaded config builds its own."""

    def _loss_fields(self) -> tuple[Any, ...]:
        """The field values the loss is built from."""
        raise NotImplementedError

    def _build_loss(self) -> PairLoss:
        """Build and validate the loss (raises ``InputError``)."""
        raise NotImplementedError

    def pair_loss(self) -> PairLoss:
        """The configured loss (the carried one while its fields are unchanged)."""
        key = self._loss_fields()
        carried = self.__dict__.get("_r3m_loss")
        if carried is None or carried[0] != key:
            carried = (key, self._build_loss())
            self.__dict__["_r3m_loss"] = carried
        loss: PairLoss = carried[1]
        return loss

    def __getstate__(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if k != "_r3m_loss"}


class BatchMetrics:
    """A mixin for Hugging Face trainers: per-batch metrics recorded with :meth:`record`
    are averaged into the next ``log`` call (eval ones with the ``eval_`` prefix, as TRL's
    own). It overrides only the public ``Trainer.log`` hook, so no trainer's private state
    is read or written. Put it before the trainer class: ``class T(BatchMetrics, DPOTrainer)``.
    """

    model: Any
    accelerator: Any

    def _batch_metrics(self) -> dict[str, dict[str, list[float]]]:
        store: dict[str, dict[str, list[float]]] | None = self.__dict__.get("_r3m_batch")
        if store is None:
            store = {"train": defaultdict(list), "eval": defaultdict(list)}
            self.__dict__["_r3m_batch"] = store
        return store

    @torch.no_grad()
    def record(self, key: str, value: torch.Tensor) -> None:
        """Record the mean of ``value`` over the batch, gathered over processes."""
        mode = "train" if self.model.training else "eval"
        gathered = self.accelerator.gather_for_metrics(value.detach().float())
        self._batch_metrics()[mode][key].append(gathered.mean().item())

    @torch.no_grad()
    def record_ratio(self, key: str, total: torch.Tensor, count: torch.Tensor) -> None:
        """Record ``total / count`` summed over processes (a token-weighted mean; 0 when
        ``count`` is 0, as TRL's)."""
        mode = "train" if self.model.training else "eval"
        total = self.accelerator.gather_for_metrics(total.detach().float().reshape(1)).sum()
        count = self.accelerator.gather_for_metrics(count.detach().float().reshape(1)).sum()
        value = (total / count).item() if count.item() > 0 else 0.0
        self._batch_metrics()[mode][key].append(value)

    @torch.no_grad()
    def count_tokens(self, tokens: torch.Tensor) -> None:
        """Add a training batch's tokens (over processes) to ``num_tokens``, logged as the
        running total (TRL's metric)."""
        gathered = self.accelerator.gather_for_metrics(tokens.detach().reshape(1)).sum().item()
        total = self.__dict__.get("_r3m_tokens", 0) + int(gathered)
        self.__dict__["_r3m_tokens"] = total
        self._batch_metrics()["train"]["num_tokens"] = [float(total)]

    def record_r3m(self, delta: torch.Tensor) -> None:
        """``r3m/sparsity`` (share of pairs with delta > 0) and ``r3m/delta_mean``."""
        self.record("r3m/sparsity", delta > 0)
        self.record("r3m/delta_mean", delta)

    def log(self, logs: dict[str, float], start_time: float | None = None) -> None:
        """Add the averaged batch metrics to ``logs``, then log as the trainer does."""
        mode = "train" if self.model.training else "eval"
        recorded = self._batch_metrics()[mode]
        prefix = "eval_" if mode == "eval" else ""
        logs.update({f"{prefix}{k}": sum(v) / len(v) for k, v in recorded.items() if v})
        recorded.clear()
        super().log(logs, start_time)  # type: ignore[misc]


@torch.no_grad()
def write_delta_file(
    dataset: Any,
    collate: Callable[[list[dict[str, Any]]], dict[str, Any]],
    margins: Callable[[dict[str, Any]], torch.Tensor],
    pair_loss: PairLoss,
    path: Path,
    device: torch.device,
    batch_size: int = 8,
    accelerator: Any = None,
) -> Path:
    """Score every row of ``dataset`` in order (``margins(collated batch) -> (b,)``), take its
    delta under ``pair_loss`` and write ``{"id", "margin", "delta"}`` lines atomically; ids
    from the ``id`` column, else the row index.

    Under several processes (``accelerator`` given) every process scores the whole data set,
    the main process alone writes, and all wait for the file, so each id appears once."""
    ids = dataset["id"] if "id" in dataset.column_names else list(range(len(dataset)))
    lines = []
    for start in range(0, len(dataset), batch_size):
        rows = [dataset[i] for i in range(start, min(start + batch_size, len(dataset)))]
        batch = {k: v.to(device) if torch.is_tensor(v) else v for k, v in collate(rows).items()}
        margin = margins(batch)
        _, delta = pair_loss(margin)
        for offset, (m, d) in enumerate(zip(margin.tolist(), delta.tolist(), strict=True)):
            lines.append({"id": ids[start + offset], "margin": m, "delta": d})
    if accelerator is None or accelerator.is_main_process:
        write_jsonl(path, lines)
    if accelerator is not None:
        accelerator.wait_for_everyone()
    return path


def read_delta_file(path: Path) -> list[dict[str, Any]]:
    """The ``{"id", "margin", "delta"}`` rows of a ``delta.jsonl``.

    Raises:
        InputError: ``path:line: ...`` for a torn or malformed line.
    """
    rows = []
    for number, line in enumerate(path.read_text("utf-8").splitlines(), start=1):
        try:
            row = json.loads(line)
        except json.JSONDecodeError as err:
            raise InputError(f"{path}:{number}: torn or invalid JSON ({err.msg})") from None
        if not (
            isinstance(row, dict)
            and isinstance(row.get("id"), (int, str))
            and not isinstance(row.get("id"), bool)
            and isinstance(row.get("delta"), (int, float))
        ):
            raise InputError(
                f"{path}:{number}: expected {{'id': int or str, 'delta': number, ...}}"
            )
        rows.append(row)
    return rows
