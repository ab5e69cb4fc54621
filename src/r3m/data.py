"""Preference data: a pair store with stable ids, and loaders for text preference files.

Two shapes of data flow through r3m:

- :class:`PairStore` holds numeric pairs (segments of features for the control pipeline, or
  feature vectors for text rewards): both sides, the label, optionally the ground-truth
  ``corrupted`` flag, and the last learned ``delta`` of every pair, all keyed by a stable
  integer id that is never reused.
- :class:`TextPair` records come from a *source* (:func:`load_records`): a JSONL(.gz) file,
  a Parquet file, a ``datasets`` folder (``save_to_disk``), a folder of data files or a Hub
  id (both through ``datasets.load_dataset``; offline from its cache), or from Python a
  ``datasets.Dataset``, a pandas DataFrame or a list of dicts. Records are in TRL's
  preference format (``prompt``/``chosen``/``rejected``, standard or conversational),
  HH-RLHF transcripts (``chosen``/``rejected`` full dialogues: TRL's implicit prompt) or
  TL;DR comparisons; every other column is kept in :attr:`Records.rows`.

Bad input raises :class:`DataError` whose message starts with ``file:line:`` (JSONL) or
``source, row N:`` (tables).
"""

from __future__ import annotations

import gzip
import hashlib
import io
import json
import os
import re
import stat
import sys
import typing
import zlib
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from r3m.errors import InputError, first_line
from r3m.runs import file_sha256
from r3m.stats import corruption_split

__all__ = [
    "FORMATS",
    "SOURCE_HELP",
    "DataError",
    "PairStore",
    "Records",
    "TextPair",
    "id_order",
    "load_pairs",
    "load_records",
    "pairs_from_records",
    "read_jsonl",
    "split_hh_transcripts",
]

ASSISTANT_TAG = "\n\nAssistant:"
Format = Literal["auto", "trl", "hh", "tldr"]
FORMATS: tuple[str, ...] = typing.get_args(Format)
"""The ``--format`` choices: auto-detect, TRL prompt/chosen/rejected, HH transcripts, TL;DR."""
SOURCE_HELP = (
    "preferences: JSONL(.gz), Parquet, a datasets folder, or a Hub id (NAME[:SPLIT], offline "
    "from the datasets cache)"
)
"""What a command's preference-data argument accepts (:func:`load_records`), in its help."""
TLDR_PROMPT = "POST: {post}\n\nTL;DR:"
"""The paper's summarization prompt."""


class DataError(InputError):
    """Bad preference data; the message names the file and line and what is wrong."""


@dataclass(frozen=True)
class TextPair:
    """One text preference: ``chosen`` was preferred to ``rejected`` after ``prompt``.

    Attributes:
        id: stable id: the record's ``id`` field (an integer or a string), else its 0-based
            index in the source.
        prompt: the shared context (for HH-RLHF, the dialogue up to the final
            ``"\\n\\nAssistant:"`` inclusive).
        chosen: the preferred response.
        rejected: the other response.
        line: 1-based line of a JSONL file, else the record's 1-based row.
    """

    id: int | str
    prompt: str
    chosen: str
    rejected: str
    line: int


def _is_device(path: Path) -> bool:
    """A character or block device (``/dev/zero``): never a data file, and endless."""

    mode = path.stat().st_mode
    return stat.S_ISCHR(mode) or stat.S_ISBLK(mode)


def _open_binary(path: Path) -> io.BufferedReader:
    """One binary stream over ``path`` (``-`` is standard input), gzip-decoded when its first
    bytes are gzip's magic. The magic is peeked from the buffered stream, never by opening
    the path twice, so pipes and process substitution work."""
    if str(path) == "-" and sys.stdin is None:  # started with stdin closed (`r3m ... <&-`)
        raise DataError("-: standard input is closed; give the data as a file path")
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


def _text_field(record: Mapping[str, Any], key: str, where: str, allow_empty: bool = False) -> str:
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
    if not text.strip() and not allow_empty:
        raise DataError(f"{where}: field {key!r} is empty")
    try:
        text.encode("utf-8")
    except UnicodeEncodeError as err:  # JSON's "\\ud800" escapes decode to lone surrogates
        raise DataError(
            f"{where}: field {key!r} holds {text[err.start]!r} at character {err.start}, a "
            "lone surrogate that is not Unicode text (re-encode the file as UTF-8)"
        ) from None
    return text


