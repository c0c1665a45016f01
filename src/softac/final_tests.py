"""A comparison's tests: each run's final policy over many episodes, on its own env or on others (report 003).

Report 003 tests every trained model over 100 episodes, on random terrain and on the terrain it trained on, and
gives each test's success rate, mean return and mean return of the successful episodes. An experiment file
declares such tests in its ``compare:`` section, name -> ``env.*`` overrides and options::

    compare:
      tests:
        random-terrain: {env.bipedal.terrain: random}     # terrains no run trained on
        training-terrain: {}                              # each run's own env
        sampled: {stochastic: true, episodes: 20}         # the sampled policy instead of the mean action

Options: ``episodes`` (default: each run's ``run.eval_episodes``), ``seed`` (the first episode's seed; default
10,000,000, the range ``softac eval`` tests on, which no training or selection episode uses) and ``stochastic``
(sample actions; default the deterministic mean action). The overrides may change only env settings that keep the
observation and action spaces the runs' networks were built for; the file is refused before any run starts
otherwise (:func:`softac.policy.env_under_test`).

A test of one fixed terrain (``env.bipedal.terrain: fixed``) with the deterministic policy replays one episode:
the env resets to the same terrain whatever the episode's seed and the policy acts the same on it, so report 003's
100-episode test of a fixed-terrain model is really one episode repeated. ``stochastic: true`` makes it 100
samples of the policy on that terrain.

Each run's results go to ``RUN/tests/<name>.csv`` (one row per episode: its seed, return, length and the figures
the task reports, ``is_success``...) and ``RUN/tests/<name>.yaml`` (the test, the checkpoint step it tested and
the summary figures). A test is run again only when the run's checkpoint has moved on or the test changed.
"""

from __future__ import annotations

import csv
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from softac import config as C
from softac.envs.tasks import replays_one_episode, test_example, training_shaping
from softac.plot import override_text

TEST_OPTIONS = ("episodes", "seed", "stochastic")
NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*$")  # a test's name is a file name in RUN/tests/
SUCCESS_KEY = "is_success"


@dataclass(frozen=True)
class PolicyTest:
    name: str
    overrides: tuple[tuple[str, object], ...] = ()
    """``env.*`` settings changed for the test; none: the run's own env."""
    episodes: int | None = None
    """None: each run's ``run.eval_episodes``."""
    seed: int = C.TEST_SEED
    stochastic: bool = False
    run: tuple[tuple[str, object], ...] = ()
    """Run settings the test runs with (``run.threads``, ``run.device``: :data:`softac.policy.RUN_SETTINGS`); they
    change neither the policy nor the env, so they are no part of the test's definition."""

    def definition(self, cfg: C.Config) -> dict:
        """What the test is for one run: its results are reused while this stays the same."""
        return {"overrides": {k: v for k, v in self.overrides}, "episodes": self.episodes or cfg.run.eval_episodes,
                "seed": self.seed, "stochastic": self.stochastic}

    def describe(self) -> str:
        env = ", ".join(f"{k}={override_text(v)}" for k, v in self.overrides) or "the run's own env"
        extra = [f"{self.episodes} episodes"] if self.episodes else []
        extra += ["sampled actions"] if self.stochastic else []
        extra += [f"episode seeds from {self.seed:,}"] if self.seed != C.TEST_SEED else []
        return env + (f" ({', '.join(extra)})" if extra else "")


