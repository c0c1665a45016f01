"""Learning curves: eval return against env steps and against wall-clock time, mean ± std over seeds."""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
import yaml

from softac.config import ConfigError, flatten
from softac.log import read_csv

# What cannot change a learning curve: the seed (seeds of one setting are one curve, their spread its band), where
# and under what name a run is written, how often it logs and checkpoints, the progress bar, a preset's prose.
# Everything else names a curve when it differs between the plotted groups, run.total_steps and run.eval_every
# included, and so do run.device and run.threads: the right-hand panel is wall-clock time.
NOT_SETTINGS = ("run.seed", "run.name", "run.out_dir", "run.progress", "run.log_every", "run.checkpoint_every",
                "buffer.save_with_checkpoint", "description", "compare")
WRAP = 48  # characters per legend line: a long label wraps instead of being cut off


def override_text(v) -> str:
    """A value as a key=value override spells it (null, true, [256,256])."""
    if v is None or isinstance(v, bool):
        return {None: "null", True: "true", False: "false"}[v]
    if isinstance(v, (list, tuple)):
        return "[" + ",".join(map(override_text, v)) + "]"
    return str(v)


def _settings(run_dir: Path) -> dict[str, str] | None:
    """The run's flattened config without what cannot change its curve; None for a directory without one."""
    if not (run_dir / "config.yaml").exists():
        return None
    flat = {k: override_text(v) for k, v in flatten(yaml.safe_load((run_dir / "config.yaml").read_text()) or {}).items()}
    return {k: v for k, v in flat.items() if not any(k == n or k.startswith(n + ".") for n in NOT_SETTINGS)}


def _grouped(run_dirs) -> list[tuple[dict[str, str] | None, list[Path]]]:
    """(settings, run dirs) per group of seeds, in the order the runs are given."""
    groups: dict = {}
    for d in map(Path, run_dirs):
        if not (d / "eval.csv").exists():
            raise FileNotFoundError(f"{d} has no eval.csv: is it a run directory with at least one evaluation?")
        if not read_csv(d / "eval.csv"):  # as `softac report` refuses a run with nothing to show
            raise FileNotFoundError(f"{d} has no evaluation yet (eval.csv holds no row): a plot needs at least one; "
                                    f"run it on with `softac train --resume {d}`")
        s = _settings(d)
        key = tuple(sorted(s.items())) if s is not None else d  # no config: a group of its own
        groups.setdefault(key, (s, []))[1].append(d)
    return list(groups.values())


def group_runs(run_dirs) -> dict[str, list[Path]]:
    """Runs whose settings are equal but for the seed form one group, labelled by the settings that differ
    between the groups (``algo.name=td3, algo.aggregation=mean``). A key only some learners have counts where it
    differs between the groups that have it, so SAC's alpha does not label SAC against TD3 (algo.name does)."""
    grouped = _grouped(run_dirs)
    configs = [s for s, _ in grouped if s is not None]
    keys = dict.fromkeys(k for s in configs for k in s)  # config order: env, algo, buffer, run
    varying = [k for k in keys if len({s[k] for s in configs if k in s}) > 1]
    labels: dict[str, list[Path]] = {}
    for s, dirs in grouped:
        if s is None:
            label = dirs[0].name
        else:
            label = ", ".join(f"{k}={s[k]}" for k in varying if k in s) \
                or f"{s.get('env.id', '?')} {s.get('algo.name', '?')}"
        labels[label if label not in labels else f"{label} ({dirs[0].name})"] = dirs
    return labels


def relabel(groups: dict[str, list], labels) -> dict[str, list]:
    """``groups`` under the names ``labels``, one per group in order (``softac plot --labels``)."""
    labels = list(labels)
    if len(labels) != len(groups):
        listed = "; ".join(f"({i}) {g} [{', '.join(Path(d).name for d in ds)}]"
                           for i, (g, ds) in enumerate(groups.items(), 1))
        raise ConfigError(f"--labels: {len(labels)} given for {len(groups)} group{'s' * (len(groups) != 1)} of runs; "
                          f"give one per group, in this order: {listed}")
    twice = sorted({x for x in labels if labels.count(x) > 1})
    if twice:
        raise ConfigError(f"--labels: each label names one curve, but {', '.join(map(repr, twice))} is given twice")
    return dict(zip(labels, groups.values()))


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


