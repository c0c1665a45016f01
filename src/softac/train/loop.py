"""The training loop: ``train(cfg) -> Results``, for every learner.

Off-policy learners (``algo.off_policy``: SAC, TD3/DDPG) get the replay buffer: uniform random
actions until ``learning_starts``, then K updates every K env steps on sampled batches. On-policy
learners (PPO, SARSA) keep their own memory: the loop hands each step to ``algo.observe(transition)``,
which returns metrics when it has updated (PPO after a full rollout, SARSA every step), else None.
Off-policy learners may also have ``observe`` (TD3 resets its exploration noise at episode ends).
"""

from __future__ import annotations

import contextlib
import math
import shutil
import signal
import threading
import time
from dataclasses import dataclass, field, replace
from datetime import datetime
from pathlib import Path

import numpy as np
import torch

from softac.algos import ALGOS, make_algo
from softac.algos.contract import Learner
from softac.algos.common import obs_to_tensor
from softac.algos.memory import check_learner_fits
from softac.buffers import make_replay
from softac.callbacks import as_callback
from softac.config import (SELECTION_SEED, Config, ConfigError, apply_overrides, flatten, from_dict, save_yaml,
                           to_dict)
from softac.device import check_device
from softac.envs import make_vector_env, seed_everything
from softac.envs.make import EnvFactory, env_factory, env_spec
from softac.log import Progress, RunLogger, term_columns
from softac.store import (LOCK, MARKER, TMP, RunLock, WriteError, atomic_write, check_not_in_use, mark_run_dir,
                          name_problem, run_marker)
from softac.schedules import progress as schedule_progress
from softac.train.checkpoint import (BEST, BEST_EVAL, CHECKPOINT, POLICY_KEYS, RESUME_KEYS, CheckpointError,
                                     load_checkpoint, save_checkpoint)
from softac.threads import resolve_threads, update_macs
from softac.train.collector import Collector, Episode
from softac.train.evaluate import evaluate, format_eval, selection_seeds
from softac.video import TrainingVideos

# Keys a resumed run may change: how long it runs, how it reports and checkpoints, and whether its update is
# compiled or on more threads (the same step, up to the order of float sums), not what it learns.
RESUMABLE_CHANGES = {"run.total_steps", "run.progress", "run.eval_episodes", "run.checkpoint_every",
                     "run.log_every", "run.flush_denormal", "description", "buffer.save_with_checkpoint",
                     "algo.compile", "run.threads", "env.imports", "run.resumed_from_snapshot"}
EVAL_SEED_OFFSET = SELECTION_SEED  # evaluation episodes never share seeds with training episodes, nor the test's


# The files a run writes (SIGNATURE: those of a run from its first step on). A file a run writes that is not named
# here (or in OWN_FILES) makes --force refuse the run directory as holding what softac did not write.
SIGNATURE = ("config.yaml", CHECKPOINT, "train.csv")
RUN_FILES = SIGNATURE + ("env_spec.yaml", "eval.csv", "episodes.csv", "final_eval.txt", BEST, BEST_EVAL,
                         "commands.txt")
RUN_FOLDERS = ("tb", "videos")  # TensorBoard's event files; run.video_every's clips
# All that --force may remove: what a run writes (its identity, files and folders, and their temporary siblings),
# and what `softac video`, `export`, `inspect` and `plot --terms` write beside a run by default.
BESIDE_RUN = ("video.mp4", "video-best.mp4", "actor.onnx", "actor-best.onnx", "terms.png")
OWN_FILES = (MARKER, *RUN_FILES, *BESIDE_RUN)
OWN_FOLDERS = (*RUN_FOLDERS, "inspect")


class NonFiniteLoss(RuntimeError):
    pass


class NonFiniteState(NonFiniteLoss):
    """The learner's weights or optimiser state hold NaN or inf at a checkpoint: the run stops, nothing is saved."""


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM stopped the training loop, which wrote a checkpoint at ``step`` first."""

    resume = "softac train --resume"  # the command that goes on from the checkpoint

    def __init__(self, signum: int, step: int, run_dir: Path):
        self.signum, self.step, self.run_dir = signum, step, run_dir
        super().__init__(f"interrupted by {signal.Signals(signum).name} at step {step}: checkpoint written to "
                         f"{run_dir / CHECKPOINT}; `{self.resume} {run_dir}` goes on from there")


@dataclass
class Results:
    run_dir: Path
    steps: int
    wall_time: float
    final_eval: dict
    evals: list[tuple[int, float]] = field(default_factory=list)
    stopped_by_callback: bool = False
    """A callback stopped the run before ``run.total_steps``."""

    @property
    def steps_per_second(self) -> float:
        return self.steps / max(self.wall_time, 1e-9)


def _loss_total(metrics: dict):
    """The sum of the ``loss_*`` metrics: non-finite once any of them is (a tensor; no host sync)."""
    return sum(v for k, v in metrics.items() if k.startswith("loss_"))


def planned_updates(cfg: Config) -> int:
    """The gradient steps a run of ``cfg.run.total_steps`` env steps makes (PPO: its minibatch steps), as its
    learner counts them (``Learner.planned_updates``)."""
    return ALGOS[cfg.algo.name].planned_updates(cfg)


def read_keys(algo: Learner) -> tuple[str, ...] | None:
    """The observation leaves the learner's nets read, which are all its replay stores (None: every leaf)."""
    return algo.read_keys()


def config_diff(a: dict, b: dict) -> list[str]:
    fa, fb = flatten(a), flatten(b)
    return [f"{k}: {fa.get(k)!r} -> {fb.get(k)!r}" for k in sorted(set(fa) | set(fb))
            if fa.get(k) != fb.get(k) and k not in RESUMABLE_CHANGES]


