"""Output folders: r3m never deletes or moves what it did not create (claim_output, the
manifest, the write guard), atomic writes leave no temporary behind, pipes are read once."""

from __future__ import annotations

import dataclasses
import gzip
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from r3m.errors import InputError
from r3m.runs import (
    _CLAIMS,
    MANIFEST,
    TEMP_PREFIX,
    TIMING,
    RunClock,
    Timing,
    append_jsonl,
    atomic_write_bytes,
    atomic_write_json,
    atomic_write_text,
    claim_output,
    digest_bytes,
    read_timing,
)


@pytest.fixture(autouse=True)
def _forget_claims() -> None:
    _CLAIMS.clear()


def _manifest(folder: Path) -> dict[str, object]:
    return json.loads((folder / MANIFEST).read_text())


def test_new_and_empty_folders_are_claimed(tmp_path: Path) -> None:
    claim_output(tmp_path / "new", "audit")
    assert _manifest(tmp_path / "new") == {
        "command": "audit", "files": [], "foreign": [], "digests": {}
    }  # fmt: skip
    (tmp_path / "empty").mkdir()
    claim_output(tmp_path / "empty", "audit")
    atomic_write_text(tmp_path / "empty" / "report.md", "x")
    assert _manifest(tmp_path / "empty")["files"] == ["report.md"]


@pytest.mark.hostile
def test_a_manifest_is_trusted_only_for_the_bytes_r3m_wrote(tmp_path: Path) -> None:
    """A forged manifest listing the user's file, or r3m's file edited since, is refused (or,
    with overwrite, the file becomes foreign and is never replaced); r3m's own files, whole
    or appended, are taken back, also after a write killed between the bytes and the
    manifest."""
    out = tmp_path / "run"
    claim_output(out, "bandit")
    atomic_write_text(out / "table.md", "r3m's table\n")
    append_jsonl(out / "metrics.jsonl", {"a": 1})
    append_jsonl(out / "metrics.jsonl", {"a": 2})
    recorded = _manifest(out)["digests"]
    assert set(recorded) == {"table.md", "metrics.jsonl"}  # type: ignore[arg-type]
    _CLAIMS.clear()
    claim_output(out, "bandit")  # r3m's files as r3m wrote them: taken back
    _CLAIMS.clear()
    with open(out / "metrics.jsonl", "a") as log:  # a killed append: rows after the recorded
        log.write('{"a": 3}\n')
    claim_output(out, "bandit")
    _CLAIMS.clear()
    (out / "table.md").write_text("edited by hand\n")
    with pytest.raises(InputError, match=r"lists table.md as r3m's, but it is not what r3m wrote"):
        claim_output(out, "bandit")
    forged = tmp_path / "forged"
    forged.mkdir()
    (forged / "results.csv").write_text("the user's\n")
    (forged / MANIFEST).write_text(json.dumps({"command": "bandit", "files": ["results.csv"]}))
    with pytest.raises(InputError, match=r"lists results\.csv as r3m's"):
        claim_output(forged, "bandit")
    claim_output(forged, "bandit", overwrite=True)
    assert _manifest(forged)["foreign"] == ["results.csv"]
    with pytest.raises(InputError, match="r3m did not write this and will not replace it"):
        atomic_write_text(forged / "results.csv", "r3m's\n")
    assert (forged / "results.csv").read_text() == "the user's\n"
    for bad in ({"digests": []}, {"digests": {"results.csv": ["12:abc"]}}):
        (forged / MANIFEST).write_text(json.dumps({"command": "bandit", **bad}))
        with pytest.raises(InputError, match="'digests' must map entry names"):
            claim_output(forged, "bandit")


