"""Tabular bandit instances of the paper's theory (section "Theoretical analysis").

A reward vector ``R*`` over ``|S| |A|`` state-action pairs with ``sum(R*) = 0`` and
``||R*||^2 <= B``; ``n`` preference pairs ``(s_i, a_1i, a_2i, y_i)`` with two distinct
actions in a uniformly drawn state; ``s`` of them perturbed by a deterministic
``delta*_i`` with ``|delta*_i| = C`` that pushes the label against the true order.

Labels are drawn from the perturbed Bradley-Terry model written on the logit of
``a_1 > a_2``: ``P(y_i = 1) = sigmoid(R*[a_1i] - R*[a_2i] + delta*_i)`` with
``delta*_i = -C sign(R*[a_1i] - R*[a_2i])`` on outliers and 0 elsewhere. (The paper's
``p(y; r, delta)`` adds ``delta`` to the logit of the *observed* label, which is a
likelihood for estimation but not a distribution to sample from.) The clean labels of the
same pairs share the uniform draws, so clean and corrupted data differ only on outliers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from r3m.errors import InputError

__all__ = ["BanditData", "BanditInstance", "make_instance", "outlier_count", "sample_pairs"]

OutlierMode = Literal["adversarial", "random"]


@dataclass(frozen=True)
class BanditInstance:
    """A true reward over a tabular bandit.

    Attributes:
        n_states: ``|S|``.
        n_actions: ``|A|`` (>= 2).
        reward: ``(|S| |A|,)`` true reward, flat index ``s * |A| + a``; sums to 0.
        bound: ``B``, the constraint ``||R||^2 <= B`` of the constrained MLE.
    """

    n_states: int
    n_actions: int
    reward: NDArray[np.float64]
    bound: float

    @property
    def dim(self) -> int:
        """``|S| |A|``."""
        return self.n_states * self.n_actions


@dataclass(frozen=True)
class BanditData:
    """Preference pairs on a :class:`BanditInstance`.

    Attributes:
        first: ``(n,)`` flat index of ``(s_i, a_1i)``.
        second: ``(n,)`` flat index of ``(s_i, a_2i)``.
        labels: ``(n,)`` 1.0 where ``a_1`` was preferred, else 0.0 (corrupted data).
        clean_labels: ``(n,)`` the labels the same draws give with ``delta* = 0``.
        outliers: ``(n,)`` True on the ``s`` perturbed pairs.
        delta_star: ``(n,)`` the perturbation on the logit of ``a_1 > a_2``.
    """

    first: NDArray[np.int64]
    second: NDArray[np.int64]
    labels: NDArray[np.float64]
    clean_labels: NDArray[np.float64]
    outliers: NDArray[np.bool_]
    delta_star: NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.first.size)


def make_instance(
    n_states: int, n_actions: int, reward_norm2: float, bound: float, rng: np.random.Generator
) -> BanditInstance:
    """Draw ``R*`` from a Gaussian, centre it, and scale it to ``||R*||^2 = reward_norm2``.

    Raises:
        ValueError: for sizes < 1 (actions < 2) or ``reward_norm2 > bound``.
    """
    if n_states < 1 or n_actions < 2:
        raise InputError(f"need n_states >= 1 and n_actions >= 2, got {n_states}, {n_actions}")
    if not 0 < reward_norm2 <= bound:
        raise InputError(f"need 0 < reward_norm2 <= bound, got {reward_norm2} and {bound}")
    reward = rng.standard_normal(n_states * n_actions)
    reward -= reward.mean()
    reward *= np.sqrt(reward_norm2) / np.linalg.norm(reward)
    return BanditInstance(n_states, n_actions, reward, float(bound))


def outlier_count(n: int, level: str) -> int:
    """Number of outliers for a level name: ``"0"``, ``"n^1/3"``, ``"n^1/2"``,
    ``"n^2/3"`` or ``"n/10"`` (rounded to the nearest integer)."""
    exponents = {"0": 0.0, "n^1/3": 1 / 3, "n^1/2": 1 / 2, "n^2/3": 2 / 3}
    if level == "n/10":
        return round(n / 10)
    if level not in exponents:
        valid = ", ".join([*exponents, "n/10"])
        raise InputError(f"unknown outlier level {level!r}; valid: {valid}")
    return 0 if level == "0" else round(n ** exponents[level])


def sample_pairs(
    instance: BanditInstance,
    n: int,
    n_outliers: int,
    magnitude: float,
    mode: OutlierMode,
    rng: np.random.Generator,
) -> BanditData:
    """Sample ``n`` labelled pairs, ``n_outliers`` of them perturbed by ``magnitude`` (C).

    ``mode="adversarial"`` perturbs the pairs with the largest true gaps ``|R*[a1]-R*[a2]|``
    (the clearest pairs, as the paper's irrational model); ``"random"`` picks them uniformly.
    """
    if not 0 <= n_outliers <= n:
        raise InputError(f"need 0 <= n_outliers <= n, got {n_outliers} and {n}")
    if magnitude < 0:
        raise InputError(f"magnitude C must be >= 0, got {magnitude}")
    states = rng.integers(instance.n_states, size=n)
    a1 = rng.integers(instance.n_actions, size=n)
    a2 = (a1 + rng.integers(1, instance.n_actions, size=n)) % instance.n_actions
    first = states * instance.n_actions + a1
    second = states * instance.n_actions + a2
    gap = instance.reward[first] - instance.reward[second]
    outliers = np.zeros(n, dtype=bool)
    if n_outliers:
        if mode == "adversarial":
            chosen = np.argsort(-np.abs(gap), kind="stable")[:n_outliers]
        elif mode == "random":
            chosen = rng.choice(n, size=n_outliers, replace=False)
        else:
            raise InputError(f"unknown outlier mode {mode!r}; valid: adversarial, random")
        outliers[chosen] = True
    delta_star = np.where(outliers, -magnitude * np.sign(gap), 0.0)
    uniform = rng.random(n)

    def draw(logit: NDArray[np.float64]) -> NDArray[np.float64]:
        return (uniform < 0.5 * (1 + np.tanh(0.5 * logit))).astype(np.float64)

    return BanditData(
        first=first.astype(np.int64),
        second=second.astype(np.int64),
        labels=draw(gap + delta_star),
        clean_labels=draw(gap),
        outliers=outliers,
        delta_star=delta_star,
    )