def run_dir_for(cfg: Config) -> Path:
    # One folder per run: an env id's namespace slash (softac/Racing-v0) would nest it in a folder of its own, and
    # the module of a `module:Env-vN` id is no part of the env's name (a ':' is no part of a portable file name).
    env_name = cfg.env.id.rsplit(":", 1)[-1].replace("/", "-")
    name = cfg.run.name or (f"{env_name}__{cfg.algo.name}__{cfg.run.seed}__"
                            f"{datetime.now().strftime('%Y%m%d-%H%M%S')}")
    return Path(cfg.run.out_dir) / name


def _entries(run_dir: Path) -> list[Path]:
    """What a run directory holds besides its lock file."""
    return [p for p in run_dir.iterdir() if p.name != LOCK] if run_dir.is_dir() else []


def is_run_dir(run_dir: Path) -> bool:
    """Whether ``run_dir`` holds a softac run (or the start of one a kill cut short)."""
    return any((run_dir / name).exists() or (run_dir / (name + TMP)).exists() for name in SIGNATURE)


def foreign_entries(run_dir: Path) -> list[str]:
    """What ``run_dir`` holds that softac did not write there (a file where softac writes a folder, or the other
    way round, counts too): anything --force must not remove."""
    files = set(OWN_FILES) | {n + TMP for n in OWN_FILES}
    return sorted(p.name + ("/" if p.is_dir() else "") for p in _entries(run_dir)
                  if not ((p.name in files and p.is_file()) or (p.name in OWN_FOLDERS and p.is_dir()
                                                                  and not p.is_symlink())))


def has_identity(run_dir: Path) -> bool:
    """Whether softac wrote ``run_dir``: it holds ``.softac-run`` (:func:`softac.store.mark_run_dir`), or, for a
    run from before that file was written, a checkpoint.pt that reads as a softac checkpoint."""
    if run_marker(run_dir) is not None:
        return True
    try:
        load_checkpoint(run_dir / CHECKPOINT, need=("config",))
    except CheckpointError:
        return False
    return (run_dir / CHECKPOINT).is_file()


def _check_kinds(run_dir: Path) -> None:
    """A run file that is a folder, or a run folder that is a file, is refused before the run opens it."""
    for name in RUN_FILES:
        if (run_dir / name).is_dir():
            raise ConfigError(f"{run_dir / name} is a directory where the run keeps its {name} file; move it away "
                              f"or give another --run-dir")
    for name in RUN_FOLDERS:
        p = run_dir / name
        if p.exists() and not p.is_dir():
            raise ConfigError(f"{p} is a file where the run keeps its {name}/ folder; move it away or give "
                              f"another --run-dir")


def _check_run_dir(run_dir: Path, resume: bool, force: bool) -> None:
    """Refuse ``run_dir`` for this run in one line, before anything in it is made, removed or written."""
    if run_dir.exists() and not run_dir.is_dir():
        raise ConfigError(f"run directory {run_dir} is a file, not a directory; give another --run-dir")
    if resume:
        if not (run_dir / CHECKPOINT).is_file():
            raise CheckpointError(f"cannot resume {run_dir}: it holds no {CHECKPOINT}")
        _check_kinds(run_dir)
    elif _entries(run_dir):
        if not force:
            raise ConfigError(f"run directory {run_dir} already exists; pass --resume to continue it "
                              f"or --force to overwrite it")
        if not has_identity(run_dir):
            raise ConfigError(f"--force: {run_dir} is not a softac run (it holds no {MARKER} naming a run and no "
                              f"softac {CHECKPOINT}), so nothing in it was deleted; give a run directory, or a new "
                              f"or empty one")
        other = foreign_entries(run_dir)
        if other:
            shown = ", ".join(other[:5]) + (f" and {len(other) - 5} more" if len(other) > 5 else "")
            raise ConfigError(f"--force: {run_dir} holds {shown}, which softac did not write there, so nothing in it "
                              f"was deleted (--force removes only a run's own files); move them out or give another "
                              f"--run-dir")


def prepare_run_dir(run_dir: Path, resume: bool, force: bool) -> RunLock:
    """Check that ``run_dir`` can take this run, make it and lock it; returns the lock (held until released).

    Nothing is removed here: with ``force`` the old run is cleared only once the new run's config, env and
    learner have been built (:class:`TrainingSession`)."""
    run_dir = Path(run_dir)
    if resume and force:
        raise ConfigError(f"--resume goes on with the run in {run_dir} and --force replaces it; give one of them")
    too_long = name_problem(run_dir)
    if too_long:
        raise ConfigError(f"run directory {run_dir}: {too_long}; give a shorter --run-dir or run.name")
    try:
        _check_run_dir(run_dir, resume, force)
    except (ConfigError, CheckpointError):
        check_not_in_use(run_dir)  # a run directory that another process trains in says so first
        raise
    except PermissionError as e:  # a folder on its path this user may not look into (chmod 000)
        raise ConfigError(f"cannot make run directory {run_dir}: {e.strerror}") from None
    try:
        lock = RunLock(run_dir)
    except OSError as e:
        raise ConfigError(f"cannot make run directory {run_dir}: {e.strerror or e}") from None
    try:
        _check_run_dir(run_dir, resume, force)  # again under the lock: another process may have written since
    except BaseException:
        _give_up(lock, remove=lock.created and not _entries(run_dir))
        raise
    return lock