@pytest.mark.hostile
def test_a_replace_killed_before_its_manifest_keeps_the_file_r3ms(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Between the rename and the manifest's update the file is the new bytes, which the
    manifest already accepts beside the old ones."""
    import r3m.runs as runs

    out = tmp_path / "run"
    claim_output(out, "bandit")
    atomic_write_text(out / "table.md", "old\n")
    real = runs._record_digests
    calls: list[int] = []

    def killed_after_the_rename(folders: object, name: str, digests: object) -> None:
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt  # the process dies here
        real(folders, name, digests)  # type: ignore[arg-type]

    monkeypatch.setattr(runs, "_record_digests", killed_after_the_rename)
    with pytest.raises(KeyboardInterrupt):
        atomic_write_text(out / "table.md", "new\n")
    monkeypatch.undo()
    assert (out / "table.md").read_text() == "new\n"
    _CLAIMS.clear()
    claim_output(out, "bandit")  # still r3m's
    atomic_write_text(out / "table.md", "newer\n")
    assert _manifest(out)["digests"]["table.md"] == [digest_bytes(b"newer\n")]  # type: ignore[index]


def test_check_only_creates_nothing(tmp_path: Path) -> None:
    claim_output(tmp_path / "later", "audit", create=False)
    assert not (tmp_path / "later").exists()


@pytest.mark.hostile
def test_same_command_reuses_other_command_and_foreign_folders_refused(tmp_path: Path) -> None:
    out = tmp_path / "out"
    claim_output(out, "audit")
    atomic_write_text(out / "report.md", "old")
    claim_output(out, "audit")
    atomic_write_text(out / "report.md", "new")
    assert (out / "report.md").read_text() == "new"
    with pytest.raises(InputError, match="holds the output of 'r3m audit'"):
        claim_output(out, "bandit")
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "thesis.tex").write_text("years of work")
    with pytest.raises(InputError, match=r"holds files r3m did not write \(thesis.tex\)"):
        claim_output(mine, "audit")
    assert sorted(p.name for p in mine.iterdir()) == ["thesis.tex"]


@pytest.mark.hostile
def test_overwrite_writes_beside_foreign_files_and_never_replaces_them(tmp_path: Path) -> None:
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "report.md").write_text("my notes")
    (mine / "data").mkdir()
    (mine / "data" / "x.csv").write_text("1")
    with pytest.raises(InputError, match=r"would replace report\.md"):
        claim_output(mine, "audit", overwrite=True, writes=("report.md",))
    claim_output(mine, "audit", overwrite=True, writes=("summary.json",))
    assert _manifest(mine)["foreign"] == ["data", "report.md"]
    atomic_write_text(mine / "summary.json", "{}")
    with pytest.raises(InputError, match="r3m did not write this"):
        atomic_write_text(mine / "report.md", "replaced")
    with pytest.raises(InputError, match="r3m did not write this"):
        atomic_write_bytes(mine / "data" / "x.csv", b"2")
    assert (mine / "report.md").read_text() == "my notes"
    assert (mine / "data" / "x.csv").read_text() == "1"
    _CLAIMS.clear()  # a later command in another process keeps the foreign list
    claim_output(mine, "audit")
    with pytest.raises(InputError, match="r3m did not write this"):
        atomic_write_text(mine / "report.md", "replaced")


@pytest.mark.hostile
def test_ownership_is_never_guessed_from_file_names(tmp_path: Path) -> None:
    """A folder without a manifest that holds a command's usual names (the user's
    results.json) is someone else's: refused, and with --overwrite those names are foreign."""
    old = tmp_path / "old"
    old.mkdir()
    (old / "results.json").write_text("{}")
    with pytest.raises(InputError, match="holds files r3m did not write"):
        claim_output(old, "bandit", writes=("results.json",))
    with pytest.raises(InputError, match=r"would replace results\.json"):
        claim_output(old, "bandit", overwrite=True, writes=("results.json",))
    assert (old / "results.json").read_text() == "{}" and not (old / MANIFEST).exists()
    (tmp_path / "f").write_text("x")
    with pytest.raises(InputError, match="exists and is not a folder"):
        claim_output(tmp_path / "f", "audit")


@pytest.mark.hostile
def test_stray_temporaries_of_a_killed_write_are_removed_on_the_next_claim(
    tmp_path: Path,
) -> None:
    out = tmp_path / "out"
    claim_output(out, "control")
    atomic_write_text(out / "checkpoints" / "latest.json", "{}")  # r3m's folder
    stray = out / "checkpoints" / f"{TEMP_PREFIX}tensors.pt.abc123"
    stray.write_bytes(b"half")
    top = out / f"{TEMP_PREFIX}summary.json.x1"
    top.write_bytes(b"half")
    (out / "sub").mkdir()  # the user's, made after the claim: not r3m's to clean
    keep = out / "sub" / f"{TEMP_PREFIX}keep"
    keep.write_bytes(b"the user's")
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / f"{TEMP_PREFIX}precious").write_bytes(b"the user's")
    (out / "checkpoints" / "linked").symlink_to(outside)  # never descended into
    claim_output(out, "control")
    assert not stray.exists() and not top.exists()
    assert keep.read_bytes() == b"the user's"
    assert (outside / f"{TEMP_PREFIX}precious").read_bytes() == b"the user's"


