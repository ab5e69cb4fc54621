"""The cleaned data set: the audited records with their top suspects dropped (``drop``) or
their labels flipped (``flip``), in the input's own format (TRL prompt/chosen/rejected,
standard or conversational, HH transcripts or TL;DR comparisons), every column kept and every
row keeping its id (the record's own, else its row index). The suspects are the
``round(SHARE * n)`` pairs of lowest rank (ties in the ranking broken by id), so the same
audit gives the same rows.

Written by the target's suffix, ``.jsonl``, ``.jsonl.gz``, ``.parquet``, or (no suffix) a new
folder in ``datasets``' ``save_to_disk`` layout, with a dataset card ``README.md`` beside the
file (inside the folder): the Hub's YAML front matter (its ``configs`` name the data file, so
``datasets.load_dataset`` on the folder loads it) and the provenance (source and its SHA-256,
r3m version, command and options, pairs removed or flipped, the estimated corruption share
and its caveat). Nothing already there is replaced.
"""

from __future__ import annotations

import gzip
import json
import math
import shutil
from pathlib import Path
from typing import Any

from r3m import __version__
from r3m.data import Records
from r3m.errors import InputError
from r3m.runs import (
    atomic_write_bytes,
    create_file_bytes,
    in_claimed_folder,
    jsonl_text,
    record_output,
)

__all__ = [
    "CARD",
    "check_export",
    "check_share",
    "check_target",
    "clean_rows",
    "dataset_card",
    "write_export",
]

CARD = "README.md"
"""The dataset card's file name (the Hub's)."""
SUFFIXES = (".jsonl", ".jsonl.gz", ".parquet")
"""File targets of an export; a target without a suffix is a ``datasets`` folder."""


def check_share(mode: str, share: float) -> None:
    """Refuse a share outside (0, 0.5].

    Raises:
        InputError: naming the option.
    """
    if isinstance(share, bool) or not isinstance(share, (int, float)):
        raise InputError(f"{mode} must be a number in (0, 0.5], got {share!r}")
    if not (math.isfinite(share) and 0.0 < share <= 0.5):
        raise InputError(f"{mode} must lie in (0, 0.5], got {share}")


def _kind(target: Path) -> str:
    name = target.name.lower()
    for suffix in SUFFIXES:
        if name.endswith(suffix) and len(name) > len(suffix):
            return suffix
    if "." in name.lstrip("."):
        raise InputError(
            f"{target}: write .jsonl, .jsonl.gz, .parquet, or a folder (no suffix) for a "
            "saved data set"
        )
    return "folder"


def card_path(target: Path) -> Path:
    """Where the card of an export to ``target`` goes."""
    return target / CARD if _kind(target) == "folder" else target.parent / CARD


def check_target(target: Path, records: Records | None = None) -> None:
    """Refuse an export target before any work: a suffix r3m cannot write, the input itself,
    or a target or card path that exists.

    Raises:
        InputError: naming the path and what is allowed.
    """
    _kind(target)
    if (
        records is not None
        and records.path is not None
        and target.exists()
        and target.resolve() == records.path.resolve()
    ):
        raise InputError(f"export {target}: is the input; choose another path")
    if target.exists() or target.is_symlink():
        raise InputError(f"export {target}: exists; r3m writes a new file or folder only")
    parent = next(p for p in target.absolute().parents if p.exists() or p.is_symlink())
    if not parent.is_dir():  # found now, not after the audit has run
        raise InputError(f"export {target}: {parent} is not a folder; choose a path under a folder")
    card = card_path(target)
    if card.exists() or card.is_symlink():
        raise InputError(
            f"export {target}: its dataset card {card} exists; export into a folder without "
            f"a {CARD} (for example {target.parent / 'clean' / target.name})"
        )


