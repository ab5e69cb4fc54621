"""Preference data: a pair store with stable ids, and loaders for text preference files.

Two shapes of data flow through r3m:

- :class:`PairStore` holds numeric pairs (segments of features for the control pipeline, or
  feature vectors for text rewards): both sides, the label, optionally the ground-truth
  ``corrupted`` flag, and the last learned ``delta`` of every pair, all keyed by a stable
  integer id that is never reused.
- :class:`TextPair` records come from files: JSONL (optionally gzip) in TRL's preference
  format (``prompt``/``chosen``/``rejected``), HH-RLHF transcripts (``chosen``/``rejected``
  full dialogues), or any iterable of such mappings (a Hugging Face ``datasets.Dataset``).

Bad input raises :class:`DataError` whose message starts with ``file:line:``.
"""

from __future__ import annotations

import gzip
import io
import json
import os
import sys
import typing
import zlib
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from r3m.errors import InputError

__all__ = [
    "FORMATS",
    "DataError",
    "PairStore",
    "TextPair",
    "load_pairs",
    "pairs_from_records",
    "read_jsonl",
    "split_hh_transcripts",
]

ASSISTANT_TAG = "\n\nAssistant:"
Format = Literal["auto", "trl", "hh", "tldr"]
FORMATS: tuple[str, ...] = typing.get_args(Format)
"""The ``--format`` choices: auto-detect, TRL prompt/chosen/rejected, HH transcripts, TL;DR."""
TLDR_PROMPT = "POST: {post}\n\nTL;DR:"
"""The paper's summarization prompt."""


class DataError(InputError):
    """Bad preference data; the message names the file and line and what is wrong."""


@dataclass(frozen=True)
class TextPair:
    """One text preference: ``chosen`` was preferred to ``rejected`` after ``prompt``.

    Attributes:
        id: stable integer id (the file's ``id`` field, else the 0-based record index).
        prompt: the shared context (for HH-RLHF, the dialogue up to the final
            ``"\\n\\nAssistant:"`` inclusive).
        chosen: the preferred response.
        rejected: the other response.
        line: 1-based line in the source file (record index + 1 for in-memory data).
    """

    id: int
    prompt: str
    chosen: str
    rejected: str
    line: int


def _open_binary(path: Path) -> io.BufferedReader:
    """One binary stream over ``path`` (``-`` is standard input), gzip-decoded when its first
    bytes are gzip's magic. The magic is peeked from the buffered stream, never by opening
    the path twice, so pipes and process substitution work."""
    raw: Any = sys.stdin.buffer if str(path) == "-" else open(path, "rb")  # noqa: SIM115
    buffered = raw if isinstance(raw, io.BufferedReader) else io.BufferedReader(raw)
    if buffered.peek(2)[:2] == b"\x1f\x8b":
        return io.BufferedReader(gzip.GzipFile(fileobj=buffered, mode="rb"))
    return buffered


class _DuplicateKeyError(ValueError):
    """A JSON object names a key twice (``json`` would keep the last silently)."""


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """``object_pairs_hook`` that refuses a key given twice."""
    record: dict[str, Any] = {}
    for key, value in pairs:
        if key in record:
            raise _DuplicateKeyError(key)
        record[key] = value
    return record


def read_jsonl(path: str | os.PathLike[str]) -> Iterator[tuple[int, dict[str, Any]]]:
    """Yield ``(line_number, object)`` for each non-blank line of a JSONL file (gzip or not;
    ``-`` reads standard input).

    Raises:
        DataError: ``file: cannot read`` for a missing/unreadable file, ``file:line: not
            valid JSON``, ``file:line: not UTF-8``, ``file:line: nested too deeply`` or
            ``file:line: expected a JSON object``, ``file:line: duplicate key``. A UTF-8
            byte-order mark at the start of the file is accepted.
    """
    path = Path(path)
    try:
        handle = _open_binary(path)
    except OSError as err:
        raise DataError(f"{path}: cannot read ({err.strerror or err})") from None
    with handle:
        number = 0
        try:
            for number, raw in enumerate(handle, start=1):
                try:
                    line = raw.decode("utf-8")
                except UnicodeDecodeError as err:
                    raise DataError(
                        f"{path}:{number}: not UTF-8 ({err.reason} at byte {err.start})"
                    ) from None
                if number == 1:
                    line = line.removeprefix("\ufeff")  # a UTF-8 byte-order mark
                if not line.strip():
                    continue
                try:
                    record = json.loads(line, object_pairs_hook=_unique_keys)
                except json.JSONDecodeError as err:
                    raise DataError(f"{path}:{number}: not valid JSON ({err.msg})") from None
                except _DuplicateKeyError as err:
                    raise DataError(
                        f"{path}:{number}: duplicate key {err.args[0]!r} (which one is meant?)"
                    ) from None
                except RecursionError:
                    raise DataError(f"{path}:{number}: JSON nested too deeply") from None
                if not isinstance(record, dict):
                    kind = type(record).__name__
                    raise DataError(f"{path}:{number}: expected a JSON object, got {kind}")
                yield number, record
        except (EOFError, gzip.BadGzipFile, zlib.error) as err:
            raise DataError(f"{path}:{number + 1}: cannot decode gzip ({err})") from None
        except OSError as err:
            raise DataError(f"{path}: cannot read ({err.strerror or err})") from None


