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
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor

from r3m.errors import InputError

__all__ = [
    "LAM_SHARE_DEFAULT",
    "LossInfo",
    "PairLoss",
    "available_losses",
    "bt_loss",
    "cdpo_loss",
    "check_lam",
    "check_lam_choice",
    "check_lam_share",
    "configured_loss",
    "drdpo_objective",
    "fixed_threshold",
    "hinge_loss",
    "holder_clean_share",
    "holder_objective",
    "ipo_loss",
    "loss_info",
    "make_loss",
    "quantile_threshold",
    "r3m_delta",
    "r3m_dpo_loss",
    "r3m_loss",
    "r3m_relative_objective",
    "r3m_threshold",
    "rdpo_loss",
    "register_loss",
    "repo_objective",
    "repo_posterior",
    "repo_reliability",
    "ropo_loss",
    "segment_return",
    "small_loss_objective",
    "spread_threshold",
    "sympo_loss",
    "sympo_ramp_loss",
]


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
    return _open_unit("lam", lam)


def _open_unit(name: str, given: float) -> float:
    try:
        value = float(given)
    except (TypeError, ValueError):
        value = math.nan
    if isinstance(given, bool) or not (0.0 < value < 1.0) or math.isnan(value):
        raise InputError(f"{name} must lie in the open interval (0, 1), got {given!r}")
    return value


LAM_SHARE_DEFAULT = 0.2
"""The share of each batch whose weight R^3M caps when neither ``lam`` nor ``lam_share`` is
given (the default chosen on held-out bench settings, docs/results/lam-default.md)."""


def check_lam_share(share: float) -> float:
    """Validate ``lam_share``, the scale-free form of R^3M's lambda.

    Raises:
        InputError: unless ``0 < share < 1``.
    """
    return _open_unit("lam_share", share)


def check_lam_choice(lam: object, lam_share: object) -> None:
    """``lam`` and ``lam_share`` are two spellings of R^3M's one parameter: give at most one.

    Raises:
        InputError: naming both values.
    """
    if lam is not None and lam_share is not None:
        raise InputError(
            f"give lam or lam_share, not both (got lam={lam!r}, lam_share={lam_share!r})"
        )


def r3m_threshold(lam: float) -> float:
    """The margin ``c = log(1/lam - 1)`` below which R^3M sets ``delta > 0``.

    Computed as ``log1p(-lam) - log(lam)``, which keeps full precision for ``lam`` near 1
    where ``1/lam - 1`` loses digits.

    Args:
        lam: l1 weight in (0, 1).

    Returns:
        The threshold; positive for ``lam < 0.5``, negative for ``lam > 0.5``.
    """
    return _threshold_of(check_lam(lam))


def _threshold_of(lam: float) -> float:
    # r3m_threshold without the check: for a lam validated once where the loss was built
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
    return _delta_at(margin, r3m_threshold(lam))


def _delta_at(margin: Tensor, threshold: float) -> Tensor:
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
    lam = check_lam(lam)
    return _r3m_loss_at(margin, lam, _threshold_of(lam))


