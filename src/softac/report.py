"""``softac report DIR``: a run, a comparison or a sweep as one self-contained HTML page, and its Markdown twin.

The page is what a user sends someone: the title, the commands that made the result (and the experiment file
they name), every Markdown table in the directory rendered as an HTML table, every PNG figure embedded as base64
(so the one file is the whole report), each run's settings as its difference from the first run's config with its
final evaluation, the machine the report was written on (CPU, softac version, git commit) and the date. A
comparison's intervals over seeds (IQM and mean with 95 % bootstrap intervals, P(one learner beats another), the
performance profile: :mod:`softac.intervals`) are its table's where ``softac compare`` wrote them, and worked out
from its runs' logs where the table predates them.
``report.md`` beside it says the same in Markdown, its figures linked by relative path (so a report.md kept under
``results/`` shows them where the repository is browsed).

A directory is read by the names its command writes:

    softac train    RUN/config.yaml, eval.csv, final_eval.txt (its figures are drawn here from the logs)
    softac compare  OUT/comparison.md (+ .csv, .png), its runs OUT/<learner>[__<setting>]/seed<k>/
    softac sweep    DIR/sweep.md (+ .csv), sweep.yaml, best.yaml, its runs DIR/trials/<trial>/seed<k>/

and whatever else lies beside those files joins the page the same way: any ``*.md`` (``carracing.md``), any
``*.png``, the ``*.csv`` and ``*.yaml`` files as attachments. The report overwrites only files it wrote itself
(they carry :data:`MARKER`).
"""

from __future__ import annotations

import base64
import html
import os
import platform
import re
import shutil
import subprocess
import tempfile
import textwrap
import time
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path

import yaml

from softac.config import EXPERIMENTS_DIR, ConfigError, preset_paths
from softac.log import read_csv

MARKER = "<!-- written by `softac report`, which overwrites this file and no other -->"
MAIN_TABLE = {"compare": "comparison.md", "sweep": "sweep.md"}
CAPTIONS = {  # what softac's own figures show; any other PNG is captioned by its file name
    "comparison.png": "Eval return against env steps and against training wall time, mean ± std over seeds.",
    "comparison_training.png": "Training episodes' returns and lengths, each eval metric and each training loss.",
    "comparison_profile.png": "Performance profile: the fraction of each learner's runs whose final eval return "
                              "exceeds τ, with a 95 % bootstrap band over runs.",
}
ATTACH_LIMIT = 2_000_000  # bytes: a bigger CSV (a long run's episodes.csv) is named, not carried in the page
EVAL_ROWS = 30  # a single run's evaluation table keeps at most this many rows, evenly spaced, the last one included
# A softac command with what it ran on, or a bench script's (`.venv/bin/python bench/x.py ...`), in `code`.
COMMAND = re.compile(r"`((?:softac (?:compare|sweep|train)|(?:\S*python3? )?bench/\S+\.py) [^`]+)`")
BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable", "chrome")


# --------------------------------------------------------------------------- what a directory holds
@dataclass
class Source:
    kind: str                  # "run", "compare" or "sweep": the command whose output the directory is
    root: Path
    tables: list[Path]         # the *.md files, the command's own table first
    figures: list[Path]        # the *.png files, softac's own first
    files: list[Path]          # *.csv and *.yaml at the top: attached to the page
    runs: list[Path] = field(default_factory=list)  # run directories below (compare, sweep); [root] for a run
    notes: list[str] = field(default_factory=list)  # what was found but left out, said on the page


def _natural(text: str) -> list:
    """Sort key that puts seed2 before seed10 and trial 0009 before 0010."""
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", text)]


def _is_png(path: Path) -> bool:
    with open(path, "rb") as f:
        return f.read(8) == b"\x89PNG\r\n\x1a\n"


def _ours(path: Path) -> bool:
    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            return MARKER in f.read(1024)
    except OSError:
        return False


def _kind(root: Path) -> str:
    if not root.exists():
        raise ConfigError(f"no directory {root}: give a run directory (softac train), a comparison's out_dir "
                          f"(softac compare) or a sweep's directory (softac sweep)")
    if not root.is_dir():
        raise ConfigError(f"{root} is a file; `softac report` reads a run, comparison or sweep directory")
    if (root / "sweep.md").exists() or (root / "sweep.yaml").exists() or (root / "trials").is_dir():
        return "sweep"
    if (root / "comparison.md").exists() or any(root.glob("*/seed*/config.yaml")):
        return "compare"
    if (root / "config.yaml").exists():
        return "run"
    raise ConfigError(f"{root} is not a softac directory: a run has config.yaml and eval.csv, a comparison "
                      f"comparison.md and its runs, a sweep sweep.md and trials/")


