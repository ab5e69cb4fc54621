"""Preference data: loaders (JSONL, gzip, TRL, HH-RLHF), errors with file:line, PairStore."""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import numpy as np
import pytest

from r3m.data import DataError, PairStore, load_pairs, pairs_from_records, split_hh_transcripts

HH_FILE = Path(__file__).resolve().parents[2] / "shared/data/hh-rlhf-harmless-base/test.jsonl.gz"


def _write_jsonl(path: Path, rows: list[object], compress: bool = False) -> Path:
    text = "".join(json.dumps(r) + "\n" for r in rows)
    if compress:
        path.write_bytes(gzip.compress(text.encode()))
    else:
        path.write_text(text)
    return path


def test_trl_format_jsonl_and_gzip(tmp_path: Path) -> None:
    rows = [
        {"prompt": "Q1", "chosen": "good", "rejected": "bad"},
        {"prompt": "Q2", "chosen": "fine", "rejected": "worse"},
    ]
    for compress in (False, True):
        path = _write_jsonl(tmp_path / f"p{compress}.jsonl", rows, compress)
        pairs = load_pairs(path)
        assert [p.id for p in pairs] == [0, 1]
        assert pairs[1].prompt == "Q2" and pairs[1].chosen == "fine" and pairs[1].line == 2


def test_conversational_trl_rows_are_rendered() -> None:
    rows = [
        {
            "prompt": [{"role": "user", "content": "hi"}],
            "chosen": [{"role": "assistant", "content": "hello"}],
            "rejected": [{"role": "assistant", "content": "go away"}],
        }
    ]
    (pair,) = pairs_from_records(rows)
    assert pair.prompt == "\n\nHuman: hi"
    assert pair.chosen == "\n\nAssistant: hello"


def test_explicit_ids_kept_and_duplicates_rejected(tmp_path: Path) -> None:
    rows = [
        {"id": 7, "prompt": "a", "chosen": "b", "rejected": "c"},
        {"id": 7, "prompt": "a", "chosen": "b", "rejected": "c"},
    ]
    path = _write_jsonl(tmp_path / "dup.jsonl", rows)
    with pytest.raises(DataError, match=r"dup.jsonl:2: duplicate id 7 \(first on line 1\)"):
        load_pairs(path)


def test_hh_split() -> None:
    chosen = "\n\nHuman: hi\n\nAssistant: hello\n\nHuman: how?\n\nAssistant: like this"
    rejected = "\n\nHuman: hi\n\nAssistant: hello\n\nHuman: how?\n\nAssistant: no"
    prompt, a, b = split_hh_transcripts(chosen, rejected)
    assert prompt == "\n\nHuman: hi\n\nAssistant: hello\n\nHuman: how?\n\nAssistant:"
    assert (a, b) == ("like this", "no")


@pytest.mark.skipif(not HH_FILE.exists(), reason="shared HH-RLHF file not present")
def test_real_hh_file() -> None:
    pairs = load_pairs(HH_FILE)
    assert len(pairs) == 2312
    assert [p.id for p in pairs] == list(range(2312))
    for pair in pairs:
        assert pair.prompt.endswith("\n\nAssistant:")
        assert pair.chosen != pair.rejected
    # four final responses are empty in this file (the annotator preferred silence): kept
    empty = sum(not p.chosen.strip() for p in pairs) + sum(not p.rejected.strip() for p in pairs)
    assert empty == 4
    # the split is lossless: prompt + response gives back the transcript
    with gzip.open(HH_FILE, "rt") as handle:
        raw = json.loads(handle.readline())
    assert pairs[0].prompt + " " + pairs[0].chosen == raw["chosen"]


@pytest.mark.hostile
@pytest.mark.parametrize(
    ("content", "message"),
    [
        ('{"prompt": "a", "chosen": "b", "rejected": "c"}\nnot json\n', r":2: not valid JSON"),
        ('{"prompt": "a", "chosen": "b"}\n', r":1: missing field 'rejected'"),
        ('{"prompt": "a", "chosen": "  ", "rejected": "c"}\n', r":1: field 'chosen' is empty"),
        ("[1, 2]\n", r":1: expected a JSON object, got list"),
        ('{"prompt": "a", "chosen": 3, "rejected": "c"}\n', r":1: field 'chosen' must be"),
        ('{"id": 1.5, "prompt": "a", "chosen": "b", "rejected": "c"}\n', "'id' must be an int"),
        ('{"id": " ", "prompt": "a", "chosen": "b", "rejected": "c"}\n', "'id' must be an int"),
        (
            '{"id": 1, "prompt": "a", "chosen": "b", "rejected": "c"}\n'
            '{"id": "1", "prompt": "a", "chosen": "b", "rejected": "d"}\n',
            r":2: id '1' is a str but the first row's id is a int",
        ),
        ('{"chosen": "no tags", "rejected": "here"}\n', r":1: no shared 'Assistant:'"),
        ("", r": no preference pairs \(empty input\)"),
        ("\n\n", r": no preference pairs"),
    ],
)
def test_bad_input_names_file_and_line(tmp_path: Path, content: str, message: str) -> None:
    path = tmp_path / "bad.jsonl"
    path.write_text(content)
    with pytest.raises(DataError, match=message) as info:
        load_pairs(path)
    assert str(info.value).startswith(str(path))


