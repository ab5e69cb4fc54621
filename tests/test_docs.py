"""The Python snippets of the docs pages run as written, so they cannot go stale (README.md's
quick starts run in tests/lm/test_readme.py, on a tiny local model and a small file); the
docs site builds with --strict (a broken link or API reference fails)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAGES = sorted((ROOT / "docs").glob("*.md"))


def _snippets() -> list[tuple[str, str]]:
    found = []
    for page in PAGES:
        blocks = re.findall(r"^```python\n(.*?)^```", page.read_text("utf-8"), re.M | re.S)
        found += [(f"{page.name}#{i}", code) for i, code in enumerate(blocks)]
    return found


SNIPPETS = _snippets()


def test_the_docs_have_snippets() -> None:
    assert any(name.startswith("losses.md") for name, _ in SNIPPETS)


@pytest.mark.parametrize(("name", "code"), SNIPPETS, ids=[n for n, _ in SNIPPETS])
def test_snippet_runs(name: str, code: str, tmp_path: Path) -> None:
    result = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 0, f"{name}:\n{code}\n{result.stderr[-3000:]}"


def test_docs_site_builds_strict(tmp_path: Path) -> None:
    mkdocs = Path(sys.executable).parent / "mkdocs"
    if not mkdocs.exists() and shutil.which("mkdocs") is None:
        pytest.skip("mkdocs is not installed (the docs extra)")
    command = [str(mkdocs) if mkdocs.exists() else "mkdocs", "build", "--strict"]
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    result = subprocess.run(
        [*command, "--site-dir", str(tmp_path / "site")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]


DEVELOPMENT_WORDS = re.compile(
    r"\bsessions?\b|\b(this|the previous|an earlier|the last|each|every) stop\b|this sitting"
    r"|per-session|\bledger\b",
    re.IGNORECASE,
)
"""Words of how the project was made, not of what it is: results name their command, commit,
date, machine and budget, and git holds the history."""


def _user_facing() -> list[Path]:
    pages = [ROOT / "README.md", ROOT / "CHANGELOG.md", ROOT / "BENCHMARKS.md"]
    pages += sorted((ROOT / "docs").glob("*.md")) + sorted((ROOT / "docs" / "results").glob("*.md"))
    code = [*(ROOT / "src").rglob("*.py"), *(ROOT / "src").rglob("*.yaml")]
    return pages + sorted(code) + sorted((ROOT / "scripts").glob("*.py"))


def test_user_facing_files_speak_of_the_project_not_of_its_making() -> None:
    found = [
        f"{path.relative_to(ROOT)}:{number}: {line.strip()[:100]}"
        for path in _user_facing()
        for number, line in enumerate(path.read_text("utf-8").splitlines(), 1)
        if DEVELOPMENT_WORDS.search(line)
    ]
    assert not found, "\n".join(found)


def test_the_development_words_check_can_fail() -> None:
    assert DEVELOPMENT_WORDS.search("as measured at this stop")
    assert DEVELOPMENT_WORDS.search("in session 4 the rows")
    assert not DEVELOPMENT_WORDS.search("a scheduler's stop stops every command")
