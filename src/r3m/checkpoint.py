"""Checkpoints that hold data, never code, and that detect a torn write.

A checkpoint is a folder ``root/NAME/`` with three files:

- ``tensors.pt``: a nested dict/list of tensors and plain numbers, written by ``torch.save``
  and read with ``torch.load(weights_only=True)``, which refuses any pickled object other
  than tensors and builtin containers (so a crafted file cannot run code);
- ``state.json``: plain data (ints of any size, floats, strings, lists);
- ``hashes.json``: the SHA-256 of the two files, written last.

``root/latest.json`` names the newest complete checkpoint and the one before it; it is
replaced atomically only after the new checkpoint's hashes are on disk. Loading verifies the
hashes and falls back to the previous checkpoint when the newest is torn; with neither
intact it raises :class:`~r3m.errors.InputError` naming the file.
"""

from __future__ import annotations

import io
import pickle
import re
import shutil
import warnings
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from r3m.errors import InputError
from r3m.runs import (
    atomic_write_bytes,
    atomic_write_json,
    file_sha256,
    no_link_below,
    read_json,
)

__all__ = ["LATEST", "Checkpoint", "latest_stage", "load_checkpoint", "save_checkpoint"]

LATEST = "latest.json"
TENSORS = "tensors.pt"
STATE = "state.json"
HASHES = "hashes.json"
STAGE = re.compile(r"stage-\d{6}")
"""The name of a checkpoint folder r3m writes (``stage-000012``)."""


@dataclass(frozen=True)
class Checkpoint:
    """What :func:`load_checkpoint` returns."""

    name: str
    """The checkpoint folder's name."""
    tensors: dict[str, Any]
    """The tensor tree, as saved."""
    state: dict[str, Any]
    """The plain-data tree, as saved."""
    fell_back: bool = False
    """True when the newest checkpoint was torn and the previous one was loaded."""


def save_checkpoint(
    root: Path, name: str, tensors: dict[str, Any], state: dict[str, Any], stage: int
) -> Path:
    """Write checkpoint ``root/name`` and point ``latest.json`` at it; older checkpoints but
    the previous one are removed: r3m's own ``stage-NNNNNN`` folders under ``root``, never a
    link, never another name (a user's ``stage-mybackup`` stays).

    Raises:
        InputError: ``root`` or the checkpoint is a symbolic link (r3m follows none,
            :func:`r3m.runs.no_link_below`).
    """

    folder = root / name
    no_link_below(root.parent, folder)
    if folder.exists():
        shutil.rmtree(folder)
    buffer = io.BytesIO()
    torch.save(tensors, buffer)
    atomic_write_bytes(folder / TENSORS, buffer.getvalue())
    atomic_write_json(folder / STATE, state)
    hashes = {part: file_sha256(folder / part) for part in (TENSORS, STATE)}
    atomic_write_json(folder / HASHES, hashes)
    pointer = root / LATEST
    previous: str | None = None
    if pointer.exists():
        try:
            previous = str(read_json(pointer, "checkpoint pointer")["folder"])
        except (InputError, KeyError, TypeError):
            previous = None
    if previous == name:  # the same stage saved again
        previous = None
    keep = {name} | ({previous} if previous else set())
    atomic_write_json(pointer, {"folder": name, "previous": previous, "stage": stage})
    for old in root.iterdir():
        mine = STAGE.fullmatch(old.name) and old.is_dir() and not old.is_symlink()
        if mine and old.name not in keep:
            shutil.rmtree(old, ignore_errors=True)
    return folder


def latest_stage(root: Path) -> int | None:
    """The stage ``latest.json`` names, or None when there is no checkpoint yet."""
    pointer = root / LATEST
    if not pointer.exists():
        return None
    data = read_json(pointer, "checkpoint pointer")
    if not isinstance(data, dict) or not isinstance(data.get("stage"), int):
        raise InputError(f"{pointer}: not a checkpoint pointer (needs an integer 'stage')")
    return int(data["stage"])


def _verify(folder: Path) -> str | None:
    """None when the checkpoint is intact, else what is wrong with it."""
    hashes_path = folder / HASHES
    if not hashes_path.is_file():
        return f"{hashes_path}: missing (checkpoint never completed)"
    try:
        hashes = read_json(hashes_path, "checkpoint hashes")
    except InputError as err:
        return str(err)
    for part in (TENSORS, STATE):
        path = folder / part
        if not path.is_file():
            return f"{path}: missing"
        if not isinstance(hashes, dict) or hashes.get(part) != file_sha256(path):
            return f"{path}: content does not match its hash (torn or altered)"
    return None


def _read(folder: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    path = folder / TENSORS
    try:
        with warnings.catch_warnings():  # a file of another pickle protocol is refused below
            warnings.filterwarnings("ignore", "Detected pickle protocol", UserWarning)
            tensors = torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, zipfile.BadZipFile) as err:
        reason = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise InputError(f"{path}: refused, not a tensors-only checkpoint ({reason})") from None
    state = read_json(folder / STATE, "checkpoint state")
    if not isinstance(tensors, dict) or not isinstance(state, dict):
        raise InputError(f"{folder}: checkpoint files do not hold mappings")
    return tensors, state


def load_checkpoint(root: Path) -> Checkpoint:
    """Load the newest intact checkpoint under ``root`` (the previous one if the newest is
    torn).

    Raises:
        InputError: no intact checkpoint, or a file that holds more than tensors and data.
    """
    pointer = root / LATEST
    data = read_json(pointer, "checkpoint pointer")
    if not isinstance(data, dict) or not isinstance(data.get("folder"), str):
        raise InputError(f"{pointer}: not a checkpoint pointer (needs a 'folder' string)")
    candidates = [data["folder"]]
    if isinstance(data.get("previous"), str):
        candidates.append(data["previous"])
    problems = []
    for index, name in enumerate(candidates):
        if Path(name).name != name or not name.startswith("stage-"):
            raise InputError(f"{pointer}: names {name!r}, not a checkpoint folder of this run")
        folder = root / name
        problem = _verify(folder)
        if problem is None:
            tensors, state = _read(folder)
            return Checkpoint(name, tensors, state, fell_back=index > 0)
        problems.append(problem)
    raise InputError(f"no intact checkpoint to resume from: {'; '.join(problems)}")
