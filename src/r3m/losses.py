"""Preference losses as pure per-sample functions (optax style).

Every function maps tensors to one value per pair and never reduces: trainers take the mean
and log. The *margin* of a pair is ``r(z_w) - r(z_l)``, the reward of the preferred side
minus the reward of the other (for DPO it is ``beta * (logratio_w - logratio_l)``).

The robust loss of R^3M (Bukharin et al. 2024, eq. ``eq:rm``) adds to the Bradley-Terry
log-likelihood of pair ``i`` a perturbation ``delta_i`` with an l1 penalty::

    l_i(r, delta_i) = -log sigmoid(margin_i + delta_i) + lam * |delta_i|

whose minimizer over ``delta_i`` has the closed form (eq. ``eq:soft-thresholding``)::

    delta_i = max(log(1/lam - 1) - margin_i, 0).

With ``c = log(1/lam - 1)`` the profiled loss is a Huber-like logistic loss: equal to the
Bradley-Terry loss for ``margin >= c`` and linear with slope ``-lam`` below ``c``. Its
gradient in the margin is the Bradley-Terry gradient with each pair's weight
``sigmoid(-margin)`` capped at ``lam`` (see docs/losses.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor

from r3m.errors import InputError

__all__ = [
    "PreferenceLoss",
    "available_losses",
    "bt_loss",
    "cdpo_loss",
    "check_lam",
    "make_loss",
    "r3m_delta",
    "r3m_dpo_loss",
    "r3m_loss",
    "r3m_threshold",
    "register_loss",
    "segment_return",
]

PreferenceLoss = Callable[[Tensor], tuple[Tensor, Tensor]]
"""A per-pair loss of the margin: ``loss, delta = fn(margin)``, both of the margin's shape."""


def check_lam(lam: float) -> float:
    """Validate the l1 weight of R^3M.

    Args:
        lam: per-pair penalty on ``|delta_i|``.

    Returns:
        ``lam`` as a float.

    Raises:
        ValueError: unless ``0 < lam < 1`` (at ``lam >= 1`` delta is always 0, at
            ``lam <= 0`` it is unbounded).
    """
    try:
        value = float(lam)
    except (TypeError, ValueError):
        value = math.nan
    if isinstance(lam, bool) or not (0.0 < value < 1.0) or math.isnan(value):
        raise InputError(f"lam must lie in the open interval (0, 1), got {lam!r}")
    return value


def r3m_threshold(lam: float) -> float:
    """The margin ``c = log(1/lam - 1)`` below which R^3M sets ``delta > 0``.

    Computed as ``log1p(-lam) - log(lam)``, which keeps full precision for ``lam`` near 1
    where ``1/lam - 1`` loses digits.

    Args:
        lam: l1 weight in (0, 1).

    Returns:
        The threshold; positive for ``lam < 0.5``, negative for ``lam > 0.5``.
    """
    lam = check_lam(lam)
    return math.log1p(-lam) - math.log(lam)


def bt_loss(margin: Tensor) -> Tensor:
    """Bradley-Terry cross-entropy ``-log sigmoid(margin)`` per pair.

    Written as ``softplus(-margin)``, which equals ``-logsigmoid(margin)`` and never
    evaluates ``log(0)``: at ``margin = -1e4`` it returns ``1e4`` and at ``+1e4`` it
    returns 0, without overflow in ``exp``.

    Args:
        margin: ``r(z_w) - r(z_l)``, any shape.

    Returns:
        Loss of the margin's shape, no reduction.
    """
    return F.softplus(-margin)


def r3m_delta(margin: Tensor, lam: float) -> Tensor:
    """Closed-form R^3M perturbation ``max(log(1/lam - 1) - margin, 0)`` (paper eq.
    ``eq:soft-thresholding``), the exact minimizer over ``d`` of
    ``-log sigmoid(margin + d) + lam * |d|``.

    Args:
        margin: ``r(z_w) - r(z_l)``, any shape.
        lam: l1 weight in (0, 1).

    Returns:
        ``delta`` of the margin's shape, detached from the graph, ``>= 0``.

    Raises:
        ValueError: if ``lam`` is outside (0, 1).
    """
    threshold = r3m_threshold(lam)
    # rsub then an in-place clamp: two kernels and one allocation (c - margin is a fresh tensor)
    return torch.rsub(margin.detach(), threshold).clamp_min_(0.0)


def r3m_loss(margin: Tensor, lam: float) -> tuple[Tensor, Tensor]:
    """R^3M loss per pair with delta at its closed-form minimizer (alternating scheme).

    ``loss_i = -log sigmoid(margin_i + delta_i) + lam * delta_i`` with ``delta_i`` from
    :func:`r3m_delta`, detached: delta is the exact minimizer for the current reward and the
    reward then takes a gradient step (paper eqs. ``eq:update-delta`` and ``phi-SGD``).

    Identity (tested): with ``c = log(1/lam - 1)``, ``loss = bt_loss(margin)`` for
    ``margin >= c`` and ``loss = -log(1 - lam) + lam * (c - margin)`` below ``c``; the
    gradient in the margin is ``-min(sigmoid(-margin), lam)``.

    Args:
        margin: ``r(z_w) - r(z_l)``, any shape, may require grad.
        lam: l1 weight in (0, 1).

    Returns:
        ``(loss, delta)``, both of the margin's shape, no reduction; ``delta`` is detached.
    """
    delta = r3m_delta(margin, lam)
    neg_delta = delta.neg()
    # The graph holds three ops (sub, softplus, add with alpha) instead of five: on small
    # batches every op is dispatch overhead (BENCHMARKS.md). softplus(-x) is the
    # overflow-free form of -log sigmoid(x) (see bt_loss).
    loss = torch.add(F.softplus(neg_delta - margin), neg_delta, alpha=-lam)
    return loss, delta


