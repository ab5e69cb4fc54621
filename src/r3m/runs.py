"""Run folders: ``config.json``, ``metrics.jsonl`` (appended and flushed), atomic writes,
and the rule that r3m never deletes or moves what it did not create.

Every file a run leaves is written to a temporary name in the same folder and renamed into
place, so a killed process never leaves a half-written result behind.

Output folders are claimed with :func:`claim_output` before anything is written. A claimed
folder holds a manifest, ``.r3m-manifest.json``, naming the command that made it and the
entries r3m created in it. A folder that exists and is not an output of the same command is
refused (:class:`~r3m.errors.InputError`) unless ``overwrite`` is given; even then the
entries that were there before are recorded as foreign, and every atomic write into the
folder refuses to replace one of them.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import re
import tempfile
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

from r3m.errors import InputError

__all__ = [
    "LOCK",
    "MANIFEST",
    "TEMP_PREFIX",
    "TIMING",
    "RunClock",
    "RunDir",
    "Timing",
    "append_jsonl",
    "atomic_write_bytes",
    "atomic_write_json",
    "atomic_write_text",
    "claim_locked",
    "claim_output",
    "config_to_dict",
    "default_cache_dir",
    "digest_bytes",
    "file_sha256",
    "jsonl_text",
    "lock_folder",
    "read_json",
    "read_metrics",
    "read_timing",
    "record_output",
    "to_jsonable",
    "write_jsonl",
]


TEMP_PREFIX = ".r3m-tmp-"
"""Prefix of the temporary files of atomic writes; a killed write leaves one, which the next
claim of the same output folder removes (r3m made it)."""

MANIFEST = ".r3m-manifest.json"
"""The file that marks a folder as r3m's output and lists what r3m created in it."""

LOCK = ".r3m-lock"
"""The file in an output folder that r3m locks while one process writes the folder."""

_CLAIMS: dict[Path, dict[str, Any]] = {}
"""Folders claimed by this process: resolved path -> manifest."""


def default_cache_dir() -> Path:
    """r3m's cache (encoder features, models, bench pools): ``$XDG_CACHE_HOME/r3m``
    (default ``~/.cache/r3m``)."""
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "r3m"


def _manifest_path(folder: Path) -> Path:
    return folder / MANIFEST


def read_json(path: str | os.PathLike[str], what: str = "file") -> Any:
    """Parse a JSON file r3m wrote (a state or config file), naming it on failure.

    Raises:
        InputError: ``path: cannot read`` or ``path: torn or invalid JSON (...)``.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"{path}: cannot read this {what} ({err})") from None
    try:
        return json.loads(text)
    except (json.JSONDecodeError, RecursionError) as err:
        raise InputError(f"{path}: torn or invalid JSON in this {what} ({err})") from None


def _read_manifest(folder: Path) -> dict[str, Any] | None:
    path = _manifest_path(folder)
    if not path.is_file():
        return None
    data = read_json(path, "r3m manifest")
    if not isinstance(data, dict) or not isinstance(data.get("command"), str):
        raise InputError(f"{path}: not an r3m manifest (needs a 'command' string)")
    for key in ("files", "foreign"):
        names = data.setdefault(key, [])
        if not isinstance(names, list) or not all(
            isinstance(n, str) and n and "/" not in n and n not in (".", "..") for n in names
        ):
            raise InputError(
                f"{path}: not an r3m manifest ('{key}' must be a list of entry names, got "
                f"{json.dumps(names)[:80]})"
            )
    digests = data.setdefault("digests", {})
    if not isinstance(digests, dict) or not all(
        isinstance(v, list) and all(isinstance(d, str) and _DIGEST.fullmatch(d) for d in v)
        for v in digests.values()
    ):
        raise InputError(
            f"{path}: not an r3m manifest ('digests' must map entry names to lists of "
            f"SIZE:SHA256 strings, got {json.dumps(digests)[:80]})"
        )
    return data


_DIGEST = re.compile(r"[0-9]{1,20}:[0-9a-f]{64}")
"""A file's digest as a manifest records it: its size and the SHA-256 of its last MiB."""

