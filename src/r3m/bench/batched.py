"""Many reward models trained as one: a stacked MLP and its trainer.

``StackedRewardMLP`` holds ``M`` copies of :class:`r3m.reward.RewardMLP` (same layers,
activation and input standardization) as batched weight tensors ``(M, in, out)``; one
forward evaluates all of them on the same inputs with one batched matmul per layer.
:func:`train_stacked` trains them on the same pairs in the same minibatch order (the
paired design of ``r3m bench``), each with its own loss from :mod:`r3m.losses` and its own
weight decay, and is the same computation as ``M`` runs of
:class:`r3m.reward.RewardTrainer` (Adam's update is elementwise, so one Adam over stacked
tensors is ``M`` independent Adams; tested to 1e-10 in float64).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor, nn

from r3m.losses import PairLoss, segment_return
from r3m.reward import RewardMLP

__all__ = ["LossGroup", "StackedRewardMLP", "stacked_margins", "train_stacked"]


class StackedRewardMLP(nn.Module):
    """``M`` reward MLPs as one module: ``(..., d)`` features -> ``(M, ...)`` rewards."""

    def __init__(self, models: Sequence[RewardMLP]) -> None:
        """Stack ``models`` (copied; all of the same shape, leaky-ReLU or the same
        activation, sharing the input standardization of the first)."""
        super().__init__()
        linears = [[m for m in model.net if isinstance(m, nn.Linear)] for model in models]
        self.activation = next(m for m in models[0].net if not isinstance(m, nn.Linear))
        self.weights = nn.ParameterList(
            nn.Parameter(torch.stack([layers[i].weight.detach().T for layers in linears]).clone())
            for i in range(len(linears[0]))
        )
        self.biases = nn.ParameterList(
            nn.Parameter(torch.stack([layers[i].bias.detach() for layers in linears]).clone())
            for i in range(len(linears[0]))
        )
        self.register_buffer("input_mean", models[0].input_mean.detach().clone())
        self.register_buffer("input_std", models[0].input_std.detach().clone())

    input_mean: Tensor
    input_std: Tensor

    @property
    def n_models(self) -> int:
        """``M``."""
        return int(self.weights[0].shape[0])

    def forward(self, features: Tensor) -> Tensor:
        """Per-step rewards of every model, shape ``(M, *features.shape[:-1])``."""
        shape = features.shape[:-1]
        h = ((features - self.input_mean) / self.input_std).reshape(1, -1, features.shape[-1])
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = torch.baddbmm(b.unsqueeze(1), h.expand(w.shape[0], -1, -1), w)
            if i < last:
                h = self.activation(h)
        return h.reshape(self.n_models, *shape)

    def penalty(self, weight_decay: Tensor) -> Tensor:
        """``sum_m wd_m / 2 * ||theta_m||^2``: its gradient is Adam's L2 term ``wd_m theta_m``."""
        total = torch.zeros((), dtype=self.weights[0].dtype)
        for p in [*self.weights, *self.biases]:
            per_model = p.square().reshape(p.shape[0], -1).sum(dim=1)
            total = total + (weight_decay * per_model).sum() / 2
        return total


@dataclass(frozen=True)
class LossGroup:
    """Models ``start:stop`` of the stack train with ``loss``."""

    loss: PairLoss
    """Their loss."""
    start: int
    """First model."""
    stop: int
    """One past the last model."""


def stacked_margins(
    model: StackedRewardMLP, first: Tensor, second: Tensor, gamma: float = 1.0
) -> Tensor:
    """``(M, n)`` ``r(first) - r(second)`` of every model for segments ``(n, m, d)``."""
    both = model(torch.cat([first, second], dim=0))
    returns = segment_return(both, gamma)
    n = first.shape[0]
    return returns[:, :n] - returns[:, n:]


def train_stacked(
    model: StackedRewardMLP,
    groups: Sequence[LossGroup],
    weight_decay: Tensor,
    first: Tensor,
    second: Tensor,
    labels: Tensor,
    *,
    epochs: int,
    batch_size: int,
    lr: float,
    rng: np.random.Generator,
    gamma: float = 1.0,
    after_epoch: Callable[[int], None] | None = None,
) -> list[float]:
    """Fit every model of ``model`` on the pairs ``(first, second)`` with hard ``labels``
    (1: first preferred), Adam at ``lr``, the minibatch order of ``RewardTrainer``
    (``rng.permutation`` each epoch), each model's group loss and weight decay.

    Args:
        model: the stack.
        groups: which loss each model trains with (covering ``0:M``).
        weight_decay: ``(M,)`` Adam L2 weight decay of each model.
        first: ``(n, m, d)`` segments of the first side of each pair.
        second: ``(n, m, d)`` segments of the second side.
        labels: ``(n,)`` labels in {0, 1}.
        epochs: passes over the pairs, as :class:`r3m.reward.RewardTrainerConfig`.
        batch_size: pairs per Adam step, likewise.
        lr: Adam's learning rate, likewise.
        rng: draws the minibatch order.
        gamma: discount inside a segment.
        after_epoch: called with the number of epochs done after each epoch.

    Returns:
        The mean training loss of each epoch (weight decay left out), summed over models.
    """
    sign = labels * 2 - 1
    optimizer = torch.optim.Adam(model.parameters(), lr=lr)
    n = first.shape[0]
    history: list[float] = []
    model.train()
    for epoch in range(epochs):
        order = torch.from_numpy(rng.permutation(n))
        total = 0.0
        for start in range(0, n, batch_size):
            batch = order[start : start + batch_size]
            margin = stacked_margins(model, first[batch], second[batch], gamma) * sign[batch]
            loss = torch.stack([g.loss.objective(margin[g.start : g.stop]).sum() for g in groups])
            objective = loss.sum() + model.penalty(weight_decay)
            optimizer.zero_grad(set_to_none=True)
            objective.backward()  # type: ignore[no-untyped-call]
            optimizer.step()
            total += float(loss.detach().sum()) * batch.numel()
        history.append(total / n)
        if after_epoch is not None:
            after_epoch(epoch + 1)
    return history
