"""The agent object as Stable-Baselines3 users know it: ``softac.SAC(env).learn(n)``, ``predict``, ``save``, ``load``.

A thin face over the same config and loop as ``softac train``: the settings become a :class:`~softac.config.Config`
(checked as the CLI's overrides are), ``learn`` trains through one :class:`~softac.train.loop.TrainingSession`
kept open across calls (one run directory, ``runs/<env>__<algo>__<seed>__<time>`` by default), ``save`` writes the
trainer's checkpoint without its replay buffer, and ``load`` reads any softac checkpoint or run directory.

SB3's policy name (``SAC("MlpPolicy", env)``) may stand before the env, but the networks follow the env's
observation leaves (vectors go through an MLP, uint8 frame stacks through a CNN; ``algo.actor_keys`` /
``critic_keys`` choose the leaves): the name is checked against them (``MlpPolicy`` for one vector leaf,
``CnnPolicy`` for one image leaf, ``MultiInputPolicy`` for several) and a contradiction is refused in one line.
SB3's keyword names (``learning_rate``, ``buffer_size``, ``ent_coef``, ``policy_kwargs``, ...) become softac's
keys (:mod:`softac.sb3`).
"""

from __future__ import annotations

import dataclasses
import pickle
import shutil
import zipfile
from pathlib import Path

import numpy as np
import torch

from softac.config import ALGO_CONFIGS, Config, ConfigError, apply_overrides, flatten, from_dict, load_raw, to_dict
from softac.envs.make import env_factory, env_spec, import_env_modules
from softac.envs.spec import EnvSpec
from softac.learners import LEARNERS, ByName, learner_entry
from softac.policy import actor_encoder, load_learner, run_spec
from softac.sb3 import SB3_POLICIES, check_callbacks, constructor_settings, learn_settings
from softac.train.checkpoint import FORMAT, find_checkpoint, save_checkpoint
from softac.train.evaluate import evaluate
from softac.train.loop import EVAL_SEED_OFFSET, Results, TrainingSession, run_dir_for, with_env_id

SECTIONS = ("env", "algo", "buffer", "run")
SUFFIX = ".pt"
"""Added to a saved agent's path that has no suffix (as SB3 adds .zip), and tried by ``load``."""


