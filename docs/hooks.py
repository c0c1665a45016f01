"""MkDocs hooks: the site's generated parts, made at build time so that they cannot drift from the code.

A page asks for a generated part with a line of its own, ``<!-- generated: NAME -->``:

    keys         every config key, as `softac keys` prints it (the schema's dataclasses and their docstrings)
    presets      every preset and packaged sweep with its description, as `softac presets` prints it
    cli          every command's and subcommand's --help, from softac's argparse parsers
    results      README.md's headline results table
    benchmarks   BENCHMARKS.md, whole

The site also carries the figures kept under results/ (as kept/results/...), so the results page can show them.
Text taken from the repository's root (README.md, BENCHMARKS.md) has its links made to work from the site: a link
into docs/ points at the page, one to BENCHMARKS.md at the results page, one to a figure under results/ at the
site's copy, one to any other file of the repository (results/*.md, experiments/, src/) becomes its path as code,
since the site does not carry those files.
"""

from __future__ import annotations

import contextlib
import html
import io
import os
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MARKER = re.compile(r"^<!-- generated: (\w+) -->$", re.M)
LINK = re.compile(r"(!?)\[((?:[^\[\]]|\[[^\]]*\])*)\]\(([^)\s]+)\)")
sys.path.insert(0, str(ROOT / "src"))  # a checkout builds its own docs, installed or not


def _printed(argv: list[str]) -> str:
    """What ``softac ARGV`` prints."""
    from softac import cli

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        cli.main(argv)
    return buf.getvalue()


def keys_text() -> str:
    return _printed(["keys"])


def presets_text() -> str:
    return _printed(["presets"])


KEY_LINE = re.compile(r"^  (?P<key>\S+) = (?P<default>.*?)  \((?P<type>.*)\)$")


def parse_keys(text: str) -> list[dict]:
    """`softac keys`' output as records: section, key, default, type, doc."""
    out, section = [], None
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if line.startswith("[") and line.endswith("]"):
            section = line[1:-1]
        elif m := KEY_LINE.match(line):
            doc = lines[i + 1].strip() if i + 1 < len(lines) and lines[i + 1].startswith("      ") else ""
            out.append({"section": section, **m.groupdict(), "doc": doc})
    return out


def parse_presets(text: str) -> list[dict]:
    """`softac presets`' output as records: name, sweep (a packaged sweep: `softac sweep NAME`), description."""
    out = []
    for line in text.splitlines():
        name, _, desc = line.partition("  ")
        desc = desc.strip()
        sweep = desc.startswith("(softac sweep) ")
        out.append({"name": name.strip(), "sweep": sweep, "description": desc[len("(softac sweep) "):] if sweep else desc})
    return out


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def _prose(text: str) -> str:
    """Printed text as Markdown that shows it as printed: ``code`` stays code, and outside it ``<env>`` is not a
    tag, ``__`` not bold, ``*`` not emphasis."""
    parts = re.split(r"(``.+?``|`[^`]+`)", text)
    for k in range(0, len(parts), 2):
        parts[k] = re.sub(r"([\\_*\[\]])", r"\\\1", html.escape(parts[k], quote=False))
    return _cell("".join(parts))


def _code(text: str) -> str:
    """``text`` as a Markdown code span, whatever backticks it holds."""
    fence = "``" if "`" in text else "`"
    pad = " " if text.startswith("`") or text.endswith("`") else ""
    return f"{fence}{pad}{text}{pad}{fence}"


def keys_markdown() -> str:
    records = parse_keys(keys_text())
    out = []
    for section in dict.fromkeys(r["section"] for r in records):
        out += [f"## `{section}`", "", "| key | default | type | meaning |", "|---|---|---|---|"]
        out += [f"| {_cell(_code(r['key']))} | {_cell(_code(r['default']))} | {_prose(r['type'])} | {_prose(r['doc'])} |"
                for r in records if r["section"] == section]
        out.append("")
    return "\n".join(out)


def presets_markdown() -> str:
    records = parse_presets(presets_text())
    out = ["| preset | description |", "|---|---|"]
    out += [f"| {_code(r['name'])} | {_prose(r['description'])} |" for r in records if not r["sweep"]]
    out += ["", "The packaged sweeps (`softac sweep NAME`; `softac train` does not run them):", "",
            "| sweep | description |", "|---|---|"]
    out += [f"| {_code(r['name'])} | {_prose(r['description'])} |" for r in records if r["sweep"]]
    return "\n".join(out) + "\n"


