"""``softac compare``: learners x settings x seeds as parallel processes, then one table and one plot.

Each run has one thread unless the file or the command line sets ``run.threads`` (for runs one at a time).

An experiment file names the runs; every run is an ordinary ``softac train`` run directory under
``out_dir/<learner>[__<setting>]/seed<k>``, so an interrupted comparison resumes: finished runs are
skipped, runs with a checkpoint are resumed, the rest start afresh. The table (Markdown and CSV)
gives per learner the final eval return mean ± std over seeds, the final episode length and the episode
metrics the runs' task declares (success rate, crash rate, ...: ``RUN/env_spec.yaml``), env steps to reach
the threshold, wall time, steps/s and the last training losses; ``comparison.png`` has every eval curve
against env steps and against wall time, ``comparison_training.png`` the training episodes' returns and
lengths, each declared eval metric and each loss. Over seeds (:mod:`softac.intervals`): each learner's IQM and
mean final return with 95 % stratified bootstrap intervals (table and CSV), the probability that a run of one
learner beats a run of another with its interval (a table below the first, ``comparison_pairs.csv``), and the
performance profile, ``comparison_profile.png``.

    description: ...
    compare:
      seeds: [0, 1, 2]
      threshold: 200            # optional: eval return that counts as solved
      out_dir: runs/report001
      overrides: {run.total_steps: 300000}      # applied to every run
      learners:                                 # name -> preset (or YAML file) + its overrides
        td3: {preset: report001-td3}
        sac-mean: {preset: report001-sac-fixed, overrides: {algo.aggregation: mean}}
      settings:                                 # optional, crossed with every learner
        short-horizon: {algo.gamma: 0.95}
      tests:                                    # optional: each run's final policy over many episodes
        random-terrain: {env.bipedal.terrain: random}   # env.* overrides that keep the spaces
        training-terrain: {episodes: 100}               # the run's own env

With ``tests`` (:mod:`softac.final_tests`), each finished or checkpointed run's policy is tested on each (results in
``RUN/tests/``), the table gets a column group per test (success rate, mean return, mean return of the successful
episodes: report 003's figures) and two more figures: ``comparison_training_return.png`` (each training episode's
return as the run saw it, refined reward included) and ``comparison_tests.png`` (each test episode's return, the
successful ones coloured).
"""

from __future__ import annotations

import csv
import math
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from softac import config as C
from softac.log import read_csv
from softac.envs.tasks import declared_metrics
from softac import stats as S
from softac.intervals import row_fields

COMPARE_KEYS = {"seeds", "threshold", "out_dir", "overrides", "learners", "settings", "tests"}
LEARNER_KEYS = {"preset", "overrides"}
THREAD_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
# `softac train`'s exit codes when a signal stopped it at a whole step, after writing its checkpoint (128 + signum):
# an unfinished run the same command resumes, not a failure.
STOPPED_CODES = {128 + signal.SIGINT: "SIGINT", 128 + signal.SIGTERM: "SIGTERM"}
RECENT_EVALS = 5  # the table's steadier figure: each run's mean over its last 5 evaluations


@dataclass
class Job:
    label: str          # learner, or learner__setting
    learner: str
    seed: int
    cfg: C.Config
    run_dir: Path


@dataclass
class Experiment:
    path: Path
    description: str
    out_dir: Path
    seeds: list[int]  # the seeds to run; the jobs (and the table) also hold every other seed with a run in out_dir
    threshold: float | None
    jobs: list[Job] = field(default_factory=list)
    overrides: list = field(default_factory=list)  # the command line's, recorded in the table's header
    tests: list = field(default_factory=list)  # compare.tests: softac.final_tests.PolicyTest each
    command: str | None = None  # the command line as typed (`softac compare ...`), quoted in the table's header

    @property
    def labels(self) -> list[str]:
        return list(dict.fromkeys(j.label for j in self.jobs))