def _r3m_loss_at(margin: Tensor, lam: float, threshold: float) -> tuple[Tensor, Tensor]:
    # r3m_loss for a lam checked once and its threshold computed once (a PairLoss's closure)
    delta = _delta_at(margin, threshold)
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

    ``gamma`` is not checked here (this runs every batch): the configs that carry it
    (``RewardTrainerConfig``) validate it once.
    """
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
    return _cdpo_at(margin, eps)


def _cdpo_at(margin: Tensor, eps: float) -> Tensor:
    # cdpo_loss for an eps the registry checked once (_check_param)
    return (1 - eps) * bt_loss(margin) + eps * bt_loss(-margin)


def _check_param(name: str, param: str, value: float, low: float, high: float,
                 closed_low: bool, closed_high: bool) -> float:  # fmt: skip
    try:
        number = float(value)
    except (TypeError, ValueError):
        number = math.nan
    above = number >= low if closed_low else number > low
    below = number <= high if closed_high else number < high
    if isinstance(value, bool) or not (above and below):
        left, right = "[" if closed_low else "(", "]" if closed_high else ")"
        interval = f"{left}{low:g}, {high:g}{right}"
        if interval == "(0, 1)":
            interval = "the open interval (0, 1)"  # as check_lam and check_lam_share say it
        raise InputError(f"{param} must lie in {interval}, got {value!r} (loss {name})")
    return number


def rdpo_loss(margin: Tensor, eps: float) -> Tensor:
    """Provably robust DPO (Chowdhury et al., ICML 2024, eq. 8): the unbiased estimate of
    the clean loss under labels flipped with a known rate ``eps``::

        l = ((1 - eps) * bt(m) - eps * bt(-m)) / (1 - 2 eps)

    With ``eps = 0`` it is the Bradley-Terry loss. Unbounded below for large margins, as in
    the paper (TRL's ``loss_type="robust"`` is the same formula).

    Args:
        margin: margin of the labelled-preferred side, any shape.
        eps: the flip rate the method is told, in [0, 0.5).
    """
    return ((1 - eps) * bt_loss(margin) - eps * bt_loss(-margin)) / (1 - 2 * eps)


def ipo_loss(margin: Tensor, target: float) -> Tensor:
    """IPO's squared loss (Azar et al., AISTATS 2024, eq. 17) ``(m - target)^2``.

    IPO regresses the log-ratio difference ``h`` on ``1 / (2 tau)``; with the DPO margin
    ``m = beta * h`` and ``tau = beta`` this is ``beta^2 (h - 1/(2 beta))^2``, TRL's
    ``loss_type="ipo"`` times the constant ``beta^2``, at ``target = 1/2``. For a reward
    model ``target`` sets the margin scale the rewards are pulled to.
    """
    return (margin - target).square()


def hinge_loss(margin: Tensor, target: float) -> Tensor:
    """SLiC's calibration hinge (Zhao et al. 2023, eq. 2) ``max(0, target - m)``; TRL's
    ``loss_type="hinge"`` at ``target = 1``."""
    return torch.relu(target - margin)


def ropo_loss(margin: Tensor, alpha: float) -> Tensor:
    """ROPO's noise-tolerant loss (Liang et al., ICML 2025): a convex combination of the
    Bradley-Terry loss and the symmetric loss ``sigmoid(-m)`` (``sigmoid(-m) +
    sigmoid(m) = 1``, which makes the risk's minimizer the same under symmetric label
    noise)::

        l = 4 alpha / (1 + alpha)^2 * bt(m) + 4 alpha^2 / (1 + alpha)^2 * sigmoid(-m)

    The symmetric term's gradient ``-sigmoid(m) sigmoid(-m)`` vanishes for confidently
    contradicted pairs, so large ``alpha`` suppresses the pairs the model disagrees with.
    ``alpha = 1`` weighs both terms 1.
    """
    scale = 4 * alpha / (1 + alpha) ** 2
    return scale * bt_loss(margin) + scale * alpha * torch.sigmoid(-margin)


def sympo_loss(margin: Tensor) -> Tensor:
    """SymPO's symmetric sigmoid loss (Nishimori et al. 2025, the reference code's
    ``sigmoid_loss`` on the DPO margin): ``sigmoid(-m)``. Symmetric (``l(m) + l(-m) = 1``),
    so under symmetric label noise the risk has the clean risk's minimizer; its gradient
    ``-sigmoid(m) sigmoid(-m)`` vanishes for confidently contradicted pairs. ``torch.sigmoid``
    is exact at any margin (no overflow)."""
    return torch.sigmoid(-margin)


def sympo_ramp_loss(margin: Tensor) -> Tensor:
    """SymPO's symmetric ramp loss (the reference code's ``symmetric_ramp_loss``):
    ``clamp(1/2 - m/2, 0, 1)``, also symmetric (``l(m) + l(-m) = 1``); zero gradient once
    ``|m| > 1``."""
    return (0.5 - 0.5 * margin).clamp(0.0, 1.0)


REPO_EM_STEPS = 20
"""EM iterations per batch of :func:`repo_reliability` (from the prior ``eta``)."""


def repo_posterior(margin: Tensor, eta: Tensor | float) -> Tensor:
    """RE-PO's E-step: the posterior probability that each pair's label is correct when the
    annotator gives the true order with probability ``eta`` (reliability) and the true order
    follows Bradley-Terry in the margin::

        w_i = eta sigmoid(m_i) / (eta sigmoid(m_i) + (1 - eta) sigmoid(-m_i))
            = sigmoid(m_i + logit(eta))

    written in the last form, which is exact at any margin (``eta`` broadcast over the last
    dimension)."""
    eta = torch.as_tensor(eta, dtype=margin.dtype, device=margin.device).clamp(1e-6, 1 - 1e-6)
    logit = torch.log(eta) - torch.log1p(-eta)
    return torch.sigmoid(margin + (logit.unsqueeze(-1) if logit.ndim else logit))


def repo_reliability(margin: Tensor, eta: float) -> Tensor:
    """RE-PO's estimate of the annotator's reliability on a batch (shape
    ``margin.shape[:-1]``, detached): EM from the prior ``eta``, alternating the posterior
    (:func:`repo_posterior`) and the reliability's M-step ``eta = mean_i w_i`` for
    :data:`REPO_EM_STEPS` steps, kept in [0.5, 1) (a reliability below 0.5 would relabel
    the whole batch). ``1 - eta`` is the estimated share of wrong labels."""
    m = margin.detach()
    current = torch.full(m.shape[:-1], float(eta), dtype=m.dtype, device=m.device)
    for _ in range(REPO_EM_STEPS):
        current = repo_posterior(m, current).mean(dim=-1).clamp(0.5, 1 - 1e-6)
    return current


def repo_objective(margin: Tensor, eta: float) -> Tensor:
    """RE-PO for one annotator (Cao et al., ICLR 2026), over the last dimension: each pair's
    Bradley-Terry loss weighed by the detached posterior that its label is correct, at the
    batch's EM estimate of the reliability::

        L = mean_i w_i bt(m_i),   w_i = repo_posterior(m_i, repo_reliability(m, eta))

    Written from the paper's abstract and project page (E-step: each label's posterior of
    being correct; M-step: the policy and the reliability with those weights); no reference
    code was available to check it against (docs/losses.md)."""
    weight = repo_posterior(margin.detach(), repo_reliability(margin, eta)).detach()
    return (weight * bt_loss(margin)).mean(dim=-1)


def drdpo_objective(margin: Tensor, beta_prime: float) -> Tensor:
    """Dr. DPO's batch objective (Wu et al., ICLR 2025, eq. 11)::

        L = -beta' log mean_i exp(-bt(m_i) / beta')

    over the last dimension (the batch). The gradient weighs pair ``i`` by
    ``softmax(-bt(m) / beta')_i``: pairs with a large loss (likely flipped) count less;
    ``beta' -> inf`` gives the mean Bradley-Terry loss. Computed with ``logsumexp``, which
    subtracts the largest exponent and cannot overflow. ``beta_prime`` is the paper's beta'
    (not DPO's beta).
    """
    n = margin.shape[-1]
    scaled = -bt_loss(margin) / beta_prime
    return -beta_prime * (torch.logsumexp(scaled, dim=-1) - math.log(n))


def holder_objective(margin: Tensor, power: float) -> Tensor:
    """The gamma-power (Hölder-class) cross-entropy of the Bradley-Terry model on a batch,
    the redescending objective of Hölder-DPO (Fujisawa, Adachi and Osborne, NeurIPS 2025),
    built on the Hölder/gamma divergences of Fujisawa and Eguchi (2008) and Kanamori and
    Fujisawa (2014). With ``p_i = sigmoid(m_i)`` the model's probability of the given label::

        L = -(1/gamma) log mean_i p_i^gamma
            + 1/(1+gamma) log mean_i (p_i^(1+gamma) + (1-p_i)^(1+gamma))

    over the last dimension. The gradient weighs pair ``i`` by ``p_i^gamma``: a pair the
    model contradicts (``p_i -> 0``) loses its influence entirely (redescending), unlike the
    bounded-but-nonzero weights of R^3M or Dr. DPO; ``gamma -> 0`` gives the Bradley-Terry
    loss. Every power is taken as ``exp`` of a log-sigmoid (``-softplus``), so no
    ``0 ** gamma`` or ``log 0`` occurs; the means are ``logsumexp``. ``power`` is the paper's
    gamma (not a discount).
    """
    n = math.log(margin.shape[-1])
    log_p = -bt_loss(margin)  # log sigmoid(m)
    log_q = -bt_loss(-margin)  # log sigmoid(-m)
    fit = (torch.logsumexp(power * log_p, dim=-1) - n) / power
    both = torch.logaddexp((1 + power) * log_p, (1 + power) * log_q)
    norm = (torch.logsumexp(both, dim=-1) - n) / (1 + power)
    return norm - fit


def holder_clean_share(margin: Tensor, power: float) -> Tensor:
    """Hölder-DPO's estimate of the share of clean labels, ``mean p^gamma / mean (p^(1+gamma)
    + (1-p)^(1+gamma))`` over the last dimension: under contamination ``(1 - eps) p + eps h``
    with ``h`` where ``p`` is small the numerator is ``(1 - eps)`` times the denominator.
    Clipped to [0, 1]."""
    log_p, log_q = -bt_loss(margin), -bt_loss(-margin)
    both = torch.logaddexp((1 + power) * log_p, (1 + power) * log_q)
    ratio = torch.exp(torch.logsumexp(power * log_p, dim=-1) - torch.logsumexp(both, dim=-1))
    return ratio.clamp(0.0, 1.0)


def _top_share(values: Tensor, share: Tensor | float) -> Tensor:
    """Mask of the ``round(share * n)`` largest values along the last dimension (stable:
    ties go to the earlier position)."""
    n = values.shape[-1]
    shares = torch.as_tensor(share, dtype=values.dtype, device=values.device)
    count = torch.round(shares * n).long().clamp(0, n)
    order = torch.sort(values.detach(), dim=-1, descending=True, stable=True).indices
    ranks = torch.empty_like(order)
    ranks.scatter_(-1, order, torch.arange(n, device=values.device).expand_as(order))
    return ranks < count.unsqueeze(-1) if count.ndim else ranks < count


def small_loss_objective(margin: Tensor, drop: float) -> Tensor:
    """Small-loss selection (co-teaching, Han et al. 2018; RIME's filtering, Cheng et al.
    2024): the mean Bradley-Terry loss over the batch after dropping its ``drop`` share of
    largest losses (the pairs most likely flipped), over the last dimension."""
    loss = bt_loss(margin)
    kept = ~_top_share(loss, drop)
    return (loss * kept).sum(dim=-1) / kept.sum(dim=-1).clamp_min(1)


def r3m_relative_objective(margin: Tensor, threshold: Tensor) -> Tensor:
    """R^3M at a per-batch threshold ``c`` (``threshold``, shape ``margin.shape[:-1]``,
    detached), rescaled so that its gradient has CE's total mass, over the last dimension::

        lam_b = sigmoid(-c),  delta_i = max(c - m_i, 0),
        l = s_b * mean_i (bt(m_i + delta_i) + lam_b delta_i),
        s_b = sum_i sigmoid(-m_i) / sum_i min(sigmoid(-m_i), lam_b)   (detached)

    R^3M's per-pair weights are CE's ``sigmoid(-m)`` capped at ``lam_b``; ``s_b`` gives
    them CE's sum, so the method only moves weight from the capped pairs to the others and
    never changes how strongly the data weigh against an L2 weight decay (unscaled, a small
    lambda also multiplies the effective weight decay by up to ``1 / lambda``).
    """
    c = _bounded(threshold).unsqueeze(-1)
    detached = margin.detach()
    delta = (c - detached).clamp_min(0.0)
    lam = torch.sigmoid(-c)
    weight = torch.sigmoid(-detached)
    scale = weight.sum(dim=-1) / torch.minimum(weight, lam).sum(dim=-1).clamp_min(1e-30)
    return scale * (bt_loss(margin + delta) + lam * delta).mean(dim=-1)


def _bounded(threshold: Tensor) -> Tensor:
    """The threshold, detached and clamped to [-30, 30]: there the cap ``sigmoid(-c)`` is
    within 1e-13 of 0 or 1, and beyond it float32 cannot divide by the cap."""
    return threshold.detach().clamp(-30.0, 30.0)


def fixed_threshold(margin: Tensor, lam: float) -> Tensor:
    """R^3M's own threshold ``log(1/lam - 1)`` for every batch (shape ``margin.shape[:-1]``)."""
    return torch.full(margin.shape[:-1], r3m_threshold(lam), dtype=margin.dtype)


def spread_threshold(margin: Tensor, kappa: float) -> Tensor:
    """``kappa`` standard deviations of the margins (over the last dimension, detached): a
    threshold in units of the margins' own spread, the same at any reward scale."""
    m = margin.detach()
    return kappa * (m.std(dim=-1) if m.shape[-1] > 1 else m.abs().mean(dim=-1))


def quantile_threshold(margin: Tensor, q: float) -> Tensor:
    """The ``q`` quantile of the margins over the last dimension (detached): the threshold
    below which a share ``q`` of the batch is capped, the same at any reward scale."""
    return torch.quantile(margin.detach(), q, dim=-1)


Objective = Callable[[Tensor], Tensor]
"""A batch objective: margins ``(..., n)`` -> one value per batch ``(...)``."""


@dataclass(frozen=True)
class PairLoss:
    """A registry loss bound to its parameter.

    Calling it gives per pair ``(loss, score)``, no reduction: ``loss`` the pair's loss (for
    batch-level methods the Bradley-Terry loss their objective reweighs) and ``score`` how
    strongly the method treats the pair's label as corrupted (R^3M's delta; 0 for methods
    that do not flag). :meth:`objective` is what a trainer minimizes: the mean of ``loss``
    over the last dimension, or the method's own batch objective. :meth:`flagged` is the set
    the method itself marks as corrupted (``score > 0``, or the method's own rule).
    """

    name: str
    """Registry name."""
    param: float | None
    """The value of the loss's parameter (None for losses without one)."""
    per_pair: Callable[[Tensor], tuple[Tensor, Tensor]]
    """``margin -> (loss, score)``."""
    batch: Objective | None = None
    """The batch objective of a batch-level method; None: the mean of ``loss``."""
    flag_rule: Callable[[Tensor], Tensor] | None = None
    """``margin -> mask`` of flagged pairs when it is not ``score > 0``."""
    flags: bool = False
    """Whether the method marks pairs as corrupted (its score is a detector)."""
    corruption_estimate: Objective | None = None
    """``margin -> (...)``: the method's own estimate of the batch's share of wrong labels
    (RE-PO's ``1 - eta``); None for methods that make none."""

    def __call__(self, margin: Tensor) -> tuple[Tensor, Tensor]:
        """Per-pair ``(loss, score)`` of the margin's shape."""
        return self.per_pair(margin)

    def objective(self, margin: Tensor) -> Tensor:
        """The value a trainer minimizes, reduced over the last dimension."""
        if self.batch is not None:
            return self.batch(margin)
        return self.per_pair(margin)[0].mean(dim=-1)

    def flagged(self, margin: Tensor) -> Tensor:
        """Mask of the pairs this method treats as corrupted (all False if it does not)."""
        if self.flag_rule is not None:
            return self.flag_rule(margin)
        return self.per_pair(margin)[1] > 0


def _zeros(margin: Tensor) -> Tensor:
    return torch.zeros_like(margin).detach()


@dataclass(frozen=True)
class LossInfo:
    """One registry entry: how to build the loss and what its parameter means."""

    build: Callable[[float | None], PairLoss]
    """``value -> PairLoss`` (value already validated)."""
    param: str | None = None
    """The parameter's name (``lam``, ``eps``, ...), None for a loss without one."""
    default: float | None = None
    """The parameter's default."""
    bounds: tuple[float, float, bool, bool] = (0.0, math.inf, False, False)
    """``(low, high, low closed, high closed)`` of the parameter."""
    grid: tuple[float, ...] = ()
    """Values ``r3m bench`` tries."""
    summary: str = ""
    """One line for help texts and tables."""
    share_form: str | None = None
    """The registry loss that ``lam_share`` selects for this one, and that a config with
    neither ``lam`` nor ``lam_share`` gets (R^3M's scale-free form); None: not offered."""

    def check(self, name: str, value: float) -> float:
        """Validate a value of the parameter (raises :class:`InputError`)."""
        return _check_param(name, str(self.param), value, *self.bounds)


def _mean_loss(
    name: str, fn: Callable[[Tensor, float], Tensor]
) -> Callable[[float | None], PairLoss]:
    def build(value: float | None) -> PairLoss:
        assert value is not None
        return PairLoss(name, value, lambda m: (fn(m, value), _zeros(m)))

    return build


def _build_ce(value: float | None) -> PairLoss:
    return PairLoss("ce", None, lambda m: (bt_loss(m), _zeros(m)))


def _build_r3m(value: float | None) -> PairLoss:
    assert value is not None  # checked once, by make_loss (LossInfo.check); none per batch
    lam = float(value)
    threshold = _threshold_of(lam)
    return PairLoss("r3m", lam, lambda m: _r3m_loss_at(m, lam, threshold), flags=True)


def _build_drdpo(value: float | None) -> PairLoss:
    assert value is not None
    return PairLoss(
        "drdpo", value, lambda m: (bt_loss(m), _zeros(m)), lambda m: drdpo_objective(m, value)
    )


def _build_holder(value: float | None) -> PairLoss:
    assert value is not None

    def flag(margin: Tensor) -> Tensor:
        return _top_share(bt_loss(margin), 1 - holder_clean_share(margin, value))

    return PairLoss(
        "holder",
        value,
        lambda m: (bt_loss(m), torch.sigmoid(-m).detach()),
        lambda m: holder_objective(m, value),
        flag,
        flags=True,
    )


def _build_repo(value: float | None) -> PairLoss:
    assert value is not None

    def per_pair(margin: Tensor) -> tuple[Tensor, Tensor]:
        weight = repo_posterior(margin.detach(), repo_reliability(margin, value))
        return bt_loss(margin), (1 - weight).detach()

    return PairLoss(
        "repo", value, per_pair, lambda m: repo_objective(m, value),
        lambda m: per_pair(m)[1] > 0.5, flags=True,
        corruption_estimate=lambda m: 1 - repo_reliability(m, value),
    )  # fmt: skip


def _build_small_loss(value: float | None) -> PairLoss:
    assert value is not None

    def per_pair(margin: Tensor) -> tuple[Tensor, Tensor]:
        loss = bt_loss(margin)
        return loss, _top_share(loss, value).to(margin.dtype)

    return PairLoss(
        "smallloss", value, per_pair, lambda m: small_loss_objective(m, value), flags=True
    )


def _build_relative(
    name: str, rule: Callable[[Tensor, float], Tensor]
) -> Callable[[float | None], PairLoss]:
    def build(value: float | None) -> PairLoss:
        assert value is not None

        def per_pair(margin: Tensor) -> tuple[Tensor, Tensor]:
            c = _bounded(rule(margin, value)).unsqueeze(-1)
            delta = (c - margin.detach()).clamp_min(0.0)
            lam = torch.sigmoid(-c)
            return bt_loss(margin + delta) + lam * delta, delta

        return PairLoss(
            name, value, per_pair, lambda m: r3m_relative_objective(m, rule(m, value)), flags=True
        )

    return build


_OPEN_UNIT = (0.0, 1.0, False, False)
_REGISTRY: dict[str, LossInfo] = {
    "ce": LossInfo(_build_ce, summary="Bradley-Terry cross-entropy (DPO's sigmoid loss)"),
    "r3m": LossInfo(_build_r3m, "lam", 0.5, _OPEN_UNIT, (0.1, 0.3, 0.5, 0.7, 0.9),
                    "R^3M: l1-perturbed Bradley-Terry, delta by soft thresholding", "r3mq"),
    "cdpo": LossInfo(_mean_loss("cdpo", _cdpo_at), "eps", 0.1, (0.0, 0.5, True, False),
                     (0.1, 0.2, 0.3), "conservative DPO: label smoothing at eps"),
    "rdpo": LossInfo(_mean_loss("rdpo", rdpo_loss), "eps", 0.1, (0.0, 0.5, True, False),
                     (0.1, 0.2, 0.3), "robust DPO: unbiased loss told the flip rate eps"),
    "ipo": LossInfo(_mean_loss("ipo", ipo_loss), "target", 0.5, (0.0, math.inf, False, False),
                    (0.5, 1.0, 2.0), "IPO: squared loss pulling the margin to target"),
    "hinge": LossInfo(_mean_loss("hinge", hinge_loss), "target", 1.0,
                      (0.0, math.inf, False, False), (0.5, 1.0, 2.0),
                      "SLiC: hinge at target"),
    "ropo": LossInfo(_mean_loss("ropo", ropo_loss), "alpha", 1.0, (0.0, math.inf, False, False),
                     (1.0, 4.0, 16.0), "ROPO: BT plus the symmetric sigmoid loss, weight alpha"),
    "sympo": LossInfo(lambda _: PairLoss("sympo", None, lambda m: (sympo_loss(m), _zeros(m))),
                      summary="SymPO: symmetric sigmoid loss sigmoid(-m)"),
    "sympo_ramp": LossInfo(
        lambda _: PairLoss("sympo_ramp", None, lambda m: (sympo_ramp_loss(m), _zeros(m))),
        summary="SymPO: symmetric ramp loss clamp((1 - m) / 2, 0, 1)"),
    "repo": LossInfo(_build_repo, "eta", 0.9, (0.5, 1.0, True, False), (0.7, 0.8, 0.9),
                     "RE-PO: BT weighed by each label's posterior, reliability by EM"),
    "drdpo": LossInfo(_build_drdpo, "beta_prime", 1.0, (0.0, math.inf, False, False),
                      (0.5, 1.0, 2.0), "Dr. DPO: -beta' log-mean-exp of -loss/beta' per batch"),
    "holder": LossInfo(_build_holder, "power", 1.0, (0.0, math.inf, False, False),
                       (0.5, 1.0, 2.0), "Hölder-DPO: redescending gamma-power likelihood"),
    "smallloss": LossInfo(_build_small_loss, "drop", 0.2, (0.0, 0.5, False, True),
                          (0.1, 0.2, 0.3), "small-loss selection: drop the largest-loss share"),
    "r3mm": LossInfo(_build_relative("r3mm", fixed_threshold), "lam", 0.5, _OPEN_UNIT,
                     (0.1, 0.3, 0.5, 0.7, 0.9), "R^3M at lam, rescaled to CE's gradient mass"),
    "r3mz": LossInfo(_build_relative("r3mz", spread_threshold), "kappa", 0.5,
                     (-math.inf, math.inf, False, False), (-1.0, 0.0, 1.0, 2.0),
                     "R^3M, threshold kappa margin spreads, CE's gradient mass"),
    "r3mq": LossInfo(_build_relative("r3mq", quantile_threshold), "lam_share", 0.5,
                     (0.0, 1.0, False, False), (0.2, 0.4, 0.6, 0.8, 0.9),
                     "R^3M, threshold at the lam_share quantile of margins, CE's gradient mass"),
}  # fmt: skip


def register_loss(name: str, info: LossInfo) -> None:
    """Add a loss to the registry.

    Raises:
        ValueError: if the name is taken.
    """
    if name in _REGISTRY:
        raise ValueError(f"loss {name!r} is already registered")
    _REGISTRY[name] = info


def available_losses() -> list[str]:
    """Names accepted by :func:`make_loss`, sorted."""
    return sorted(_REGISTRY)


def loss_info(name: str) -> LossInfo:
    """The registry entry of ``name``.

    Raises:
        InputError: for an unknown name (the message lists the valid ones).
    """
    try:
        return _REGISTRY[name]
    except KeyError:
        valid = ", ".join(available_losses())
        raise InputError(f"unknown loss {name!r}; valid: {valid}") from None


def make_loss(name: str, **params: Any) -> PairLoss:
    """Build a registered loss.

    Args:
        name: a registry name (``"ce"``, ``"r3m"``, ``"holder"``, ...).
        **params: at most the loss's one parameter by its name (``lam`` for ``"r3m"``,
            ``eps`` for ``"cdpo"``, ...); left out, the registry default.

    Returns:
        The :class:`PairLoss`.

    Raises:
        InputError: for an unknown name, an unknown parameter or a value out of range.
    """
    info = loss_info(name)
    unknown = sorted(set(params) - ({info.param} if info.param else set()))
    if unknown:
        allowed = info.param or "no parameter"
        raise InputError(f"bad parameters {params} for loss {name!r}: takes {allowed}")
    if info.param is None:
        return info.build(None)
    value = params.get(info.param, info.default)
    return info.build(info.check(name, math.nan if value is None else value))


def configured_loss(
    name: str, lam: float | None, param: float | None, lam_share: float | None = None
) -> PairLoss:
    """The loss a config names with its ``lam``, ``lam_share`` and ``loss_param`` fields.

    A loss whose parameter is ``lam`` takes ``lam``. R^3M (a loss with a ``share_form``)
    given ``lam_share`` instead, or neither, is its scale-free form: the threshold is the
    ``lam_share`` quantile of each batch's margins (:data:`LAM_SHARE_DEFAULT` when unset),
    at CE's gradient mass (``r3mq``). Any other loss takes ``param`` (None: its default) and
    ignores ``lam`` and ``lam_share``, so one grid can list them beside CE.

    Raises:
        InputError: for an unknown name, ``lam`` and ``lam_share`` both given, a ``param``
            given to a loss that takes ``lam`` or no parameter, or a value out of range.
    """
    info = loss_info(name)
    if info.param == "lam":
        if param is not None:
            raise InputError(f"loss {name!r} takes lam, not loss_param (got {param!r})")
        check_lam_choice(lam, lam_share)
        if lam is None and info.share_form is not None:
            share = LAM_SHARE_DEFAULT if lam_share is None else check_lam_share(lam_share)
            return make_loss(info.share_form, **{str(loss_info(info.share_form).param): share})
        if lam_share is not None:
            raise InputError(f"loss {name!r} takes lam, not lam_share (got {lam_share!r})")
        return make_loss(name) if lam is None else make_loss(name, lam=lam)
    if param is None:
        return make_loss(name)
    if info.param is None:
        raise InputError(f"loss {name!r} takes no parameter, got loss_param={param!r}")
    return make_loss(name, **{info.param: param})