def read_source(root) -> Source:
    """What ``root`` holds, checked: the command's own table (or a run's logs) must be there."""
    root = Path(root)
    kind = _kind(root)
    main = MAIN_TABLE.get(kind)
    if main and not (root / main).exists():
        made_by = ("`softac compare EXPERIMENT --out-dir DIR` writes it from the runs there" if kind == "compare"
                   else "`softac sweep SWEEP.yaml` writes it")
        raise ConfigError(f"{root} has no {main} (the {kind}'s table): {made_by}")
    if kind == "run":
        if not (root / "eval.csv").exists() or not read_csv(root / "eval.csv"):
            raise ConfigError(f"{root} has no evaluation yet (eval.csv): a report needs at least one; "
                              f"run it on with `softac train --resume {root}`")
        _run_config(root, strict=True)
    pages = [p for p in sorted(root.glob("*.md"), key=lambda p: _natural(p.name)) if not _ours(p)]
    tables = sorted(pages, key=lambda p: p.name != main)
    pngs = sorted(root.glob("*.png"), key=lambda p: (p.name not in CAPTIONS, _natural(p.name)))
    src = Source(kind, root, tables, [p for p in pngs if _is_png(p)], [],
                 notes=[f"{p.name} is not a PNG image, so the page does not show it" for p in pngs if not _is_png(p)])
    src.files = sorted((p for p in root.iterdir() if p.suffix in (".csv", ".yaml") and p.is_file()),
                       key=lambda p: _natural(p.name))
    if kind == "run":
        src.runs = [root]
    else:
        pattern = "trials/*/seed*" if kind == "sweep" else "*/seed*"
        src.runs = [d for d in root.glob(pattern) if (d / "config.yaml").exists()]
        order = _first_column(root / main)
        src.runs.sort(key=lambda d: (order.get(d.parent.name, len(order)), _natural(str(d.relative_to(root)))))
    return src


def _first_column(table: Path) -> dict[str, int]:
    """The row names of a table file's first table, in order: runs are listed as the table lists them."""
    order: dict[str, int] = {}
    for line in table.read_text().splitlines()[1:]:
        if line.startswith("|") and not re.fullmatch(r"\|(\s*:?-+:?\s*\|)+", line.strip()):
            order.setdefault(_cells(line)[0], len(order))
        elif order and not line.startswith("|"):
            break
    return order


def _run_config(run: Path, strict: bool = False) -> dict | None:
    try:
        data = yaml.safe_load((run / "config.yaml").read_text())
    except (OSError, yaml.YAMLError) as e:
        if strict:
            raise ConfigError(f"{run / 'config.yaml'}: not readable as YAML ({getattr(e, 'problem', e)})") from None
        return None
    if not isinstance(data, dict):
        if strict:
            raise ConfigError(f"{run / 'config.yaml'}: not a softac run config")
        return None
    if strict:  # a run config holds no NaN (a run refuses one as it starts): this one was edited or damaged
        from softac.config import flatten

        bad = next((k for k, v in flatten(data).items() if isinstance(v, float) and v != v), None)
        if bad is not None:
            raise ConfigError(f"{run / 'config.yaml'}: {bad} is NaN, which no run trains with; restore the file "
                              f"(the run's checkpoint holds its config)")
    return data


# --------------------------------------------------------------------------- Markdown to HTML
_HEADING = re.compile(r"(#{1,6})\s+(.*)")
_ITEM = re.compile(r"([-*+]|\d+\.)\s+")
_IMAGE = re.compile(r"!\[([^\]]*)\]\(([^)\s]+)\)")
_NUMBER = re.compile(r"[-+−]?\.?\d")


def _starts_block(s: str) -> bool:
    return bool(_HEADING.match(s) or _ITEM.match(s) or s.startswith(("|", "```")))


def _plain(text: str) -> str:
    h = re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", html.escape(text, quote=False))
    # A link keeps its text and address as text: the page loads nothing from anywhere.
    return re.sub(r"\[([^\]]+)\]\(([^)\s]+)\)", r"\1 (\2)", h)


def inline(text: str, image=None) -> str:
    """One line of Markdown as HTML: `code`, **bold**, and images ``image(path)`` gives a data URI for (None: the
    alt text stands in)."""
    out = []
    for part in re.split(r"(`[^`]*`)", text):
        if len(part) > 1 and part[0] == part[-1] == "`":
            out.append(f"<code>{html.escape(part[1:-1], quote=False)}</code>")
            continue
        last = 0
        for m in _IMAGE.finditer(part):
            uri = image(m.group(2)) if image else None
            out += [_plain(part[last:m.start()]),
                    f'<img alt="{html.escape(m.group(1))}" src="{uri}">' if uri else html.escape(m.group(1))]
            last = m.end()
        out.append(_plain(part[last:]))
    return "".join(out)


def _cells(row: str) -> list[str]:
    """A pipe-table row's cells; a ``|`` inside `code` or written ``\\|`` stays in its cell."""
    row = row.strip()
    row = row[1:] if row.startswith("|") else row
    row = row[:-1] if row.endswith("|") and not row.endswith("\\|") else row
    cells, cur, in_code, k = [], "", False, 0
    while k < len(row):
        ch = row[k]
        if ch == "\\" and row[k + 1:k + 2] == "|":
            cur, k = cur + "|", k + 2
            continue
        in_code ^= ch == "`"
        if ch == "|" and not in_code:
            cells.append(cur.strip())
            cur = ""
        else:
            cur += ch
        k += 1
    return cells + [cur.strip()]


