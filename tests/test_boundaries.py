"""What the modules may name: no module reaches into the schema engine's private helpers, and generic code names
no task.

Parsed with ``ast``, nothing of the scanned files imported, so the tests take milliseconds.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
ENGINE = ("softac.config", "softac.schema")  # the schema engine and the config assembled over it


def _python_files(*roots: Path) -> list[Path]:
    return sorted(p for root in roots for p in root.rglob("*.py"))


def _module_of(path: Path) -> str | None:
    """``src/softac/envs/make.py`` -> ``softac.envs.make``; None outside ``src``."""
    try:
        parts = list(path.relative_to(SRC).with_suffix("").parts)
    except ValueError:
        return None
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def private_uses(tree: ast.AST, modules=ENGINE, here: str | None = None) -> list[tuple[int, str]]:
    """Where ``tree`` uses a private name (``_x``) of one of ``modules``: ``from M import _x``, or ``A._x`` where
    ``A`` is bound to ``M`` (``import M as A``, ``from softac import config as A``, ``import M``)."""
    aliases: dict[str, str] = {}  # a local name (or dotted chain) -> the module it is
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name in modules:
                    aliases[a.asname or a.name] = a.name
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            for a in node.names:
                if node.module in modules and a.name.startswith("_") and not a.name.startswith("__"):
                    found.append((node.lineno, f"from {node.module} import {a.name}"))
                if f"{node.module}.{a.name}" in modules:
                    aliases[a.asname or a.name] = f"{node.module}.{a.name}"
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
            owner = ast.unparse(node.value)
            if aliases.get(owner, owner if owner in modules else None) not in (None, here):
                found.append((node.lineno, f"{owner}.{node.attr}"))
    return found


def test_no_module_uses_the_schema_engines_private_helpers():
    files = _python_files(SRC, ROOT / "tests", ROOT / "bench", ROOT / "docs")
    assert len(files) > 100, len(files)  # the scan found the code
    bad = [f"{p.relative_to(ROOT)}:{line}: {what}" for p in files
           for line, what in private_uses(ast.parse(p.read_text(encoding="utf-8"), str(p)), here=_module_of(p))]
    assert not bad, "private helpers of the schema engine used outside it (give them a public name):\n" + "\n".join(bad)


def test_the_private_scan_sees_each_way_of_naming_the_engine():
    tree = ast.parse("import softac.config as C\nfrom softac import schema as S\nimport softac.config\n"
                     "from softac.config import _build, load_config\n"
                     "C._moved_keys({})\nS._coerce(1)\nsoftac.config._describe(int)\nC.load_config\nC.__name__\n"
                     "other._build\n")
    assert private_uses(tree) == [(4, "from softac.config import _build"), (5, "C._moved_keys"), (6, "S._coerce"),
                                  (7, "softac.config._describe")]
    assert private_uses(ast.parse("import softac.config as C\nC._x\n"), here="softac.config") == []