class Agent:
    """A learner with its env, config and run: ``learn``, ``predict``, ``save``, ``load``.

    ``env``: a registered Gymnasium id (also ``module:Env-vN``), a ``gymnasium.Env`` instance (the template of the
    run's envs) or a function making one; it may be left out when ``preset`` names the env. ``preset``: a preset
    name or YAML file to start from (``softac presets``). ``settings``: the learner's own keys by name
    (``batch_size=512``), other sections as mappings (``run={"eval_every": 5000}``, ``buffer={...}``,
    ``env={...}``) or dotted keys (``**{"run.eval_every": 5000}``); ``softac keys`` lists them all. ``seed`` and
    ``device`` are ``run.seed`` and ``run.device`` (None keeps the preset's, else 0 and cpu); ``progress`` is
    ``run.progress`` (off unless asked, as in SB3). ``run_dir``: the run directory (default
    ``<run.out_dir>/<env>__<algo>__<seed>__<time>``, with ``-2``, ``-3`` added where that is taken), made when
    the agent first needs its learner: at the first ``learn`` (or a ``predict`` / ``save`` before it), so that the
    run's length, which ``algo.compile: auto`` decides on, is the first ``learn``'s.
    """

    algo_name: str = ""
    """``algo.name`` of this class's learner."""
    defaults: tuple[tuple[str, object], ...] = ()
    """Settings this class starts from, before the user's (DDPG's on TD3)."""

    def __init__(self, env=None, /, *args, preset: str | None = None, run_dir: str | Path | None = None,
                 seed: int | None = None, device: str | None = None, progress: bool = False, **settings):
        name = type(self).__name__
        if not self.algo_name:
            raise TypeError("softac.Agent is the base of the agents: make softac.SAC, TD3, DDPG, PPO or SARSA")
        policy = None
        if isinstance(env, str) and env in SB3_POLICIES:  # SB3's SAC("MlpPolicy", env): checked below
            by_name = None if isinstance(settings.get("env", {}), dict) else settings.pop("env")  # SAC(p, env=...)
            policy, env = env, (args[0] if args else by_name)
            args = args[1:]
            if env is None and preset is None:
                raise ConfigError(f"softac.{name}({policy!r}): no env after the policy name; pass one: "
                                  f"softac.{name}({policy!r}, 'Pendulum-v1')")
        elif isinstance(env, type) and env.__name__.endswith("Policy") and not hasattr(env, "step"):
            raise ConfigError(f"softac.{name}: an SB3 policy class ({env.__name__}) has no softac equivalent; "
                              f"the networks follow the env's leaves: softac.{name}(env, **settings)")
        if args:
            raise ConfigError(f"softac.{name}: one positional argument, the env; give settings by name "
                              f"(e.g. batch_size=256, run={{'eval_every': 5000}})")
        if env is None and not isinstance(settings.get("env", {}), dict):
            env = settings.pop("env")  # env=... by name
        if env is None and preset is None:
            raise ConfigError(f"softac.{name}: no env; pass one (softac.{name}('Pendulum-v1'), an env instance or "
                              f"a function making one) or a preset that names it (preset='pendulum')")
        overrides = list(self.defaults) + [("run.progress", bool(progress))]
        if seed is not None:
            overrides.append(("run.seed", seed))
        if device is not None:
            from softac.sb3 import device as sb3_device

            overrides.append(("run.device", sb3_device(device)))
        if isinstance(env, str):
            overrides.append(("env.id", env))
        sb3, settings = constructor_settings(self.algo_name, settings)
        cfg = from_dict(apply_overrides(self._start(preset),
                                        overrides + sb3 + settings_overrides(settings, self.algo_name)))
        self._setup(cfg, env if not isinstance(env, str) else None, run_dir)
        if self._factory is None:
            check_env_id(cfg)
        if policy is not None:
            check_policy_name(policy, env_spec(self._config.env, self._factory), name)

    def _start(self, preset: str | None) -> dict:
        """The raw config this learner starts from: the preset's (switched to this learner if it names another,
        keeping the settings both learners have) or the defaults."""
        data = load_raw(preset) if preset is not None else {}
        section = data.get("algo")
        if not isinstance(section, dict) or section.get("name", "sac") != self.algo_name:
            data = apply_overrides(data, [("algo", self.algo_name)])
        return data

    def _setup(self, cfg: Config, env, run_dir, loaded: tuple | None = None) -> None:
        self._config = cfg
        self._env = env
        self._factory = env_factory(env, cfg.env)  # a wrong kind of env fails here, not at the first learn
        if self._factory is not None:
            # The env's own id and module, as the run's config.yaml and directory name will have them.
            cfg = self._config = with_env_id(cfg, self._factory)
        self._run_dir = Path(run_dir) if run_dir is not None else None
        self._session: TrainingSession | None = None
        self._loaded = loaded  # (algo, state, spec) of a loaded agent until it trains
        self._user_env = None  # what `env` / `get_env()` return, made at the first use
        self.results: Results | None = None
        """What the last ``learn`` returned (final evaluation, evaluations, ``stopped_by_callback``)."""

    # -- what the agent is
    @property
    def config(self) -> Config:
        """The run's config (as ``config.yaml`` in its run directory holds it)."""
        return self._session.cfg if self._session is not None else self._config

    @property
    def learner(self):
        """The learner object (``softac.algos.*``): its ``actor``, critics, optimizers, ``update``."""
        if self._loaded is not None and self._session is None:
            return self._loaded[0]
        return self._open().trainer.algo

    @property
    def spec(self) -> EnvSpec:
        """The env's spec: observation leaves and the env's own action bounds."""
        if self._loaded is not None and self._session is None:
            return self._loaded[2]
        return self._open().trainer.spec

    @property
    def run_dir(self) -> Path | None:
        """The run directory this agent trains in (None until it is made, if no ``run_dir`` was given)."""
        return self._session.run_dir if self._session is not None else self._run_dir

    @property
    def num_timesteps(self) -> int:
        """Env steps trained so far (a loaded agent's count goes on from its checkpoint's)."""
        if self._session is not None:
            return self._session.step
        return int(self._loaded[1]["step"]) if self._loaded is not None else 0

    @property
    def device(self) -> torch.device:
        return torch.device(self.config.run.device)

    @property
    def env(self):
        """The env the agent trains on, as SB3's ``model.env``: the ``gymnasium.Env`` given (or the one a given
        function makes), else ``gymnasium.make(env.id)`` without softac's wrappers, so its observations are what
        :meth:`predict` takes. Made once, at the first use (unlike SB3's, a Gymnasium env, not a VecEnv)."""
        if getattr(self, "_user_env", None) is None:
            import gymnasium as gym

            from softac.envs.make import import_env_modules

            if isinstance(self._env, gym.Env):
                self._user_env = self._env
            elif self._factory is not None:
                self._user_env = self._factory()
            else:
                import_env_modules(self.config.env.imports)
                self._user_env = gym.make(self.config.env.id, **dict(self.config.env.kwargs),
                                          **({"max_episode_steps": self.config.env.max_episode_steps}
                                             if self.config.env.max_episode_steps else {}))
        return self._user_env

    def get_env(self):
        """SB3's ``get_env()``: :attr:`env`."""
        return self.env

    @property
    def policy(self) -> torch.nn.Module:
        """The deployable actor with its encoder (SB3's ``model.policy``; here without the critics, which are
        ``learner.critic``)."""
        return self.learner.actor

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.config.env.id!r}, steps={self.num_timesteps}, run_dir={self.run_dir})"

    # -- training
    def learn(self, total_steps: int | None = None, callbacks=None, *, total_timesteps: int | None = None,
              callback=None, run_dir: str | Path | None = None, progress_bar: bool | None = None,
              log_interval: int | None = None, tb_log_name: str | None = None,
              reset_num_timesteps: bool | None = None) -> "Agent":
        """Train ``total_steps`` more env steps (SB3's ``total_timesteps`` too; default ``run.total_steps``).

        ``callbacks``: a :class:`softac.callbacks.Callback` or a list of them (SB3's ``callback`` too). A second
        call goes on in the same run directory where the first stopped; ``results`` holds what the call returned.
        ``run_dir``: where the run goes (the constructor's ``run_dir`` too; default
        ``<run.out_dir>/<env>__<algo>__<seed>__<time>``), for the first call, or the run's own directory later.
        ``progress_bar``: ``run.progress`` for this call. SB3's ``log_interval`` (at its default),
        ``tb_log_name`` and ``reset_num_timesteps`` are checked by :func:`softac.sb3.learn_settings`: softac logs
        every episode, each run has its own TensorBoard log, and a later call always goes on with the run.
        """
        learn_settings(self.algo_name, log_interval, tb_log_name, reset_num_timesteps, self.num_timesteps)
        if run_dir is not None:
            current = self.run_dir
            if self._session is not None and Path(run_dir).resolve() != Path(current).resolve():
                raise ConfigError(f"learn: this agent trains in {current}; a later learn goes on there (run_dir="
                                  f"{run_dir} would split its run), so leave run_dir out or make a new agent")
            self._run_dir = Path(run_dir)
        if progress_bar is not None and bool(progress_bar) != self.config.run.progress:
            changed = from_dict(apply_overrides(to_dict(self.config), [("run.progress", bool(progress_bar))]))
            if self._session is not None:
                self._session.cfg = self._session.trainer.cfg = changed
            else:
                self._config = changed
        if total_timesteps is not None:
            if total_steps is not None:
                raise ConfigError("learn: give total_steps or total_timesteps, not both")
            total_steps = total_timesteps
        if callback is not None:
            if callbacks is not None:
                raise ConfigError("learn: give callbacks or callback, not both")
            callbacks = callback
        check_callbacks(callbacks)
        n = self.config.run.total_steps if total_steps is None else total_steps
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ConfigError(f"learn: total_steps must be a whole number of env steps >= 1, got {n!r}")
        target = self.num_timesteps + int(n)
        session = self._open(target)
        self.results = session.learn(target, callbacks)
        return self

    def _open(self, total_steps: int | None = None) -> TrainingSession:
        """The run, opened at the first need (with the first ``learn``'s length)."""
        if self._session is not None:
            return self._session
        cfg = self.config
        if total_steps is not None and total_steps != cfg.run.total_steps:
            cfg = from_dict(apply_overrides(to_dict(cfg), [("run.total_steps", int(total_steps))]))
        session = TrainingSession(cfg, self._env, run_dir=self._run_dir or free_run_dir(cfg))
        try:
            if self._loaded is not None:
                _, state, spec = self._loaded
                check_same_spec(spec, session.trainer.spec, "env")
                # As a resumed run: weights, step count and the env's episode; without a saved replay the
                # trainer refills it with learning_starts steps of this policy before updating.
                session.trainer.load_state_dict(state)
        except BaseException:
            session.close()
            shutil.rmtree(session.run_dir)  # new and refused: nothing in it but what this call wrote
            raise
        self._session, self._loaded = session, None
        return session

    def close(self) -> None:
        """Close the run's envs and logs (``learn`` opens them again in a new run directory if called after)."""
        if self._session is not None:
            session, self._session = self._session, None
            self._config = session.cfg
            self._loaded = (session.trainer.algo, {**session.trainer.state_dict(), "buffer": None},
                            session.trainer.spec)
            self._run_dir = None
            session.close()

    def __enter__(self) -> "Agent":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- acting
    def predict(self, obs, state=None, episode_start=None, deterministic: bool = False):
        """``(action, state)`` as in SB3: ``obs`` as the env gives it (numpy), one ``[...]`` or a batch ``[B, ...]``
        (a dict of leaves for a dict env, a bare array for a plain Box env); the action in the env's own bounds,
        ``[A]`` or ``[B, A]``. ``deterministic``: the mean action.

        A recurrent learner (``algo.memory``) works as SB3's RecurrentPPO: pass the returned ``state`` back with the
        next observation, and ``episode_start`` (a bool per env) where an episode begins; ``state=None`` starts
        every env afresh. The state is the memory's tensors (``state``, ``prev_action``, ``prev_reward``; set
        ``prev_reward`` yourself where ``algo.memory_inputs`` reads rewards). Other learners return None."""
        if not isinstance(deterministic, (bool, np.bool_)):  # "no" is truthy: it would act deterministically
            raise ValueError(f"predict: deterministic must be True or False, got {deterministic!r}")
        spec, algo = self.spec, self.learner
        actor = algo.actor
        batch, single = as_batch(obs, spec, actor_leaves(actor, spec))
        tensors = {k: torch.as_tensor(v, device=self.device) for k, v in batch.items()}
        recurrent = getattr(actor, "recurrent", False)
        if recurrent:
            from softac.nets.recurrent import MemoryStep, reset_rows

            n = next(iter(tensors.values())).shape[0]
            if state is None:
                state = actor.new_memory(n, self.device)
            elif episode_start is not None:
                state = {"state": {k: v.clone() for k, v in state["state"].items()},
                         "prev_action": state["prev_action"].clone(), "prev_reward": state["prev_reward"].clone()}
                reset_rows(state, np.asarray(episode_start, dtype=bool).reshape(-1))
        with torch.inference_mode():
            if recurrent:
                step = MemoryStep(tensors, state)
                out = actor.act(step, deterministic)
                state = {"state": {**state["state"], **step.next_state}, "prev_action": out.float(), "prev_reward": state["prev_reward"]}
                normalized = out.float().cpu().numpy()
            else:
                normalized = actor.act(tensors, deterministic).float().cpu().numpy()
        if not np.isfinite(normalized).all():  # an env stepped with NaN goes on silently; say why instead
            from softac.policy import nonfinite_action

            raise nonfinite_action(actor, "predict")
        action = spec.to_action(normalized.reshape(len(normalized), *spec.action_low.shape))
        return (action[0] if single else action), (state if recurrent else None)

    # -- files
    def save(self, path: str | Path) -> Path:
        """Write the agent to one file (config, env spec, learner, step count; no replay buffer), atomically.

        A path without a suffix gets ``.pt``. An existing softac agent file there is replaced; any other file,
        and a run's own files (its checkpoint.pt, best.pt, ...: a run directory is written by its run alone), are
        refused, as is any path in a run directory another process is training in. Returns the path written.
        """
        from softac.store import RunDirInUse, check_not_in_use, run_marker
        from softac.train.loop import OWN_FILES, is_run_dir

        path = Path(path)
        if not path.suffix:
            path = path.with_suffix(SUFFIX)
        if path.is_dir():
            raise ConfigError(f"save: {path} is a directory; give a file path, e.g. {path / ('agent' + SUFFIX)}")
        folder = path.parent
        own = self.run_dir is not None and folder.resolve() == Path(self.run_dir).resolve()
        if folder.is_dir() and (run_marker(folder) is not None or is_run_dir(folder)):
            if not own:
                try:
                    check_not_in_use(folder)
                except RunDirInUse:
                    raise ConfigError(f"save: {path} is in run directory {folder}, which another process is "
                                      f"training in (it holds {folder / '.lock'}); nothing written: give a path "
                                      f"outside it") from None
            if path.name in OWN_FILES:
                raise ConfigError(f"save: {path} is {'this agent' if own else 'a'} run's own {path.name}; an agent "
                                  f"is never written over a run's files: give a path outside the run directory")
        if path.exists() and not is_softac_file(path):
            raise ConfigError(f"save: {path} exists and is not a softac agent or checkpoint; not overwritten "
                              f"(give another path, or remove that file)")
        if self._session is not None:
            state = {**self._session.trainer.state_dict(), "buffer": None}
        elif self._loaded is not None:
            # The learner's weights as they are now (the user may have trained or changed them since the load).
            algo, loaded, _ = self._loaded
            state = {**loaded, "algo": algo.state_dict(), "buffer": None}
        else:
            state = {**self._open().trainer.state_dict(), "buffer": None}
        from softac.train.loop import first_non_finite

        bad = first_non_finite(state["algo"])
        if bad is not None:  # a NaN policy is never written as a usable one (as a run's checkpoint is not)
            raise ConfigError(f"save: the learner's state holds NaN or inf (first in {bad}); nothing written to {path}")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            above = next((p for p in path.parents if p.exists()), None)
            why = f"{above} is a file, not a folder" if above is not None and not above.is_dir() else e.strerror or e
            raise ConfigError(f"save: cannot make the folder of {path}: {why}; give a path in a folder") from None
        save_checkpoint({k: v for k, v in state.items() if k != "format"}, path)
        return path

    @classmethod
    def load(cls, path: str | Path, env=None, device: str = "cpu", run_dir: str | Path | None = None) -> "Agent":
        """An agent from a file ``save`` wrote, or from any run directory / checkpoint ``softac train`` wrote.

        Read with ``torch.load(weights_only=True)``; ready to ``predict`` without an env. ``env``: the env to go on
        training or evaluating on (default: the config's ``env.id``); ``learn`` goes on from the saved weights and
        step count in a new run directory (``run_dir``). Called on a learner's class (``softac.SAC.load``), the file
        must hold that learner.
        """
        path = Path(path)
        if not path.exists() and not path.suffix and path.with_suffix(SUFFIX).exists():
            path = path.with_suffix(SUFFIX)
        cfg, algo, state = load_learner(path, device)
        spec = run_spec(state, cfg)
        changes = [("run.device", device)] + ([("env.id", env)] if isinstance(env, str) else [])
        cfg = from_dict(apply_overrides(to_dict(cfg), changes))
        kind = agent_class(cfg)
        if not issubclass(kind, cls):
            raise ConfigError(f"{cls.__name__}.load: {find_checkpoint(path)} holds a {kind.__name__} agent "
                              f"(algo.name {cfg.algo.name}); use softac.{kind.__name__}.load or softac.load")
        agent = kind.__new__(kind)
        agent._setup(cfg, None if isinstance(env, str) else env, run_dir, loaded=(algo, state, spec))
        return agent