def snapshot_resumes(dirs) -> list[int]:
    """The env steps at which any of ``dirs`` was resumed from a portable snapshot (its config's
    ``run.resumed_from_snapshot``): the curves are not the uninterrupted runs' from there on."""
    import yaml

    steps = set()
    for d in dirs:
        try:
            run = (yaml.safe_load((Path(d) / "config.yaml").read_text()) or {}).get("run") or {}
            steps.update(int(s) for s in run.get("resumed_from_snapshot") or ())
        except (OSError, ValueError, TypeError, AttributeError, yaml.YAMLError):
            continue  # a run without a readable config has no such mark; its table line says what is wrong
    return sorted(steps)


def mark_resumes(ax, dirs) -> None:
    """A dotted vertical line at each step where a run of ``dirs`` was resumed from a snapshot (env-step axes)."""
    for i, step in enumerate(snapshot_resumes(dirs)):
        ax.axvline(step, color="0.4", linestyle=":", linewidth=1,
                   label="resumed from a snapshot (replay refilled)" if i == 0 else None)


def save_figure(fig, out, title: str | None) -> Path:
    import matplotlib.pyplot as plt

    if title:
        fig.suptitle(title)
    if fig.get_layout_engine() is None:
        fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def _seeds(n: int) -> str:
    return f"{n} seed{'s' * (n != 1)}"


def _band(groups: dict[str, list]) -> str:
    """The legend's title: what each line and its shaded band are."""
    counts = {len(ds) for ds in groups.values()}
    if counts == {1}:
        return "one seed per curve (no band)"
    over = _seeds(counts.pop()) if len(counts) == 1 else "the seeds in [ ]"
    return f"line: mean over {over}; shaded: ± 1 std over the seeds"


