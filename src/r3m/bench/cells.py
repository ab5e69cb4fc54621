"""``r3m bench``: every robust loss on fixed pools, paired, many seeds, two tuning rules.

A *cell* is one ``(pool, noise, seed)``: its pairs, corrupted labels, initial weights and
minibatch order are drawn once from the seed and shared by every method and every grid
value (the paired design). All the cell's fits (methods x parameter grid x weight decays)
train as one :class:`~r3m.bench.batched.StackedRewardMLP`, evaluated after each epoch
count of ``epochs``. A result row is one fit at one epoch count: held-out accuracy against
the true order on validation (``val_true``, the oracle's tuning signal) and against the
noisy validation labels (``val_noisy``, what a user can tune on), and on test pairs
(``test_acc``); Pearson and Spearman correlation of r_hat with the true return on test
segments; for methods that flag pairs, AUROC of their score and precision / recall of their
flagged set against the corrupted training labels.

Rows of finished cells are appended to ``results.jsonl`` and the cell's key to
``cells.jsonl``; a rerun with the same config skips finished cells (rows of a cell that was
interrupted are dropped and the cell is rerun).
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Generator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from r3m.bench.batched import LossGroup, StackedRewardMLP, stacked_margins, train_stacked
from r3m.bench.config import BenchConfig
from r3m.bench.pools import Pool, load_pool
from r3m.console import show_progress
from r3m.control.segments import Segments, sample_pair_indices
from r3m.errors import InputError
from r3m.losses import loss_info, make_loss
from r3m.noise import rational_labels
from r3m.reward import RewardMLP
from r3m.runs import (
    append_jsonl,
    atomic_write_json,
    atomic_write_text,
    claim_locked,
    claim_output,
    read_json,
    read_metrics,
    to_jsonable,
    write_jsonl,
)
from r3m.seeding import generator
from r3m.stats import auroc, corruption_split, pearson
from r3m.workers import run_in_processes

__all__ = ["run_bench"]


def _or_none(value: float) -> float | None:
    """A share, or None where it is undefined (NaN)."""
    return None if math.isnan(value) else value


def cell_key(pool: str, noise: str, seed: int) -> str:
    """The key a finished cell is recorded under."""
    return f"{pool}|{noise}|{seed}"


def fits_of(config: BenchConfig) -> list[tuple[str, float | None, float]]:
    """``(method, parameter, weight decay)`` of every fit of a cell, in stack order."""
    fits = []
    for method in config.methods:
        info = loss_info(method)
        for value in info.grid or (None,):
            fits += [(method, value, wd) for wd in config.weight_decays]
    return fits


def _pairs(segments: Segments, n: int, noise: Any, rng: np.random.Generator) -> dict[str, Any]:
    index = sample_pair_indices(len(segments), n, rng)
    return _labelled(segments.take(index[:, 0]), segments.take(index[:, 1]), noise, rng)


def _fixed_pairs(
    pool: Pool, split: str, n: int, noise: Any, rng: np.random.Generator
) -> dict[str, Any]:
    """Up to ``n`` of a text pool's pairs of ``split``, each shown in a random order."""
    chosen, rejected = pool.pair_segments(split)
    index = rng.permutation(len(chosen))[:n]
    chosen, rejected = chosen.take(index), rejected.take(index)
    swap = rng.random(len(index)) < 0.5
    first = Segments(
        np.where(swap[:, None, None], rejected.features, chosen.features),
        np.where(swap[:, None], rejected.true_rewards, chosen.true_rewards),
    )
    second = Segments(
        np.where(swap[:, None, None], chosen.features, rejected.features),
        np.where(swap[:, None], chosen.true_rewards, rejected.true_rewards),
    )
    return _labelled(first, second, noise, rng)


def _labelled(
    first: Segments, second: Segments, noise: Any, rng: np.random.Generator
) -> dict[str, Any]:
    labels = noise(first.true_rewards, second.true_rewards, rng)
    keep = labels.kept & (labels.labels != 0.5)
    return {
        "first": torch.from_numpy(first.features[keep]),
        "second": torch.from_numpy(second.features[keep]),
        "noisy": torch.from_numpy(labels.labels[keep]).float(),
        "true": rational_labels(first.true_rewards[keep], second.true_rewards[keep]),
        "corrupted": labels.corrupted[keep],
    }


