"""What the modules may name: no module reaches into the schema engine's private helpers, and generic code names
no task.

Parsed with ``ast``, nothing of the scanned files imported, so the tests take milliseconds.
"""

from __future__ import annotations

import ast
import re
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


# --------------------------------------------------------------------------- generic code names no task
# The code that serves every task, which is every module but the envs' (softac.envs: the task families and the
# generic env code beside them): what is particular to one task (its options, the keys a test may change, its
# feature extractor, its older keys) it reads from the task families (softac.envs.tasks.FAMILIES), never by name.
NAMED = ("policy.py", "agent.py", "cli.py", "final_tests.py", "export.py", "inspect.py", "probe.py", "pretrain",
         "config.py", "schema.py")  # the modules that once named tasks, among them
ENV_ID = re.compile(r"[\w./:-]+-v\d+")


def task_words(families) -> dict[str, object]:
    """The names by which code would single out a family: its section (``racing``) and its options class, each
    -> its family."""
    words = {}
    for f in families:
        words[f.section.lower()] = f
        words[f.options.__name__.lower()] = f
    return words


def _docstrings(tree: ast.AST) -> set[int]:
    """The ids of the string constants that are docstrings (of the module, a class, a function, a field)."""
    ids = set()
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if not isinstance(body, list):
            continue
        for stmt in body:
            if isinstance(stmt, ast.Expr) and isinstance(stmt.value, ast.Constant) and isinstance(stmt.value.value, str):
                ids.add(id(stmt.value))
    return ids


def task_names(tree: ast.AST, families) -> list[tuple[int, str]]:
    """Where ``tree`` names a task family: an identifier (a name, attribute, argument, keyword or imported module)
    with a family's section or options class among its ``_``-separated parts (``cfg.env.racing``, ``_racing_env``,
    ``softac.envs.parking``), or a string that is not a docstring and holds a family's section in a word
    (``"env.bipedal.terrain"``, ``"report001-bipedal.yaml"``) or an env id the family covers (``"parking-v0"``)."""
    words = task_words(families)
    docs = _docstrings(tree)
    found = []

    def check_identifier(name: str, line: int) -> None:
        for part in re.split(r"[._]", name.lower()):
            if part in words:
                found.append((line, name))
                return

    for node in ast.walk(tree):
        line = getattr(node, "lineno", 0)
        if isinstance(node, ast.Name):
            check_identifier(node.id, line)
        elif isinstance(node, ast.Attribute):
            check_identifier(node.attr, line)
        elif isinstance(node, ast.arg):
            check_identifier(node.arg, line)
        elif isinstance(node, ast.keyword) and node.arg:
            check_identifier(node.arg, line)
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            check_identifier(node.name, line)
        elif isinstance(node, ast.alias):
            check_identifier(node.name, line)
            if node.asname:
                check_identifier(node.asname, line)
        elif isinstance(node, ast.ImportFrom) and node.module:
            check_identifier(node.module, line)
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docs:
            text = node.value
            hit = next((w for w in re.findall(r"[a-z0-9]+", text.lower()) if any(s in w for s in words)), None)
            hit = hit or next((e for e in ENV_ID.findall(text) if any(f.covers(e) for f in families)), None)
            if hit:
                found.append((line, repr(text if len(text) < 60 else text[:57] + "...")))
    return found


def _generic_files() -> list[Path]:
    root = SRC / "softac"
    return sorted(p for p in root.rglob("*.py") if p.relative_to(root).parts[0] != "envs")


def test_generic_code_names_no_task():
    from softac.envs.tasks import FAMILIES

    assert len(FAMILIES) >= 4 and all(f.section and f.options for f in FAMILIES), FAMILIES  # the registry is read
    files = _generic_files()
    assert all(any(p.relative_to(SRC / "softac").parts[0] == n for p in files) for n in NAMED), files
    bad = [f"{p.relative_to(ROOT)}:{line}: {what}" for p in files
           for line, what in sorted(set(task_names(ast.parse(p.read_text(encoding="utf-8"), str(p)), FAMILIES)))]
    assert not bad, ("generic code names a task (read it from the task families, softac.envs.tasks):\n"
                     + "\n".join(bad))


def test_the_task_scan_sees_each_way_of_naming_a_family():
    from types import SimpleNamespace

    racing = SimpleNamespace(section="racing", options=type("RacingConfig", (), {}),
                             covers=lambda env_id: env_id == "softac/Racing-v0")
    tree = ast.parse('"""A docstring may say env.racing.size."""\n'
                     "import softac.envs.racing\n"
                     "x = cfg.env.racing\n"
                     "def f(racing=1): pass\n"
                     "g(racing=2)\n"
                     's = "env.racing.size"\n'
                     't = f"on softac/Racing-v0 only {x}"\n'
                     "u = RacingConfig()\n"
                     'v = "carracing_score"\n'
                     "def _racing_env(): pass\n"
                     'w = ("nothing", cfg.env.pomdp, "Pendulum-v1", "embrace")\n')
    assert sorted({line for line, _ in task_names(tree, [racing])}) == [2, 3, 4, 5, 6, 7, 8, 9, 10]