def _pairs(over, where: str) -> list:
    """Overrides as a list of ``key=value`` strings or a mapping ``{dotted.key: value}``."""
    if over is None:
        return []
    if isinstance(over, dict):
        return list(over.items())
    if isinstance(over, list) and all(isinstance(o, str) for o in over):
        return list(over)
    raise C.ConfigError(f"{where}: expected a mapping {{key: value}} or a list of 'key=value', got {over!r}")


def _check_seeds(seeds, path: Path) -> list[int]:
    if not isinstance(seeds, list) or not seeds or not all(isinstance(s, int) and not isinstance(s, bool) for s in seeds):
        raise C.ConfigError(f"{path}: compare.seeds must be a non-empty list of integers, got {seeds!r}")
    if len(set(seeds)) < len(seeds):
        # Two runs of one seed would train into the same run directory at once.
        raise C.ConfigError(f"{path}: seeds must differ, got {seeds!r}")
    return seeds


def _check_keys(data: dict, valid: set, where: str) -> None:
    for k in data:
        if k not in valid:
            raise C.ConfigError(f"{where}: unknown key {k!r}; valid keys: {', '.join(sorted(valid))}")


def load_experiment(name_or_path: str, overrides=(), out_dir: str | None = None, seeds=None) -> Experiment:
    """Read and check an experiment file, building every run's config before anything starts."""
    path = Path(name_or_path)
    if not path.exists():
        presets = C.preset_paths()
        if name_or_path not in presets:
            raise C.ConfigError(f"no experiment {name_or_path!r}: give a YAML file with a 'compare:' section "
                                f"(e.g. experiments/pendulum-novel.yaml)")
        path = presets[name_or_path]
    data = C.read_yaml(path, empty_ok=True)  # an empty file is "not an experiment", below
    if not isinstance(data.get("compare"), dict):
        raise C.ConfigError(f"{path}: not an experiment (no 'compare:' section); `softac train` runs single presets")
    spec = data["compare"]
    _check_keys(spec, COMPARE_KEYS, f"{path}: compare")
    learners = spec.get("learners")
    if not isinstance(learners, dict) or not learners:
        raise C.ConfigError(f"{path}: compare.learners must map names to {{preset: ..., overrides: ...}}")
    settings = spec.get("settings") or {"": None}
    if not isinstance(settings, dict):
        raise C.ConfigError(f"{path}: compare.settings must map names to overrides")
    file_seeds = _check_seeds(spec.get("seeds", [0]), path)
    seeds = _check_seeds(list(seeds), path) if seeds is not None else file_seeds
    threshold = spec.get("threshold")
    if threshold is not None and (isinstance(threshold, bool) or not isinstance(threshold, (int, float))):
        raise C.ConfigError(f"{path}: compare.threshold must be a number (eval return), got {threshold!r}")
    root = Path(out_dir or spec.get("out_dir") or f"runs/{path.stem}")
    common = _pairs(spec.get("overrides"), f"{path}: compare.overrides")
    # The table covers every seed of the file, of the command line and of the runs already in out_dir, so a
    # seed run on its own (`--seeds 3`) joins the others' table instead of replacing it.
    on_disk = sorted(int(d.name[4:]) for d in root.glob("*/seed*") if d.name[4:].isdigit() and (d / "eval.csv").exists())
    table_seeds = list(dict.fromkeys([*file_seeds, *seeds, *on_disk]))
    exp = Experiment(path, str(data.get("description", "")), root, seeds, threshold, overrides=list(overrides))
    for name, learner in learners.items():
        where = f"{path}: compare.learners.{name}"
        if not isinstance(learner, dict) or "preset" not in learner:
            raise C.ConfigError(f"{where}: expected {{preset: <name or file>, overrides: ...}}, got {learner!r}")
        _check_keys(learner, LEARNER_KEYS, where)
        for setting, s_over in settings.items():
            label = f"{name}__{setting}" if setting else str(name)
            for seed in table_seeds:
                # One thread per run, since runs share the cores; a file or command line that runs one at a
                # time may give each run more (run.threads=2: the pixel update ~1.5x faster in wall time).
                over = [("run.threads", 1), *common, *_pairs(learner.get("overrides"), where),
                        *_pairs(s_over, f"{path}: compare.settings.{setting}"), *overrides,
                        ("run.seed", seed), ("run.progress", False)]
                try:
                    cfg = C.load_config(str(learner["preset"]), over)
                except C.ConfigError as e:
                    raise C.ConfigError(f"{where}: {e}") from None
                exp.jobs.append(Job(label, str(name), seed, cfg, root / label / f"seed{seed}"))
    if spec.get("tests") is not None:
        from softac.final_tests import check_tests, parse_tests

        # Checked before any run starts: a test refused after hours of training would have wasted them.
        exp.tests = parse_tests(spec["tests"], f"{path}: compare.tests")
        check_tests(exp.tests, list({j.label: j for j in exp.jobs}.values()), f"{path}: compare.tests")
    return exp