@pytest.mark.hostile
def test_remove_own_removes_only_what_r3m_wrote(tmp_path: Path) -> None:
    from r3m.runs import remove_own

    out = tmp_path / "out"
    out.mkdir()
    (out / "metrics.jsonl").write_text("the user's")
    claim_output(out, "bandit", overwrite=True)  # metrics.jsonl is foreign now
    assert not remove_own(out / "metrics.jsonl")
    assert (out / "metrics.jsonl").read_text() == "the user's"
    atomic_write_text(out / "mine.json", "{}")
    assert remove_own(out / "mine.json") and not (out / "mine.json").exists()
    assert not remove_own(tmp_path / "elsewhere.txt")  # not in a claimed folder
    (tmp_path / "target").mkdir()
    (tmp_path / "target" / "f.txt").write_text("the user's")
    atomic_write_text(out / "sub" / "x.txt", "r3m's")
    shutil.rmtree(out / "sub")
    (out / "sub").symlink_to(tmp_path / "target")
    with pytest.raises(InputError, match="is a symbolic link"):
        remove_own(out / "sub" / "f.txt")
    assert (tmp_path / "target" / "f.txt").read_text() == "the user's"


@pytest.mark.hostile
def test_checkpoints_never_follow_a_link_or_remove_a_user_folder(tmp_path: Path) -> None:
    from r3m.checkpoint import save_checkpoint

    root = tmp_path / "run" / "checkpoints"
    backup = root / "stage-mybackup"
    backup.mkdir(parents=True)
    (backup / "notes.txt").write_text("the user's")
    for stage in range(1, 4):
        save_checkpoint(root, f"stage-{stage:06d}", {}, {"stage": stage}, stage)
    assert sorted(p.name for p in root.iterdir() if p.is_dir()) == [
        "stage-000002", "stage-000003", "stage-mybackup",
    ]  # fmt: skip
    outside = tmp_path / "outside"
    (outside / "stage-000001").mkdir(parents=True)
    linked = tmp_path / "run2" / "checkpoints"
    linked.parent.mkdir()
    linked.symlink_to(outside)
    with pytest.raises(InputError, match="is a symbolic link"):
        save_checkpoint(linked, "stage-000002", {}, {}, 2)
    assert (outside / "stage-000001").is_dir() and not (outside / "stage-000002").exists()


