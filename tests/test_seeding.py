"""One home for random generators: r3m.seeding.generator."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from r3m.seeding import generator

SRC = Path(__file__).resolve().parents[1] / "src" / "r3m"


@given(st.integers(0, 2**63), st.lists(st.integers(0, 2**32), max_size=3))
def test_generator_is_numpys_seed_sequence_stream(seed: int, stream: list[int]) -> None:
    expected = np.random.default_rng([seed, *stream] if stream else seed)
    assert np.array_equal(generator(seed, *stream).random(4), expected.random(4))


def test_streams_of_one_seed_differ() -> None:
    assert not np.array_equal(generator(0, 1).random(4), generator(0, 2).random(4))
    assert not np.array_equal(generator(0).random(4), generator(0, 1).random(4))
    # numpy's SeedSequence drops trailing zero words: stream 0 is the seed's own stream
    assert np.array_equal(generator(5).random(4), generator(5, 0).random(4))


def test_every_numpy_generator_comes_from_the_helper() -> None:
    found = [
        f"{path.relative_to(SRC)}:{n}"
        for path in sorted(SRC.rglob("*.py"))
        if path.name != "seeding.py"
        for n, line in enumerate(path.read_text("utf-8").splitlines(), start=1)
        if "default_rng(" in line or "RandomState(" in line
    ]
    assert not found, found