class SAC(Agent):
    """Soft Actor-Critic (``algo=sac``): squashed-Gaussian actor, N critics, fixed or learned temperature."""

    algo_name = "sac"


class TD3(Agent):
    """TD3 (``algo=td3``): deterministic actor, twin critics, delayed actor updates, target smoothing."""

    algo_name = "td3"


class DDPG(TD3):
    """DDPG: TD3 with one critic, no delay and no target smoothing (``n_critics=1 policy_delay=1 target_noise=0``)."""

    defaults = (("algo.n_critics", 1), ("algo.policy_delay", 1), ("algo.target_noise", 0.0))


class PPO(Agent):
    """PPO (``algo=ppo``): clipped surrogate, GAE(lambda), observation and reward normalisation."""

    algo_name = "ppo"


class SARSA(Agent):
    """Linear SARSA on one-hot binned states (``algo=sarsa``), report 002's feature association."""

    algo_name = "sarsa"


AGENTS = ByName("agent_class")  # algo.name -> agent class, a view of the registry (softac.learners)


def agent_class(cfg: Config) -> type[Agent]:
    """The agent class of a config's learner (DDPG for TD3 with DDPG's settings)."""
    a = cfg.algo
    if a.name == "td3" and (a.n_critics, a.policy_delay, a.target_noise) == (1, 1, 0.0):
        return DDPG
    return learner_entry(a.name).agent_class


