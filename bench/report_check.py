"""The page a user sends, as a browser draws it: ``softac report`` of report 000's comparison in headless Chromium.

    .venv/bin/python bench/report_check.py [DIR] [--out runs/report-check] [--size 1280 2000]

Writes OUT/report.html and OUT/report.md for DIR (default ``results/report000-racing``), then OUT/report.png, the
page's first screen as Chromium draws it, and prints what to look for in it: the page's size and what it carries
(tables, figures, anything it would fetch: none), and in the picture how much is ink rather than background, how far
down the page the ink goes, and the pixels of the figure's orange curve (matplotlib's second colour, which no text or
style of the page has), which only a page whose embedded figures decoded shows. Open OUT/report.png to see it.
Needs a Chromium (Debian: ``apt-get install chromium``).
"""

from __future__ import annotations

import argparse
import re
import sys
import time
from pathlib import Path

import matplotlib.image as mpimg

from softac.config import ConfigError
from softac.report import find_browser, make_report, screenshot


def picture_figures(png: Path) -> dict:
    """Ink (pixels darker than mid-grey), the rows of the picture with ink, and the orange curve's pixels."""
    rgb = mpimg.imread(png)[..., :3]
    ink = rgb.mean(-1) < 0.5
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    return {"width": rgb.shape[1], "height": rgb.shape[0], "ink": float(ink.mean()),
            "rows_with_ink": float(ink.any(1).mean()), "grey_std": float(rgb.mean(-1).std()),
            "orange": int(((r > 0.85) & (g > 0.35) & (g < 0.65) & (b < 0.3)).sum())}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("dir", nargs="?", default="results/report000-racing")
    p.add_argument("--out", default="runs/report-check", help="folder for report.html, report.md and report.png")
    p.add_argument("--size", type=int, nargs=2, default=(1280, 2000), metavar=("WIDTH", "HEIGHT"))
    args = p.parse_args()
    if find_browser() is None:
        print("error: no Chromium or Chrome on PATH (Debian: apt-get install chromium)", file=sys.stderr)
        return 2
    try:
        t0 = time.perf_counter()
        out = make_report(args.dir, args.out)
        t1 = time.perf_counter()
        png = screenshot(out["html"], Path(args.out) / "report.png", tuple(args.size))
        t2 = time.perf_counter()
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    page = out["html"].read_text()
    refs = re.findall(r"""(?:src|href)="([^"]*)\"""", page)
    outside = [r for r in refs if not r.startswith("data:")]
    print(f"{out['html']}: {len(page) / 1e6:.2f} MB, {page.count('<table>')} tables, {page.count('<img ')} images, "
          f"{len(refs) - len(outside)} data: URIs, {len(outside)} references to anything else; "
          f"written in {t1 - t0:.1f} s")
    print(f"{out['md']}: {out['md'].stat().st_size / 1e3:.1f} kB")
    f = picture_figures(png)
    print(f"{png}: {f['width']}x{f['height']} drawn in {t2 - t1:.1f} s; ink {100 * f['ink']:.1f} % of the pixels, "
          f"in {100 * f['rows_with_ink']:.0f} % of the rows; grey std {f['grey_std']:.3f}; "
          f"{f['orange']} orange curve pixels")
    ok = not outside and f["ink"] > 0.01 and f["rows_with_ink"] > 0.3 and f["orange"] > 300
    print("the page draws: text down the screen and the embedded figure" if ok else
          "CHECK FAILED: a blank page, a page without its figure, or one that loads something")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
