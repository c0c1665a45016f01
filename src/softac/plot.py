"""Learning curves: eval return against env steps and against wall-clock time, mean ± std over seeds."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from softac.log import read_csv

IGNORED = ("run.", "description")  # seeds and run bookkeeping do not make a different setting


def _flat(d, prefix=""):
    out = {}
    for k, v in d.items():
        if isinstance(v, dict) and v and k != "kwargs":
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v if not isinstance(v, (list, dict)) else str(v)
    return out


def group_runs(run_dirs) -> dict[str, list[Path]]:
    """Runs with the same config but for the seed form one group, labelled by what tells groups apart."""
    cfgs = {}
    for d in map(Path, run_dirs):
        if not (d / "eval.csv").exists():
            raise FileNotFoundError(f"{d} has no eval.csv: is it a run directory with at least one evaluation?")
        cfg = yaml.safe_load((d / "config.yaml").read_text()) if (d / "config.yaml").exists() else {}
        cfgs[d] = {k: v for k, v in _flat(cfg).items() if not k.startswith(IGNORED)}
    keys = {d: tuple(sorted(c.items())) for d, c in cfgs.items()}
    groups: dict[tuple, list[Path]] = {}
    for d, k in keys.items():
        groups.setdefault(k, []).append(d)
    varying = sorted({k for c in cfgs.values() for k in c if len({str(cc.get(k)) for cc in cfgs.values()}) > 1})
    labels = {}
    for k, dirs in groups.items():
        c = dict(k)
        base = f"{c.get('env.id', '?')} {c.get('algo.name', '?')}"
        extra = ", ".join(f"{v.split('.')[-1]}={c.get(v)}" for v in varying if v not in ("env.id", "algo.name"))[:80]
        labels[base + (f" ({extra})" if extra else "")] = dirs
    return labels


def curves(dirs: list[Path], x: str, y: str = "return_mean", file: str = "eval.csv"
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean and std over runs of column ``y`` of ``file``, on a common grid of ``x`` ('step' or 'time').
    Rows where ``y`` is missing (losses before the first update) are left out."""
    series = []
    for d in dirs:
        rows = [r for r in read_csv(d / file) if not np.isnan(r.get(y, np.nan))] if (d / file).exists() else []
        if rows:
            series.append((np.array([r[x] for r in rows]), np.array([r[y] for r in rows])))
    if not series:
        return np.array([]), np.array([]), np.array([])
    hi = min(s[0].max() for s in series)
    lo = max(s[0].min() for s in series)
    grid = np.unique(np.concatenate([s[0] for s in series]))
    grid = grid[(grid >= lo) & (grid <= hi)] if len(series) > 1 else grid
    ys = np.stack([np.interp(grid, sx, sy) for sx, sy in series])
    return grid, ys.mean(0), ys.std(0)


def _save(fig, out, title: str | None) -> Path:
    import matplotlib.pyplot as plt

    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def plot_runs(run_dirs, out: Path, title: str | None = None, groups: dict[str, list] | None = None) -> Path:
    """One curve per group of seeds; ``groups`` (label -> run dirs) overrides the grouping by config."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = {k: [Path(d) for d in v] for k, v in groups.items()} if groups else group_runs(run_dirs)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for label, dirs in groups.items():
        for ax, x, xlabel in ((axes[0], "step", "env steps"), (axes[1], "time", "wall-clock time (s)")):
            gx, mean, std = curves(dirs, x)
            line, = ax.plot(gx, mean, label=f"{label} [{len(dirs)} seed{'s' if len(dirs) > 1 else ''}]")
            ax.fill_between(gx, mean - std, mean + std, color=line.get_color(), alpha=0.2)
            ax.set_xlabel(xlabel)
            ax.set_ylabel("eval return (deterministic policy)")
            ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    return _save(fig, out, title)


def _columns(dirs, file: str) -> set[str]:
    cols = set()
    for d in dirs:
        if (Path(d) / file).exists():
            with open(Path(d) / file) as f:
                cols.update(f.readline().strip().split(","))
    return cols


def plot_training(groups: dict[str, list], out: Path, title: str | None = None) -> Path:
    """Report 002's figures: per learner the training episodes' return and length, the eval success rate
    (where the task has one) and every training loss, against env steps (mean ± std over seeds)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = {k: [Path(d) for d in v] for k, v in groups.items()}
    dirs = [d for ds in groups.values() for d in ds]
    train_cols = _columns(dirs, "train.csv")
    panels = [("train.csv", "episode_return", "training episode return"),
              ("train.csv", "episode_length", "training episode length")]
    eval_cols = _columns(dirs, "eval.csv")
    if "success_rate" in eval_cols:
        panels.append(("eval.csv", "success_rate", "eval success rate"))
    if "carracing_score" in eval_cols:
        panels.append(("eval.csv", "carracing_score", "eval CarRacing-v3 score (the task's endings)"))
    panels += [("train.csv", c, c) for c in sorted(train_cols) if c.startswith("loss_")]
    cols = min(3, len(panels))
    rows = -(-len(panels) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5 * cols, 3.8 * rows), squeeze=False)
    # One colour per learner in every panel, also where a learner has no such curve.
    colors = dict(zip(groups, plt.rcParams["axes.prop_cycle"].by_key()["color"] * len(groups)))
    for ax, (file, y, name) in zip(axes.flat, panels):
        lows = []
        for label, ds in groups.items():
            gx, mean, std = curves(ds, "step", y, file)
            if not len(gx):
                continue  # this learner has no such figure (e.g. PPO has no critic loss_q)
            ax.plot(gx, mean, label=label, color=colors[label])
            ax.fill_between(gx, mean - std, mean + std, color=colors[label], alpha=0.2)
            lows.append(float((mean - std).min()))
        ax.set_title(name, fontsize=10)
        ax.set_xlabel("env steps")
        ax.grid(alpha=0.3)
        if y.startswith("loss_") and lows:
            # Losses span decades; actor and temperature losses can be negative.
            ax.set_yscale("log") if min(lows) > 0 else ax.set_yscale("symlog", linthresh=1.0)
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=8)
    return _save(fig, out, title)