def _accuracy(margins: torch.Tensor, labels: np.ndarray) -> np.ndarray:
    """Per model, share of pairs (true label 0 or 1) whose margin sign agrees."""
    hard = (labels == 0) | (labels == 1)
    agree = (margins[:, hard] > 0).numpy() == (labels[hard] == 1)
    return agree.mean(axis=1) if hard.any() else np.full(margins.shape[0], np.nan)


def _rank(values: np.ndarray) -> np.ndarray:
    from scipy.stats import rankdata  # lazy: scipy

    return np.asarray(rankdata(values, axis=-1), np.float64)


@dataclass
class CellData:
    """The pairs of one cell, drawn from its seed (shared by every fit of the cell)."""

    train: dict[str, Any]
    """Training pairs: ``first``, ``second``, ``noisy`` labels, ``true`` labels, ``corrupted``."""
    val: dict[str, Any]
    """Validation pairs (the same keys)."""
    test: dict[str, Any]
    """Test pairs (the same keys)."""
    test_segments: Segments
    """Held-out segments whose true return r_hat is correlated with."""
    rng: np.random.Generator
    """The cell's generator, after the draws above: it draws the minibatch order next."""


def cell_data(config: BenchConfig, pool: Pool, noise_spec: str, seed: int) -> CellData:
    """Draw the cell ``(pool, noise_spec, seed)``'s pairs and labels."""
    rng = generator(seed)
    noise = config.noise_model(noise_spec)
    if pool.fixed_pairs:
        train = _fixed_pairs(pool, "train", config.train_pairs, noise, rng)
        val = _fixed_pairs(pool, "val", config.val_pairs, noise, rng)
        test = _fixed_pairs(pool, "test", config.test_pairs, noise, rng)
        chosen, rejected = pool.pair_segments("test")
        test_segments = Segments(
            np.concatenate([chosen.features, rejected.features]),
            np.concatenate([chosen.true_rewards, rejected.true_rewards]),
        )
    else:
        length = config.segment_length(noise_spec)
        n_train = config.train_pairs_long if length > 1 else config.train_pairs
        train = _pairs(pool.segments("train", length, rng), n_train, noise, rng)
        val = _pairs(pool.segments("val", length, rng), config.val_pairs, noise, rng)
        test_segments = pool.segments("test", length, rng)
        test = _pairs(test_segments, config.test_pairs, noise, rng)
    return CellData(train, val, test, test_segments, rng)


def build_stack(
    fits: list[tuple[str, float | None, float]], train: dict[str, Any], seed: int
) -> tuple[StackedRewardMLP, list[LossGroup], torch.Tensor]:
    """One stacked model for ``fits`` (``(method, parameter, weight decay)``, each method's
    fits contiguous), every copy initialized from ``seed`` and standardized on ``train``;
    its loss groups and weight decays."""
    torch.manual_seed(seed)
    base = RewardMLP(train["first"].shape[-1])
    base.fit_input_scale(torch.cat([train["first"], train["second"]]))
    stack = StackedRewardMLP([base] * len(fits))
    groups, start = [], 0
    losses: dict[tuple[str, float | None], Any] = {}
    for method, value, _ in fits:
        key = (method, value)
        if key not in losses:
            info = loss_info(method)
            losses[key] = make_loss(method, **({info.param: value} if info.param else {}))
    for key, loss in losses.items():
        count = sum(1 for m, v, _ in fits if (m, v) == key)
        groups.append(LossGroup(loss, start, start + count))
        start += count
    decay = torch.tensor([wd for _, _, wd in fits], dtype=torch.float32)
    return stack, groups, decay