def parse_tests(spec, where: str) -> list[PolicyTest]:
    """The ``compare.tests`` mapping as tests, each checked for its form (the env itself is checked by
    :func:`check_tests`)."""
    if spec is None:
        return []
    if not isinstance(spec, dict) or not spec:
        key, value = test_example()
        raise C.ConfigError(f"{where}: expected a mapping of test names to env overrides, e.g. {{random-terrain: "
                            f"{{{key}: {value}}}, training-terrain: {{}}}}, got {spec!r}")
    tests = []
    for name, body in spec.items():
        at = f"{where}.{name}"
        if not isinstance(name, str) or not NAME.match(name):
            raise C.ConfigError(f"{where}: test name {name!r}: letters, digits, '-', '_' and '.' only (it names "
                                f"RUN/tests/<name>.csv)")
        body = {} if body is None else body
        if not isinstance(body, dict):
            raise C.ConfigError(f"{at}: expected a mapping of env.* overrides and options ({', '.join(TEST_OPTIONS)}), "
                                f"got {body!r}")
        episodes, seed, stochastic = body.get("episodes"), body.get("seed", C.TEST_SEED), body.get("stochastic", False)
        if episodes is not None and (isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1):
            raise C.ConfigError(f"{at}.episodes: a whole number >= 1 (or leave it out for run.eval_episodes), "
                                f"got {episodes!r}")
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise C.ConfigError(f"{at}.seed: the first episode's seed, a whole number >= 0, got {seed!r}")
        if not isinstance(stochastic, bool):
            raise C.ConfigError(f"{at}.stochastic: true or false, got {stochastic!r}")
        from softac.policy import RUN_SETTINGS, split_run_settings

        overrides, run = [], []
        for key, value in body.items():
            if key in TEST_OPTIONS:
                continue
            if key in RUN_SETTINGS:
                run.append((key, value))
                continue
            if not isinstance(key, str) or not key.startswith("env."):
                raise C.ConfigError(f"{at}: {key!r} is neither an option ({', '.join(TEST_OPTIONS)}), a run setting "
                                    f"({', '.join(RUN_SETTINGS)}) nor an env.* setting (dotted, e.g. "
                                    f"{'{}: {}'.format(*test_example())})")
            overrides.append((key, value))
        try:
            split_run_settings(run)  # checked here, before any run starts
        except C.ConfigError as e:
            raise C.ConfigError(f"{at}: {e}") from None
        tests.append(PolicyTest(name, tuple(overrides), episodes, seed, stochastic, tuple(run)))
    return tests


def check_tests(tests: list[PolicyTest], jobs, where: str) -> None:
    """Refuse, before any run starts, a test whose env does not build or changes a run's observation or action
    spaces (one env of each run's kind and of each test is probed)."""
    from softac.envs.make import env_spec
    from softac.policy import env_under_test

    probed: dict = {}
    for job in jobs:
        for test in tests:
            if not test.overrides:
                continue
            env = repr(job.cfg.env)  # a config holds mappings (env.kwargs): its text is the key
            if (env, test.overrides) in probed:
                continue
            if env not in probed:
                probed[env] = env_spec(job.cfg.env)
            try:
                env_under_test(job.cfg, probed[env], test.overrides)
            except C.ConfigError as e:
                raise C.ConfigError(f"{where}.{test.name} ({job.label}): {e}") from None
            probed[env, test.overrides] = True


def result_paths(run_dir: Path, name: str) -> tuple[Path, Path]:
    return Path(run_dir) / "tests" / f"{name}.csv", Path(run_dir) / "tests" / f"{name}.yaml"


def read_result(run_dir: Path, name: str) -> tuple[dict, list[dict]] | None:
    """A run's result of test ``name``: (its YAML record, its episodes' rows), None where it has none that reads."""
    table, record = result_paths(run_dir, name)
    try:
        data = yaml.safe_load(record.read_text())
        with open(table, newline="") as f:
            rows = [{k: float(v) if v not in ("", None) else math.nan for k, v in r.items()} for r in csv.DictReader(f)]
    except (OSError, yaml.YAMLError, ValueError):
        return None
    return (data, rows) if isinstance(data, dict) and "test" in data and rows else None


def checkpoint_step(run_dir: Path) -> int | None:
    """The step of the run's checkpoint, read without loading its tensors (a long run's replay may be in it)."""
    import torch

    path = Path(run_dir) / "checkpoint.pt"
    if not path.exists():
        return None
    try:
        return int(torch.load(path, map_location="cpu", weights_only=True, mmap=True)["step"])
    except Exception:  # noqa: BLE001 - a checkpoint being replaced or unreadable: tested at the next compare
        return None


