"""Property-based tests (Hypothesis) of the parsers that read what users hand r3m: the pair
loaders, the noise spec parser and the sweep expander. Whatever the input, each either
returns a well-formed result or raises r3m's input error; nothing else escapes."""

from __future__ import annotations

import gzip
import json
import math
import tempfile
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from r3m.data import DataError, load_pairs, pairs_from_records
from r3m.errors import InputError
from r3m.noise import NoiseSpecError, available_noise_models, parse_noise
from r3m.sweep.grid import SweepSpecError, expand

FAST = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

text = st.text(min_size=1, max_size=40).filter(lambda s: s.strip() != "")


def _write(data: bytes, compress: bool) -> Path:
    handle = tempfile.NamedTemporaryFile(suffix=".jsonl", delete=False)  # noqa: SIM115
    with handle:
        handle.write(gzip.compress(data) if compress else data)
    return Path(handle.name)


@FAST
@given(
    st.lists(st.tuples(text, text, text).filter(lambda t: t[1] != t[2]), min_size=1, max_size=8),
    st.booleans(),
)
def test_trl_files_round_trip(records: list[tuple[str, str, str]], compress: bool) -> None:
    lines = "".join(
        json.dumps({"prompt": p, "chosen": c, "rejected": r}) + "\n" for p, c, r in records
    )
    path = _write(lines.encode("utf-8"), compress)
    try:
        pairs = load_pairs(path)
    finally:
        path.unlink()
    assert [(p.prompt, p.chosen, p.rejected) for p in pairs] == records
    assert [p.id for p in pairs] == list(range(len(records)))
    assert [p.line for p in pairs] == list(range(1, len(records) + 1))


@FAST
@given(st.binary(max_size=300), st.booleans())
def test_any_bytes_load_or_raise_data_error(data: bytes, compress: bool) -> None:
    path = _write(data, compress)
    try:
        pairs = load_pairs(path)
    except DataError as err:
        assert str(err).startswith(str(path))  # names the file (and line, where there is one)
    else:
        assert pairs and all(p.chosen != p.rejected for p in pairs)
    finally:
        path.unlink()


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=8), inner),
    max_leaves=10,
)


@FAST
@given(
    st.lists(
        st.dictionaries(
            st.sampled_from(["prompt", "chosen", "rejected", "id", "summaries", "info"]),
            json_values,
        ),
        min_size=1,
        max_size=4,
    )
)
def test_any_records_parse_or_raise_data_error(records: list[dict[str, object]]) -> None:
    try:
        pairs = pairs_from_records(records, source="mem")
    except DataError as err:
        assert str(err).startswith("mem")
    else:
        assert len(pairs) == len(records)


@FAST
@given(st.text(max_size=40))
def test_any_noise_spec_parses_or_raises_noise_spec_error(spec: str) -> None:
    try:
        model = parse_noise(spec)
    except NoiseSpecError:
        return
    assert hasattr(model, "apply")


@FAST
@given(
    st.sampled_from(["stochastic", "myopic", "flip", "mistake", "equal"]),
    st.floats(min_value=1e-3, max_value=0.5),
    st.integers(min_value=0, max_value=2**31 - 1),
)
def test_valid_specs_keep_their_value_and_label_in_range(
    name: str, value: float, seed: int
) -> None:
    model = parse_noise(f"{name}:{value!r}")
    stored = next(iter(vars(model).values()))
    assert math.isclose(stored, value, rel_tol=1e-12)
    rng = np.random.default_rng(seed)
    r1, r2 = rng.normal(size=(20, 3)), rng.normal(size=(20, 3))
    labels = model(r1, r2, rng)
    finite = labels.labels[~np.isnan(labels.labels)]
    assert np.all((finite >= 0) & (finite <= 1))
    assert name in available_noise_models()


@FAST
@given(json_values)
def test_any_sweep_document_expands_or_raises_sweep_spec_error(document: object) -> None:
    try:
        spec = expand({"grids": document} if isinstance(document, list) else document)  # type: ignore[arg-type]
    except SweepSpecError:
        return
    except InputError as err:  # pragma: no cover - would be a mislabelled error
        raise AssertionError(f"expected SweepSpecError, got {type(err).__name__}") from err
    assert spec.runs