def _table_html(rows: list[str], image=None) -> str:
    grid = [_cells(r) for r in rows]
    is_rule = lambda cells: any(cells) and all(re.fullmatch(r":?-+:?", c) for c in cells if c)
    head, rule = (grid[0], grid[1]) if len(grid) > 1 and is_rule(grid[1]) else (None, None)
    body = grid[2:] if head else grid
    width = max(len(r) for r in ([head] if head else []) + body)
    align = []
    for j in range(width):
        mark = rule[j] if rule and j < len(rule) else ""
        column = [r[j] for r in body if j < len(r) and r[j] not in ("", "—", "-")]
        if mark.endswith(":"):
            align.append(' class="center"' if mark.startswith(":") else ' class="num"')
        else:  # a column of figures reads right-aligned, like a printed table
            align.append(' class="num"' if column and all(_NUMBER.match(c) for c in column) else "")
    out = ['<div class="scroll"><table>']
    if head:
        out.append("<thead><tr>" + "".join(f"<th>{inline(c, image)}</th>" for c in head) + "</tr></thead>")
    out.append("<tbody>")
    for r in body:
        r = r + [""] * (width - len(r))
        out.append("<tr>" + "".join(f"<td{align[j]}>{inline(c, image)}</td>" for j, c in enumerate(r)) + "</tr>")
    return "\n".join(out + ["</tbody></table></div>"])


def _list_html(lines: list[str], i: int, shift: int, image) -> tuple[str, int]:
    """The list starting at line ``i``; an item's indented lines (a table under it, a nested list) are its own."""
    indent = len(lines[i]) - len(lines[i].lstrip())
    ordered = lines[i].strip()[0].isdigit()
    items = []
    while i < len(lines):
        line = lines[i]
        m = _ITEM.match(line.strip())
        if not m or len(line) - len(line.lstrip()) != indent:
            break
        first, rest, i = line.strip()[m.end():], [], i + 1
        while i < len(lines) and (not lines[i].strip() or len(lines[i]) - len(lines[i].lstrip()) > indent):
            rest.append(lines[i])
            i += 1
        while rest and not rest[-1].strip():
            rest.pop()
        body = inline(first, image) if not rest else markdown_html(
            "\n".join([first, *textwrap.dedent("\n".join(rest)).splitlines()]), shift, image)
        items.append(f"<li>{body}</li>")
    tag = "ol" if ordered else "ul"
    return f"<{tag}>\n" + "\n".join(items) + f"\n</{tag}>", i


def markdown_html(text: str, shift: int = 0, image=None) -> str:
    """HTML of the Markdown softac's tables are written in: headings (moved ``shift`` levels down), paragraphs,
    lists with indented blocks, pipe tables, fenced code and inline `code`/**bold**. ``image(path)`` gives the
    data URI of an image the text shows (None: its alt text stands instead)."""
    lines, out, i = text.splitlines(), [], 0
    while i < len(lines):
        s = lines[i].strip()
        if not s:
            i += 1
        elif s.startswith("```"):
            j = next((k for k in range(i + 1, len(lines)) if lines[k].strip().startswith("```")), len(lines))
            out.append(f"<pre><code>{html.escape(textwrap.dedent(chr(10).join(lines[i + 1:j])))}</code></pre>")
            i = j + 1
        elif m := _HEADING.match(s):
            level = min(6, len(m.group(1)) + shift)
            out.append(f"<h{level}>{inline(m.group(2).rstrip('#').strip(), image)}</h{level}>")
            i += 1
        elif s.startswith("|"):
            j = next((k for k in range(i, len(lines)) if not lines[k].strip().startswith("|")), len(lines))
            out.append(_table_html(lines[i:j], image))
            i = j
        elif _ITEM.match(s):
            block, i = _list_html(lines, i, shift, image)
            out.append(block)
        else:
            j = next((k for k in range(i + 1, len(lines)) if not lines[k].strip() or _starts_block(lines[k].strip())),
                     len(lines))
            text = " ".join(line.strip() for line in lines[i:j])
            alone = _IMAGE.fullmatch(text)  # an image on its own is a figure, its alt text the caption
            out.append(f"<figure>{inline(text, image)}<figcaption>{html.escape(alone.group(1))}</figcaption></figure>"
                       if alone and alone.group(1) else f"<p>{inline(text, image)}</p>")
            i = j
    return "\n".join(out)


# --------------------------------------------------------------------------- the page, as blocks
@dataclass
class Md:
    text: str                  # Markdown: the page renders it, report.md keeps it
    base: Path | None = None   # the folder its image links are relative to


@dataclass
class Figure:
    png: bytes
    caption: str
    path: Path | None = None   # None: drawn for the report, shown inline in report.md too


@dataclass
class Code:
    text: str
    lang: str = ""


@dataclass
class Details:
    summary: str
    body: list


def _data_uri(data: bytes, mime: str) -> str:
    return f"data:{mime};base64,{base64.b64encode(data).decode()}"


def _image_resolver(base: Path | None):
    def image(ref: str) -> str | None:
        path = (base / ref) if base else None
        if path is None or not path.is_file() or path.read_bytes()[:4] != b"\x89PNG":
            return None
        return _data_uri(path.read_bytes(), "image/png")
    return image


