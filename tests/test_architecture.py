"""docs/architecture.md names every module of src/r3m, and every module it names exists."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path
from typing import Any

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


def _configs() -> tuple[list[type], dict[type, type]]:
    """Every config class, and the TRL config each of r3m's TRL configs extends."""
    from trl import DPOConfig, RewardConfig

    from r3m.audit.config import AuditConfig
    from r3m.bandit.config import BanditConfig
    from r3m.bench.config import BenchConfig
    from r3m.control.config import ControlConfig, PPOConfig
    from r3m.lm.baselines import DPOSettings
    from r3m.lm.dpo import R3MDPOConfig
    from r3m.lm.reward import R3MRewardConfig
    from r3m.lm.settings import RewardSettings, SFTSettings
    from r3m.lm.training import LMRunConfig
    from r3m.reward import RewardTrainerConfig

    plain = (ControlConfig, PPOConfig, RewardTrainerConfig, BenchConfig, AuditConfig,
             BanditConfig, LMRunConfig, DPOSettings, SFTSettings, RewardSettings)  # fmt: skip
    return [*plain, R3MDPOConfig, R3MRewardConfig], {R3MDPOConfig: DPOConfig,
                                                    R3MRewardConfig: RewardConfig}  # fmt: skip


def _config_classes() -> list[type]:
    return _configs()[0]


def _config_fields() -> dict[str, set[str]]:
    """Every config class's init fields (the TRL configs' own fields, beside TRL's)."""
    classes, trl = _configs()
    fields = {}
    for cls in classes:
        mine = {f.name for f in dataclasses.fields(cls) if f.init or cls in trl}
        if cls in trl:
            mine -= {f.name for f in dataclasses.fields(trl[cls])}
        fields[cls.__name__] = mine
    return fields


def _help_texts() -> dict[str, str]:
    """Every option's help a user reads: the configs' field docs and TRL metadata help, and
    every parser's help and description (``r3m ... --help``)."""
    from r3m.cli import build_parser
    from r3m.config import field_docs

    texts: dict[str, str] = {}
    configs = _config_classes()
    for cls in configs:
        for name, doc in field_docs(cls).items():
            texts[f"{cls.__name__}.{name}"] = doc
        for f in dataclasses.fields(cls):
            if "help" in f.metadata:
                texts[f"{cls.__name__}.{f.name} (help)"] = f.metadata["help"]

    def walk(parser: Any, where: str) -> None:
        texts[where] = f"{parser.description or ''} {parser.format_usage()}"
        for action in parser._actions:  # argparse's listing of a parser's options
            if action.help:
                texts[f"{where} {'/'.join(action.option_strings) or action.dest}"] = action.help
            if isinstance(action.choices, dict):  # subcommands, with the help their list shows
                for listed in getattr(action, "_choices_actions", ()):
                    texts[f"{where} {listed.dest} (listed)"] = listed.help or ""
                for name, sub in action.choices.items():
                    walk(sub, f"{where} {name}")

    walk(build_parser(), "r3m")
    return texts


def _loss_lists(texts: dict[str, str]) -> list[str]:
    """Texts that list three or more registry losses (beyond r3m and ce) but not all."""
    from r3m.losses import available_losses

    names = set(available_losses()) - {"r3m", "ce"}
    found = []
    for where, text in texts.items():
        named = {n for n in names if re.search(rf"(?<![\w-]){re.escape(n)}(?![\w-])", text)}
        if len(named) >= 3 and named != names:
            found.append(f"{where}: lists {sorted(named)}, not {sorted(names - named)}")
    return found


def test_no_help_text_lists_some_of_the_losses() -> None:
    """A help text names a loss or two as examples and points to the registry
    (docs/losses.md), or lists every registry loss: a list of some goes stale."""
    texts = _help_texts()
    assert any("docs/losses.md" in t for t in texts.values()) and len(texts) > 300
    found = _loss_lists(texts)
    assert not found, "\n".join(found)
    assert _loss_lists({"x": "cdpo, rdpo, ipo or hinge"})  # the check can fail