def test_missing_file_is_a_data_error(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="cannot read"):
        load_pairs(tmp_path / "absent.jsonl")


def test_pair_store_ids_delta_and_round_trip() -> None:
    store = PairStore((3, 2))
    rng = np.random.default_rng(0)
    ids_a = store.add(
        rng.normal(size=(4, 3, 2)),
        rng.normal(size=(4, 3, 2)),
        np.array([1, 0, 1, 1.0]),
        np.array([False, True, False, False]),
    )
    ids_b = store.add(rng.normal(size=(2, 3, 2)), rng.normal(size=(2, 3, 2)), np.ones(2))
    np.testing.assert_array_equal(ids_a, [0, 1, 2, 3])
    np.testing.assert_array_equal(ids_b, [4, 5])
    store.set_delta(np.array([5, 1]), np.array([0.0, 2.5]))
    assert store.delta[1] == 2.5 and store.delta[5] == 0.0
    assert store.sparsity() == 0.5  # two pairs known, one with delta > 0
    ratios = store.outlier_ratios()
    assert ratios == {"corrupted_among_delta_pos": 1.0, "corrupted_among_delta_zero": 0.0}
    restored = PairStore.from_state_dict(store.state_dict())
    np.testing.assert_array_equal(restored.first, store.first)
    np.testing.assert_array_equal(restored.delta, store.delta)
    assert restored.add(store.first[:1], store.second[:1], np.ones(1))[0] == 6
    with pytest.raises(KeyError, match="not in store"):
        store.positions(np.array([99]))
    with pytest.raises(ValueError, match="shape"):
        store.add(np.zeros((1, 2, 2)), np.zeros((1, 2, 2)), np.ones(1))
    with pytest.raises(ValueError, match=r"labels must lie in \[0, 1\]"):
        store.add(np.zeros((1, 3, 2)), np.zeros((1, 3, 2)), np.array([np.nan]))


def test_tldr_comparisons_with_the_papers_prompt() -> None:
    from r3m.data import pairs_from_records

    record = {
        "info": {"id": "t3_x", "post": "My cat ate my homework.", "title": "help"},
        "summaries": [{"text": "Cat ate homework."}, {"text": " I like turtles"}],
        "choice": 0,
    }
    pair = pairs_from_records([record, {**record, "choice": 1}])[1]
    assert pair.prompt == "POST: My cat ate my homework.\n\nTL;DR:"
    assert pair.chosen == " I like turtles" and pair.rejected == " Cat ate homework."
    with pytest.raises(DataError, match="choice' must be 0 or 1"):
        pairs_from_records([{**record, "choice": 2}], source="f.jsonl")


@pytest.mark.hostile
def test_a_utf8_byte_order_mark_is_accepted(tmp_path: Path) -> None:
    from r3m.data import load_pairs

    path = tmp_path / "bom.jsonl"
    path.write_bytes(b"\xef\xbb\xbf" + b'{"prompt": "p", "chosen": "a", "rejected": "b"}\n')
    (pair,) = load_pairs(path)
    assert (pair.prompt, pair.chosen, pair.rejected) == ("p", "a", "b")


@pytest.mark.hostile
def test_an_empty_prompt_is_valid_trl_data() -> None:
    """TRL's rows may carry ``prompt: ""`` (the context is in the responses); a response may
    not be empty."""
    (pair,) = pairs_from_records([{"prompt": "", "chosen": "yes", "rejected": "no"}])
    assert (pair.prompt, pair.chosen, pair.rejected) == ("", "yes", "no")
    with pytest.raises(DataError, match="field 'chosen' is empty"):
        pairs_from_records([{"prompt": "", "chosen": " ", "rejected": "no"}])
