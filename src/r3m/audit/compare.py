"""Rankings of one audit side by side, on the same features, folds and injected flips.

For pairs with injected flips (``config.inject_flips > 0``) :func:`compare_rankings` scores
every ranking a reviewer could read from cross-fitted reward heads:

- ``r3m``: the audit itself (:func:`r3m.audit.core.audit_features`: R^3M's delta at the
  audit's lambda, ties by lowest margin);
- ``ce``: the held-out CE margin, lowest first;
- ``cleanlab-self-confidence`` / ``cleanlab-normalized-margin``: cleanlab's label-quality
  scores of the held-out CE probabilities, pairs oriented at random
  (:func:`r3m.audit.core.oriented_probabilities`), lowest quality first; with
  ``cleanlab-find-label-issues``: the pairs confident learning flags;
- ``loss:NAME``: held-out margins of heads trained with each robust loss of the registry at
  its default parameter, lowest first.

Each gets AUROC and precision@k at k = 5, 10 and 20% of the pairs; those that flag a set,
that set's size, precision and recall. The CE heads are fitted once and shared by ``ce``,
``r3m`` (for lambda) and the cleanlab rows, so the rows differ only in what they rank by.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from r3m.audit.config import AuditConfig
from r3m.audit.core import (
    audit_features,
    cleanlab_result,
    cross_fit,
    oriented_probabilities,
    with_injected_flips,
)
from r3m.errors import InputError
from r3m.losses import available_losses
from r3m.stats import auroc, corruption_split

__all__ = ["SHARES", "compare_rankings", "ranking_metrics", "robust_losses"]

SHARES = (0.05, 0.10, 0.20)
"""Shares of the pairs at which precision@k is read."""


def robust_losses() -> list[str]:
    """The registry's losses other than CE and the audit's own R^3M."""
    return [name for name in available_losses() if name not in ("ce", "r3m")]


def ranking_metrics(
    suspicion: NDArray[np.floating],
    truth: NDArray[np.bool_],
    flagged: NDArray[np.bool_] | None = None,
) -> dict[str, float]:
    """AUROC of ``suspicion`` (higher = more suspicious) for ``truth``, precision@k at each
    of :data:`SHARES` (ties broken by input order), and with ``flagged`` that set's size
    share, precision and recall."""
    score = np.asarray(suspicion, dtype=np.float64)
    truth = np.asarray(truth, dtype=bool)
    order = np.argsort(-score, kind="stable")
    row: dict[str, float] = {"auroc": auroc(score, truth)}
    for share in SHARES:
        k = max(1, round(share * score.size))
        row[f"precision@{share:.0%}"] = float(truth[order[:k]].mean())
    if flagged is not None:
        split = corruption_split(np.asarray(flagged, dtype=np.float64), truth)
        row["flagged_share"] = split.flagged
        row["flagged_precision"] = split.among_flagged
        row["flagged_recall"] = split.recall
    return row


def compare_rankings(
    chosen: NDArray[np.float32],
    rejected: NDArray[np.float32],
    config: AuditConfig,
    losses: Sequence[str] | None = None,
) -> list[dict[str, Any]]:
    """One row per ranking (see the module doc): ``{"ranking": name, **metrics}``.

    Raises:
        InputError: without injected flips (there is no truth to score against).
    """
    if config.inject_flips <= 0:
        raise InputError("comparing rankings needs injected flips (inject_flips > 0)")
    from cleanlab.rank import get_label_quality_scores  # lazy: cleanlab

    result = audit_features(chosen, rejected, config)
    truth = result.injected
    cleanlab = cleanlab_result(
        result.ce_margin, result.lam, result.corruption_estimate, truth, result.fold, config
    )
    labels, probabilities = oriented_probabilities(result.ce_margin, config.seed)
    normalized = get_label_quality_scores(labels, probabilities, method="normalized_margin")
    rows = [
        {"ranking": "r3m", **ranking_metrics(result.suspicion, truth, result.flagged)},
        {"ranking": "ce", **ranking_metrics(-result.ce_margin, truth)},
        {"ranking": "cleanlab-self-confidence", **ranking_metrics(cleanlab.suspicion, truth)},
        {"ranking": "cleanlab-normalized-margin", **ranking_metrics(-normalized, truth)},
        {
            "ranking": "cleanlab-find-label-issues",
            **ranking_metrics(cleanlab.suspicion, truth, cleanlab.flagged),
        },
    ]
    first, second, _ = with_injected_flips(chosen, rejected, config)
    for name in robust_losses() if losses is None else losses:
        margin = cross_fit(first, second, config, name, 0.5)
        rows.append({"ranking": f"loss:{name}", **ranking_metrics(-margin, truth)})
    return rows