def _give_up(lock: RunLock, remove: bool) -> None:
    """Release a run directory this process will not train in; ``remove``: take it away too (a refused new run)."""
    try:
        if remove:
            shutil.rmtree(lock.run_dir, ignore_errors=True)
            for parent in lock.made_parents:  # e.g. runs/ made for this run alone: nothing is left behind
                try:
                    parent.rmdir()
                except OSError:
                    break
    finally:
        lock.release()


def _clear_run_dir(run_dir: Path) -> None:
    """Remove the old run's files (--force): only those softac writes (checked before, under the lock, by
    :func:`_check_run_dir`), keeping the lock file, which other processes may hold open, and the identity file,
    which the new run rewrites with its own id (a clear cut short leaves a directory --force still knows)."""
    for name in OWN_FOLDERS:
        if (run_dir / name).is_dir() and not (run_dir / name).is_symlink():
            shutil.rmtree(run_dir / name)
    for name in (*OWN_FILES, *(n + TMP for n in OWN_FILES)):
        if name != MARKER and (run_dir / name).is_file():
            (run_dir / name).unlink()


def _remove_stale_tmp(run_dir: Path) -> None:
    """Temporary files a killed write left (under the lock no other writer has them open)."""
    for name in RUN_FILES:
        (run_dir / (name + TMP)).unlink(missing_ok=True)


def repair_logs(run_dir: Path, state: dict, run_id: str | None) -> list[str]:
    """Cut ``run_dir``'s logs back to the checkpoint ``state``'s step (:meth:`RunLogger.repair`); the rows the
    checkpoint says each held are checked where it was taken in this same run directory (the same run id)."""
    saved = state.get("log") or {}
    same = run_id is not None and saved.get("run") == run_id and saved.get("rows") is not None
    if not same:
        return RunLogger.repair(run_dir, state["step"])
    # The evaluations of this directory's eval.csv are the checkpoint's last ones (an agent loaded from another
    # run carries that run's evaluations before them).
    held = int(saved["rows"].get("eval", 0))
    steps = [e[0] for e in state["evals"]][-held:] if held else []
    return RunLogger.repair(run_dir, state["step"], saved["rows"], steps)


def _floats(state, prefix: str = ""):
    """(dotted name, value) of every floating-point tensor and float in a nested state dict."""
    if isinstance(state, torch.Tensor):
        if state.is_floating_point() or state.is_complex():
            yield prefix, state
    elif isinstance(state, float):
        yield prefix, state
    elif isinstance(state, dict):
        for k, v in state.items():
            yield from _floats(v, f"{prefix}.{k}" if prefix else str(k))
    elif isinstance(state, (list, tuple)):
        for i, v in enumerate(state):
            yield from _floats(v, f"{prefix}.{i}" if prefix else str(i))


def first_non_finite(state) -> str | None:
    """The name of the first NaN- or inf-holding value in ``state`` (a learner's state dict), None if none does.

    Cheap where all is well: one sum per tensor and a single host sync (a sum is NaN or inf wherever an element
    is; ~0.3 ms for a bipedal-walker-sac SAC with its Adam moments, ``bench/finite_check.py``). Only where a sum is not
    finite, which a sum of huge but finite values can also be, is each tensor checked element by element."""
    entries = list(_floats(state))
    tensors = [v for _, v in entries if isinstance(v, torch.Tensor) and v.numel()]
    floats_ok = all(math.isfinite(v) for _, v in entries if isinstance(v, float))
    if floats_ok and (not tensors or bool(torch.stack([t.sum() for t in tensors]).isfinite().all())):
        return None
    for name, v in entries:
        if not (math.isfinite(v) if isinstance(v, float) else bool(torch.isfinite(v).all())):
            return name
    return None