def _legend_rows(groups: dict[str, list], width: float) -> tuple[dict[str, str], int, int]:
    """Legend text per group (wrapped, seed counts where they differ), its columns on a figure ``width`` inches
    wide, and its height in lines."""
    mixed = len({len(ds) for ds in groups.values()}) > 1
    text = {g: textwrap.fill(g, WRAP, break_long_words=False) + (f" [{_seeds(len(ds))}]" if mixed else "")
            for g, ds in groups.items()}
    widest = max((len(line) for t in text.values() for line in t.splitlines()), default=1)
    ncols = max(1, min(len(groups), int(12 * width) // (widest + 8)))  # ~12 characters an inch at 8 pt
    lines = max((t.count("\n") + 1 for t in text.values()), default=1)
    return text, ncols, -(-len(groups) // ncols) * lines + 1


def _legend_below(fig, handles: list, labels: list[str], ncols: int, title: str) -> None:
    # Below every panel, not over the data: curves with many seeds fill the whole left panel.
    fig.legend(handles, labels, loc="outside lower center", ncols=ncols, fontsize=8, title=title,
               title_fontsize=8, frameon=False)


def _title(groups: dict[str, list]) -> str | None:
    """Env and learner when every plotted run shares them (the labels then say only what differs)."""
    settings = [_settings(Path(ds[0])) for ds in groups.values()]
    if any(s is None for s in settings):
        return None
    shared = [v.pop() for v in ({s.get(k) for s in settings} for k in ("env.id", "algo.name")) if len(v) == 1]
    return " ".join(str(v) for v in shared if v is not None) or None


def eval_panels(dirs, metrics=None) -> list[tuple[str, str, float]]:
    """``(eval.csv column, axis label, scale)`` of each row of a ``softac plot`` figure: the ``metrics`` asked for
    (any column the runs' evaluations have), else the return and, where the runs' task declares it, the success
    rate. A column no run has is a one-line error listing those they have."""
    from softac.envs.tasks import declared_metrics, metric_text

    columns = _columns(dirs, "eval.csv") - {"step", "time"}
    declared = {m.name: m for m in declared_metrics(dirs)}
    if metrics:
        missing = [m for m in metrics if m not in columns]
        if missing:
            raise ConfigError(f"--metric {missing[0]}: the runs' evaluations (eval.csv) have no such column; valid: "
                              f"{', '.join(sorted(columns)) or 'none (no eval.csv)'}")
        names = list(dict.fromkeys(metrics))
    else:
        names = ["return_mean"] + [m for m in ("success_rate",) if m in declared and m in columns]
    panels = []
    for name in names:
        m = declared.get(name)
        if name == "return_mean":
            panels.append((name, "eval return (deterministic policy)", 1.0))
        elif m is not None:
            panels.append((name, f"eval {metric_text(m)}" + (" (%)" if m.percent else ""), 100.0 if m.percent else 1.0))
        else:
            panels.append((name, f"eval {name.replace('_', ' ')}", 1.0))
    return panels


def plot_runs(run_dirs, out: Path, title: str | None = None, groups: dict[str, list] | None = None,
              labels=None, metrics=None) -> Path:
    """One curve per group of seeds, eval return against env steps (left) and wall-clock time (right); below it,
    a goal task's success rate (or, with ``metrics``, a row per eval.csv column asked for instead).

    ``groups`` (label -> run dirs) overrides the grouping by config (group_runs); ``labels`` renames the
    groups, one per group in order. Without a ``title`` the figure is titled with the env and learner every
    run shares."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = {k: [Path(d) for d in v] for k, v in groups.items()} if groups else group_runs(run_dirs)
    panels = eval_panels([d for ds in groups.values() for d in ds], metrics)
    if title is None:
        title = _title(groups)
    if labels is not None:
        groups = relabel(groups, labels)
    text, ncols, legend_lines = _legend_rows(groups, 12)
    fig, grid = plt.subplots(len(panels), 2, figsize=(12, 4.2 * len(panels) + 0.17 * legend_lines),
                             layout="constrained", squeeze=False)
    axes = grid[0]
    handles = []
    for label, dirs in groups.items():
        keys = []
        for row, (y, ylabel, scale) in zip(grid, panels):
            for ax, x, xlabel in ((row[0], "step", "env steps"), (row[1], "time", "wall-clock time (s)")):
                gx, mean, std = curves(dirs, x, y)
                mean, std = mean * scale, std * scale
                line, = ax.plot(gx, mean, color=f"C{len(handles)}")
                band = ax.fill_between(gx, mean - std, mean + std, color=line.get_color(), alpha=0.2)
                ax.set_xlabel(xlabel)
                ax.set_ylabel(ylabel)
                ax.grid(alpha=0.3)
                keys.append((band, line))
        handles.append(keys[0])  # the legend's key shows the band behind the line
    resumed = [d for ds in groups.values() for d in ds]
    for row in grid:
        mark_resumes(row[0], resumed)
    if snapshot_resumes(resumed):
        axes[0].legend(loc="lower right", fontsize=8)
    _legend_below(fig, handles, list(text.values()), ncols, _band(groups))
    return save_figure(fig, out, title)


def _columns(dirs, file: str) -> set[str]:
    cols = set()
    for d in dirs:
        if (Path(d) / file).exists():
            with open(Path(d) / file) as f:
                cols.update(f.readline().strip().split(","))
    return cols


def plot_training(groups: dict[str, list], out: Path, title: str | None = None) -> Path:
    """Report 002's figures: per learner the training episodes' return and length, each eval metric the runs'
    task declares (success rate, ...) and every training loss, against env steps (mean ± std over seeds)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = {k: [Path(d) for d in v] for k, v in groups.items()}
    dirs = [d for ds in groups.values() for d in ds]
    train_cols = _columns(dirs, "train.csv")
    panels = [("train.csv", "episode_return", "training episode return"),
              ("train.csv", "episode_length", "training episode length")]
    eval_cols = _columns(dirs, "eval.csv")
    from softac.envs.tasks import declared_metrics, metric_text  # what the runs' task reports: success rate, ...

    panels += [("eval.csv", m.name, f"eval {metric_text(m)}") for m in declared_metrics(dirs) if m.name in eval_cols]
    panels += [("train.csv", c, c) for c in sorted(train_cols) if c.startswith("loss_")]
    cols = min(3, len(panels))
    rows = -(-len(panels) // cols)
    text, ncols, legend_lines = _legend_rows(groups, 5 * cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5 * cols, 3.8 * rows + 0.17 * legend_lines), squeeze=False,
                             layout="constrained")
    # One colour per learner in every panel, also where a learner has no such curve.
    colors = dict(zip(groups, plt.rcParams["axes.prop_cycle"].by_key()["color"] * len(groups)))
    for ax, (file, y, name) in zip(axes.flat, panels):
        lows, highs = [], []
        for label, ds in groups.items():
            gx, mean, std = curves(ds, "step", y, file)
            if not len(gx):
                continue  # this learner has no such figure (e.g. PPO has no critic loss_q)
            ax.plot(gx, mean, label=label, color=colors[label])
            ax.fill_between(gx, mean - std, mean + std, color=colors[label], alpha=0.2)
            lows.append(float((mean - std).min()))
            highs.append(float((mean + std).max()))
        mark_resumes(ax, [d for ds in groups.values() for d in ds])
        ax.set_title(name, fontsize=10)
        ax.set_xlabel("env steps")
        ax.grid(alpha=0.3)
        if y.startswith("loss_") and lows:
            loss_scale(ax, min(lows), max(highs))
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    keys = [(Patch(color=colors[g], alpha=0.2), Line2D([], [], color=colors[g])) for g in groups]
    _legend_below(fig, keys, list(text.values()), ncols, _band(groups))
    return save_figure(fig, out, title)


def loss_scale(ax, low: float, high: float) -> None:
    """A loss panel's y axis, with readable tick labels whatever its range: logarithmic where the values (all
    positive) span two decades or more, symmetric-log where they cross zero and reach 100 or more in size (actor
    and temperature losses can be negative), else linear; decades labelled as plain numbers (0.01, 100), not
    1.2x10^0."""
    from matplotlib.ticker import FuncFormatter, LogLocator, SymmetricalLogLocator

    plain = FuncFormatter(lambda v, _: f"{v:g}")
    if low > 0 and high / low >= 100:
        ax.set_yscale("log")
        ax.yaxis.set_major_locator(LogLocator(base=10))
        ax.yaxis.set_major_formatter(plain)
        ax.yaxis.set_minor_formatter(FuncFormatter(lambda v, _: ""))
    elif low < 0 < high and max(-low, high) >= 100:
        ax.set_yscale("symlog", linthresh=1.0)
        ax.yaxis.set_major_locator(SymmetricalLogLocator(base=10, linthresh=1.0))
        ax.yaxis.set_major_formatter(plain)
        ax.yaxis.set_minor_formatter(FuncFormatter(lambda v, _: ""))
    # else: matplotlib's linear ticks, which label any range


def episode_reward_terms(actor, env_cfg, seed: int = 0) -> tuple[dict[str, np.ndarray], float]:
    """Each reward term's value at every step of one deterministic episode (``info["reward_terms"]``), and the
    episode's return; empty for a task whose reward is not a sum of named terms."""
    import torch

    from softac.algos.common import obs_to_tensor
    from softac.envs import make_env

    env = make_env(env_cfg)
    rows, total = [], 0.0
    try:
        obs, _ = env.reset(seed=seed)
        done = False
        while not done:
            with torch.inference_mode():
                action = actor.act(obs_to_tensor({k: np.asarray(v)[None] for k, v in obs.items()}, "cpu"), True)
            if not torch.isfinite(action).all():
                from softac.policy import nonfinite_action

                raise nonfinite_action(actor, f"reward-terms episode (seed {seed}), step {len(rows)}")
            obs, reward, terminated, truncated, info = env.step(action[0].cpu().numpy())
            total += float(reward)
            rows.append(info.get("reward_terms", {}))
            done = terminated or truncated
    finally:
        env.close()
    names = dict.fromkeys(k for r in rows for k in r)
    return {k: np.array([r.get(k, 0.0) for r in rows]) for k in names}, total


def plot_terms(run, out: Path, seed: int = 0, title: str | None = None) -> Path:
    """Report 001's fig. 4(a): every reward term of the run's task over one evaluation episode of its policy
    (deterministic, episode seed ``seed``), one panel per term, and each term's running sum beside the return's."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from softac.policy import load_learner

    cfg, algo, state = load_learner(run)
    terms, total = episode_reward_terms(algo.actor, cfg.env, seed)
    if not terms:
        raise ConfigError(f"--terms: {cfg.env.id} reports no reward terms (info['reward_terms']); a task whose "
                          f"reward is a sum of named terms does (softac keys: a task's *_weight options)")
    panels = len(terms) + 1
    cols = min(5, panels)
    rows = -(-panels // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.4 * cols, 2.8 * rows), squeeze=False, sharex=True,
                             layout="constrained")
    steps = np.arange(1, len(next(iter(terms.values()))) + 1)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (ax, (name, values)) in enumerate(zip(axes.flat, terms.items())):
        ax.plot(steps, values, color=colors[i % len(colors)], lw=0.8)
        ax.set_title(f"{name} (sum {values.sum():.1f})", fontsize=9)
        ax.grid(alpha=0.3)
    ax = axes.flat[len(terms)]
    for i, (name, values) in enumerate(terms.items()):
        ax.plot(steps, np.cumsum(values), color=colors[i % len(colors)], lw=1, label=name)
    ax.plot(steps, np.cumsum(sum(terms.values())), color="black", lw=1.5, label="return")
    ax.set_title("running sums", fontsize=9)
    ax.legend(fontsize=6, ncols=2)
    ax.grid(alpha=0.3)
    for ax in list(axes.flat)[panels:]:
        ax.axis("off")
    for ax in axes[-1]:
        ax.set_xlabel("step")
    if title is None:
        title = (f"{cfg.env.id} {cfg.algo.name} at {state['step']} env steps: reward terms over one evaluation "
                 f"episode (seed {seed}), return {total:.1f}")
    return save_figure(fig, out, title)