def run_cell(
    config: BenchConfig,
    pool: Pool,
    noise_spec: str,
    seed: int,
    label: str | None = None,
    fits: list[tuple[str, float | None, float]] | None = None,
) -> list[dict[str, Any]]:
    """Train and evaluate every fit of the cell ``(pool, noise_spec, seed)``; the rows name
    the pool by ``label``, the spec ``config.pools`` gives it (default its env). ``fits``
    (``(method, parameter, weight decay)``, each method's fits contiguous) replaces the
    config's grids (:func:`fits_of`)."""
    name = pool.config.env if label is None else label
    data = cell_data(config, pool, noise_spec, seed)
    train, val, test, rng = data.train, data.val, data.test, data.rng
    returns = data.test_segments.true_rewards.sum(axis=1)
    test_features = torch.from_numpy(data.test_segments.features)
    fits = fits_of(config) if fits is None else fits
    stack, groups, decay = build_stack(fits, train, seed)
    rows: list[dict[str, Any]] = []
    corrupted = train["corrupted"]
    sign = train["noisy"] * 2 - 1

    @torch.no_grad()
    def evaluate(epochs: int) -> None:
        if epochs not in config.epochs:
            return
        stack.eval()
        val_m = stacked_margins(stack, val["first"], val["second"])
        test_m = stacked_margins(stack, test["first"], test["second"])
        train_m = stacked_margins(stack, train["first"], train["second"]) * sign
        predicted = stack(test_features).sum(dim=-1).double().numpy()
        linear = pearson(predicted, returns)
        spearman = pearson(_rank(predicted), _rank(returns[None])[0])
        val_true, val_noisy = _accuracy(val_m, val["true"]), _accuracy(val_m, val["noisy"].numpy())
        test_acc = _accuracy(test_m, test["true"])
        for group in groups:
            margin = train_m[group.start : group.stop]
            score = group.loss(margin)[1].numpy()
            flagged = group.loss.flagged(margin).numpy()
            estimate = group.loss.corruption_estimate
            estimates = None if estimate is None else estimate(margin).numpy()
            for i in range(group.start, group.stop):
                method, value, wd = fits[i]
                row: dict[str, Any] = {
                    "pool": name, "noise": noise_spec, "seed": seed,
                    "method": method, "param": value, "weight_decay": wd, "epochs": epochs,
                    "val_true": float(val_true[i]), "val_noisy": float(val_noisy[i]),
                    "test_acc": float(test_acc[i]), "pearson": float(linear[i]),
                    "spearman": float(spearman[i]), "corrupted": float(corrupted.mean()),
                }  # fmt: skip
                if group.loss.flags:
                    j = i - group.start
                    split = corruption_split(flagged[j].astype(np.float64), corrupted)
                    row["auroc"] = auroc(score[j], corrupted)
                    row["flagged"] = split.flagged
                    row["precision"] = _or_none(split.among_flagged)  # none flagged: undefined
                    row["recall"] = _or_none(split.recall)  # none corrupted: undefined
                if estimates is not None:
                    row["corruption_estimate"] = float(estimates[i - group.start])
                rows.append(row)
        stack.train()

    train_stacked(stack, groups, decay, train["first"], train["second"], train["noisy"],
                  epochs=max(config.epochs), batch_size=config.batch_size, lr=config.lr,
                  rng=rng, after_epoch=evaluate)  # fmt: skip
    return rows


_POOLS: dict[tuple[str, str | None], Pool] = {}
"""Pools a process has loaded, by the pool's content key and cache folder."""


def _pool(config: BenchConfig, env: str, cache: str | None, progress: bool = False) -> Pool:
    pool_config = config.pool_config(env)
    key = (pool_config.key(), cache)
    if key not in _POOLS:
        _POOLS[key] = load_pool(pool_config, cache, progress=progress)
    return _POOLS[key]


def _worker(
    config: BenchConfig, cache: str | None, cell: tuple[str, str, int]
) -> list[dict[str, Any]]:
    torch.set_num_threads(1)
    env, noise, seed = cell
    return run_cell(config, _pool(config, env, cache), noise, seed, label=env)