# --------------------------------------------------------------------------- running
def last_step(run_dir: Path, log: str = "eval.csv") -> int:
    """The step of the last row of the run's ``log``: by default its last evaluation (0 before any)."""
    rows = read_csv(run_dir / log) if (run_dir / log).exists() else []
    return int(rows[-1]["step"]) if rows else 0


def is_finished(job: Job) -> bool:
    """``final_eval.txt`` is written when a run completes; a longer total_steps makes it unfinished again."""
    return (job.run_dir / "final_eval.txt").exists() and last_step(job.run_dir) >= job.cfg.run.total_steps


def _command(job: Job, config_path: Path) -> list[str]:
    cmd = [sys.executable, "-m", "softac.cli", "train", str(config_path), "--run-dir", str(job.run_dir)]
    return cmd + (["--resume"] if (job.run_dir / "checkpoint.pt").exists() else ["--force"])


def select_learners(exp: Experiment, learners) -> list[Job]:
    """The jobs to run: the run seeds' of the named learners (all when ``learners`` is None); unknown names are
    a one-line error."""
    to_run = [j for j in exp.jobs if j.seed in exp.seeds]
    if learners is None:
        return to_run
    known = list(dict.fromkeys(j.learner for j in exp.jobs))
    unknown = [n for n in learners if n not in known]
    if unknown:
        raise C.ConfigError(f"{exp.path}: no learner {', '.join(map(repr, unknown))}; the learners are {', '.join(known)}")
    return [j for j in to_run if j.learner in learners]


def _progress(job: Job) -> str:
    """``label__seedK: step / total steps, last eval R`` from the run's eval log."""
    rows = read_csv(job.run_dir / "eval.csv") if (job.run_dir / "eval.csv").exists() else []
    last = f", last eval {rows[-1]['return_mean']:.1f}" if rows else ""
    step = int(rows[-1]["step"]) if rows else 0
    return f"{job.label}__seed{job.seed}: {step:,} / {job.cfg.run.total_steps:,} steps{last}"


def _die_with_parent(parent: int):
    """A ``preexec_fn``: the kernel kills the child when the process that started it dies (Linux's
    PR_SET_PDEATHSIG), so that a comparison killed by SIGKILL leaves no run training on, orphaned, holding the
    lock of a run directory that the next `softac compare` must resume. Elsewhere: nothing."""
    def arm() -> None:
        import ctypes

        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            return
        if os.getppid() != parent:  # the parent died before the signal was armed
            os._exit(1)
    return arm


def _popen(job: Job, cmd: list[str], out, env: dict) -> subprocess.Popen:
    arm = _die_with_parent(os.getpid()) if sys.platform.startswith("linux") else None
    return subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=env, preexec_fn=arm)