def id_order(value: int | str) -> tuple[int, int, str]:
    """A sort key for pair ids: integers in numeric order, then strings (a data set's ids
    are all one or the other)."""
    return (0, value, "") if isinstance(value, int) else (1, 0, value)


def _record_id(record: Mapping[str, Any], index: int, where: str) -> int | str:
    if "id" not in record:
        return index
    value = record["id"]
    if isinstance(value, str) and value.strip():
        return value
    if isinstance(value, bool) or not isinstance(value, int):
        raise DataError(f"{where}: field 'id' must be an integer or a string, got {value!r}")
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
    unit: Literal["line", "row"] = "line",
) -> list[TextPair]:
    """Turn preference records into :class:`TextPair` s, validating every field.

    Args:
        records: mappings (e.g. rows of a Hugging Face ``Dataset``) or ``(line, mapping)``
            pairs as :func:`read_jsonl` yields.
        source: the name used in error messages.
        unit: how messages name a record: ``source:LINE`` (a JSONL file) or ``source, row
            N`` (a table: Parquet, a data set, records in memory).
        fmt: ``"trl"`` (``prompt``/``chosen``/``rejected``), ``"hh"`` (full transcripts in
            ``chosen``/``rejected``), ``"tldr"`` (TL;DR comparisons: ``info.post``,
            ``summaries``, ``choice``; prompt ``"POST: {post}\n\nTL;DR:"``), or ``"auto"``
            (detected from the first record).

    Raises:
        DataError: ``source:line: what is wrong`` for a missing field, empty text, bad or
            duplicate id, or ``source: no preference pairs`` when there are none.
    """
    pairs: list[TextPair] = []
    seen: dict[int | str, int] = {}
    same: list[int] = []  # lines whose chosen and rejected responses are identical
    for index, item in enumerate(records):
        if isinstance(item, tuple):
            line, record = item
        else:
            line, record = index + 1, item
        where = f"{source}:{line}" if unit == "line" else f"{source}, row {line}"
        if fmt == "auto":
            fmt = _detect(record)
        if fmt == "tldr":
            prompt, chosen, rejected = _tldr(record, where)
        elif fmt == "trl":
            prompt = _text_field(record, "prompt", where, allow_empty=True)  # TRL allows ""
            chosen = _text_field(record, "chosen", where)
            rejected = _text_field(record, "rejected", where)
        else:
            both = _text_field(record, "chosen", where), _text_field(record, "rejected", where)
            try:
                prompt, chosen, rejected = split_hh_transcripts(*both)
            except ValueError as err:
                raise DataError(f"{where}: {err}") from None
        if chosen == rejected:
            same.append(line)
        pair_id = _record_id(record, index, where)
        if pairs and type(pair_id) is not type(pairs[0].id):
            raise DataError(
                f"{where}: id {pair_id!r} is a {type(pair_id).__name__} but the first row's id "
                f"is a {type(pairs[0].id).__name__}; give every id as an integer or every id "
                "as a string"
            )
        if pair_id in seen:
            raise DataError(f"{where}: duplicate id {pair_id!r} (first on {unit} {seen[pair_id]})")
        seen[pair_id] = line
        pairs.append(TextPair(pair_id, prompt, chosen, rejected, line))
    if not pairs:
        raise DataError(f"{source}: no preference pairs (empty input)")
    if same:
        first = f"{source}:{same[0]}" if unit == "line" else f"{source}, row {same[0]}"
        raise DataError(
            f"{first}: chosen and rejected are identical in {len(same)} of "
            f"{len(pairs)} pairs ({unit}s {', '.join(map(str, same[:5]))}"
            f"{', ...' if len(same) > 5 else ''}); such a pair states no preference"
        )
    return pairs


def load_pairs(source: Any, fmt: Format = "auto", split: str | None = None) -> list[TextPair]:
    """Load preference pairs from any source :func:`load_records` reads.

    Raises:
        DataError: see :func:`load_records` and :func:`pairs_from_records`.
    """
    return load_records(source, split).pairs(fmt)