def check_export(
    data: Path, export: Path | None, drop: float | None, flip: float | None, inject: float
) -> tuple[str, float] | None:
    """Validate ``r3m audit``'s export options before the audit runs; returns ``(mode,
    share)``.

    Raises:
        InputError: a share outside (0, 0.5], both or neither of --drop / --flip with
            --export-clean, an export path equal to the input or already there, or
            --inject-flips with an export (the file would not be the one audited).
    """
    if export is None:
        if drop is not None or flip is not None:
            raise InputError("--drop / --flip go with --export-clean OUT")
        return None
    if (drop is None) == (flip is None):
        raise InputError("--export-clean needs exactly one of --drop SHARE or --flip SHARE")
    mode, share = ("drop", drop) if drop is not None else ("flip", flip)
    assert share is not None
    check_share(f"--{mode}", share)
    if inject:
        raise InputError("--export-clean exports the file as it is; drop --inject-flips")
    if Path(data).exists() and export.exists() and export.resolve() == Path(data).resolve():
        raise InputError(f"--export-clean {export}: is the input file; choose another path")
    check_target(export)
    return mode, share


def _swapped(record: dict[str, Any]) -> dict[str, Any]:
    if "summaries" in record and "choice" in record:  # TL;DR: the choice names the winner
        return {**record, "choice": 1 - int(record["choice"])}
    return {**record, "chosen": record["rejected"], "rejected": record["chosen"]}