def segment_return(rewards: Tensor, gamma: float = 1.0) -> Tensor:
    """Discounted segment return ``r(z) = sum_t gamma^t r(s_t, a_t)``.

    The paper writes ``sum_{t=1}^m gamma^t r_t``; this sums from ``t = 0`` so that
    ``gamma = 1`` gives the plain sum. The two differ by the constant factor ``gamma``.

    Args:
        rewards: per-step rewards, shape ``(..., m)``.
        gamma: discount in (0, 1].

    Returns:
        Returns of shape ``(...)``.

    Raises:
        ValueError: if ``gamma`` is outside (0, 1].
    """
    if not 0.0 < gamma <= 1.0:
        raise InputError(f"gamma must lie in (0, 1], got {gamma!r}")
    if gamma == 1.0:
        return rewards.sum(dim=-1)
    steps = torch.arange(rewards.shape[-1], dtype=rewards.dtype, device=rewards.device)
    return (rewards * gamma**steps).sum(dim=-1)


def r3m_dpo_loss(
    chosen_logratio: Tensor, rejected_logratio: Tensor, beta: float, lam: float
) -> tuple[Tensor, Tensor]:
    """R^3M-DPO per pair (paper, "Extension to direct preference optimization").

    The DPO implicit-reward margin ``m = beta * (log pi/pi_ref(y_w) - log pi/pi_ref(y_l))``
    replaces the reward margin in :func:`r3m_loss`: ``-log sigmoid(m + delta) + lam * delta``
    with ``delta = max(log(1/lam - 1) - m, 0)``, detached.

    Args:
        chosen_logratio: ``(n,)`` ``log pi(y_w|x) - log pi_ref(y_w|x)``.
        rejected_logratio: ``(n,)`` the same for ``y_l``.
        beta: DPO temperature, > 0.
        lam: l1 weight in (0, 1).

    Returns:
        ``(loss, delta)``, each ``(n,)``, no reduction.
    """
    return r3m_loss(beta * (chosen_logratio - rejected_logratio), lam)


def cdpo_loss(margin: Tensor, eps: float) -> Tensor:
    """Conservative DPO (label smoothing) per pair: ``(1 - eps) * bt_loss(m) + eps *
    bt_loss(-m)``, the cross-entropy against a label that is wrong with probability ``eps``
    (TRL 1.20 removed it from its ``sigmoid`` loss).

    Args:
        margin: ``(n,)`` margin, e.g. ``beta * (chosen_logratio - rejected_logratio)``.
        eps: label-smoothing rate in [0, 0.5).

    Returns:
        ``(n,)`` loss, no reduction.
    """
    if not 0.0 <= eps < 0.5:
        raise InputError(f"eps must lie in [0, 0.5), got {eps!r}")
    return (1 - eps) * bt_loss(margin) + eps * bt_loss(-margin)


def _ce_factory() -> PreferenceLoss:
    def ce(margin: Tensor) -> tuple[Tensor, Tensor]:
        return bt_loss(margin), torch.zeros_like(margin).detach()

    return ce


def _r3m_factory(lam: float) -> PreferenceLoss:
    lam = check_lam(lam)

    def r3m(margin: Tensor) -> tuple[Tensor, Tensor]:
        return r3m_loss(margin, lam)

    return r3m


def _cdpo_factory(eps: float) -> PreferenceLoss:
    cdpo_loss(torch.zeros(1), eps)  # validate eps once, here

    def cdpo(margin: Tensor) -> tuple[Tensor, Tensor]:
        return cdpo_loss(margin, eps), torch.zeros_like(margin).detach()

    return cdpo


_REGISTRY: dict[str, Callable[..., PreferenceLoss]] = {
    "ce": _ce_factory,
    "r3m": _r3m_factory,
    "cdpo": _cdpo_factory,
}


def register_loss(name: str, factory: Callable[..., PreferenceLoss]) -> None:
    """Add a loss to the registry: ``factory(**params)`` returns a :data:`PreferenceLoss`.

    Raises:
        ValueError: if the name is taken.
    """
    if name in _REGISTRY:
        raise ValueError(f"loss {name!r} is already registered")
    _REGISTRY[name] = factory


def available_losses() -> list[str]:
    """Names accepted by :func:`make_loss`, sorted."""
    return sorted(_REGISTRY)


def make_loss(name: str, **params: Any) -> PreferenceLoss:
    """Build a registered per-pair loss of the margin.

    Args:
        name: a registry name (``"ce"``, ``"r3m"``, ...).
        **params: the factory's parameters, e.g. ``lam`` for ``"r3m"``.

    Returns:
        ``fn(margin) -> (loss, delta)``.

    Raises:
        ValueError: for an unknown name (the message lists valid names) or bad parameters.
    """
    try:
        factory = _REGISTRY[name]
    except KeyError:
        valid = ", ".join(available_losses())
        raise InputError(f"unknown loss {name!r}; valid: {valid}") from None
    try:
        return factory(**params)
    except TypeError as err:
        raise InputError(f"bad parameters {params} for loss {name!r}: {err}") from None
