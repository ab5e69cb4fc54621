"""Label-noise models: frequencies vs formulas, exact counts, composition, specs, seeds."""

from __future__ import annotations

import numpy as np
import pytest

from r3m.noise import (
    Compose,
    Equal,
    Irrational,
    Mistake,
    Myopic,
    NoiseSpecError,
    RandomFlip,
    Rational,
    Skip,
    Stochastic,
    parse_noise,
    rational_labels,
)


def _rewards(n: int, m: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, m)), rng.normal(size=(n, m))


def test_rational_labels_and_unpacking() -> None:
    r1 = np.array([[1.0], [0.0], [2.0]])
    r2 = np.array([[0.0], [1.0], [2.0]])
    labels, corrupted = Rational()(r1, r2, np.random.default_rng(0))
    np.testing.assert_array_equal(labels, [1.0, 0.0, 0.5])
    assert not corrupted.any()


@pytest.mark.parametrize("tau", [0.5, 1.0, 3.0])
def test_stochastic_frequency_matches_sigmoid(tau: float) -> None:
    # one pair repeated many times: the empirical P(first) must match sigmoid(gap / tau)
    n = 40_000
    gap = 1.2
    r1 = np.full((n, 2), gap / 2)
    r2 = np.zeros((n, 2))
    out = Stochastic(tau)(r1, r2, np.random.default_rng(1))
    expected = 1 / (1 + np.exp(-gap / tau))
    tolerance = 4 * np.sqrt(expected * (1 - expected) / n)
    assert abs(out.labels.mean() - expected) < tolerance
    # corrupted = disagrees with the rational label (first is truly better here)
    np.testing.assert_array_equal(out.corrupted, out.labels == 0.0)


def test_stochastic_extreme_gaps_do_not_overflow() -> None:
    r1 = np.array([[1e6], [-1e6]])
    r2 = np.zeros((2, 1))
    out = Stochastic(0.01)(r1, r2, np.random.default_rng(0))
    np.testing.assert_array_equal(out.labels, [1.0, 0.0])


def test_myopic_weights_and_labels() -> None:
    model = Myopic(0.5)
    np.testing.assert_allclose(model.weights(4), [0.125, 0.25, 0.5, 1.0])
    # segment 1 is better in total (3 > 2) but worse on the last, heavily weighted step
    r1 = np.array([[3.0, 0.0]])
    r2 = np.array([[0.0, 2.0]])
    labels, corrupted = model(r1, r2, np.random.default_rng(0))
    # myopic returns: 0.5 * 3 + 0 = 1.5 vs 0 + 2 = 2 -> segment 2 preferred
    assert labels[0] == 0.0 and corrupted[0]
    # gamma = 1 is the rational teacher
    a, b = _rewards(500, 8)
    np.testing.assert_array_equal(
        Myopic(1.0)(a, b, np.random.default_rng(0)).labels, rational_labels(a, b)
    )


def test_myopic_matches_explicit_sum() -> None:
    a, b = _rewards(300, 16, seed=3)
    gamma = 0.7
    w = np.array([gamma ** (16 - t) for t in range(1, 17)])
    expected = ((a * w).sum(1) > (b * w).sum(1)).astype(float)
    np.testing.assert_array_equal(Myopic(gamma)(a, b, np.random.default_rng(0)).labels, expected)


@pytest.mark.parametrize(("p", "per_batch"), [(1 / 3, 4), (1 / 2, 8), (2 / 3, 16)])
def test_irrational_exact_counts(p: float, per_batch: int) -> None:
    a, b = _rewards(64 * 10, 1, seed=5)
    out = Irrational(p, batch_size=64)(a, b, np.random.default_rng(0))
    assert out.corrupted.sum() == 10 * per_batch
    for k in range(10):
        batch = slice(64 * k, 64 * (k + 1))
        gap = np.abs(a[batch, 0] - b[batch, 0])
        flipped = out.corrupted[batch]
        assert flipped.sum() == per_batch
        # the flipped pairs are exactly the largest true gaps of their batch
        assert gap[flipped].min() > gap[~flipped].max()


def test_irrational_one_third_is_6_25_percent() -> None:
    a, b = _rewards(6400, 1, seed=7)
    out = Irrational(1 / 3, 64)(a, b, np.random.default_rng(0))
    assert out.corruption_rate == pytest.approx(0.0625)
    # the last, incomplete batch uses its own size: 10 pairs -> floor(10^(1/3)) = 2
    a, b = _rewards(74, 1, seed=8)
    assert Irrational(1 / 3, 64)(a, b, np.random.default_rng(0)).corrupted.sum() == 4 + 2


@pytest.mark.parametrize("cls", [RandomFlip, Mistake])
def test_flip_frequency(cls: type[RandomFlip]) -> None:
    a, b = _rewards(50_000, 1, seed=9)
    out = cls(0.2)(a, b, np.random.default_rng(2))
    assert abs(out.corruption_rate - 0.2) < 4 * np.sqrt(0.2 * 0.8 / 50_000)
    np.testing.assert_array_equal(
        out.labels[out.corrupted], 1 - rational_labels(a, b)[out.corrupted]
    )


def test_skip_marks_kept_and_nan_labels() -> None:
    r1 = np.array([[0.1], [2.0], [-1.0]])
    r2 = np.array([[0.2], [0.0], [-3.0]])
    out = Skip(threshold=1.0)(r1, r2, np.random.default_rng(0))
    np.testing.assert_array_equal(out.kept, [False, True, False])
    assert np.isnan(out.labels[~out.kept]).all()
    assert not out.corrupted[~out.kept].any()
    kept = out.kept_only()
    np.testing.assert_array_equal(kept.labels, [1.0])