def run_jobs(exp: Experiment, jobs: int, log=print, learners=None, status_every: float = 600.0,
             launch=None) -> list[Job]:
    """Run the unfinished jobs (of ``learners`` only, if given), at most ``jobs`` at a time, each a
    ``softac train`` process on one thread; every ``status_every`` seconds one line says where each running job
    is (its last evaluation). Returns the jobs that did not finish, each stopped by a signal at its checkpoint or
    failed (its log says why), as a line for each says. ``launch(job, cmd, out, env)`` starts a run and returns
    what ``subprocess.Popen`` would (a process here by default; a Ray task with
    :class:`softac.ray_cluster.RayLauncher`)."""
    chosen = select_learners(exp, learners)
    # Seed by seed, every learner's first: a comparison stopped part-way has runs of each learner to compare.
    pending = sorted((j for j in chosen if not is_finished(j)), key=lambda j: exp.seeds.index(j.seed))
    # A finished run kept without its checkpoint (results/ tracks logs only) cannot go on to a longer total_steps,
    # and starting it over would throw away a finished run: refused before anything starts.
    stuck = [j for j in pending if (j.run_dir / "final_eval.txt").exists() and not (j.run_dir / "checkpoint.pt").exists()]
    if stuck:
        raise C.ConfigError(
            f"{', '.join(f'{j.label}__seed{j.seed} ({last_step(j.run_dir):,} steps)' for j in stuck)} finished and "
            f"kept no checkpoint to go on from to run.total_steps={stuck[0].cfg.run.total_steps:,}; delete "
            f"{'their folders' if len(stuck) > 1 else 'its folder'} under {exp.out_dir} to rerun from scratch, or give "
            f"another out_dir")
    skipped = len(chosen) - len(pending)
    if skipped:
        log(f"{skipped} of {len(chosen)} runs already finished, skipped")
    spool = exp.out_dir / "jobs"
    spool.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, **THREAD_ENV}
    running: list[tuple[Job, subprocess.Popen, float, object]] = []
    failed: list[Job] = []
    total, done = len(pending), 0
    # A SIGTERM (a scheduler's or `kill`'s stop) is handled as Ctrl-C, so the runs stop with the comparison
    # instead of running on orphaned. (Background jobs of a non-interactive shell ignore SIGINT.)
    on_main = threading.current_thread() is threading.main_thread()
    old_term = signal.signal(signal.SIGTERM, _interrupt) if on_main else None
    last_status = time.perf_counter()
    try:
        while pending or running:
            while pending and len(running) < jobs:
                job = pending.pop(0)
                stem = f"{job.label}__seed{job.seed}"
                config_path = spool / f"{stem}.yaml"
                C.save_yaml(job.cfg, config_path)
                out = open(spool / f"{stem}.log", "a")
                cmd = _command(job, config_path)
                log(f"start {stem} ({'resume' if '--resume' in cmd else 'new'})")
                if "--resume" in cmd:  # where it stands: a 2M-step run may be on its third sitting
                    log(f"  {_progress(job)}")
                running.append((job, (launch or _popen)(job, cmd, out, env), time.perf_counter(), out))
            time.sleep(0.5)
            if running and time.perf_counter() - last_status >= status_every:
                last_status = time.perf_counter()
                log("running: " + "; ".join(_progress(job) for job, *_ in running))
            for item in list(running):
                job, proc, t0, out = item
                if proc.poll() is None:
                    continue
                running.remove(item)
                out.close()
                done += 1
                stem = f"{job.label}__seed{job.seed}"
                if proc.returncode == 0:
                    log(f"[{done}/{total}] done {stem} in {time.perf_counter() - t0:.0f}s")
                elif proc.returncode in STOPPED_CODES:
                    failed.append(job)
                    log(f"[{done}/{total}] stopped {stem} by {STOPPED_CODES[proc.returncode]} (last evaluation at "
                        f"{last_step(job.run_dir):,} steps); its checkpoint is kept and the same command resumes it")
                else:
                    failed.append(job)
                    log(f"[{done}/{total}] FAILED {stem} (exit {proc.returncode}); see {spool / (stem + '.log')}")
    except KeyboardInterrupt:
        for _, proc, _, _ in running:
            proc.terminate()  # each keeps its last checkpoint: the next `softac compare` resumes it
        for _, proc, _, _ in running:
            proc.wait()
        raise
    finally:
        if on_main:
            signal.signal(signal.SIGTERM, old_term)
    return failed


