"""Which labels look wrong: cross-fitted R^3M deltas of a preference data set.

Given features of both sides of every pair (the side the label prefers first), the audit

1. splits the pairs into ``folds`` folds; for each fold it fits a reward head on the other
   folds and computes the margins ``m_i = r(chosen_i) - r(rejected_i)`` of the held-out
   pairs, so no pair vouches for itself (``folds=1`` fits and scores all pairs in-sample);
2. picks ``lam``: given, or ``auto`` (:func:`auto_lam`) from the held-out CE margins;
3. refits the heads with the R^3M loss at that ``lam``, recomputes the held-out margins and
   sets ``delta_i = max(log(1/lam - 1) - m_i, 0)`` (paper eq. ``eq:soft-thresholding``);
4. ranks pairs by delta, ties by margin (so the whole ranking is by held-out margin, lowest
   first) and flags those with ``delta > 0``.

With ``inject_flips=eps`` a random ``eps`` share of pairs is swapped first and the ranking is
scored against that truth (precision@k and recall@k at k = number of flips, AUROC).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from numpy.typing import NDArray

from r3m.audit.config import AuditConfig
from r3m.data import PairStore
from r3m.errors import InputError
from r3m.lam import auto_lam
from r3m.losses import r3m_delta
from r3m.noise import label_ordered_pairs
from r3m.reward import RewardMLP, RewardTrainer, RewardTrainerConfig
from r3m.seeding import audit_member_seed, generator
from r3m.stats import auroc, corruption_split

__all__ = [
    "PairScores",
    "audit_features",
    "audit_margins",
    "auroc",
    "cleanlab_result",
    "cross_fit",
    "detection",
    "fold_ids",
    "injected_flips",
    "oriented_probabilities",
]

FloatArray = NDArray[np.float32]


@dataclass
class PairScores:
    """The audit's numbers: per-pair arrays (in input order) and the summary values."""

    margin: NDArray[np.float64]
    """Held-out R^3M margin r(chosen) - r(rejected) of every pair (after injection)."""
    delta: NDArray[np.float64]
    """Its delta; > 0 marks a suspect."""
    ce_margin: NDArray[np.float64]
    """Held-out CE margin (what ``lam=auto`` reads)."""
    lam: float
    """The lambda used."""
    corruption_estimate: float
    """Corruption rate fitted to the CE margins (see :func:`auto_lam`)."""
    rank: NDArray[np.int64]
    """0-based rank of each pair (0 = most suspicious)."""
    injected: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, bool))
    """Pairs swapped by ``inject_flips`` (empty without injection)."""
    fold: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    """Cross-fitting fold that scored each pair (empty when no head was fitted)."""
    flagged: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, bool))
    """The suspects the scorer flags (R^3M: delta > 0)."""
    suspicion: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    """What the ranking sorts by, higher first, and AUROC reads (R^3M: minus the margin;
    cleanlab: minus its label quality)."""
    label_quality: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    """cleanlab's label-quality score of each pair (empty unless that scorer ran)."""

    @property
    def sparsity(self) -> float:
        """Share of pairs flagged (R^3M: delta > 0, the paper's sparsity rate)."""
        return float(np.mean(self.flagged)) if self.flagged.size else float("nan")

    @property
    def accuracy(self) -> float:
        """Share of pairs whose held-out margin agrees with the label."""
        return float(np.mean(self.margin > 0)) if self.margin.size else float("nan")


def detection(result: PairScores) -> dict[str, float]:
    """Precision@k and recall@k (k = number of injected flips), AUROC of the ranking, and
    precision/recall of the flagged set, against the injected truth."""
    truth = result.injected
    k = int(truth.sum())
    top = result.rank < k
    split = corruption_split(result.flagged.astype(np.float64), truth)
    hits = int((top & truth).sum())
    return {
        "k": k,
        "precision_at_k": hits / k if k else float("nan"),
        "recall_at_k": hits / k if k else float("nan"),
        "auroc": auroc(result.suspicion, truth),
        "flagged_precision": split.among_flagged,
        "flagged_recall": split.recall,
        "random_precision": k / truth.size if truth.size else float("nan"),
    }


