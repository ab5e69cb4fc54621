"""docs/architecture.md names every module of src/r3m, and every module it names exists."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "src" / "r3m"


def _layout() -> dict[str, set[str]]:
    """Module files named in the page's layout table, by folder ('' for the top level)."""
    text = (ROOT / "docs" / "architecture.md").read_text("utf-8")
    table = text.split("## Layout", 1)[1].lstrip("\n").split("\n\n", 1)[0]
    named: dict[str, set[str]] = {}
    for row in table.splitlines()[2:]:
        cells = row.split("|")
        if len(cells) < 3:
            continue
        where = cells[1].strip().strip("`")
        files = set(re.findall(r"`(\w+\.py)`", row))
        if where.endswith("/"):
            named[where.rstrip("/")] = files
        else:
            named.setdefault("", set()).add(where)
    return named


def test_architecture_page_matches_the_tree() -> None:
    named = _layout()
    actual: dict[str, set[str]] = {}
    for path in PACKAGE.rglob("*.py"):
        if path.name == "__init__.py":
            continue
        folder = path.parent.relative_to(PACKAGE).as_posix()
        actual.setdefault("" if folder == "." else folder, set()).add(path.name)
    for folder, files in actual.items():
        assert files <= named.get(folder, set()), (folder, sorted(files - named.get(folder, set())))
    for folder, files in named.items():
        assert files <= actual.get(folder, set()), (
            folder,
            sorted(files - actual.get(folder, set())),
        )


HISTORY = re.compile(
    r"\blegacy=|\bRenamed\b|RENAMED_FIELDS|is now called|r3m_lambda"
    r"|_added_field_defaults|newer than the run|_HASHED_UNLESS"
)
"""What an old spelling's refusal or an old output's marker looks like in code: a 0.x
package removes old spellings instead of carrying them."""


def test_no_history_in_the_package() -> None:
    found = [
        f"{path.relative_to(ROOT)}:{number}: {line.strip()}"
        for path in sorted(PACKAGE.rglob("*.py"))
        for number, line in enumerate(path.read_text("utf-8").splitlines(), start=1)
        if HISTORY.search(line)
    ]
    assert not found, "\n".join(found)


def test_the_history_grep_can_fail() -> None:
    assert HISTORY.search('claim_output(out, "plot", legacy=("table.md",))')
    assert HISTORY.search("raise InputError(f'{name} is now called {new}')")
    assert HISTORY.search("for key, value in _added_field_defaults().items():")
    assert HISTORY.search('_HASHED_UNLESS = {"loss_param": None}')