def _blocks_html(blocks: list) -> str:
    out = []
    for b in blocks:
        if isinstance(b, Md):
            out.append(markdown_html(b.text, image=_image_resolver(b.base)))
        elif isinstance(b, Figure):
            name = f" <span class=\"file\">{html.escape(b.path.name)}</span>" if b.path else ""
            out.append(f'<figure><img alt="{html.escape(b.caption)}" src="{_data_uri(b.png, "image/png")}">'
                       f"<figcaption>{inline(b.caption)}{name}</figcaption></figure>")
        elif isinstance(b, Code):
            out.append(f"<pre><code>{html.escape(b.text.rstrip())}</code></pre>")
        elif isinstance(b, Details):
            out.append(f"<details><summary>{inline(b.summary)}</summary>\n{_blocks_html(b.body)}\n</details>")
    return "\n".join(out)


def _relink(text: str, base: Path | None, md_dir: Path) -> str:
    """A table file's image links, made relative to where report.md is written."""
    if base is None:
        return text
    return _IMAGE.sub(lambda m: f"![{m.group(1)}]({_relative(base / m.group(2), md_dir)})"
                      if (base / m.group(2)).exists() else m.group(0), text)


def _relative(path: Path, start: Path) -> str:
    return Path(os.path.relpath(path.resolve(), start.resolve())).as_posix()


def _blocks_md(blocks: list, md_dir: Path) -> str:
    out = []
    for b in blocks:
        if isinstance(b, Md):
            out.append(_relink(b.text.strip(), b.base, md_dir))
        elif isinstance(b, Figure):
            target = _relative(b.path, md_dir) if b.path else _data_uri(b.png, "image/png")
            out.append(f"![{b.caption}]({target})\n\n*{b.caption}*")
        elif isinstance(b, Code):
            out.append(f"```{b.lang}\n{b.text.rstrip()}\n```")
        elif isinstance(b, Details):
            out.append(f"<details><summary>{html.escape(b.summary)}</summary>\n\n{_blocks_md(b.body, md_dir)}"
                       f"\n\n</details>")
    return "\n\n".join(out)


# --------------------------------------------------------------------------- the sections
def _shown(path: Path) -> str:
    """A path as a command run from the repository (or the working directory) spells it; a link on the way
    (experiments/ -> src/softac/presets/) is kept, as the command named it."""
    path = Path(os.path.abspath(path))
    for base in (_git_root(path), Path(os.path.abspath(Path.cwd()))):
        if base is not None and path.is_relative_to(base):
            return path.relative_to(base).as_posix() or "."
    return str(path)


def _git(path: Path, *args) -> str | None:
    where = path if path.is_dir() else path.parent
    try:
        done = subprocess.run(["git", "-C", str(where), *args], capture_output=True, text=True, timeout=20)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


def _git_root(path: Path) -> Path | None:
    top = _git(path, "rev-parse", "--show-toplevel")
    return Path(os.path.abspath(top)) if top else None


def _demote(text: str, drop_title: bool) -> str:
    """A table file's headings one level down (the page's title is its only h1); its own title dropped where it is
    the page's."""
    lines = text.lstrip().splitlines()
    if drop_title and lines and lines[0].startswith("# "):
        lines = lines[1:]
    return "\n".join(re.sub(r"^(\s*)(#{1,5})(\s)", r"\1#\2\3", line) for line in lines)


def _title(src: Source, cfg: dict | None) -> str:
    if src.tables:
        first = src.tables[0].read_text().lstrip().splitlines()
        if first and first[0].startswith("# "):
            return first[0][2:].strip()
    if cfg and cfg.get("description"):
        return str(cfg["description"])
    return src.root.resolve().name


def _summary(src: Source, cfg: dict | None) -> str:
    """One sentence: which command's output this is and how many runs it holds."""
    where = f"in `{_shown(src.root)}`"
    if src.kind == "run":
        rows = read_csv(src.root / "eval.csv")
        env, algo, run = (cfg or {}).get("env", {}), (cfg or {}).get("algo", {}), (cfg or {}).get("run", {})
        planned = run.get("total_steps")
        return (f"A `softac train` run {where}: {env.get('id', '?')} with {algo.get('name', '?')}, seed "
                f"{run.get('seed', '?')}, {int(rows[-1]['step']):,} env steps"
                + (f" of {planned:,}" if isinstance(planned, int) else "") + f", {len(rows)} evaluations.")
    groups = list(dict.fromkeys(d.parent for d in src.runs))
    seeds = sorted({d.name for d in src.runs}, key=_natural)
    what = "trials" if src.kind == "sweep" else "learner × setting pairs" if any("__" in g.name for g in groups) \
        else "learners"
    return (f"A `softac {src.kind}` {where}: {len(groups)} {what} × {len(seeds)} seed{'s' * (len(seeds) != 1)}, "
            f"{len(src.runs)} run{'s' * (len(src.runs) != 1)}.")


def _experiment_file(command: str, root: Path) -> Path | None:
    """The file a `softac compare/sweep FILE` command names, looked for where the command could have run."""
    words = command.split()
    if len(words) < 3 or words[1] not in ("compare", "sweep"):
        return None
    name = Path(words[2])
    bases = [Path.cwd(), _git_root(root), root]
    for base in (b for b in bases if b is not None):
        if (base / name).is_file():
            return base / name
    if name.suffix not in (".yaml", ".yml", ""):
        return None
    # A packaged name (`softac compare report001-bipedal`, `softac sweep report004-sweep`).
    return preset_paths().get(name.stem) or next(EXPERIMENTS_DIR.rglob(f"{name.stem}.yaml"), None)


