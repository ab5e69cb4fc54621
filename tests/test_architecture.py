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