def split_hh_transcripts(chosen: str, rejected: str) -> tuple[str, str, str]:
    """Split two HH-RLHF transcripts into the shared prompt and the two final responses.

    The prompt runs up to and including the last ``"\\n\\nAssistant:"`` tag that both
    transcripts share as a common prefix; normally that is the final assistant turn. In the
    few transcripts (5 of 2,312 in harmless-base test) that diverge earlier, the responses
    are the diverging remainders, which may span several turns.

    A final response may be empty: the fields are not (that is checked), but in HH-RLHF
    an annotator sometimes preferred the assistant saying nothing (4 responses of the
    harmless-base test file), which is real data and kept.

    Returns:
        ``(prompt, chosen_response, rejected_response)``, responses stripped of the single
        space after the tag.

    Raises:
        ValueError: if the transcripts share no assistant tag.
    """
    common = os.path.commonprefix([chosen, rejected])  # noqa: RUF071 - strings, not paths
    cut = common.rfind(ASSISTANT_TAG)
    if cut < 0:
        raise InputError(f"no shared {ASSISTANT_TAG.strip()!r} turn in chosen and rejected")
    cut += len(ASSISTANT_TAG)
    return chosen[:cut], chosen[cut:].removeprefix(" "), rejected[cut:].removeprefix(" ")


def _render_messages(value: Any) -> str | None:
    """TRL's conversational format: a list of ``{"role", "content"}`` messages as text."""
    if not isinstance(value, list) or not all(
        isinstance(m, Mapping) and isinstance(m.get("content"), str) for m in value
    ):
        return None
    names = {"user": "Human", "assistant": "Assistant"}
    return "".join(
        f"\n\n{names.get(str(m.get('role')), str(m.get('role')).title())}: {m['content']}"
        for m in value
    )


def _text_field(record: Mapping[str, Any], key: str, where: str) -> str:
    if key not in record:
        present = ", ".join(sorted(record)) or "none"
        raise DataError(f"{where}: missing field {key!r} (fields present: {present})")
    value = record[key]
    if isinstance(value, list):
        for number, message in enumerate(value, start=1):
            if isinstance(message, Mapping) and not (
                isinstance(message.get("role"), str) and message["role"].strip()
            ):
                raise DataError(
                    f"{where}: field {key!r}, message {number}: no 'role' (each message needs "
                    "a role such as user or assistant, and its content)"
                )
    text = value if isinstance(value, str) else _render_messages(value)
    if text is None:
        raise DataError(f"{where}: field {key!r} must be a string or a list of messages")
    if not text.strip():
        raise DataError(f"{where}: field {key!r} is empty")
    return text


def _record_id(record: Mapping[str, Any], index: int, where: str) -> int:
    if "id" not in record:
        return index
    value = record["id"]
    if isinstance(value, bool) or not isinstance(value, int):
        raise DataError(f"{where}: field 'id' must be an integer, got {value!r}")
    return value


def _detect(record: Mapping[str, Any]) -> Format:
    if "summaries" in record and "info" in record:
        return "tldr"
    return "trl" if "prompt" in record else "hh"