def test_equal_gives_half() -> None:
    r1 = np.array([[1.0], [1.0]])
    r2 = np.array([[0.9], [0.0]])
    out = Equal(threshold=0.5)(r1, r2, np.random.default_rng(0))
    np.testing.assert_array_equal(out.labels, [0.5, 1.0])
    np.testing.assert_array_equal(out.corrupted, [True, False])


def test_composition_myopic_then_mistake() -> None:
    a, b = _rewards(2000, 16, seed=11)
    composed = parse_noise("myopic:gamma=0.5+mistake:eps=0.1")
    assert isinstance(composed, Compose)
    out = composed(a, b, np.random.default_rng(4))
    myopic = Myopic(0.5)(a, b, np.random.default_rng(4))
    # the mistake stage flips about 10% of the myopic labels
    changed = out.labels != myopic.labels
    assert 0.07 < changed.mean() < 0.13
    np.testing.assert_array_equal(out.corrupted, out.labels != rational_labels(a, b))


def test_same_seed_same_labels_different_seed_differs() -> None:
    a, b = _rewards(1000, 4, seed=12)
    model = parse_noise("stochastic:tau=2+flip:0.1")
    first = model(a, b, np.random.default_rng(123))
    second = model(a, b, np.random.default_rng(123))
    np.testing.assert_array_equal(first.labels, second.labels)
    other = model(a, b, np.random.default_rng(124))
    assert (first.labels != other.labels).any()


def test_spec_parsing() -> None:
    assert parse_noise("stochastic:tau=2.0") == Stochastic(2.0)
    assert parse_noise("stochastic:2") == Stochastic(2.0)
    assert parse_noise("irrational:p=1/3,batch_size=32") == Irrational(1 / 3, 32)
    assert parse_noise(" Myopic : gamma = 0.5 ") == Myopic(0.5)
    assert parse_noise("rational") == Rational()


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("gaussian:sigma=1", r"unknown noise model 'gaussian'.*valid: equal, flip"),
        ("stochastic:tau=-1", "tau must be > 0"),
        ("stochastic:temp=1", "unknown parameter 'temp'.*valid: tau"),
        ("stochastic:tau=abc", "'abc' is not a finite number"),
        ("stochastic", "must give tau"),
        ("myopic:gamma=0", r"gamma must lie in \(0, 1\]"),
        ("irrational:p=1.5", r"p must lie in \(0, 1\)"),
        ("irrational:p=0.5,batch_size=0", "batch_size must be a positive integer"),
        ("flip:eps=2", r"eps must lie in \[0, 1\]"),
        ("stochastic:1+", "empty noise model"),
        ("", "empty noise model"),
    ],
)
def test_bad_specs_name_the_problem(spec: str, message: str) -> None:
    with pytest.raises(NoiseSpecError, match=message):
        parse_noise(spec)


def test_exact_flip_flips_the_count_and_ordered_pairs_helper() -> None:
    from r3m.noise import label_ordered_pairs

    labels = label_ordered_pairs("flip_exact:0.3", 251, np.random.default_rng(0))
    assert int(labels.corrupted.sum()) == round(0.3 * 251)
    assert np.array_equal(labels.labels == 0, labels.corrupted)
    # the same draws as the hand-written flips it replaced in the LM pipeline and the audit
    rng = np.random.default_rng(3)
    expected = np.zeros(100, bool)
    expected[rng.choice(100, size=10, replace=False)] = True
    again = label_ordered_pairs("flip_exact:0.1", 100, np.random.default_rng(3))
    assert np.array_equal(again.corrupted, expected)
    gaps = np.array([50.0, -50.0, 0.0])
    stochastic = label_ordered_pairs("stochastic:tau=1", 3, np.random.default_rng(0), gaps)
    assert stochastic.labels[0] == 1 and stochastic.labels[1] == 0
    with pytest.raises(NoiseSpecError, match="share must lie in"):
        parse_noise("flip_exact:1.5")


@pytest.mark.parametrize(
    "spec",
    ["stochastic:tau=1", "irrational:p=1/2", "myopic:gamma=0.5", "skip:threshold=0",
     "equal:threshold=1", "flip:eps=0.1+stochastic:tau=2"],
)  # fmt: skip
def test_teachers_that_need_returns_are_refused_on_order_only_pairs(spec: str) -> None:
    from r3m.noise import label_ordered_pairs, order_only_teacher

    with pytest.raises(NoiseSpecError, match=r"needs each pair's true return gap.*flip:eps=E"):
        order_only_teacher(spec)
    with pytest.raises(NoiseSpecError, match="needs each pair's true return gap"):
        label_ordered_pairs(spec, 10, np.random.default_rng(0))


@pytest.mark.parametrize(
    "spec", ["rational", "flip:eps=0.3", "flip_exact:share=0.2", "mistake:eps=0.1",
             "flip:eps=0.1+mistake:eps=0.2"],
)  # fmt: skip
def test_order_only_teachers_corrupt_as_on_returns(spec: str) -> None:
    from r3m.noise import label_ordered_pairs, order_only_teacher

    assert not order_only_teacher(spec).needs_returns
    # the same labels as the teacher on segments whose first side is better by any gap
    ordered = label_ordered_pairs(spec, 400, np.random.default_rng(5))
    first, second = np.full((400, 1), 3.0), np.zeros((400, 1))
    direct = parse_noise(spec)(first, second, np.random.default_rng(5))
    assert np.array_equal(ordered.labels, direct.labels)
    assert np.array_equal(ordered.corrupted, ordered.labels == 0)