@dataclass(frozen=True)
class Records:
    """The records of a preference source, as read, every column kept.

    Attributes:
        name: the source as messages name it (a path, a Hub id, ``<Dataset>``).
        rows: the records, plain Python values (ids as given).
        lines: each record's 1-based line (JSONL) or row (tables).
        kind: ``jsonl``, ``parquet``, ``datasets`` (a saved ``Dataset``), ``load_dataset``
            (a folder of data files or a Hub id) or ``memory``.
        path: the file or folder read, when there is one.
    """

    name: str
    rows: list[dict[str, Any]]
    lines: list[int]
    kind: str
    path: Path | None = None

    @property
    def unit(self) -> Literal["line", "row"]:
        """How messages name one record: JSONL by line, tables by row."""
        return "line" if self.kind == "jsonl" else "row"

    def sha256(self) -> tuple[str, str]:
        """A SHA-256 of what was read and what it is of: a file's bytes, else the records as
        canonical JSON lines (keys sorted)."""
        if self.path is not None and self.path.is_file():
            return file_sha256(self.path), "the file's bytes"
        digest = hashlib.sha256()
        for row in self.rows:
            text = json.dumps(row, sort_keys=True, ensure_ascii=False, default=str)
            digest.update(text.encode("utf-8") + b"\n")
        return digest.hexdigest(), "the records as JSON lines with sorted keys"

    def pairs(self, fmt: Format = "auto") -> list[TextPair]:
        """The records as validated :class:`TextPair` s (see :func:`pairs_from_records`)."""
        return pairs_from_records(
            zip(self.lines, self.rows, strict=True), source=self.name, fmt=fmt, unit=self.unit
        )


_HUB_ID = re.compile(r"^[A-Za-z0-9][\w.-]*/[\w.-]+$")
"""What a Hub data set id looks like: ``owner/name``."""


def _name_and_split(text: str, split: str | None) -> tuple[str, str | None]:
    """``NAME:SPLIT`` (a Hub id or folder with a split) into its parts, unless ``text`` is a
    path as it stands."""
    base, colon, tail = text.rpartition(":")
    if colon and base and tail and not Path(text).exists() and "/" not in tail:
        if split is not None and split != tail:
            raise DataError(f"{text}: names split {tail!r} but split {split!r} was given")
        return base, tail
    return text, split


def _choose_split(data: Any, name: str, split: str | None) -> Any:
    """One split of a ``DatasetDict``: the one asked for, else ``train``, else the only one."""
    splits = list(data)
    if split is None:
        if "train" in data or len(splits) == 1:
            split = "train" if "train" in data else splits[0]
        else:
            raise DataError(f"{name}: has splits {', '.join(splits)}; name one as {name}:SPLIT")
    if split not in data:
        raise DataError(f"{name}: no split {split!r} (splits: {', '.join(splits)})")
    return data[split]


def _table_rows(table: Any) -> list[dict[str, Any]]:
    """A pyarrow table's rows as plain Python dicts (numpy scalars never reach the parser)."""
    return list(table.to_pylist())


def _from_dataset(data: Any, name: str, split: str | None, kind: str, path: Path | None) -> Records:
    import datasets  # lazy: datasets

    if isinstance(data, datasets.DatasetDict):
        data = _choose_split(data, name, split)
    elif not isinstance(data, datasets.Dataset):
        raise DataError(f"{name}: a {type(data).__name__}; give a Dataset or a DatasetDict")
    elif split is not None and str(data.split) != split:
        raise DataError(f"{name}: is one split ({data.split}); it has no split {split!r}")
    rows = data.to_list()  # plain Python values, in the data set's order (its indices applied)
    return Records(name, rows, list(range(1, len(rows) + 1)), kind, path)


def _read_parquet(path: Path) -> Records:
    import pyarrow as pa  # lazy: pyarrow
    import pyarrow.parquet as pq  # lazy: pyarrow

    try:
        table = pq.read_table(path)
    except (pa.ArrowException, OSError) as err:
        first = first_line(err)
        raise DataError(f"{path}: cannot read as Parquet ({first})") from None
    rows = _table_rows(table)
    return Records(str(path), rows, list(range(1, len(rows) + 1)), "parquet", path)


