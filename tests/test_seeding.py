"""One home for random generators and sub-seeds: r3m.seeding."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from r3m import seeding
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


def test_the_sub_seeds_are_those_the_committed_results_ran_with() -> None:
    """Changing one changes every committed result's rerun: that is a re-measurement."""
    assert seeding.audit_member_seed(3, 2) == 3002
    assert seeding.sampling_seed(2, 64) == 200_070
    assert seeding.eval_env_seed(4) == 10_004
    assert seeding.eval_episode_base(5) == 1_005_000
    assert seeding.eval_episode_base(1_000_005) == 1_005_000
    assert seeding.pool_policy_seed(0, 3) == 3000
    assert seeding.pool_split_seed(0) == 7


def test_every_sub_seed_comes_from_the_helper() -> None:
    """No seed arithmetic with a constant (``seed * 1000``, ``seed + 7``) outside
    r3m.seeding; consecutive seeds (``seed + k``, ``base + i``) are not sub-seeds."""
    arithmetic = re.compile(r"seed\w*\)? ?[*+%] ?\d|\d ?[*+] ?\(?\w*\.?seed")
    found = [
        f"{path.relative_to(SRC)}:{n}: {line.strip()}"
        for path in sorted(SRC.rglob("*.py"))
        if path.name != "seeding.py"
        for n, line in enumerate(path.read_text("utf-8").splitlines(), start=1)
        if arithmetic.search(line) and not line.lstrip().startswith(('"', "#"))
    ]
    assert not found, found
    assert arithmetic.search("torch.manual_seed(seed * 1000 + member)")
    assert arithmetic.search("1_000_000 + 1000 * (config.seed % 1_000_000)")
    assert not arithmetic.search("range(config.seed, config.seed + config.seeds)")