def _commands(src: Source) -> list:
    """The commands that made the result, as its tables name them, else as its files imply."""
    found = []
    for t in src.tables:
        found += COMMAND.findall(t.read_text())
    commands = list(dict.fromkeys(found))
    shown = _shown(src.root)
    swept = any(c.startswith("softac sweep") for c in commands)
    if src.kind == "sweep" and not swept and (src.root / "sweep.yaml").exists():
        commands.append(f"softac sweep {shown}/sweep.yaml")
    if src.kind == "run":
        typed = src.root / "commands.txt"  # each `softac train` that trained in the run, as typed
        if typed.is_file():
            commands += [c for c in typed.read_text().splitlines() if c.strip() and c not in commands]
        commands.append(f"softac train {shown}/config.yaml")
    blocks = [Code("\n".join(commands), "sh")] if commands else [Md("No table here names the command that made it.")]
    again = "trains again alone with `softac train"
    best = f"; the best settings with `softac train {shown}/best.yaml`" if (src.root / "best.yaml").exists() else ""
    notes = {"run": "The run's saved config trains as is (the last line; `--run-dir DIR` chooses where).",
             "compare": f"Each run below {again} {shown}/<learner>/seed<k>/config.yaml`.",
             "sweep": f"Each trial's run {again} {shown}/trials/<trial>/seed<k>/config.yaml`{best}."}
    blocks.append(Md(notes[src.kind]))
    for c in commands:
        path = _experiment_file(c, src.root)
        if path is not None and path.parent.resolve() != src.root.resolve():
            blocks.append(Details(f"the experiment file `{_shown(path)}`", [Code(path.read_text(), "yaml")]))
    return blocks


def _cpu() -> str:
    model = None
    try:
        model = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                      if line.lower().startswith(("model name", "hardware", "cpu model"))), None)
    except OSError:
        pass
    if model is None and shutil.which("lscpu"):
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=20).stdout
        model = next((line.split(":", 1)[1].strip() for line in out.splitlines() if line.startswith("Model name")),
                     None)
    return f"{model or platform.processor() or 'unknown CPU'}, {os.cpu_count()} logical cores"


def _version(package: str) -> str:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return "not installed"


def machine(root: Path, outputs=()) -> list[tuple[str, str]]:
    """Where and when the report was written: CPU, system, versions, the git commit of the checkout holding
    ``root`` (and whether ``root`` differs from it, ``outputs`` aside)."""
    from softac.version import __version__

    facts = [("written", time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())), ("CPU", _cpu()),
             ("system", f"{platform.system()} {platform.release()}, Python {platform.python_version()}, "
                        f"torch {_version('torch')}"),
             ("softac", __version__)]
    commit = _git(root, "rev-parse", "HEAD")
    if commit:
        when = _git(root, "log", "-1", "--format=%cs") or ""
        mine = [f":(exclude){p.name}" for p in outputs if p.parent.resolve() == root.resolve()]
        changed = _git(root, "status", "--porcelain", "--untracked-files=all", "--", ".", *mine)
        facts.append(("git commit", f"`{commit[:12]}` ({when})" + (f"; `{_shown(root)}` has changes not committed"
                                                                  if changed else "")))
    else:
        facts.append(("git commit", "none (the directory is not in a git checkout)"))
    return facts


def _final(run: Path) -> tuple[str, str]:
    """The run's env steps (of those planned) and its final evaluation, or where it stopped."""
    rows = read_csv(run / "eval.csv") if (run / "eval.csv").exists() else []
    cfg = _run_config(run) or {}
    planned = (cfg.get("run") or {}).get("total_steps")
    steps = f"{int(rows[-1]['step'])}" if rows else "0"
    steps += f" of {planned}" if isinstance(planned, int) else ""
    if (run / "final_eval.txt").exists():
        return steps, (run / "final_eval.txt").read_text().strip()
    if rows:
        r = rows[-1]
        spread = r.get("return_std", float("nan"))
        return steps, f"unfinished: last eval {r['return_mean']:.1f} ± {spread:.1f} at step {int(r['step'])}"
    return steps, "no evaluation yet"