_TAIL = 1 << 20
"""Bytes at the end of a file that its digest hashes (a bounded read, whatever its size)."""


def _tail_digest(data: bytes, size: int) -> str:
    return f"{size}:{hashlib.sha256(data).hexdigest()}"


def digest_bytes(data: bytes) -> str:
    """The digest a manifest records for a file holding ``data``."""
    return _tail_digest(data[-_TAIL:], len(data))


def _digest_file(path: Path, size: int | None = None) -> str | None:
    """The digest of ``path``'s first ``size`` bytes (all of them by default); None when the
    file is shorter or cannot be read."""
    try:
        with open(path, "rb") as handle:
            total = os.fstat(handle.fileno()).st_size
            size = total if size is None else size
            if size > total:
                return None
            start = max(0, size - _TAIL)
            handle.seek(start)
            return _tail_digest(handle.read(size - start), size)
    except OSError:
        return None


def _wrote(path: Path, digests: Sequence[str]) -> bool:
    """Whether the file ``path`` is one r3m recorded: it holds a recorded digest's bytes, or
    begins with them (a log a killed append extended before its digest was recorded)."""
    return any(_digest_file(path, int(d.split(":")[0])) == d for d in digests)


def _unproven(folder: Path, manifest: dict[str, Any]) -> list[str]:
    """The regular files the manifest lists as r3m's whose bytes r3m did not record: changed
    since r3m wrote them, or listed by a manifest r3m did not write."""
    return [
        name
        for name in manifest["files"]
        if name not in (LOCK, MANIFEST)
        and _plain_file(folder / name)
        and not _wrote(folder / name, manifest["digests"].get(name, []))
    ]


def _write_manifest(folder: Path, manifest: dict[str, Any]) -> None:
    text = json.dumps(manifest, indent=2, sort_keys=True) + "\n"
    _atomic_replace(_manifest_path(folder), text.encode("utf-8"))


