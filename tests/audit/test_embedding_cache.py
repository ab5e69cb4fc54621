"""The audit's feature cache is read as input: a torn, pickled, malformed or linked file is
ignored with one line and rebuilt, never a traceback, and nothing behind a link changes."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest

from r3m.audit.features import EmbeddingCache


def _npz(**arrays: object) -> bytes:
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)  # type: ignore[arg-type]
    return buffer.getvalue()


GOOD = {"keys": np.asarray(["a", "b"]), "vectors": np.ones((2, 3), np.float32)}
BAD = {
    "torn": _npz(**GOOD)[:-40],
    "not a zip": b"not an npz file",
    "pickled": _npz(keys=np.asarray([object()], dtype=object), vectors=np.ones((1, 3), np.float32)),
    "no vectors": _npz(keys=GOOD["keys"]),
    "fewer rows": _npz(keys=GOOD["keys"], vectors=np.ones((1, 3), np.float32)),
    "not float32": _npz(keys=GOOD["keys"], vectors=np.ones((2, 3))),
    "NaN": _npz(keys=GOOD["keys"], vectors=np.full((2, 3), np.nan, np.float32)),
    "keys not strings": _npz(keys=np.arange(2), vectors=GOOD["vectors"]),
}


def test_a_good_cache_reads_back(tmp_path: Path) -> None:
    path = tmp_path / "c.npz"
    path.write_bytes(_npz(**GOOD))
    cache = EmbeddingCache(path)
    assert sorted(cache.vectors) == ["a", "b"]
    cache.check_dim(3)
    assert len(cache.vectors) == 2


@pytest.mark.hostile
@pytest.mark.parametrize("case", sorted(BAD))
def test_a_bad_cache_is_ignored_with_one_line_and_rebuilt(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], case: str
) -> None:
    path = tmp_path / "c.npz"
    path.write_bytes(BAD[case])
    cache = EmbeddingCache(path)
    assert cache.vectors == {}
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"ignoring the feature cache {path}" in err
    cache.vectors["x"] = np.zeros(3, np.float32)
    cache.save()
    assert sorted(EmbeddingCache(path).vectors) == ["x"]


@pytest.mark.hostile
def test_wrong_dimensions_are_ignored(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "c.npz"
    path.write_bytes(_npz(**GOOD))
    cache = EmbeddingCache(path)
    cache.check_dim(4)
    assert cache.vectors == {}
    assert "3 dimensions where the encoder gives 4" in capsys.readouterr().err


@pytest.mark.hostile
@pytest.mark.parametrize("kind", ["link", "folder"])
def test_a_link_or_folder_is_not_read_and_its_target_unchanged(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], kind: str
) -> None:
    user = tmp_path / "user.npz"
    user.write_bytes(_npz(**GOOD))
    before = user.read_bytes()
    path = tmp_path / "c.npz"
    if kind == "link":
        path.symlink_to(user)
    else:
        path.mkdir()
    cache = EmbeddingCache(path)
    assert cache.vectors == {} and "not a regular file" in capsys.readouterr().err
    if kind == "link":
        cache.vectors["x"] = np.zeros(3, np.float32)
        cache.save()  # replaces the link itself, never writes through it
        assert not path.is_symlink() and user.read_bytes() == before
