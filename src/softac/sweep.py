"""``softac sweep``: a hyper-parameter search over any config keys with Optuna, as the RL Zoo's ``--optimize`` does.

A sweep file is a config, what every trial trains (``extends:`` a preset as usual), with a ``sweep:`` section:

    extends: report004-walker
    run: {total_steps: 100000, eval_every: 10000}
    sweep:
      space:                                      # config key -> its range, sampled in this order
        algo.lr_actor: {loguniform: [1.0e-4, 1.0e-3]}
        algo.lr_critic: {same_as: algo.lr_actor}  # one learning rate for all (report 004's l_r)
        algo.tau: {uniform: [0.001, 0.02]}
        algo.learning_starts: {int: [1000, 10000], step: 1000}
        algo.hidden_sizes: {choice: [[256, 256], [512, 512]]}
        algo.learn_alpha: {choice: [true, false]}
        algo.alpha: {loguniform: [0.01, 0.5], when: {algo.learn_alpha: false}}  # sampled only then
        algo.target_entropy:                     # one key decides another's range
          given: algo.hidden_sizes
          cases: {"[256, 256]": {uniform: [-6, -2]}, "[512, 512]": {choice: [-4, -2]}}
      seeds: [0, 1]                 # each trial trains every seed; the objective aggregates them
      n_trials: 20                  # trials this command runs at most (the RL Zoo's --n-trials)
      max_total_trials: 20          # trials in the storage in all (default n_trials: rerunning resumes)
      sampler: tpe                  # tpe (multivariate) | random | grid; sampler_seed, startup_trials
      pruner: median                # median | successive-halving | none, or {name: median, warmup_steps: ...}
      objective: {metric: return_mean, last_k: 3, over_seeds: mean, direction: maximize}
      storage: sqlite               # sqlite (SWEEP_DIR/sweep.db) | journal (SWEEP_DIR/sweep.journal) | URL | file
      start_with: [{algo.lr_actor: 3.0e-4, ...}]   # trials to evaluate first (a published setting)

Every trial's seeds are ordinary run directories, ``SWEEP_DIR/trials/<trial>/seed<S>/``, trained by the same
:func:`softac.train.loop.train` as ``softac train``; each evaluation is reported to the pruner, which stops a
trial that falls behind (its checkpoint kept, the trial marked pruned). The storage makes the sweep resumable:
the same command goes on, and a trial that was interrupted is run again from its checkpoints. ``--jobs N``
runs N processes sharing it. The results are ``sweep.md`` and ``sweep.csv`` (every trial's settings, objective,
status and wall time), ``best.yaml`` (the best trial's config, which ``softac train best.yaml`` runs as is) and
PNG plots. ``--ray [ADDRESS]`` runs the same sweep as Ray Tune trials (:func:`sweep_on_ray`; reaching Ray is
:mod:`softac.ray_cluster`'s).
"""

from __future__ import annotations

import difflib
import json
import math
import os
import random
import subprocess
import sys
import time
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import yaml

from softac import config as C
from softac.callbacks import Callback
from softac.log import read_csv
from softac.store import TurnLock
from softac.sweep_space import Space, check_value, parse_space
from softac.sweep_space import show, text

SWEEPS_DIR = C.EXPERIMENTS_DIR / "sweeps"  # the packaged sweep files (`softac sweep report004-sweep`)
SWEEP_KEYS = {"space", "seeds", "n_trials", "max_total_trials", "sampler", "sampler_seed", "startup_trials",
              "pruner", "objective", "storage", "out_dir", "study_name", "start_with"}
SAMPLERS = ("tpe", "random", "grid")
PRUNERS = {"median": {"startup_trials", "warmup_steps"},
           "successive-halving": {"min_resource", "reduction_factor", "min_early_stopping_rate"},
           "none": set()}
OBJECTIVE_KEYS = {"metric", "last_k", "over_seeds", "direction"}
AGGREGATES = {"mean": np.mean, "median": np.median, "min": np.min, "max": np.max}
EVAL_FIGURES = ("return_mean", "return_std", "return_min", "return_max", "length_mean")
# Settings that change how a trial runs, not what it learns: a sweep resumed with another value goes on.
FREE_KEYS = {"description", "run.progress", "run.threads", "algo.compile", "env.imports"}
GRID_MAX = 10_000
HEARTBEAT_S, GRACE_S = 30, 120  # a trial whose process died goes back in the queue after GRACE_S
INSTALL = "softac sweep needs Optuna: pip install 'softac[sweep]'"
LOCKED_TRIES = 6  # SQLite answers "database is locked" to processes that open it at the same instant: wait, retry


class WorkersFailed(RuntimeError):
    """Some of ``softac sweep --jobs N``'s processes exited with an error; the sweep's table was still written."""


def _optuna():
    try:
        import optuna
    except ImportError:
        raise C.ConfigError(INSTALL) from None
    optuna.logging.set_verbosity(optuna.logging.ERROR)  # each trial gets one line of ours instead
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    return optuna


# --------------------------------------------------------------------------- the sweep file
@dataclass(frozen=True)
class Objective:
    """What a trial scores: per seed the mean of the last ``last_k`` evaluations' ``metric``, then ``over_seeds``."""

    metric: str = "return_mean"
    last_k: int = 3
    over_seeds: str = "mean"
    direction: str = "maximize"

    def of_run(self, rows: list[dict]) -> float:
        values = [r[self.metric] for r in rows[-self.last_k:] if not math.isnan(r.get(self.metric, math.nan))]
        return float(np.mean(values)) if values else math.nan

    def over(self, values: list[float]) -> float:
        return float(AGGREGATES[self.over_seeds](values))

    @property
    def text(self) -> str:
        return (f"{self.over_seeds} over seeds of the mean {self.metric} of the last {self.last_k} evaluations "
                f"({self.direction})")


@dataclass
class Sweep:
    path: Path
    description: str
    base: dict                 # the raw config every trial starts from (file + command-line overrides)
    base_cfg: C.Config
    space: Space
    seeds: list[int]
    n_trials: int
    max_total_trials: int
    sampler: str
    sampler_seed: int
    startup_trials: int
    pruner: dict
    objective: Objective
    storage: str
    out_dir: Path
    study_name: str
    start_with: list[dict]
    section: dict = field(default_factory=dict)  # the sweep section as run (for SWEEP_DIR/sweep.yaml)
    overrides: list = field(default_factory=list)

    @property
    def trial_steps(self) -> int:
        """A trial's env steps over all its seeds: the axis its evaluations are reported on."""
        return len(self.seeds) * self.base_cfg.run.total_steps

    def fingerprint(self) -> dict:
        """What the trials of this sweep mean; a storage holding another sweep's trials is refused."""
        flat = {k: v for k, v in C.flatten(C.to_dict(self.base_cfg)).items() if k not in FREE_KEYS}
        return {"config": flat, "space": self.section["space"], "seeds": self.seeds,
                "objective": self.objective.__dict__}


