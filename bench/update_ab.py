"""One SAC update at two commits, side by side in one process: ms per update of each, alternating bursts.

    .venv/bin/python bench/update_ab.py --against HEAD~1                       # SAC's step: the parent vs this tree
    .venv/bin/python bench/update_ab.py --against 2469001 --variant crossq    # CrossQ (Hardcore's sizes)
    .venv/bin/python bench/update_ab.py --against 2469001 --variant tqc

Why in one process: on a shared CPU two runs of one command differ by up to 30 % (other tenants, a sibling
hyper-thread), more than most changes to an update; bursts of the two alternating in one process see the same
machine. The older commit's package is taken from git (``git archive REV src/softac``), renamed ``softac_at_rev``
in a temporary directory and imported beside the tree's own ``softac``. Each side's learner is built as a run
builds it (``algo.compile: on``, ``algo.precision: auto``, denormals flushed) on a replay of random transitions;
its single-source step (TQC's too). Times the update alone; bench/speed.py --gate times the whole loop.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tarfile
import tempfile
from io import BytesIO
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from update_pair import alternating_bursts, make_learner  # noqa: E402 (bench/ on the path first)

VARIANTS = {  # (side, critic kind, hidden sizes): SAC as bipedal-walker-sac has it, TQC and CrossQ as the Hardcore
    # pilots (update_pair.make_learner's sides: the single-source step, or it with CrossQ's settings)
    "sac": ("single-source", "ensemble", (256, 256)),
    "tqc": ("single-source", "quantile", (400, 300)),
    "crossq": ("crossq", "quantile", (400, 300)),
}
RENAMED = "softac_at_rev"


def package_at(rev: str, into: Path) -> None:
    """``src/softac`` at git revision ``rev`` as the package ``softac_at_rev`` under ``into``."""
    root = Path(__file__).resolve().parent.parent
    try:
        tar = subprocess.run(["git", "archive", rev, "src/softac"], cwd=root, capture_output=True, check=True).stdout
    except subprocess.CalledProcessError as e:
        raise SystemExit(f"--against: git cannot read src/softac at {rev!r} ({e.stderr.decode().strip()})")
    with tarfile.open(fileobj=BytesIO(tar)) as t:
        t.extractall(into, filter="data")
    (into / "src" / "softac").rename(into / RENAMED)
    word = re.compile(r"\bsoftac(?=[.:\s\"'])")  # the package's own name, not softac-run or SOFTAC_ variables
    for f in (into / RENAMED).rglob("*.py"):
        f.write_text(word.sub(RENAMED, f.read_text()))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--against", required=True, help="the git revision to compare this tree with")
    p.add_argument("--variant", choices=sorted(VARIANTS), default="sac")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--rounds", type=int, default=12)
    p.add_argument("--burst", type=int, default=30, help="updates per timed burst")
    args = p.parse_args(argv)
    side, critic, hidden = VARIANTS[args.variant]
    with tempfile.TemporaryDirectory() as tmp:
        package_at(args.against, Path(tmp))
        sys.path.insert(0, tmp)
        sides = {rev: make_learner(side, critic, hidden, args.threads, package)
                 for rev, package in ((args.against, RENAMED), ("tree", "softac"))}
        med = alternating_bursts(sides, args.rounds, args.burst)
    names = list(med)
    for side in names:
        print(f"{args.variant} at {side:>10}: {med[side]:.2f} ms per update (median of {args.rounds} bursts of "
              f"{args.burst})")
    print(f"tree / {args.against} time: {med['tree'] / med[args.against]:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