def _fit_margins(
    first: FloatArray,
    second: FloatArray,
    train: NDArray[np.int64],
    test: NDArray[np.int64],
    config: AuditConfig,
    loss: str,
    lam: float,
    seed: int,
) -> NDArray[np.float64]:
    hidden = (64, 64) if config.head == "mlp" else ()
    margins = np.zeros(len(test))
    for member in range(config.ensemble):
        member_seed = audit_member_seed(seed, member)
        torch.manual_seed(member_seed)
        rng = generator(member_seed)
        store = PairStore(first.shape[1:])
        store.add(first[train], second[train], np.ones(len(train)))
        model = RewardMLP(first.shape[-1], hidden=hidden)
        model.fit_input_scale(torch.from_numpy(np.concatenate([first[train], second[train]])))
        trainer_config = RewardTrainerConfig(
            loss=loss,
            lam=lam,
            epochs=config.epochs,
            batch_size=config.batch_size,
            lr=config.lr,
            weight_decay=config.weight_decay,
        )
        RewardTrainer(model, trainer_config).train(store, rng)
        with torch.no_grad():
            model.eval()
            chosen = model(torch.from_numpy(first[test])).double().numpy()
            rejected = model(torch.from_numpy(second[test])).double().numpy()
        margins += (chosen - rejected) / config.ensemble
    return margins


def cross_fit(
    first: FloatArray,
    second: FloatArray,
    config: AuditConfig,
    loss: str,
    lam: float,
) -> NDArray[np.float64]:
    """Held-out margins ``r(first) - r(second)`` of every pair: ``config.folds`` folds (seeded
    by ``config.seed``), each scored by heads trained on the other folds with ``loss``
    (``folds=1``: in-sample); ``loss`` is any name of :mod:`r3m.losses`."""
    n = len(first)
    margins = np.zeros(n)
    if config.folds == 1:
        everything = np.arange(n)
        return _fit_margins(first, second, everything, everything, config, loss, lam, 0)
    fold_of = fold_ids(n, config)
    for fold in range(config.folds):
        test, train = np.flatnonzero(fold_of == fold), np.flatnonzero(fold_of != fold)
        margins[test] = _fit_margins(first, second, train, test, config, loss, lam, fold)
    return margins


def fold_ids(n: int, config: AuditConfig) -> NDArray[np.int64]:
    """The cross-fitting fold of each of ``n`` pairs (seeded by ``config.seed``; all 0 with
    one fold)."""
    fold_of = np.zeros(n, np.int64)
    order = generator(config.seed).permutation(n)
    for fold, members in enumerate(np.array_split(order, config.folds)):
        fold_of[members] = fold
    return fold_of


def audit_features(chosen: FloatArray, rejected: FloatArray, config: AuditConfig) -> PairScores:
    """Audit pairs given features of both sides, ``(n, d)`` each (see the module doc).

    Raises:
        ValueError: for mismatched shapes or fewer pairs than folds.
    """
    chosen = np.asarray(chosen, dtype=np.float32)
    rejected = np.asarray(rejected, dtype=np.float32)
    if chosen.shape != rejected.shape or chosen.ndim != 2:
        raise ValueError(f"chosen {chosen.shape} and rejected {rejected.shape} must be (n, d)")
    n = len(chosen)
    if n < max(2, config.folds):
        raise InputError(f"need at least {max(2, config.folds)} pairs, got {n}")
    chosen, rejected, injected = with_injected_flips(chosen, rejected, config)
    ce_margin = cross_fit(chosen, rejected, config, "ce", 0.5)
    estimate = auto_lam(ce_margin)
    lam = config.pick_lam(ce_margin, estimate[0])
    fold = fold_ids(n, config)
    if config.scorer == "cleanlab":
        return cleanlab_result(ce_margin, lam, estimate[1], injected, fold, config)
    margin = cross_fit(chosen, rejected, config, "r3m", lam)
    return _result(margin, ce_margin, lam, estimate[1], injected, config, fold)