class Trainer:
    """Holds one run's envs, buffer, learner and logs; ``run()`` trains to ``cfg.run.total_steps``.

    ``factory`` makes the user's own base env (``train(cfg, env=...)``) instead of ``gymnasium.make(env.id)``.
    """

    def __init__(self, cfg: Config, run_dir: Path, factory: EnvFactory | None = None):
        self.cfg, self.run_dir, self.factory = cfg, run_dir, factory
        torch.set_flush_denormal(cfg.run.flush_denormal)
        self.device = torch.device(cfg.run.device)
        self.rng = seed_everything(cfg.run.seed)
        # The env is probed once; everything below reads the spec, never an env of its own.
        self.spec = env_spec(cfg.env, factory)
        self.envs = make_vector_env(cfg.env, factory=factory, checked=True)
        try:
            self._build_learner(cfg)
        except BaseException:
            self.envs.close()  # a refused learner or replay (its size, its keys) leaves no env processes behind
            raise
        summary = self.algo.summary()
        if summary is not None:
            print(summary)  # e.g. SARSA states the size of its table before it runs
        self.collector = Collector(self.envs, self.buffer)
        # Report 002 VII: a clip every video_every training episodes, compiled at the end.
        self.videos = TrainingVideos(cfg.env, cfg.run.video_every, run_dir, factory=factory) \
            if cfg.run.video_every else None
        self.step, self.updates, self.elapsed = 0, 0, 0.0
        self.updates_from = 0  # no updates before this env step (besides learning_starts)
        self.evals: list[tuple[int, float]] = []
        self.best: dict | None = None  # the figures of the evaluation that wrote RUN/best.pt (None: none yet)
        self.loss_sum = torch.zeros((), device=self.device)  # non-finite once any loss was; checked without syncs
        self.last_checkpoint: int | None = None  # the step of the last checkpoint written or resumed from
        # What the next train.csv row averages and reports: the episodes since the last row and the latest
        # learner metrics. The checkpoint keeps them, so a run resumed between two rows logs the same row.
        self._recent: list[Episode] = []
        self._row_metrics: dict = {}
        self.run_id: str | None = None  # the run directory's id (.softac-run), set as the run opens
        self._logger: RunLogger | None = None  # the logs being written, whose row counts a checkpoint keeps

    def _build_learner(self, cfg: Config) -> None:
        self.action_dim = self.spec.action_dim
        check_learner_fits(cfg.algo, self.spec.observation_space, self.action_dim, self.device)
        self.algo: Learner = make_algo(cfg.algo, self.spec.observation_space, self.action_dim, self.device)
        self.off_policy = self.algo.off_policy
        self._set_threads(cfg)  # before the update is compiled: Inductor's kernels take the thread count then
        self.algo.compile_update(planned_updates(cfg))  # algo.compile: auto compiles where the run pays it back
        b = cfg.buffer
        self.buffer = make_replay(self.spec, b.capacity, cfg.algo.gamma, cfg.algo.batch_size, self.device,
                                  cfg.run.seed, self.envs.num_envs, b.her_strategy, b.her_k,
                                  read_keys(self.algo), self.algo.replay_sequences
                                  ) if self.off_policy else None

    def _set_threads(self, cfg: Config) -> None:
        """``run.threads`` for torch; ``auto`` resolved now (softac.threads), printed, and recorded as the number
        in ``self.cfg``, the config that the run's config.yaml and checkpoints hold."""
        auto = cfg.run.threads == "auto"
        macs = update_macs(self.algo, cfg.algo, self.spec.observation_space) if auto else 0.0
        # Env worker processes that step while the update runs take cores of their own.
        workers = cfg.env.n_envs if cfg.env.n_envs > 1 and cfg.env.step_beside_update else 0
        choice = resolve_threads(cfg.run.threads, macs, workers)
        if choice is None:
            return
        torch.set_num_threads(choice.threads)
        if auto:
            print(f"torch threads: {choice.threads} ({choice.reason})", flush=True)
            self.cfg = replace(cfg, run=replace(cfg.run, threads=choice.threads))

    # -- state
    def state_dict(self) -> dict:
        return {"config": to_dict(self.cfg), "env_spec": self.spec.to_state(), "step": self.step, "updates": self.updates, "elapsed": self.elapsed,
                "evals": [list(e) for e in self.evals], "algo": self.algo.state_dict(),
                "collector": self.collector.state_dict(),
                "buffer": self.buffer.state_dict() if self.cfg.buffer.save_with_checkpoint and self.buffer else None,
                "videos": self.videos.state_dict() if self.videos else None,
                "rng": {"torch": torch.get_rng_state(), "numpy": self.rng.bit_generator.state},
                "log": {"run": self.run_id, "rows": self._logger.rows() if self._logger is not None else None,
                        "episodes": [[e.ret, e.length, e.reward_terms] for e in self._recent],
                        "metrics": {k: float(v) for k, v in self._row_metrics.items()}}}

    def load_state_dict(self, state: dict) -> None:
        self.step, self.updates, self.elapsed = state["step"], state["updates"], state["elapsed"]
        self.evals = [tuple(e) for e in state["evals"]]
        self.algo.load_state_dict(state["algo"])
        if state["buffer"] is not None:
            self.buffer.load_state_dict(state["buffer"])
        elif self.off_policy and self.step >= self.cfg.algo.learning_starts:
            # No replay in the checkpoint (buffer.save_with_checkpoint: false): updating at once would sample
            # the same few new transitions over and over, so the policy first refills learning_starts of them.
            self.updates_from = self.step + self.cfg.algo.learning_starts
            print(f"resumed without the replay buffer ({'a portable snapshot' if 'snapshot' in state else 'buffer.save_with_checkpoint is false'}): "
                  f"refilling it with {self.cfg.algo.learning_starts} steps of the current policy before the updates "
                  f"go on", flush=True)
        self.collector.load_state_dict(state["collector"])
        torch.set_rng_state(state["rng"]["torch"])
        self.rng.bit_generator.state = state["rng"]["numpy"]
        if self.videos and state.get("videos"):
            self.videos.load_state_dict(state["videos"])
        pending = state.get("log") or {}  # absent from checkpoints written before it was kept
        self._recent = [Episode(e[0], e[1], None, dict(e[2]) if len(e) > 2 else {})
                        for e in pending.get("episodes", [])]
        self._row_metrics = dict(pending.get("metrics", {}))

    def checkpoint(self) -> Path:
        """Write ``RUN/checkpoint.pt`` at the current step, if the learner's state is finite (else the last good
        checkpoint stays and :class:`NonFiniteState` stops the run)."""
        self._check_finite()  # the losses: the early warning, at every log row
        state = self.state_dict()
        # The weights and optimiser state themselves: an update can write NaN after the last finite loss.
        bad = first_non_finite(state["algo"])
        if bad is not None:
            kept = (f"the last good checkpoint (step {self.last_checkpoint}) in {self.run_dir} is kept"
                    if self.last_checkpoint is not None else f"no checkpoint was written to {self.run_dir}")
            raise NonFiniteState(f"the learner's state holds NaN or inf at step {self.step} (first in "
                                 f"{bad}); stopped, {kept} (try a lower learning rate or reward scale)")
        path = self.run_dir / CHECKPOINT
        save_checkpoint(state, path)
        self.last_checkpoint = self.step
        return path

    def _stopped(self, e: WriteError) -> WriteError:
        """A failed write (checkpoint, log) as the line that ends the run: which file, why, what is kept."""
        if self.last_checkpoint is None:
            return WriteError(f"{e}; the run stopped at step {self.step} before its first checkpoint")
        return WriteError(f"{e}; the run stopped at step {self.step} and the checkpoint of step {self.last_checkpoint} "
                          f"is kept (once that is fixed, `softac train --resume {self.run_dir}` goes on from it)")

    def _check_finite(self) -> None:
        if not bool(torch.isfinite(self.loss_sum)):
            raise NonFiniteLoss(f"a loss became NaN or inf before step {self.step}; stopped, the last good "
                                f"checkpoint in {self.run_dir} is kept (try a lower learning rate or reward scale)")

    def keep_best(self, res: dict) -> bool:
        """Where evaluation ``res`` beats the best so far, write ``RUN/best.pt`` (atomically: the policy's weights
        with the step and the evaluation's figures, no critic, replay or optimiser) and ``RUN/best_eval.yaml``;
        returns whether it did. A tie keeps the earlier policy."""
        if self.best is not None and not res["return_mean"] > self.best["return_mean"]:
            return False
        seeds = selection_seeds(self.cfg.run.seed, res["episodes"])
        figures = {"step": self.step, **{k: v for k, v in res.items() if type(v) in (int, float)},
                   "seeds": [seeds.start, seeds.stop - 1]}
        save_checkpoint({"config": to_dict(self.cfg), "env_spec": self.spec.to_state(), "step": self.step,
                         "algo": {"actor": self.algo.actor.state_dict()}, "policy_only": True, "eval": figures},
                        self.run_dir / BEST)
        write_best_eval(figures, self.run_dir)
        self.best = figures
        return True

    # -- the loop
    def evaluate(self, episodes: int | None = None) -> dict:
        episodes = episodes or self.cfg.run.eval_episodes
        return evaluate(self.algo.actor, self.cfg.env, episodes, selection_seeds(self.cfg.run.seed, episodes).start,
                        self.device, factory=self.factory, metrics=self.spec.metrics)

    def _update_due(self, step: int, learning_starts: int) -> bool:
        """Off-policy learners update every ``update_every`` vector steps once ``learning_starts`` are in."""
        return (self.off_policy and step >= learning_starts
                and (step // self.collector.n) % self.cfg.algo.update_every == 0)

    def _run_updates(self, count: int) -> None:
        for _ in range(count):
            self._metrics = self.algo.update(self.buffer.sample())
            self.loss_sum += _loss_total(self._metrics)
        self.updates += count

    def run(self, log: RunLogger, callbacks=None, total_steps: int | None = None) -> Results:
        """Train to ``total_steps`` env steps (default ``run.total_steps``), or until a callback says stop."""
        cfg, algo = self.cfg, self.algo
        total_steps = cfg.run.total_steps if total_steps is None else total_steps
        self._logger = log
        cb = as_callback(callbacks)
        go_on = True
        n = self.collector.n
        if self.collector.obs is None:
            self.collector.reset(cfg.run.seed)
        progress = Progress(total_steps, self.step, cfg.run.progress, f"{cfg.env.id} {cfg.algo.name}",
                            warmup=max(cfg.algo.learning_starts, self.updates_from) if self.off_policy else 0)
        # A resumed run's elapsed time carries the earlier processes' time; its rate counts this process alone.
        t_start, step_start, elapsed_start = time.perf_counter() - self.elapsed, self.step, self.elapsed
        last_eval = self.evals[-1][1] if self.evals else None
        recent = self._recent
        metrics = self._row_metrics
        learning_starts = cfg.algo.learning_starts if self.off_policy else 0
        updates_from = max(learning_starts, self.updates_from)
        updates_per_call = cfg.algo.gradient_steps * cfg.algo.update_every * n if self.off_policy else 0
        observe = algo.observe
        beside = self.off_policy and cfg.env.step_beside_update
        # Learning rates and exploration that move over the run: set from the step alone, once per env step.
        schedules = algo.schedules if algo.schedules is not None and algo.schedules.active else None
        reset_every = algo.reset_every
        self._metrics = {}
        stop = _StopSignals()
        cb.on_training_start(self)
        try:
            stop.install()
            while self.step < total_steps and go_on:
                if schedules is not None:
                    schedules.at(schedule_progress(self.step, cfg.run.total_steps))
                # algo.reset_every: the step before this one crossed a multiple of it. Resetting here, after its
                # evaluation and checkpoint, evaluates and saves the trained nets, and a run resumed from that
                # checkpoint resets at the same point; the final evaluation never sees freshly reset nets.
                if reset_every and self.step and self.step // reset_every > (self.step - n) // reset_every:
                    algo.reset_networks()
                if self.step < learning_starts:
                    action = self.rng.uniform(-1.0, 1.0, (n, self.action_dim)).astype(np.float32)
                else:
                    action = algo.act(obs_to_tensor(self.collector.obs, self.device)).cpu().numpy()
                # With env.step_beside_update the update runs while the env processes step; else after the step.
                self.collector.step_async(action)
                if beside and self._update_due(self.step + n, updates_from) and len(self.buffer):
                    self._run_updates(updates_per_call)
                finished = self.collector.step_wait()
                prev, self.step = self.step, self.step + n
                for ep in finished:
                    recent.append(ep)
                    if self.videos:
                        self.videos.episode_done(algo.actor)
                    log.log("episodes", self.step, {"return": ep.ret, "length": ep.length,
                                                    **({"success": float(ep.success)} if ep.success is not None else {}),
                                                    **term_columns([ep])})
                    go_on = cb.on_episode_end(self, ep) is not False and go_on
                observed = observe(self.collector.transition)
                if observed is not None:
                    metrics = dict(observed)
                    self.updates += int(metrics.pop("updates", 1))
                    self.loss_sum += _loss_total(metrics)
                if not beside and self._update_due(self.step, updates_from):
                    self._run_updates(updates_per_call)
                metrics = self._row_metrics = self._metrics or metrics
                go_on = cb.on_step(self) is not False and go_on
                # A stop asked for by a callback ends the run as its last step would: logged and checkpointed.
                crossed = lambda every: self.step // every > prev // every or self.step >= total_steps or not go_on
                if crossed(cfg.run.log_every):
                    self._check_finite()
                    self.elapsed = time.perf_counter() - t_start
                    row = {k: float(v) for k, v in metrics.items()}
                    if schedules is not None:
                        row.update(schedules.values)
                    if recent:
                        row["episode_return"] = float(np.mean([e.ret for e in recent]))
                        row["episode_length"] = float(np.mean([e.length for e in recent]))
                        row.update(term_columns(recent, "episode_"))
                    row.update(time=self.elapsed, steps_per_s=(self.step - step_start)
                               / max(self.elapsed - elapsed_start, 1e-9))
                    if cfg.run.resumed_from_snapshot:  # rows from here on are not the uninterrupted run's
                        row["resumed_from_snapshot"] = float(cfg.run.resumed_from_snapshot[-1])
                    log.log("train", self.step, row)
                    recent.clear()
                if self.step // cfg.run.eval_every > prev // cfg.run.eval_every or self.step >= total_steps:
                    res = self.evaluate()
                    self.elapsed = time.perf_counter() - t_start
                    last_eval = res["return_mean"]
                    self.evals.append((self.step, last_eval))
                    # Every scalar figure the evaluation gives (success and crash rates where the task has them).
                    log.log("eval", self.step, {**{k: v for k, v in res.items() if isinstance(v, float)},
                                                "time": self.elapsed})
                    self.keep_best(res)
                    go_on = cb.on_eval(self, res) is not False and go_on
                if crossed(cfg.run.checkpoint_every) or not go_on or stop.signum is not None:
                    self.elapsed = time.perf_counter() - t_start
                    with stop.deferred():
                        log.sync()  # every row up to the checkpoint's step is on disk before the checkpoint is
                        path = self.checkpoint()
                    if stop.signum is not None:
                        # SIGINT / SIGTERM: stopped at a whole step, with its checkpoint, as a resumable run.
                        raise Interrupted(stop.signum, self.step, self.run_dir)
                    go_on = cb.on_checkpoint(self, path) is not False and go_on
                progress.update(self.step, last_eval)
            if stop.signum is not None:  # came after the last step's checkpoint: stop before the final evaluation
                raise Interrupted(stop.signum, self.step, self.run_dir)
        except WriteError as e:
            raise self._stopped(e) from None
        finally:
            stop.uninstall()
            progress.close()
        cb.on_training_end(self)
        final = self.evaluate()
        if self.videos:
            self.videos.finish()
        return Results(self.run_dir, self.step, self.elapsed, final, list(self.evals),
                       stopped_by_callback=self.step < total_steps)

    def close(self) -> None:
        self.envs.close()


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


class _StopSignals:
    """While the loop trains, SIGINT and SIGTERM ask it to stop at the end of the current step, where it writes a
    checkpoint: a signal that raised mid-step would leave half an update or an unstored transition, and the run
    would not resume as it would have gone on. A second signal stops at once (the last checkpoint is kept),
    except during a checkpoint write, which it lets finish.

    Installed from the main thread only (Python runs signal handlers there), and only over the default handlers
    (or the CLI's SIGTERM-as-SIGINT one): a program that ignores or handles these signals itself keeps its way."""

    def __init__(self):
        self.signum: int | None = None
        self._writing = False
        self._old: dict = {}

    def install(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            return
        for sig, default in ((signal.SIGINT, signal.default_int_handler), (signal.SIGTERM, signal.SIG_DFL)):
            if signal.getsignal(sig) in (default, _raise_interrupt):
                self._old[sig] = signal.signal(sig, self._handle)

    def uninstall(self) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old = {}

    def _handle(self, signum, frame) -> None:
        if self.signum is None:
            self.signum = signum
        elif not self._writing:
            raise KeyboardInterrupt

    @contextlib.contextmanager
    def deferred(self):
        """A block (a checkpoint write) that a second signal does not cut short."""
        self._writing = True
        try:
            yield
        finally:
            self._writing = False


def sigterm_as_sigint():
    """Make SIGTERM raise KeyboardInterrupt, as Ctrl-C does, for the CLI's whole command (main thread only):
    the message and exit of an interrupt instead of a silent death. Returns the handler to restore, or None."""
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGTERM) != signal.SIG_DFL:
        return None
    return signal.signal(signal.SIGTERM, _raise_interrupt)


class TrainingSession:
    """One run opened for training: its directory, trainer and logs, kept open across :meth:`learn` calls.

    :func:`train` opens one, learns to ``run.total_steps`` and closes it; the agent object
    (:mod:`softac.agent`) keeps it open so that ``learn(n)`` twice is the same run as ``learn(2n)`` once,
    up to the extra evaluation at the end of each call. ``env``: the user's env, a function that makes one
    (called once per env the run needs: the training envs, each evaluation, videos) or a ``gymnasium.Env``
    instance used as the template of those (see :func:`softac.envs.make.env_factory`).
    """

    def __init__(self, cfg: Config, env=None, resume: bool = False, force: bool = False,
                 run_dir: str | Path | None = None, snapshot: dict | None = None):
        """``snapshot``: a portable snapshot's state (``softac.train.snapshot.load_snapshot``) that this new run
        directory continues."""
        check_device(cfg.run.device)  # before any run directory is made
        if snapshot is not None and resume:
            raise ConfigError("a snapshot goes on in a new run directory: give it without resume")
        if snapshot is None and not resume and cfg.run.resumed_from_snapshot:
            # A new run from a resumed run's config.yaml starts afresh: none of it came from a snapshot.
            cfg = replace(cfg, run=replace(cfg.run, resumed_from_snapshot=()))
        factory = env_factory(env, cfg.env)
        if factory is not None:
            cfg = with_env_id(cfg, factory)
        run_dir = Path(run_dir) if run_dir is not None else run_dir_for(cfg)
        # This process owns the directory from here until close(), before anything in it is written.
        self.lock = prepare_run_dir(run_dir, resume, force)
        self.cfg, self.run_dir = cfg, run_dir
        self.snapshot = snapshot
        try:
            self._open(factory, resume, force)
        except BaseException:
            # A refused new run leaves no directory behind (only what this call made was in it); a refused
            # resume or --force leaves the directory as it was.
            _give_up(self.lock, remove=self.lock.created and not resume)
            raise

    def _open(self, factory: EnvFactory | None, resume: bool, force: bool) -> None:
        cfg, run_dir = self.cfg, self.run_dir
        state, snapshot = None, self.snapshot
        if resume or snapshot is not None:
            state = snapshot if snapshot is not None else load_checkpoint(run_dir, cfg.run.device, need=RESUME_KEYS)
            source = f"the snapshot of {snapshot['snapshot']['run']}" if snapshot is not None else \
                f"checkpoint in {run_dir}"
            # Through from_dict first: a setting added since the checkpoint was written takes its default
            # (every new setting's default keeps the earlier behaviour), so older runs still resume.
            try:
                saved = to_dict(from_dict(state["config"]))
            except ConfigError:
                saved = state["config"]
            diff = config_diff(saved, to_dict(cfg))
            if diff:
                raise CheckpointError(f"{source} is from another config ({'; '.join(diff[:3])})")
            if cfg.run.total_steps < state["step"]:
                raise ConfigError(f"run.total_steps={cfg.run.total_steps} is below the step of the {source} "
                                  f"({state['step']}); give run.total_steps >= {state['step']} to go on")
            if snapshot is not None:  # recorded: from this step on it is not the uninterrupted run
                resumed = (*(saved.get("run", {}).get("resumed_from_snapshot") or ()), state["step"])
                cfg = self.cfg = replace(cfg, run=replace(cfg.run, resumed_from_snapshot=tuple(resumed)))
            recorded = saved.get("run", {}).get("threads") if isinstance(saved, dict) else None
            if cfg.run.threads == "auto" and type(recorded) is int:
                # run.threads: auto resumes on the threads the run started with (0 in runs from before auto).
                cfg = self.cfg = replace(cfg, run=replace(cfg.run, threads=recorded))
        # Everything is built, and the checkpoint loaded, before anything in the directory is written or removed:
        # a config or env that fails to build (or --force on a typo) costs the old run nothing.
        self.trainer = Trainer(cfg, run_dir, factory)
        cfg = self.cfg = self.trainer.cfg  # run.threads: auto resolved to a number
        try:
            if state is not None:
                try:
                    self.trainer.load_state_dict(state)
                except (KeyError, TypeError, ValueError, RuntimeError) as e:
                    first = (str(e).strip().splitlines() or [type(e).__name__])[0][:120]
                    raise CheckpointError(f"{run_dir / CHECKPOINT} does not load into its run "
                                          f"({type(e).__name__}: {first})") from None
                if snapshot is None:
                    self.trainer.last_checkpoint = state["step"]
                else:
                    from softac.train.snapshot import restore_logs

                    restore_logs(snapshot, run_dir)  # its logs and best policy, before anything is appended
                self.trainer.best = read_best(run_dir)  # a better best than the resumed run's evaluations stays
            elif force:
                _clear_run_dir(run_dir)
            _remove_stale_tmp(run_dir)
            self.run_id = mark_run_dir(run_dir, fresh=force and state is None)
            save_yaml(cfg, run_dir / "config.yaml")
            write_env_spec(self.trainer.spec, run_dir)
            if state is not None:
                # Rows past the checkpoint are rewritten by the resumed run; what a kill left is repaired, and a
                # log that disagrees with the checkpoint refused, before anything is appended.
                for note in repair_logs(run_dir, state, self.run_id):
                    print(note, flush=True)
            self.log = RunLogger(run_dir)
            self.trainer.run_id = self.run_id
        except BaseException:
            self.trainer.close()
            raise

    @property
    def step(self) -> int:
        return self.trainer.step

    def learn(self, total_steps: int | None = None, callbacks=None) -> Results:
        """Train on to ``total_steps`` env steps in all (default ``run.total_steps``); writes ``final_eval.txt``."""
        total_steps = self.cfg.run.total_steps if total_steps is None else int(total_steps)
        if total_steps > self.cfg.run.total_steps:
            # The saved config says how long the run is, so that `softac train --resume` and the tables agree.
            self.cfg = self.trainer.cfg = from_dict(apply_overrides(to_dict(self.cfg),
                                                                    [("run.total_steps", total_steps)]))
            save_yaml(self.cfg, self.run_dir / "config.yaml")
        results = self.trainer.run(self.log, callbacks, total_steps)
        atomic_write(self.run_dir / "final_eval.txt", format_eval(results.final_eval) + "\n")
        return results

    def close(self) -> None:
        try:
            try:
                self.log.close()
            finally:
                self.trainer.close()
        finally:
            self.lock.release()

    def __enter__(self) -> "TrainingSession":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def train(cfg: Config, resume: bool = False, force: bool = False, run_dir: str | Path | None = None,
          env=None, callbacks=None, snapshot: dict | None = None) -> Results:
    """Train ``cfg`` in ``run_dir`` (default ``runs/<env>__<algo>__<seed>__<time>``); returns the results.

    ``resume`` continues from the run's checkpoint exactly as the uninterrupted run would have gone
    on (given ``buffer.save_with_checkpoint``); ``force`` replaces an existing run directory.
    ``env``: the user's own env, a function that makes one or a ``gymnasium.Env`` instance, instead of
    ``env.id``; ``callbacks``: a :class:`softac.callbacks.Callback` or a list of them.
    """
    with TrainingSession(cfg, env, resume, force, run_dir, snapshot) as session:
        return session.learn(callbacks=callbacks)


def with_env_id(cfg: Config, factory: EnvFactory) -> Config:
    """``cfg`` naming the user's env: its registered id where it has one, else its class name; and with the module
    that registers or defines it in ``env.imports``, so that ``softac eval RUN`` in a new process can make it."""
    from softac.envs.make import factory_env

    env_id, module = factory_env(factory)
    changes = [("env.id", env_id)] if env_id != cfg.env.id else []
    if module is not None and module not in cfg.env.imports:
        changes.append(("env.imports", [*cfg.env.imports, module]))
    return from_dict(apply_overrides(to_dict(cfg), changes)) if changes else cfg


def write_best_eval(figures: dict, run_dir: Path) -> None:
    """``RUN/best_eval.yaml``: the figures of the evaluation that picked best.pt, for tables that read runs without
    torch (written after best.pt, and again from it on resume)."""
    import yaml

    atomic_write(run_dir / BEST_EVAL, yaml.safe_dump(figures, sort_keys=False))


def read_best(run_dir: Path) -> dict | None:
    """The figures ``RUN/best.pt`` was written with, None where there is none. One that does not read is said in a
    line and replaced at the next evaluation."""
    if not (run_dir / BEST).is_file():
        return None
    try:
        state = load_checkpoint(run_dir / BEST, need=POLICY_KEYS + ("eval",))
        figures = dict(state["eval"])
        float(figures["return_mean"])
    except (CheckpointError, KeyError, TypeError, ValueError) as e:
        print(f"{run_dir / BEST} does not read ({e}): the next evaluation writes a new one", flush=True)
        return None
    write_best_eval(figures, run_dir)
    return figures


def write_env_spec(spec, run_dir: Path) -> None:
    """``RUN/env_spec.yaml``: the task's spec in words, for tables and plots that read runs without torch."""
    import yaml

    data = {"id": spec.id,
            "observation": {k: {"shape": list(s.shape), "dtype": str(s.dtype)}
                            for k, s in spec.observation_space.spaces.items()},
            "action_low": spec.action_low.tolist(), "action_high": spec.action_high.tolist(),
            "frame_stacks": list(spec.frame_stacks),
            "metrics": [{"info_key": m.info_key, "name": m.name, "label": m.label, "percent": m.percent}
                        for m in spec.metrics],
            "reward_terms": list(spec.reward_terms)}
    atomic_write(run_dir / "env_spec.yaml", yaml.safe_dump(data, sort_keys=False))


class DamagedConfig(ConfigError):
    """A run's config.yaml is missing, cut short or not YAML."""


def _read_run_yaml(path: Path) -> dict:
    """``RUN/config.yaml`` as a mapping; a missing, cut or unreadable file is a one-line :class:`DamagedConfig`."""
    import yaml

    if not path.is_file():
        raise DamagedConfig(f"{path.parent} is not a run directory (no config.yaml)")
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as e:
        first = (str(e).strip().splitlines() or [type(e).__name__])[0]
        raise DamagedConfig(f"{path} is unreadable ({first[:120]})") from None
    if not isinstance(data, dict):
        raise DamagedConfig(f"{path} holds no config (a YAML mapping of sections), but {type(data).__name__}")
    return data


def load_run_config(run_dir: str | Path) -> Config:
    """The config in ``RUN/config.yaml`` (one-line ConfigError where it is missing, damaged or invalid)."""
    return from_dict(_read_run_yaml(Path(run_dir) / "config.yaml"))


def resume_config(run_dir: str | Path) -> tuple[Config, str | None]:
    """The config to resume ``run_dir`` with, and a line to print where it is not ``config.yaml``'s.

    ``config.yaml`` is what the run was last started with (a resume may have lengthened it since the last
    checkpoint). Where it is missing or damaged, the checkpoint's own config, which holds it in full, is used, and
    the run rewrites config.yaml from it. A config.yaml that reads but does not validate is the user's edit: its
    one-line error stands."""
    path = Path(run_dir) / "config.yaml"
    try:
        return load_run_config(run_dir), None
    except DamagedConfig as e:
        if not (Path(run_dir) / CHECKPOINT).is_file():
            raise
        problem = f"{path} is missing" if not path.exists() else str(e)
    state = load_checkpoint(run_dir, need=("config",))
    try:
        cfg = from_dict(state["config"])
    except ConfigError as e:
        raise CheckpointError(f"{problem}, and the config in {Path(run_dir) / CHECKPOINT} does not build "
                              f"either ({e})") from None
    return cfg, (f"{problem}: resuming with the config kept in {Path(run_dir) / CHECKPOINT} (config.yaml is "
                 f"rewritten from it)")
