"""The training loop: ``train(cfg) -> Results``, for every learner.

Off-policy learners (``algo.off_policy``: SAC, TD3/DDPG) get the replay buffer: uniform random
actions until ``learning_starts``, then K updates every K env steps on sampled batches. On-policy
learners (PPO, SARSA) keep their own memory: the loop hands each step to ``algo.observe(transition)``,
which returns metrics when it has updated (PPO after a full rollout, SARSA every step), else None.
Off-policy learners may also have ``observe`` (TD3 resets its exploration noise at episode ends).
"""

from __future__ import annotations

import os
import shutil
import time
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

import numpy as np
import torch

from softac.algos import make_algo
from softac.algos.common import obs_to_tensor
from softac.buffers import make_replay
from softac.callbacks import as_callback
from softac.config import Config, ConfigError, apply_overrides, from_dict, save_yaml, to_dict
from softac.device import check_device
from softac.envs import make_vector_env, seed_everything
from softac.envs.make import EnvFactory, env_factory, env_spec
from softac.log import Progress, RunLogger
from softac.train.checkpoint import CHECKPOINT, CheckpointError, load_checkpoint, save_checkpoint
from softac.train.collector import Collector
from softac.train.evaluate import evaluate, format_eval
from softac.video import TrainingVideos

# Keys a resumed run may change: how long it runs, how it reports and checkpoints, and whether its update is
# compiled or on more threads (the same step, up to the order of float sums), not what it learns.
RESUMABLE_CHANGES = {"run.total_steps", "run.progress", "run.eval_episodes", "run.checkpoint_every",
                     "run.log_every", "run.flush_denormal", "description", "buffer.save_with_checkpoint",
                     "algo.compile", "run.threads", "env.imports"}
EVAL_SEED_OFFSET = 1_000_000  # evaluation episodes never share seeds with training episodes


class NonFiniteLoss(RuntimeError):
    pass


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


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict) and k != "kwargs":
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def planned_updates(cfg: Config) -> int:
    """The gradient steps a run of ``cfg.run.total_steps`` env steps makes (PPO: its minibatch steps)."""
    a, total = cfg.algo, cfg.run.total_steps
    if a.name == "ppo":
        per_rollout = a.n_steps * cfg.env.n_envs
        return total // per_rollout * a.n_epochs * -(-per_rollout // a.batch_size)
    # Every update_every vector steps the loop runs update_every * gradient_steps * n_envs updates:
    # gradient_steps per env step, whatever update_every and n_envs are.
    return max(0, total - a.learning_starts) * a.gradient_steps


def read_keys(algo) -> tuple[str, ...] | None:
    """The observation leaves the learner's actor and critic read (None where a net does not say: all)."""
    keys: set = set()
    for net in (getattr(algo, "actor", None), getattr(algo, "critic", None)):
        if not hasattr(getattr(net, "encoder", None), "keys"):
            return None
        keys |= set(net.encoder.keys)
    return tuple(sorted(keys))


def config_diff(a: dict, b: dict) -> list[str]:
    fa, fb = _flatten(a), _flatten(b)
    return [f"{k}: {fa.get(k)!r} -> {fb.get(k)!r}" for k in sorted(set(fa) | set(fb))
            if fa.get(k) != fb.get(k) and k not in RESUMABLE_CHANGES]


def run_dir_for(cfg: Config) -> Path:
    # One folder per run: an env id's namespace slash (softac/Racing-v0) would nest it in a folder of its own.
    name = cfg.run.name or (f"{cfg.env.id.replace('/', '-')}__{cfg.algo.name}__{cfg.run.seed}__"
                            f"{datetime.now().strftime('%Y%m%d-%H%M%S')}")
    return Path(cfg.run.out_dir) / name


def prepare_run_dir(run_dir: Path, resume: bool, force: bool) -> None:
    if resume:
        if not (run_dir / CHECKPOINT).exists():
            raise CheckpointError(f"cannot resume {run_dir}: it holds no {CHECKPOINT}")
        return
    if run_dir.exists() and any(run_dir.iterdir()):
        if not force:
            raise ConfigError(f"run directory {run_dir} already exists; pass --resume to continue it "
                              f"or --force to overwrite it")
        shutil.rmtree(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)