def run_test(run_dir: Path, test: PolicyTest) -> dict:
    """Test the run's final policy (``RUN/checkpoint.pt``) and write ``RUN/tests/<name>.csv`` and ``.yaml``;
    returns the record."""
    from softac.policy import env_under_test, load_learner, run_spec, split_run_settings, use_run_settings
    from softac.store import atomic_write
    from softac.train.evaluate import evaluate

    run, _ = split_run_settings(test.run)
    use_run_settings(run)
    cfg, algo, state = load_learner(run_dir, run.device)
    spec = run_spec(state, cfg)
    env = env_under_test(cfg, spec, test.overrides)
    definition = test.definition(cfg)
    n = definition["episodes"]
    res = evaluate(algo.actor, env, n, test.seed, device=run.device, deterministic=not test.stochastic,
                   metrics=spec.metrics)
    names = {m.name: m.info_key for m in spec.metrics}
    columns = list(dict.fromkeys(names[k] for ends in res["episode_metrics"] for k in ends))
    table, record = result_paths(run_dir, test.name)
    table.parent.mkdir(parents=True, exist_ok=True)
    lines = [",".join(["episode", "seed", "return", "length", *columns])]
    for i, (ret, length, ends) in enumerate(zip(res["returns"], res["lengths"], res["episode_metrics"])):
        by_key = {names[k]: v for k, v in ends.items()}
        lines.append(",".join([str(i), str(test.seed + i), repr(float(ret)), str(length),
                               *(repr(by_key[c]) if c in by_key else "" for c in columns)]))
    atomic_write(table, "\n".join(lines) + "\n")
    figures = {k: v for k, v in res.items() if type(v) in (int, float)}
    from softac.envs.tasks import task_family

    family = task_family(env)  # the env tested on, by its id and its task's options
    tested = {"id": env.id, **({family.section: C.to_dict(getattr(env, family.section))} if family else {})}
    data = {"test": definition, "step": int(state["step"]), "env": tested, **figures}
    atomic_write(record, yaml.safe_dump(data, sort_keys=False))
    return data


def run_tests(exp, jobs=None, log=print) -> list[str]:
    """Every test of ``exp`` on each of ``jobs`` (default: all) with a checkpoint whose result is missing or stale
    (the checkpoint moved on, or the test changed); returns the runs x tests that failed, each with why (the others
    are still tested)."""
    from softac.train.checkpoint import CheckpointError

    if not exp.tests:
        return []
    failed = []
    for job in exp.jobs if jobs is None else jobs:
        step = checkpoint_step(job.run_dir)
        if step is None:
            continue
        for test in exp.tests:
            done = read_result(job.run_dir, test.name)
            if done and done[0].get("step") == step and done[0]["test"] == test.definition(job.cfg):
                continue
            stem = f"{job.label}__seed{job.seed}"
            try:
                rec = run_test(job.run_dir, test)
            except (C.ConfigError, CheckpointError, ValueError, OSError) as e:
                failed.append(f"{stem} {test.name}: {e}")
                log(f"test {test.name} of {stem} FAILED: {e}")
                continue
            success = f", success {100 * rec['success_rate']:.0f} %" if "success_rate" in rec else ""
            log(f"test {test.name} of {stem} at {step:,} steps: return {rec['return_mean']:.1f} over "
                f"{rec['episodes']} episodes{success}")
    return failed


# --------------------------------------------------------------------------- table and figures
def current_result(job, test: PolicyTest) -> tuple[dict, list[dict]] | None:
    """The run's result of ``test`` as the file defines it now; one of another definition (a changed test whose run
    kept no checkpoint to test again) is left out of the table and figures."""
    done = read_result(job.run_dir, test.name)
    return done if done and done[0]["test"] == test.definition(job.cfg) else None