def _interrupt(signum, frame):
    raise KeyboardInterrupt


# --------------------------------------------------------------------------- table and plot
def _steps_to(rows: list[dict], threshold: float) -> float:
    for r in rows:
        if r["return_mean"] >= threshold:
            return r["step"]
    return math.nan


def _mean_finite(values) -> float:
    vals = [v for v in values if not math.isnan(v)]
    return float(np.mean(vals)) if vals else math.nan


def _last(rows: list[dict], key: str) -> float:
    """The last logged value of ``key`` (losses appear only once updates start)."""
    for r in reversed(rows):
        if not math.isnan(r.get(key, math.nan)):
            return r[key]
    return math.nan


def read_best_eval(run_dir: Path) -> dict | None:
    """``RUN/best_eval.yaml`` (the figures of the evaluation that wrote best.pt), None where a run has none or it
    does not read."""
    import yaml

    try:
        data = yaml.safe_load((Path(run_dir) / "best_eval.yaml").read_text())
        return data if isinstance(data, dict) and {"step", "return_mean"} <= set(data) else None
    except (OSError, yaml.YAMLError):
        return None


def summarize(exp: Experiment) -> list[dict]:
    """One row per learner (x setting): figures over the seeds that have at least one evaluation.

    Besides the return: the final evaluation's episode length and the metrics the runs declare (success rate,
    crash rate, ... where the task reports them), and each training loss's last logged value (report 002
    compares losses, returns and episode lengths)."""
    table = []
    for label in exp.labels:
        runs, dirs = [], []  # (seed, eval rows, train rows) of each seed with at least one evaluation; its run dir
        for job in (j for j in exp.jobs if j.label == label):
            evals = read_csv(job.run_dir / "eval.csv") if (job.run_dir / "eval.csv").exists() else []
            if evals:
                train_rows = read_csv(job.run_dir / "train.csv") if (job.run_dir / "train.csv").exists() else []
                runs.append((job.seed, evals, train_rows))
                dirs.append(job.run_dir)
        if not runs:
            continue
        last_eval = [evals[-1] for _, evals, _ in runs]
        last_train = [train_rows for _, _, train_rows in runs]
        finals = [e["return_mean"] for e in last_eval]
        ends = [t[-1] if t else e for e, t in zip(last_eval, last_train)]
        times = [r["time"] for r in ends]
        rates = [r["step"] / max(r["time"], 1e-9) for r in ends]
        steps = [int(e["step"]) for e in last_eval]
        seeds = [seed for seed, _, _ in runs]
        reach = [_steps_to(evals, exp.threshold) for _, evals, _ in runs] if exp.threshold is not None else []
        first = next(j for j in exp.jobs if j.label == label)
        row = {"learner": label, "algo": first.cfg.algo.name, "env": first.cfg.env.id, "seeds": len(seeds),
               "env_steps": min(steps), "env_steps_max": max(steps), "planned_steps": first.cfg.run.total_steps,
               "final_return_mean": float(np.mean(finals)), "final_return_std": float(np.std(finals))}
        # The IQM and the mean with 95 % stratified bootstrap intervals over the runs (softac.stats: rliable's).
        row.update(row_fields({k: S.interval(finals, k) for k in S.STATISTICS}))
        # One evaluation is a snapshot of a policy that can swing between evaluations; the last few are steadier.
        recent = [float(np.mean([e["return_mean"] for e in evals[-RECENT_EVALS:]])) for _, evals, _ in runs]
        row.update(recent_return_mean=float(np.mean(recent)), recent_return_std=float(np.std(recent)))
        # The best policy each run passed through (RUN/best.pt), with the figures of the evaluation that picked it.
        bests = [b for b in map(read_best_eval, dirs) if b is not None]
        if bests:
            row.update(best_seeds=len(bests), best_return_mean=float(np.mean([b["return_mean"] for b in bests])),
                       best_return_std=float(np.std([b["return_mean"] for b in bests])),
                       best_step_mean=float(np.mean([b["step"] for b in bests])))
        for key in ("length_mean", *(m.name for m in declared_metrics(dirs))):
            if any(key in e for e in last_eval):
                row[f"final_{key}"] = _mean_finite([e.get(key, math.nan) for e in last_eval])
        row.update(wall_time_s=float(np.mean(times)), steps_per_s=float(np.mean(rates)))
        if exp.threshold is not None:
            hit = [s for s in reach if not math.isnan(s)]
            row["steps_to_threshold"] = float(np.mean(hit)) if hit else math.nan
            row["reached"] = f"{len(hit)}/{len(reach)}"
        for key in sorted({k for rows in last_train for r in rows for k in r if k.startswith("loss_")}):
            row[f"final_{key}"] = _mean_finite([_last(rows, key) for rows in last_train])
        if exp.tests:
            from softac.final_tests import summarize as summarize_tests

            row.update(summarize_tests(exp, label))
        table.append(row)
    return table


