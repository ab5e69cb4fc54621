"""Statistics every report uses: one home for the mean, its spread and uncertainty, paired
differences, the seed bootstrap, and the split of corrupted labels by delta.

Conventions, defined once here and tested in ``tests/test_stats.py``:

- every summary drops missing (None) and non-finite values first;
- no value: mean and every spread are NaN;
- one value: the mean is that value; the standard deviation is 0 and the standard error and
  interval are NaN (one seed says nothing about seed noise);
- ``sd`` is the spread of the values (ddof 0, as the tables' "mean ± std over seeds"),
  ``se`` the standard error of the mean (ddof 1), ``ci95`` the Student-t 95% interval.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from r3m.seeding import generator

__all__ = [
    "CorruptionSplit",
    "Paired",
    "Summary",
    "auroc",
    "bootstrap",
    "bootstrap_ci",
    "corruption_split",
    "finite",
    "paired",
    "pearson",
    "stratified_bootstrap",
    "summarize",
]


def _floats(values: Iterable[float | None] | ArrayLike) -> NDArray[np.float64]:
    items = [np.nan if v is None else v for v in np.asarray(values, dtype=object).ravel()]
    return np.asarray(items, dtype=np.float64)


def finite(values: Iterable[float | None] | ArrayLike) -> NDArray[np.float64]:
    """The finite values, as float64 (None, NaN and +-inf dropped)."""
    array = _floats(values)
    return array[np.isfinite(array)]


@dataclass(frozen=True)
class Summary:
    """Mean and spread of a sample (see the module's conventions)."""

    n: int
    """Finite values used."""
    mean: float
    """Their mean (NaN when none)."""
    sd: float
    """Standard deviation, ddof 0 (0 for one value)."""
    se: float
    """Standard error of the mean, ddof 1 (NaN for fewer than two values)."""
    low: float
    """Lower end of the Student-t 95% interval of the mean."""
    high: float
    """Upper end of the Student-t 95% interval of the mean."""


def summarize(values: Iterable[float | None] | ArrayLike) -> Summary:
    """:class:`Summary` of the finite ``values``."""
    from scipy.stats import t as student_t  # lazy: scipy

    array = finite(values)
    n = int(array.size)
    if n == 0:
        nan = float("nan")
        return Summary(0, nan, nan, nan, nan, nan)
    # the statistics module's exactly rounded sums: the result does not depend on the order
    # or the chunking of the values, as numpy's pairwise sums do
    items: list[float] = array.tolist()
    mean = statistics.fmean(items)
    sd = statistics.pstdev(items)
    if n == 1:
        return Summary(1, mean, 0.0, float("nan"), float("nan"), float("nan"))
    se = statistics.stdev(items) / math.sqrt(n)
    half = float(student_t.ppf(0.975, n - 1)) * se
    return Summary(n, mean, sd, se, mean - half, mean + half)


@dataclass(frozen=True)
class Paired:
    """A paired comparison: ``a - b`` seed by seed."""

    difference: Summary
    """Summary of the per-pair differences."""
    ahead: int
    """Pairs where ``a > b``."""
    n: int
    """Pairs with both values finite."""

    @property
    def excludes_zero(self) -> bool:
        """Whether the 95% interval of the mean difference excludes 0."""
        return bool(self.difference.low > 0 or self.difference.high < 0)

    def markdown(self) -> str:
        """``+0.012 [-0.003, +0.027]``: the mean difference and its 95% interval, the mean in
        bold where the interval excludes 0 (the reports' table cell); ``+0.012 (1 pair, no
        interval)`` for one pair, ``-`` for none."""
        d = self.difference
        if self.n == 0:
            return "-"
        if self.n == 1:
            return f"{d.mean:+.3f} (1 pair, no interval)"
        mark = "**" if self.excludes_zero else ""
        return f"{mark}{d.mean:+.3f}{mark} [{d.low:+.3f}, {d.high:+.3f}]"


def paired(a: ArrayLike, b: ArrayLike) -> Paired:
    """Compare ``a`` and ``b`` pair by pair (same seeds, same data); pairs where either is
    missing or non-finite are dropped.

    Raises:
        ValueError: when ``a`` and ``b`` differ in length (a caller's bug, not bad input).
    """
    left, right = _floats(a), _floats(b)
    if left.shape != right.shape:
        raise ValueError(f"paired samples differ in length: {left.size} vs {right.size}")
    keep = np.isfinite(left) & np.isfinite(right)
    difference = left[keep] - right[keep]
    return Paired(summarize(difference), int((difference > 0).sum()), int(keep.sum()))


def _mean(sample: NDArray[np.float64]) -> float:
    return float(np.mean(sample))


def bootstrap(
    values: ArrayLike,
    statistic: Callable[[NDArray[np.float64]], float] = _mean,
    resamples: int = 20_000,
    seed: int = 0,
) -> NDArray[np.float64]:
    """``statistic`` on ``resamples`` resamples (with replacement) of the rows of ``values``:
    rows are seeds, so a 2-d array keeps each seed's columns together."""
    array = np.asarray(values, dtype=np.float64)
    rng = generator(seed)
    picks = rng.integers(0, array.shape[0], size=(resamples, array.shape[0]))
    return np.array([statistic(array[p]) for p in picks], dtype=np.float64)


def bootstrap_ci(
    values: ArrayLike,
    statistic: Callable[[NDArray[np.float64]], float] = _mean,
    resamples: int = 20_000,
    seed: int = 0,
) -> tuple[float, float]:
    """Percentile 95% interval of :func:`bootstrap`'s estimates (NaN for fewer than two
    rows)."""
    if np.asarray(values).shape[0] < 2:
        return float("nan"), float("nan")
    estimates = bootstrap(values, statistic, resamples, seed)
    estimates = estimates[np.isfinite(estimates)]
    if not estimates.size:
        return float("nan"), float("nan")
    low, high = np.quantile(estimates, [0.025, 0.975])
    return float(low), float(high)


def stratified_bootstrap(
    groups: Sequence[ArrayLike],
    statistic: Callable[[list[NDArray[np.float64]]], float],
    resamples: int = 20_000,
    seed: int = 0,
) -> NDArray[np.float64]:
    """``statistic`` on ``resamples`` resamples of several groups at once, each group's rows
    (its seeds) resampled with replacement within the group: a cell's seed brings all its
    columns (its runs), and cells never trade seeds."""
    arrays = [np.asarray(g, dtype=np.float64) for g in groups]
    rng = generator(seed)
    out = np.empty(resamples, dtype=np.float64)
    for i in range(resamples):
        out[i] = statistic([a[rng.integers(0, a.shape[0], size=a.shape[0])] for a in arrays])
    return out


@dataclass(frozen=True)
class CorruptionSplit:
    """How the corrupted labels split between flagged (delta > threshold) and other pairs."""

    among_flagged: float
    """Share of corrupted labels among flagged pairs (precision; NaN when none flagged)."""
    among_unflagged: float
    """Share of corrupted labels among the other pairs (NaN when every pair is flagged)."""
    recall: float
    """Share of corrupted labels that are flagged (NaN when none is corrupted)."""
    flagged: float
    """Share of pairs flagged (the sparsity rate)."""

    def as_row(self) -> dict[str, float]:
        """The metric names the run rows use."""
        return {
            "corrupted_among_delta_pos": self.among_flagged,
            "corrupted_among_delta_zero": self.among_unflagged,
        }


def corruption_split(
    delta: ArrayLike, corrupted: ArrayLike, threshold: float = 0.0
) -> CorruptionSplit:
    """Split ``corrupted`` by ``delta > threshold``; pairs whose delta is NaN (not learned
    yet) are left out. ``threshold`` is 0 for closed-form deltas; a numerical solver's
    zeros need a small tolerance (the bandit's uses 1e-9)."""
    values = np.asarray(delta, dtype=np.float64).ravel()
    truth = np.asarray(corrupted, dtype=bool).ravel()
    known = ~np.isnan(values)
    values, truth = values[known], truth[known]
    flagged = values > threshold

    def share(mask: NDArray[np.bool_], of: NDArray[np.bool_]) -> float:
        return float(of[mask].mean()) if mask.any() else float("nan")

    return CorruptionSplit(
        among_flagged=share(flagged, truth),
        among_unflagged=share(~flagged, truth),
        recall=share(truth, flagged),
        flagged=float(flagged.mean()) if flagged.size else float("nan"),
    )


def auroc(score: ArrayLike, positive: ArrayLike) -> float:
    """Area under the ROC curve of ``score`` for ``positive`` (Mann-Whitney, ties halved)."""
    from scipy.stats import rankdata  # lazy: scipy

    score = np.asarray(score, dtype=np.float64).ravel()
    positive = np.asarray(positive, dtype=bool).ravel()
    n_pos, n_neg = int(positive.sum()), int((~positive).sum())
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    ranks = rankdata(score)
    return float((ranks[positive].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def pearson(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """Pearson correlation of each row of ``a`` (a 1-D ``a`` is one row) with ``b``; NaN for
    a constant row or a constant ``b``. Computed in float64 from centered sums: a constant
    float32 row has a nonzero float32 standard deviation, which would let it through a
    ``std == 0`` check into ``np.corrcoef``'s 0/0."""
    rows = np.atleast_2d(np.asarray(a, dtype=np.float64))
    other = np.asarray(b, dtype=np.float64)
    rows = rows - rows.mean(axis=1, keepdims=True)
    other = other - other.mean()
    denominator = np.sqrt((rows * rows).sum(axis=1) * (other * other).sum())
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(denominator > 0, (rows @ other) / denominator, np.nan)
