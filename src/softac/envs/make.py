"""Creating, wrapping and seeding envs, in one place."""

from __future__ import annotations

import copy
import difflib
import importlib
import os
import random
import sys
from typing import TYPE_CHECKING, Callable

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv

from softac.schema import ConfigError

if TYPE_CHECKING:
    from softac.envs.options import EnvConfig
from softac.envs import pomdp
from softac.envs.spec import EnvSpec, RewardTermSums, probe
from softac.envs.tasks import task_family
from softac.envs.wrappers import DictObs, Replayable, UnendingEpisode, has_time_limit


def seed_everything(seed: int) -> np.random.Generator:
    """Seed Python, numpy and torch; returns the numpy generator the loop draws from."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)
    return np.random.default_rng(seed)


def import_env_modules(modules, key: str = "env.imports") -> None:
    """Import the modules that register the user's envs (``env.imports``, ``--import``).

    Console scripts do not put the working directory on ``sys.path`` (``python -m`` does): a module that
    is not found is looked for there too, so ``mymod.py`` beside the user's config imports as it would in
    their own script.
    """
    for name in modules:
        if name in sys.modules:
            continue
        try:
            try:
                importlib.import_module(name)
            except ModuleNotFoundError as e:
                if e.name != name.split(".")[0] or os.getcwd() in sys.path:
                    raise
                sys.path.append(os.getcwd())
                importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name == name.split(".")[0]:
                raise ConfigError(f"{key}: no module {name!r} (looked on sys.path and in {os.getcwd()})") from None
            raise ConfigError(f"{key}: importing {name!r} failed: {e}") from None
        except Exception as e:  # the user's module itself failed: say which, in one line
            raise ConfigError(f"{key}: importing {name!r} raised {type(e).__name__}: {e}") from None


def _check_id(env_id: str) -> str:
    """The registered id behind ``env_id``; Gymnasium's ``module:Env-vN`` form imports ``module`` first."""
    if ":" in env_id:
        module, env_id = env_id.split(":", 1)
        import_env_modules([module], "env.id")
    if env_id not in gym.registry:
        close = difflib.get_close_matches(env_id, list(gym.registry), 3)
        hint = f"did you mean {', '.join(close)}? " if close else ""
        raise ConfigError(f"env.id: unknown env {env_id!r}; {hint}any registered Gymnasium id is valid, "
                          f"or 'module:Env-vN' (the module registers it), or name the module in env.imports")
    return env_id


EnvFactory = Callable[..., gym.Env]
"""A user's env: ``factory()`` or ``factory(render_mode=...)`` returns a new Gymnasium env."""


def env_factory(env, cfg: EnvConfig) -> EnvFactory | None:
    """The user's env as a factory: a function is one already; an instance is the template of the run's envs.

    A run needs several envs (the training envs, a fresh one per evaluation, videos), so an instance is
    not stepped itself: softac makes each env from the instance's registered spec (``gymnasium.make``),
    or, for an env made without one, as a deep copy of it. An env that cannot be copied needs a function.
    """
    if env is None:
        return None
    if isinstance(env, gym.Env):
        if env.spec is not None and env.spec.id in gym.registry:
            spec = env.spec
            return lambda render_mode=None: gym.make(spec, **({"render_mode": render_mode} if render_mode else {}))
        try:
            template = copy.deepcopy(env)
        except Exception as e:
            raise ConfigError(f"env: this {type(env).__name__} instance cannot be copied ({type(e).__name__}: {e}); "
                              f"pass a function that makes a new one, e.g. env=lambda: {type(env).__name__}(...)") from None
        return lambda render_mode=None: copy.deepcopy(template)
    if callable(env):
        return env
    raise ConfigError(f"env: expected a gymnasium.Env or a function that returns one, got {type(env).__name__}")


def factory_env_id(factory: EnvFactory) -> str:
    """The id a user's env is known by: its registered id, else its class name."""
    return factory_env(factory)[0]


def factory_env(factory: EnvFactory) -> tuple[str, str | None]:
    """The id a user's env is known by (its registered id, else its class name) and the module that registers or
    defines it (:func:`env_module`)."""
    env = _call_factory(factory, None)
    try:
        return (env.spec.id if env.spec is not None else type(env.unwrapped).__name__), env_module(env)
    finally:
        env.close()


def env_module(env: gym.Env) -> str | None:
    """The module a new process imports to make ``env`` again: its registration's entry point's module (importing
    it imports the package above it, where a package registers its envs), else the module of its class. None for
    Gymnasium's and softac's own envs (registered on import) and for a class defined in a script (``__main__``)."""
    entry = getattr(env.spec, "entry_point", None) if env.spec is not None else None
    module = entry.split(":", 1)[0] if isinstance(entry, str) and ":" in entry else type(env.unwrapped).__module__
    if not module or module == "__main__" or module.split(".")[0] in ("gymnasium", "softac", "builtins"):
        return None
    return module


def make_env(cfg: EnvConfig, render_mode: str | None = None, factory: EnvFactory | None = None) -> gym.Env:
    """One env with softac's wrappers: dict leaves, actions in [-1, 1], task options, replayable episodes.

    ``factory`` makes the base env instead of ``gymnasium.make(cfg.id)`` (``train(cfg, env=...)``); softac's
    wrappers go on top of it all the same.
    """
    import_env_modules(cfg.imports)
    if factory is not None:
        env = _call_factory(factory, render_mode)
        if cfg.max_episode_steps is not None:
            env = gym.wrappers.TimeLimit(env, cfg.max_episode_steps)
        return _wrap(cfg, env)
    family = task_family(cfg)
    if family is not None and family.make is not None:
        return _wrap(cfg, family.make(cfg, render_mode))
    env_id = _check_id(cfg.id)
    kwargs = dict(cfg.kwargs)
    if cfg.max_episode_steps is not None:
        kwargs["max_episode_steps"] = cfg.max_episode_steps
    try:
        if render_mode is not None:
            kwargs["render_mode"] = render_mode
        env = gym.make(env_id, **kwargs)
    except TypeError as e:
        raise ConfigError(f"env.kwargs: {cfg.id} refused them: {e}") from None
    except gym.error.DependencyNotInstalled as e:
        raise ConfigError(f"env.id: {cfg.id} needs a package that is missing: {str(e).splitlines()[0]}") from None
    return _wrap(cfg, env)