def summarize(exp, label: str) -> dict:
    """The table's figures of each test for one learner (x setting), over the seeds with a result: the success
    rate and the successful episodes' mean return over all their episodes pooled, the mean return ± std over seeds."""
    row = {}
    for test in exp.tests:
        results = [r for r in (current_result(j, test) for j in exp.jobs if j.label == label) if r]
        if not results:
            continue
        means = [float(np.mean([e["return"] for e in rows])) for _, rows in results]
        episodes = [e for _, rows in results for e in rows]
        p = f"test_{test.name}_"
        row.update({f"{p}seeds": len(results), f"{p}episodes": len(episodes),
                    f"{p}step_min": min(int(rec["step"]) for rec, _ in results),
                    f"{p}return_mean": float(np.mean(means)), f"{p}return_std": float(np.std(means))})
        flags = [e[SUCCESS_KEY] for e in episodes if not math.isnan(e.get(SUCCESS_KEY, math.nan))]
        if flags:
            won = [e["return"] for e in episodes if e.get(SUCCESS_KEY) == 1.0]
            row[f"{p}success_rate"] = float(np.mean(flags))
            row[f"{p}success_return_mean"] = float(np.mean(won)) if won else math.nan
    return row


def header_note(exp) -> str:
    """The paragraph under the table's title that says what each test is."""
    if not exp.tests:
        return ""
    cfg = exp.jobs[0].cfg
    parts = [f"**{t.name}**: {t.describe()}" for t in exp.tests]
    replays = [t.name for t in exp.tests if not t.stochastic and any(
        replays_one_episode(_env_of(j.cfg, t)) for j in exp.jobs)]
    note = (f" On a fixed terrain the deterministic policy replays one episode, so a fixed-terrain run's "
            f"{', '.join(replays)} figures are one episode repeated (a test with stochastic: true samples the "
            f"policy instead)." if replays else "")
    return (f"Tests: each run's final policy (RUN/checkpoint.pt) over {cfg.run.eval_episodes} episodes unless "
            f"said otherwise, episode seeds from {C.TEST_SEED:,} (no training or selection episode has them), the "
            f"deterministic mean action; per test the success rate and the mean return of the successful episodes "
            f"over all seeds' episodes pooled, the mean return ± std over seeds; per-episode results in "
            f"RUN/tests/<test>.csv. " + "; ".join(parts) + "." + note)


def _training_shaping(config_yaml: Path) -> str | None:
    """The training-only reward shaping of the run whose config is ``config_yaml`` (None for none, or no config)."""
    try:
        return training_shaping(C.from_dict(yaml.safe_load(config_yaml.read_text()) or {}).env)
    except (OSError, yaml.YAMLError, C.ConfigError):
        return None


def _env_of(cfg: C.Config, test: PolicyTest) -> C.EnvConfig:
    try:
        return C.from_dict(C.apply_overrides(C.to_dict(cfg), list(test.overrides))).env
    except C.ConfigError:
        return cfg.env