class Trainer:
    """Holds one run's envs, buffer, learner and logs; ``run()`` trains to ``cfg.run.total_steps``.

    ``factory`` makes the user's own base env (``train(cfg, env=...)``) instead of ``gymnasium.make(env.id)``.
    """

    def __init__(self, cfg: Config, run_dir: Path, factory: EnvFactory | None = None):
        self.cfg, self.run_dir, self.factory = cfg, run_dir, factory
        if cfg.run.threads:
            torch.set_num_threads(cfg.run.threads)
        torch.set_flush_denormal(cfg.run.flush_denormal)
        self.device = torch.device(cfg.run.device)
        self.rng = seed_everything(cfg.run.seed)
        # The env is probed once; everything below reads the spec, never an env of its own.
        self.spec = env_spec(cfg.env, factory)
        self.envs = make_vector_env(cfg.env, factory=factory, checked=True)
        self.action_dim = self.spec.action_dim
        self.algo = make_algo(cfg.algo, self.spec.observation_space, self.action_dim, self.device)
        self.off_policy = getattr(self.algo, "off_policy", True)
        if hasattr(self.algo, "compile_update"):  # algo.compile: auto compiles where the run pays it back
            self.algo.compile_update(planned_updates(cfg))
        b = cfg.buffer
        self.buffer = make_replay(self.spec, b.capacity, cfg.algo.gamma, cfg.algo.batch_size, self.device,
                                  cfg.run.seed, self.envs.num_envs, b.her_strategy, b.her_k,
                                  read_keys(self.algo)) if self.off_policy else None
        if hasattr(self.algo, "summary"):
            print(self.algo.summary())  # e.g. SARSA states the size of its table before it runs
        self.collector = Collector(self.envs, self.buffer)
        # Report 002 VII: a clip every video_every training episodes, compiled at the end.
        self.videos = TrainingVideos(cfg.env, cfg.run.video_every, run_dir, factory=factory) \
            if cfg.run.video_every else None
        self.step, self.updates, self.elapsed = 0, 0, 0.0
        self.updates_from = 0  # no updates before this env step (besides learning_starts)
        self.evals: list[tuple[int, float]] = []
        self.loss_sum = torch.zeros((), device=self.device)  # non-finite once any loss was; checked without syncs

    # -- state
    def state_dict(self) -> dict:
        return {"config": to_dict(self.cfg), "env_spec": self.spec.to_state(), "step": self.step, "updates": self.updates, "elapsed": self.elapsed,
                "evals": [list(e) for e in self.evals], "algo": self.algo.state_dict(),
                "collector": self.collector.state_dict(),
                "buffer": self.buffer.state_dict() if self.cfg.buffer.save_with_checkpoint and self.buffer else None,
                "videos": self.videos.state_dict() if self.videos else None,
                "rng": {"torch": torch.get_rng_state(), "numpy": self.rng.bit_generator.state}}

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
            print(f"resumed without the replay buffer (buffer.save_with_checkpoint is false): refilling it with "
                  f"{self.cfg.algo.learning_starts} steps of the current policy before the updates go on", flush=True)
        self.collector.load_state_dict(state["collector"])
        torch.set_rng_state(state["rng"]["torch"])
        self.rng.bit_generator.state = state["rng"]["numpy"]
        if self.videos and state.get("videos"):
            self.videos.load_state_dict(state["videos"])

    def checkpoint(self) -> Path:
        self._check_finite()
        save_checkpoint(self.state_dict(), self.run_dir / CHECKPOINT)
        return self.run_dir / CHECKPOINT

    def _check_finite(self) -> None:
        if not bool(torch.isfinite(self.loss_sum)):
            raise NonFiniteLoss(f"a loss became NaN or inf before step {self.step}; stopped, the last good "
                                f"checkpoint in {self.run_dir} is kept (try a lower learning rate or reward scale)")

    # -- the loop
    def evaluate(self, episodes: int | None = None) -> dict:
        return evaluate(self.algo.actor, self.cfg.env, episodes or self.cfg.run.eval_episodes,
                        self.cfg.run.seed + EVAL_SEED_OFFSET, self.device, factory=self.factory,
                        metrics=self.spec.metrics)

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
        recent: list = []
        metrics: dict = {}
        learning_starts = cfg.algo.learning_starts if self.off_policy else 0
        updates_from = max(learning_starts, self.updates_from)
        updates_per_call = cfg.algo.gradient_steps * cfg.algo.update_every * n if self.off_policy else 0
        observe = getattr(algo, "observe", None)
        beside = self.off_policy and cfg.env.step_beside_update
        self._metrics = {}
        cb.on_training_start(self)
        try:
            while self.step < total_steps and go_on:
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
                                                    **({"success": float(ep.success)} if ep.success is not None else {})})
                    go_on = cb.on_episode_end(self, ep) is not False and go_on
                if observe is not None:
                    observed = observe(self.collector.transition)
                    if observed is not None:
                        metrics = dict(observed)
                        self.updates += int(metrics.pop("updates", 1))
                        self.loss_sum += _loss_total(metrics)
                if not beside and self._update_due(self.step, updates_from):
                    self._run_updates(updates_per_call)
                metrics = self._metrics or metrics
                go_on = cb.on_step(self) is not False and go_on
                # A stop asked for by a callback ends the run as its last step would: logged and checkpointed.
                crossed = lambda every: self.step // every > prev // every or self.step >= total_steps or not go_on
                if crossed(cfg.run.log_every):
                    self._check_finite()
                    self.elapsed = time.perf_counter() - t_start
                    row = {k: float(v) for k, v in metrics.items()}
                    if recent:
                        row["episode_return"] = float(np.mean([e.ret for e in recent]))
                        row["episode_length"] = float(np.mean([e.length for e in recent]))
                    row.update(time=self.elapsed, steps_per_s=(self.step - step_start)
                               / max(self.elapsed - elapsed_start, 1e-9))
                    log.log("train", self.step, row)
                    recent = []
                if self.step // cfg.run.eval_every > prev // cfg.run.eval_every or self.step >= total_steps:
                    res = self.evaluate()
                    self.elapsed = time.perf_counter() - t_start
                    last_eval = res["return_mean"]
                    self.evals.append((self.step, last_eval))
                    # Every scalar figure the evaluation gives (success and crash rates where the task has them).
                    log.log("eval", self.step, {**{k: v for k, v in res.items() if isinstance(v, float)},
                                                "time": self.elapsed})
                    go_on = cb.on_eval(self, res) is not False and go_on
                if crossed(cfg.run.checkpoint_every) or not go_on:
                    self.elapsed = time.perf_counter() - t_start
                    go_on = cb.on_checkpoint(self, self.checkpoint()) is not False and go_on
                progress.update(self.step, last_eval)
        finally:
            progress.close()
        cb.on_training_end(self)
        final = self.evaluate()
        if self.videos:
            self.videos.finish()
        return Results(self.run_dir, self.step, self.elapsed, final, list(self.evals),
                       stopped_by_callback=self.step < total_steps)

    def close(self) -> None:
        self.envs.close()


