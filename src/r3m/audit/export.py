"""``r3m audit --export-clean OUT.jsonl``: the audited file with its top suspects dropped
(``--drop SHARE``) or their labels flipped (``--flip SHARE``), in the input's own format (TRL
prompt/chosen/rejected, HH transcripts or TL;DR comparisons), every row keeping its id; the
rows removed or flipped go to the audit folder's ``removed.jsonl`` with their rank and
delta. The suspects are the ``round(SHARE * n)`` pairs of lowest rank in ``suspects.jsonl``
(ties in the ranking are broken by id), so the same audit gives the same rows."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from r3m.data import read_jsonl
from r3m.errors import InputError
from r3m.runs import atomic_write_text

__all__ = ["check_export", "export_clean"]


def check_export(
    data: Path, export: Path | None, drop: float | None, flip: float | None, inject: float
) -> tuple[str, float] | None:
    """Validate the export options before an audit runs; returns ``(mode, share)``.

    Raises:
        InputError: a share outside (0, 0.5], both or neither of --drop / --flip with
            --export-clean, an export path equal to the input or already there, or
            --inject-flips with an export (the file would not be the one audited).
    """
    if export is None:
        if drop is not None or flip is not None:
            raise InputError("--drop / --flip go with --export-clean OUT.jsonl")
        return None
    if (drop is None) == (flip is None):
        raise InputError("--export-clean needs exactly one of --drop SHARE or --flip SHARE")
    mode, share = ("drop", drop) if drop is not None else ("flip", flip)
    assert share is not None
    if not (math.isfinite(share) and 0.0 < share <= 0.5):
        raise InputError(f"--{mode} must lie in (0, 0.5], got {share}")
    if inject:
        raise InputError("--export-clean exports the file as it is; drop --inject-flips")
    if str(data) in ("-", "/dev/stdin"):
        raise InputError("--export-clean rereads the input: give a file, not standard input")
    if str(data) != "-" and Path(data).exists() and export.resolve() == Path(data).resolve():
        raise InputError(f"--export-clean {export}: is the input file; choose another path")
    if export.exists():
        raise InputError(f"--export-clean {export}: exists; r3m writes a new file only")
    return mode, share


def _swapped(record: dict[str, Any]) -> dict[str, Any]:
    if "summaries" in record and "choice" in record:  # TL;DR: the choice names the winner
        return {**record, "choice": 1 - int(record["choice"])}
    return {**record, "chosen": record["rejected"], "rejected": record["chosen"]}


def export_clean(
    data: Path, suspects: list[dict[str, Any]], export: Path, removed: Path, mode: str, share: float
) -> dict[str, int]:
    """Write the cleaned file and ``removed`` (see the module doc); returns the counts."""
    records = [record for _, record in read_jsonl(data)]
    if len(records) != len(suspects):
        raise InputError(f"{data}: changed since the audit ({len(records)} vs {len(suspects)})")
    order = sorted(suspects, key=lambda row: (row["rank"], row["id"]))
    top = {row["id"]: row for row in order[: round(share * len(order))]}
    kept, taken = [], []
    for index, record in enumerate(records):
        pair_id = record.get("id", index)
        row = {**record, "id": pair_id}
        if pair_id in top:
            suspect = top[pair_id]
            taken.append({**row, "r3m_rank": suspect["rank"], "r3m_delta": suspect["delta"]})
            if mode == "flip":
                kept.append(_swapped(row))
        else:
            kept.append(row)
    atomic_write_text(removed, "".join(json.dumps(r, ensure_ascii=False) + "\n" for r in taken))
    atomic_write_text(export, "".join(json.dumps(r, ensure_ascii=False) + "\n" for r in kept))
    return {"rows": len(kept), "dropped" if mode == "drop" else "flipped": len(taken)}
