"""Reward networks and the generic reward trainer (any loss of :mod:`r3m.losses`).

The trainer fits any torch module that maps per-step features ``(..., feature_dim)`` to
per-step rewards ``(..., 1)`` or ``(...)`` on the pairs of a :class:`~r3m.data.PairStore`,
with the per-pair losses of :mod:`r3m.losses`. After training it records, by pair id, the
final ``delta`` of every pair (computed with the final reward), and reports the paper's
sparsity rate, the share of pairs with ``delta > 0``.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor, nn
from tqdm.auto import tqdm

from r3m.config import (
    CarriesParsed,
    carry,
    check_finite,
    check_positive_floats,
    check_positive_ints,
)
from r3m.console import show_progress
from r3m.data import PairStore
from r3m.errors import InputError
from r3m.losses import PairLoss, configured_loss, segment_return

__all__ = [
    "RewardMLP",
    "RewardTrainer",
    "RewardTrainerConfig",
    "TrainReport",
    "pair_margins",
    "preference_accuracy",
    "soft_label_loss",
    "soft_label_objective",
]


class RewardMLP(nn.Module):
    """The paper's reward network: an MLP with two hidden layers of 64 units.

    Maps ``(..., in_dim)`` features of a state-action step to ``(...)`` rewards.
    """

    def __init__(
        self,
        in_dim: int,
        hidden: tuple[int, ...] = (64, 64),
        activation: Literal["relu", "tanh", "leaky_relu"] = "leaky_relu",
    ) -> None:
        """Build the network.

        Args:
            in_dim: feature size of one step (observation + action).
            hidden: hidden layer widths.
            activation: non-linearity between layers.
        """
        super().__init__()
        # Inputs are standardized by fixed statistics (identity until fit_input_scale):
        # raw observations mix scales (angles vs velocities of 10+), which measurably slows
        # and biases reward learning from few noisy labels.
        self.register_buffer("input_mean", torch.zeros(in_dim))
        self.register_buffer("input_std", torch.ones(in_dim))
        act: type[nn.Module] = {"relu": nn.ReLU, "tanh": nn.Tanh, "leaky_relu": nn.LeakyReLU}[
            activation
        ]
        layers: list[nn.Module] = []
        width = in_dim
        for size in hidden:
            layers += [nn.Linear(width, size), act()]
            width = size
        layers.append(nn.Linear(width, 1))
        self.net = nn.Sequential(*layers)

    input_mean: Tensor
    input_std: Tensor

    @torch.no_grad()
    def fit_input_scale(self, features: Tensor) -> None:
        """Standardize inputs from now on by the mean and std of ``features`` ``(..., d)``."""
        flat = features.reshape(-1, features.shape[-1]).to(self.input_mean.dtype)
        self.input_mean.copy_(flat.mean(dim=0))
        if len(flat) > 1:
            self.input_std.copy_(flat.std(dim=0).clamp_min(1e-6))

    def forward(self, features: Tensor) -> Tensor:
        """Per-step reward, shape ``features.shape[:-1]``."""
        out: Tensor = self.net((features - self.input_mean) / self.input_std).squeeze(-1)
        return out


@dataclass(frozen=True)
class RewardTrainerConfig(CarriesParsed):
    """How to fit a reward on preference pairs."""

    loss: str = "r3m"
    """Loss, a name of r3m.losses' registry: r3m (robust, l1-perturbed), ce (Bradley-Terry)
    or any other robust loss (docs/losses.md lists each with its parameter)."""
    lam: float | None = None
    """R^3M's raw l1 weight in (0, 1) (the paper's parameter): pairs with margin below
    log(1/lam - 1) get delta > 0. Unset: R^3M at lam_share."""
    lam_share: float | None = None
    """R^3M's scale-free form: the share of each batch whose weight is capped (threshold at
    that quantile of the batch's margins, CE's gradient mass; docs/lam.md). Unset with lam
    unset: 0.2. Give lam or lam_share, not both."""
    loss_param: float | None = None
    """The parameter of a loss other than R^3M (each loss's parameter, range and default:
    docs/losses.md); unset: the registry default."""
    epochs: int = 5
    """Passes over all pairs per call of train()."""
    batch_size: int = 64
    """Pairs per Adam step."""
    lr: float = 5e-3
    """Adam learning rate."""
    weight_decay: float = 0.0
    """Adam (L2) weight decay."""
    gamma: float = 1.0
    """Discount inside a segment's return, in (0, 1]."""
    progress: bool = False
    """Show a progress bar."""

    def __post_init__(self) -> None:
        carry(self, "_pair_loss", configured_loss(self.loss, self.lam, self.loss_param,
                                                  self.lam_share))  # fmt: skip
        check_positive_ints(self, ("epochs", "batch_size"))
        check_positive_floats(self, ("lr",))
        check_finite(self, ("weight_decay", "gamma"), low=0.0)
        if not 0.0 < self.gamma <= 1.0:
            raise InputError(f"gamma must lie in (0, 1], got {self.gamma!r}")

    @property
    def pair_loss(self) -> PairLoss:
        """The loss this config names, with its parameter: built once, when the config was
        made (a PairLoss holds no state, so trainers share it)."""
        loss: PairLoss = self.__dict__["_pair_loss"]
        return loss


