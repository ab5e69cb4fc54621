"""Choosing R^3M's lambda without a grid (``--lam auto``).

R^3M's ``lam`` only acts through the threshold ``c = log(1/lam - 1)`` on the margin: pairs
below ``c`` get ``delta > 0`` and a capped gradient (docs/losses.md). A fixed ``lam`` therefore
means different things at different margin scales: on the small margins of a weak text
reward head, ``lam >= 0.7`` flags nothing and ``lam = 0.1`` flags most pairs. The rule here
estimates the corruption rate ``eps`` from held-out margins and puts the threshold at their
``eps``-quantile, so about an ``eps`` share of pairs is treated as corrupted, at any scale.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

__all__ = ["auto_lam", "lam_for_share"]


def lam_for_share(margin: NDArray[np.floating], share: float) -> float:
    """The lambda whose threshold ``c = log(1/lam - 1)`` is the ``share``-quantile of
    ``margin`` (clipped to [1e-9, 1 - 1e-9], thresholds within +-20.7)."""
    m = np.asarray(margin, dtype=np.float64)
    c = float(np.quantile(m, min(max(share, 1e-3), 0.5))) if m.size else 0.0
    lam = 1.0 / (1.0 + math.exp(min(max(c, -700.0), 700.0)))
    return float(np.clip(lam, 1e-9, 1 - 1e-9))


def auto_lam(margin: NDArray[np.floating]) -> tuple[float, float]:
    """lambda from held-out margins, without a grid: match the corruption rate.

    Fits a corruption rate ``eps`` and a margin scale ``a`` by maximum likelihood to the
    observed labels under ``P(label | m) = (1 - eps) * sigmoid(a * m) + eps * sigmoid(-a * m)``
    (every label prefers its first side, so the likelihood is of the margins alone; ``a``
    calibrates a head whose margins are over- or under-confident), then places R^3M's
    threshold ``c = log(1/lam - 1)`` at the ``eps``-quantile of the margins, so that about an
    ``eps`` share of pairs gets ``delta > 0``: ``lam = sigmoid(-c)``. Scale-free: it adapts
    to margins of any size, where a fixed lam >= 0.7 flags nothing on small margins and
    lam = 0.1 flags most pairs.

    Returns:
        ``(lam, eps)``; lam is clipped to [1e-9, 1 - 1e-9] (thresholds within +-20.7).
    """
    from scipy.optimize import minimize  # lazy: scipy
    from scipy.special import expit, log_expit  # lazy: scipy

    m = np.asarray(margin, dtype=np.float64)

    def negative_log_likelihood(params: NDArray[np.float64]) -> float:
        scale = math.exp(min(max(float(params[0]), -30.0), 30.0))  # separable data: a -> inf
        eps = 0.5 * float(expit(params[1]))
        log_clean = log_expit(scale * m) + math.log1p(-eps)
        log_flip = log_expit(-scale * m) + math.log(max(eps, 1e-300))
        return float(-np.logaddexp(log_clean, log_flip).sum())

    starts = [np.array([math.log(a), e]) for a in (0.5, 2.0, 8.0) for e in (-3.0, 0.0)]
    best = min(
        (minimize(negative_log_likelihood, x0, method="Nelder-Mead") for x0 in starts),
        key=lambda r: r.fun,
    )
    eps = 0.5 * float(expit(best.x[1]))
    return lam_for_share(m, eps), eps