def _column(metric) -> str:
    """A metric's column: its label, marked as the final evaluation's (a note in brackets the label has joins it:
    "CarRacing-v3 score (final eval, the task's endings)")."""
    name, _, note = metric.label.partition(" (")
    return f"{name} (final eval, {note}" if note else f"{metric.label} (final eval)"


def _markdown(exp: Experiment, table: list[dict]) -> str:
    thr = exp.threshold is not None
    has = lambda key: any(key in r for r in table)
    pct = lambda v: "—" if math.isnan(v) else f"{100 * v:.0f} %"
    head = ["learner", "algo", "seeds", "env steps", "final eval return (mean ± std over seeds)",
            "final eval return: IQM [95 % CI]", "final eval return: mean [95 % CI]",
            f"mean of the last {RECENT_EVALS} evals (± std over seeds)"]
    # The rates the runs declare, the episode length, then their other figures (CarRacing-v3's score).
    metrics = declared_metrics(j.run_dir for j in exp.jobs if (j.run_dir / "eval.csv").exists())
    rates = [m for m in metrics if m.percent and has(f"final_{m.name}")]
    best = has("best_return_mean")
    head += ["best policy's eval return (best.pt, mean ± std over seeds)", "best at env step (mean)"] if best else []
    figures = [m for m in metrics if not m.percent and has(f"final_{m.name}")]
    head += [_column(m) for m in rates]
    head += ["episode length (final eval)"] if has("final_length_mean") else []
    head += [_column(m) for m in figures]
    head += [f"env steps to {exp.threshold:g} (reached)"] if thr else []
    for t in exp.tests:  # report 003's test figures, a column group per test
        head += [f"{t.name}: success", f"{t.name}: mean return (± std over seeds)",
                 f"{t.name}: mean return of the successful episodes"]
    head += ["wall time per run", "steps/s", "last training losses"]
    # A packaged preset is named as the user typed it, not by where this installation keeps it.
    packaged = exp.path.resolve().parent == C.EXPERIMENTS_DIR
    command = exp.command or " ".join(["softac compare", exp.path.stem if packaged else str(exp.path),
                                       *(o if isinstance(o, str) else f"{o[0]}={o[1]}" for o in exp.overrides)])
    lines = [f"# {exp.description or exp.path.stem}", "",
             f"`{command}` (ran seeds {exp.seeds}; the table has every seed with an evaluation), table written "
             f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; "
             f"{exp.jobs[0].cfg.env.id}; the final eval is the deterministic policy's mean return over "
             f"{exp.jobs[0].cfg.run.eval_episodes} episodes at the last evaluation; rates and lengths are means "
             f"over seeds; losses are each run's last logged training value, averaged over seeds."
             + (" The best policy is each run's best.pt: of all its evaluations, the one with the highest mean return, "
                "with that evaluation's own figure (the episodes it was picked on, so an optimistic one; "
                "`softac eval RUN --best` tests it on other seeds)." if best else "")
             + (" " + _tests_note(exp) if exp.tests else ""), "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in table:
        partial = "" if r["env_steps"] >= r["planned_steps"] else f" of {r['planned_steps']} (partial)"
        # Seeds at different steps (one run on further) are averaged as they are; the range says so.
        span = f"{r['env_steps']}" + (f"-{r['env_steps_max']}" if r["env_steps_max"] > r["env_steps"] else "")
        cells = [r["learner"], r["algo"], str(r["seeds"]), f"{span}{partial}",
                 f"{r['final_return_mean']:.1f} ± {r['final_return_std']:.1f}",
                 f"{r['final_return_iqm']:.1f} [{r['final_return_iqm_ci_low']:.1f}, {r['final_return_iqm_ci_high']:.1f}]",
                 f"{r['final_return_mean']:.1f} [{r['final_return_mean_ci_low']:.1f}, "
                 f"{r['final_return_mean_ci_high']:.1f}]",
                 f"{r['recent_return_mean']:.1f} ± {r['recent_return_std']:.1f}"]
        if best and "best_return_mean" in r:
            few = f" ({r['best_seeds']} seeds)" if r["best_seeds"] != r["seeds"] else ""
            cells += [f"{r['best_return_mean']:.1f} ± {r['best_return_std']:.1f}{few}", f"{r['best_step_mean']:,.0f}"]
        elif best:
            cells += ["—", "—"]
        cells += [pct(r.get(f"final_{m.name}", math.nan)) for m in rates]
        for key in ("final_length_mean", *(f"final_{m.name}" for m in figures)):
            if has(key):
                value = r.get(key, math.nan)
                cells.append("—" if math.isnan(value) else f"{value:.1f}")
        if thr:
            s = r["steps_to_threshold"]
            cells.append(("—" if math.isnan(s) else f"{s:,.0f}") + f" ({r['reached']})")
        losses = ", ".join(f"{k[len('final_'):]} {v:.3g}" for k, v in r.items()
                           if k.startswith("final_loss_") and not math.isnan(v))
        for t in exp.tests:
            p = f"test_{t.name}_"
            if p + "return_mean" not in r:
                cells += ["—", "—", "—"]
                continue
            at = "" if r[p + "step_min"] >= r["planned_steps"] else f" (at {r[p + 'step_min']:,} steps)"
            won = r.get(p + "success_return_mean", math.nan)
            cells += [pct(r.get(p + "success_rate", math.nan)) + at, f"{r[p + 'return_mean']:.1f} ± "
                      f"{r[p + 'return_std']:.1f}", "—" if math.isnan(won) else f"{won:.1f}"]
        cells += [f"{r['wall_time_s']:.0f} s", f"{r['steps_per_s']:.0f}", losses or "—"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _tests_note(exp: Experiment) -> str:
    from softac.final_tests import header_note

    return header_note(exp)


def write_report(exp: Experiment) -> dict[str, Path]:
    """comparison.md, comparison.csv and comparison.png in ``out_dir``; returns their paths."""
    from softac import intervals as over_seeds
    from softac.plot import plot_runs, plot_training

    table = summarize(exp)
    if not table:
        raise C.ConfigError(f"no run of {exp.path} has an evaluation yet (looked in {exp.out_dir})")
    out = {"md": exp.out_dir / "comparison.md", "csv": exp.out_dir / "comparison.csv",
           "png": exp.out_dir / "comparison.png", "training_png": exp.out_dir / "comparison_training.png",
           "profile_png": exp.out_dir / "comparison_profile.png"}
    groups = {}
    for label in exp.labels:
        dirs = [j.run_dir for j in exp.jobs if j.label == label and (j.run_dir / "eval.csv").exists()
                and read_csv(j.run_dir / "eval.csv")]
        if dirs:
            groups[label] = dirs
    # Over seeds: IQM and mean with intervals, P(one learner's run beats another's), the performance profile.
    scores = over_seeds.scores(groups)
    pairs = over_seeds.pairs(scores)
    out["md"].write_text(_markdown(exp, table) + "\n" + over_seeds.markdown(scores, pairs))
    with open(out["csv"], "w", newline="") as f:
        w = csv.DictWriter(f, list(dict.fromkeys(k for r in table for k in r)))
        w.writeheader()
        w.writerows(table)
    if pairs:
        out["pairs_csv"] = exp.out_dir / "comparison_pairs.csv"
        out["pairs_csv"].write_text(over_seeds.pairs_csv(pairs))
    title = exp.description or exp.path.stem
    plot_runs([d for ds in groups.values() for d in ds], out["png"], title, groups=groups)
    plot_training(groups, out["training_png"], title)
    if scores:
        over_seeds.plot_profile(scores, out["profile_png"], title)
    else:
        del out["profile_png"]
    if exp.tests:  # report 003's figures: the training curve of the return as trained, and the test episodes
        from softac.final_tests import plot_tests, plot_training_returns

        for key, made in (("training_return_png", plot_training_returns(groups, exp.out_dir /
                                                                        "comparison_training_return.png", title)),
                          ("tests_png", plot_tests(exp, exp.out_dir / "comparison_tests.png", title))):
            if made is not None:
                out[key] = made
    return out


def compare(name_or_path: str, overrides=(), jobs: int | None = None, out_dir: str | None = None, seeds=None,
            log=print, learners=None, status_every: float = 600.0,
            ray: str | None = None, command: str | None = None) -> tuple[dict[str, Path], list[Job]]:
    """Run (or resume) an experiment and write its table and plot; returns (outputs, failed jobs).

    ``learners`` restricts which runs start; the table and plot still cover every run of the experiment
    that has an evaluation, so a grid can be run a few learners at a time. ``ray``: run them as Ray tasks on the
    cluster at that address (``"local"``: a Ray started here), as many at a time as it has CPUs by default.
    ``command``: the command line as typed, which the table (and so ``softac report``) quotes; default: one made
    from the file and the overrides."""
    if jobs is not None and (isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1):
        raise C.ConfigError(f"--jobs: runs at a time, an integer >= 1 (or leave it out for one per core), got {jobs!r}")
    exp = load_experiment(name_or_path, overrides, out_dir, seeds)
    exp.command = command
    chosen = select_learners(exp, learners)
    launcher = None
    if ray is not None:
        from softac.ray_cluster import RayLauncher

        launcher = RayLauncher(ray)
    n = jobs or (launcher.slots if launcher else os.cpu_count()) or 1
    plural = lambda n, word: f"{n} {word}" + ("" if n == 1 else "s")
    only = f" (learners {', '.join(learners)}: {plural(len(chosen), 'run')})" if learners is not None else ""
    log(f"{exp.path}: {plural(len(exp.labels), 'learner')} x {plural(len(exp.seeds), 'seed')} = "
        f"{plural(len(select_learners(exp, None)), 'run')}{only}, "
        f"{n} at a time, in {exp.out_dir}")
    try:
        failed = run_jobs(exp, n, log, learners, status_every, launch=launcher)
        if exp.tests:
            from softac.final_tests import run_tests

            run_tests(exp, chosen, log)  # each run's final policy, on the envs the file's tests name
    finally:
        if launcher is not None:
            launcher.close()
    return write_report(exp), failed