def claim_output(
    path: str | os.PathLike[str],
    command: str,
    *,
    overwrite: bool = False,
    writes: Sequence[str] = (),
    create: bool = True,
    cache: bool = False,
) -> Path:
    """Make ``path`` an output folder of ``command`` before anything is written to it.

    A missing or empty folder is created and claimed. A folder whose manifest names the
    same ``command`` is taken as it is; ownership is what the manifest records, never
    guessed from the names of the files there. Anything else is refused unless
    ``overwrite``: a file, another command's output, a folder of someone else's files. With
    ``overwrite`` the entries already there are recorded as foreign and never replaced or
    removed.

    Args:
        path: the folder.
        command: the command's name as the manifest records it, e.g. ``"audit"``.
        overwrite: write into a folder that is not this command's output.
        writes: top-level names the command will write; checked against foreign entries
            here, so a conflict is refused before anything is written.
        create: create the folder and write the manifest; ``False`` only checks (call it
            again with ``True`` once the input is validated and results are ready).
        cache: a folder of r3m's cache, whose own files r3m rebuilds whatever their bytes
            are now (an altered cache is rebuilt, not refused).

    Raises:
        InputError: naming the folder and what to do.
    """
    folder = Path(path)
    if folder.exists() and not folder.is_dir():
        raise InputError(f"{folder}: exists and is not a folder; choose another output path")
    if folder.is_symlink() and not folder.exists():
        raise InputError(f"{folder}: a link to nothing; choose another output path")
    entries = sorted(p.name for p in folder.iterdir()) if folder.is_dir() else []
    manifest = _read_manifest(folder) if folder.is_dir() else None
    others = [name for name in entries if name not in (MANIFEST, LOCK)]
    if manifest is not None and manifest["command"] != command:
        if not overwrite:
            raise InputError(
                f"{folder}: holds the output of 'r3m {manifest['command']}', not of "
                f"'r3m {command}'; choose another folder or pass --overwrite"
            )
        manifest = {**manifest, "command": command}
    if manifest is not None:
        unproven = [] if cache else _unproven(folder, manifest)
        if unproven and not overwrite:
            one = len(unproven) == 1
            raise InputError(
                f"{folder}: its manifest lists {', '.join(unproven[:3])}"
                f"{', ...' if len(unproven) > 3 else ''} as r3m's, but "
                f"{'it is' if one else 'they are'} not what r3m wrote (changed since, or the "
                f"manifest is not r3m's); move {'it' if one else 'them'} away, choose another "
                f"folder, or pass --overwrite (r3m then keeps {'it' if one else 'them'} and "
                "never replaces it)"
            )
        recorded = {*manifest["files"], *manifest["foreign"]}
        unrecorded = (  # put here by someone else since (or beside a manifest r3m did not write)
            []
            if cache
            else [n for n in others if n not in recorded and not n.startswith(TEMP_PREFIX)]
        )
        manifest["files"] = [n for n in manifest["files"] if n not in unproven]
        manifest["foreign"] = sorted({*manifest["foreign"], *unproven, *unrecorded})
    if manifest is None:
        if others and not overwrite:
            raise InputError(
                f"{folder}: exists and holds files r3m did not write ({', '.join(others[:3])}"
                f"{', ...' if len(others) > 3 else ''}); choose another folder or pass "
                "--overwrite (r3m then writes beside them and never replaces them)"
            )
        manifest = {"command": command, "files": [], "foreign": others, "digests": {}}
    clash = sorted(set(writes) & set(manifest["foreign"]))
    if clash:
        raise InputError(
            f"{folder}: would replace {', '.join(clash)}, which r3m did not write; "
            "choose another folder"
        )
    if create:
        if entries:  # this command's folder: temporaries left by a killed write are r3m's
            for stray in folder.rglob(f"{TEMP_PREFIX}*"):  # rglob does not enter linked folders
                top = stray.relative_to(folder).parts[0]
                own = stray.parent == folder or top in manifest["files"]  # r3m's temp or folder
                if own and top not in manifest["foreign"] and _plain_file(stray):
                    stray.unlink()
        folder.mkdir(parents=True, exist_ok=True)
        _write_manifest(folder, manifest)
        _CLAIMS[folder.resolve()] = manifest
    return folder


def _plain_file(path: Path) -> bool:
    """A regular file, not a link."""
    return path.is_file() and not path.is_symlink()


def no_link_below(folder: Path, path: Path) -> None:
    """Refuse ``path`` if it or any folder between ``folder`` and it is a symbolic link, so
    that nothing r3m removes or rewrites there lies behind a link out of ``folder``.

    Raises:
        InputError: naming the link.
    """
    current = path
    while current != folder and folder in current.parents:
        if current.is_symlink():
            raise InputError(
                f"{current}: is a symbolic link; r3m does not follow links out of the folders "
                "it writes (remove the link or choose another folder)"
            )
        current = current.parent


def remove_own(path: str | os.PathLike[str]) -> bool:
    """Remove the file ``path`` if r3m wrote it: it lies in a folder this process claimed,
    its top-level entry there is recorded as r3m's (not foreign), and neither it nor a folder
    between the claimed folder and it is a link. Returns whether it was removed; anything
    else is left alone.

    Raises:
        InputError: ``path`` lies behind a link (:func:`no_link_below`).
    """
    path = Path(path).absolute()
    for folder in path.parents:  # as spelled: a link below the claimed folder stays visible
        manifest = _CLAIMS.get(folder.resolve())
        if manifest is None:
            continue
        no_link_below(folder, path)
        top = path.relative_to(folder).parts[0]
        if top in manifest["files"] and top not in manifest["foreign"] and _plain_file(path):
            path.unlink()
            if path.parent == folder and top in manifest["digests"]:
                manifest["digests"] = {k: v for k, v in manifest["digests"].items() if k != top}
                _write_manifest(folder, manifest)
            return True
        return False
    return False