def soft_label_loss(loss_fn: PairLoss, margin: Tensor, labels: Tensor) -> tuple[Tensor, Tensor]:
    """Per-pair loss for labels ``y = P(first preferred)`` in [0, 1].

    ``loss = y * L(m) + (1 - y) * L(-m)`` with ``m = r(first) - r(second)``: for a hard
    label this is ``L`` of the margin of the preferred side; ``y = 0.5`` (B-Pref's equal
    teacher) averages both orientations. ``delta`` is combined with the same weights.

    Args:
        loss_fn: a per-pair loss ``(loss, delta) = loss_fn(margin)``.
        margin: ``(n,)`` first-minus-second reward.
        labels: ``(n,)`` soft labels.

    Returns:
        ``(loss, delta)`` of shape ``(n,)``.
    """
    hard = (labels == 0) | (labels == 1)
    if bool(hard.all()):
        sign = labels * 2 - 1
        return loss_fn(margin * sign)
    loss_first, delta_first = loss_fn(margin)
    loss_second, delta_second = loss_fn(-margin)
    return (
        labels * loss_first + (1 - labels) * loss_second,
        labels * delta_first + (1 - labels) * delta_second,
    )


def soft_label_objective(loss_fn: PairLoss, margin: Tensor, labels: Tensor) -> Tensor:
    """What a trainer minimizes on a batch with labels ``y = P(first preferred)``: the
    loss's objective of the oriented margins for hard labels; for soft ones the mean of
    :func:`soft_label_loss` (a batch-level objective needs hard labels).

    Raises:
        InputError: soft labels with a batch-level loss.
    """
    hard = (labels == 0) | (labels == 1)
    if bool(hard.all()):
        return loss_fn.objective(margin * (labels * 2 - 1))
    if loss_fn.batch is not None:
        raise InputError(f"loss {loss_fn.name!r} is batch-level and needs hard labels (0 or 1)")
    return soft_label_loss(loss_fn, margin, labels)[0].mean(dim=-1)


def pair_margins(model: nn.Module, first: Tensor, second: Tensor, gamma: float = 1.0) -> Tensor:
    """``r(first) - r(second)`` for segments ``(n, m, d)`` (or single steps ``(n, d)``)."""
    if first.ndim == 2:
        first, second = first.unsqueeze(1), second.unsqueeze(1)
    both = model(torch.cat([first, second], dim=0))
    returns = segment_return(both, gamma)
    n = first.shape[0]
    return returns[:n] - returns[n:]


@torch.no_grad()
def _all_margins(model: nn.Module, store: PairStore, gamma: float, chunk: int = 8192) -> Tensor:
    parts = []
    for start in range(0, len(store), chunk):
        first = torch.from_numpy(store.first[start : start + chunk])
        second = torch.from_numpy(store.second[start : start + chunk])
        parts.append(pair_margins(model, first, second, gamma))
    return torch.cat(parts) if parts else torch.zeros(0)


def preference_accuracy(model: nn.Module, store: PairStore, gamma: float = 1.0) -> float:
    """Share of hard-labelled pairs whose label the model's returns agree with."""
    hard = (store.labels == 0) | (store.labels == 1)
    if not hard.any():
        return float("nan")
    margins = _all_margins(model, store, gamma).numpy()
    predicted = margins > 0
    return float(np.mean(predicted[hard] == (store.labels[hard] == 1)))


