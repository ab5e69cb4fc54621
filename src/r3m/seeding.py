"""Random generators, from one place: a run's ``seed`` and a stream key give numpy's
``SeedSequence([seed, *stream])`` (``SeedSequence(seed)`` for the run's main stream), as numpy
recommends for independent streams of one seed."""

from __future__ import annotations

import numpy as np

__all__ = ["generator"]


def generator(seed: int, *stream: int) -> np.random.Generator:
    """numpy's generator of stream ``stream`` of ``seed``; no stream: the seed's own.

    ``generator(s)`` equals ``np.random.default_rng(s)`` and ``generator(s, k)`` equals
    ``np.random.default_rng([s, k])``, draw for draw (both are that ``SeedSequence``).
    Streams are keyed from 1: numpy's ``SeedSequence`` drops trailing zero words, so
    ``generator(s, 0)`` is ``generator(s)``."""
    entropy = [seed, *stream] if stream else seed
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(entropy)))