def load(path: str | Path, env=None, device: str = "cpu", run_dir: str | Path | None = None) -> Agent:
    """The agent saved at ``path`` (``agent.save``), or a run directory / checkpoint ``softac train`` wrote, as an
    agent of its learner's class (see :meth:`Agent.load`)."""
    return Agent.load(path, env=env, device=device, run_dir=run_dir)


def evaluate_policy(agent: Agent, env=None, n_episodes: int = 10, deterministic: bool = True,
                    return_episode_rewards: bool = False, env_overrides: dict | None = None, *,
                    n_eval_episodes: int | None = None, render: bool = False, callback=None,
                    reward_threshold: float | None = None, warn: bool = True):
    """SB3's ``evaluate_policy``: ``(mean, std)`` of the episode returns, or ``(returns, lengths)`` per episode.

    SB3's names: ``n_eval_episodes`` is ``n_episodes``; ``reward_threshold`` fails (AssertionError, as SB3's) when
    the mean return is below it; ``warn`` changes nothing (the returns are counted here, with no Monitor wrapper to
    miss); ``render`` and ``callback`` are refused with what to use (``softac video``, a training callback).

    ``env``: a registered id, an instance, a function making one, or None for the agent's own env. Episodes are
    seeded as the run's evaluations are, so on the agent's own env this gives its run's evaluation figures.
    Returns are the task's own score (report 003's refined reward is for training only). ``env_overrides``: the
    agent's own env with other settings, ``{dotted env key: value}`` (``{"env.bipedal.terrain": "random"}`` tests
    a policy trained on one fixed terrain on new ones), as ``softac eval RUN env.bipedal.terrain=random`` does;
    only settings that keep the observation and action spaces.
    """
    if not isinstance(agent, Agent):
        raise ConfigError(f"evaluate_policy: expected a softac agent (softac.SAC(...), softac.load(...)), "
                          f"got {type(agent).__name__}")
    if n_eval_episodes is not None:
        n_episodes = n_eval_episodes
    if render:
        raise ConfigError("evaluate_policy: render=True: softac writes videos of a policy with `softac video RUN` "
                          "(or softac.video.record); evaluation renders nothing")
    if callback is not None:
        raise ConfigError("evaluate_policy: callback: softac's evaluation takes no per-step callback; "
                          "return_episode_rewards=True gives each episode's return and length")
    if isinstance(n_episodes, bool) or not isinstance(n_episodes, (int, np.integer)) or n_episodes < 1:
        raise ConfigError(f"evaluate_policy: n_episodes must be a whole number >= 1, got {n_episodes!r}")
    cfg = agent.config
    env_cfg, factory = cfg.env, agent._factory
    if isinstance(env, str):
        if env != cfg.env.id:
            env_cfg = type(cfg.env)(id=env, imports=cfg.env.imports)
        factory = None
    elif env is not None:
        factory = env_factory(env, cfg.env)
    if env is not None:
        check_same_spec(agent.spec, env_spec(env_cfg, factory), "evaluate_policy: env")
    if env_overrides:
        from softac.policy import env_under_test

        if env is not None or factory is not None:
            raise ConfigError("evaluate_policy: env_overrides change the env softac makes from env.id; with your own "
                              "env (env=...) set its options yourself")
        if not isinstance(env_overrides, dict):
            raise ConfigError(f"evaluate_policy: env_overrides must be a mapping {{'env.key': value}}, "
                              f"got {env_overrides!r}")
        env_cfg = env_under_test(cfg, agent.spec, list(env_overrides.items()))
    res = evaluate(agent.learner.actor, env_cfg, int(n_episodes), cfg.run.seed + EVAL_SEED_OFFSET, agent.device,
                   deterministic, factory=factory)
    if reward_threshold is not None and not res["return_mean"] >= reward_threshold:
        raise AssertionError(f"evaluate_policy: mean return {res['return_mean']:.2f} < reward_threshold "
                             f"{reward_threshold:.2f}")
    if return_episode_rewards:
        return list(res["returns"]), list(res["lengths"])
    return res["return_mean"], res["return_std"]