def _guard(path: Path) -> list[Path]:
    """Refuse to replace a foreign entry of a claimed folder; record new entries. Returns
    the claimed folders of which ``path`` is a top-level file (whose manifests record its
    digest)."""
    if not _CLAIMS:
        return []
    target = path.resolve()
    tops = []
    for folder in _claims_holding(target):  # each claimed folder that holds it (they may nest)
        manifest = _CLAIMS[folder]
        top = target.relative_to(folder).parts[0]
        if top in manifest["foreign"]:
            raise InputError(f"{folder / top}: r3m did not write this and will not replace it")
        if top != MANIFEST and top not in manifest["files"]:
            manifest["files"] = sorted([*manifest["files"], top])
            _write_manifest(folder, manifest)
        if target.parent == folder and top not in (MANIFEST, LOCK):
            tops.append(folder)
    return tops


def _record_digests(folders: Sequence[Path], name: str, digests: Sequence[str]) -> None:
    """Record ``digests`` as what r3m wrote to ``name`` in each claimed folder's manifest."""
    for folder in folders:
        manifest = _CLAIMS[folder]
        if manifest["digests"].get(name) != list(digests):
            manifest["digests"] = {**manifest["digests"], name: list(digests)}
            _write_manifest(folder, manifest)


def _digests_now(folders: Sequence[Path], name: str) -> list[str]:
    """What the manifests accept for ``name`` now (the digests recorded before, if any)."""
    return sorted({d for f in folders for d in _CLAIMS[f]["digests"].get(name, [])})


