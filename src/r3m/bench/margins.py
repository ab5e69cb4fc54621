"""Where a reward's margins lie while it trains: the scale lambda acts on.

R^3M's lambda acts only through the threshold ``c = log(1/lam - 1)`` on the margin of each
pair, so what it does depends on how large the margins are. :func:`margin_trajectories`
trains fits of one bench cell (same pairs, labels, initialization and minibatch order as
``r3m bench``) and records, after every epoch, the quantiles of the margins of the clean and
of the corrupted training pairs (oriented to their noisy label: negative means the reward
contradicts the label) and the share of pairs below the thresholds of a few lambdas.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from r3m.bench.batched import stacked_margins, train_stacked
from r3m.bench.cells import build_stack, cell_data
from r3m.bench.config import BenchConfig
from r3m.bench.pools import Pool
from r3m.losses import r3m_threshold

__all__ = ["MarginSetting", "margin_trajectories"]

QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)
LAMS = (0.1, 0.3, 0.5, 0.7, 0.9)


@dataclass(frozen=True)
class MarginSetting:
    """One way of training the reward whose margins are recorded."""

    name: str
    """Label in tables and figures."""
    method: str
    """Registry loss."""
    param: float | None
    """Its parameter."""
    weight_decay: float
    """Adam L2 weight decay."""
    standardize: bool = True
    """Standardize inputs by the training features (r3m's reward MLP); False is the paper's
    raw inputs."""


def margin_trajectories(
    config: BenchConfig,
    pool: Pool,
    noise_spec: str,
    seed: int,
    settings: list[MarginSetting],
    epochs: int,
) -> list[dict[str, Any]]:
    """One row per setting and epoch: quantiles of clean / corrupted oriented margins, their
    standard deviation, and the share of pairs below each lambda's threshold."""
    data = cell_data(config, pool, noise_spec, seed)
    train = data.train
    rows: list[dict[str, Any]] = []
    corrupted = np.asarray(train["corrupted"], bool)
    sign = train["noisy"] * 2 - 1
    for setting in settings:
        stack, groups, decay = build_stack(
            [(setting.method, setting.param, setting.weight_decay)], train, seed
        )
        if not setting.standardize:
            stack.input_mean.zero_()
            stack.input_std.fill_(1.0)
        rng = copy.deepcopy(data.rng)  # every setting: the bench's minibatch order

        @torch.no_grad()
        def record(epoch: int, stack: Any = stack, setting: MarginSetting = setting) -> None:
            stack.eval()
            margin = (stacked_margins(stack, train["first"], train["second"]) * sign)[0]
            values = margin.double().numpy()
            row: dict[str, Any] = {"noise": noise_spec, "seed": seed, "setting": setting.name,
                                   "epoch": epoch, "std": float(values.std())}  # fmt: skip
            for part, mask in (("clean", ~corrupted), ("corrupted", corrupted)):
                if mask.any():
                    for q, v in zip(QUANTILES, np.quantile(values[mask], QUANTILES), strict=True):
                        row[f"{part}_q{round(q * 100):02d}"] = float(v)
            for lam in LAMS:
                row[f"below_lam_{lam}"] = float(np.mean(values < r3m_threshold(lam)))
            rows.append(row)
            stack.train()

        record(0)
        train_stacked(stack, groups, decay, train["first"], train["second"], train["noisy"],
                      epochs=epochs, batch_size=config.batch_size, lr=config.lr, rng=rng,
                      after_epoch=record)  # fmt: skip
    return rows
