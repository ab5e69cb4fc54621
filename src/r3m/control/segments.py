"""Segments and preference pairs from collected trajectories (the fragmenter).

Step (ii) of the paper's loop: cut segments of length ``m`` from the trajectories, split
them into train and test, sample pairs from each, label them from the TRUE rewards through
a noise model, and add them to the pair store with stable ids.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from r3m.data import PairStore
from r3m.errors import InputError
from r3m.noise import NoiseModel

__all__ = ["Segments", "cut_segments", "label_pairs", "sample_pair_indices"]


@dataclass(frozen=True)
class Segments:
    """Segments of consecutive steps inside one episode.

    Attributes:
        features: ``(k, m, d)`` step features (observation + action).
        true_rewards: ``(k, m)`` the environment's rewards of those steps.
    """

    features: NDArray[np.float32]
    true_rewards: NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.features.shape[0])

    def take(self, index: NDArray[np.integer]) -> Segments:
        """The segments at ``index``."""
        return Segments(self.features[index], self.true_rewards[index])


def cut_segments(
    runs: list[tuple[NDArray[np.float32], NDArray[np.float64]]],
    length: int,
    rng: np.random.Generator,
) -> Segments:
    """Cut non-overlapping segments of ``length`` steps from each run, at a random offset.

    Steps left over at a run's ends are dropped; a run shorter than ``length`` gives none.

    Raises:
        ValueError: for ``length < 1``.
    """
    if length < 1:
        raise InputError(f"segment length must be >= 1, got {length}")
    features, rewards = [], []
    for steps, true in runs:
        count = len(true) // length
        if count == 0:
            continue
        offset = int(rng.integers(len(true) - count * length + 1))
        stop = offset + count * length
        features.append(steps[offset:stop].reshape(count, length, -1))
        rewards.append(true[offset:stop].reshape(count, length))
    if not features:
        dim = runs[0][0].shape[1] if runs else 0
        return Segments(np.zeros((0, length, dim), np.float32), np.zeros((0, length)))
    return Segments(np.concatenate(features), np.concatenate(rewards))


def sample_pair_indices(
    n_segments: int, n_pairs: int, rng: np.random.Generator
) -> NDArray[np.int64]:
    """``(n_pairs, 2)`` indices of two distinct segments each, drawn uniformly.

    Raises:
        ValueError: with fewer than two segments.
    """
    if n_segments < 2:
        raise InputError(f"need at least 2 segments to make pairs, got {n_segments}")
    first = rng.integers(n_segments, size=n_pairs)
    second = (first + rng.integers(1, n_segments, size=n_pairs)) % n_segments
    return np.stack([first, second], axis=1).astype(np.int64)


def label_pairs(
    segments: Segments,
    n_pairs: int,
    noise: NoiseModel,
    store: PairStore,
    rng: np.random.Generator,
) -> NDArray[np.int64]:
    """Sample pairs of ``segments``, label them from the true rewards through ``noise``,
    and add the kept ones to ``store``.

    Returns:
        The new pair ids (skipped pairs get none).
    """
    index = sample_pair_indices(len(segments), n_pairs, rng)
    first, second = segments.take(index[:, 0]), segments.take(index[:, 1])
    labels = noise(first.true_rewards, second.true_rewards, rng)
    keep = labels.kept
    return store.add(
        first.features[keep], second.features[keep], labels.labels[keep], labels.corrupted[keep]
    )