class TrainingSession:
    """One run opened for training: its directory, trainer and logs, kept open across :meth:`learn` calls.

    :func:`train` opens one, learns to ``run.total_steps`` and closes it; the agent object
    (:mod:`softac.agent`) keeps it open so that ``learn(n)`` twice is the same run as ``learn(2n)`` once,
    up to the extra evaluation at the end of each call. ``env``: the user's env, a function that makes one
    (called once per env the run needs: the training envs, each evaluation, videos) or a ``gymnasium.Env``
    instance used as the template of those (see :func:`softac.envs.make.env_factory`).
    """

    def __init__(self, cfg: Config, env=None, resume: bool = False, force: bool = False,
                 run_dir: str | Path | None = None):
        check_device(cfg.run.device)  # before any run directory is made
        factory = env_factory(env, cfg.env)
        if factory is not None:
            cfg = with_env_id(cfg, factory)
        run_dir = Path(run_dir) if run_dir is not None else run_dir_for(cfg)
        prepare_run_dir(run_dir, resume, force)
        state = None
        if resume:
            state = load_checkpoint(run_dir, cfg.run.device)
            # Through from_dict first: a setting added since the checkpoint was written takes its default
            # (every new setting's default keeps the earlier behaviour), so older runs still resume.
            try:
                saved = to_dict(from_dict(state["config"]))
            except ConfigError:
                saved = state["config"]
            diff = config_diff(saved, to_dict(cfg))
            if diff:
                raise CheckpointError(f"checkpoint in {run_dir} is from another config ({'; '.join(diff[:3])})")
        save_yaml(cfg, run_dir / "config.yaml")
        try:
            self.trainer = Trainer(cfg, run_dir, factory)
        except (ConfigError, CheckpointError):
            if state is None and [p.name for p in run_dir.iterdir()] == ["config.yaml"]:
                shutil.rmtree(run_dir)  # a refused new run leaves no directory behind
            raise
        self.cfg, self.run_dir = cfg, run_dir
        try:
            write_env_spec(self.trainer.spec, run_dir)
            if state is not None:
                self.trainer.load_state_dict(state)
            self.log = RunLogger(run_dir)
            if state is not None:
                self.log.truncate_after(state["step"])  # rows past the checkpoint are rewritten by the resumed run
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
        (self.run_dir / "final_eval.txt").write_text(format_eval(results.final_eval) + "\n")
        return results

    def close(self) -> None:
        try:
            self.log.close()
        finally:
            self.trainer.close()

    def __enter__(self) -> "TrainingSession":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def train(cfg: Config, resume: bool = False, force: bool = False, run_dir: str | Path | None = None,
          env=None, callbacks=None) -> Results:
    """Train ``cfg`` in ``run_dir`` (default ``runs/<env>__<algo>__<seed>__<time>``); returns the results.

    ``resume`` continues from the run's checkpoint exactly as the uninterrupted run would have gone
    on (given ``buffer.save_with_checkpoint``); ``force`` replaces an existing run directory.
    ``env``: the user's own env, a function that makes one or a ``gymnasium.Env`` instance, instead of
    ``env.id``; ``callbacks``: a :class:`softac.callbacks.Callback` or a list of them.
    """
    with TrainingSession(cfg, env, resume, force, run_dir) as session:
        return session.learn(callbacks=callbacks)


