"""The documentation site: it builds strictly from the checkout, and its generated pages say what `softac keys`,
`softac presets` and the parsers say."""

import html
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from softac import cli

ROOT = Path(__file__).resolve().parents[1]


def _build(config: Path, out: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file", str(config),
                           "--site-dir", str(out)], capture_output=True, text=True, cwd=config.parent,
                          env={**os.environ, "NO_MKDOCS_2_WARNING": "1"}, timeout=300)


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    out = tmp_path_factory.mktemp("site")
    done = _build(ROOT / "mkdocs.yml", out)
    assert done.returncode == 0, done.stderr[-4000:]
    return out


def _text(page: Path) -> str:
    """A built page's article as plain text, whitespace collapsed."""
    article = re.search(r"<article.*?</article>", page.read_text(), re.S).group(0)
    # cells and blocks apart, inline marks (code, links, emphasis) joined to the words around them
    spaced = re.sub(r"</?(td|th|tr|p|li|div|h\d|br|pre|table|thead|tbody)\b[^>]*>", " ", article)
    return " ".join(html.unescape(re.sub(r"<[^>]+>", "", spaced)).split())


def _plain(text: str) -> str:
    """Printed text as the page shows it: ``code`` marks gone, whitespace collapsed."""
    return " ".join(re.sub(r"``?", "", text).split())


def _printed(capsys, argv) -> str:
    capsys.readouterr()
    assert cli.main(argv) == 0
    return capsys.readouterr().out


def _nav_pages(nav) -> list[str]:
    out = []
    for item in nav:
        value = next(iter(item.values())) if isinstance(item, dict) else item
        out += _nav_pages(value) if isinstance(value, list) else [value]
    return out


def test_the_site_builds_strictly_with_every_page(site):
    class Loader(yaml.SafeLoader):  # mkdocs.yml names a Python function (the slugs): read past it
        pass
    Loader.add_multi_constructor("tag:yaml.org,2002:python/", lambda loader, suffix, node: None)
    config = yaml.load((ROOT / "mkdocs.yml").read_text(), Loader=Loader)
    for page in _nav_pages(config["nav"]):
        built = site / ("index.html" if page == "index.md" else page[:-3] + "/index.html")
        assert built.exists(), page
    # docs/figures and docs/notes are part of the site; the figures the results page shows are carried.
    assert (site / "figures" / "profile-report000-racing.png").exists()
    results = (site / "results" / "index.html").read_text()
    assert 'src="../figures/report002-50k-eval.png"' in results
    # ... and the figures kept under results/, which the results page shows and BENCHMARKS.md links.
    assert (site / "kept" / "results" / "report001-3d" / "terms.png").read_bytes() == \
        (ROOT / "results" / "report001-3d" / "terms.png").read_bytes()
    assert 'src="../kept/results/report000-racing/comparison.png"' in results
    assert 'href="../kept/results/report001-3d/terms.png"' in results
    # BENCHMARKS.md and README's headline table are on the results page, GitHub's anchors kept.
    assert 'id="intervals-over-seeds"' in results and 'id="parking-highway-env-parking-v0-sac--her"' in results
    assert "Headline results" in results and "333.1 ± 3.4" in results
    # The API reference is read from the docstrings.
    api = _text(site / "api" / "index.html")
    assert "improvement_interval" in api and "StopTrainingOnRewardThreshold" in api and "Interval" in api
    assert "softac.config.Config" in api and ":class:" not in api  # the docstrings' Sphinx roles read as code


def test_the_generated_pages_match_softac_keys_and_presets(site, capsys):
    keys = _text(site / "keys" / "index.html")
    printed = _printed(capsys, ["keys"])
    lines = printed.splitlines()
    found = 0
    for i, line in enumerate(lines):
        m = re.match(r"^  (\S+) = (.*?)  \((.*)\)$", line)
        if not m:
            continue
        found += 1
        key, default, kind = m.groups()
        doc = lines[i + 1].strip()
        row = f"{key} {_plain(default)} {_plain(kind)} {_plain(doc)}"
        assert row in keys, row
    assert found > 150 and found == len(re.findall(r"<tr>", (site / "keys" / "index.html").read_text())) - \
        len(re.findall(r"\[[^\]]+\]\n", printed))  # a row per key, plus each section's header row

    presets = _text(site / "presets" / "index.html")
    rows = _printed(capsys, ["presets"]).splitlines()
    assert len(rows) > 30
    for line in rows:
        name, desc = line.split(None, 1)
        assert f"{name} {_plain(desc.removeprefix('(softac sweep) '))}" in presets, line


def test_the_command_line_page_has_every_command(site):
    page = _text(site / "cli" / "index.html")
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for name, p in sub.choices.items():
        assert f"softac {name}" in page and f"usage: softac {name}" in page
        for action in p._actions:
            for opt in action.option_strings:
                if action.help != "==SUPPRESS==":
                    assert opt in page, (name, opt)
    assert "softac pretrain dino" in page


def test_a_broken_link_stops_the_build(tmp_path):
    # A copy of the site's sources without the slow parts: the API page is a title alone, and the hooks (which import
    # softac for the generated pages) are left out, the results page filled in and its figures carried here instead.
    sys.path.insert(0, str(ROOT / "docs"))
    try:
        import hooks
    finally:
        sys.path.remove(str(ROOT / "docs"))
    shutil.copytree(ROOT / "docs", tmp_path / "docs")
    (tmp_path / "mkdocs.yml").write_text((ROOT / "mkdocs.yml").read_text().replace("hooks:\n  - docs/hooks.py\n", ""))
    (tmp_path / "docs" / "api.md").write_text("# API reference\n")
    results = tmp_path / "docs" / "results.md"
    results.write_text(hooks.MARKER.sub(lambda m: hooks.GENERATED[m.group(1)](), results.read_text()))
    for png in (ROOT / "results").rglob("*.png"):
        kept = tmp_path / "docs" / hooks.KEPT / png.relative_to(ROOT)
        kept.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(png, kept)
    done = _build(tmp_path / "mkdocs.yml", tmp_path / "site")
    assert done.returncode == 0, done.stderr[-3000:]  # so far, the copy builds
    own_env = tmp_path / "docs" / "own-env.md"
    own_env.write_text(own_env.read_text() + "\nSee [the missing page](no-such-page.md).\n")
    done = _build(tmp_path / "mkdocs.yml", tmp_path / "site")
    assert done.returncode != 0 and "no-such-page.md" in done.stderr
