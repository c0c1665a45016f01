"""BENCHMARKS' multi-seed rows again, from the per-run logs kept under results/, with interval estimates over seeds.

    .venv/bin/python bench/intervals.py [--results results] [--figures DIR] [--coverage]

For each experiment in results/ whose learners have two or more runs, each run's figure as BENCHMARKS quotes it
(the final evaluation's mean return; report 000's CarRacing-v3 score, RUN/carracing_score.json; report 001's 3D
biped's 100-episode success rate, RUN/eval100.txt), then per learner mean ± std, the IQM and the mean with 95 %
stratified bootstrap intervals (softac.stats, rliable's estimators), and the probability that a run of one learner
beats a run of another, with its interval. Prints Markdown. ``--figures DIR`` also draws each experiment's
performance profile as DIR/profile-<experiment>.png. ``--coverage`` adds how often a 95 % interval of the mean and
of the IQM holds the truth on simulated seeds (normal scores, 2,000 experiments of each size): what an interval
over 3 or 5 seeds can be trusted for.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

import numpy as np

from softac import intervals
from softac import stats as S

ROOT = Path(__file__).resolve().parents[1]


def carracing_score(run: Path) -> float | None:
    """The CarRacing-v3 score of the run's last step (bench/report000_racing.py), None where it has none."""
    path = run / "carracing_score.json"
    if not path.exists():
        return None
    score = json.loads(path.read_text())
    last = intervals.final_return(run)
    rows = (run / "eval.csv").read_text().strip().splitlines()
    step = int(float(rows[-1].split(",")[0])) if len(rows) > 1 else None
    return float(score["return_mean"]) if last is not None and score.get("step") == step else None


def success_100(run: Path) -> float | None:
    """The 100-episode success rate in percent (`softac eval RUN --episodes 100` > RUN/eval100.txt)."""
    path = run / "eval100.txt"
    m = re.search(r"success rate ([\d.]+)%", path.read_text()) if path.exists() else None
    return float(m.group(1)) if m else None


# experiment -> (what a run's figure is, how it is read); anything else: the final evaluation's mean return.
FIGURES = {
    "report000-racing": ("CarRacing-v3 score (5 tracks, last checkpoint)", carracing_score),
    "report001-3d": ("success over 100 episodes at 300k (%)", success_100),
}
DEFAULT = ("final eval return", intervals.final_return)


def experiment_scores(root: Path) -> tuple[str, dict[str, np.ndarray]]:
    what, read = FIGURES.get(root.name, DEFAULT)
    groups: dict[str, list[float]] = {}
    for run in sorted(root.glob("*/seed*"), key=lambda p: (p.parent.name, int(p.name[4:]) if p.name[4:].isdigit() else 0)):
        value = read(run) if (run / "eval.csv").exists() else None
        if value is not None and np.isfinite(value):
            groups.setdefault(run.parent.name, []).append(value)
    return what, {k: np.asarray(v) for k, v in groups.items() if len(v) >= 2}


def coverage(sizes=(3, 5, 10, 20), experiments: int = 2000, reps: int = 2000, seed: int = 0) -> str:
    """How often the 95 % percentile interval holds the population's mean (= its IQM: normal scores)."""
    rng = np.random.default_rng(seed)
    lines = ["| runs | mean: 95 % interval holds the truth | IQM: 95 % interval holds the truth |", "|---|---|---|"]
    for n in sizes:
        data = rng.normal(0.0, 1.0, size=(experiments, n))
        hit = {}
        for stat in ("mean", "iqm"):
            ivs = [S.interval(d, stat, reps=reps, seed=k) for k, d in enumerate(data)]
            hit[stat] = np.mean([iv.low <= 0.0 <= iv.high for iv in ivs])
        lines.append(f"| {n} | {100 * hit['mean']:.1f} % | {100 * hit['iqm']:.1f} % |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--results", type=Path, default=ROOT / "results", help="the directory of kept comparisons")
    p.add_argument("--figures", type=Path, help="also write each experiment's performance profile here")
    p.add_argument("--coverage", action="store_true", help="also measure the intervals' coverage on simulated seeds")
    args = p.parse_args(argv)
    if not args.results.is_dir():
        print(f"error: no directory {args.results}", file=sys.stderr)
        return 2
    out = [f"Interval estimates over seeds from the runs' logs in `{args.results.relative_to(ROOT) if args.results.is_relative_to(ROOT) else args.results}` "
           f"(95 % stratified bootstrap percentile intervals, {S.REPS:,} draws, seed {S.SEED}; IQM with fewer than 4 runs "
           "is the mean)."]
    for root in sorted(d for d in args.results.iterdir() if d.is_dir()):
        what, by_label = experiment_scores(root)
        if not by_label:
            continue
        est = intervals.estimates(by_label)
        out += ["", f"### {root.name}: {what}", "",
                "| learner | runs | per run | mean ± std | IQM [95 % CI] | mean [95 % CI] |", "|---|---|---|---|---|---|"]
        for label, v in by_label.items():
            out.append(f"| {label} | {len(v)} | {', '.join(f'{x:.1f}' for x in v)} | {v.mean():.1f} ± {v.std():.1f} | "
                       f"{est[label]['iqm'].text()} | {est[label]['mean'].text()} |")
        if len(by_label) > 1:
            out += ["", "| P(a run of X beats a run of Y) | [95 % CI] |", "|---|---|"]
            for r in intervals.pairs(by_label):
                if r["x"] < r["y"]:
                    out.append(f"| {r['x']} > {r['y']} | {r['p_x_beats_y']:.2f} [{r['ci_low']:.2f}, {r['ci_high']:.2f}] |")
        if args.figures:
            png = intervals.plot_profile(by_label, args.figures / f"profile-{root.name}.png", root.name, what)
            out.append(f"\nwrote {png}")
    if args.coverage:
        out += ["", "### Coverage on simulated seeds (normal scores, 2,000 experiments per size, 2,000 draws each)", "",
                coverage()]
    print("\n".join(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