def _tldr(record: Mapping[str, Any], where: str) -> tuple[str, str, str]:
    """TL;DR comparisons (``info.post``, two ``summaries[].text``, ``choice``) with the
    paper's prompt ``"POST: {post}\n\nTL;DR:"``."""
    info, summaries, choice = record.get("info"), record.get("summaries"), record.get("choice")
    if not isinstance(info, Mapping) or not isinstance(info.get("post"), str):
        raise DataError(f"{where}: TL;DR record needs info.post (a string)")
    if not isinstance(summaries, list) or len(summaries) != 2:
        raise DataError(f"{where}: TL;DR record needs two summaries")
    if choice not in (0, 1):
        raise DataError(f"{where}: TL;DR field 'choice' must be 0 or 1, got {choice!r}")
    texts = [s.get("text") if isinstance(s, Mapping) else None for s in summaries]
    if not all(isinstance(t, str) and t.strip() for t in texts):
        raise DataError(f"{where}: TL;DR summaries need non-empty 'text'")
    chosen, rejected = str(texts[choice]), str(texts[1 - choice])
    return TLDR_PROMPT.format(post=info["post"]), " " + chosen.strip(), " " + rejected.strip()


def pairs_from_records(
    records: Iterable[tuple[int, Mapping[str, Any]]] | Iterable[Mapping[str, Any]],
    source: str = "<records>",
    fmt: Format = "auto",
) -> list[TextPair]:
    """Turn preference records into :class:`TextPair` s, validating every field.

    Args:
        records: mappings (e.g. rows of a Hugging Face ``Dataset``) or ``(line, mapping)``
            pairs as :func:`read_jsonl` yields.
        source: the name used in error messages.
        fmt: ``"trl"`` (``prompt``/``chosen``/``rejected``), ``"hh"`` (full transcripts in
            ``chosen``/``rejected``), ``"tldr"`` (TL;DR comparisons: ``info.post``,
            ``summaries``, ``choice``; prompt ``"POST: {post}\n\nTL;DR:"``), or ``"auto"``
            (detected from the first record).

    Raises:
        DataError: ``source:line: what is wrong`` for a missing field, empty text, bad or
            duplicate id, or ``source: no preference pairs`` when there are none.
    """
    pairs: list[TextPair] = []
    seen: dict[int, int] = {}
    same: list[int] = []  # lines whose chosen and rejected responses are identical
    for index, item in enumerate(records):
        if isinstance(item, tuple):
            line, record = item
        else:
            line, record = index + 1, item
        where = f"{source}:{line}"
        if fmt == "auto":
            fmt = _detect(record)
        if fmt == "tldr":
            prompt, chosen, rejected = _tldr(record, where)
        elif fmt == "trl":
            prompt = _text_field(record, "prompt", where)
            chosen = _text_field(record, "chosen", where)
            rejected = _text_field(record, "rejected", where)
        else:
            try:
                prompt, chosen, rejected = split_hh_transcripts(
                    _text_field(record, "chosen", where), _text_field(record, "rejected", where)
                )
            except ValueError as err:
                raise DataError(f"{where}: {err}") from None
        if chosen == rejected:
            same.append(line)
        pair_id = _record_id(record, index, where)
        if pair_id in seen:
            raise DataError(f"{where}: duplicate id {pair_id} (first on line {seen[pair_id]})")
        seen[pair_id] = line
        pairs.append(TextPair(pair_id, prompt, chosen, rejected, line))
    if not pairs:
        raise DataError(f"{source}: no preference pairs (empty input)")
    if same:
        raise DataError(
            f"{source}:{same[0]}: chosen and rejected are identical in {len(same)} of "
            f"{len(pairs)} pairs (lines {', '.join(map(str, same[:5]))}"
            f"{', ...' if len(same) > 5 else ''}); such a pair states no preference"
        )
    return pairs


def load_pairs(path: str | os.PathLike[str], fmt: Format = "auto") -> list[TextPair]:
    """Load a preference file: JSONL or JSONL.gz in TRL or HH-RLHF format.

    Raises:
        DataError: see :func:`read_jsonl` and :func:`pairs_from_records`.
    """
    return pairs_from_records(read_jsonl(path), source=str(path), fmt=fmt)


FloatArray = NDArray[np.float64]