# --------------------------------------------------------------------------- helpers
def settings_overrides(settings: dict, learner: str) -> list[tuple[str, object]]:
    """Keyword settings as ``(dotted key, value)`` overrides: section mappings flattened, plain names the learner's."""
    algo_keys = {f.name for f in dataclasses.fields(ALGO_CONFIGS[learner])}
    top = {f.name for f in dataclasses.fields(Config)} - set(SECTIONS)
    out: list[tuple[str, object]] = []
    for key, value in settings.items():
        if key in SECTIONS:
            if not isinstance(value, dict):
                raise ConfigError(f"{key}: expected a mapping of {key} settings (e.g. run={{'eval_every': 5000}}), "
                                  f"got {value!r}")
            out += list(flatten(value, f"{key}.").items())
        elif "." in key or key in top:
            out.append((key, value))
        elif key in algo_keys:
            out.append((f"algo.{key}", value))
        else:
            out.append((_other_section(key, learner), value))
    for key, value in out:
        if key == "algo.name" and value != learner:
            other = LEARNERS[value].agent if isinstance(value, str) and value in LEARNERS else str(value).upper()
            raise ConfigError(f"algo.name: this agent's learner is {learner!r}; for {value!r} use its class "
                              f"(softac.{other}) or softac.load")
    return out