def in_claimed_folder(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` lies in a folder this process claimed as r3m's output (where r3m may
    replace its own files; elsewhere it only creates new ones)."""
    return any(_claims_holding(Path(path).resolve()))


def _claims_holding(target: Path) -> list[Path]:
    """The claimed folders that hold the resolved path ``target``."""
    return [f for f in _CLAIMS if target.parent == f or f in target.parents]


def record_output(path: str | os.PathLike[str]) -> None:
    """Check and record an entry written by other means than r3m's writers (a folder a
    library fills, files a library saved): called before such a write, and again after it
    for a file, whose digest it then records."""
    path = Path(path)
    _record_file(_guard(path), path)


def _record_file(folders: Sequence[Path], path: Path) -> None:
    """Record the bytes ``path`` holds now as r3m's in each of ``folders``' manifests."""
    digest = _digest_file(path) if folders and _plain_file(path) else None
    if digest is not None:
        _record_digests(folders, path.name, [digest])


def file_sha256(path: str | os.PathLike[str]) -> str:
    """Hex SHA-256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file and an atomic rename."""
    path = Path(path)
    folders = _guard(path)
    if not folders:
        return _atomic_replace(path, data)
    new = digest_bytes(data)  # the old bytes or the new ones, whenever this write is killed
    _record_digests(folders, path.name, sorted({*_digests_now(folders, path.name), new}))
    _atomic_replace(path, data)
    _record_digests(folders, path.name, [new])
    return path


def create_file_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to a new file ``path``, never replacing anything there: the bytes go to
    a temporary file that is then hard-linked to ``path``, which fails if ``path`` exists at
    that moment (a file, a folder, a link: nothing is followed), so a file created meanwhile
    by someone else is kept.

    Raises:
        InputError: ``path`` exists.
    """
    path = Path(path)
    tmp = _write_temporary(path, data)
    try:
        try:
            os.link(tmp, path, follow_symlinks=False)
        except FileExistsError:
            raise InputError(
                f"{path}: exists; r3m writes only new files here and will not replace it "
                "(choose another path)"
            ) from None
    finally:
        Path(tmp).unlink(missing_ok=True)
    return path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_MODE = 0o666 & ~_umask()
"""Mode of files r3m writes: what ``open`` would give (mkstemp alone gives 0600)."""


def _write_temporary(path: Path, data: bytes) -> str:
    """``data`` in a new temporary file beside ``path`` (flushed to disk, r3m's file mode);
    returns its name. Removed again if the write fails."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f"{TEMP_PREFIX}{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(tmp, _MODE)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return tmp


def _atomic_replace(path: Path, data: bytes) -> Path:
    tmp = _write_temporary(path, data)
    try:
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


def jsonl_text(rows: Iterable[Mapping[str, Any]], ensure_ascii: bool = True) -> str:
    """``rows`` as JSONL: one strict-JSON object a line (:func:`to_jsonable`), the one place
    r3m turns rows into JSONL."""
    return "".join(json.dumps(to_jsonable(row), ensure_ascii=ensure_ascii) + "\n" for row in rows)


def write_jsonl(
    path: str | os.PathLike[str], rows: Iterable[Mapping[str, Any]], ensure_ascii: bool = True
) -> Path:
    """Write ``rows`` as a JSONL file through a temporary file and an atomic rename."""
    return atomic_write_text(path, jsonl_text(rows, ensure_ascii))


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


def lock_folder(folder: str | os.PathLike[str], what: str) -> IO[str]:
    """Lock ``folder`` for this process: an exclusive ``flock`` on ``folder/.r3m-lock``
    (which holds the holder's pid), held while the returned file stays open, released by
    the kernel when the process ends, however it ends. Two processes writing one run or
    sweep folder would interleave its rows and checkpoints. Where ``fcntl`` is missing
    (Windows) nothing is locked.

    Raises:
        InputError: when another process holds the lock (its pid named).
    """
    path = Path(folder) / LOCK
    record_output(path)
    flags = os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags, _MODE)
    except OSError as err:  # a link (ELOOP), a folder (EISDIR), ...
        what_is = "a symbolic link" if path.is_symlink() else os.strerror(err.errno or 0)
        raise InputError(
            f"{path}: r3m's lock file cannot be opened ({what_is}); r3m does not follow links "
            "or replace what it did not write: remove it or choose another folder"
        ) from None
    handle = os.fdopen(fd, "r+", encoding="utf-8")
    try:
        import fcntl
    except ImportError:
        return handle
    try:
        fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        handle.seek(0)
        holder = handle.read().strip() or "unknown"
        handle.close()
        if holder == str(os.getpid()):
            raise InputError(
                f"{folder}: this process (pid {holder}) is already writing this {what}; "
                "finish or close the first writer before opening another"
            ) from None
        raise InputError(
            f"{folder}: another process (pid {holder}) is writing this {what}; wait for it "
            "to finish or stop it, then run the same command again"
        ) from None
    handle.seek(0)
    handle.truncate()
    handle.write(f"{os.getpid()}\n")
    handle.flush()
    return handle


def claim_locked(
    path: str | os.PathLike[str], command: str, what: str, **claim: Any
) -> tuple[Path, IO[str]]:
    """:func:`claim_output` and :func:`lock_folder` in the order that keeps a refused second
    writer from touching the folder: the claim is checked, the folder locked, and only then
    claimed (claiming clears the temporaries a killed writer left, and a live writer's
    temporaries must stay). Returns the folder and the lock, held while it stays open.

    Raises:
        InputError: as :func:`claim_output`, or when another process holds the lock;
            before anything is written.
    """
    claim_output(path, command, create=False, **claim)
    folder = Path(path)
    folder.mkdir(parents=True, exist_ok=True)
    lock = lock_folder(folder, what)
    try:
        claim_output(folder, command, **claim)
        record_output(folder / LOCK)
    except BaseException:
        lock.close()
        raise
    return folder, lock


def append_jsonl(path: str | os.PathLike[str], *rows: Mapping[str, Any]) -> None:
    """Append JSON rows to a JSONL file and flush them to disk. A line torn by a killed
    writer is ended first, so the rows start a line of their own."""
    path = Path(path)
    folders = _guard(path)
    if folders:  # the rows so far (none for a new file), which a killed append may extend
        _record_digests(folders, path.name, [_digest_file(path) or digest_bytes(b"")])
    torn = False
    if path.exists() and path.stat().st_size > 0:
        with open(path, "rb") as existing:
            existing.seek(-1, os.SEEK_END)
            torn = existing.read(1) != b"\n"
    text = jsonl_text(rows)
    with open(path, "a", encoding="utf-8") as handle:
        handle.write(("\n" if torn else "") + text)
        handle.flush()
        os.fsync(handle.fileno())
    _record_file(folders, path)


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

    def save_config(self, config: Any, name: str = "config.json") -> Path:
        """Write the run's config (``config.json``, or ``name``) atomically."""
        return atomic_write_json(self.path / name, config_to_dict(config))

    def log(self, *rows: Mapping[str, Any]) -> None:
        """Append metrics rows and flush them to disk (one write for all of them)."""
        append_jsonl(self.metrics_path, *rows)

    def metrics(self) -> list[dict[str, Any]]:
        """All rows logged so far."""
        return read_metrics(self.metrics_path)

    def __iter__(self) -> Iterator[Path]:
        return iter(sorted(self.path.iterdir()))


TIMING = "timing.json"
"""The file in a run folder that says how much CPU and wall time the run has taken."""


@dataclasses.dataclass(frozen=True)
class Timing:
    """CPU and wall time a run has taken, summed over the processes that ran it."""

    cpu_seconds: float = 0.0
    """CPU time of the processes, all their threads (``time.process_time``)."""
    wall_seconds: float = 0.0
    """Wall-clock time (``time.monotonic``), waits for a shared CPU included."""
    processes: int = 0
    """How many processes it sums: 1 plus the number of resumes (those since the record
    began, when not ``counted_from_start``)."""
    counted_from_start: bool = True
    """False when a resume started from a checkpoint that held no timing: the time before
    it is missing from the sums."""

    @classmethod
    def from_dict(cls, value: object) -> Timing:
        """Parse a saved record (``asdict`` of one).

        Raises:
            ValueError: for anything else.
        """
        if not isinstance(value, dict):
            raise ValueError(f"not a timing record: {value!r}")
        cpu, wall = float(value["cpu_seconds"]), float(value["wall_seconds"])
        processes, counted = value["processes"], value["counted_from_start"]
        if not (math.isfinite(cpu) and math.isfinite(wall) and cpu >= 0 and wall >= 0):
            raise ValueError(f"timing seconds must be finite and >= 0: {value!r}")
        if not isinstance(processes, int) or processes < 0 or not isinstance(counted, bool):
            raise ValueError(f"not a timing record: {value!r}")
        return cls(cpu, wall, processes, counted)


class RunClock:
    """Times one process's share of a run, on top of what earlier processes recorded.

    Start it when the process takes the run up; :meth:`resume` adds the record of the
    checkpoint it continues from; :meth:`now` is the total so far, to save with each
    checkpoint. Time spent after a killed process's last checkpoint is not counted.
    """

    def __init__(self) -> None:
        """Start the clocks at zero recorded time."""
        self.before = Timing()
        self._cpu, self._wall = time.process_time(), time.monotonic()

    def resume(self, saved: Timing | None) -> None:
        """Continue from ``saved`` (None: a checkpoint written without timing)."""
        self.before = saved if saved is not None else Timing(counted_from_start=False)

    def now(self) -> Timing:
        """The recorded time plus this process's so far."""
        return Timing(
            cpu_seconds=self.before.cpu_seconds + time.process_time() - self._cpu,
            wall_seconds=self.before.wall_seconds + time.monotonic() - self._wall,
            processes=self.before.processes + 1,
            counted_from_start=self.before.counted_from_start,
        )


def read_timing(folder: str | os.PathLike[str]) -> Timing | None:
    """The ``timing.json`` of a run folder; None when it has none.

    Raises:
        InputError: for a file that is not a timing record.
    """
    path = Path(folder) / TIMING
    if not path.exists():
        return None
    try:
        return Timing.from_dict(read_json(path, "timing record"))
    except (KeyError, TypeError, ValueError) as err:
        raise InputError(f"{path}: not a timing record ({err})") from None