def _sweep_path(name_or_path: str) -> Path:
    path = Path(name_or_path)
    if path.is_file():
        return path
    packaged = {p.stem: p for p in sorted(SWEEPS_DIR.glob("*.yaml"))}
    if name_or_path in packaged:
        return packaged[name_or_path]
    close = difflib.get_close_matches(path.stem, list(packaged), 1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    raise C.ConfigError(f"no sweep file {name_or_path!r}{hint}: give a YAML file with a 'sweep:' section, or one "
                        f"of {', '.join(packaged) or 'the packaged sweeps'}")


def _read_sweep(path: Path) -> tuple[dict, dict]:
    """(the config part, the sweep section) of a sweep file; a file of another kind is a one-line error."""
    if path.suffix not in (".yaml", ".yml"):
        raise C.ConfigError(f"{path}: not a sweep file: a sweep is a YAML config (.yaml) with a 'sweep:' section")
    try:
        raw = C.load_yaml(path.read_text())  # duplicate keys refused, as in every config file
    except (yaml.YAMLError, UnicodeDecodeError) as e:
        raise C.ConfigError(f"{path}: not valid YAML: {getattr(e, 'problem', None) or type(e).__name__}") from None
    if not isinstance(raw, dict) or not isinstance(raw.get("sweep"), dict):
        other = ("a comparison: `softac compare` runs it" if isinstance(raw, dict) and raw.get("compare")
                 else "a config: `softac train` runs it" if isinstance(raw, dict) else "not a YAML mapping")
        raise C.ConfigError(f"{path}: not a sweep (no 'sweep:' section with a space); it is {other}")
    data = C.load_raw(str(path))  # follows extends, as `softac train` reads the file
    section = data.pop("sweep")
    for k in section:
        if k not in SWEEP_KEYS:
            raise C.ConfigError(f"{path}: {C.unknown_key(f'sweep.{k}', SWEEP_KEYS)}")
    return data, section


def _int(section: dict, key: str, default, path: Path, low: int = 1):
    value = section.get(key, default)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise C.ConfigError(f"{path}: sweep.{key}: expected an integer >= {low}, got {value!r}")
    return value


def _seeds(seeds, path: Path) -> list[int]:
    integers = isinstance(seeds, list) and all(isinstance(s, int) and not isinstance(s, bool) for s in seeds)
    if not integers or not seeds:
        raise C.ConfigError(f"{path}: sweep.seeds: expected a non-empty list of integers, got {seeds!r}")
    if len(set(seeds)) < len(seeds):
        raise C.ConfigError(f"{path}: sweep.seeds: the seeds repeat: {seeds!r}")
    return seeds


def _pruner(spec, path: Path) -> dict:
    spec = {"name": spec} if isinstance(spec, str) or spec is None else spec
    if not isinstance(spec, dict) or spec.get("name", "median") not in PRUNERS:
        name = spec.get("name") if isinstance(spec, dict) else spec
        close = difflib.get_close_matches(str(name), list(PRUNERS), 1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise C.ConfigError(f"{path}: sweep.pruner: {name!r} is not a pruner{hint}; valid: {', '.join(PRUNERS)}")
    spec = {"name": "median", **spec}
    unknown = set(spec) - {"name"} - PRUNERS[spec["name"]]
    if unknown:
        takes = ", ".join(sorted(PRUNERS[spec["name"]])) or "no options"
        raise C.ConfigError(f"{path}: sweep.pruner: {spec['name']} takes {takes}, not {', '.join(sorted(unknown))}")
    for k, v in spec.items():
        low = 2 if k == "reduction_factor" else 0
        ok = k == "name" or (k == "min_resource" and v == "auto") or (
            isinstance(v, int) and not isinstance(v, bool) and v >= low)
        if not ok:
            raise C.ConfigError(f"{path}: sweep.pruner.{k}: expected an integer >= {low}"
                                f"{' or auto' if k == 'min_resource' else ''}, got {v!r}")
    return spec


def _objective(spec, base_cfg: C.Config, path: Path) -> Objective:
    spec = {} if spec is None else spec
    if not isinstance(spec, dict):
        raise C.ConfigError(f"{path}: sweep.objective: expected {{metric: return_mean, last_k: 3, over_seeds: mean}}, "
                            f"got {spec!r}")
    for k in spec:
        if k not in OBJECTIVE_KEYS:
            raise C.ConfigError(f"{path}: {C.unknown_key(f'sweep.objective.{k}', OBJECTIVE_KEYS)}")
    obj = Objective(**spec)
    from softac.envs.make import env_spec

    figures = [*EVAL_FIGURES, *(m.name for m in env_spec(base_cfg.env).metrics)]
    checks = [("metric", obj.metric, figures), ("over_seeds", obj.over_seeds, list(AGGREGATES)),
              ("direction", obj.direction, ["maximize", "minimize"])]
    for key, value, valid in checks:
        if value not in valid:
            close = difflib.get_close_matches(str(value), valid, 1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise C.ConfigError(f"{path}: sweep.objective.{key}: {value!r} is not valid{hint}; "
                                f"valid: {', '.join(valid)}")
    if isinstance(obj.last_k, bool) or not isinstance(obj.last_k, int) or obj.last_k < 1:
        raise C.ConfigError(f"{path}: sweep.objective.last_k: expected an integer >= 1, got {obj.last_k!r}")
    return obj


def _start_with(points, space: Space, base: dict, path: Path) -> list[dict]:
    """Trials evaluated first (a published setting): each a mapping of space keys to values in their ranges."""
    if points is None:
        return []
    if not isinstance(points, list) or not all(isinstance(p, dict) for p in points):
        raise C.ConfigError(f"{path}: sweep.start_with: expected a list of {{space key: value}}, got {points!r}")
    dims = {d.key: d for d in space.dims}
    for i, point in enumerate(points):
        where = f"{path}: sweep.start_with[{i}]"
        for key, value in point.items():
            d = dims.get(key)
            if d is None or d.kind == "same_as" or d.given:
                raise C.ConfigError(f"{where}: {key!r} is not a sampled key of the space "
                                    f"({', '.join(k for k, d in dims.items() if d.kind not in ('same_as', '') )})")
            inside = (text(value) in {text(c) for c in d.choices} if d.kind == "choice"
                      else isinstance(value, (int, float)) and not isinstance(value, bool) and d.low <= value <= d.high)
            if not inside:
                raise C.ConfigError(f"{where}: {key}: {value!r} is outside its range")
            check_value(base, key, value, where)
    return points


def load_sweep(name_or_path: str, overrides=(), n_trials: int | None = None, max_total_trials: int | None = None,
               storage: str | None = None, out_dir: str | None = None) -> Sweep:
    """Read and check a sweep file (with the command line's changes) before any trial starts."""
    path = _sweep_path(name_or_path)
    data, section = _read_sweep(path)
    try:
        base = C.apply_overrides(data, list(overrides))
        base_cfg = C.from_dict(base)
    except C.ConfigError as e:
        raise C.ConfigError(f"{path}: {e}") from None
    base = C.to_dict(base_cfg)
    space = parse_space(section.get("space"), base, f"{path}: sweep.space")
    seeds = _seeds(section.get("seeds", [base_cfg.run.seed]), path)
    sampler = section.get("sampler", "tpe")
    if sampler not in SAMPLERS:
        close = difflib.get_close_matches(str(sampler), SAMPLERS, 1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise C.ConfigError(f"{path}: sweep.sampler: {sampler!r} is not a sampler{hint}; valid: {', '.join(SAMPLERS)}")
    grid_size = _grid_size(space, path) if sampler == "grid" else None
    n = n_trials if n_trials is not None else _int(section, "n_trials", grid_size or 10, path)
    total = max_total_trials if max_total_trials is not None else _int(section, "max_total_trials", n, path)
    for flag, value in (("--n-trials", n), ("--max-total-trials", total)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise C.ConfigError(f"{flag}: expected an integer >= 1, got {value!r}")
    root = Path(out_dir or section.get("out_dir") or f"runs/{path.stem}")
    sweep = Sweep(path, str(data.get("description", "")), base, base_cfg, space, seeds, n,
                  min(total, grid_size) if grid_size else total, sampler,
                  _int(section, "sampler_seed", 0, path, low=0), _int(section, "startup_trials", 10, path, low=0),
                  _pruner(section.get("pruner", "median"), path), _objective(section.get("objective"), base_cfg, path),
                  str(storage or section.get("storage", "sqlite")), root,
                  str(section.get("study_name") or path.stem), [], overrides=list(overrides))
    sweep.start_with = _start_with(section.get("start_with"), space, base, path)
    sweep.section = {**section, "seeds": seeds, "n_trials": n, "max_total_trials": sweep.max_total_trials,
                     "storage": sweep.storage, "out_dir": str(root), "study_name": sweep.study_name}
    return sweep


def _grid_size(space: Space, path: Path) -> int:
    if space.conditional:
        raise C.ConfigError(f"{path}: sweep.sampler: grid takes no conditional keys (when, given); use tpe or random")
    size = 1
    for d in space.dims:
        if d.kind in ("uniform", "loguniform") and d.step is None:
            raise C.ConfigError(f"{path}: sweep.sampler: grid needs a finite set for {d.key}: a choice, an int range "
                                f"or a uniform range with a step")
        size *= len(d.grid()) if d.kind != "same_as" else 1
    if size > GRID_MAX:
        raise C.ConfigError(f"{path}: sweep.sampler: the grid has {size:,} points (at most {GRID_MAX:,}); use tpe")
    return size


# --------------------------------------------------------------------------- the storage and the study
def storage_url(sweep: Sweep) -> str:
    """``sqlite:///...`` or ``journal:PATH`` for the sweep's storage setting."""
    s = sweep.storage
    if s == "sqlite":
        return f"sqlite:///{sweep.out_dir / 'sweep.db'}"
    if s == "journal":
        return f"journal:{sweep.out_dir / 'sweep.journal'}"
    if "://" in s:
        return s
    if s.endswith((".db", ".sqlite", ".sqlite3")):
        return f"sqlite:///{s}"
    if s.endswith((".journal", ".log")):
        return f"journal:{s}"
    raise C.ConfigError(f"storage {s!r}: expected sqlite, journal, an Optuna storage URL (sqlite:///x.db, "
                        f"postgresql://...) or a .db / .journal file")


def storage_file(url: str) -> str | None:
    """The file of a SQLite or journal storage URL; None for a database server's."""
    return next((url[len(p):] for p in ("journal:", "sqlite:///") if url.startswith(p)), None)


def make_storage(sweep: Sweep, heartbeat: bool = True):
    """The Optuna storage, opened (and made) here: a path that cannot be written is a one-line error."""
    optuna = _optuna()
    url = storage_url(sweep)
    file = storage_file(url)
    if file is not None:
        try:
            Path(file).parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise C.ConfigError(f"storage {file} cannot be written: {e.strerror or e} ({Path(file).parent})") from None
        if Path(file).is_dir() or (Path(file).exists() and not os.access(file, os.W_OK)):
            why = "a directory" if Path(file).is_dir() else "read-only"
            raise C.ConfigError(f"storage {file} cannot be written: {why}")
    try:
        if url.startswith("journal:"):
            from optuna.storages.journal import JournalFileBackend, JournalStorage

            return JournalStorage(JournalFileBackend(file))
        kwargs = {"engine_kwargs": {"connect_args": {"timeout": 60}}} if url.startswith("sqlite") else {}
        if heartbeat:
            kwargs.update(heartbeat_interval=HEARTBEAT_S, grace_period=GRACE_S, heartbeat_stale_trial_callback=requeue)
        return optuna.storages.RDBStorage(url, **kwargs)
    except Exception as e:  # sqlalchemy's and the journal's errors, whatever the backend
        first = (str(e).strip().splitlines() or [type(e).__name__])[0][:160]
        raise C.ConfigError(f"storage {file or url} cannot be opened or written "
                            f"({type(e).__name__}: {first})") from None


def make_sampler(sweep: Sweep, offset: int = 0):
    """The sampler; ``offset`` (the trials already run, the worker's index) keeps processes from drawing alike."""
    optuna = _optuna()
    seed = None if sweep.sampler_seed is None else sweep.sampler_seed + offset
    if sweep.sampler == "random":
        return optuna.samplers.RandomSampler(seed=seed)
    if sweep.sampler == "grid":
        return optuna.samplers.GridSampler(sweep.space.grid(), seed=seed)
    # Multivariate TPE models the keys jointly; group=True splits a conditional space into the sets of keys that
    # are sampled together, instead of falling back to one key at a time.
    return optuna.samplers.TPESampler(multivariate=True, group=sweep.space.conditional, seed=seed,
                                      n_startup_trials=sweep.startup_trials, constant_liar=True)


def make_pruner(sweep: Sweep):
    optuna = _optuna()
    p = sweep.pruner
    if p["name"] == "none":
        return optuna.pruners.NopPruner()
    if p["name"] == "successive-halving":
        return optuna.pruners.SuccessiveHalvingPruner(min_resource=p.get("min_resource", "auto"),
                                                      reduction_factor=p.get("reduction_factor", 4),
                                                      min_early_stopping_rate=p.get("min_early_stopping_rate", 0))
    # The RL Zoo's default: no pruning in the first third of a run, whose early evaluations are noise.
    return optuna.pruners.MedianPruner(n_startup_trials=p.get("startup_trials", 5),
                                       n_warmup_steps=p.get("warmup_steps", sweep.base_cfg.run.total_steps // 3))


def _locked(e: Exception) -> bool:
    return "database is locked" in str(e)  # make_storage / _open_study keep the backend's first line in the message


def open_study(sweep: Sweep, sampler=None, heartbeat: bool = True):
    """Create or load the sweep's study; one that holds another sweep's trials is refused, untouched."""
    for attempt in range(LOCKED_TRIES):
        try:
            return _open_study(sweep, sampler, heartbeat)
        except C.ConfigError as e:
            if attempt == LOCKED_TRIES - 1 or not _locked(e):
                raise
            time.sleep(0.25 * 2 ** attempt + random.random() * 0.25)


def _open_study(sweep: Sweep, sampler=None, heartbeat: bool = True):
    optuna = _optuna()
    storage = make_storage(sweep, heartbeat)
    try:
        study = optuna.create_study(storage=storage, study_name=sweep.study_name, load_if_exists=True,
                                    direction=sweep.objective.direction, sampler=sampler or make_sampler(sweep),
                                    pruner=make_pruner(sweep))
    except Exception as e:
        first = (str(e).strip().splitlines() or [type(e).__name__])[0][:160]
        raise C.ConfigError(f"storage {storage_url(sweep)} cannot be opened or written "
                            f"({type(e).__name__}: {first})") from None
    mine = json.loads(json.dumps(sweep.fingerprint()))
    stored = study.user_attrs.get("sweep")
    if stored is None:
        study.set_user_attr("sweep", mine)
        for point in sweep.start_with if not study.trials else []:
            study.enqueue_trial(sweep.space.encode(point), user_attrs={"start_with": True})
    elif stored != mine:
        raise C.ConfigError(f"{storage_url(sweep)} holds study {sweep.study_name!r} of another sweep "
                            f"({_difference(stored, mine)}); nothing was changed: give another out_dir or study_name, "
                            f"or restore the file")
    return study


def _difference(stored: dict, mine: dict) -> str:
    for part in ("space", "seeds", "objective"):
        if stored.get(part) != mine.get(part):
            return f"its {part} was {json.dumps(stored.get(part))[:120]}"
    a, b = stored.get("config", {}), mine.get("config", {})
    keys = [k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
    return "its config differs: " + "; ".join(f"{k}: {a.get(k)!r} -> {b.get(k)!r}" for k in keys[:3])


def requeue(study, trial) -> None:
    """Queue an interrupted trial's settings again; the new trial goes on in the same run directories."""
    root = trial.user_attrs.get("resumes", trial.number)
    study.enqueue_trial(trial.params, user_attrs={"resumes": root})


def requeue_interrupted(study) -> int:
    """Queue again every trial stopped by Ctrl-C / SIGTERM that no later trial goes on with; returns how many."""
    trials = study.get_trials(deepcopy=False)
    n = 0
    for t in trials:
        if t.state.name != "FAIL" or not t.user_attrs.get("interrupted"):
            continue
        root = t.user_attrs.get("resumes", t.number)
        if not any(u.number > t.number and u.user_attrs.get("resumes") == root for u in trials):
            requeue(study, t)
            n += 1
    return n


def process_owner() -> dict:
    """This process as a trial's owner: the machine, the pid and when the process started (a pid the system has
    given to a new process since is another process)."""
    import socket

    return {"host": socket.gethostname(), "pid": os.getpid(), "started": _started(os.getpid())}


def _started(pid: int) -> str | None:
    """The start time of process ``pid`` in clock ticks since boot (Linux), None where it cannot be read."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rsplit(")", 1)[1].split()[19]  # field 22, counted after the command name's closing parenthesis


def owner_alive(owner) -> bool | None:
    """Whether the process ``owner`` names (:func:`process_owner`) still runs; None where this process cannot tell
    (another machine, or an owner recorded without a pid)."""
    import socket

    if not isinstance(owner, dict) or owner.get("host") != socket.gethostname() or not owner.get("pid"):
        return None
    pid = int(owner["pid"])
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # it runs, as another user
    started = _started(pid)
    return started is None or owner.get("started") is None or started == owner["started"]


def requeue_dead(study) -> int:
    """Queue again every running trial whose process on this machine has died without a word (SIGKILL, the OOM
    killer, a power cut): its trial stays RUNNING in the storage, and a journal storage has no heartbeat that would
    ever fail it. Called under the turn lock (:func:`ask_turn`); returns how many."""
    from optuna.trial import TrialState

    n = 0
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        if owner_alive(t.user_attrs.get("owner")) is not False:
            continue
        storage = study._storage
        sampled = bool(t.params)  # killed before it drew its settings: it made no run to go on with
        try:
            storage.set_trial_user_attr(t._trial_id, "interrupted", sampled)
            storage.set_trial_user_attr(t._trial_id, "killed", True)
            if not storage.set_trial_state_values(t._trial_id, state=TrialState.FAIL):
                continue
        except Exception:  # finished by another process meanwhile (its heartbeat check, say): nothing to queue
            continue
        if sampled:
            requeue(study, t)
            n += 1
    return n


def counted(study) -> int:
    """Trials that count toward max_total_trials: finished (complete, pruned) and running ones (the RL Zoo's count,
    so N processes do not overshoot by N)."""
    return sum(t.state.name in ("COMPLETE", "PRUNED", "RUNNING") for t in study.get_trials(deepcopy=False))


def waiting(study) -> int:
    return sum(t.state.name == "WAITING" for t in study.get_trials(deepcopy=False))


# --------------------------------------------------------------------------- one trial
def trial_dir(sweep: Sweep, root: int) -> Path:
    return sweep.out_dir / "trials" / f"{root:03d}"


def trial_config(sweep: Sweep, settings: dict, seed: int, threads: int | None = None) -> C.Config:
    """The config one seed of a trial trains: the sweep's config, the trial's settings, the seed."""
    over = [*settings.items(), ("run.seed", seed), ("run.progress", False)]
    if threads:
        over.append(("run.threads", threads))
    return C.from_dict(C.apply_overrides(sweep.base, over))


def run_finished(run_dir: Path, cfg: C.Config) -> bool:
    rows = read_csv(run_dir / "eval.csv") if (run_dir / "eval.csv").exists() else []
    return (run_dir / "final_eval.txt").exists() and bool(rows) and rows[-1]["step"] >= cfg.run.total_steps


def evals(run_dir: Path) -> list[dict]:
    return read_csv(run_dir / "eval.csv") if (run_dir / "eval.csv").exists() else []


def objective_of(sweep: Sweep, run_dirs: list[Path]) -> tuple[float, list[float]]:
    """The trial's objective and each seed's figure, from the runs' eval.csv (which a resumed run carries on)."""
    per_seed = [sweep.objective.of_run(evals(d)) for d in run_dirs]
    finite = [v for v in per_seed if not math.isnan(v)]
    return (sweep.objective.over(finite) if len(finite) == len(per_seed) else math.nan), per_seed


def run_stats(run_dirs: list[Path]) -> dict:
    """Env steps, training wall time (summed over seeds; a resumed run carries its earlier time) and steps/s."""
    steps, seconds = 0, 0.0
    for d in run_dirs:
        rows = read_csv(d / "train.csv") if (d / "train.csv").exists() else []
        if rows:
            steps += int(rows[-1]["step"])
            seconds += float(rows[-1]["time"])
    rate = round(steps / seconds, 1) if seconds else 0.0
    return {"env_steps": steps, "wall_time_s": round(seconds, 2), "steps_per_s": rate}


class ReportEvals(Callback):
    """Feeds each evaluation of a trial's seed to the pruner: the figure the objective would be if the run ended
    there (the mean of its last k evaluations), at the trial's env step (seed index x total steps + step), so
    trials are compared seed by seed at the same step. Once the pruner says so the run stops (and checkpoints)."""

    def __init__(self, sweep: Sweep, trial, index: int, run_dir: Path):
        self.sweep, self.trial, self.offset = sweep, trial, index * sweep.base_cfg.run.total_steps
        self.values: list[float] = []
        self.pruned_at: int | None = None
        for row in evals(run_dir):  # a resumed run's earlier evaluations are this trial's too
            self.values.append(row.get(sweep.objective.metric, math.nan))
            self._report(int(row["step"]))

    def _report(self, step: int) -> bool:
        value = float(np.mean(self.values[-self.sweep.objective.last_k:]))
        if math.isfinite(value):
            self.trial.report(value, self.offset + step)
        if self.pruned_at is None and self.trial.should_prune():
            self.pruned_at = self.offset + step
            self.trial.set_user_attr("pruned_at", self.pruned_at)
            self.trial.set_user_attr("last_value", value)
        return self.pruned_at is None

    def on_eval(self, trainer, results: dict):
        self.values.append(float(results.get(self.sweep.objective.metric, math.nan)))
        return None if self._report(trainer.step) else False


def run_trial(sweep: Sweep, trial, threads: int | None = None, worker: int = 0) -> float:
    """Optuna's objective: train the trial's settings on every seed, report evaluations, return the objective."""
    from softac.train.loop import NonFiniteLoss, train

    optuna = _optuna()
    root = trial.user_attrs.get("resumes", trial.number)
    settings = sweep.space.sample(trial)
    trial.set_user_attr("settings", json.loads(json.dumps(settings)))
    trial.set_user_attr("worker", worker)
    trial.set_user_attr("run_dir", str(trial_dir(sweep, root).relative_to(sweep.out_dir)))
    dirs = [trial_dir(sweep, root) / f"seed{s}" for s in sweep.seeds]
    try:
        for i, (seed, run_dir) in enumerate(zip(sweep.seeds, dirs)):
            cfg = trial_config(sweep, settings, seed, threads)
            report = ReportEvals(sweep, trial, i, run_dir)
            if report.pruned_at is None and not run_finished(run_dir, cfg):
                resume = (run_dir / "checkpoint.pt").exists()
                train(cfg, resume=resume, force=not resume and run_dir.exists(), run_dir=run_dir,
                      callbacks=[report])
            if report.pruned_at is not None:
                raise optuna.TrialPruned(f"at step {report.pruned_at:,}")
    except KeyboardInterrupt:
        # Ctrl-C / SIGTERM: the run wrote its checkpoint; the next `softac sweep` queues these settings again.
        trial.set_user_attr("interrupted", True)
        raise
    except (NonFiniteLoss, C.ConfigError, ValueError) as e:
        trial.set_user_attr("error", str(e).splitlines()[0][:300] if str(e) else type(e).__name__)
        raise
    finally:
        for k, v in run_stats(dirs).items():
            trial.set_user_attr(k, v)
    value, per_seed = objective_of(sweep, dirs)
    trial.set_user_attr("per_seed", {str(s): v for s, v in zip(sweep.seeds, per_seed)})
    return value


def trial_line(t) -> str:
    """One line per finished trial: its state, objective and settings."""
    settings = ", ".join(f"{k}={show(v)}" for k, v in (t.user_attrs.get("settings") or {}).items())
    took = f" in {t.user_attrs['wall_time_s']:.0f} s" if t.user_attrs.get("wall_time_s") else ""
    if t.state.name == "COMPLETE":
        what = f"objective {t.value:.4g}"
    elif t.state.name == "PRUNED":
        a = t.user_attrs
        what = f"pruned at step {a.get('pruned_at', 0):,} (running {a.get('last_value', math.nan):.4g})"
    else:
        what = ("interrupted, queued again" if t.user_attrs.get("interrupted")
                else f"failed: {t.user_attrs.get('error', '?')}")
    again = f" (goes on with trial {t.user_attrs['resumes']})" if "resumes" in t.user_attrs else ""
    return f"trial {t.number}{again}: {what}{took}; {settings}"


# --------------------------------------------------------------------------- running trials
def worker_sampler(sweep: Sweep, worker: int = 0):
    """The sampler of one process on the storage, its seed offset by the worker's index and the trials there. A
    process that joins a running sweep (the same command in a second terminal) finds trials running: its seed moves
    on by them too, or it would draw the very settings the first process drew at that count."""
    trials = open_study(sweep).get_trials(deepcopy=False)
    running = sum(t.state.name == "RUNNING" for t in trials)
    return make_sampler(sweep, 1000 * worker + 100_000 * running + len(trials))


def ask_turn(sweep: Sweep) -> TurnLock:
    """The lock that processes on one storage file take in turn to ask for a trial. SQLite has no row locks: two
    processes asking at the same instant could both take the one queued trial (both read it waiting, both mark it
    running), and the second would find its run directory in use and fail the trial the first is training. It
    covers Optuna's stale-trial check too (a dead worker's trial queued again once, not once per process). A
    database server's storage locks the row itself; its lock file lies in the sweep's directory."""
    file = storage_file(storage_url(sweep))
    return TurnLock(Path(file + ".ask.lock") if file else sweep.out_dir / "ask.lock")


def run_worker(sweep: Sweep, until: int, worker: int = 0, threads: int | None = None, log=print) -> int:
    """Run trials in this process until ``until`` trials count (finished or running) and none waits, at most
    ``sweep.n_trials``; returns how many ran. Failed trials (a diverging learner, a bad combination) are
    recorded and the sweep goes on."""
    from softac.train.loop import NonFiniteLoss

    study = open_study(sweep, worker_sampler(sweep, worker))
    turn = ask_turn(sweep)
    ran = 0
    while ran < sweep.n_trials and (counted(study) < until or waiting(study)):
        numbers = []

        def objective(trial):
            trial.set_user_attr("owner", process_owner())  # so that its death is seen (requeue_dead)
            turn.release()  # the trial is this process's now: the next process may ask for its own
            numbers.append(trial.number)
            return run_trial(sweep, trial, threads, worker)

        turn.acquire()
        try:
            again = requeue_dead(study)
            if again:
                log(f"{again} trial{'s' * (again > 1)} of a process that died queued again")
            if not (counted(study) < until or waiting(study)):
                break
            study.optimize(objective, n_trials=1, catch=(NonFiniteLoss, C.ConfigError, ValueError))
        finally:
            turn.release()
        ran += 1
        for n in numbers:
            log(trial_line(study.trials[n]))
        if sweep.sampler == "grid" and counted(study) >= sweep.max_total_trials:
            break
    return ran


def trial_threads(sweep: Sweep, jobs: int) -> int | None:
    """Torch threads per trial: the config's number, else with several processes the cores shared among them
    (they start together, so ``auto`` would find each other's cores idle), else None: the config's ``auto`` or 0."""
    from softac.threads import usable_cores

    threads = sweep.base_cfg.run.threads
    if threads != "auto" and threads > 0:
        return threads
    return max(1, usable_cores() // jobs) if jobs > 1 else None


def run_workers(sweep: Sweep, until: int, jobs: int, log=print, poll_s: float = 1.0) -> list[int]:
    """``jobs`` worker processes on the shared storage, each a ``softac sweep --worker``; this process prints a
    line per finished trial. Returns (index, exit code, log) of each worker that failed."""
    threads = trial_threads(sweep, jobs)
    env = {**os.environ, **({k: str(threads) for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")}
                            if threads else {})}
    logs = sweep.out_dir / "workers"
    logs.mkdir(parents=True, exist_ok=True)
    study = open_study(sweep, heartbeat=False)
    seen = {t.number for t in study.get_trials(deepcopy=False) if t.state.is_finished()}
    procs = []
    for k in range(jobs):
        cmd = [sys.executable, "-m", "softac.cli", "sweep", str(sweep.out_dir / "sweep.yaml"), "--jobs", str(jobs),
               "--worker", str(k), "--until", str(until)]
        out = open(logs / f"worker{k}.log", "a")
        # A session of its own: a Ctrl-C in the terminal reaches this process alone, which passes each worker one
        # SIGTERM (a second signal would stop a run at once, without the checkpoint of its current step).
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=env, start_new_session=True)
        procs.append((proc, out))
    try:
        while True:
            running = any(p.poll() is None for p, _ in procs)
            for t in study.get_trials(deepcopy=False):
                if t.state.is_finished() and t.number not in seen:
                    seen.add(t.number)
                    log(trial_line(t))
            if not running:
                break
            time.sleep(poll_s)
    except KeyboardInterrupt:
        for p, _ in procs:
            p.terminate()  # each worker's run writes its checkpoint; its trial is queued again on the next start
        for p, _ in procs:
            p.wait()
        raise
    finally:
        for _, out in procs:
            out.close()
    return [(k, p.returncode, logs / f"worker{k}.log") for k, (p, _) in enumerate(procs) if p.returncode != 0]


def _last_line(path: Path) -> str:
    lines = [x for x in path.read_text(errors="replace").splitlines() if x.strip()] if path.exists() else []
    return lines[-1].strip()[:200] if lines else "(no output)"


def write_sweep_file(sweep: Sweep, command: str) -> Path:
    """``SWEEP_DIR/sweep.yaml``: the sweep as run, self-contained (the full config, the resolved section), so
    that ``softac sweep SWEEP_DIR/sweep.yaml`` goes on with exactly this sweep."""
    from softac.store import atomic_write

    sweep.out_dir.mkdir(parents=True, exist_ok=True)
    data = {**C.to_dict(sweep.base_cfg), "sweep": sweep.section}
    head = (f"# {command}\n# the sweep as run: the config every trial starts from and the search; "
            f"`softac sweep {sweep.out_dir / 'sweep.yaml'}` goes on with it\n")
    path = sweep.out_dir / "sweep.yaml"
    atomic_write(path, head + yaml.safe_dump(data, sort_keys=False))
    return path


def sweep(name_or_path: str, overrides=(), jobs: int = 1, n_trials: int | None = None,
          max_total_trials: int | None = None, storage: str | None = None, out_dir: str | None = None,
          ray: str | None = None, cpus_per_trial: int = 1, log=print, command: str | None = None) -> dict:
    """Run (or go on with) a sweep and write its table, best config and plots; returns their paths.

    ``ray``: a Ray address, or ``"local"`` for a Ray started here, to run the trials as Ray Tune trials."""
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise C.ConfigError(f"--jobs: processes sharing the sweep's storage, an integer >= 1, got {jobs!r}")
    sw = load_sweep(name_or_path, overrides, n_trials, max_total_trials, storage, out_dir)
    if ray is not None:  # Ray installed and the address answering, before the sweep directory is made
        from softac.ray_cluster import check_answers, require_ray

        require_ray()
        if ray not in ("local", "auto"):
            check_answers(ray)
    study = open_study(sw)
    command = command or f"softac sweep {name_or_path}"
    write_sweep_file(sw, command)
    turn = ask_turn(sw)
    turn.acquire()
    try:  # trials that a kill left running, whose processes are gone, and those a signal stopped
        again = requeue_dead(study) + requeue_interrupted(study)
    finally:
        turn.release()
    start = counted(study)
    until = min(sw.max_total_trials, start + sw.n_trials)
    where = "Ray" + ("" if ray in (None, "local") else f" at {ray}") if ray is not None else f"{jobs} at a time"
    log(f"{sw.path}: {len(sw.space.dims)} keys x {len(sw.seeds)} seeds per trial, {sw.sampler} sampler, "
        f"{sw.pruner['name']} pruner; {start} of {sw.max_total_trials} trials in {storage_url(sw)}"
        + (f", {again} interrupted queued again" if again else "") + f"; running to {until}, {where}")
    failed = []
    try:
        if ray is not None:
            sweep_on_ray(sw, ray, until, jobs if jobs > 1 else None, cpus_per_trial, log)
        elif jobs == 1:
            run_worker(sw, until, log=log)
        else:
            failed = run_workers(sw, until, jobs, log)
    finally:
        out = write_report(sw, command)
    if failed:
        # A worker that died left its trial running; another worker or the next start queues it again.
        raise WorkersFailed("; ".join(f"worker {k} exited with {rc} ({path}: {_last_line(path)})"
                                      for k, rc, path in failed)
                            + f"; the table in {out['md']} has the trials that finished, and the same command goes on")
    return out


# --------------------------------------------------------------------------- results
STATUS = {"COMPLETE": "complete", "PRUNED": "pruned", "FAIL": "failed", "RUNNING": "running", "WAITING": "queued"}


def trial_row(sweep: Sweep, t) -> dict:
    """A trial as one row of sweep.csv: number, status, objective, every setting, its runs' figures."""
    a = t.user_attrs
    status = "interrupted" if a.get("interrupted") else STATUS.get(t.state.name, t.state.name.lower())
    row = {"trial": t.number, "status": status,
           "objective": t.value if t.state.name == "COMPLETE" else math.nan,
           "last_value": a.get("last_value", math.nan), "pruned_at": a.get("pruned_at", "")}
    settings = a.get("settings") or {}
    # Exact values in the CSV (a list as its YAML text); the Markdown rounds them.
    row.update({k: (settings[k] if isinstance(settings[k], (int, float, str)) else text(settings[k]))
                if k in settings else "" for k in sweep.space.keys})
    row.update({f"objective_seed{s}": (a.get("per_seed") or {}).get(str(s), math.nan) for s in sweep.seeds})
    row.update(env_steps=a.get("env_steps", 0), wall_time_s=a.get("wall_time_s", 0.0),
               steps_per_s=a.get("steps_per_s", 0.0), run_dir=a.get("run_dir", ""),
               goes_on_from=a.get("resumes", ""), error=a.get("error", ""))
    return row


def _order(sweep: Sweep, rows: list[dict]) -> list[dict]:
    """Complete trials best first, then pruned ones by their last figure, then the rest by number."""
    sign = -1 if sweep.objective.direction == "maximize" else 1
    rank = {"complete": 0, "pruned": 1}

    def key(r):
        v = r["objective"] if r["status"] == "complete" else r["last_value"]
        score = sign * v if isinstance(v, float) and math.isfinite(v) else math.inf
        return rank.get(r["status"], 2), score, r["trial"]
    return sorted(rows, key=key)


def _cell(value) -> str:
    if isinstance(value, bool):
        return text(value)
    if isinstance(value, float):
        return "—" if math.isnan(value) else f"{value:.4g}"
    return str(value) if value not in ("", None) else "—"


def _markdown(sweep: Sweep, rows: list[dict], best, command: str, plots: dict) -> str:
    counts = {s: sum(r["status"] == s for r in rows) for s in dict.fromkeys(r["status"] for r in rows)}
    lines = [f"# {sweep.description or sweep.path.stem}", "",
             f"`{command}`: study `{sweep.study_name}` in `{storage_url(sweep)}`; {sweep.sampler} sampler, "
             f"{sweep.pruner['name']} pruner; objective: {sweep.objective.text}. Each trial trains seeds "
             f"{sweep.seeds} for {sweep.base_cfg.run.total_steps:,} env steps of {sweep.base_cfg.env.id} "
             f"({sweep.base_cfg.algo.name}); table written {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.", "",
             f"{len(rows)} trials: " + ", ".join(f"{n} {s}" for s, n in counts.items()) + "."]
    if best is not None:
        settings = ", ".join(f"`{k}={show(v)}`" for k, v in best.user_attrs.get("settings", {}).items())
        lines += ["", f"Best: trial {best.number}, objective {best.value:.4g}: {settings}. Its config is `best.yaml` "
                      f"(`softac train {sweep.out_dir / 'best.yaml'}`)."]
    per_seed = [f"seed {s}" for s in sweep.seeds] if len(sweep.seeds) > 1 else []
    head = ["trial", "status", "objective", *sweep.space.keys, *per_seed, "env steps", "wall time", "steps/s", "note"]
    lines += ["", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        if r["status"] == "pruned" and r["pruned_at"] != "":
            note = f"pruned at step {r['pruned_at']:,} ({_cell(r['last_value'])})"
        else:
            note = r["error"] or ("interrupted: queued again" if r["status"] == "interrupted" else "")
        if r["goes_on_from"] != "":
            note = (note + "; " if note else "") + f"goes on in trial {r['goes_on_from']}'s runs"
        cells = [str(r["trial"]), r["status"], _cell(r["objective"]), *(_cell(r[k]) for k in sweep.space.keys)]
        cells += [_cell(r[f"objective_seed{s}"]) for s in sweep.seeds] if len(sweep.seeds) > 1 else []
        cells += [f"{r['env_steps']:,}", f"{r['wall_time_s']:.0f} s", f"{r['steps_per_s']:.0f}",
                  note.replace("|", "/") or "—"]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Run directories: `trials/<trial>/seed<S>/` (ordinary `softac train` runs: `softac eval`, "
                  "`softac plot` read them)."]
    for name, result in plots.items():
        lines += ["", f"![{name}]({result.name})" if isinstance(result, Path) else f"{name}: not drawn ({result})"]
    return "\n".join(lines) + "\n"


def best_config(sweep: Sweep, best) -> C.Config:
    """The best trial's config as a preset: the sweep's config with its settings, on the first seed."""
    text = (f"Best of sweep {sweep.path.stem}: trial {best.number}, objective {best.value:.4g} "
            f"({sweep.objective.metric}, last {sweep.objective.last_k} evals, {sweep.objective.over_seeds} over seeds "
            f"{sweep.seeds})")
    over = [*best.user_attrs.get("settings", {}).items(), ("run.seed", sweep.seeds[0]), ("description", text)]
    return C.from_dict(C.apply_overrides(sweep.base, over))


def write_plots(study, out_dir: Path) -> dict:
    """objective.png, importances.png, parallel.png, slice.png, intermediate.png with Optuna's matplotlib plots;
    a plot that cannot be drawn yet (too few complete trials) gives its reason instead of a path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from optuna.visualization import matplotlib as vis

    plots = {"objective per trial": ("objective.png", vis.plot_optimization_history),
             "parameter importances": ("importances.png", vis.plot_param_importances),
             "parallel coordinates": ("parallel.png", vis.plot_parallel_coordinate),
             "objective against each setting": ("slice.png", vis.plot_slice),
             "reported evaluations (what the pruner saw)": ("intermediate.png", vis.plot_intermediate_values)}
    out = {}
    complete = sum(t.state.name == "COMPLETE" for t in study.get_trials(deepcopy=False))
    for title, (name, draw) in plots.items():
        path = out_dir / name
        need = 2 if name in ("importances.png", "parallel.png") else 1
        if complete < need:
            path.unlink(missing_ok=True)
            out[title] = f"needs {need} complete trial{'s' if need > 1 else ''}"
            continue
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                axes = draw(study)
            fig = np.ravel(axes)[0].figure
            fig.savefig(path, dpi=100, bbox_inches="tight")
            plt.close(fig)
            out[title] = path
        except Exception as e:  # a plot Optuna cannot draw for this study (one distinct value, ...)
            plt.close("all")
            path.unlink(missing_ok=True)
            out[title] = (str(e).strip().splitlines() or [type(e).__name__])[0][:160]
    return out


def write_report(sweep: Sweep, command: str | None = None) -> dict:
    """sweep.md, sweep.csv, best.yaml (once a trial completed) and the plots in the sweep directory."""
    import csv

    from softac.store import atomic_write

    command = command or f"softac sweep {sweep.path}"
    study = open_study(sweep, heartbeat=False)
    trials = [t for t in study.get_trials(deepcopy=False) if t.state.name != "WAITING"]
    rows = _order(sweep, [trial_row(sweep, t) for t in trials])
    complete = [t for t in trials if t.state.name == "COMPLETE"]
    best = study.best_trial if complete else None
    out = {"md": sweep.out_dir / "sweep.md", "csv": sweep.out_dir / "sweep.csv", "sweep": sweep.out_dir / "sweep.yaml"}
    plots = write_plots(study, sweep.out_dir)
    out.update({p.stem: p for p in plots.values() if isinstance(p, Path)})
    if best is not None:
        out["best"] = sweep.out_dir / "best.yaml"
        head = f"# {command}: the best trial ({best.number}); `softac train {out['best']}` trains it as is\n"
        atomic_write(out["best"], head + yaml.safe_dump(C.to_dict(best_config(sweep, best)), sort_keys=False))
    atomic_write(out["md"], _markdown(sweep, rows, best, command, plots))
    import io

    text = io.StringIO()
    fields = list(dict.fromkeys(k for r in rows for k in r)) or ["trial", "status", "objective"]
    writer = csv.DictWriter(text, fields)
    writer.writeheader()
    writer.writerows(rows)
    atomic_write(out["csv"], text.getvalue())
    return out


# --------------------------------------------------------------------------- softac sweep --ray
# The sweep's trials as Ray Tune trials; reaching Ray is softac.ray_cluster's (softac compare's tasks use it too).
def _trial(config: dict, sweep) -> None:
    """A Ray Tune trial: :func:`run_trial`'s steps, reporting each evaluation to Tune."""
    import ray
    import torch
    from ray import tune

    from softac.train.loop import train

    threads = max(1, int(ray.get_runtime_context().get_assigned_resources().get("CPU", 1)))
    torch.set_num_threads(threads)
    settings, root = config["settings"], config["root"]
    dirs = [trial_dir(sweep, root) / f"seed{s}" for s in sweep.seeds]
    total = sweep.base_cfg.run.total_steps

    class Report(Callback):
        """Each evaluation to Tune, after a checkpoint of its step: ASHA may end this process at the report. Where
        the loop checkpoints at that step anyway, the report waits for its checkpoint instead of writing another."""

        def __init__(self, index: int):
            self.index, self.pending = index, None
            self.values = [r[sweep.objective.metric] for r in evals(dirs[index])]

        def on_eval(self, trainer, results):
            self.values.append(float(results.get(sweep.objective.metric, math.nan)))
            recent = self.values[-sweep.objective.last_k:]
            self.pending = {"running": float(sum(recent) / len(recent)), "env_steps": self.index * total + trainer.step}
            every, step = trainer.cfg.run.checkpoint_every, trainer.step
            if not (step // every > (step - trainer.collector.n) // every or step >= total):
                trainer.checkpoint()
                self.send()

        def on_checkpoint(self, trainer, path):
            if self.pending is not None:
                self.send()

        def send(self):
            metrics, self.pending = {**self.pending, **run_stats(dirs)}, None
            if self.index == len(dirs) - 1 and metrics["env_steps"] >= len(dirs) * total:
                value, per_seed = objective_of(sweep, dirs)
                metrics.update(objective=value, per_seed=json.dumps(dict(zip(map(str, sweep.seeds), per_seed))))
            tune.report(metrics)

    trained_last = False
    for i, (seed, run_dir) in enumerate(zip(sweep.seeds, dirs)):
        cfg = trial_config(sweep, settings, seed, threads)
        if run_finished(run_dir, cfg):
            continue  # a trial run again after an interrupt: its finished seeds stand
        resume = (run_dir / "checkpoint.pt").exists()
        train(cfg, resume=resume, force=not resume and run_dir.exists(), run_dir=run_dir, callbacks=[Report(i)])
        trained_last = i == len(dirs) - 1
    if not trained_last:  # every seed had finished before: the objective is reported here
        value, per_seed = objective_of(sweep, dirs)
        tune.report({"running": value, "env_steps": sweep.trial_steps, "objective": value,
                     "per_seed": json.dumps(dict(zip(map(str, sweep.seeds), per_seed))), **run_stats(dirs)})


def _no_space(trial) -> None:
    """OptunaSearch's define-by-run space; SweepSearch.suggest samples the sweep's space itself."""
    return None


def _searcher(sweep, study, log):
    """OptunaSearch over the sweep's space and study, telling Optuna the trials' states as softac names them."""
    from optuna.trial import TrialState
    from ray.tune.search.optuna import OptunaSearch

    class SweepSearch(OptunaSearch):
        def suggest(self, trial_id):
            if trial_id not in self._ot_trials:
                self._ot_trials[trial_id] = self._ot_study.ask()
            ot = self._ot_trials[trial_id]
            settings = sweep.space.sample(ot)
            root = ot.user_attrs.get("resumes", ot.number)
            ot.set_user_attr("settings", settings)
            ot.set_user_attr("run_dir", f"trials/{root:03d}")
            ot.set_user_attr("ray", True)
            return {"settings": settings, "root": root}

        def on_trial_result(self, trial_id, result):
            self._ot_trials[trial_id].report(result["running"], int(result["env_steps"]))

        def on_trial_complete(self, trial_id, result=None, error=False):
            if trial_id in self._completed_trials:
                return
            ot = self._ot_trials[trial_id]
            result = result or {}
            for key in ("env_steps", "wall_time_s", "steps_per_s"):
                if key in result:
                    ot.set_user_attr(key, result[key])
            if "per_seed" in result:
                ot.set_user_attr("per_seed", json.loads(result["per_seed"]))
            if error:
                ot.set_user_attr("error", "the Ray trial failed (its log is under SWEEP_DIR/ray)")
                state, value = TrialState.FAIL, None
            elif "objective" in result and math.isfinite(result["objective"]):
                state, value = TrialState.COMPLETE, result["objective"]
            else:  # ASHA stopped it at this report
                ot.set_user_attr("pruned_at", int(result.get("env_steps", 0)))
                ot.set_user_attr("last_value", result.get("running", math.nan))
                state, value = TrialState.PRUNED, None
            self._ot_study.tell(ot, value, state=state)
            self._completed_trials.add(trial_id)
            log(trial_line(self._ot_study._storage.get_trial(ot._trial_id)))

    mode = "max" if sweep.objective.direction == "maximize" else "min"
    return SweepSearch(space=_no_space, metric="running", mode=mode, sampler=make_sampler(sweep, len(study.trials)),
                       storage=study._storage, study_name=sweep.study_name), mode


def _interrupted_ray_trials(study) -> None:
    """Trials an earlier Ray driver left running (Ctrl-C, a lost driver) are failed as interrupted, to be queued
    again."""
    from optuna.trial import TrialState

    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        if t.user_attrs.get("ray"):
            study._storage.set_trial_user_attr(t._trial_id, "interrupted", True)
            study._storage.set_trial_state_values(t._trial_id, TrialState.FAIL)


def sweep_on_ray(sweep, address: str | None, until: int, concurrent: int | None, cpus_per_trial: int, log=print) -> None:
    """Run the sweep's trials up to ``until`` (counted as :func:`counted` does) as Ray Tune trials."""
    if isinstance(cpus_per_trial, bool) or not isinstance(cpus_per_trial, int) or cpus_per_trial < 1:
        raise C.ConfigError(f"--cpus-per-trial: an integer >= 1, got {cpus_per_trial!r}")
    from softac.ray_cluster import connect, require_ray

    ray = require_ray()
    from ray import tune
    from ray.tune.schedulers import ASHAScheduler, FIFOScheduler

    started = connect(address)
    try:
        study = open_study(sweep, heartbeat=False)
        _interrupted_ray_trials(study)
        requeue_interrupted(study)
        samples = max(0, until - counted(study)) + waiting(study)
        if samples == 0:
            return
        searcher, mode = _searcher(sweep, study, log)
        p = sweep.pruner
        scheduler = FIFOScheduler() if p["name"] == "none" else ASHAScheduler(
            time_attr="env_steps", metric="running", mode=mode, max_t=sweep.trial_steps,
            grace_period=p["min_resource"] if isinstance(p.get("min_resource"), int) and p["min_resource"] > 0
            else p.get("warmup_steps") or sweep.base_cfg.run.eval_every,
            reduction_factor=p.get("reduction_factor", 4))
        # Absolute paths: each trial runs in a directory of Ray's, maybe on another machine.
        remote = replace(sweep, out_dir=sweep.out_dir.resolve())
        trainable = tune.with_resources(tune.with_parameters(_trial, sweep=remote), {"cpu": cpus_per_trial})
        tuner = tune.Tuner(trainable, tune_config=tune.TuneConfig(
            search_alg=searcher, scheduler=scheduler, num_samples=samples, max_concurrent_trials=concurrent),
            run_config=tune.RunConfig(name=sweep.study_name, storage_path=str((sweep.out_dir / "ray").resolve()),
                                      verbose=0))
        tuner.fit()
    finally:
        if started:
            ray.shutdown()