def _other_section(key: str, learner: str) -> str:
    """A plain name that is not the learner's: refused, naming its section where it has one."""
    for section in ("run", "buffer", "env"):
        cls = type(getattr(Config(), section))
        if key in {f.name for f in dataclasses.fields(cls)}:
            raise ConfigError(f"{key!r} is a {section} setting, not {learner}'s: pass {section}={{{key!r}: ...}} "
                              f"or **{{'{section}.{key}': ...}}")
    return f"algo.{key}"  # the config's own error then says which of the learner's keys is closest


def check_policy_name(policy: str, spec: EnvSpec, name: str) -> None:
    """SB3's policy name must say what the env's observations are, since the networks follow those:
    ``MlpPolicy`` one vector leaf, ``CnnPolicy`` one image leaf (uint8, 3-D or more), ``MultiInputPolicy`` several."""
    leaves = spec.observation_space.spaces
    images = [k for k, s in leaves.items() if np.dtype(s.dtype) == np.uint8 and len(s.shape) >= 3]
    fits = "MultiInputPolicy" if len(leaves) > 1 else "CnnPolicy" if images else "MlpPolicy"
    if policy != fits:
        shapes = ", ".join(f"{k}: {tuple(s.shape)} {np.dtype(s.dtype).name}" for k, s in leaves.items())
        raise ConfigError(f"softac.{name}({policy!r}, ...): {spec.id} has observations {shapes}, which is SB3's "
                          f"{fits}; softac's networks follow the env's leaves, so give {fits!r} or no policy name")