class PairStore:
    """Numeric preference pairs keyed by stable integer ids.

    Each pair has two sides of equal shape ``feature_shape`` (for segments
    ``(segment_len, obs_dim + act_dim)``), a label (P(first preferred), in [0, 1]), an
    optional ground-truth ``corrupted`` flag, and the last ``delta`` a reward trainer
    learned for it (NaN until one did). Ids are assigned in order of addition and never
    reused, so a delta stays attached to its pair through every stage and report.
    """

    def __init__(self, feature_shape: tuple[int, ...]) -> None:
        """Create an empty store for sides of shape ``feature_shape``."""
        self.feature_shape = tuple(int(d) for d in feature_shape)
        self.ids = np.zeros(0, dtype=np.int64)
        self.first = np.zeros((0, *self.feature_shape), dtype=np.float32)
        self.second = np.zeros((0, *self.feature_shape), dtype=np.float32)
        self.labels = np.zeros(0, dtype=np.float64)
        self.corrupted = np.zeros(0, dtype=bool)
        self.delta = np.zeros(0, dtype=np.float64)
        self.next_id = 0

    def __len__(self) -> int:
        return int(self.ids.size)

    def add(
        self,
        first: NDArray[np.floating],
        second: NDArray[np.floating],
        labels: NDArray[np.floating],
        corrupted: NDArray[np.bool_] | None = None,
    ) -> NDArray[np.int64]:
        """Append pairs and return their new ids.

        Args:
            first: ``(k, *feature_shape)`` first sides.
            second: ``(k, *feature_shape)`` second sides.
            labels: ``(k,)`` P(first preferred) in [0, 1], no NaN (drop skipped pairs first).
            corrupted: ``(k,)`` ground-truth flags, False where unknown.

        Raises:
            ValueError: on shape mismatch or labels outside [0, 1].
        """
        first = np.asarray(first, dtype=np.float32)
        second = np.asarray(second, dtype=np.float32)
        labels = np.asarray(labels, dtype=np.float64).reshape(-1)
        k = labels.size
        for name, side in (("first", first), ("second", second)):
            if side.shape != (k, *self.feature_shape):
                expected = (k, *self.feature_shape)
                raise ValueError(f"{name} has shape {side.shape}, expected {expected}")
        if not np.all((labels >= 0) & (labels <= 1)):
            raise ValueError("labels must lie in [0, 1] (drop skipped, NaN-labelled pairs)")
        flags = np.zeros(k, bool) if corrupted is None else np.asarray(corrupted, bool)
        if flags.shape != (k,):
            raise ValueError(f"corrupted has shape {flags.shape}, expected {(k,)}")
        new_ids = np.arange(self.next_id, self.next_id + k, dtype=np.int64)
        self.next_id += k
        self.ids = np.concatenate([self.ids, new_ids])
        self.first = np.concatenate([self.first, first])
        self.second = np.concatenate([self.second, second])
        self.labels = np.concatenate([self.labels, labels])
        self.corrupted = np.concatenate([self.corrupted, flags])
        self.delta = np.concatenate([self.delta, np.full(k, np.nan)])
        return new_ids

    def positions(self, ids: NDArray[np.integer]) -> NDArray[np.int64]:
        """Row positions of ``ids`` (ids are increasing, so a binary search finds them).

        Raises:
            KeyError: for an id not in the store.
        """
        ids = np.asarray(ids, dtype=np.int64)
        rows = np.minimum(np.searchsorted(self.ids, ids), max(len(self) - 1, 0))
        found = self.ids[rows] == ids if len(self) else np.zeros(ids.shape, bool)
        if not np.all(found):
            raise KeyError(f"pair ids not in store: {ids[~found][:5].tolist()}")
        return rows.astype(np.int64)

    def set_delta(self, ids: NDArray[np.integer], delta: NDArray[np.floating]) -> None:
        """Record the learned ``delta`` of the given pair ids."""
        self.delta[self.positions(ids)] = np.asarray(delta, dtype=np.float64)

    def sparsity(self) -> float:
        """The paper's sparsity rate: share of pairs with a learned ``delta > 0``."""
        known = ~np.isnan(self.delta)
        return float(np.mean(self.delta[known] > 0)) if known.any() else float("nan")

    def outlier_ratios(self) -> dict[str, float]:
        """Share of truly corrupted labels among pairs with ``delta > 0`` and ``delta = 0``
        (the paper's outlier-ratio figure); NaN for an empty group."""
        from r3m.stats import corruption_split

        return corruption_split(self.delta, self.corrupted).as_row()

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to restore the store exactly (ids, sides, labels, delta)."""
        return {
            "feature_shape": list(self.feature_shape),
            "ids": self.ids,
            "first": self.first,
            "second": self.second,
            "labels": self.labels,
            "corrupted": self.corrupted,
            "delta": self.delta,
            "next_id": self.next_id,
        }

    @classmethod
    def from_state_dict(cls, state: Mapping[str, Any]) -> PairStore:
        """Inverse of :meth:`state_dict`."""
        store = cls(tuple(state["feature_shape"]))
        for key in ("ids", "first", "second", "labels", "corrupted", "delta"):
            setattr(store, key, np.array(state[key]))
        store.next_id = int(state["next_id"])
        return store