@dataclass
class TrainReport:
    """What one call of :meth:`RewardTrainer.train` measured."""

    epoch_losses: list[float] = field(default_factory=list)
    """Mean training loss of each epoch."""
    sparsity: float = float("nan")
    """Share of pairs with final delta > 0 (0 for CE)."""
    delta_mean: float = float("nan")
    """Mean final delta over all pairs."""
    n_pairs: int = 0
    """Pairs trained on."""


class RewardTrainer:
    """Fits a reward module on a :class:`PairStore` with CE or R^3M and Adam.

    The optimizer persists across calls of :meth:`train` (the control loop trains the same
    reward after every stage); :meth:`state_dict` saves it for resuming.
    """

    def __init__(self, model: nn.Module, config: RewardTrainerConfig) -> None:
        """Wrap ``model`` (per-step features -> per-step rewards) with ``config``."""
        self.model = model
        self.config = config
        self.loss_fn = config.pair_loss
        self.optimizer = torch.optim.Adam(
            model.parameters(), lr=config.lr, weight_decay=config.weight_decay
        )

    def set_loss(self, loss_fn: PairLoss) -> None:
        """Train with ``loss_fn`` from now on (``--lam auto`` changes lam between stages)."""
        self.loss_fn = loss_fn

    def margins(self, store: PairStore) -> NDArray[np.float64]:
        """``r(first) - r(second)`` of every pair in ``store`` under the current reward."""
        self.model.eval()
        return _all_margins(self.model, store, self.config.gamma).double().numpy()

    def train(self, store: PairStore, rng: np.random.Generator) -> TrainReport:
        """Run ``config.epochs`` epochs over ``store``, then record final delta by id.

        Args:
            store: pairs to fit; their ``delta`` is overwritten with the final values.
            rng: shuffles the pairs; the only randomness used.

        Returns:
            Epoch losses, sparsity rate and mean delta.
        """
        cfg = self.config
        n = len(store)
        report = TrainReport(n_pairs=n)
        if n == 0:
            return report
        first = torch.from_numpy(store.first)
        second = torch.from_numpy(store.second)
        labels = torch.from_numpy(store.labels).to(first.dtype)
        steps = cfg.epochs * math.ceil(n / cfg.batch_size)
        bar = tqdm(
            total=steps,
            desc=f"reward[{cfg.loss}]",
            disable=not show_progress(cfg.progress),
            leave=False,
        )
        self.model.train()
        for _ in range(cfg.epochs):
            order = torch.from_numpy(rng.permutation(n))
            total = 0.0
            for start in range(0, n, cfg.batch_size):
                batch = order[start : start + cfg.batch_size]
                margin = pair_margins(self.model, first[batch], second[batch], cfg.gamma)
                mean_loss = soft_label_objective(self.loss_fn, margin, labels[batch])
                self.optimizer.zero_grad(set_to_none=True)
                mean_loss.backward()  # type: ignore[no-untyped-call]
                self.optimizer.step()
                total += mean_loss.item() * batch.numel()
                bar.update(1)
            report.epoch_losses.append(total / n)
        bar.close()
        delta = self.final_delta(store)
        store.set_delta(store.ids, delta)
        report.sparsity = float(np.mean(delta > 0))
        report.delta_mean = float(delta.mean())
        return report

    @torch.no_grad()
    def final_delta(self, store: PairStore) -> NDArray[np.float64]:
        """Delta of every pair in ``store`` under the current reward, in store order."""
        self.model.eval()
        margin = _all_margins(self.model, store, self.config.gamma)
        labels = torch.from_numpy(store.labels).to(margin.dtype)
        _, delta = soft_label_loss(self.loss_fn, margin, labels)
        return delta.double().numpy()

    def state_dict(self) -> dict[str, object]:
        """Model and optimizer state, for checkpoints (a deep copy: torch's optimizer
        ``load_state_dict`` would otherwise share moment tensors with this trainer)."""
        return copy.deepcopy(
            {"model": self.model.state_dict(), "optimizer": self.optimizer.state_dict()}
        )

    def load_state_dict(self, state: dict[str, object]) -> None:
        """Restore :meth:`state_dict`."""
        self.model.load_state_dict(state["model"])  # type: ignore[arg-type]
        self.optimizer.load_state_dict(state["optimizer"])  # type: ignore[arg-type]