def check_env_id(cfg: Config) -> None:
    """A registered id's typo fails when the agent is made, not at its first ``learn``."""
    from softac.envs.tasks import family_of

    family = family_of(cfg.env.id)
    if family is not None and family.make is not None:
        return  # a family that makes its own env (highway-env's parking registers its ids only when imported)
    from softac.envs.make import _check_id

    import_env_modules(cfg.env.imports)
    _check_id(cfg.env.id)


def check_same_spec(expected: EnvSpec, got: EnvSpec, what: str) -> None:
    """The agent's networks read ``expected``'s leaves and act in its action shape: refuse another env's."""
    def leaves(spec):
        return {k: (tuple(s.shape), np.dtype(s.dtype).name) for k, s in spec.observation_space.spaces.items()}

    want, have = leaves(expected), leaves(got)
    if want != have or expected.action_low.shape != got.action_low.shape:
        raise ConfigError(f"{what}: {got.id} has observations {have} and actions of shape "
                          f"{got.action_low.shape}; this agent was made for {expected.id}: {want}, actions "
                          f"{expected.action_low.shape}")


def actor_leaves(actor, spec: EnvSpec) -> tuple[str, ...]:
    """The observation leaves the deployed actor reads: its encoder's, plus those PPO's normaliser reads."""
    keys = list(getattr(actor_encoder(actor), "keys", None) or spec.observation_space.spaces)
    norm = getattr(actor, "obs_norm", None)
    if norm is not None:
        keys += [k for k in norm.stats.keys() if k not in keys]
    return tuple(keys)