def oriented_probabilities(
    margin: NDArray[np.floating], seed: int
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Pairs as a two-class problem for confident learning: each pair's sides put in a
    seeded random order, its label the position of the labelled winner, and the class
    probabilities the held-out Bradley-Terry ``sigmoid(margin)`` in that order (so both
    classes occur and a per-class threshold means something)."""
    value = np.asarray(margin, dtype=np.float64)
    labels = generator(seed, 2).integers(0, 2, value.size).astype(np.int64)
    p_label = 0.5 * (1.0 + np.tanh(0.5 * value))  # sigmoid without exp overflow
    probabilities = np.stack([1.0 - p_label, p_label], axis=1)  # label 1: winner second
    probabilities[labels == 0] = probabilities[labels == 0, ::-1]
    return labels, probabilities


def cleanlab_result(
    ce_margin: NDArray[np.float64],
    lam: float,
    eps: float,
    injected: NDArray[np.bool_],
    fold: NDArray[np.int64],
    config: AuditConfig,
) -> PairScores:
    """The audit's result with confident learning as the scorer: held-out CE probabilities
    (:func:`oriented_probabilities`) ranked by cleanlab's self-confidence (lowest first) and
    flagged by its ``find_label_issues``; margin and delta are the CE ones."""
    from cleanlab.filter import find_label_issues  # lazy: cleanlab
    from cleanlab.rank import get_label_quality_scores  # lazy: cleanlab

    labels, probabilities = oriented_probabilities(ce_margin, config.seed)
    quality = get_label_quality_scores(labels, probabilities, method="self_confidence")
    issues = find_label_issues(labels, probabilities)
    result = _result(ce_margin, ce_margin, lam, eps, injected, config, fold, -quality)
    result.flagged = np.asarray(issues, dtype=bool)
    result.label_quality = np.asarray(quality, dtype=np.float64)
    return result


def injected_flips(n: int, config: AuditConfig) -> NDArray[np.bool_]:
    """Which of ``n`` pairs ``inject_flips`` swaps (all False without injection)."""
    if config.inject_flips == 0:
        return np.zeros(n, bool)
    rng = generator(config.seed, 1)
    labels = label_ordered_pairs(f"flip_exact:{config.inject_flips!r}", n, rng)
    return np.asarray(labels.corrupted, dtype=bool)


def with_injected_flips(
    chosen: FloatArray, rejected: FloatArray, config: AuditConfig
) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """``(chosen, rejected)`` features, ``(n, d)`` each, with the pairs ``inject_flips`` picks
    swapped, and which those are (:func:`injected_flips`)."""
    injected = injected_flips(len(chosen), config)
    if config.inject_flips > 0:
        chosen, rejected = (
            np.where(injected[:, None], rejected, chosen),
            np.where(injected[:, None], chosen, rejected),
        )
    return chosen, rejected, injected


def audit_margins(margin: NDArray[np.floating], config: AuditConfig) -> PairScores:
    """Audit pairs scored by an external reward (a reward model, or a DPO policy against its
    reference): ``margin[i] = r(chosen_i) - r(rejected_i)`` of the file's labels. No head is
    trained, so no cross-fitting applies; that the scorer never trained on these pairs is the
    caller's claim. Injected flips negate their pairs' margins.
    """
    scores: NDArray[np.float64] = np.asarray(margin, dtype=np.float64)
    if scores.ndim != 1 or scores.size < 2:
        raise ValueError(f"need a (n,) margin array with n >= 2, got shape {scores.shape}")
    injected = injected_flips(scores.size, config)
    scores = np.where(injected, -scores, scores)
    lam, eps = auto_lam(scores)
    lam = config.pick_lam(scores, lam)
    if config.scorer == "cleanlab":
        return cleanlab_result(scores, lam, eps, injected, np.zeros(0, np.int64), config)
    return _result(scores, scores, lam, eps, injected, config)


def _result(
    margin: NDArray[np.float64],
    ce_margin: NDArray[np.float64],
    lam: float,
    eps: float,
    injected: NDArray[np.bool_],
    config: AuditConfig,
    fold: NDArray[np.int64] | None = None,
    suspicion: NDArray[np.float64] | None = None,
) -> PairScores:
    """The result ranked by ``suspicion`` (default: R^3M's delta, ties by lowest margin)."""
    n = margin.size
    delta = r3m_delta(torch.from_numpy(margin), lam).numpy()
    order = np.lexsort((margin, -(delta if suspicion is None else suspicion)))
    rank = np.empty(n, np.int64)
    rank[order] = np.arange(n)
    return PairScores(
        margin=margin,
        delta=delta,
        ce_margin=ce_margin,
        lam=lam,
        corruption_estimate=eps,
        rank=rank,
        injected=injected if config.inject_flips > 0 else np.zeros(0, bool),
        fold=fold if fold is not None else np.zeros(0, np.int64),
        flagged=delta > 0,
        suspicion=-margin if suspicion is None else suspicion,
    )