def _user_wrapper(name: str):
    """``module:Name`` of ``env.wrappers``: the module imported as ``env.imports`` are, then its attribute."""
    module, sep, attr = name.partition(":")
    if not sep or not module or not attr:
        raise ConfigError(f"env.wrappers: {name!r} is not 'module:Name' (e.g. mypkg.wrappers:ClipReward)")
    import_env_modules([module], "env.wrappers")
    obj = sys.modules[module]
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ConfigError(f"env.wrappers: module {module!r} has no {attr!r}")
        obj = getattr(obj, part)
    if not callable(obj):
        raise ConfigError(f"env.wrappers: {name} is not a wrapper class or a function env -> env")
    return obj


def _call_factory(factory: EnvFactory, render_mode: str | None) -> gym.Env:
    env = factory(render_mode=render_mode) if render_mode is not None else factory()
    if not isinstance(env, gym.Env):
        raise ConfigError(f"env: the env factory returned a {type(env).__name__}, not a gymnasium.Env")
    return env


def _wrap(cfg: EnvConfig, env: gym.Env) -> gym.Env:
    # The env's own id: a user's factory may make a task of a family whatever cfg.id says.
    family = task_family(cfg, env.spec.id if env.spec else cfg.id)
    if family is not None and family.wrap is not None:
        env = family.wrap(env, getattr(cfg, family.section))
    if _declares(env, "reward_terms"):
        env = RewardTermSums(env)  # each term's sum over the episode, for the training logs
    for name in cfg.wrappers:
        env = _user_wrapper(name)(env)
        if not isinstance(env, gym.Env):
            raise ConfigError(f"env.wrappers: {name} returned a {type(env).__name__}, not a gymnasium.Env")
    if pomdp.is_set(cfg.pomdp):
        env = pomdp.partially_observed(env, cfg.pomdp, env.spec.id if env.spec else cfg.id)
    space = env.action_space
    if not isinstance(space, gym.spaces.Box):
        raise ConfigError(f"env.id: {cfg.id} has a {type(space).__name__} action space; softac needs a continuous Box")
    if not (np.all(space.low == -1) and np.all(space.high == 1)):
        # Report 001's T(x, a, b) = a + (x + 1)(b - a) / 2: the policy always acts in [-1, 1].
        env = gym.wrappers.RescaleAction(env, np.full(space.shape, -1, np.float32), np.full(space.shape, 1, np.float32))
    if not isinstance(env.observation_space, gym.spaces.Dict):
        env = DictObs(env)
    if not has_time_limit(env):
        env = UnendingEpisode(env, env.spec.id if env.spec is not None else type(env.unwrapped).__name__)
    return Replayable(env)


def _declares(env: gym.Env, name: str) -> bool:
    try:
        return bool(env.get_wrapper_attr(name))
    except AttributeError:
        return False


def env_spec(cfg: EnvConfig, factory: EnvFactory | None = None) -> EnvSpec:
    """The task's spec, probed from one env made here (which also fails here, in this process, readably)."""
    env = make_env(cfg, factory=factory)
    try:
        return probe(env, cfg.id)
    finally:
        env.close()


ENV_PROCESS_BYTES = 64 * 2**20  # the least a spawned env worker takes (an interpreter with numpy and Gymnasium)


def check_env_processes(n: int) -> None:
    """Refuse more env worker processes than this machine can run: what its memory holds at ENV_PROCESS_BYTES
    each, and what the process limit (RLIMIT_NPROC) leaves."""
    if n <= 1:
        return
    import resource

    from softac.device import memory_bytes

    total = memory_bytes(torch.device("cpu"))
    limits = [(total // ENV_PROCESS_BYTES, f"{ENV_PROCESS_BYTES // 2**20} MiB each in {total / 2**30:,.1f} GiB of "
                                           f"memory")] if total else []
    try:
        soft = resource.getrlimit(resource.RLIMIT_NPROC)[0]
    except (AttributeError, ValueError, OSError):
        soft = resource.RLIM_INFINITY
    if soft != resource.RLIM_INFINITY:
        limits.append((soft, f"the process limit, ulimit -u {soft}"))
    for most, why in limits:
        if n > most:
            raise ConfigError(f"env.n_envs: {n:,} env processes are more than this machine can run ({why}); valid "
                              f"here: at most {most:,}")


def make_vector_env(cfg: EnvConfig, n_envs: int | None = None, render_mode: str | None = None,
                    factory: EnvFactory | None = None, checked: bool = False):
    """``n_envs`` envs behind Gymnasium's vector API, autoresetting in the same step (final obs in info).

    ``checked``: the caller has already made one env of this config (``env_spec``), so a bad config has
    already failed readably; otherwise one is made and closed here first, for the same reason.
    """
    n = cfg.n_envs if n_envs is None else n_envs
    check_env_processes(n)
    if not checked:
        make_env(cfg, factory=factory).close()
    fns = [lambda: make_env(cfg, render_mode, factory) for _ in range(n)]
    if n == 1 and not cfg.step_beside_update:
        return SyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP)
    return AsyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP, context="spawn")