def plot_tests(exp, out: Path, title: str | None = None) -> Path | None:
    """Report 003's test figure: every test episode's return, one panel per learner and test, the successful
    episodes coloured; None where no run has a test result."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.ticker import MaxNLocator

    from softac.plot import save_figure

    panels = []
    for label in exp.labels:
        for test in exp.tests:
            results = [(j.seed, r) for j in exp.jobs if j.label == label
                       for r in [current_result(j, test)] if r]
            if results:
                panels.append((label, test, results))
    if not panels:
        return None
    cols = len(exp.tests)
    labels = list(dict.fromkeys(label for label, _, _ in panels))
    fig, axes = plt.subplots(len(labels), cols, figsize=(5.5 * cols, 3.2 * len(labels) + 0.6), squeeze=False,
                             layout="constrained")
    for ax in axes.flat:
        ax.axis("off")
    colors = {1.0: "tab:green", 0.0: "tab:red"}
    for label, test, results in panels:
        ax = axes[labels.index(label), [t.name for t in exp.tests].index(test.name)]
        ax.axis("on")
        x0, all_returns, won, flags = 0, [], [], []
        for seed, (rec, rows) in results:
            xs = np.arange(x0 + 1, x0 + len(rows) + 1)
            ys = np.array([e["return"] for e in rows])
            ok = np.array([e.get(SUCCESS_KEY, math.nan) for e in rows])
            c = [colors.get(float(v), "tab:blue") for v in ok]
            ax.scatter(xs, ys, c=c, s=12, marker="o" if seed == results[0][0] else "^", linewidths=0)
            x0 += len(rows)
            all_returns += ys.tolist()
            won += ys[ok == 1.0].tolist()
            flags += ok[~np.isnan(ok)].tolist()
        ax.axhline(float(np.mean(all_returns)), color="black", lw=0.8, ls="--")
        if exp.threshold is not None:
            ax.axhline(exp.threshold, color="tab:green", lw=0.8, ls=":")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        text = f"mean {np.mean(all_returns):.1f}"
        if flags:
            text = (f"{100 * np.mean(flags):.0f} % successful, " + text
                    + (f", successful {np.mean(won):.1f}" if won else ""))
        seeds = f", {len(results)} seeds" if len(results) > 1 else ""
        ax.set_title(f"{label} · {test.name}{seeds}\n{text}", fontsize=9)
        ax.set_xlabel("test episode" + (" (seed after seed)" if len(results) > 1 else ""))
        ax.set_ylabel("episode return (the env's own)")
        ax.grid(alpha=0.3)
    keys = [Line2D([], [], ls="", marker="o", color="tab:green", label="successful episode"),
            Line2D([], [], ls="", marker="o", color="tab:red", label="failed episode"),
            Line2D([], [], color="black", lw=0.8, ls="--", label="mean return")]
    keys += [Line2D([], [], color="tab:green", lw=0.8, ls=":", label=f"threshold {exp.threshold:g}")] \
        if exp.threshold is not None else []
    fig.legend(handles=keys, loc="outside lower center", ncols=len(keys), fontsize=8, frameon=False)
    return save_figure(fig, out, title)


def moving_average(values: np.ndarray, window: int) -> np.ndarray:
    """The mean of each value and the up to ``window - 1`` before it."""
    c = np.cumsum(np.insert(np.asarray(values, float), 0, 0.0))
    n = np.minimum(np.arange(1, len(values) + 1), window)
    return (c[1:] - c[np.arange(1, len(values) + 1) - n]) / n


def plot_training_returns(groups: dict[str, list], out: Path, title: str | None = None) -> Path | None:
    """Report 003's training curve: each training episode's return as the run saw it (the refined reward where the
    run trained on it; ``RUN/episodes.csv``) against the training episode, with its moving average over 100
    episodes, one panel per learner, one line per seed; None where no run logged an episode."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from matplotlib.ticker import MaxNLocator

    from softac.log import read_csv
    from softac.plot import save_figure

    series = {label: [(d, read_csv(Path(d) / "episodes.csv")) for d in dirs if (Path(d) / "episodes.csv").exists()]
              for label, dirs in groups.items()}
    series = {k: [(d, rows) for d, rows in v if rows] for k, v in series.items()}
    series = {k: v for k, v in series.items() if v}
    if not series:
        return None
    cols = min(2, len(series))
    rows_n = -(-len(series) // cols)
    fig, axes = plt.subplots(rows_n, cols, figsize=(6 * cols, 3.4 * rows_n), squeeze=False, layout="constrained")
    for ax in list(axes.flat)[len(series):]:
        ax.axis("off")
    palette = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, (label, runs) in zip(axes.flat, series.items()):
        shaping = None
        for i, (d, rows) in enumerate(runs):
            ys = np.array([r["return"] for r in rows])
            xs = np.arange(1, len(ys) + 1)
            color = palette[i % len(palette)]
            ax.plot(xs, ys, color=color, alpha=0.25, lw=0.6)
            ax.plot(xs, moving_average(ys, 100), color=color, lw=1.5, label=Path(d).name)
            shaping = shaping or _training_shaping(Path(d) / "config.yaml")
        ax.set_title(label, fontsize=10)
        ax.set_xlabel("training episode")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_ylabel("training return" + (f" ({shaping})" if shaping else ""))
        ax.grid(alpha=0.3)
        if len(runs) > 1:
            ax.legend(fontsize=7)
    return save_figure(fig, out, (title + "\n" if title else "")
                 + "training episodes' return as trained (faint), mean of the last 100 episodes (solid)")