def clean_rows(
    records: Records, suspects: list[dict[str, Any]], mode: str, share: float
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The rows kept (dropped pairs left out, flipped pairs swapped) and the rows taken out
    or flipped, with their rank and delta (see the module doc)."""
    if len(records.rows) != len(suspects):
        raise InputError(
            f"{records.name}: {len(records.rows)} records but {len(suspects)} audited pairs"
        )
    order = sorted(suspects, key=lambda row: (row["rank"], str(row["id"])))
    top = {row["id"]: row for row in order[: round(share * len(order))]}
    kept, taken = [], []
    for index, record in enumerate(records.rows):
        pair_id = record.get("id", index)
        row = {**record, "id": pair_id}
        if pair_id in top:
            suspect = top[pair_id]
            taken.append({**row, "r3m_rank": suspect["rank"], "r3m_delta": suspect["delta"]})
            if mode == "flip":
                kept.append(_swapped(row))
        else:
            kept.append(row)
    return kept, taken


def _jsonl(rows: list[dict[str, Any]]) -> bytes:
    return jsonl_text(rows, ensure_ascii=False).encode("utf-8")


def _parquet(rows: list[dict[str, Any]]) -> bytes:
    import pyarrow as pa  # lazy: pyarrow
    import pyarrow.parquet as pq  # lazy: pyarrow

    try:
        table = pa.Table.from_pylist(rows)
    except (pa.ArrowException, TypeError) as err:
        raise InputError(
            f"the cleaned rows do not fit one Parquet schema ({err}); export .jsonl instead"
        ) from None
    buffer = pa.BufferOutputStream()
    pq.write_table(table, buffer)
    return bytes(buffer.getvalue().to_pybytes())


def _save_folder(target: Path, rows: list[dict[str, Any]]) -> None:
    """``rows`` saved with ``save_to_disk`` into the new folder ``target`` (created here, so
    a failure removes only what r3m made); ``load_from_disk`` reads it back."""
    import datasets  # lazy: datasets

    record_output(target)
    target.mkdir(parents=True)  # fails if anything appeared there meanwhile
    try:
        datasets.Dataset.from_list(rows).save_to_disk(str(target))
    except BaseException:
        shutil.rmtree(target)  # the folder r3m just created, nothing else
        raise


def write_export(
    target: Path,
    kept: list[dict[str, Any]],
    taken: list[dict[str, Any]],
    mode: str,
    share: float,
    summary: dict[str, Any],
    provenance: dict[str, Any],
    removed: Path | None,
) -> dict[str, Any]:
    """Write the cleaned rows to ``target``, its card, and ``removed`` (see the module doc)."""
    kind = _kind(target)
    data_files: str | None = None
    if kind == "folder":
        _save_folder(target, kept)
    else:
        data = _parquet(kept) if kind == ".parquet" else _jsonl(kept)
        if kind == ".jsonl.gz":
            data = gzip.compress(data, mtime=0)
        create_file_bytes(target, data)
        data_files = target.name
    card = card_path(target)
    counts = {"rows": len(kept), "dropped" if mode == "drop" else "flipped": len(taken)}
    text = dataset_card(data_files, counts, mode, share, summary, provenance)
    create_file_bytes(card, text.encode("utf-8"))
    written = {**counts, "data": str(target), "card": str(card)}
    if removed is not None:  # r3m's own file in its audit folder is replaced; elsewhere: new only
        write = atomic_write_bytes if in_claimed_folder(removed) else create_file_bytes
        write(removed, _jsonl(taken))
        written["removed"] = str(removed)
    return written


def _yaml_string(text: str) -> str:
    return json.dumps(text, ensure_ascii=False)  # a JSON string is a YAML scalar


def dataset_card(
    data_files: str | None,
    counts: dict[str, int],
    mode: str,
    share: float,
    summary: dict[str, Any],
    provenance: dict[str, Any],
) -> str:
    """The cleaned data set's ``README.md``: Hub YAML front matter (with ``configs`` naming
    ``data_files`` for a file; a ``save_to_disk`` folder has none) and the provenance."""

    source = provenance.get("source", summary["data"])
    done = counts.get("dropped", counts.get("flipped", 0))
    verb = "dropped" if mode == "drop" else "flipped"
    estimate = float(summary["corruption_estimate"])
    command = str(provenance.get("command", "")).replace("|", "\\|")  # inside a table cell
    options = {
        "preset": summary.get("preset"),
        "encoder": provenance.get("encoder"),
        "scorer": summary.get("scorer"),
        **summary["config"],
    }
    lines = [
        "---",
        f"pretty_name: {_yaml_string(Path(str(source)).name + ' (cleaned by r3m)')}",
        "source_datasets:",
        f"- {_yaml_string(str(source))}",
        "tags:",
        "- r3m",
        "- preference-data",
        "- rlhf",
    ]
    if data_files is not None:
        lines += [
            "configs:",
            "- config_name: default",
            "  data_files:",
            "  - split: train",
            f"    path: {_yaml_string(data_files)}",
        ]
    publish = (
        'Load it with `datasets.load_dataset("path/to/this/folder")`; publish the folder, data '
        "and card, with `hf upload you/name path/to/this/folder --repo-type dataset`."
        if data_files is not None
        else 'Load it with `datasets.load_from_disk("path/to/this/folder")`; publish it with '
        '`push_to_hub("you/name")` on what that returns, then this card with '
        '`huggingface_hub.DatasetCard.load("README.md").push_to_hub("you/name")`.'
    )
    lines += [
        "---",
        "",
        f"# {Path(str(source)).name}, cleaned by r3m",
        "",
        f"{counts['rows']} preference pairs: `{source}` audited by "
        f"r3m {__version__}, and the top {share:.0%} of its "
        f"pairs by suspicion ({done} pairs) {verb}. Every row keeps its `id` (the source's own, "
        "else its row index), so each pair can be traced back to the source.",
        "",
        "| | |",
        "|---|---|",
        f"| source | `{source}` ({provenance.get('source_kind', 'file')}) |",
        f"| source SHA-256 | `{provenance.get('sha256', '')}` "
        f"(of {provenance.get('sha256_of', '')}) |",
        f"| r3m version | {__version__} |",
        f"| command | `{command}` |",
        f"| options | `{json.dumps(options, sort_keys=True)}` |",
        f"| audited pairs | {summary['pairs']} |",
        f"| pairs {verb} | {done} (the top {share:.0%} by the audit's rank) |",
        f"| flagged by the audit | {summary['flagged']} ({summary['sparsity']:.1%}) |",
        f"| estimated corruption share | {estimate:.1%} |",
        "",
        "**Caveat.** The estimated corruption share is a fit to the audit's held-out margins, "
        "not a count of wrong labels, and the pairs taken out are suspects, not verified "
        "errors: some of them were labelled correctly and some corrupted pairs remain (how "
        "well the audit ranks swapped labels on real data is measured in r3m's "
        "docs/results/audit.md). Check a sample of the removed pairs before relying on the "
        "cleaned set.",
        "",
        publish,
        "",
    ]
    return "\n".join(lines)
