"""Label-noise models that corrupt preferences on purpose, recording what they corrupted.

A noise model is a callable ``model(rewards_1, rewards_2, rng) -> Labels`` where
``rewards_k`` are the TRUE per-step rewards of the two segments of each pair, shape
``(n_pairs, segment_len)``, and ``rng`` is an ``np.random.Generator``. The result unpacks as
``labels, corrupted = model(...)``; it also carries ``kept`` (pairs a teacher did not skip):

- ``labels[i]``: probability that segment 1 is preferred: 1.0 (segment 1), 0.0 (segment 2),
  0.5 (equally preferable, B-Pref's equal teacher), NaN where the pair was skipped.
- ``corrupted[i]``: True where a kept label differs from the rational one (the larger
  undiscounted true return wins; equal returns give 0.5).
- ``kept[i]``: False where the teacher skipped the pair; use :meth:`Labels.kept_only` or the
  mask before training, the NaN labels make forgetting it loud.

Models compose left to right (``Compose`` or the spec ``"myopic:gamma=0.5+mistake:eps=0.1"``):
each stage sees the labels of the previous one. Models that *generate* labels from rewards
(``Stochastic``, ``Myopic``) replace them; the others modify them.

Noise models of the paper (section "Robotic control"): stochastic, myopic, irrational; of
the LM experiments: random flips; of B-Pref (Lee et al. 2021): mistake, skip, equal.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, fields
from fractions import Fraction
from typing import ClassVar, Protocol

import numpy as np
from numpy.typing import NDArray

from r3m.errors import InputError

__all__ = [
    "MYOPIC_SEGMENT_STEPS",
    "ORDER_ONLY",
    "Compose",
    "Equal",
    "ExactFlip",
    "Irrational",
    "Labels",
    "Mistake",
    "Myopic",
    "NoiseModel",
    "NoiseSpecError",
    "RandomFlip",
    "Rational",
    "Skip",
    "Stochastic",
    "available_noise_models",
    "default_segment_length",
    "first_model",
    "label_ordered_pairs",
    "order_only_teacher",
    "parse_noise",
    "rational_labels",
    "stage_names",
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
Rewards = NDArray[np.floating]


class NoiseSpecError(InputError):
    """A noise spec string that names an unknown model or gives a bad value."""


@dataclass(frozen=True)
class Labels:
    """Preference labels of a batch of pairs and what the noise did to them.

    Attributes:
        labels: ``(n,)`` float, P(segment 1 preferred) in {0, 0.5, 1}; NaN where skipped.
        corrupted: ``(n,)`` bool, kept labels that differ from the rational one.
        kept: ``(n,)`` bool, pairs the teacher answered.
    """

    labels: FloatArray
    corrupted: BoolArray
    kept: BoolArray

    def __iter__(self) -> Iterator[NDArray[np.generic]]:
        """Unpack as ``labels, corrupted``; ``kept`` is an attribute (see module doc)."""
        yield self.labels
        yield self.corrupted

    def kept_only(self) -> Labels:
        """The kept pairs only (labels without NaN)."""
        keep = self.kept
        return Labels(self.labels[keep], self.corrupted[keep], self.kept[keep])

    @property
    def corruption_rate(self) -> float:
        """Share of kept pairs whose label is corrupted."""
        n_kept = int(self.kept.sum())
        return float(self.corrupted[self.kept].sum() / n_kept) if n_kept else 0.0


def _returns(rewards: Rewards, weights: FloatArray | None = None) -> FloatArray:
    rewards = np.asarray(rewards, dtype=np.float64)
    if rewards.ndim != 2:
        raise ValueError(f"rewards must have shape (n_pairs, segment_len), got {rewards.shape}")
    return rewards.sum(axis=1) if weights is None else rewards @ weights


def rational_labels(rewards_1: Rewards, rewards_2: Rewards) -> FloatArray:
    """Labels of the rational teacher: the larger undiscounted return wins, ties give 0.5.

    Args:
        rewards_1: ``(n, m)`` true per-step rewards of segment 1.
        rewards_2: ``(n, m)`` of segment 2.

    Returns:
        ``(n,)`` labels in {0, 0.5, 1}.
    """
    r1, r2 = _returns(rewards_1), _returns(rewards_2)
    if r1.shape != r2.shape:
        raise ValueError(f"rewards_1 and rewards_2 differ in shape: {r1.shape} vs {r2.shape}")
    return np.where(r1 > r2, 1.0, np.where(r1 < r2, 0.0, 0.5))


def _finish(labels: FloatArray, kept: BoolArray, rational: FloatArray) -> Labels:
    labels = np.where(kept, labels, np.nan)
    corrupted = kept & (labels != rational)
    return Labels(labels, corrupted, kept.copy())


class NoiseModel(Protocol):
    """What every noise model provides; see the module docstring."""

    @property
    def needs_returns(self) -> bool:
        """Whether the labels depend on the true returns beyond which side is better."""
        ...

    def __call__(
        self,
        rewards_1: Rewards,
        rewards_2: Rewards,
        rng: np.random.Generator,
    ) -> Labels: ...

    def apply(
        self,
        rewards_1: Rewards,
        rewards_2: Rewards,
        previous: Labels,
        rng: np.random.Generator,
    ) -> Labels: ...


class _Base:
    """Shared ``__call__``: start from rational labels and apply this model once."""

    name: ClassVar[str]
    needs_returns: ClassVar[bool] = True
    """Whether the labels depend on the true returns beyond which side is better (a
    preference file's pairs have only that order)."""

    def __call__(
        self,
        rewards_1: Rewards,
        rewards_2: Rewards,
        rng: np.random.Generator,
    ) -> Labels:
        rational = rational_labels(rewards_1, rewards_2)
        start = Labels(rational, np.zeros(rational.shape, bool), np.ones(rational.shape, bool))
        return self.apply(rewards_1, rewards_2, start, rng)

    def apply(
        self,
        rewards_1: Rewards,
        rewards_2: Rewards,
        previous: Labels,
        rng: np.random.Generator,
    ) -> Labels:
        rational = rational_labels(rewards_1, rewards_2)
        labels, kept = self._transform(rewards_1, rewards_2, previous, rng)
        return _finish(labels, kept, rational)

    def _transform(
        self,
        rewards_1: Rewards,
        rewards_2: Rewards,
        previous: Labels,
        rng: np.random.Generator,
    ) -> tuple[FloatArray, BoolArray]:
        raise NotImplementedError


def _flip(labels: FloatArray, mask: BoolArray) -> FloatArray:
    return np.where(mask, 1.0 - labels, labels)


@dataclass(frozen=True)
class Rational(_Base):
    """The noiseless teacher: the larger true return wins."""

    name: ClassVar[str] = "rational"
    needs_returns: ClassVar[bool] = False

    def _transform(
        self, rewards_1: Rewards, rewards_2: Rewards, previous: Labels, rng: np.random.Generator
    ) -> tuple[FloatArray, BoolArray]:
        return rational_labels(rewards_1, rewards_2), previous.kept


@dataclass(frozen=True)
class Stochastic(_Base):
    """Bradley-Terry teacher: ``P(1 preferred) = sigmoid((R1 - R2) / tau)``."""

    tau: float
    """Temperature > 0; larger is noisier (the paper uses 1, 2, 3)."""

    name: ClassVar[str] = "stochastic"

    def __post_init__(self) -> None:
        if not (self.tau > 0 and math.isfinite(self.tau)):
            raise NoiseSpecError(f"stochastic: tau must be > 0, got {self.tau!r}")

    def _transform(
        self, rewards_1: Rewards, rewards_2: Rewards, previous: Labels, rng: np.random.Generator
    ) -> tuple[FloatArray, BoolArray]:
        gap = (_returns(rewards_1) - _returns(rewards_2)) / self.tau
        # 0.5 * (1 + tanh(x/2)) is sigmoid(x) without overflow for large |x|.
        p_first = 0.5 * (1.0 + np.tanh(0.5 * gap))
        return (rng.random(gap.shape) < p_first).astype(np.float64), previous.kept


@dataclass(frozen=True)
class Myopic(_Base):
    """Short-sighted teacher: compares ``sum_t gamma^(m-t) r_t``, later steps weigh more."""

    gamma: float
    """Discount in (0, 1]; smaller is noisier (the paper uses 0.3, 0.5, 0.7)."""

    name: ClassVar[str] = "myopic"

    def __post_init__(self) -> None:
        if not 0.0 < self.gamma <= 1.0:
            raise NoiseSpecError(f"myopic: gamma must lie in (0, 1], got {self.gamma!r}")

    def weights(self, segment_len: int) -> FloatArray:
        """``gamma^(m - t)`` for ``t = 1..m``: the last step has weight 1."""
        return self.gamma ** np.arange(segment_len - 1, -1, -1, dtype=np.float64)

    def _transform(
        self, rewards_1: Rewards, rewards_2: Rewards, previous: Labels, rng: np.random.Generator
    ) -> tuple[FloatArray, BoolArray]:
        w = self.weights(np.asarray(rewards_1).shape[1])
        r1, r2 = _returns(rewards_1, w), _returns(rewards_2, w)
        return np.where(r1 > r2, 1.0, np.where(r1 < r2, 0.0, 0.5)), previous.kept


@dataclass(frozen=True)
class Irrational(_Base):
    """Flip the clearest pairs: in each consecutive mini-batch ``B`` of pairs, flip the
    ``floor(|B|^p)`` pairs (share ``|B|^p / |B|``) with the largest true return gap."""

    p: float
    """Sublinear rate in (0, 1); p = 1/3 with |B| = 64 flips 4 pairs (6.25%)."""
    batch_size: int = 64
    """Mini-batch size |B| over which the top pairs are chosen."""

    name: ClassVar[str] = "irrational"

    def __post_init__(self) -> None:
        if not 0.0 < self.p < 1.0:
            raise NoiseSpecError(f"irrational: p must lie in (0, 1), got {self.p!r}")
        if int(self.batch_size) != self.batch_size or self.batch_size < 1:
            raise NoiseSpecError(
                f"irrational: batch_size must be a positive integer, got {self.batch_size!r}"
            )

    def flips_per_batch(self, size: int) -> int:
        """``floor(size^p)``; the epsilon absorbs float error (``64 ** (1/3)`` is 3.99..)."""
        return math.floor(math.pow(size, self.p) + 1e-9)

    def _transform(
        self, rewards_1: Rewards, rewards_2: Rewards, previous: Labels, rng: np.random.Generator
    ) -> tuple[FloatArray, BoolArray]:
        gap = np.abs(_returns(rewards_1) - _returns(rewards_2))
        flip = np.zeros(gap.shape, dtype=bool)
        for start in range(0, gap.size, int(self.batch_size)):
            batch = gap[start : start + int(self.batch_size)]
            k = self.flips_per_batch(batch.size)
            if k:
                # stable sort: ties broken by position, so the choice is deterministic.
                top = np.argsort(-batch, kind="stable")[:k]
                flip[start + top] = True
        return _flip(previous.labels, flip & (gap > 0)), previous.kept


@dataclass(frozen=True)
class RandomFlip(_Base):
    """Flip each label independently with probability ``eps``."""

    eps: float
    """Flip probability in [0, 1]."""

    name: ClassVar[str] = "flip"
    needs_returns: ClassVar[bool] = False

    def __post_init__(self) -> None:
        if not 0.0 <= self.eps <= 1.0:
            raise NoiseSpecError(f"{self.name}: eps must lie in [0, 1], got {self.eps!r}")

    def _transform(
        self, rewards_1: Rewards, rewards_2: Rewards, previous: Labels, rng: np.random.Generator
    ) -> tuple[FloatArray, BoolArray]:
        flip = rng.random(previous.labels.shape) < self.eps
        return _flip(previous.labels, flip), previous.kept


@dataclass(frozen=True)
class Mistake(RandomFlip):
    """B-Pref's mistake teacher: a random flip with probability ``eps`` in [0, 0.5] (B-Pref's
    teachers err less often than not; above 0.5 the labels would mostly be wrong)."""

    name: ClassVar[str] = "mistake"

    def __post_init__(self) -> None:
        if not 0.0 <= self.eps <= 0.5:
            raise NoiseSpecError(f"mistake: eps must lie in [0, 0.5], got {self.eps!r}")


@dataclass(frozen=True)
class ExactFlip(_Base):
    """Flip exactly ``round(share * n)`` of the ``n`` labels, drawn uniformly without
    replacement (the LM experiments' and the audit's injected flips: a fixed count, not a
    Bernoulli rate)."""

    share: float
    """Share of labels flipped, in [0, 1]."""

    name: ClassVar[str] = "flip_exact"
    needs_returns: ClassVar[bool] = False

    def __post_init__(self) -> None:
        if not 0.0 <= self.share <= 1.0:
            raise NoiseSpecError(f"flip_exact: share must lie in [0, 1], got {self.share!r}")

    def _transform(
        self, rewards_1: Rewards, rewards_2: Rewards, previous: Labels, rng: np.random.Generator
    ) -> tuple[FloatArray, BoolArray]:
        n = previous.labels.size
        flip = np.zeros(n, dtype=bool)
        flip[rng.choice(n, size=round(self.share * n), replace=False)] = True
        return _flip(previous.labels, flip), previous.kept


def order_only_teacher(spec: str | NoiseModel) -> NoiseModel:
    """The teacher ``spec`` names (or is, parsed), which must need no true returns
    (:data:`ORDER_ONLY`): what can corrupt pairs known only by their order, as a preference
    file's.

    Raises:
        NoiseSpecError: for a bad spec or one that needs returns.
    """
    model = parse_noise(spec) if isinstance(spec, str) else spec
    if model.needs_returns:
        raise NoiseSpecError(
            f"{spec}: needs each pair's true return gap, which pairs known only by their order "
            f"(a preference file) lack; use {', '.join(ORDER_ONLY)} (or a + of them)"
        )
    return model


def label_ordered_pairs(
    spec: str | NoiseModel, n: int, rng: np.random.Generator, gaps: Rewards | None = None
) -> Labels:
    """A teacher's labels for ``n`` pairs whose true order is known (the first side is the
    better one, as a preference file's chosen response), e.g. a file's pairs before flips
    are injected. ``spec``: a noise spec, or the model it parses to (a config's carried one).
    ``gaps``: the true return gaps, where known (``stochastic`` and
    ``equal`` need them); without them only the teachers that need no returns are allowed
    (:data:`ORDER_ONLY`). Label 0 means the teacher prefers the second side: the pair is
    swapped.

    Raises:
        NoiseSpecError: for a bad spec, or one that needs returns when ``gaps`` is None.
    """
    if gaps is None:
        model = order_only_teacher(spec)
    else:
        model = parse_noise(spec) if isinstance(spec, str) else spec
    first = np.ones((n, 1)) if gaps is None else np.asarray(gaps, dtype=np.float64).reshape(n, 1)
    return model(first, np.zeros((n, 1)), rng)


@dataclass(frozen=True)
class Skip(_Base):
    """B-Pref's skip teacher: pairs where both true returns are below ``threshold`` are
    skipped (``kept`` False, label NaN)."""

    threshold: float
    """Absolute return below which a segment is uninformative."""

    name: ClassVar[str] = "skip"

    def __post_init__(self) -> None:
        if not math.isfinite(self.threshold):
            raise NoiseSpecError(f"skip: threshold must be finite, got {self.threshold!r}")

    def _transform(
        self, rewards_1: Rewards, rewards_2: Rewards, previous: Labels, rng: np.random.Generator
    ) -> tuple[FloatArray, BoolArray]:
        best = np.maximum(_returns(rewards_1), _returns(rewards_2))
        return previous.labels, previous.kept & (best >= self.threshold)


@dataclass(frozen=True)
class Equal(_Base):
    """B-Pref's equal teacher: label 0.5 where ``|R1 - R2| < threshold``."""

    threshold: float
    """Absolute return gap below which both segments are equally preferable; >= 0."""

    name: ClassVar[str] = "equal"

    def __post_init__(self) -> None:
        if not (self.threshold >= 0 and math.isfinite(self.threshold)):
            raise NoiseSpecError(f"equal: threshold must be >= 0, got {self.threshold!r}")

    def _transform(
        self, rewards_1: Rewards, rewards_2: Rewards, previous: Labels, rng: np.random.Generator
    ) -> tuple[FloatArray, BoolArray]:
        close = np.abs(_returns(rewards_1) - _returns(rewards_2)) < self.threshold
        return np.where(close, 0.5, previous.labels), previous.kept


@dataclass(frozen=True)
class Compose(_Base):
    """Apply ``models`` in order, each to the labels of the one before."""

    models: tuple[NoiseModel, ...]
    """The stages, first applied first."""

    name: ClassVar[str] = "compose"

    @property
    def needs_returns(self) -> bool:  # type: ignore[override]
        """Whether any stage needs the true returns."""
        return any(model.needs_returns for model in self.models)

    def apply(
        self, rewards_1: Rewards, rewards_2: Rewards, previous: Labels, rng: np.random.Generator
    ) -> Labels:
        labels = previous
        for model in self.models:
            labels = model.apply(rewards_1, rewards_2, labels, rng)
        return labels


_MODELS: dict[str, type[_Base]] = {
    cls.name: cls
    for cls in (
        Rational,
        Stochastic,
        Myopic,
        Irrational,
        RandomFlip,
        ExactFlip,
        Mistake,
        Skip,
        Equal,
    )
}


ORDER_ONLY = tuple(
    f"{name}:{example}"
    for name, example in (("flip", "eps=E"), ("flip_exact", "share=S"), ("mistake", "eps=E"))
)
"""The teachers defined on pairs known only by their order (no true returns), as spec
patterns."""


def available_noise_models() -> list[str]:
    """Names accepted in a noise spec."""
    return sorted(_MODELS)


def _parse_number(text: str, where: str) -> float:
    try:
        value = float(Fraction(text.strip()))
    except (ValueError, ZeroDivisionError, OverflowError):
        value = math.nan
    if not math.isfinite(value):
        raise NoiseSpecError(f"{where}: {text.strip()!r} is not a finite number") from None
    return value


def _parse_one(part: str, spec: str) -> _Base:
    name, _, args = part.strip().partition(":")
    name = name.strip().lower()
    if name not in _MODELS:
        raise NoiseSpecError(
            f"unknown noise model {name!r} in spec {spec!r}; valid: "
            + ", ".join(available_noise_models())
        )
    cls = _MODELS[name]
    params = [f.name for f in fields(cls)]  # type: ignore[arg-type]
    kwargs: dict[str, float | int] = {}
    for position, item in enumerate(a for a in args.split(",") if a.strip()):
        key, eq, value = item.partition("=")
        if not eq:  # positional: the model's parameters in order
            if position >= len(params):
                raise NoiseSpecError(f"{name}: too many values in spec {spec!r}")
            key, value = params[position], key
        key = key.strip()
        if key in kwargs:
            raise NoiseSpecError(f"{name}: parameter {key!r} given twice in {spec!r}")
        if key not in params:
            valid = ", ".join(params) or "none"
            raise NoiseSpecError(f"{name}: unknown parameter {key!r} in {spec!r}; valid: {valid}")
        number = _parse_number(value, f"{name}.{key}")
        kwargs[key] = int(number) if key == "batch_size" and number == int(number) else number
    try:
        return cls(**kwargs)
    except TypeError:
        raise NoiseSpecError(
            f"{name}: spec {spec!r} must give {', '.join(params)} (e.g. '{name}:"
            + ",".join(f"{p}=..." for p in params)
            + "')"
        ) from None


MYOPIC_SEGMENT_STEPS = 16
"""Steps per segment under a myopic teacher when none is given: the paper's setting (a
discount needs steps to act on)."""


def first_model(model: NoiseModel) -> NoiseModel:
    """The first stage of a composed model (the model itself when it is one stage): the one
    whose name and rate label a run."""
    return model.models[0] if isinstance(model, Compose) else model


def stage_names(model: NoiseModel) -> tuple[str, ...]:
    """The registry names of a model's stages, first applied first."""
    stages = model.models if isinstance(model, Compose) else (model,)
    return tuple(str(getattr(stage, "name", "")) for stage in stages)


def default_segment_length(model: NoiseModel) -> int:
    """Steps per segment when none is given: :data:`MYOPIC_SEGMENT_STEPS` where the model's
    first stage is myopic, else 1 (the paper's single-step pairs)."""
    return MYOPIC_SEGMENT_STEPS if stage_names(model)[0] == "myopic" else 1


def parse_noise(spec: str) -> NoiseModel:
    """Build a noise model from a spec string.

    Grammar: ``name[:k=v[,k=v...]]`` with values as decimals or fractions (``p=1/3``), a
    bare value meaning the first parameter; stages joined by ``+`` apply left to right.
    Examples: ``"stochastic:tau=2.0"``, ``"irrational:p=1/2,batch_size=64"``,
    ``"myopic:0.5+mistake:eps=0.1"``.

    Raises:
        NoiseSpecError: naming the bad part and what is allowed.
    """
    parts = spec.split("+")
    if not spec.strip() or any(not p.strip() for p in parts):
        raise NoiseSpecError(
            f"empty noise model in spec {spec!r}; valid: " + ", ".join(available_noise_models())
        )
    models = tuple(_parse_one(p, spec) for p in parts)
    return models[0] if len(models) == 1 else Compose(models)