def _glossary() -> tuple[dict[str, set[str]], str]:
    text = (ROOT / "docs" / "architecture.md").read_text("utf-8")
    section = text.split("## Glossary: one name per concept", 1)[1].split("\n## ", 1)[0]
    rows: dict[str, set[str]] = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 3 or cells[1] in ("name", "---"):
            continue
        (name,) = re.findall(r"`(\w+)`", cells[1])
        assert name not in rows, f"glossary names {name} twice"
        rows[name] = set(re.findall(r"`(\w+)`", cells[2]))
    pending = section.split("**Not one name yet**", 1)  # the concepts a migration still owes
    return rows, pending[1] if len(pending) > 1 else ""


def test_the_glossary_matches_the_configs_and_the_registry() -> None:
    from r3m.losses import available_losses, loss_info

    fields = _config_fields()
    rows, pending = _glossary()
    holders: dict[str, set[str]] = {}
    for config, names in fields.items():
        for name in names:
            holders.setdefault(name, set()).add(config)
    shared = {name for name, where in holders.items() if len(where) > 1}
    assert shared <= set(rows), (
        f"shared fields missing from the glossary: {sorted(shared - set(rows))}"
    )
    losses = set(available_losses())
    takers: dict[str, set[str]] = {}
    for loss in losses:
        param = loss_info(loss).param
        if param is not None:
            takers.setdefault(param, set()).add(loss)
    assert set(takers) <= set(rows), sorted(set(takers) - set(rows))
    for name, where in rows.items():
        assert where & set(fields) == holders.get(name, set()), (name, sorted(where & set(fields)))
        assert where & losses == takers.get(name, set()), (name, sorted(where & losses))
    # what is not one name yet exists (fixed ones leave the list)
    named = set(re.findall(r"`(\w+)`", pending)) - set(fields) - losses - {"lm"}
    everywhere = set(holders) | set(takers)
    assert named <= everywhere, sorted(named - everywhere)


def test_the_glossary_check_can_fail() -> None:
    rows, _ = _glossary()
    assert "gamma" in rows and "PPOConfig" in rows["gamma"]
    assert "BenchConfig" not in rows["lam"]  # so a wrong "where" would differ from the fields


def _package_imports() -> dict[str, set[str]]:
    """Which of r3m's subpackages each subpackage imports (in-function imports included)."""
    import ast

    packages = {p.name for p in PACKAGE.iterdir() if (p / "__init__.py").is_file()}
    graph: dict[str, set[str]] = {name: set() for name in packages}
    for package in packages:
        for path in (PACKAGE / package).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text("utf-8"))):
                names = (
                    [a.name for a in node.names] if isinstance(node, ast.Import)
                    else [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level
                    else []
                )  # fmt: skip
                for name in names:
                    parts = name.split(".")
                    inside = parts[0] == "r3m" and len(parts) > 1 and parts[1] in packages
                    if inside and parts[1] != package:
                        graph[package].add(parts[1])
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str]:
    def visit(node: str, path: list[str]) -> list[str]:
        if node in path:
            return [*path[path.index(node) :], node]
        for nxt in sorted(graph.get(node, ())):
            found = visit(nxt, [*path, node])
            if found:
                return found
        return []

    for start in sorted(graph):
        found = visit(start, [])
        if found:
            return found
    return []


def test_no_import_cycle_between_packages() -> None:
    graph = _package_imports()
    assert "lm" not in graph["audit"] and "bench" not in graph["control"]
    assert not _cycle(graph), " -> ".join(_cycle(graph))


def test_the_cycle_check_can_fail() -> None:
    assert _cycle({"audit": {"lm"}, "lm": {"audit"}}) == ["audit", "lm", "audit"]
    assert not _cycle({"audit": set(), "lm": {"audit"}})