def _subparsers(parser):
    import argparse

    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help for a in action._choices_actions}
            for name, sub in action.choices.items():
                yield name, helps.get(name, ""), sub


def cli_markdown() -> str:
    from softac.cli import build_parser

    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "100"  # argparse wraps to the terminal: the page is the same wherever it is built
    try:
        out = []

        def walk(parser, words: list[str], level: int) -> None:
            for name, help_, sub in _subparsers(parser):
                command = " ".join([*words, name])
                out.extend([f"{'#' * level} `{command}`", "", help_ + ("." if help_ and not help_.endswith(".") else ""),
                            "", "```text", sub.format_help().rstrip(), "```", ""])
                walk(sub, [*words, name], level + 1)
        walk(build_parser(), ["softac"], 2)
    finally:
        if old is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = old
    return "\n".join(out)


def relink(text: str) -> str:
    """Links written from the repository's root, made to work from a page at the site's root."""
    def fix(m: re.Match) -> str:
        bang, label, target = m.groups()
        if re.match(r"[a-z]+:|#", target):
            return m.group(0)
        path, hash_, anchor = target.partition("#")
        if path == "BENCHMARKS.md":
            return f"{bang}[{label}](results.md{hash_}{anchor})"
        if path == "README.md":
            return f"{bang}[{label}](index.md{hash_}{anchor})"
        if path.startswith("docs/"):
            return f"{bang}[{label}]({path[len('docs/'):]}{hash_}{anchor})"
        if path.startswith("results/") and path.endswith(".png") and (ROOT / path).is_file():
            return f"{bang}[{label}]({KEPT}/{path})"
        shown = _code(path)
        return shown if label.strip("`") == path else f"{label} ({shown})"
    out, fenced = [], False
    for line in text.splitlines():
        fenced ^= line.lstrip().startswith("```")
        out.append(line if fenced or line.startswith("    ") else LINK.sub(fix, line))
    return "\n".join(out)


def demote(text: str) -> str:
    """Every heading one level down (the page has its own title), fenced code left alone."""
    out, fenced = [], False
    for line in text.splitlines():
        fenced ^= line.lstrip().startswith("```")
        out.append("#" + line if not fenced and re.match(r"#{1,5} ", line) else line)
    return "\n".join(out)


def readme_section(title: str) -> str:
    """README.md's ``## title`` section, without its heading."""
    text = (ROOT / "README.md").read_text()
    m = re.search(rf"^## {re.escape(title)}\n(.*?)(?=^## |\Z)", text, re.S | re.M)
    if not m:
        raise ValueError(f"README.md has no '## {title}' section for the site's results page")
    return relink(m.group(1).strip()) + "\n"


def benchmarks_markdown() -> str:
    return demote(relink((ROOT / "BENCHMARKS.md").read_text()))


KEPT = "kept"  # where the site carries the figures of results/


def on_files(files, config):
    """The figures kept under results/ join the site as kept/results/..., for the results page."""
    from mkdocs.structure.files import File

    for png in sorted((ROOT / "results").rglob("*.png")):
        files.append(File.generated(config, f"{KEPT}/{png.relative_to(ROOT).as_posix()}", abs_src_path=str(png)))
    return files


GENERATED = {"keys": keys_markdown, "presets": presets_markdown, "cli": cli_markdown,
             "results": lambda: readme_section("Results"), "benchmarks": benchmarks_markdown}


ROLE = re.compile(r":(?:class|func|meth|mod|attr|data|exc|obj):<code>~?")


def on_page_content(html_text: str, page, config, files) -> str:
    """The docstrings' Sphinx roles (:class:`~softac.config.Config`) as the code they name, ``~`` dropped."""
    return ROLE.sub("<code>", html_text)


def on_page_markdown(markdown: str, page, config, files) -> str:
    def fill(m: re.Match) -> str:
        name = m.group(1)
        if name not in GENERATED:
            raise ValueError(f"{page.file.src_path}: no generated part {name!r}; there are {', '.join(GENERATED)}")
        return GENERATED[name]()
    return MARKER.sub(fill, markdown)
