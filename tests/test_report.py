"""softac report: a comparison, a sweep and a single run as one self-contained page; refusals; the page in Chromium."""

import base64
import os
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
import yaml

import softac
from softac import cli
from softac.config import load_config, save_yaml
from softac.report import MARKER, find_browser, make_report, screenshot

RACING = Path(__file__).resolve().parents[1] / "results" / "report000-racing"


class _Refs(HTMLParser):
    """Every src/href attribute of a page, and its tables."""

    def __init__(self):
        super().__init__()
        self.refs, self.tables = [], 0

    def handle_starttag(self, tag, attrs):
        self.tables += tag == "table"
        self.refs += [(tag, v) for k, v in attrs if k in ("src", "href")]


def _parse(page: str) -> _Refs:
    refs = _Refs()
    refs.feed(page)
    return refs


def _images(page: str) -> list[bytes]:
    return [base64.b64decode(v.split(",", 1)[1]) for tag, v in _parse(page).refs if tag == "img"]


def _pipe_tables(text: str) -> int:
    """Markdown tables in ``text``: one per header rule row."""
    return sum(bool(re.fullmatch(r"\|(\s*:?-+:?\s*\|)+", line.strip())) for line in text.splitlines())


@pytest.fixture
def racing(tmp_path):
    """A copy of report 000's comparison (its tables, figures and the runs' logs) as git keeps it: not the checkpoints
    (1-2 GB each), TensorBoard events or runs still training that a checkout which trains there also holds."""
    if not (RACING / "comparison.md").exists():
        pytest.skip("results/report000-racing is not in this checkout")
    listed = subprocess.run(["git", "-C", str(RACING), "ls-files", "-z", "."], capture_output=True, text=True)
    if listed.returncode or not listed.stdout:
        pytest.skip("not a git checkout: which of results/ is the kept comparison is git's to say")
    out = tmp_path / "report000-racing"
    for name in listed.stdout.split("\0")[:-1]:
        (out / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(RACING / name, out / name)
    return out


def test_a_comparison_becomes_one_page_with_its_tables_figures_and_runs(racing, capsys):
    assert cli.main(["report", str(racing)]) == 0
    page = (racing / "report.html").read_text()
    assert MARKER in page.splitlines()[1]
    assert ("<h1>Report 000 fig. 10 - symmetric, asymmetric, DINO-asymmetric (random-init and DINO-pretrained ViT) "
            "and state-only SAC") in page
    # The command from the table's header, and the experiment file it names.
    assert "<pre><code>softac compare report000-racing</code></pre>" in page
    assert "out_dir: results/report000-racing" in page
    # Every Markdown table of comparison.md and carracing.md is an HTML table, plus the runs' table: the comparison,
    # the scores' summary and one evaluation curve per run.
    tables = sum(_pipe_tables((racing / f).read_text()) for f in ("comparison.md", "carracing.md"))
    assert tables == 2 + len(list(racing.glob("*/seed*/eval.csv"))) and _parse(page).tables == tables + 3
    assert '<td class="num">268.2 ± 20.3</td>' in page and '<td class="num">874.8 ± 11.6</td>' in page
    # The comparison's table predates the intervals over seeds: the report works them out from the runs (IQM and
    # mean with intervals, and P(row beats column): two more tables), with the performance profile drawn now.
    assert "Over seeds: intervals and probability of improvement</h3>" in page and "worked out by" in page.lower()
    symmetric = re.search(r"<tr><td>symmetric</td><td class=\"num\">3</td>.*?</tr>", page).group(0)
    finals = sorted(float(open(racing / "symmetric" / f"seed{k}" / "eval.csv").read().split()[-1].split(",")[1])
                    for k in range(3))
    assert ", ".join(f"{v:.1f}" for v in finals) in symmetric
    # The figures, byte for byte, then the profile.
    images = _images(page)
    assert images[:2] == [(racing / f).read_bytes() for f in ("comparison.png", "comparison_training.png")]
    assert len(images) == 3 and images[2][:4] == b"\x89PNG" and "Performance profile" in page
    # Per run: the final eval as written, and what differs from the first run (symmetric seed 0: the actor reads
    # the car state too).
    final = (racing / "asymmetric" / "seed2" / "final_eval.txt").read_text().strip()
    row = re.search(r"<tr><td>asymmetric</td><td class=\"num\">2</td>.*?</tr>", page).group(0)
    assert final in row and "<code>algo.actor_keys=[image]</code>" in row and "run.seed" not in row
    assert "<tr><td>symmetric</td><td class=\"num\">1</td><td class=\"num\">150000 of 150000</td>" in page
    state_only = re.search(r"<tr><td>state-only</td><td class=\"num\">0</td>.*?</tr>", page).group(0)
    assert "<code>run.total_steps=250000</code>" in state_only
    # The machine and the date.
    if Path("/proc/cpuinfo").exists():
        cpu = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
        assert f"<dd>{cpu}, {os.cpu_count()} logical cores</dd>" in page
    assert f"<dt>softac</dt><dd>{softac.__version__}</dd>" in page
    assert re.search(r"<dt>written</dt><dd>\d{4}-\d\d-\d\d \d\d:\d\d UTC</dd>", page)
    assert "not in a git checkout" in page  # tmp_path
    md = (racing / "report.md").read_text()
    assert md.startswith(MARKER) and "![" in md and "](comparison.png)" in md and "](comparison_training.png)" in md
    assert "| symmetric | sac | 3 | 150000 | 268.2 ± 20.3 |" in md and "## Runs" in md
    assert capsys.readouterr().out.strip() == f"wrote {racing / 'report.html'} and {racing / 'report.md'}"

    # A report is a report of the results only: written again, it does not report itself.
    assert cli.main(["report", str(racing)]) == 0
    assert _parse((racing / "report.html").read_text()).tables == tables + 3


def test_the_page_is_self_contained(racing):
    page = make_report(racing)["html"].read_text()
    refs = _parse(page).refs
    assert refs and all(v.startswith("data:") for _, v in refs), [v[:60] for _, v in refs if not v.startswith("data:")]
    assert not re.search(r"(src|href)\s*=\s*[\"']?\s*(https?:|//|file:)", page)
    assert "@import" not in page and "url(" not in page
    # The CSV rides along as a download.
    link = next(v for tag, v in refs if tag == "a")
    assert base64.b64decode(link.split(",", 1)[1]) == (racing / "comparison.csv").read_bytes()


def test_a_report_of_a_checkout_gives_its_commit(tmp_path):
    if not (RACING / "comparison.md").exists():
        pytest.skip("results/report000-racing is not in this checkout")
    commit = subprocess.run(["git", "-C", str(RACING), "rev-parse", "HEAD"], capture_output=True, text=True).stdout
    if not commit:
        pytest.skip("not a git checkout")
    # A report writes report.html and report.md only; a comparison training in this checkout meanwhile writes
    # files of its own, so only the names a report could write are compared.
    written = lambda: sorted(p for p in RACING.rglob("*") if p.name.startswith(("report", "racing")))
    before = written()
    out = make_report(RACING, tmp_path / "racing.html")
    assert out == {"html": tmp_path / "racing.html", "md": tmp_path / "racing.md"}
    assert written() == before  # --out elsewhere: nothing written beside the results
    page = out["html"].read_text()
    assert f"<code>{commit[:12]}</code>" in page
    assert "softac train results/report000-racing/&lt;learner&gt;/seed&lt;k&gt;/config.yaml" in page
    # report.md links the figures where they are.
    assert f"]({os.path.relpath(RACING / 'comparison.png', tmp_path)})" in out["md"].read_text()


def _fake_run(run_dir: Path, lr: float, seed: int, returns: list[float], finished: bool) -> None:
    cfg = load_config("pendulum", [f"algo.lr_actor={lr}", f"run.seed={seed}", "run.total_steps=600"])
    run_dir.mkdir(parents=True)
    save_yaml(cfg, run_dir / "config.yaml")
    rows = ["step,return_mean,return_std,length_mean,time"]
    rows += [f"{200 * (k + 1)},{r},1.0,200,{k + 1}" for k, r in enumerate(returns)]
    (run_dir / "eval.csv").write_text("\n".join(rows) + "\n")
    if finished:
        (run_dir / "final_eval.txt").write_text(f"return {returns[-1]:.1f} ± 1.0 over 10 episodes\n")


def _png(path: Path, color) -> None:
    import matplotlib.pyplot as plt

    plt.imsave(path, np.tile(np.array(color, dtype=float), (40, 60, 1)))


def test_a_sweep_dir_by_its_file_names(tmp_path):
    sweep = tmp_path / "sweep-lr"
    _fake_run(sweep / "trials" / "0000" / "seed0", 3e-4, 0, [-900.0, -400.0, -180.0], True)
    _fake_run(sweep / "trials" / "0000" / "seed1", 3e-4, 1, [-950.0, -500.0, -200.0], True)
    _fake_run(sweep / "trials" / "0001" / "seed0", 1e-3, 0, [-1000.0, -1100.0], False)  # pruned
    (sweep / "sweep.md").write_text(
        "# Sweep: Pendulum-v1 SAC learning rate\n\n`softac sweep experiments/pendulum-lr.yaml` (2 trials)\n\n"
        "| trial | algo.lr_actor | objective | status |\n|---|---|---|---|\n"
        "| 0000 | 0.0003 | -190.0 | complete |\n| 0001 | 0.001 | -1100.0 | pruned |\n\n"
        "![objective per trial](objective.png)\n")
    (sweep / "sweep.csv").write_text("trial,algo.lr_actor,objective,status\n0000,0.0003,-190.0,complete\n")
    (sweep / "sweep.yaml").write_text("description: lr\nsweep:\n  space: {algo.lr_actor: {loguniform: [1e-4, 1e-2]}}\n")
    save_yaml(load_config("pendulum", ["algo.lr_actor=0.0003"]), sweep / "best.yaml")
    _png(sweep / "objective.png", [1.0, 0.5, 0.0])
    _png(sweep / "importances.png", [0.0, 0.4, 1.0])

    out = make_report(sweep)
    page = out["html"].read_text()
    assert "<h1>Sweep: Pendulum-v1 SAC learning rate</h1>" in page
    assert "softac sweep experiments/pendulum-lr.yaml" in page
    assert f"<code>softac train {sweep}/best.yaml</code>" in page
    assert '<td class="num">-1100.0</td><td>pruned</td>' in page
    # The figure the table shows stands where it shows it; the other one joins the figures.
    assert _images(page) == [(sweep / "objective.png").read_bytes(), (sweep / "importances.png").read_bytes()]
    assert "<figcaption>objective per trial</figcaption>" in page and "<figcaption>Importances." in page
    # Trials by name, seeds in order; the settings the sweep chose are the difference; a pruned trial stopped.
    rows = re.findall(r"<tr><td>(trials/\d+)</td><td class=\"num\">(\d)</td>.*?</tr>", page)
    assert rows == [("trials/0000", "0"), ("trials/0000", "1"), ("trials/0001", "0")]
    last = re.search(r"<tr><td>trials/0001</td>.*?</tr>", page).group(0)
    assert "<code>algo.lr_actor=0.001</code>" in last and "unfinished: last eval -1100.0 ± 1.0 at step 400" in last
    assert "return -200.0 ± 1.0 over 10 episodes" in page
    assert "loguniform: [1e-4, 1e-2]" in page and "lr_actor: 0.0003" in page  # sweep.yaml and best.yaml in full
    kinds = {v.split(";")[0] for _, v in _parse(page).refs}
    assert kinds == {"data:image/png", "data:text/csv", "data:application/x-yaml"}
    md = out["md"].read_text()
    assert "![objective per trial](objective.png)" in md and "[best.yaml](best.yaml)" in md


def test_a_single_run(tmp_path, tiny_cfg):
    from softac.train import train

    run = tmp_path / "run"
    train(tiny_cfg("run.total_steps=300", "run.eval_every=100"), run_dir=run)
    out = tmp_path / "sent"
    assert cli.main(["report", str(run), "--out", str(out)]) == 0
    page = (out / "report.html").read_text()
    assert "A <code>softac train</code> run" in page and "Pendulum-v1 with sac, seed 0, 300 env steps of 300" in page
    assert f"<pre><code>softac train {run}/config.yaml</code></pre>" in page
    steps = re.findall(r"<tr><td class=\"num\">(\d+)</td>", page)
    assert steps == ["100", "200", "300"]
    assert (run / "final_eval.txt").read_text().strip() in page
    assert len(_images(page)) == 2 and all(im[:4] == b"\x89PNG" for im in _images(page))  # eval and training curves
    assert (out / "report.md").read_text().count("](data:image/png;base64,") == 2  # drawn here: no file to link


def test_bad_input_is_refused_in_one_line(tmp_path, capsys, racing):
    def refused(*args) -> str:
        assert cli.main(["report", *map(str, args)]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and err.count("\n") == 1, err
        return err

    assert "no directory" in refused(tmp_path / "nowhere")
    (tmp_path / "notes.txt").write_text("hello")
    assert "is a file" in refused(tmp_path / "notes.txt")
    assert "not a softac directory" in refused(tmp_path)
    shutil.copytree(racing / "symmetric", tmp_path / "half" / "symmetric")
    assert "no comparison.md" in refused(tmp_path / "half")
    (tmp_path / "fresh").mkdir()
    (tmp_path / "fresh" / "config.yaml").write_text("run: {seed: 0}\n")
    assert "no evaluation yet" in refused(tmp_path / "fresh")
    (tmp_path / "sweep" / "trials").mkdir(parents=True)
    assert "no sweep.md" in refused(tmp_path / "sweep")

    # A file the report did not write is never overwritten; a folder under a file cannot be written.
    (racing / "report.html").write_text("my own notes")
    assert "not a report" in refused(racing)
    assert (racing / "report.html").read_text() == "my own notes" and not (racing / "report.md").exists()
    assert "cannot write" in refused(racing, "--out", tmp_path / "notes.txt" / "report.html")
    assert "not a report" in refused(racing, "--out", racing / "carracing.html")  # carracing.md beside it
    assert (racing / "carracing.md").read_text() == (RACING / "carracing.md").read_text()


def _orange(picture: np.ndarray) -> int:
    """Pixels of matplotlib's second colour (tab:orange, the asymmetric curve), which no text or style has."""
    r, g, b = picture[..., 0], picture[..., 1], picture[..., 2]
    return int(((r > 0.85) & (g > 0.35) & (g < 0.65) & (b < 0.3)).sum())


@pytest.mark.skipif(find_browser() is None, reason="no Chromium or Chrome on PATH (Debian: apt-get install chromium)")
def test_the_page_in_a_headless_browser(racing, tmp_path):
    import matplotlib.image as mpimg

    for extra in ("carracing.md", "comparison_training.png"):  # the table and one figure: a small page
        (racing / extra).unlink()
    # 2400 px: the comparison's table of 10 learners alone fills the first 1600
    png = screenshot(make_report(racing)["html"], tmp_path / "page.png", size=(1280, 2400))
    picture = mpimg.imread(png)[..., :3]
    assert picture.shape == (2400, 1280, 3)
    gray = picture.mean(-1)
    ink = gray < 0.5  # text and lines
    assert gray.std() > 0.1 and 0.01 < ink.mean() < 0.5
    # Text from top to bottom of the page (the header, the tables, the figure, the runs), not one blot.
    rows_with_ink = ink.any(1)
    assert rows_with_ink[:200].any() and rows_with_ink[800:].any() and rows_with_ink.mean() > 0.3
    # The embedded figure was decoded and drawn: its orange curve is in the picture.
    assert _orange(picture) > 300
