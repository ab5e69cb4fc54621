"""Imports sit at a module's top, except where one must wait, and then the line says why.

An import inside a function is allowed in two cases, both visible in the source:

- it is optional: it sits in a ``try`` that catches ``ImportError`` (``fcntl`` off POSIX);
- it ends with ``# lazy: REASON``, and the reason is true: REASON is a third-party module
  the import brings (by the module-level imports of what it imports, followed through r3m)
  that the importing module does not already bring, or ``cycle`` when what it imports
  imports the importing module at its top.

Everything is read from the source (``ast``), so the check runs in milliseconds and sees the
graph as written, not as some earlier import left ``sys.modules``."""

from __future__ import annotations

import ast
import re
import sys
from pathlib import Path

SRC = Path(__file__).resolve().parent.parent / "src"
LAZY = re.compile(r"#.*\blazy: ([\w.]+)\s*$")
STDLIB = set(sys.stdlib_module_names) | {"__future__"}
# a distribution imported through another one's module: torch.utils.tensorboard needs tensorboard
THROUGH = {"torch.utils.tensorboard": "tensorboard"}


def _name(path: Path, src: Path) -> str:
    parts = list(path.relative_to(src).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


class Graph:
    """Module-level imports of every module under ``src`` (a package's ``__init__`` runs
    before its modules), and what each module brings when imported."""

    def __init__(self, src: Path, package: str = "r3m") -> None:
        self.package = package
        self.files = {_name(p, src): p for p in (src / package).rglob("*.py")}
        self.trees = {m: ast.parse(p.read_text("utf-8")) for m, p in self.files.items()}
        self._brings: dict[str, tuple[frozenset[str], frozenset[str]]] = {}

    def targets(self, module: str, node: ast.Import | ast.ImportFrom) -> list[str]:
        """The absolute module names an import statement executes."""
        if isinstance(node, ast.Import):
            return [a.name for a in node.names]
        base = node.module or ""
        if node.level:
            parts = module.split(".")
            if self.files[module].name != "__init__.py":
                parts = parts[:-1]
            parts = parts[: len(parts) - node.level + 1]
            base = ".".join([*parts, base] if base else parts)
        return [base] + [f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in self.files]

    def _top_imports(self, module: str) -> list[ast.Import | ast.ImportFrom]:
        found: list[ast.Import | ast.ImportFrom] = []

        def walk(body: list[ast.stmt]) -> None:
            for node in body:
                if isinstance(node, (ast.Import, ast.ImportFrom)):
                    found.append(node)
                elif isinstance(node, ast.If):
                    if "TYPE_CHECKING" not in ast.unparse(node.test):
                        walk(node.body)
                    walk(node.orelse)
                elif isinstance(node, ast.Try):
                    walk(node.body + node.orelse + node.finalbody)
                    for handler in node.handlers:
                        walk(handler.body)
                elif isinstance(node, (ast.ClassDef, ast.With)):
                    walk(node.body)

        walk(self.trees[module].body)
        return found

    def resolve(self, name: str) -> tuple[set[str], set[str]]:
        """An imported name's (r3m modules run, third-party modules brought)."""
        for prefix, distribution in THROUGH.items():
            if name == prefix or name.startswith(prefix + "."):
                return set(), {distribution}
        parts = name.split(".")
        if parts[0] != self.package:
            return set(), set() if parts[0] in STDLIB else {parts[0]}
        modules, third = set(), set()
        for i in range(1, len(parts) + 1):
            if ".".join(parts[:i]) in self.files:
                more, other = self.brings(".".join(parts[:i]))
                modules |= more
                third |= other
        return modules, third

    def brings(self, module: str) -> tuple[frozenset[str], frozenset[str]]:
        """The r3m modules and third-party modules that ``import module`` runs."""
        if module in self._brings:
            return self._brings[module]
        self._brings[module] = (frozenset({module}), frozenset())  # a cycle ends here
        modules, third = {module}, set()
        names = [n for node in self._top_imports(module) for n in self.targets(module, node)]
        if "." in module:
            names.append(module.rsplit(".", 1)[0])  # its package's __init__
        for name in names:
            more, other = self.resolve(name)
            modules |= more
            third |= other
        self._brings[module] = (frozenset(modules), frozenset(third))
        return self._brings[module]


def _optional(node: ast.AST, parents: dict[ast.AST, ast.AST]) -> bool:
    while node in parents:
        parent = parents[node]
        if isinstance(parent, ast.Try) and node in parent.body:
            types = [h.type for h in parent.handlers if h.type is not None]
            names = {
                n.id for t in types for n in (t.elts if isinstance(t, ast.Tuple) else [t])
                if isinstance(n, ast.Name)
            }  # fmt: skip
            if names & {"ImportError", "ModuleNotFoundError"}:
                return True
        node = parent
    return False


def violations(src: Path, package: str = "r3m") -> list[str]:
    """Each in-function import that is neither optional nor lazy for a true reason."""
    graph = Graph(src, package)
    found = []
    for module, tree in sorted(graph.trees.items()):
        lines = graph.files[module].read_text("utf-8").splitlines()
        parents = {c: p for p in ast.walk(tree) for c in ast.iter_child_nodes(p)}
        has_third = graph.brings(module)[1]
        inner = {
            n
            for f in ast.walk(tree)
            if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef))
            for n in ast.walk(f)
            if isinstance(n, (ast.Import, ast.ImportFrom))
        }
        for node in sorted(inner, key=lambda n: n.lineno):
            if _optional(node, parents):
                continue
            where = f"{graph.files[module].relative_to(src)}:{node.lineno}"
            text = lines[node.lineno - 1 : node.end_lineno]
            said = [m.group(1) for m in map(LAZY.search, text) if m]
            if not said:
                found.append(f"{where}: move `{ast.unparse(node)}` to the top, or `# lazy: WHY`")
                continue
            modules, third = set(), set()
            for name in graph.targets(module, node):
                more, other = graph.resolve(name)
                modules |= more
                third |= other
            reason = said[0]
            true = module in modules if reason == "cycle" else reason in third - has_third
            if not true:
                brings = sorted(third - has_third) or "nothing new"
                found.append(f"{where}: `# lazy: {reason}` is not why (it brings {brings})")
    return found


def test_every_import_in_a_function_says_why() -> None:
    found = violations(SRC)
    assert not found, "\n".join(found)


def test_the_import_check_can_fail(tmp_path: Path) -> None:
    package = tmp_path / "pkg"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "heavy.py").write_text("import torch\n")
    (package / "light.py").write_text("import json\n")
    (package / "back.py").write_text("from pkg import user\n")
    (package / "user.py").write_text(
        "import numpy\n"
        "def a():\n    from pkg import heavy  # lazy: torch\n"
        "def b():\n    from pkg import light  # lazy: torch\n"
        "def c():\n    from pkg import light\n"
        "def d():\n    import numpy  # lazy: numpy\n"
        "def e():\n    from pkg import back  # lazy: cycle\n"
        "def f():\n    from pkg import heavy  # lazy: cycle\n"
        "def g():\n    try:\n        import fcntl\n"
        "    except (OSError, ImportError):\n        return\n"
        "def h():\n    from torch.utils.tensorboard import SummaryWriter  # lazy: tensorboard\n"
    )
    found = violations(tmp_path, "pkg")
    lines = {int(f.split(":")[1]): f for f in found}
    assert sorted(lines) == [5, 7, 9, 13], found  # b, c, d, f; a, e, g and h are true
    assert "brings nothing new" in lines[5] and "move `from pkg import light`" in lines[7]
