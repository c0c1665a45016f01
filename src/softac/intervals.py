"""A comparison's figures over seeds as :mod:`softac.stats` estimates them, for ``softac compare`` and
``softac report``: per learner the IQM and the mean of the runs' final eval returns with 95 % stratified bootstrap
intervals, the probability that a run of one learner beats a run of another (every pair, with its interval), and
the performance profile (the fraction of runs above each return) as a figure.

A run's score is its final evaluation's mean return (the last row of ``RUN/eval.csv``): the figure the comparison
table's "final eval return" column averages.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from softac import stats as S
from softac.log import read_csv

HEADING = "## Over seeds: intervals and probability of improvement"


def final_return(run_dir: Path) -> float | None:
    """The run's last evaluation's mean return, None before its first evaluation."""
    path = Path(run_dir) / "eval.csv"
    rows = read_csv(path) if path.exists() else []
    return float(rows[-1]["return_mean"]) if rows else None


def scores(groups: dict[str, list]) -> dict[str, np.ndarray]:
    """label -> the final eval return of each of its runs that has one (labels without any are left out)."""
    out = {}
    for label, dirs in groups.items():
        vals = [v for v in map(final_return, dirs) if v is not None and np.isfinite(v)]
        if vals:
            out[label] = np.asarray(vals)
    return out


def estimates(by_label: dict[str, np.ndarray]) -> dict[str, dict[str, S.Interval]]:
    """label -> {"iqm": Interval, "mean": Interval}."""
    return {label: {k: S.interval(v, k) for k in S.STATISTICS} for label, v in by_label.items()}


def row_fields(est: dict[str, S.Interval]) -> dict[str, float]:
    """The comparison CSV's columns of one learner's estimates (its mean is the table's final_return_mean)."""
    iqm, mean = est["iqm"], est["mean"]
    return {"final_return_iqm": iqm.point, "final_return_iqm_ci_low": iqm.low, "final_return_iqm_ci_high": iqm.high,
            "final_return_mean_ci_low": mean.low, "final_return_mean_ci_high": mean.high}


def pairs(by_label: dict[str, np.ndarray]) -> list[dict]:
    """P(a run of ``x`` beats a run of ``y``) for every ordered pair of learners, with its interval. Each pair is
    bootstrapped once: P(y beats x) = 1 - P(x beats y) on every draw, so its interval is the mirror image."""
    labels, found = list(by_label), {}
    for i, x in enumerate(labels):
        for y in labels[i + 1:]:
            found[(x, y)] = S.improvement_interval(by_label[x], by_label[y])
    out = []
    for x in labels:
        for y in labels:
            if x == y:
                continue
            iv = found.get((x, y))
            p, low, high = (iv.point, iv.low, iv.high) if iv else (1 - found[(y, x)].point, 1 - found[(y, x)].high,
                                                                    1 - found[(y, x)].low)
            out.append({"x": x, "y": y, "p_x_beats_y": p, "ci_low": low, "ci_high": high,
                        "runs_x": len(by_label[x]), "runs_y": len(by_label[y])})
    return out


def pairs_csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, ["x", "y", "p_x_beats_y", "ci_low", "ci_high", "runs_x", "runs_y"], lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


def markdown(by_label: dict[str, np.ndarray], pair_rows: list[dict] | None = None,
             est: dict[str, dict[str, S.Interval]] | None = None) -> str:
    """The section ``softac compare`` writes below its table (and ``softac report`` adds where a comparison's
    table predates it): each learner's IQM and mean with intervals beside mean ± std, then P(row beats column)."""
    if not by_label:  # no run with a finite final return
        return ""
    est = est if est is not None else estimates(by_label)
    pair_rows = pair_rows if pair_rows is not None else pairs(by_label)
    few = min(len(v) for v in by_label.values())
    lines = [HEADING, "",
             "Each run's score is its final evaluation's mean return. IQM: the mean of the middle half of the runs "
             "(with fewer than 4 runs nothing is dropped and it is the mean); the intervals are 95 % stratified "
             f"bootstrap percentile intervals over runs ({S.REPS:,} draws, as `rliable` computes them). "
             + ("With this few runs an interval spans most of the runs' range and still covers the truth less "
                "often than 95 % (`bench/intervals.py --coverage`): it is the least uncertainty there is."
                if few < 10 else ""), "",
             "| learner | runs | final eval return (mean ± std) | IQM [95 % CI] | mean [95 % CI] | runs' scores |",
             "|---|---|---|---|---|---|"]
    for label, v in by_label.items():
        runs = ", ".join(f"{x:.1f}" for x in sorted(v))
        lines.append(f"| {label} | {len(v)} | {v.mean():.1f} ± {v.std():.1f} | {est[label]['iqm'].text()} | "
                     f"{est[label]['mean'].text()} | {runs} |")
    if len(by_label) > 1:
        labels = list(by_label)
        cell = {(r["x"], r["y"]): f"{r['p_x_beats_y']:.2f} [{r['ci_low']:.2f}, {r['ci_high']:.2f}]"
                for r in pair_rows}
        lines += ["", "Probability that a run of the row's learner scores above a run of the column's (ties count "
                  "half), with its 95 % interval (each learner's runs drawn again independently); an interval "
                  "that holds 0.5 does not tell the two apart.", "",
                  "| P(row > column) | " + " | ".join(labels) + " |", "|---|" + "---|" * len(labels)]
        for x in labels:
            lines.append(f"| {x} | " + " | ".join("—" if x == y else cell[(x, y)] for y in labels) + " |")
    return "\n".join(lines) + "\n"


def plot_profile(by_label: dict[str, np.ndarray], out: Path, title: str | None = None,
                 score: str = "final eval return") -> Path:
    """The performance profile: for each learner the fraction of its runs whose ``score`` exceeds tau, against
    tau, with a 95 % pointwise bootstrap band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from softac.plot import save_figure

    taus = S.thresholds(by_label.values())
    ncols = 2 if len(by_label) > 3 else 1
    fig, ax = plt.subplots(figsize=(8, 4.2 + 0.17 * (-(-len(by_label) // ncols) + 1)), layout="constrained")
    for label, v in by_label.items():
        frac, low, high = S.profile(v, taus)
        line, = ax.step(taus, frac, where="post", label=f"{label} ({len(v)} run{'s' * (len(v) != 1)})")
        ax.fill_between(taus, low, high, step="post", color=line.get_color(), alpha=0.15)
    ax.set_xlabel(f"{score} τ")
    ax.set_ylabel("fraction of runs scoring above τ")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    # Below the axes, not over the steps.
    fig.legend(*ax.get_legend_handles_labels(), loc="outside lower center", ncols=ncols, fontsize=8, frameon=False,
               title="line: fraction of the runs; shaded: its 95 % bootstrap band over runs", title_fontsize=8)
    return save_figure(fig, out, title)