def as_batch(obs, spec: EnvSpec, needed: tuple[str, ...]) -> tuple[dict[str, np.ndarray], bool]:
    """``obs`` as a dict of ``[B, ...]`` arrays of the leaves' dtypes, and whether it was one observation."""
    space = spec.observation_space.spaces
    shapes = ", ".join(f"{k}: {tuple(s.shape)}" for k, s in space.items())
    if not isinstance(obs, dict):
        if len(space) != 1:
            raise ValueError(f"predict: this agent's env has dict observations ({shapes}); pass a dict of them")
        obs = {next(iter(space)): obs}
    missing = [k for k in needed if k not in obs]
    if missing:
        raise ValueError(f"predict: observation leaves {missing} missing; expected {', '.join(needed)} ({shapes})")
    out, sizes = {}, set()
    for k in needed:
        want = tuple(space[k].shape)
        x = np.asarray(obs[k])
        if np.iscomplexobj(x) or x.dtype.kind not in "biuf":  # a cast would drop the imaginary part silently
            raise ValueError(f"predict: observation {k!r} holds {x.dtype} values; the env's {k!r} is "
                             f"{np.dtype(space[k].dtype)} (real numbers)")
        if x.ndim == len(want) + 1 and x.shape[1:] == want and x.shape[0] == 0:
            raise ValueError(f"predict: observation {k!r} is an empty batch {x.shape}; give at least one observation")
        if x.shape == want:
            sizes.add(None)
            x = x[None]
        elif x.ndim == len(want) + 1 and x.shape[1:] == want:
            sizes.add(x.shape[0])
        else:
            batched = "(" + ", ".join(["B", *map(str, want)]) + ")"
            raise ValueError(f"predict: observation {k!r} has shape {x.shape}; expected {want} or {batched}")
        out[k] = np.ascontiguousarray(x, dtype=space[k].dtype)
    if len(sizes) > 1:
        sizes_text = ", ".join("one observation" if b is None else f"a batch of {b}" for b in sorted(sizes, key=str))
        raise ValueError(f"predict: the leaves disagree on one observation or a batch ({sizes_text})")
    return out, sizes == {None}


def free_run_dir(cfg: Config) -> Path:
    """``run_dir_for(cfg)``, or with ``-2``, ``-3``, ... where that directory is taken (two agents of one
    env, learner and seed made within the same second)."""
    base = run_dir_for(cfg)
    path, i = base, 1
    while path.exists() and any(path.iterdir()):
        i += 1
        path = base.with_name(f"{base.name}-{i}")
    return path


def is_softac_file(path: Path) -> bool:
    """Whether ``path`` holds a softac checkpoint (an agent file is one), read without loading its tensors."""
    if not zipfile.is_zipfile(path):
        return False
    try:
        state = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
    except (RuntimeError, EOFError, pickle.UnpicklingError, ValueError, OSError):
        return False
    return isinstance(state, dict) and state.get("format") == FORMAT and "config" in state


__all__ = ["Agent", "SAC", "TD3", "DDPG", "PPO", "SARSA", "load", "evaluate_policy"]
