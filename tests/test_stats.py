"""r3m.stats against hand-computed values and brute force; the edge cases defined once."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from r3m.stats import (
    bootstrap,
    bootstrap_ci,
    corruption_split,
    finite,
    paired,
    pearson,
    summarize,
)


def test_summary_hand_computed() -> None:
    s = summarize([1.0, 2.0, 3.0, 4.0])
    assert (s.n, s.mean) == (4, 2.5)
    assert s.sd == pytest.approx(math.sqrt(1.25))
    assert s.se == pytest.approx(math.sqrt(5 / 3) / 2)
    t = 3.182446305284263  # Student t, 0.975 quantile, 3 degrees of freedom
    assert (s.low, s.high) == pytest.approx((2.5 - t * s.se, 2.5 + t * s.se))


def test_edge_cases_defined_once() -> None:
    empty = summarize([])
    assert empty.n == 0 and all(math.isnan(v) for v in (empty.mean, empty.sd, empty.se))
    one = summarize([None, 3.0, float("nan"), float("inf")])
    assert (one.n, one.mean, one.sd) == (1, 3.0, 0.0)
    assert math.isnan(one.se) and math.isnan(one.low)
    assert finite([1, None, float("-inf"), 2]).tolist() == [1.0, 2.0]


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(-1e6, 1e6), min_size=2, max_size=30))
def test_summary_matches_numpy(values: list[float]) -> None:
    s = summarize(values)
    array = np.asarray(values)
    assert s.mean == pytest.approx(array.mean(), rel=1e-9, abs=1e-6)
    assert s.sd == pytest.approx(array.std(), rel=1e-6, abs=1e-6)
    assert s.se == pytest.approx(array.std(ddof=1) / math.sqrt(len(values)), rel=1e-6, abs=1e-6)
    assert s.low <= s.mean <= s.high


def test_paired_difference_and_order() -> None:
    result = paired([3.0, 5.0, None, 7.0], [1.0, 6.0, 2.0, 4.0])
    assert (result.n, result.ahead) == (3, 2)
    assert result.difference.mean == pytest.approx((2 - 1 + 3) / 3)
    assert not result.excludes_zero
    assert paired([2.0, 2.1, 1.9, 2.05], [0.0, 0.1, 0.0, 0.02]).excludes_zero
    with pytest.raises(ValueError, match="differ in length"):
        paired([1.0], [1.0, 2.0])


def test_bootstrap_is_seeded_and_covers_the_mean() -> None:
    values = np.arange(10.0)
    a, b = bootstrap(values, seed=3, resamples=500), bootstrap(values, seed=3, resamples=500)
    assert np.array_equal(a, b)
    low, high = bootstrap_ci(values, resamples=2000)
    assert low < 4.5 < high
    assert all(math.isnan(v) for v in bootstrap_ci([1.0]))
    # 2-d: rows (seeds) resampled together
    pairs = np.stack([values, 2 * values], axis=1)
    ratios = bootstrap(pairs, lambda x: float(x[:, 1].sum() / x[:, 0].sum()), resamples=50)
    assert np.allclose(ratios[np.isfinite(ratios)], 2.0)


def test_corruption_split_brute_force() -> None:
    delta = np.array([0.0, 0.3, np.nan, 1.2, 0.0, 5e-10])
    corrupted = np.array([False, True, True, False, True, True])
    split = corruption_split(delta, corrupted)
    # known pairs: 0, 1, 3, 4, 5; flagged (> 0): 1, 3, 5
    assert split.among_flagged == pytest.approx(2 / 3)
    assert split.among_unflagged == pytest.approx(1 / 2)
    assert split.recall == pytest.approx(2 / 3)
    assert split.flagged == pytest.approx(3 / 5)
    solver = corruption_split(delta, corrupted, threshold=1e-9)
    assert solver.among_flagged == pytest.approx(1 / 2)
    none = corruption_split([0.0, 0.0], [False, False])
    assert math.isnan(none.among_flagged) and math.isnan(none.recall)
    assert split.as_row() == {
        "corrupted_among_delta_pos": split.among_flagged,
        "corrupted_among_delta_zero": split.among_unflagged,
    }


def test_paired_markdown_cell() -> None:
    from r3m.stats import paired

    # differences 1.0, 1.1, 0.9: mean 1, SE 0.1 / sqrt(3), t(0.975, 2) = 4.303 -> +-0.248
    assert paired([1.0, 1.1, 0.9], [0.0, 0.0, 0.0]).markdown() == "**+1.000** [+0.752, +1.248]"
    assert paired([1.0, 2.0, 3.0], [0.0, 0.0, 0.0]).markdown() == "+2.000 [-0.484, +4.484]"
    assert paired([1.5], [0.25]).markdown() == "+1.250 (1 pair, no interval)"
    assert paired([1.0, float("nan")], [float("nan"), 0.0]).markdown() == "-"


def test_pearson_matches_numpy_and_is_nan_for_constants() -> None:
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(3, 40)), rng.normal(size=40)
    expected = [np.corrcoef(row, b)[0, 1] for row in a]
    np.testing.assert_allclose(pearson(a, b), expected, rtol=1e-12)
    np.testing.assert_allclose(pearson(2 * b + 1, b), [1.0], rtol=1e-12)
    # a constant float32 row has a nonzero float32 std (np.std gives 2.2e-8 here), which let
    # it into np.corrcoef's 0/0 before; now it is NaN and nothing warns
    constant = np.full(3000, 0.1, np.float32)
    assert np.std(constant) > 0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert np.isnan(pearson(constant, rng.normal(size=3000))[0])
        assert np.isnan(pearson(b, np.zeros(40))[0])
        assert np.isnan(pearson([1.0], [2.0])[0])