def test_failed_write_leaves_the_old_file_and_no_temporary(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import errno
    import os

    target = tmp_path / "results.json"
    atomic_write_text(target, "old")

    def full(fd: int) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(OSError, match="No space left"):
        atomic_write_text(target, "new")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["results.json"]


def test_pipes_and_stdin_are_read_once(tmp_path: Path) -> None:
    data = tmp_path / "p.jsonl.gz"
    data.write_bytes(gzip.compress(b'{"prompt": "p", "chosen": "a", "rejected": "b"}\n'))
    r3m = [sys.executable, "-m", "r3m.cli", "data", "check"]
    for command in (
        f"zcat {data} | {' '.join(r3m)} /dev/stdin",
        f"{' '.join(r3m)} - < {data}",
        f"{' '.join(r3m)} <(zcat {data})",
        f"{' '.join(r3m)} <(cat {data})",
    ):
        result = subprocess.run(["bash", "-c", command], capture_output=True, text=True)
        assert result.returncode == 0, (command, result.stderr)
        assert "1 preference pairs" in result.stdout


def test_mujoco_writes_no_log_file_and_drops_its_known_warning(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("mujoco")
    import warnings

    from r3m.console import MuJoCoWarning, filter_known_warnings
    from r3m.control.envs import _mujoco_warning, make_vec_env

    def settotalmass(caught: list[warnings.WarningMessage]) -> int:
        return sum("settotalmass" in str(w.message) for w in caught)

    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("R3M_VERBOSE", "0")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        filter_known_warnings()  # what r3m's entry points do
        for seed in (0, 1):
            venv = make_vec_env("HalfCheetah-v5", 1, seed)
            venv.reset()
            venv.close()
        _mujoco_warning("an unknown MuJoCo warning")
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
    assert "settotalmass" not in capfd.readouterr().err
    assert settotalmass(caught) == 0
    assert [str(w.message) for w in caught if w.category is MuJoCoWarning] == [
        "an unknown MuJoCo warning"
    ]  # only the known message is filtered
    monkeypatch.setenv("R3M_VERBOSE", "1")  # r3m -v: each known warning once
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        filter_known_warnings()
        for seed in (0, 1):
            venv = make_vec_env("HalfCheetah-v5", 1, seed)
            venv.reset()
            venv.close()
    assert settotalmass(caught) == 1


def test_cli_verbose_flag_sets_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    from r3m.cli import main
    from r3m.console import VERBOSE_ENV

    monkeypatch.setenv(VERBOSE_ENV, "0")  # restored (unset) after the test
    assert main(["-v", "data", "check", str(Path(__file__).parent / "nope.jsonl")]) == 2
    import os

    assert os.environ.get(VERBOSE_ENV) == "1"


def test_run_clock_adds_this_process_to_the_saved_record(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    clock_values = {"cpu": 10.0, "wall": 100.0}
    monkeypatch.setattr("time.process_time", lambda: clock_values["cpu"])
    monkeypatch.setattr("time.monotonic", lambda: clock_values["wall"])
    clock = RunClock()
    clock_values.update(cpu=12.5, wall=104.0)
    assert clock.now() == Timing(2.5, 4.0, processes=1, counted_from_start=True)
    clock.resume(Timing(60.0, 90.0, processes=2))  # two earlier processes
    assert clock.now() == Timing(62.5, 94.0, processes=3, counted_from_start=True)
    clock.resume(None)  # a checkpoint written without timing: what came before is unknown
    assert clock.now() == Timing(2.5, 4.0, processes=1, counted_from_start=False)


def test_timing_round_trips_and_bad_records_are_refused(tmp_path: Path) -> None:
    assert read_timing(tmp_path) is None
    record = Timing(1.5, 2.0, processes=2, counted_from_start=False)
    atomic_write_json(tmp_path / TIMING, dataclasses.asdict(record))
    assert read_timing(tmp_path) == record
    for bad in (
        [],
        {"cpu_seconds": 1.0},
        {"cpu_seconds": -1.0, "wall_seconds": 1.0, "processes": 1, "counted_from_start": True},
        {"cpu_seconds": "nan", "wall_seconds": 1.0, "processes": 1, "counted_from_start": True},
        {"cpu_seconds": 1.0, "wall_seconds": 1.0, "processes": 1.5, "counted_from_start": True},
        {"cpu_seconds": 1.0, "wall_seconds": 1.0, "processes": 1, "counted_from_start": "yes"},
    ):
        atomic_write_json(tmp_path / TIMING, bad)
        with pytest.raises(InputError, match=r"timing\.json: not a timing record"):
            read_timing(tmp_path)


def test_append_jsonl_starts_a_new_line_after_a_torn_one(tmp_path: Path) -> None:
    from r3m.runs import append_jsonl

    path = tmp_path / "log.jsonl"
    append_jsonl(path, {"a": 1})
    assert path.read_text() == '{"a": 1}\n'
    path.write_text('{"a": 1}\n{"b": ')  # a writer killed mid-row
    append_jsonl(path, {"c": float("nan")})
    assert path.read_text().splitlines() == ['{"a": 1}', '{"b": ', '{"c": null}']


@pytest.mark.hostile
def test_a_locked_folder_refuses_a_second_writer_until_released(tmp_path: Path) -> None:
    import os
    import subprocess
    import sys

    from r3m.runs import LOCK, lock_folder

    held = lock_folder(tmp_path, "sweep")
    assert (tmp_path / LOCK).read_text() == f"{os.getpid()}\n"
    with pytest.raises(InputError, match=rf"this process \(pid {os.getpid()}\) is already"):
        lock_folder(tmp_path, "sweep")
    probe = f"from r3m.runs import lock_folder; lock_folder({str(tmp_path)!r}, 'sweep')"
    other = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
    assert other.returncode != 0
    assert f"another process (pid {os.getpid()}) is writing this sweep" in other.stderr
    held.close()
    lock_folder(tmp_path, "sweep").close()
    assert subprocess.run([sys.executable, "-c", probe]).returncode == 0


def test_claim_locked_claims_a_new_folder_with_its_lock_as_r3ms(tmp_path: Path) -> None:
    import json

    from r3m.runs import LOCK, MANIFEST, claim_locked, claim_output

    folder, lock = claim_locked(tmp_path / "new", "sweep", "sweep")
    with lock:
        manifest = json.loads((folder / MANIFEST).read_text())
        assert manifest["files"] == [LOCK] and manifest["foreign"] == []
        with pytest.raises(InputError, match="is already writing this sweep"):
            claim_locked(folder, "sweep", "sweep")
    claim_locked(folder, "sweep", "sweep")[1].close()  # released: the same command goes on
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("a user's file")
    with pytest.raises(InputError, match="r3m did not write"):
        claim_locked(tmp_path / "mine", "sweep", "sweep")
    assert sorted(p.name for p in (tmp_path / "mine").iterdir()) == ["notes.txt"]
    # a folder left holding only a lock (a claim killed between the two) is still claimable
    (tmp_path / "torn").mkdir()
    (tmp_path / "torn" / LOCK).write_text("")
    assert claim_output(tmp_path / "torn", "sweep") == tmp_path / "torn"
