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


def curves(dirs: list[Path], x: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean and std over runs of eval return, on a common grid of ``x`` ('step' or 'time')."""
    series = []
    for d in dirs:
        rows = read_csv(d / "eval.csv")
        series.append((np.array([r[x] for r in rows]), np.array([r["return_mean"] for r in rows])))
    hi = min(s[0].max() for s in series)
    lo = max(s[0].min() for s in series)
    grid = np.unique(np.concatenate([s[0] for s in series]))
    grid = grid[(grid >= lo) & (grid <= hi)] if len(series) > 1 else grid
    ys = np.stack([np.interp(grid, sx, sy) for sx, sy in series])
    return grid, ys.mean(0), ys.std(0)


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
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out