def _load_dataset(name: str, split: str | None, path: Path | None) -> Records:
    """A folder of data files or a Hub id through ``datasets.load_dataset`` (offline, with
    ``HF_DATASETS_OFFLINE=1``, from the datasets cache)."""
    import datasets  # lazy: datasets
    from datasets.utils import logging as datasets_logging  # lazy: datasets

    quiet = path is not None and datasets_logging.is_progress_bar_enabled()
    if quiet:  # a local folder loads in moments: no bars (a Hub download keeps its own)
        datasets_logging.disable_progress_bar()
    try:
        loaded = datasets.load_dataset(name)
    except Exception as err:
        first = first_line(err)
        what = "a folder" if path is not None else "a file or folder here, nor a Hub data set"
        raise DataError(
            f"{name}: not {what} that datasets.load_dataset can load ({type(err).__name__}: "
            f"{first})"
        ) from None
    finally:
        if quiet:
            datasets_logging.enable_progress_bar()
    return _from_dataset(loaded, name, split, "load_dataset", path)


def _read_folder(path: Path, split: str | None) -> Records:
    """A folder: a saved ``Dataset``/``DatasetDict`` (``save_to_disk``), else data files."""
    import datasets  # lazy: datasets

    if (path / "dataset_dict.json").is_file() or (path / "state.json").is_file():
        try:
            loaded = datasets.load_from_disk(str(path))
        except Exception as err:
            first = first_line(err)
            raise DataError(f"{path}: cannot read the saved data set ({first})") from None
        return _from_dataset(loaded, str(path), split, "datasets", path)
    return _load_dataset(str(path), split, path)


def load_records(source: Any, split: str | None = None) -> Records:
    """Read a preference source's records (see the module doc), every column kept.

    Args:
        source: a path (``-`` is standard input, JSONL), ``NAME`` or ``NAME:SPLIT`` for a
            folder or Hub id, a ``datasets.Dataset``/``DatasetDict``, a pandas DataFrame or
            a list of dicts.
        split: the split of a multi-split source; default ``train``, else its only split.

    Raises:
        DataError: one line naming the source (and line or row) and what is wrong.
    """
    if isinstance(source, (str, os.PathLike)):
        text, split = _name_and_split(os.fspath(source), split)
        path = Path(text)
        if text != "-" and path.is_dir():
            return _read_folder(path, split)
        if text != "-" and path.exists():
            if path.name.lower().endswith(".parquet"):
                return _read_parquet(path)
        elif text != "-" and _HUB_ID.match(text) and not text.startswith((".", "/")):
            return _load_dataset(text, split, None)
        if split is not None:
            raise DataError(f"{text}: a JSONL file has no split {split!r}")
        if text != "-" and path.exists() and _is_device(path):
            raise DataError(f"{text}: is a device, not a data file")
        lines, rows = [], []
        for line, record in read_jsonl(path):
            lines.append(line)
            rows.append(record)
        return Records(text, rows, lines, "jsonl", None if text == "-" else path)
    return _from_memory(source, split)


def _from_memory(source: Any, split: str | None) -> Records:
    """A ``datasets`` object, a pandas DataFrame or a list of dicts."""
    kind = type(source).__module__.split(".")[0]
    if kind == "datasets":
        return _from_dataset(source, f"<{type(source).__name__}>", split, "memory", None)
    if kind == "pandas":
        import pyarrow as pa  # lazy: pyarrow

        rows = _table_rows(pa.Table.from_pandas(source, preserve_index=False))
        return Records("<DataFrame>", rows, list(range(1, len(rows) + 1)), "memory")
    if isinstance(source, (list, tuple)):
        rows = []
        for number, record in enumerate(source, start=1):
            if not isinstance(record, Mapping):
                kind_name = type(record).__name__
                raise DataError(f"<records>, row {number}: expected a dict, got {kind_name}")
            rows.append(dict(record))
        return Records("<records>", rows, list(range(1, len(rows) + 1)), "memory")
    raise DataError(
        f"cannot read preference data from a {type(source).__name__}: give a path, a Hub id, "
        "a datasets.Dataset, a pandas DataFrame or a list of dicts"
    )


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