def _settings(cfg: dict) -> dict[str, str]:
    """A run config as ``key=value`` pairs without what cannot change a result (softac.plot's NOT_SETTINGS: the
    seed, where the run is written, a preset's prose, ...); an env's kwargs key by key."""
    from softac.plot import NOT_SETTINGS, override_text

    def flat(d: dict, prefix: str) -> dict[str, str]:
        out = {}
        for k, v in d.items():
            out.update(flat(v, f"{prefix}{k}.") if isinstance(v, dict) and v else {f"{prefix}{k}": override_text(v)})
        return out
    return {k: v for k, v in flat(cfg, "").items() if not any(k == n or k.startswith(n + ".") for n in NOT_SETTINGS)}


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _runs_section(src: Source) -> list:
    """Every run's final eval and how its settings differ from the first run's (the seed is its own column)."""
    if not src.runs:
        return [Md(f"No run directories under `{_shown(src.root)}`.")]
    configs = {run: _run_config(run) for run in src.runs}
    first = src.runs[0]
    name = lambda run: f"{run.parent.relative_to(src.root).as_posix()}/{run.name}"
    ref = _settings(configs[first]) if configs[first] is not None else None
    lines = [f"| run | seed | env steps | final evaluation | settings that differ from {name(first)} |",
             "|---|---|---|---|---|"]
    for run in src.runs:
        cfg = configs[run]
        if cfg is None or ref is None:
            diff = "(config.yaml unreadable)"
        elif run == first:
            diff = "the reference (its config is below)"
        else:
            mine = _settings(cfg)
            # A key of the reference's learner that this run's learner has not (SAC's alpha beside TD3) is no
            # setting of this run: only the keys it has, and other sections' keys it leaves unset, differ.
            other_learner = mine.get("algo.name") != ref.get("algo.name")
            diff = ", ".join([f"`{k}={v}`" for k, v in mine.items() if ref.get(k) != v]
                             + [f"`{k}` unset" for k in ref if k not in mine
                                and not (other_learner and k.startswith("algo."))]) or "—"
        seed = cfg["run"].get("seed", run.name) if cfg and isinstance(cfg.get("run"), dict) else run.name
        steps, final = _final(run)
        lines.append("| " + " | ".join(_cell(str(c)) for c in (run.parent.relative_to(src.root).as_posix(), seed,
                                                                 steps, final, diff)) + " |")
    blocks = [Md("\n".join(lines))]
    if configs[first] is not None:
        blocks.append(Details(f"config of {name(first)}", [Code((first / "config.yaml").read_text(), "yaml")]))
    return blocks