def with_env_id(cfg: Config, factory: EnvFactory) -> Config:
    """``cfg`` naming the user's env: its registered id where it has one, else its class name."""
    from softac.envs.make import factory_env_id

    env_id = factory_env_id(factory)
    if env_id == cfg.env.id:
        return cfg
    return from_dict(apply_overrides(to_dict(cfg), [("env.id", env_id)]))


def write_env_spec(spec, run_dir: Path) -> None:
    """``RUN/env_spec.yaml``: the task's spec in words, for tables and plots that read runs without torch."""
    import yaml

    data = {"id": spec.id,
            "observation": {k: {"shape": list(s.shape), "dtype": str(s.dtype)}
                            for k, s in spec.observation_space.spaces.items()},
            "action_low": spec.action_low.tolist(), "action_high": spec.action_high.tolist(),
            "frame_stacks": list(spec.frame_stacks),
            "metrics": [{"info_key": m.info_key, "name": m.name, "label": m.label, "percent": m.percent}
                        for m in spec.metrics]}
    tmp = run_dir / "env_spec.yaml.tmp"
    tmp.write_text(yaml.safe_dump(data, sort_keys=False))
    os.replace(tmp, run_dir / "env_spec.yaml")


def load_run_config(run_dir: str | Path) -> Config:
    import yaml

    path = Path(run_dir) / "config.yaml"
    if not path.exists():
        raise ConfigError(f"{run_dir} is not a run directory (no config.yaml)")
    return from_dict(yaml.safe_load(path.read_text()))
