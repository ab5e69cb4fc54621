"""Random generators and sub-seeds, from one place.

A run's ``seed`` and a stream key give numpy's ``SeedSequence([seed, *stream])``
(``SeedSequence(seed)`` for the run's main stream), as numpy recommends for independent
streams of one seed: :func:`generator`.

torch and the environments take integer seeds. Those derived from a run's seed are the
functions below, one per use, and nowhere else: every committed result was run with these
values, so they stay as they are. Deriving them from ``SeedSequence`` instead would change
every committed result's rerun and is to be done with a planned re-measurement, here, in
one place. Consecutive seeds (a sweep's ``seed, seed + 1, ...``, episode ``i`` of an
evaluation at ``base + i``, as SB3's ``make_vec_env`` seeds env ``i``) are not sub-seeds."""

from __future__ import annotations

import numpy as np

__all__ = [
    "audit_member_seed",
    "eval_env_seed",
    "eval_episode_base",
    "generator",
    "pool_policy_seed",
    "pool_split_seed",
    "sampling_seed",
]


def generator(seed: int, *stream: int) -> np.random.Generator:
    """numpy's generator of stream ``stream`` of ``seed``; no stream: the seed's own.

    ``generator(s)`` equals ``np.random.default_rng(s)`` and ``generator(s, k)`` equals
    ``np.random.default_rng([s, k])``, draw for draw (both are that ``SeedSequence``).
    Streams are keyed from 1: numpy's ``SeedSequence`` drops trailing zero words, so
    ``generator(s, 0)`` is ``generator(s)``."""
    entropy = [seed, *stream] if stream else seed
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(entropy)))


def audit_member_seed(seed: int, member: int) -> int:
    """torch's and numpy's seed for member ``member`` of an audit's ensemble."""
    return seed * 1000 + member


def sampling_seed(seed: int, start: int) -> int:
    """torch's seed before sampling the batch of prompts that starts at index ``start``."""
    return seed * 100_003 + start


def eval_env_seed(seed: int) -> int:
    """The seed of a control run's evaluation environments (apart from its training ones)."""
    return seed + 10_000


def eval_episode_base(seed: int) -> int:
    """A control run's first evaluation episode seed; episode ``i`` is ``base + i``."""
    return 1_000_000 + 1000 * (seed % 1_000_000)


def pool_policy_seed(seed: int, index: int) -> int:
    """The first episode seed of the rollouts of a bench pool's policy ``index``."""
    return seed + 1000 * index


def pool_split_seed(seed: int) -> int:
    """The seed of a bench pool's train/val/test split of its policies."""
    return seed + 7
