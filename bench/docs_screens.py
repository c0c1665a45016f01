"""The documentation site as a browser draws it: build it, then screenshot its home, keys and results pages.

    .venv/bin/python bench/docs_screens.py [--out runs/docs-screens] [--size 1280 1600]

Builds the site strictly (as `make docs` does) into OUT/site, then draws OUT/home.png, OUT/keys.png and
OUT/results.png in headless Chromium (Debian: ``apt-get install chromium``), and prints for each page its size,
how much of the picture is ink rather than background and how far down the ink goes: a page that did not load
its stylesheet or lost its text shows it there. Open the PNGs to read them.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import matplotlib.image as mpimg

from softac.config import ConfigError
from softac.report import find_browser, screenshot

ROOT = Path(__file__).resolve().parents[1]
PAGES = {"home": "index.html", "keys": "keys/index.html", "results": "results/index.html"}


def ink(png: Path) -> tuple[float, float]:
    """The fraction of pixels darker than mid-grey, and how far down the picture (0-1) the last of them is."""
    rgb = mpimg.imread(png)[..., :3]
    dark = rgb.mean(-1) < 0.5
    rows = dark.any(axis=1).nonzero()[0]
    return float(dark.mean()), (float(rows[-1] + 1) / dark.shape[0]) if rows.size else 0.0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=ROOT / "runs" / "docs-screens")
    p.add_argument("--size", type=int, nargs=2, default=(1280, 1600), metavar=("WIDTH", "HEIGHT"))
    args = p.parse_args(argv)
    if find_browser() is None:
        print("error: no Chromium or Chrome on PATH (Debian: apt-get install chromium)", file=sys.stderr)
        return 2
    site = args.out / "site"
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site.resolve())],
                          cwd=ROOT, capture_output=True, text=True, env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})
    if done.returncode:
        print(done.stderr[-3000:], file=sys.stderr)
        print("error: the site does not build strictly (above)", file=sys.stderr)
        return 1
    print(f"built {site} in {time.perf_counter() - t0:.1f} s")
    for name, page in PAGES.items():
        try:
            png = screenshot(site / page, args.out / f"{name}.png", tuple(args.size))
        except ConfigError as e:
            print(f"error: {e}", file=sys.stderr)
            return 1
        share, depth = ink(png)
        print(f"{name}: {site / page} ({(site / page).stat().st_size / 1e3:.0f} kB) -> {png}; "
              f"ink {100 * share:.1f} % of the picture, down to {100 * depth:.0f} % of its height")
    return 0


if __name__ == "__main__":
    sys.exit(main())