def _finished(out: Path) -> set[str]:
    """Keys of finished cells; rows of unfinished cells are dropped from results.jsonl."""
    done = {row["cell"] for row in read_metrics(out / "cells.jsonl")}
    rows = read_metrics(out / "results.jsonl")
    kept = [r for r in rows if cell_key(r["pool"], r["noise"], r["seed"]) in done]
    if len(kept) != len(rows):
        write_jsonl(out / "results.jsonl", kept)
    return done


def _progress(total: int, done: int) -> Generator[None, None, None]:
    bar = tqdm(total=total, initial=done, desc="bench cells", unit="cell",
               disable=not show_progress(True))  # fmt: skip
    try:
        while True:
            yield
            bar.update(1)
    finally:
        bar.close()


NOT_IN_RESULTS = ("workers",)
"""Config fields that do not change a bench's rows (how many processes compute them): a
rerun with another value continues the same results."""


def _results_fields(config: Any) -> Any:
    """The saved config without :data:`NOT_IN_RESULTS` (anything else unchanged)."""
    if not isinstance(config, dict):
        return config
    return {k: v for k, v in config.items() if k not in NOT_IN_RESULTS}


def run_bench(
    config: BenchConfig,
    out: str | os.PathLike[str],
    *,
    cache: str | os.PathLike[str] | None = None,
    overwrite: bool = False,
) -> list[dict[str, Any]]:
    """Run every unfinished cell of ``config`` into ``out``; returns all rows, in cell order
    (:meth:`BenchConfig.cells`) whatever the number of workers.

    Raises:
        InputError: ``out`` holds results of another config, or is not r3m's bench folder.
    """
    folder = Path(out)
    saved = folder / "config.json"
    wanted = to_jsonable(config)
    writes = ("config.json", "results.jsonl", "cells.jsonl", "summary.json")
    claim_output(folder, "bench", overwrite=overwrite, create=False, writes=writes)
    if saved.exists() and _results_fields(read_json(saved, "bench config")) != _results_fields(
        wanted
    ):
        raise InputError(
            f"{saved}: results of another bench config; choose another --out (or the same "
            "options as that run)"
        )
    cache_dir = None if cache is None else str(cache)
    for env in config.pools:  # build missing pools first, one at a time, with progress
        _pool(config, env, cache_dir, progress=True)
    folder, lock = claim_locked(folder, "bench", "bench", overwrite=overwrite, writes=writes)
    with lock:
        return _run_cells(config, folder, wanted, cache_dir)


def _run_cells(
    config: BenchConfig, folder: Path, wanted: dict[str, Any], cache_dir: str | None
) -> list[dict[str, Any]]:
    """:func:`run_bench` once the folder is claimed and locked: the config, every
    unfinished cell's rows as it ends, then the summary."""
    saved = folder / "config.json"
    if not saved.exists():
        atomic_write_text(saved, json.dumps(wanted, indent=2) + "\n")
    done = _finished(folder)
    todo = [c for c in config.cells() if cell_key(*c) not in done]
    ticks = _progress(len(config.cells()), len(done))
    next(ticks)
    start = time.perf_counter()

    def finish(cell: tuple[str, str, int], rows: list[dict[str, Any]]) -> None:
        append_jsonl(folder / "results.jsonl", *rows)
        append_jsonl(folder / "cells.jsonl", {"cell": cell_key(*cell)})
        next(ticks)

    if config.workers == 1 or len(todo) <= 1:
        for cell in todo:
            finish(cell, _worker(config, cache_dir, cell))
    else:
        calls = [(config, cache_dir, cell) for cell in todo]
        for index, rows in run_in_processes(_worker, calls, config.workers):
            finish(todo[index], rows)
    ticks.close()
    order = {cell_key(*cell): index for index, cell in enumerate(config.cells())}
    rows = sorted(  # in cell order, whichever process finished first (sorted() is stable)
        read_metrics(folder / "results.jsonl"),
        key=lambda row: order.get(cell_key(row["pool"], row["noise"], row["seed"]), len(order)),
    )
    atomic_write_json(
        folder / "summary.json",
        {"cells": len(config.cells()), "rows": len(rows),
         "seconds_this_call": round(time.perf_counter() - start, 1)},
    )  # fmt: skip
    return rows