def _eval_table(run: Path) -> str:
    """A single run's evaluations as a Markdown table (at most EVAL_ROWS, evenly spaced, the last one kept)."""
    from softac.envs.tasks import declared_metrics

    rows = read_csv(run / "eval.csv")
    keep = sorted({round(k * (len(rows) - 1) / (EVAL_ROWS - 1)) for k in range(EVAL_ROWS)}) if len(rows) > EVAL_ROWS \
        else range(len(rows))
    metrics = [m for m in declared_metrics([run]) if m.name in rows[0]]
    head = ["step", "return (mean ± std)", "episode length", *(m.label for m in metrics), "wall time"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for k in keep:
        r = rows[k]
        cells = [f"{int(r['step'])}", f"{r['return_mean']:.1f} ± {r.get('return_std', float('nan')):.1f}",
                 f"{r.get('length_mean', float('nan')):.0f}"]
        cells += [f"{100 * r[m.name]:.0f} %" if m.percent else f"{r[m.name]:.1f}" for m in metrics]
        cells.append(f"{r.get('time', float('nan')):.0f} s")
        lines.append("| " + " | ".join(cells) + " |")
    note = f"\n\n{len(keep)} of its {len(rows)} evaluations, evenly spaced." if len(keep) < len(rows) else ""
    return "\n".join(lines) + note


def _run_figures(run: Path) -> list:
    """A single run's curves, drawn from its logs now (a run directory keeps no figure of its own)."""
    from softac.plot import plot_runs, plot_training

    out = []
    with tempfile.TemporaryDirectory() as tmp:
        plot_runs([run], Path(tmp) / "eval.png")
        out.append(Figure((Path(tmp) / "eval.png").read_bytes(),
                          "Eval return (deterministic policy) against env steps and against training wall time."))
        if (run / "train.csv").exists() and read_csv(run / "train.csv"):
            plot_training({run.name: [run]}, Path(tmp) / "training.png")
            out.append(Figure((Path(tmp) / "training.png").read_bytes(),
                              "Training episodes' returns and lengths, each eval metric and each training loss."))
    return out


def _over_seeds(src: Source, table: str) -> list:
    """A comparison's intervals over seeds and its performance profile (softac.intervals), worked out here from
    the runs where its table was written before ``softac compare`` gave them."""
    from softac import intervals

    if intervals.HEADING in table:
        return []
    groups: dict[str, list[Path]] = {}
    for run in src.runs:
        groups.setdefault(run.parent.relative_to(src.root).as_posix(), []).append(run)
    scores = intervals.scores(groups)
    if not scores:
        return []
    blocks = [Md(_demote(intervals.markdown(scores) + "\nWorked out by `softac report` from each run's eval.csv: "
                         f"{MAIN_TABLE['compare']} was written without them.", drop_title=False))]
    if not (src.root / "comparison_profile.png").exists():
        with tempfile.TemporaryDirectory() as tmp:
            png = intervals.plot_profile(scores, Path(tmp) / "comparison_profile.png")
            blocks.append(Figure(png.read_bytes(), CAPTIONS["comparison_profile.png"]))
    return blocks


def _figures(src: Source, referenced: set[str]) -> list:
    caption = lambda p: CAPTIONS.get(p.name, p.stem.replace("_", " ").replace("-", " ").capitalize() + ".")
    return [Figure(p.read_bytes(), caption(p), p) for p in src.figures if p.name not in referenced]


def _attachments(src: Source, md_dir: Path) -> tuple[str, str]:
    """The CSV and YAML files beside the tables: download links in the page (data URIs), relative links in
    report.md."""
    page, md = [], []
    for p in src.files:
        size = p.stat().st_size
        if size > ATTACH_LIMIT:
            page.append(f"<li>{html.escape(p.name)} ({size / 1e6:.1f} MB, too big to carry in this page)</li>")
        else:
            mime = "text/csv" if p.suffix == ".csv" else "application/x-yaml"
            page.append(f'<li><a download="{html.escape(p.name)}" href="{_data_uri(p.read_bytes(), mime)}">'
                        f"{html.escape(p.name)}</a> ({size / 1e3:.1f} kB)</li>")
        md.append(f"- [{p.name}]({_relative(p, md_dir)})")
    return ("<ul>" + "".join(page) + "</ul>" if page else ""), "\n".join(md)


def sections(src: Source, outputs=()) -> tuple[str, str, list[tuple[str, str]], list[tuple[str, list]]]:
    """(title, summary, machine facts, [(section heading, blocks)]) of the page."""
    cfg = _run_config(src.runs[0]) if src.runs else None
    title = _title(src, cfg)
    texts = [t.read_text() for t in src.tables]
    referenced = {Path(m.group(2)).name for t in texts for m in _IMAGE.finditer(t)}
    results: list = []
    if src.kind == "run":
        results += [Md(_eval_table(src.root)), Md(f"Final evaluation: {_final(src.root)[1]}"), *_run_figures(src.root)]
    if src.tables:  # the command's own table, then the figures, then every further table
        results.append(Md(_demote(texts[0], drop_title=True), src.root))
    over_seeds = _over_seeds(src, texts[0] if src.tables else "") if src.kind == "compare" else []
    results += _figures(src, referenced) + over_seeds  # the table's figures first, then the statistics over seeds
    out = [("How it was made", _commands(src)), ("Results", results)]
    for path, text in zip(src.tables[1:], texts[1:]):
        heading = text.lstrip().splitlines()[0][2:].strip() if text.lstrip().startswith("# ") else path.stem
        out.append((heading, [Md(_demote(text, drop_title=True), src.root)]))
    if src.kind == "run":
        config = Code((src.root / "config.yaml").read_text(), "yaml")
        out.append(("Config", [Details("the run's config.yaml", [config])]))
    else:
        # A sweep's own files (its search space, the best settings as a preset) read best in full.
        own = [Details(f"`{p.name}`", [Code(p.read_text(), "yaml")]) for p in src.files if p.suffix == ".yaml"]
        out.append(("Runs", _runs_section(src) + own))
    if src.notes:
        out.append(("Left out", [Md("\n".join(f"- {n}" for n in src.notes))]))
    return title, _summary(src, cfg), machine(src.root, outputs), out


# --------------------------------------------------------------------------- writing
STYLE = """
:root { --fg: #1c2230; --muted: #5d6675; --line: #dce1e8; --head: #f2f4f8; --accent: #2f5bb7; }
* { box-sizing: border-box; }
body { margin: 0; background: #fff; color: var(--fg);
       font: 15px/1.5 system-ui, -apple-system, "Segoe UI", Roboto, "Helvetica Neue", Arial, sans-serif; }
main { max-width: 1200px; margin: 0 auto; padding: 28px 36px 56px; }
h1 { font-size: 25px; line-height: 1.25; margin: 0 0 6px; }
h2 { font-size: 19px; margin: 34px 0 10px; padding-bottom: 4px; border-bottom: 1px solid var(--line); }
h3 { font-size: 16px; margin: 22px 0 8px; }
p { margin: 8px 0; max-width: 70em; }
.lede { color: var(--muted); margin: 0 0 14px; }
dl.facts { display: grid; grid-template-columns: max-content 1fr; gap: 1px 16px; margin: 0; font-size: 13.5px; }
dl.facts dt { color: var(--muted); }
dl.facts dd { margin: 0; }
pre { background: #f6f8fa; border: 1px solid var(--line); border-radius: 6px; padding: 9px 12px; overflow-x: auto;
      font-size: 13.5px; line-height: 1.45; margin: 8px 0; }
pre code { font-size: inherit; }
p img, li img, td img { max-width: 100%; height: auto; }
code { font-family: ui-monospace, SFMono-Regular, Menlo, Consolas, "DejaVu Sans Mono", monospace; font-size: 0.9em; }
p code, li code, td code, dd code, summary code { background: #eff2f6; padding: 0 4px; border-radius: 4px; }
.scroll { overflow-x: auto; margin: 8px 0 14px; }
table { border-collapse: collapse; font-size: 13px; }
th, td { border: 1px solid var(--line); padding: 4px 8px; vertical-align: top; }
th { background: var(--head); text-align: left; font-weight: 600; }
th:first-child, td:first-child { white-space: nowrap; }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
td.center { text-align: center; }
tbody tr:nth-child(even) { background: #fafbfc; }
ul, ol { padding-left: 22px; margin: 8px 0; }
li { margin: 4px 0; }
li > p { margin: 2px 0; }
/* small figures side by side, a wide one on its own */
figure { display: inline-block; vertical-align: top; max-width: 100%; margin: 14px 18px 22px 0; }
figure img { max-width: 100%; height: auto; border: 1px solid var(--line); border-radius: 4px; }
figcaption { color: var(--muted); font-size: 13px; margin-top: 4px; }
figcaption .file { font-family: ui-monospace, Menlo, Consolas, monospace; font-size: 12px; margin-left: 6px; }
details { margin: 8px 0; }
summary { cursor: pointer; color: var(--accent); }
footer { margin-top: 44px; color: var(--muted); font-size: 12.5px; border-top: 1px solid var(--line);
         padding-top: 8px; }
@media print { details { display: block; } main { padding: 0; } }
"""


def render_html(title: str, summary: str, facts, parts) -> str:
    facts_html = "".join(f"<dt>{html.escape(k)}</dt><dd>{inline(v)}</dd>" for k, v in facts)
    body = [f"<header><h1>{html.escape(title)}</h1>", f'<p class="lede">{inline(summary)}</p>',
            f'<dl class="facts">{facts_html}</dl>', "</header>"]
    for heading, blocks in parts:
        content = blocks if isinstance(blocks, str) else _blocks_html(blocks)  # str: HTML already
        body.append(f"<section><h2>{inline(heading)}</h2>\n{content}\n</section>")
    body.append(f"<footer>Written by softac report on {html.escape(facts[0][1])}. This file holds every table and "
                f"figure itself; it loads nothing.</footer>")
    return (f'<!DOCTYPE html>\n{MARKER}\n<html lang="en"><head><meta charset="utf-8">\n'
            f'<meta name="viewport" content="width=device-width, initial-scale=1">\n'
            f"<title>{html.escape(title)}</title>\n<style>{STYLE}</style></head>\n<body><main>\n"
            + "\n".join(body) + "\n</main></body></html>\n")


def render_md(title: str, summary: str, facts, parts, md_dir: Path) -> str:
    out = [MARKER, "", f"# {title}", "", summary, "", *(f"- {k}: {v}" for k, v in facts)]
    for heading, blocks in parts:
        out += ["", f"## {heading}", "", blocks if isinstance(blocks, str) else _blocks_md(blocks, md_dir)]
    return "\n".join(out) + "\n"


def _outputs(root: Path, out) -> tuple[Path, Path]:
    """report.html and report.md: in ``root`` by default; ``out`` is an .html file (the .md beside it) or a folder."""
    if out is None:
        html_path = root / "report.html"
    else:
        html_path = Path(out) if str(out).endswith(".html") else Path(out) / "report.html"
    md_path = html_path.with_suffix(".md")
    for p in (html_path, md_path):
        if p.is_dir():
            raise ConfigError(f"{p} is a directory; --out takes an .html file or a folder to write report.html into")
        if p.exists() and not _ours(p):
            raise ConfigError(f"{p} exists and is not a report `softac report` wrote; it is left alone: "
                              f"give another --out")
    return html_path, md_path


def _write(path: Path, text: str) -> None:
    """All or nothing: the file is replaced only once the new one is complete."""
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    except OSError as e:
        if tmp.parent.is_dir():
            tmp.unlink(missing_ok=True)
        raise ConfigError(f"cannot write the report to {path}: {e.strerror or e}") from None


def make_report(root, out=None) -> dict[str, Path]:
    """Write ``report.html`` (self-contained) and ``report.md`` for a run, comparison or sweep directory;
    returns their paths."""
    root = Path(root)
    src = read_source(root)
    html_path, md_path = _outputs(root, out)
    title, summary, facts, parts = sections(src, (html_path, md_path))
    files_html, files_md = _attachments(src, md_path.parent)
    page_parts = parts + ([("Files", files_html)] if files_html else [])
    md_parts = parts + ([("Files", files_md)] if files_md else [])
    _write(html_path, render_html(title, summary, facts, page_parts))
    _write(md_path, render_md(title, summary, facts, md_parts, md_path.parent))
    return {"html": html_path, "md": md_path}


# --------------------------------------------------------------------------- the page as a browser draws it
def find_browser() -> str | None:
    """A Chromium or Chrome binary on PATH (Debian: `apt-get install chromium`), or None."""
    return next((path for name in BROWSERS if (path := shutil.which(name))), None)


def screenshot(page, png, size: tuple[int, int] = (1280, 2000), browser: str | None = None,
               timeout: float = 120) -> Path:
    """``page`` (an HTML file) as headless Chromium draws it in a ``size`` window, written to ``png``."""
    if not Path(page).is_file():
        raise ConfigError(f"no page {page} to draw")
    browser = browser or find_browser()
    if browser is None:
        raise ConfigError("no Chromium or Chrome on PATH for the screenshot (Debian: apt-get install chromium)")
    png = Path(png).resolve()
    png.parent.mkdir(parents=True, exist_ok=True)
    png.unlink(missing_ok=True)
    with tempfile.TemporaryDirectory() as profile:
        # No sandbox: it needs user namespaces a container (or root) lacks, and the page is our own, script-free file.
        cmd = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--no-first-run",
               f"--user-data-dir={profile}", f"--window-size={size[0]},{size[1]}", f"--screenshot={png}",
               Path(page).resolve().as_uri()]
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    if not png.exists():
        tail = (done.stderr or done.stdout).strip().splitlines()[-1:] or ["no output"]
        raise ConfigError(f"{browser} wrote no screenshot (exit {done.returncode}): {tail[0]}")
    return png
