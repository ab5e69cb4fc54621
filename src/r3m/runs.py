"""Run folders: ``config.json``, ``metrics.jsonl`` (appended and flushed), atomic writes.

Every file a run leaves is written to a temporary name in the same folder and renamed into
place, so a killed process never leaves a half-written result behind.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

__all__ = [
    "RunDir",
    "atomic_write_bytes",
    "atomic_write_json",
    "atomic_write_text",
    "config_to_dict",
    "read_metrics",
    "to_jsonable",
]


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file and an atomic rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write UTF-8 ``text`` atomically (see :func:`atomic_write_bytes`)."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def to_jsonable(value: Any) -> Any:
    """Convert dataclasses, numpy scalars/arrays, tuples and paths to JSON types; non-finite
    floats become None so the output is strict JSON."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: to_jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, Mapping):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if hasattr(value, "tolist") and callable(value.tolist):  # numpy arrays and scalars
        return to_jsonable(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def atomic_write_json(path: str | os.PathLike[str], value: Any) -> Path:
    """Write ``value`` as indented strict JSON, atomically."""
    return atomic_write_text(path, json.dumps(to_jsonable(value), indent=2) + "\n")


def config_to_dict(config: Any) -> dict[str, Any]:
    """A dataclass config as a JSON-ready dict, with its class name under ``"_type"``."""
    data = to_jsonable(config)
    assert isinstance(data, dict)
    return {"_type": type(config).__name__, **data}


def read_metrics(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Rows of a ``metrics.jsonl``; a torn last line (killed mid-write) is ignored."""
    rows: list[dict[str, Any]] = []
    path = Path(path)
    if not path.exists():
        return rows
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            break
    return rows


class RunDir:
    """A run folder: ``config.json``, ``metrics.jsonl`` and whatever the run writes."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        """Open (and create) the folder at ``path``."""
        self.path = Path(path)
        self.path.mkdir(parents=True, exist_ok=True)

    @property
    def metrics_path(self) -> Path:
        """``metrics.jsonl`` in the folder."""
        return self.path / "metrics.jsonl"

    def save_config(self, config: Any) -> Path:
        """Write ``config.json`` atomically."""
        return atomic_write_json(self.path / "config.json", config_to_dict(config))

    def log(self, row: Mapping[str, Any]) -> None:
        """Append one metrics row and flush it to disk."""
        with open(self.metrics_path, "a", encoding="utf-8") as handle:
            handle.write(json.dumps(to_jsonable(row)) + "\n")
            handle.flush()
            os.fsync(handle.fileno())

    def metrics(self) -> list[dict[str, Any]]:
        """All rows logged so far."""
        return read_metrics(self.metrics_path)

    def __iter__(self) -> Iterator[Path]:
        return iter(sorted(self.path.iterdir()))
